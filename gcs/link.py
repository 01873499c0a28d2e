"""The ground station's MAVLink 2 link to one vehicle (PX4 or ArduPilot), over pymavlink.

:class:`VehicleLink` owns one pymavlink connection and is single-threaded by design (pymavlink is
not thread-safe): its owner, the 100 Hz loop, calls :meth:`VehicleLink.poll` every tick. ``poll``
never blocks: it drains what is pending, updates :attr:`VehicleLink.telemetry` (a frozen snapshot)
and sends the GCS HEARTBEAT at 1 Hz. The blocking helpers (``wait_heartbeat``, ``arm``,
``set_mode``, ``read_params``, ...) are for the preflight phase only; each loops on ``poll`` with
a bounded timeout, and arm/disarm/mode changes are confirmed from the vehicle's HEARTBEAT (armed
flag, custom mode), never from COMMAND_ACK alone.

Everything here is MAVLink's frames: world NED, body FRD; the frames module converts from the
project's ENU/FLU before anything reaches this module.

Mode names passed to :meth:`VehicleLink.set_mode` / :meth:`VehicleLink.request_mode`:

=========  ===============  ======================================================================
name       PX4              ArduPilot Copter
=========  ===============  ======================================================================
offboard   OFFBOARD         GUIDED_NOGPS (takes SET_ATTITUDE_TARGET without a position estimate)
hold       AUTO.LOITER      LOITER: holds position on the EKF's estimate, which the forwarded mocap
                            ODOMETRY gives it (ALT_HOLD would drift sideways with no pilot)
land       AUTO.LAND        LAND
=========  ===============  ======================================================================
"""

from __future__ import annotations

import math
import os
import re
import socket
import struct
from dataclasses import dataclass, field

import numpy as np
import timebase
from timebase import faults

os.environ.setdefault("MAVLINK20", "1")   # before pymavlink is imported anywhere: MAVLink 2 framing
from pymavlink import mavutil  # noqa: E402

import frames  # noqa: E402
from gcs.modes import APM_COPTER, PX4_AUTO_SUB, PX4_MAIN, apm_mode_name, px4_custom_mode, px4_mode_name  # noqa: E402,F401

if getattr(mavutil, "current_dialect", None) != "ardupilotmega" or "v20" not in mavutil.mavlink.__name__:
    mavutil.set_dialect("ardupilotmega")   # a superset of common, with Copter's enums
M = mavutil.mavlink

FORCE_MAGIC = 21196                       # MAV_CMD_COMPONENT_ARM_DISARM param2: force
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511

# what set_mode(name) asks for: PX4 (main, sub), ArduPilot custom mode number
PX4_TARGETS = {"offboard": (PX4_MAIN["OFFBOARD"], 0), "hold": (PX4_MAIN["AUTO"], PX4_AUTO_SUB["LOITER"]),
               "land": (PX4_MAIN["AUTO"], PX4_AUTO_SUB["LAND"])}
APM_TARGETS = {"offboard": APM_COPTER["GUIDED_NOGPS"], "hold": APM_COPTER["LOITER"], "land": APM_COPTER["LAND"]}

LANDED_STATES = {0: "undefined", 1: "on_ground", 2: "in_air", 3: "takeoff", 4: "landing"}

# PARAM_VALUE types whose value PX4 sends byte-for-byte in the float field (ArduPilot casts)
_INT_PARAM_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}

_SERIAL_RE = re.compile(r"^(/dev/\S+|COM\d+)$")


class LinkError(RuntimeError):
    """A bad URL or key, or a vehicle that did not do what it was asked; str() is the one-line message."""


def decode_param_value(autopilot: str | None, value: float, param_type: int) -> float:
    """A PARAM_VALUE's value as a number: PX4 puts integer params byte-wise into the float
    (so INT32 4 arrives as 5.6e-45); ArduPilot sends them cast to float."""
    fmt = _INT_PARAM_FORMATS.get(int(param_type))
    if autopilot != "px4" or fmt is None:
        return float(value)
    raw = struct.pack("<f", float(value))
    return float(struct.unpack(fmt, raw[:struct.calcsize(fmt)])[0])


def encode_param_value(autopilot: str | None, value: float, param_type: int) -> float:
    """Inverse of :func:`decode_param_value`: what goes into PARAM_SET.param_value."""
    fmt = _INT_PARAM_FORMATS.get(int(param_type))
    if autopilot != "px4" or fmt is None:
        return float(value)
    raw = struct.pack(fmt, int(round(value))).ljust(4, b"\x00")
    return float(struct.unpack("<f", raw)[0])


def load_signing_key(path) -> bytes:
    """The 32-byte MAVLink 2 signing key in ``path``: 32 raw bytes, or 64 hex characters."""
    try:
        with open(path, "rb") as f:
            data = f.read(4096)
    except OSError as exc:
        raise LinkError(f"signing key {str(path)!r}: cannot read ({exc.strerror or exc})") from None
    if len(data) == 32:
        return data
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise LinkError(f"signing key {str(path)!r}: expected 32 raw bytes or 64 hex characters, found {len(data)} bytes")


def parse_link_url(url) -> tuple[str, str]:
    """``(kind, url)`` for a valid URL, kind one of udpin, udpout, tcp, serial; else LinkError."""
    expected = ("expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device "
                "such as /dev/ttyACM0 (with baud=)")
    if not isinstance(url, str) or not url.strip():
        raise LinkError(f"mavlink url {url!r}: {expected}")
    url = url.strip()
    if _SERIAL_RE.match(url):
        return "serial", url
    kind, _, rest = url.partition(":")
    if kind not in ("udpin", "udpout", "tcp"):
        raise LinkError(f"mavlink url {url!r}: {expected}")
    host, _, port = rest.rpartition(":")
    lowest = 0 if kind == "udpin" else 1    # udpin may bind an ephemeral port
    if not host or not port.isdigit() or not lowest <= int(port) <= 65535:
        raise LinkError(f"mavlink url {url!r}: expected HOST:PORT after {kind}: with a port {lowest}-65535")
    return kind, url


@dataclass(frozen=True)
class StatusText:
    t_ns: int
    severity: int
    text: str


@dataclass(frozen=True)
class Telemetry:
    """What the link knows of the vehicle at ``t_ns`` (the clock of the last poll).

    Times are the link's clock (ns); positions world NED (m), velocities NED (m/s), attitude
    q_ned_frd (w, x, y, z), body rates FRD (rad/s). ``None``: not received yet.
    """

    t_ns: int = 0
    heartbeat_t_ns: int | None = None
    heartbeat_age_s: float = math.inf
    rx_last_t_ns: int | None = None       # the newest message of any kind from the vehicle
    link_age_s: float = math.inf          # ... and its age
    heartbeats: int = 0
    system_id: int | None = None
    component_id: int | None = None
    autopilot: str | None = None          # "px4" or "ardupilot"
    armed: bool = False
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    mode: str = ""
    landed_state: str = "undefined"
    p_ned_m: tuple | None = None
    v_ned_mps: tuple | None = None
    local_position_t_ns: int | None = None
    local_position_time_boot_ms: int | None = None
    q_ned_frd: tuple | None = None
    body_rate_frd_radps: tuple | None = None
    attitude_t_ns: int | None = None
    attitude_time_boot_ms: int | None = None
    battery_voltage_v: float | None = None
    battery_remaining_pct: float | None = None   # SYS_STATUS battery_remaining; None: not reported (-1)
    statustexts: tuple = ()               # the last StatusText entries, oldest first
    acks: dict = field(default_factory=dict)   # command -> (result, t_ns, n) of its last COMMAND_ACK (n: ACKs received so far)
    rx_counts: dict = field(default_factory=dict)
    tx_counts: dict = field(default_factory=dict)
    rx_total: int = 0
    tx_total: int = 0
    rx_bad: int = 0                       # BAD_DATA: corrupt, or refused for its signature
    rx_rejected_signature: int = 0
    rx_other_systems: int = 0             # messages from systems other than the vehicle


class VehicleLink:
    """One MAVLink 2 connection to one vehicle; see the module docstring.

    ``url``: ``udpin:HOST:PORT`` (listen; answers whoever spoke last), ``udpout:HOST:PORT``,
    ``tcp:HOST:PORT`` or a serial device (``/dev/ttyACM0``) with ``baud``. ``signing_key``: 32
    bytes; when set, outgoing messages are signed and unsigned or wrongly signed ones are refused.
    ``on_message(direction, msg, t_ns)`` is called with "rx" / "tx" for every message (the
    flight recorder writes the .tlog from it). ``clock_ns`` is a monotonic clock (ns).
    """

    def __init__(self, url: str, *, baud: int = 57600, signing_key: bytes | None = None,
                 source_system: int = 255, source_component: int = 190, clock_ns=timebase.monotonic_ns,
                 on_message=None, sleep=timebase.sleep_poll, heartbeat_period_s: float = 1.0, keep_statustexts: int = 20):
        kind, url = parse_link_url(url)
        if signing_key is not None and (not isinstance(signing_key, (bytes, bytearray)) or len(signing_key) != 32):
            found = f"{len(signing_key)} bytes" if isinstance(signing_key, (bytes, bytearray)) else type(signing_key).__name__
            raise LinkError(f"signing key: expected 32 bytes, found {found}")
        if kind == "serial" and (not isinstance(baud, int) or baud <= 0):
            raise LinkError(f"mavlink url {url!r}: expected a positive integer baud, found {baud!r}")
        self.url = url
        self.kind = kind
        self.clock_ns = clock_ns
        self.sleep = sleep
        self.on_message = on_message
        self.heartbeat_period_ns = int(heartbeat_period_s * 1e9)
        self.keep_statustexts = keep_statustexts
        try:
            if kind == "serial":
                self.conn = mavutil.mavlink_connection(url, baud=baud, source_system=source_system,
                                                       source_component=source_component)
            else:
                self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                                       source_component=source_component)
        except OSError as exc:
            raise LinkError(f"mavlink url {url!r}: cannot open ({exc.strerror or exc})") from None
        except Exception as exc:  # pymavlink raises bare Exceptions for some device errors
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise LinkError(f"mavlink url {url!r}: cannot open ({why})") from None
        if isinstance(getattr(self.conn, "port", None), socket.socket):
            self.conn.port = faults.wrap(self.conn.port)    # a dry run's fault injection (timebase.faults)
        self.signing = signing_key is not None
        if self.signing:
            # no allow_unsigned_callback: unsigned and wrongly signed messages come out as BAD_DATA
            self.conn.setup_signing(bytes(signing_key), sign_outgoing=True)
        self.conn.mav.set_send_callback(self._on_sent)
        self._closed = False
        # state behind the telemetry snapshot
        self._now_ns = 0
        self._next_heartbeat_ns: int | None = None
        self._tel: dict = dict(Telemetry().__dict__)
        self._tel["acks"] = {}     # command -> (result, t_ns, n): n counts every ACK this link received
        self._acks_received = 0
        self._tel["rx_counts"] = {}
        self._tel["tx_counts"] = {}
        self._statustexts: list[StatusText] = []
        self._snapshot: Telemetry | None = None
        self.params: dict[str, tuple[float, int, int]] = {}   # name -> (value, param_type, t_ns)
        self._timesync_out: dict[int, int] = {}   # ts1 sent -> when (ns)
        self._timesync_rtt_s: list[float] = []

    # ------------------------------------------------------------ basics
    @property
    def local_port(self) -> int | None:
        """The local UDP/TCP port (for udpin:...:0, the ephemeral one chosen)."""
        sock = getattr(self.conn, "port", None)
        try:
            return int(sock.getsockname()[1])
        except (AttributeError, OSError, TypeError):
            return None

    def close(self):
        if not self._closed:
            self._closed = True
            try:
                self.conn.close()
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def _on_sent(self, msg):
        t = self._tel
        name = msg.get_type()
        t["tx_total"] += 1
        t["tx_counts"][name] = t["tx_counts"].get(name, 0) + 1
        self._snapshot = None
        if self.on_message is not None:
            self.on_message("tx", msg, self.clock_ns())

    @property
    def target(self) -> tuple[int, int]:
        """(system, component) the commands go to: the vehicle's, once its HEARTBEAT was heard."""
        t = self._tel
        return (t["system_id"] or 1, t["component_id"] or 1)

    # ------------------------------------------------------------ receive
    def poll(self, now_ns: int | None = None, max_messages: int = 1000) -> int:
        """Handle every pending message (up to ``max_messages``), send the GCS HEARTBEAT when due;
        never blocks. Returns the number of messages read. ``now_ns`` (the link's clock) stamps
        them; by default the clock is read per message."""
        n = 0
        for _ in range(max_messages):
            try:
                msg = self.conn.recv_match(blocking=False)
            except (OSError, ValueError) as exc:
                raise LinkError(f"mavlink {self.url}: receive failed ({exc})") from None
            if msg is None:
                break
            n += 1
            t_ns = self.clock_ns() if now_ns is None else now_ns
            self._handle(msg, t_ns)
        now = self.clock_ns() if now_ns is None else now_ns
        self._now_ns = now
        self._snapshot = None
        if self._next_heartbeat_ns is None or now >= self._next_heartbeat_ns:
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
            # on the grid, but never a burst after a stall
            nxt = (self._next_heartbeat_ns or now) + self.heartbeat_period_ns
            self._next_heartbeat_ns = nxt if nxt > now else now + self.heartbeat_period_ns
        return n

    def _handle(self, msg, t_ns: int):
        t = self._tel
        kind = msg.get_type()
        if kind == "BAD_DATA":
            t["rx_bad"] += 1
            if "signature" in str(getattr(msg, "reason", "")).lower():
                t["rx_rejected_signature"] += 1
            return
        t["rx_total"] += 1
        t["rx_counts"][kind] = t["rx_counts"].get(kind, 0) + 1
        if self.on_message is not None:
            self.on_message("rx", msg, t_ns)
        src = msg.get_srcSystem()
        if src == t["system_id"]:
            t["rx_last_t_ns"] = t_ns
        if kind == "TIMESYNC" and msg.tc1 != 0 and msg.ts1 in self._timesync_out:
            # an answer to ours (tc1: the vehicle's clock; ts1: ours, echoed): one round trip
            self._timesync_rtt_s.append((t_ns - self._timesync_out.pop(msg.ts1)) * 1e-9)
        if kind == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                if t["system_id"] is None or src != t["system_id"]:
                    t["rx_other_systems"] += 1
                return                            # another GCS, or a peripheral: not the vehicle
            if t["system_id"] is None:
                t["system_id"], t["component_id"] = src, msg.get_srcComponent()
            if src != t["system_id"] or msg.get_srcComponent() != t["component_id"]:
                t["rx_other_systems"] += 1
                return
            t["heartbeat_t_ns"] = t_ns
            t["heartbeats"] += 1
            if msg.autopilot == M.MAV_AUTOPILOT_PX4:
                t["autopilot"] = "px4"
            elif msg.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
                t["autopilot"] = "ardupilot"
            t["base_mode"] = int(msg.base_mode)
            t["custom_mode"] = int(msg.custom_mode)
            t["system_status"] = int(msg.system_status)
            t["armed"] = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            t["mode"] = self.mode_name(t["custom_mode"])
            return
        if t["system_id"] is not None and src != t["system_id"]:
            t["rx_other_systems"] += 1
            return
        if kind == "LOCAL_POSITION_NED":
            t["p_ned_m"] = (float(msg.x), float(msg.y), float(msg.z))
            t["v_ned_mps"] = (float(msg.vx), float(msg.vy), float(msg.vz))
            t["local_position_t_ns"] = t_ns
            t["local_position_time_boot_ms"] = int(msg.time_boot_ms)
        elif kind == "ATTITUDE_QUATERNION":
            t["q_ned_frd"] = (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4))
            t["body_rate_frd_radps"] = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))
            t["attitude_t_ns"] = t_ns
            t["attitude_time_boot_ms"] = int(msg.time_boot_ms)
        elif kind == "EXTENDED_SYS_STATE":
            t["landed_state"] = LANDED_STATES.get(int(msg.landed_state), "undefined")
        elif kind == "SYS_STATUS":
            mv = int(msg.voltage_battery)
            t["battery_voltage_v"] = None if mv == 0xFFFF else mv / 1000.0
            r = int(msg.battery_remaining)
            t["battery_remaining_pct"] = None if r < 0 else float(r)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
            self._statustexts.append(StatusText(t_ns, int(msg.severity), text.rstrip("\x00")))
            del self._statustexts[:-self.keep_statustexts]
        elif kind == "COMMAND_ACK":
            self._acks_received += 1
            t["acks"][int(msg.command)] = (int(msg.result), t_ns, self._acks_received)
        elif kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else bytes(msg.param_id).decode("ascii", "replace")
            name = name.rstrip("\x00")
            self.params[name] = (decode_param_value(t["autopilot"], msg.param_value, msg.param_type),
                                 int(msg.param_type), t_ns)

    @property
    def telemetry(self) -> Telemetry:
        """A frozen snapshot of what is known now (rebuilt after each poll or send)."""
        if self._snapshot is None:
            d = dict(self._tel)
            hb = d["heartbeat_t_ns"]
            d["t_ns"] = self._now_ns
            d["heartbeat_age_s"] = math.inf if hb is None else max(0.0, (self._now_ns - hb) * 1e-9)
            rx = d["rx_last_t_ns"]
            d["link_age_s"] = math.inf if rx is None else max(0.0, (self._now_ns - rx) * 1e-9)
            d["statustexts"] = tuple(self._statustexts)
            d["acks"] = dict(d["acks"])
            d["rx_counts"] = dict(d["rx_counts"])
            d["tx_counts"] = dict(d["tx_counts"])
            self._snapshot = Telemetry(**d)
        return self._snapshot

    def mode_name(self, custom_mode: int) -> str:
        ap = self._tel["autopilot"]
        if ap == "px4":
            return px4_mode_name(custom_mode)
        if ap == "ardupilot":
            return apm_mode_name(custom_mode)
        return f"CUSTOM{int(custom_mode)}"

    # ------------------------------------------------------------ modes
    def _mode_request(self, name: str, what: str):
        """(DO_SET_MODE params, predicate on custom_mode, the autopilot's name for it)."""
        ap = self._tel["autopilot"]
        if ap is None:
            raise LinkError(f"{what} {name!r}: no HEARTBEAT from the vehicle yet, autopilot unknown")
        targets = PX4_TARGETS if ap == "px4" else APM_TARGETS
        if name not in targets:
            raise LinkError(f"{what} {name!r}: expected one of {', '.join(targets)}")
        flag = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if ap == "px4":
            main, sub = targets[name]

            def ok(cm, main=main, sub=sub):
                return (cm >> 16) & 0xFF == main and (main != 4 or (cm >> 24) & 0xFF == sub)
            return [flag, float(main), float(sub)], ok, px4_mode_name(px4_custom_mode(main, sub))
        mode = targets[name]
        return [flag, float(mode)], (lambda cm, mode=mode: cm == mode), apm_mode_name(mode)

    def in_mode(self, name: str) -> bool:
        """True if the last HEARTBEAT shows the mode ``name`` (offboard, hold, land)."""
        try:
            _, ok, _ = self._mode_request(name, "in_mode")
        except LinkError:
            return False
        return self._tel["heartbeat_t_ns"] is not None and ok(self._tel["custom_mode"])

    def request_mode(self, name: str, confirmation: int = 0):
        """Send DO_SET_MODE for ``name`` (offboard, hold, land) and return; check ``in_mode``.
        ``confirmation``: 0 the first time, then the number of the retry (MAVLink's COMMAND_LONG)."""
        params, _, _ = self._mode_request(name, "request_mode")
        self._send_command(MAV_CMD_DO_SET_MODE, params, confirmation)

    def request_disarm(self, force: bool = False, confirmation: int = 0):
        """Send the disarm command and return; check ``telemetry.armed``."""
        self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, [0.0, float(FORCE_MAGIC) if force else 0.0], confirmation)

    def request_arm(self, force: bool = False, confirmation: int = 0):
        self._send_command(MAV_CMD_COMPONENT_ARM_DISARM, [1.0, float(FORCE_MAGIC) if force else 0.0], confirmation)

    # ------------------------------------------------------------ commands
    def _send_command(self, command: int, params, confirmation: int = 0):
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        ts, tc = self.target
        self.conn.mav.command_long_send(ts, tc, command, confirmation, *p)

    def _wait(self, done, timeout_s: float, while_waiting=None, step_s: float = 0.002):
        """Poll until ``done()`` is true or ``timeout_s`` passes; returns done()'s last value.
        Bounded in iterations too, so a clock that stands still cannot hang it."""
        end = self.clock_ns() + int(timeout_s * 1e9)
        for _ in range(int(timeout_s / step_s) * 4 + 100):
            self.poll()
            r = done()
            if r:
                return r
            if self.clock_ns() >= end:
                break
            if while_waiting is not None:
                while_waiting()
            self.sleep(step_s)
        return done()

    def command(self, command: int, params, *, timeout_s: float = 3.0, what: str | None = None,
                retry_s: float = 1.0, while_waiting=None) -> int:
        """COMMAND_LONG, resent every ``retry_s`` until a COMMAND_ACK comes; returns its result.
        A result other than ACCEPTED (or a timeout) raises LinkError naming the command."""
        what = what or _enum_name("MAV_CMD", command)
        t_sent = self.clock_ns()
        # an ACK counts when it arrived after this send: by count, not by time, because on a
        # lockstep clock the last command's ACK may carry the very instant this one is sent at
        n_sent = self._acks_received
        self._send_command(command, params)
        state = {"sent": t_sent, "confirmation": 0}

        def acked():
            ack = self._tel["acks"].get(command)
            fresh = ack is not None and ack[2] > n_sent
            if fresh and ack[0] != M.MAV_RESULT_IN_PROGRESS:
                return ack
            now = self.clock_ns()
            if not fresh:
                if now - state["sent"] >= retry_s * 1e9 and state["confirmation"] < 255:
                    state["confirmation"] += 1
                    state["sent"] = now
                    self._send_command(command, params, state["confirmation"])
            return None
        ack = self._wait(acked, timeout_s, while_waiting)
        if not ack:
            raise LinkError(f"{what}: no COMMAND_ACK from the vehicle within {timeout_s:g} s")
        if ack[0] != M.MAV_RESULT_ACCEPTED:
            raise LinkError(f"{what}: the vehicle answered {_enum_name('MAV_RESULT', ack[0])}")
        return ack[0]

    def _confirmed(self, command: int, params, ok, timeout_s: float, what: str, shows, while_waiting=None):
        """Send ``command``; done when it is ACCEPTED and a HEARTBEAT received after sending shows ``ok``."""
        t0 = self.clock_ns()
        end_ns = t0 + int(timeout_s * 1e9)
        self.command(command, params, timeout_s=timeout_s, what=what, while_waiting=while_waiting)
        left_s = max(0.0, (end_ns - self.clock_ns()) * 1e-9)
        seen = self._wait(lambda: self._tel["heartbeat_t_ns"] is not None and self._tel["heartbeat_t_ns"] > t0
                          and ok(self._tel), left_s, while_waiting)
        if not seen:
            raise LinkError(f"{what}: COMMAND_ACK ACCEPTED but the HEARTBEAT still shows {shows(self._tel)} "
                            f"after {timeout_s:g} s")
        return self.telemetry

    def wait_telemetry(self, predicate, timeout_s: float) -> Telemetry:
        """Poll until ``predicate(telemetry)`` holds or ``timeout_s`` passes; the last snapshot."""
        self._wait(lambda: predicate(self.telemetry), timeout_s)
        return self.telemetry

    def wait_heartbeat(self, timeout_s: float = 5.0) -> Telemetry:
        """Wait for a HEARTBEAT from the vehicle received after this call; returns the telemetry."""
        t0 = self.clock_ns()
        hb = self._wait(lambda: self._tel["heartbeat_t_ns"] is not None and self._tel["heartbeat_t_ns"] >= t0,
                        timeout_s)
        if not hb:
            raise LinkError(f"no HEARTBEAT from a vehicle on {self.url} within {timeout_s:g} s")
        return self.telemetry

    def arm(self, timeout_s: float = 5.0, *, force: bool = False, while_waiting=None) -> Telemetry:
        """Arm, confirmed by the armed flag of the vehicle's HEARTBEAT."""
        return self._confirmed(MAV_CMD_COMPONENT_ARM_DISARM, [1.0, float(FORCE_MAGIC) if force else 0.0],
                               lambda t: t["armed"], timeout_s, "arm", lambda t: "disarmed", while_waiting)

    def disarm(self, force: bool = False, timeout_s: float = 5.0, *, while_waiting=None) -> Telemetry:
        """Disarm (``force``: also in the air), confirmed by the vehicle's HEARTBEAT."""
        return self._confirmed(MAV_CMD_COMPONENT_ARM_DISARM, [0.0, float(FORCE_MAGIC) if force else 0.0],
                               lambda t: not t["armed"], timeout_s, "disarm" + (" (forced)" if force else ""),
                               lambda t: "armed", while_waiting)

    def set_mode(self, name: str, timeout_s: float = 5.0, *, while_waiting=None) -> Telemetry:
        """Switch to ``name`` (offboard, hold, land), confirmed by the HEARTBEAT's custom mode.

        ``while_waiting()`` is called between polls (e.g. to keep streaming setpoints, which
        OFFBOARD needs while the HEARTBEAT is awaited)."""
        params, ok, target = self._mode_request(name, "set_mode")
        return self._confirmed(MAV_CMD_DO_SET_MODE, params, lambda t: ok(t["custom_mode"]), timeout_s,
                               f"DO_SET_MODE {target}", lambda t: t["mode"], while_waiting)

    def request_message_intervals(self, rates_hz: dict, timeout_s: float = 3.0) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each ``{MESSAGE_NAME: hz}`` (hz <= 0: stop it), one
        after the other (an ACK names only the command); a refusal raises LinkError."""
        for name, hz in rates_hz.items():
            msgid = getattr(M, f"MAVLINK_MSG_ID_{str(name).upper()}", None)
            if msgid is None:
                raise LinkError(f"request_message_intervals: unknown message {name!r}")
            interval_us = 1e6 / float(hz) if float(hz) > 0 else -1.0
            self.command(MAV_CMD_SET_MESSAGE_INTERVAL, [float(msgid), interval_us], timeout_s=timeout_s,
                         what=f"SET_MESSAGE_INTERVAL {name} {float(hz):g} Hz")

    # ------------------------------------------------------------ parameters
    def measure_round_trip(self, samples: int = 10, spacing_s: float = 0.05, timeout_s: float = 1.0) -> list[float]:
        """Round trips (s) of ``samples`` TIMESYNC requests ``spacing_s`` apart, as PX4 and ArduPilot
        answer them (tc1 their clock, ts1 ours echoed); a request unanswered within ``timeout_s``
        counts as lost (absent from the list)."""
        self._timesync_rtt_s = []
        self._timesync_out = {}
        for i in range(samples):
            ts1 = int(self.clock_ns()) + i      # distinct even on a clock that stood still
            self._timesync_out[ts1] = self.clock_ns()
            self.conn.mav.timesync_send(0, ts1)
            self._wait(lambda: False, spacing_s)
        self._wait(lambda: not self._timesync_out or all(self.clock_ns() - t > timeout_s * 1e9
                                                         for t in self._timesync_out.values()), timeout_s)
        self._timesync_out = {}
        return list(self._timesync_rtt_s)

    def read_params(self, names, timeout_s: float = 3.0, *, retry_s: float = 0.5) -> dict:
        """``{name: value}`` of the parameters that answered PARAM_REQUEST_READ within ``timeout_s``
        (requests for the missing ones are resent every ``retry_s``); absent names did not answer."""
        names = [str(n) for n in names]
        t0 = self.clock_ns()
        state = {"sent": t0}

        def request(missing):
            ts, tc = self.target
            for n in missing:
                self.conn.mav.param_request_read_send(ts, tc, n.encode("ascii"), -1)

        def fresh():
            return [n for n in names if n not in self.params or self.params[n][2] < t0]

        request(names)

        def done():
            missing = fresh()
            if not missing:
                return True
            now = self.clock_ns()
            if now - state["sent"] >= retry_s * 1e9:
                state["sent"] = now
                request(missing)
            return False
        self._wait(done, timeout_s)
        return {n: self.params[n][0] for n in names if n in self.params and self.params[n][2] >= t0}

    def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> float:
        """PARAM_SET, confirmed by the PARAM_VALUE echo; returns the value the vehicle reports."""
        if name not in self.params:
            self.read_params([name], timeout_s=min(timeout_s, 2.0))
        ptype = self.params[name][1] if name in self.params else M.MAV_PARAM_TYPE_REAL32
        ap = self._tel["autopilot"]
        t0 = self.clock_ns()
        ts, tc = self.target
        wire = encode_param_value(ap, value, ptype)
        self.conn.mav.param_set_send(ts, tc, name.encode("ascii"), wire, ptype)
        state = {"sent": t0}

        def done():
            p = self.params.get(name)
            if p is not None and p[2] >= t0 and math.isclose(p[0], float(value), rel_tol=1e-6, abs_tol=1e-6):
                return True
            now = self.clock_ns()
            if now - state["sent"] >= 0.5e9:
                state["sent"] = now
                self.conn.mav.param_set_send(ts, tc, name.encode("ascii"), wire, ptype)
            return False
        if not self._wait(done, timeout_s):
            got = self.params.get(name)
            raise LinkError(f"PARAM_SET {name} = {value:g}: the vehicle reports "
                            f"{'nothing' if got is None or got[2] < t0 else f'{got[0]:g}'} after {timeout_s:g} s")
        return self.params[name][0]

    # ------------------------------------------------------------ setpoints and mocap
    def send_attitude_target(self, q_ned_frd, body_rate_frd_radps, thrust_01: float, *, rate_mode: bool,
                             time_boot_ms: int) -> None:
        """SET_ATTITUDE_TARGET. ``rate_mode``: the body rates (FRD, rad/s) are the setpoint and the
        attitude is ignored (``q_ned_frd`` may be None); otherwise the attitude (q_ned_frd, unit
        quaternion w, x, y, z) is the setpoint and the rates are fed forward. ``thrust_01`` is
        clipped to [0, 1]. NaN or inf anywhere raises ValueError and nothing is sent."""
        rates = np.asarray(body_rate_frd_radps, dtype=float).reshape(-1)
        thrust = float(thrust_01)
        if rates.shape != (3,) or not np.all(np.isfinite(rates)) or not math.isfinite(thrust):
            raise ValueError(f"send_attitude_target: body rates {rates.tolist()} / thrust {thrust_01!r} "
                             "not finite (3 rates, 1 thrust)")
        if rate_mode:
            mask = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
            q = np.array([1.0, 0.0, 0.0, 0.0]) if q_ned_frd is None else np.asarray(q_ned_frd, dtype=float)
            if q.shape != (4,) or not np.all(np.isfinite(q)):
                raise ValueError(f"send_attitude_target: q_ned_frd {q.tolist()} not a finite quaternion")
        else:
            q = np.asarray(q_ned_frd, dtype=float).reshape(-1) if q_ned_frd is not None else np.full(4, np.nan)
            n = float(np.linalg.norm(q)) if q.shape == (4,) else math.nan
            if not math.isfinite(n) or abs(n - 1.0) > 0.1:
                raise ValueError(f"send_attitude_target: q_ned_frd {q.tolist()} not a finite unit quaternion")
            q = q / n
            mask = 0
        ts, tc = self.target
        self.conn.mav.set_attitude_target_send(int(time_boot_ms) & 0xFFFFFFFF, ts, tc, mask,
                                               [float(x) for x in q], float(rates[0]), float(rates[1]),
                                               float(rates[2]), min(max(thrust, 0.0), 1.0))

    def send_odometry(self, time_usec: int, p_ned_m, q_ned_frd, v_ned_mps=None, *,
                      frame_id: int = M.MAV_FRAME_LOCAL_FRD, quality_pct: int = 100) -> None:
        """ODOMETRY for the vehicle's estimator (the mocap pose, forwarded at ~50 Hz).

        Position world NED (m) in ``frame_id``: MAV_FRAME_LOCAL_FRD, the frame PX4 (v1.14+) maps to
        its visual odometry (EKF2 fuses it; the mocap's heading need not be north) and the only one
        ArduPilot accepts. Velocity, given world NED (m/s), is sent in MAV_FRAME_BODY_FRD (rotated
        by the pose's attitude), which both autopilots take; None sends NaN ("unknown").
        estimator_type VISION: PX4 routes MOCAP-typed odometry to a topic EKF2 does not read.
        """
        p = np.asarray(p_ned_m, dtype=float).reshape(-1)
        q = np.asarray(q_ned_frd, dtype=float).reshape(-1)
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise ValueError(f"send_odometry: position {p.tolist()} / q_ned_frd {q.tolist()} not finite")
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > 0.1:
            raise ValueError(f"send_odometry: q_ned_frd {q.tolist()} not a unit quaternion")
        q = q / n
        if v_ned_mps is None:
            v_frd = np.full(3, np.nan)
        else:
            v = np.asarray(v_ned_mps, dtype=float).reshape(-1)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"send_odometry: velocity {v.tolist()} not finite")
            v_frd = frames.quat_to_matrix(q).T @ v        # world NED -> body FRD
        cov = [math.nan] + [0.0] * 20                      # first element NaN: covariance unknown
        nan = math.nan
        self.conn.mav.odometry_send(int(time_usec), int(frame_id), M.MAV_FRAME_BODY_FRD,
                                    float(p[0]), float(p[1]), float(p[2]), [float(x) for x in q],
                                    float(v_frd[0]), float(v_frd[1]), float(v_frd[2]), nan, nan, nan,
                                    cov, cov, 0, M.MAV_ESTIMATOR_TYPE_VISION, int(quality_pct))


def _enum_name(enum: str, value: int) -> str:
    """``MAV_RESULT_DENIED``-like name (without the enum prefix for commands) or the number."""
    entry = M.enums.get(enum, {}).get(int(value))
    if entry is None:
        return f"{enum} {int(value)}"
    name = entry.name
    if enum == "MAV_CMD" and name.startswith("MAV_CMD_"):
        name = name[len("MAV_CMD_"):]
    if enum == "MAV_RESULT" and name.startswith("MAV_RESULT_"):
        name = name[len("MAV_RESULT_"):]
    return name
