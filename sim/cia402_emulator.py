"""A CiA 402 position drive emulated on canopen's LocalNode, speaking real CANopen frames.

:class:`DriveModel` is the drive itself, pure and clock-free (``step(dt_s)``, ``sync(now_s)``):
the 402 state machine (controlword -> statusword, fault reaction, fault reset), homing (methods
17/18: limit switch, 35/37: current position), profile position (a trapezoid with the drive's
profile velocity, acceleration and deceleration), cyclic synchronous position (targets latched
on SYNC, interpolated over the drive's own cycle, phase-locked to the SYNCs, and followed with
velocity feed-forward within the drive's velocity and acceleration limits), software position
limits, a following-error monitor and injectable faults (an EMCY fault, a drive that stops
following).

:class:`CiA402Emulator` puts one model behind a LocalNode with the project's EDS
(rig/cia402_drive.eds): SDO reads/writes map onto the model, RPDOs are taken as writes, TPDOs
with SYNC transmission types go out on SYNC, the heartbeat is canopen's NMT slave producer, EMCY
frames go out through canopen's producer. The PDO mapping the master writes in PRE-OPERATIONAL
is read back when the node goes OPERATIONAL, as a real drive does.

The constants here are written from CiA 402 independently of the driver's (rig/cia402.py), so
that a test over the bus checks one against the other. Positions are counts, speeds counts/s.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from pathlib import Path

import canopen
import timebase
from rig.config import default_eds_path

# statusword patterns of the 402 states (bits 0-3, 5, 6) and the other bits
_SW_STATE = {"NOT READY TO SWITCH ON": 0x0000, "SWITCH ON DISABLED": 0x0040, "READY TO SWITCH ON": 0x0021,
             "SWITCHED ON": 0x0023, "OPERATION ENABLED": 0x0027, "QUICK STOP ACTIVE": 0x0007,
             "FAULT REACTION ACTIVE": 0x000F, "FAULT": 0x0008}
_SW_VOLTAGE, _SW_REMOTE, _SW_TARGET_REACHED, _SW_LIMIT = 0x0010, 0x0200, 0x0400, 0x0800
_SW_BIT12, _SW_BIT13 = 0x1000, 0x2000
MODE_PP, MODE_HOMING, MODE_CSP = 1, 6, 8

EMCY_FOLLOWING_ERROR = 0x8611
EMCY_OVERCURRENT = 0x2310
EMCY_HEARTBEAT = 0x8130           # life guard / heartbeat consumer error (CiA 301)
_ER_GENERIC, _ER_CURRENT, _ER_COMMUNICATION = 0x01, 0x02, 0x10

SYNC_LATE_S = 0.05          # a SYNC handled this long after it was sent is recorded (sync_stalls)
_SUBSTEP_S = 0.0005       # motion model integration step (s)
_CSP_GAIN_PER_S = 200.0   # position loop of the emulated drive in CSP (1/s)
# A drive latches SYNC as the frame is on the bus; this emulator handles it when its thread gets
# to it, milliseconds later on a busy host: latched at the handling, a fast deck's velocity jitters
# by that (bench/bench_deck_jitter.py), so it latches at the sender's stamp. Further back than this,
# a stand-still of the emulator, it latches at handling.
SYNC_BACKDATE_MAX_S = 0.02
# A CSP drive runs its interpolation on its own cycle, phase-locked to the SYNCs (a PLL), not
# restarted by each one: a master on a general-purpose OS sends its SYNCs 1-2 ms early or late.
# Restarted by each SYNC, a cycle 2 ms short or long of 10 ms moves the deck at 0.8 or 1.2 times
# its speed for that period, and a vehicle touches down against that jittering velocity. Each SYNC moves the
# cycle by SYNC_PLL_GAIN of its offset from where the cycle expected it (1: each SYNC restarts it,
# as before); one further than SYNC_PLL_RELOCK periods (a stalled master) re-locks the cycle on it.
SYNC_PLL_GAIN = 0.1
SYNC_PLL_RELOCK = 0.5
# A SYNC later than the cycle expected finds the interpolation at its target: the drive goes on
# at the period's velocity for up to this many periods (then holds) instead of standing still
# until it arrives and jumping to where the next period starts (0: holds at the target, as before).
CSP_EXTRAPOLATE_PERIODS = 0.5


def _sent_ago_s(stamp_s: float) -> float:
    """Seconds since the sender stamped a frame (its wall clock), 0 unstamped (canopen leaves 0)."""
    return timebase.time() - stamp_s if stamp_s > 1e9 else 0.0


@dataclass(frozen=True)
class _Trapezoid:
    """Time-optimal move over ``dist`` (>= 0) in direction ``sgn`` from speed v0 (>= 0, towards
    the target) with cruise speed vp, acceleration a and deceleration d: the closed form."""

    x0: float
    sgn: float
    v0: float
    vpk: float
    a: float
    d: float
    t1: float
    t2: float
    t3: float

    @staticmethod
    def plan(x0, v0, dist, sgn, vp, a, d) -> "_Trapezoid":
        vpk = min(max(vp, v0), math.sqrt((2.0 * a * d * dist + d * v0 * v0) / (a + d)))
        t1 = max(0.0, (vpk - v0) / a)
        d1 = (vpk * vpk - v0 * v0) / (2.0 * a)
        d3 = vpk * vpk / (2.0 * d)
        t2 = max(0.0, (dist - d1 - d3) / vpk) if vpk > 0 else 0.0
        return _Trapezoid(x0, sgn, v0, vpk, a, d, t1, t2, vpk / d)

    @property
    def duration(self) -> float:
        return self.t1 + self.t2 + self.t3

    def at(self, t: float) -> tuple[float, float]:
        """(position, velocity) t seconds after the start."""
        v0, vpk, a, d = self.v0, self.vpk, self.a, self.d
        if t <= self.t1:
            s, v = v0 * t + 0.5 * a * t * t, v0 + a * t
        elif t <= self.t1 + self.t2:
            s = (vpk * vpk - v0 * v0) / (2 * a) + vpk * (t - self.t1)
            v = vpk
        else:
            tau = min(t, self.duration) - self.t1 - self.t2
            s = (vpk * vpk - v0 * v0) / (2 * a) + vpk * self.t2 + vpk * tau - 0.5 * d * tau * tau
            v = vpk - d * tau
        return self.x0 + self.sgn * s, self.sgn * max(v, 0.0)


@dataclass
class DriveModel:
    """One emulated axis. ``x`` is the physical position (counts from the negative limit switch);
    the drive reports ``x + encoder_offset`` until homing sets the offset.
    """

    x: float = 0.0
    encoder_offset: float = 12345.0        # an un-homed encoder reads an arbitrary value
    positive_switch: float = 1e9           # physical position of the positive limit switch
    params: dict = field(default_factory=dict)  # (index, subindex) -> value of the OD parameters
    state: str = "SWITCH ON DISABLED"
    mode: int = 0
    v: float = 0.0
    demand: float = 0.0                    # where the profile generator wants the axis (physical)
    homed: bool = False
    error_code: int = 0
    error_register: int = 0
    stalled: bool = False                  # injected: the axis stops following (jammed)
    _cw: int = 0
    _target: int = 0
    _pp_target: float | None = None
    _trap: tuple | None = None             # (target, _Trapezoid, t since its start)
    _setpoint_ack: bool = False
    _homing: bool = False
    _homing_done: bool = False
    # CSP interpolation segments (from, to, start s): the current one, and one whose cycle starts
    # after the SYNC that brought it (a SYNC earlier than the drive's cycle)
    _csp_seg: tuple[float, float, float] | None = None
    _csp_next: tuple[float, float, float] | None = None
    _csp_period: float = 0.01
    _last_sync: float | None = None
    _cycle_t: float | None = None          # the drive's cycle instant of the last SYNC (its PLL)
    _now: float = 0.0

    def __post_init__(self):
        self.demand = self.x

    # ------------------------------------------------------------ parameters
    def p(self, index: int, sub: int = 0, default=0):
        return self.params.get((index, sub), default)

    def _limits(self) -> tuple[float, float]:
        lo = self.p(0x607D, 1, -2 ** 31) - self.encoder_offset
        hi = self.p(0x607D, 2, 2 ** 31 - 1) - self.encoder_offset
        return lo, hi

    # ------------------------------------------------------------ what the drive reports
    @property
    def position_actual(self) -> int:
        return int(round(self.x + self.encoder_offset))

    @property
    def velocity_actual(self) -> int:
        return int(round(self.v if not self.stalled else 0.0))

    @property
    def following_error(self) -> int:
        return int(round(self.demand - self.x))

    @property
    def statusword(self) -> int:
        sw = _SW_STATE[self.state] | _SW_REMOTE
        if self.state in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "QUICK STOP ACTIVE"):
            sw |= _SW_VOLTAGE
        if self.state == "OPERATION ENABLED":
            if self.mode == MODE_PP:
                if self._pp_target is None or (abs(self._pp_target - self.x) <= self.p(0x6067, 0, 10) and self.v == 0.0):
                    sw |= _SW_TARGET_REACHED
                if self._setpoint_ack:
                    sw |= _SW_BIT12
            elif self.mode == MODE_HOMING:
                if not self._homing:
                    sw |= _SW_TARGET_REACHED
                if self._homing_done:
                    sw |= _SW_BIT12
            elif self.mode == MODE_CSP:
                sw |= _SW_BIT12  # drive follows the command value
        elif self.state == "QUICK STOP ACTIVE" and self.v == 0.0:
            sw |= _SW_TARGET_REACHED
        if self.mode in (MODE_PP, MODE_CSP) and abs(self.demand - self.x) > self.p(0x6065, 0, 10000):
            sw |= _SW_BIT13
        return sw

    # ------------------------------------------------------------ inputs
    def write(self, index: int, sub: int, value) -> list[tuple[int, int]]:
        """An SDO/RPDO write; returns the EMCY frames (code, register) to send."""
        if index == 0x6040:
            return self.controlword(int(value))
        if index == 0x607A:
            self._target = int(value)
        elif index == 0x6060:
            self.mode = int(value)
        else:
            self.params[(index, sub)] = value
        return []

    def controlword(self, cw: int) -> list[tuple[int, int]]:
        prev, self._cw = self._cw, cw
        emcy = []
        rising = cw & ~prev
        s = self.state
        if s == "FAULT":
            if rising & 0x80:
                self.state = "SWITCH ON DISABLED"
                self.error_code, self.error_register = 0, 0
                emcy.append((0x0000, 0))
            return emcy
        if s == "FAULT REACTION ACTIVE":
            return emcy
        cmd_disable_voltage = (cw & 0x02) == 0
        cmd_quick_stop = (cw & 0x06) == 0x02
        cmd_shutdown = (cw & 0x07) == 0x06
        cmd_switch_on = (cw & 0x0F) == 0x07
        cmd_enable = (cw & 0x0F) == 0x0F
        if s == "SWITCH ON DISABLED":
            if cmd_shutdown:
                self.state = "READY TO SWITCH ON"
        elif s == "READY TO SWITCH ON":
            if cmd_disable_voltage or cmd_quick_stop:
                self.state = "SWITCH ON DISABLED"
            elif cmd_switch_on or cmd_enable:
                self.state = "SWITCHED ON"
        elif s == "SWITCHED ON":
            if cmd_disable_voltage or cmd_quick_stop:
                self.state = "SWITCH ON DISABLED"
            elif cmd_shutdown:
                self.state = "READY TO SWITCH ON"
            elif cmd_enable:
                self._enter_enabled()
        elif s == "OPERATION ENABLED":
            if cmd_disable_voltage:
                self._halt_motion()
                self.state = "SWITCH ON DISABLED"
            elif cmd_quick_stop:
                self.state = "QUICK STOP ACTIVE"
            elif cmd_shutdown:
                self._halt_motion()
                self.state = "READY TO SWITCH ON"
            elif cmd_switch_on:
                self._halt_motion()
                self.state = "SWITCHED ON"
            else:
                self._mode_bits(cw, rising)
        elif s == "QUICK STOP ACTIVE":
            if cmd_disable_voltage:
                self._halt_motion()
                self.state = "SWITCH ON DISABLED"
            elif cmd_enable and self.v == 0.0 and self.p(0x605A, 0, 6) in (5, 6, 7, 8):
                self._enter_enabled()
        return emcy

    def _enter_enabled(self):
        self.state = "OPERATION ENABLED"
        self.demand = self.x
        self._pp_target = None
        self._trap = None
        self._csp_seg = self._csp_next = None
        self._homing = False

    def _halt_motion(self):
        self.v = 0.0
        self.demand = self.x
        self._pp_target = None
        self._trap = None
        self._homing = False

    def _mode_bits(self, cw: int, rising: int):
        if self.mode == MODE_PP:
            if rising & 0x10:
                tgt = float(self._target) - self.encoder_offset
                if cw & 0x40:  # relative
                    tgt = (self._pp_target if self._pp_target is not None else self.x) + float(self._target)
                lo, hi = self._limits()
                self._pp_target = min(max(tgt, lo), hi)
                self._trap = None   # re-plan from the present position and speed
                self._setpoint_ack = True
            elif not cw & 0x10:
                self._setpoint_ack = False
        elif self.mode == MODE_HOMING:
            if rising & 0x10:
                self._homing, self._homing_done = True, False
                method = self.p(0x6098, 0, 37)
                if method in (35, 37):
                    self._finish_homing()
            elif not cw & 0x10:
                self._homing = False

    def _finish_homing(self):
        self.encoder_offset = self.p(0x607C, 0, 0) - self.x
        self.v = 0.0
        self.demand = self.x
        self._homing, self._homing_done, self.homed = False, True, True

    def sync(self, now_s: float) -> None:
        """A SYNC arrived at ``now_s``: CSP latches the target, and interpolates towards it over the
        drive's next cycle, which starts at the PLL's instant for this SYNC (SYNC_PLL_GAIN)."""
        T_prev = self._csp_period
        if self._last_sync is not None:
            measured = now_s - self._last_sync
            configured = self.p(0x1006, 0, 0) * 1e-6
            self._csp_period = configured if configured > 0 else max(measured, 1e-3)
        self._last_sync = now_s
        T = self._csp_period
        expected = None if self._cycle_t is None else self._cycle_t + T_prev
        if expected is None or abs(now_s - expected) > SYNC_PLL_RELOCK * T:
            self._cycle_t = now_s
        else:
            self._cycle_t = expected + SYNC_PLL_GAIN * (now_s - expected)
        if self.state == "OPERATION ENABLED" and self.mode == MODE_CSP:
            lo, hi = self._limits()
            tgt = min(max(float(self._target) - self.encoder_offset, lo), hi)
            t0 = self._cycle_t
            if self._csp_next is not None:      # a SYNC before the last one's cycle began
                self._csp_seg, self._csp_next = self._csp_next, None
            start = self._csp_at(self._csp_seg, t0)[0] if self._csp_seg is not None else self.demand
            seg = (start, tgt, t0)
            if t0 > self._now and self._csp_seg is not None:
                self._csp_next = seg
            else:
                self._csp_seg = seg

    def _csp_at(self, seg: tuple[float, float, float], t: float) -> tuple[float, float]:
        """Set-point and feed-forward velocity of an interpolation segment at ``t`` (counts, counts/s)."""
        a, b, t0 = seg
        T = self._csp_period
        frac = max(0.0, (t - t0) / T)
        if frac < 1.0 + CSP_EXTRAPOLATE_PERIODS:      # past 1: extrapolated, its SYNC is late
            return a + (b - a) * frac, (b - a) / T
        return a + (b - a) * (1.0 + CSP_EXTRAPOLATE_PERIODS), 0.0

    def abort_connection(self, code: int, register: int) -> list[tuple[int, int]]:
        """A lost connection (a consumed heartbeat), as 0x6007 says: 0 nothing, 1 a fault (the fault
        reaction of 0x605E), 2 disable voltage, 3 quick stop (0x605A's ramp); the EMCY unless 0."""
        option = self.p(0x6007, 0, 1)
        if option == 1:
            return self.inject_fault(code, register)
        if option == 2 and self.state not in ("FAULT", "FAULT REACTION ACTIVE"):
            self.state = "SWITCH ON DISABLED"
        elif option == 3 and self.state == "OPERATION ENABLED":
            self.state = "QUICK STOP ACTIVE"
        if option:
            self.error_code, self.error_register = code, register
        return [(code, register)] if option else []

    def inject_fault(self, code: int = EMCY_OVERCURRENT, register: int = _ER_GENERIC | _ER_CURRENT) -> list[tuple[int, int]]:
        """A drive fault: fault reaction (quick-stop ramp), then FAULT; returns the EMCY to send."""
        if self.state in ("FAULT", "FAULT REACTION ACTIVE"):
            return []
        self.error_code, self.error_register = code, register
        self.state = "FAULT REACTION ACTIVE"
        self._pp_target = None
        self._trap = None
        self._homing = False
        return [(code, register)]

    # ------------------------------------------------------------ motion
    @property
    def sync_time_s(self) -> float | None:
        """When the last SYNC latched (the model's clock, s; None before any)."""
        return self._last_sync

    @property
    def cycle_time_s(self) -> float | None:
        """Where the drive's interpolation cycle for the last SYNC began (its PLL; None before any)."""
        return self._cycle_t

    @property
    def time_s(self) -> float:
        """The time the model has been advanced to (its clock, s)."""
        return self._now

    def advance_to(self, now_s: float) -> list[tuple[int, int]]:
        dt = now_s - self._now
        self._now = now_s
        return self.step(dt) if dt > 0 else []

    def step(self, dt_s: float) -> list[tuple[int, int]]:
        """Advance the axis by dt_s seconds; returns EMCY frames to send."""
        emcy = []
        n = max(1, int(math.ceil(dt_s / _SUBSTEP_S)))
        h = dt_s / n
        t = self._now - dt_s
        for _ in range(n):
            t += h
            emcy += self._substep(h, t)
        return emcy

    def _ramp_to_zero(self, h: float, decel: float):
        dv = decel * h
        self.v = 0.0 if abs(self.v) <= dv else self.v - math.copysign(dv, self.v)

    def _substep(self, h: float, t: float) -> list[tuple[int, int]]:
        s = self.state
        vmax = float(self.p(0x607F, 0, 1e5))
        if s == "FAULT REACTION ACTIVE" and self.p(0x605E, 0, 2) == 0:
            self.state = "FAULT"         # 0x605E 0: power off at once, no ramp (a real axis coasts, a heave screw may fall)
            return []
        if s in ("QUICK STOP ACTIVE", "FAULT REACTION ACTIVE"):
            # 0x605E 1: the profile deceleration (0x6084); otherwise the quick-stop one (0x6085)
            slow = s == "FAULT REACTION ACTIVE" and self.p(0x605E, 0, 2) == 1
            self._ramp_to_zero(h, float(self.p(0x6084 if slow else 0x6085, 0, 1e5)))
            self.demand += self.v * h
            if not self.stalled:
                self.x = self.demand
            if self.v == 0.0:
                if s == "FAULT REACTION ACTIVE":
                    self.state = "FAULT"
                elif self.p(0x605A, 0, 6) in (1, 2, 3, 4):
                    self.state = "SWITCH ON DISABLED"
            return []
        if s != "OPERATION ENABLED":
            self.v = 0.0
            return []
        if self.mode == MODE_PP and self._pp_target is not None:
            self._profile_step(h, self._pp_target, min(float(self.p(0x6081, 0, 1e4)), vmax))
        elif self.mode == MODE_HOMING and self._homing:
            self._homing_step(h)
        elif self.mode == MODE_CSP and self._csp_seg is not None:
            self._csp_step(h, t, vmax)
        else:
            self._ramp_to_zero(h, float(self.p(0x6084, 0, 1e5)))
            self.demand += self.v * h
        if not self.stalled:
            self.x = self.demand
        if self.mode in (MODE_PP, MODE_CSP) and abs(self.demand - self.x) > self.p(0x6065, 0, 10000):
            return self.inject_fault(EMCY_FOLLOWING_ERROR, _ER_GENERIC)
        return []

    def _profile_step(self, h: float, target: float, vprof: float):
        acc, dec = float(self.p(0x6083, 0, 1e5)), float(self.p(0x6084, 0, 1e5))
        if self._trap is None or self._trap[0] != target:
            e = target - self.demand
            sgn = 1.0 if e >= 0 else -1.0
            v0 = self.v * sgn
            if v0 < 0.0 or v0 * v0 / (2.0 * dec) > abs(e) + 1e-9:
                # moving away or too fast to stop in time: brake to rest first, plan from there
                self._ramp_to_zero(h, dec)
                self.demand += self.v * h
                return
            self._trap = (target, _Trapezoid.plan(self.demand, v0, abs(e), sgn, vprof, acc, dec), 0.0)
        tgt, trap, t = self._trap
        t += h
        self.demand, self.v = trap.at(t)
        self._trap = (tgt, trap, t)
        if t >= trap.duration:
            self.demand, self.v = target, 0.0

    def _homing_step(self, h: float):
        method = self.p(0x6098, 0, 37)
        speed = float(self.p(0x6099, 1, 1000))
        acc = float(self.p(0x609A, 0, 1e4))
        direction = -1.0 if method == 17 else 1.0
        self.v = max(-speed, min(speed, self.v + direction * acc * h))
        self.demand += self.v * h
        self.x = self.demand if not self.stalled else self.x
        switch_hit = self.x <= 0.0 if method == 17 else self.x >= self.positive_switch
        if switch_hit:
            self.x = self.demand = 0.0 if method == 17 else self.positive_switch
            self._finish_homing()

    def _csp_step(self, h: float, t: float, vmax: float):
        if self._csp_next is not None and t >= self._csp_next[2]:
            self._csp_seg, self._csp_next = self._csp_next, None
        sp, v_ff = self._csp_at(self._csp_seg, t)
        a = float(self.p(0x6083, 0, 1e5))
        e = sp - self.demand
        # position loop: proportional near the set-point, never faster than it can brake (sqrt(2 a e)),
        # so the acceleration limit cannot make it overshoot into a limit cycle
        corr = math.copysign(min(_CSP_GAIN_PER_S * abs(e), math.sqrt(2.0 * a * abs(e))), e)
        v_des = max(-vmax, min(vmax, v_ff + corr))
        self.v += max(-a * h, min(a * h, v_des - self.v))
        self.demand += self.v * h


# values the model owns, served to SDO reads and TPDOs
_LIVE = {0x6041: "statusword", 0x6064: "position_actual", 0x606C: "velocity_actual", 0x60F4: "following_error"}


class CiA402Emulator:
    """One emulated drive on a canopen Network (its own python-can bus, e.g. ``virtual``).

    Call :meth:`boot` once the network is connected, and :meth:`advance` regularly (the
    :class:`sim.rig_emulator.SoftwareRig` thread does, or :meth:`start_thread`).
    """

    def __init__(self, network: canopen.Network, node_id: int, *, eds: str | Path | None = None,
                 name: str = "", clock=timebase.monotonic, model: DriveModel | None = None):
        self.name = name or f"node{node_id}"
        self.network = network
        self.clock = clock
        self.node = canopen.LocalNode(node_id, str(eds or default_eds_path()))
        self.model = model or DriveModel()
        self.lock = threading.RLock()
        self.silent = False          # injected: no TPDOs any more (with stop_heartbeat: a dead drive)
        # [monotonic s, s] SYNCs handled SYNC_LATE_S or more after they were sent (the sender's
        # timestamp): this emulator's CAN handling stood still, not the drive (one per episode)
        self.sync_stalls: list[list[float]] = []
        self.frames_rpdo = 0
        self._sync_count = 0
        self._rpdo_hooked: set[int] = set()
        od = self.node.object_dictionary
        for index in (0x1006, 0x6007, 0x605A, 0x605E, 0x6065, 0x6067, 0x607C, 0x607F, 0x6081, 0x6083, 0x6084, 0x6085,
                      0x6098, 0x609A):
            self.model.params[(index, 0)] = od[index].default
        for index, sub in ((0x607D, 1), (0x607D, 2), (0x6099, 1), (0x6099, 2)):
            self.model.params[(index, sub)] = od[index][sub].default
        network.add_node(self.node)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        network.subscribe(0x80, self._on_sync)
        network.subscribe(0, self._on_nmt)
        self.model._now = clock()
        self._consumer: tuple[int, float] | None = None   # (producer node id, timeout s) from 0x1016:1
        self._producer_seen: float | None = None
        self._last_advance: float | None = None
        self._grace_until = 0.0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # ------------------------------------------------------------ lifecycle
    def boot(self) -> None:
        """Power on: boot-up frame, PRE-OPERATIONAL, heartbeat producer as configured in 0x1017."""
        self.node.nmt.send_command(0x81)
        self.node.nmt.send_command(0x80)

    def start_thread(self, tick_s: float = 0.002) -> None:
        def run():
            ticker = timebase.Ticker(tick_s)
            with timebase.participant(f"emu-{self.name}"):
                while not self._stop.is_set():
                    ticker.wait()
                    self.advance()
        self._thread = threading.Thread(target=run, name=f"emu-{self.name}", daemon=True)
        timebase.start(self._thread)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        self.node.nmt.stop_heartbeat()
        for m in self.node.tpdo.map.values():
            m.stop()

    def advance(self) -> None:
        now = self.clock()
        with self.lock:   # EMCY out before any TPDO can show the new state, as a drive does
            emcy = self.model.advance_to(now)
            emcy += self._check_consumer(now)
            self._send_emcy(emcy)

    def _check_consumer(self, now: float) -> list[tuple[int, int]]:
        """Heartbeat consumer (0x1016): monitoring starts with the first heartbeat; a late one is
        a communication fault (EMCY 0x8130) with the fault reaction (quick-stop ramp, then FAULT).
        After a stall of this emulator's own thread, it looks again a little later."""
        last, self._last_advance = self._last_advance, now
        if last is not None and now - last > 0.03:
            self._grace_until = now + 0.02
        if self._consumer is None or self._producer_seen is None or now < self._grace_until:
            return []
        if self.node.nmt.state == "OPERATIONAL" and now - self._producer_seen > self._consumer[1]:
            self._producer_seen = None   # one event per loss
            return self.model.abort_connection(EMCY_HEARTBEAT, _ER_GENERIC | _ER_COMMUNICATION)
        return []

    def _note_late_sync(self, sent_s: float) -> None:
        late_s, now = _sent_ago_s(sent_s), self.clock()
        if late_s < SYNC_LATE_S:     # also a frame without a sender's stamp (_sent_ago_s: 0)
            return
        last = self.sync_stalls[-1] if self.sync_stalls else None
        if last is not None and now - last[0] <= last[1] + SYNC_LATE_S:
            last[1] = max(last[1], late_s)    # the same stand-still: its queued SYNCs
        else:
            self.sync_stalls.append([now - late_s, late_s])
            del self.sync_stalls[:-50]

    def _on_producer_heartbeat(self, can_id, data, timestamp):
        self._producer_seen = self.clock()

    # ------------------------------------------------------------ faults to inject
    def inject_emcy(self, code: int = EMCY_OVERCURRENT) -> None:
        """A drive fault with its EMCY frame (default 0x2310, over-current)."""
        with self.lock:
            emcy = self.model.advance_to(self.clock())
            emcy += self.model.inject_fault(code)
            self._send_emcy(emcy)

    def stop_heartbeat(self) -> None:
        """The drive's heartbeat stops (as when its CAN controller or supply dies)."""
        self.node.nmt.stop_heartbeat()

    def stall(self) -> None:
        """The axis stops following its demand (a jam): a following-error fault follows."""
        with self.lock:
            self.model.stalled = True

    # ------------------------------------------------------------ CANopen side
    def _send_emcy(self, emcy):
        for code, register in emcy:
            if not self.silent:
                self.node.emcy.send(code, register)

    def _on_read(self, index, subindex, od):
        with self.lock:
            m = self.model
            if index in _LIVE:
                return getattr(m, _LIVE[index])
            if index == 0x6061:
                return m.mode
            if index == 0x6062:
                return int(round(m.demand + m.encoder_offset))
            if index == 0x603F:
                return m.error_code
            if index == 0x1001:
                return m.error_register
            if index == 0x2000:
                return int(m.homed)
            if index == 0x6060:
                return m.mode
        return None

    def _on_write(self, index, subindex, od, data):
        if index in _LIVE or index in (0x6061, 0x6062, 0x603F, 0x1001, 0x2000):
            return
        value = od.decode_raw(data)
        if index == 0x1016 and subindex == 1:
            self._set_consumer(int(value))
            return
        with self.lock:
            # a fault that the catch-up finds (a following error) sends its EMCY here, before any
            # TPDO shows the new state (it was dropped, and the rig saw only the state change)
            emcy = self.model.advance_to(self.clock())
            emcy += self.model.write(index, subindex, value)
            self._send_emcy(emcy)

    def _set_consumer(self, value: int) -> None:
        if self._consumer is not None:
            self.network.unsubscribe(0x700 + self._consumer[0], self._on_producer_heartbeat)
        node, ms = (value >> 16) & 0x7F, value & 0xFFFF
        with self.lock:
            self._consumer = (node, ms / 1000.0) if node and ms else None
            self._producer_seen = None
        if self._consumer is not None:
            self.network.subscribe(0x700 + node, self._on_producer_heartbeat)

    def _on_nmt(self, can_id, data, timestamp):
        cmd, node_id = data[0], data[1]
        if node_id not in (0, self.node.id):
            return
        if cmd == 0x01:  # start: take the PDO configuration the master wrote
            self.node.rpdo.read()
            self.node.tpdo.read()
            for no, m in self.node.rpdo.map.items():
                if m.enabled and no not in self._rpdo_hooked:
                    m.add_callback(self._on_rpdo)
                    self._rpdo_hooked.add(no)
        elif cmd in (0x81, 0x82):  # reset: boot again
            self.boot()

    def _on_rpdo(self, pdo_map):
        if self.node.nmt.state != "OPERATIONAL":
            return
        self.frames_rpdo += 1
        # the whole PDO is one command: targets and mode first, the controlword acts on them
        for var in sorted((v for v in pdo_map.map if v.length), key=lambda v: v.index == 0x6040):
            self.node.set_data(var.index, var.subindex, bytes(var.get_data()))

    def _on_sync(self, can_id, data, timestamp):
        self._note_late_sync(timestamp)
        if self.node.nmt.state != "OPERATIONAL":
            return
        self._sync_count += 1
        with self.lock:
            now = self.clock()
            late = _sent_ago_s(timestamp)   # measured here, after the lock: the handling's own instant
            emcy = self.model.advance_to(now)
            self.model.sync(now - late if 0.0 < late <= SYNC_BACKDATE_MAX_S else now)
            self._send_emcy(emcy)
        if self.silent:
            return
        for m in self.node.tpdo.map.values():
            if m.enabled and m.trans_type is not None and 1 <= m.trans_type <= 240 \
                    and self._sync_count % m.trans_type == 0:
                with self.lock:  # one consistent sample of the drive per TPDO
                    for var in m.map:
                        if var.length:
                            var.set_data(self.node.get_data(var.index, var.subindex))
                m.transmit()
