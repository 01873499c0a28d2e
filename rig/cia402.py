"""CiA 402 backend of :class:`rig.drive.Drive`, with the ``canopen`` library on python-can.

Process data (mapped by :meth:`CiA402Drive.configure` over SDO in PRE-OPERATIONAL):

* RPDO1 (asynchronous, type 255): controlword 0x6040, target position 0x607A, modes of
  operation 0x6060. One frame carries a whole command, so a new target and the edge that
  starts it cannot be split.
* TPDO1 (synchronous, type 1: on every SYNC): statusword 0x6041, position actual 0x6064,
  modes of operation display 0x6061.

Other PDOs are disabled. Modes: homing (6), profile position (1) for point-to-point moves,
cyclic synchronous position (8) for streamed profiles (targets take effect on SYNC). The drive's
producer heartbeat (0x1017) is set from the rig file; the consumer side (canopen has none) is
the rig's watchdog, fed by :meth:`CiA402Drive.heartbeat_age_s`.
"""

from __future__ import annotations

import threading

import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from rig.bus import GCS_NODE_ID
from rig.config import AxisDrive, RigTiming, default_eds_path
from rig.drive import Drive, DriveError, DriveStatus, FaultCallback
import timebase

ABORT_CONNECTION_FAULT = 1           # 0x6007: a lost heartbeat (0x1016) is a fault, with the fault reaction
FAULT_REACTION_QUICK_STOP_RAMP = 2   # 0x605E: on a fault, decelerate on 0x6085, then FAULT (no free fall)

MODE_PROFILE_POSITION, MODE_HOMING, MODE_CSP = 1, 6, 8

CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_NEW_SETPOINT = 0x0010      # PP: new set-point; homing: start
CW_CHANGE_IMMEDIATELY = 0x0020
CW_FAULT_RESET = 0x0080

SW_TARGET_REACHED = 0x0400
SW_BIT12 = 0x1000             # PP: set-point acknowledge; homing: attained; CSP: following the command
SW_BIT13 = 0x2000             # PP/CSP: following error; homing: homing error

NMT_NAMES = {0: "BOOT-UP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}


def decode_state(statusword: int) -> str:
    """The CiA 402 state of a statusword (masks of CiA 402 table 30)."""
    sw = statusword
    if sw & 0x4F == 0x00:
        return "NOT READY TO SWITCH ON"
    if sw & 0x4F == 0x40:
        return "SWITCH ON DISABLED"
    if sw & 0x6F == 0x21:
        return "READY TO SWITCH ON"
    if sw & 0x6F == 0x23:
        return "SWITCHED ON"
    if sw & 0x6F == 0x27:
        return "OPERATION ENABLED"
    if sw & 0x6F == 0x07:
        return "QUICK STOP ACTIVE"
    if sw & 0x4F == 0x0F:
        return "FAULT REACTION ACTIVE"
    if sw & 0x4F == 0x08:
        return "FAULT"
    return f"UNKNOWN 0x{sw:04X}"


def timebase_sdo_timeout(node) -> None:
    """On a lockstep clock an SDO answer comes at the instant of its request, however long that
    takes the host: canopen's 0.3 s of wall time for it (SdoClient.RESPONSE_TIMEOUT) is then the
    host's speed, not the drive's, and is raised to 10 s. On hardware it stays canopen's."""
    if timebase.clock().lockstep:
        node.sdo.RESPONSE_TIMEOUT = 10.0


class CiA402Drive(Drive):
    """One CiA 402 drive on a canopen Network."""

    def __init__(self, network: canopen.Network, axis: AxisDrive, timing: RigTiming, *,
                 clock_ns=timebase.monotonic_ns):
        self.axis = axis
        self.name = axis.name
        self.node_id = axis.node_id
        self.timing = timing
        self.clock_ns = clock_ns
        self.network = network
        self.node = canopen.RemoteNode(axis.node_id, axis.eds or str(default_eds_path()))
        timebase_sdo_timeout(self.node)
        network.add_node(self.node)
        self._lock = threading.Lock()          # RPDO content and sending
        self._cond = threading.Condition()     # TPDO arrivals
        self._statusword: int | None = None
        self._position: int | None = None
        self._mode_display: int | None = None
        self._t_pos_ns: int | None = None
        self._updates = 0
        self._hb_ns: int | None = None
        self._nmt: int | None = None
        self._homed = False
        self._fault = ""
        self._stopped = False                   # after quick_stop: nothing moves until enable()
        self._cw, self._target, self._mode = CW_SHUTDOWN, 0, MODE_PROFILE_POSITION
        self._fault_cbs: list[FaultCallback] = []
        self._configured = False
        self.consumes_gcs_heartbeat = False
        self._sink = None
        self.node.emcy.add_callback(self._on_emcy)
        self.node.nmt.add_heartbeat_callback(self._on_heartbeat)

    # ------------------------------------------------------------ bus callbacks (notifier thread)
    def _on_heartbeat(self, state: int) -> None:
        self._hb_ns = self.clock_ns()
        self._nmt = state

    def _on_emcy(self, entry) -> None:
        if entry.code & 0xFF00 == 0:   # error reset
            return
        self._raise_fault(f"EMCY 0x{entry.code:04X} ({entry.get_desc() or 'unknown'}), error register 0x{entry.register:02X}")

    def _raise_fault(self, text: str) -> None:
        self._fault = text
        for cb in list(self._fault_cbs):
            cb(self.name, f"{self.name} (node {self.node_id}): {text}")

    def _on_tpdo(self, pdo_map) -> None:
        sw = pdo_map["Statusword"].raw
        pos = pdo_map["Position actual value"].raw
        mode = pdo_map["Modes of operation display"].raw
        prev = self._statusword
        with self._cond:
            self._statusword, self._position, self._mode_display = sw, pos, mode
            self._t_pos_ns = t = self.clock_ns()
            self._updates += 1
            upd = self._updates
            self._cond.notify_all()
        sink = self._sink
        if sink is not None:
            sink(pos, t, upd)
        state = decode_state(sw)
        # a fault present at connection is shown by status() and reset by enable(); a new one latches
        if prev is None or self._fault:
            return
        was = decode_state(prev)
        if state in ("FAULT", "FAULT REACTION ACTIVE") and was != state:
            self._raise_fault(f"drive entered {state}")
        elif was == "OPERATION ENABLED" and state != was and not self._stopped:
            # someone else stopped it (`rig stop` from another terminal, a stop input on the drive):
            # latch, or our next command would enable it again
            self._raise_fault(f"drive left OPERATION ENABLED without our command (now {state})")

    # ------------------------------------------------------------ set-up
    def configure(self) -> None:
        ax, cpu = self.axis, self.axis.counts_per_unit
        sdo = self.node.sdo
        try:
            self.node.nmt.state = "PRE-OPERATIONAL"
            timebase.sleep(0.01)
            sdo[0x1017].raw = int(round(self.timing.heartbeat_period_s * 1000))
            try:   # consume our heartbeat: the drive stops by itself if the ground station dies
                sdo[0x1016][1].raw = (GCS_NODE_ID << 16) | int(round(self.timing.gcs_heartbeat_timeout_s * 1000))
                self.consumes_gcs_heartbeat = True
            except (SdoAbortedError, KeyError):
                self.consumes_gcs_heartbeat = False
            sdo[0x1006].raw = int(round(self.timing.control_period_s * 1e6))
            sdo[0x605A].raw = 6        # quick stop: decelerate, then stay in QUICK STOP ACTIVE (holding)
            # a fault (ours, or our heartbeat lost: 0x6007 1 = fault signal) ramps down on the quick-stop
            # deceleration (0x605E 2) instead of the drive's default, which may be 0: power off at once,
            # and an unbraked heave ball screw back-driven by the deck's weight
            sdo[0x6007].raw = ABORT_CONNECTION_FAULT
            sdo[0x605E].raw = FAULT_REACTION_QUICK_STOP_RAMP
            sdo[0x607D][1].raw = int(round(ax.travel[0] * cpu))
            sdo[0x607D][2].raw = int(round(ax.travel[1] * cpu))
            sdo[0x607F].raw = int(round(ax.velocity_max * cpu))
            sdo[0x6081].raw = int(round(ax.velocity_max * cpu))
            sdo[0x6083].raw = int(round(ax.acceleration_max * cpu))
            sdo[0x6084].raw = int(round(ax.acceleration_max * cpu))
            sdo[0x6085].raw = int(round(ax.quick_stop_deceleration * cpu))
            sdo[0x6065].raw = int(round(ax.following_error_max * cpu))
            sdo[0x6067].raw = max(1, int(round(ax.position_tolerance * cpu)))
            sdo[0x6098].raw = ax.homing_method
            sdo[0x6099][1].raw = int(round(ax.homing_speed * cpu))
            sdo[0x6099][2].raw = max(1, int(round(0.1 * ax.homing_speed * cpu)))
            sdo[0x609A].raw = int(round(ax.acceleration_max * cpu))
            sdo[0x607C].raw = int(round(ax.home_position * cpu))
            self._map_pdos()
            try:
                self._homed = bool(sdo[0x2000].raw)
            except SdoAbortedError:  # a vendor drive without our homed flag: home in this session
                self._homed = False
            self._position = int(sdo[0x6064].raw)
            self._statusword = int(sdo[0x6041].raw)
        except (SdoCommunicationError, SdoAbortedError) as exc:
            raise DriveError(f"{self.name} (node {self.node_id}): configuration over SDO failed ({exc})") from None
        self._target = self._position
        self.node.nmt.state = "OPERATIONAL"
        self._configured = True

    def _map_pdos(self) -> None:
        r, t = self.node.rpdo, self.node.tpdo
        for maps in (r.map, t.map):
            for m in maps.values():
                m.clear()
                m.cob_id = m.predefined_cob_id
                m.enabled = False
        r1, t1 = r[1], t[1]
        for idx in (0x6040, 0x607A, 0x6060):
            r1.add_variable(idx)
        r1.trans_type, r1.enabled = 255, True
        for idx in (0x6041, 0x6064, 0x6061):
            t1.add_variable(idx)
        t1.trans_type, t1.enabled = 1, True
        r.save()
        t.save()
        t1.add_callback(self._on_tpdo)

    # ------------------------------------------------------------ commands
    def _send(self, cw: int | None = None, target: int | None = None, mode: int | None = None) -> None:
        with self._lock:
            if cw is not None:
                self._cw = cw
            if target is not None:
                self._target = int(target)
            if mode is not None:
                self._mode = mode
            r1 = self.node.rpdo[1]
            r1["Controlword"].raw = self._cw
            r1["Target position"].raw = self._target
            r1["Modes of operation"].raw = self._mode
            r1.transmit()

    def _wait_updates(self, n: int, timeout_s: float) -> bool:
        """Wait until n more status PDOs arrived (so they reflect what was just sent)."""
        with self._cond:
            goal = self._updates + n
        return timebase.wait_until(lambda: self._updates >= goal, timeout_s, condition=self._cond)

    def _state(self) -> str:
        return decode_state(self._statusword) if self._statusword is not None else "NO STATUS"

    def _require_configured(self):
        if not self._configured:
            raise DriveError(f"{self.name} (node {self.node_id}): not configured")

    def enable(self, timeout_s: float, mode: int | None = None) -> None:
        self._require_configured()
        deadline = timebase.monotonic() + timeout_s
        if mode is not None:
            self._mode = mode
        while True:
            state = self._state()
            if state == "OPERATION ENABLED" and (self._mode_display == self._mode):
                self._stopped = False
                return
            if timebase.monotonic() > deadline:
                raise DriveError(f"{self.name} (node {self.node_id}): not enabled within {timeout_s:g} s "
                                 f"(state {state}{', ' + self._fault if self._fault else ''})")
            hold = self._position if self._position is not None else self._target
            if state == "FAULT":
                self._send(CW_DISABLE_VOLTAGE, hold)
                self._send(CW_FAULT_RESET, hold)
                self._fault = ""
            elif state in ("SWITCH ON DISABLED", "NOT READY TO SWITCH ON"):
                self._send(CW_SHUTDOWN, hold)
            elif state == "READY TO SWITCH ON":
                self._send(CW_SWITCH_ON, hold)
            elif state in ("SWITCHED ON", "OPERATION ENABLED"):
                self._send(CW_ENABLE_OPERATION, hold)
            elif state == "QUICK STOP ACTIVE":
                self._send(CW_DISABLE_VOLTAGE, hold)
            self._wait_updates(2, 0.5)

    def home(self, timeout_s: float) -> None:
        t0 = timebase.monotonic()
        self.enable(min(timeout_s, 3.0), mode=MODE_HOMING)
        hold = self._position
        self._send(CW_ENABLE_OPERATION, hold, MODE_HOMING)
        self._wait_updates(1, 0.5)
        self._send(CW_ENABLE_OPERATION | CW_NEW_SETPOINT, hold, MODE_HOMING)
        self._wait_updates(2, 0.5)
        try:
            while True:
                sw = self._statusword or 0
                state = decode_state(sw)
                if state != "OPERATION ENABLED" or self._stopped:
                    raise DriveError(f"{self.name} (node {self.node_id}): homing interrupted "
                                     f"(state {state}{', ' + self._fault if self._fault else ''})")
                if sw & SW_BIT13:
                    raise DriveError(f"{self.name} (node {self.node_id}): the drive reports a homing error")
                if sw & SW_BIT12 and sw & SW_TARGET_REACHED:
                    break
                if timebase.monotonic() - t0 > timeout_s:
                    self.quick_stop()
                    raise DriveError(f"{self.name} (node {self.node_id}): homing not done within {timeout_s:g} s")
                self._wait_updates(1, 0.5)
        finally:
            if not self._stopped:
                self._send(CW_ENABLE_OPERATION, self._position, MODE_HOMING)
        self._homed = True
        self._target = self._position

    def _require_motion_allowed(self):
        if self._stopped:
            raise DriveError(f"{self.name} (node {self.node_id}): stopped; enable it again before moving")
        if not self._homed:
            raise DriveError(f"{self.name} (node {self.node_id}): not homed; home the rig before moving")

    def start_move(self, target_counts: int) -> None:
        self._require_motion_allowed()
        if self._mode_display != MODE_PROFILE_POSITION or self._state() != "OPERATION ENABLED":
            self.enable(2.0, mode=MODE_PROFILE_POSITION)
        base = CW_ENABLE_OPERATION | CW_CHANGE_IMMEDIATELY
        self._send(base, target_counts, MODE_PROFILE_POSITION)
        self._send(base | CW_NEW_SETPOINT, target_counts, MODE_PROFILE_POSITION)
        deadline = timebase.monotonic() + 0.5
        while not ((self._statusword or 0) & SW_BIT12):
            if timebase.monotonic() > deadline or self._stopped:
                raise DriveError(f"{self.name} (node {self.node_id}): the drive did not acknowledge the target")
            self._wait_updates(1, 0.1)
        self._send(base, target_counts, MODE_PROFILE_POSITION)
        self._wait_updates(1, 0.5)   # from here on the status reflects the new target

    def move_done(self, target_counts: int) -> bool:
        sw = self._statusword or 0
        window = max(1, int(round(self.axis.position_tolerance * self.axis.counts_per_unit)))
        return (decode_state(sw) == "OPERATION ENABLED" and bool(sw & SW_TARGET_REACHED)
                and self._position is not None and abs(self._position - target_counts) <= window)

    def begin_stream(self) -> None:
        self._require_motion_allowed()
        self.enable(2.0, mode=MODE_CSP)
        self._send(CW_ENABLE_OPERATION, self._position, MODE_CSP)

    def stream_target(self, target_counts: int) -> None:
        if self._stopped:
            raise DriveError(f"{self.name} (node {self.node_id}): stopped")
        self._send(CW_ENABLE_OPERATION, target_counts, MODE_CSP)

    def quick_stop(self) -> None:
        self._stopped = True
        try:
            if self._configured:
                self._send(CW_QUICK_STOP)
            else:
                self.node.sdo[0x6040].raw = CW_QUICK_STOP
        except Exception:  # noqa: BLE001 - a stop must never raise; the watchdog reports a dead bus
            pass

    def disable(self) -> None:
        self._stopped = True
        try:
            self._send(CW_SHUTDOWN)
        except Exception:  # noqa: BLE001
            pass

    # ------------------------------------------------------------ state
    @property
    def homed(self) -> bool:
        return self._homed

    @property
    def fault(self) -> str:
        return self._fault

    def status(self) -> DriveStatus:
        now = self.clock_ns()
        nmt = NMT_NAMES.get(self._nmt, str(self._nmt)) if self._nmt is not None else "-"
        return DriveStatus(self.name, self.node_id, self._state(), nmt, self._position, self._homed,
                           self._fault, self.heartbeat_age_s(now), self._t_pos_ns)

    def latest_position(self):
        return self._position, self._t_pos_ns, self._updates

    def set_position_sink(self, sink) -> None:
        self._sink = sink

    def heartbeat_age_s(self, now_ns: int) -> float | None:
        return None if self._hb_ns is None else (now_ns - self._hb_ns) * 1e-9

    def nmt_state(self) -> int | None:
        return self._nmt

    def add_fault_callback(self, cb: FaultCallback) -> None:
        self._fault_cbs.append(cb)

    def close(self) -> None:
        """A normal end of the session: stop consuming our heartbeat (so the drive holds instead
        of faulting when we go), forget callbacks."""
        self._fault_cbs.clear()
        self._sink = None
        # a drive no longer heard is not asked (the SDO would only wait out its timeout: on a lockstep
        # clock 10 s of wall time per drive, the clock held); its consumer faults it, as it must
        age = self.heartbeat_age_s(self.clock_ns())
        heard = age is not None and age <= self.timing.heartbeat_timeout_s
        if self._configured and self.consumes_gcs_heartbeat and heard:
            try:
                self.node.sdo[0x1016][1].raw = 0
            except Exception:  # noqa: BLE001 - bus already gone: the drive's consumer will act
                pass
        self._configured = False
