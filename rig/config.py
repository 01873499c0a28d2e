"""Rig files (TOML) into frozen dataclasses: geometry, limits, node ids, bus, timing.

The rig: a stepper on a lead screw lifts a carriage (heave); the deck sits on a gimbal on top of
the carriage (outer axis y = pitch, inner axis x = roll, so ``R = Ry(pitch) Rx(roll)``, the Z-Y-X
Euler convention with yaw 0); two servos on the carriage each turn a horn (lever arm) that pushes
a rod to an attachment point under the deck. The example with every key documented is
``rigs/lab-rig.toml``.

Frames: the *carriage frame* has its origin at the gimbal centre, axes parallel to the world's
(x east, y north, z up) when the rig stands level. Heave is the gimbal centre's height above the
lowest point of the lead-screw travel (m). Servo angles are rad, drive positions are counts.

Every problem with a file is one :class:`RigConfigError` naming the file, the key, what was found
and what was expected.
"""

from __future__ import annotations

import difflib
import importlib.resources
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.scenario import read_toml

INTERFACES = ("socketcan", "pcan", "slcan", "virtual", "udp")   # udp: the dry-run world (rig/udp_can.py)
HOMING_METHODS = (17, 18, 35, 37)  # neg./pos. limit switch, home on current position (CiA 402)


class RigConfigError(ValueError):
    """A rig file or bus option that cannot be used; ``str()`` is the one-line message."""


@dataclass(frozen=True)
class BusSettings:
    """Which CAN bus: python-can interface name, channel and bit rate (bit/s)."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 500_000


@dataclass(frozen=True)
class AxisDrive:
    """What every axis has in common: the drive on the bus and its joint-space limits.

    Joint units: m for the heave stepper, rad for the servos. ``counts_per_unit`` converts
    joint units into drive counts (counts = joint * counts_per_unit).
    """

    name: str
    node_id: int
    counts_per_unit: float
    travel: tuple[float, float]           # joint travel (software limits written to 0x607D)
    velocity_max: float                   # joint units / s (0x607F)
    acceleration_max: float               # joint units / s^2 (0x6083, 0x6084)
    quick_stop_deceleration: float        # joint units / s^2 (0x6085)
    position_tolerance: float             # joint units (0x6067: "target reached" window)
    following_error_max: float            # joint units (0x6065: the drive faults beyond it)
    homing_method: int                    # 0x6098
    homing_speed: float                   # joint units / s (0x6099)
    home_position: float                  # joint position at the home switch (0x607C)
    eds: str | None = None                # vendor EDS; None: the project's rig/cia402_drive.eds

    def to_counts(self, q) -> np.ndarray:
        return np.rint(np.asarray(q, dtype=float) * self.counts_per_unit).astype(np.int64)

    def from_counts(self, counts) -> np.ndarray | float:
        return np.asarray(counts, dtype=float) / self.counts_per_unit


@dataclass(frozen=True)
class ServoLinkage:
    """A servo's crank-and-rod linkage, in the carriage frame (m) and the deck frame (m).

    The horn tip is ``shaft_m + horn_radius_m * (cos(a) horn_zero_dir + sin(a) shaft_axis x horn_zero_dir)``
    at servo angle ``a``; a rod of ``rod_length_m`` joins it to ``attachment_m`` (deck frame).
    """

    shaft_m: tuple[float, float, float]
    shaft_axis: tuple[float, float, float]
    horn_zero_dir: tuple[float, float, float]
    horn_radius_m: float
    rod_length_m: float
    attachment_m: tuple[float, float, float]


@dataclass(frozen=True)
class DeckLimits:
    """Pose limits of the deck (checked before any joint limit): heave (m), |roll|, |pitch| (rad)."""

    heave_m: tuple[float, float]
    roll_max_rad: float
    pitch_max_rad: float


@dataclass(frozen=True)
class RigTiming:
    """Control period of the streamed profile (SYNC period) and the heartbeat watchdog."""

    control_period_s: float = 0.01
    heartbeat_period_s: float = 0.1       # each drive's producer heartbeat (0x1017)
    heartbeat_timeout_s: float = 0.15     # our consumer: stop when a heartbeat is older
    move_timeout_s: float = 10.0          # point-to-point moves and homing
    status_timeout_s: float = 0.1         # streaming: stop when a drive's position report is older
    gcs_heartbeat_timeout_s: float = 0.3  # the drives' consumer of our heartbeat (0x1016): they fault beyond it


@dataclass(frozen=True)
class RigConfig:
    name: str
    bus: BusSettings
    timing: RigTiming
    limits: DeckLimits
    neutral_heave_m: float                # heave the scenario's mean deck height maps to
    world_position_m: tuple[float, float, float]  # gimbal centre in the world at neutral heave
    heave: AxisDrive
    roll: AxisDrive
    pitch: AxisDrive
    lead_m_per_rev: float
    roll_linkage: ServoLinkage
    pitch_linkage: ServoLinkage
    source: str = "<memory>"

    @property
    def axes(self) -> tuple[AxisDrive, AxisDrive, AxisDrive]:
        return (self.heave, self.roll, self.pitch)


# ---------------------------------------------------------------- parsing

class _Ctx:
    def __init__(self, path: str):
        self.path = path

    def fail(self, key: str, found, expected: str):
        shown = found if isinstance(found, str) and found.startswith("<") else repr(found)
        raise RigConfigError(f"{self.path}: {key}: found {shown}, expected {expected}")

    def table(self, data: dict, key: str, prefix: str = "", required: bool = True) -> dict:
        if key not in data:
            if required:
                self.fail(prefix + key, "<missing>", "a table")
            return {}
        if not isinstance(data[key], dict):
            self.fail(prefix + key, data[key], "a table")
        return data[key]

    def check_keys(self, table: dict, prefix: str, allowed: tuple[str, ...]):
        for k in table:
            if k not in allowed:
                close = difflib.get_close_matches(k, allowed, n=1)
                hint = f"one of {', '.join(allowed)}" + (f" (did you mean {close[0]}?)" if close else "")
                self.fail(prefix + k, "<an unknown key>", hint)

    def number(self, t: dict, key: str, prefix: str, *, default=None, lo=None, lo_open=False, hi=None) -> float:
        if key not in t:
            if default is None:
                self.fail(prefix + key, "<missing>", "a number")
            return default
        v = t[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            self.fail(prefix + key, v, "a finite number")
        v = float(v)
        if lo is not None and (v <= lo if lo_open else v < lo):
            self.fail(prefix + key, v, f"a number {'>' if lo_open else '>='} {lo:g}")
        if hi is not None and v > hi:
            self.fail(prefix + key, v, f"a number <= {hi:g}")
        return v

    def integer(self, t: dict, key: str, prefix: str, *, default=None, lo=None, hi=None, choices=None) -> int:
        if key not in t:
            if default is None:
                self.fail(prefix + key, "<missing>", "a whole number")
            return default
        v = t[key]
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(prefix + key, v, "a whole number")
        if choices is not None and v not in choices:
            self.fail(prefix + key, v, f"one of {', '.join(map(str, choices))}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            self.fail(prefix + key, v, f"a whole number from {lo} to {hi}")
        return v

    def vector(self, t: dict, key: str, prefix: str, n: int) -> tuple[float, ...]:
        if key not in t:
            self.fail(prefix + key, "<missing>", f"a list of {n} numbers")
        v = t[key]
        if not isinstance(v, list) or len(v) != n:
            self.fail(prefix + key, v, f"a list of {n} numbers")
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
                self.fail(f"{prefix}{key}[{i}]", x, "a finite number")
        return tuple(float(x) for x in v)

    def interval(self, t: dict, key: str, prefix: str) -> tuple[float, float]:
        lo, hi = self.vector(t, key, prefix, 2)
        if not lo < hi:
            self.fail(prefix + key, [lo, hi], "[min, max] with min < max")
        return lo, hi

    def unit(self, t: dict, key: str, prefix: str) -> tuple[float, float, float]:
        v = np.array(self.vector(t, key, prefix, 3))
        n = float(np.linalg.norm(v))
        if n < 1e-9:
            self.fail(prefix + key, list(v), "a non-zero direction")
        return tuple(float(x) for x in v / n)


_AXIS_KEYS = ("node_id", "counts_per_rev", "travel", "velocity_max", "acceleration_max",
              "quick_stop_deceleration", "position_tolerance", "following_error_max",
              "homing_method", "homing_speed", "home_position", "eds")
_HEAVE_KEYS = _AXIS_KEYS + ("lead_m_per_rev",)
_SERVO_KEYS = _AXIS_KEYS + ("shaft_m", "shaft_axis", "horn_zero_dir", "horn_radius_m", "rod_length_m",
                            "attachment_m")


def _parse_axis(c: _Ctx, t: dict, name: str, counts_per_unit: float, base: Path) -> AxisDrive:
    p = f"{name}."
    node_id = c.integer(t, "node_id", p, lo=1, hi=126)   # 127: the ground station's heartbeat
    travel = c.interval(t, "travel", p)
    vmax = c.number(t, "velocity_max", p, lo=0.0, lo_open=True)
    amax = c.number(t, "acceleration_max", p, lo=0.0, lo_open=True)
    qs = c.number(t, "quick_stop_deceleration", p, default=2.0 * amax, lo=0.0, lo_open=True)
    tol = c.number(t, "position_tolerance", p, lo=0.0, lo_open=True)
    ferr = c.number(t, "following_error_max", p, lo=0.0, lo_open=True)
    if ferr <= tol:
        c.fail(p + "following_error_max", ferr, f"a number > position_tolerance = {tol:g}")
    method = c.integer(t, "homing_method", p, choices=HOMING_METHODS)
    speed = c.number(t, "homing_speed", p, lo=0.0, lo_open=True)
    home = c.number(t, "home_position", p)
    if not travel[0] <= home <= travel[1]:
        c.fail(p + "home_position", home, f"a position within {name}.travel = [{travel[0]:g}, {travel[1]:g}]")
    eds = t.get("eds")
    if eds is not None:
        if not isinstance(eds, str) or not eds:
            c.fail(p + "eds", eds, "a path to an EDS file")
        eds_path = (base / eds) if not Path(eds).is_absolute() else Path(eds)
        if not eds_path.is_file():
            c.fail(p + "eds", eds, f"an existing EDS file (looked for {eds_path})")
        eds = str(eds_path)
    return AxisDrive(name, node_id, counts_per_unit, travel, vmax, amax, qs, tol, ferr, method, speed, home, eds)


def _parse_linkage(c: _Ctx, t: dict, name: str) -> ServoLinkage:
    p = f"{name}."
    shaft = c.vector(t, "shaft_m", p, 3)
    axis = c.unit(t, "shaft_axis", p)
    horn = c.unit(t, "horn_zero_dir", p)
    if abs(float(np.dot(axis, horn))) > 1e-6:
        c.fail(p + "horn_zero_dir", list(horn), f"a direction perpendicular to {name}.shaft_axis")
    r = c.number(t, "horn_radius_m", p, lo=0.0, lo_open=True)
    L = c.number(t, "rod_length_m", p, lo=0.0, lo_open=True)
    att = c.vector(t, "attachment_m", p, 3)
    return ServoLinkage(shaft, axis, horn, r, L, att)


def rig_from_dict(data: dict, source: str = "<memory>") -> RigConfig:
    c = _Ctx(source)
    base = Path(source).resolve().parent if source != "<memory>" else Path.cwd()
    c.check_keys(data, "", ("name", "bus", "timing", "deck", "heave", "roll", "pitch"))
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        c.fail("name", name, "a non-empty string")

    b = c.table(data, "bus", required=False)
    c.check_keys(b, "bus.", ("interface", "channel", "bitrate"))
    bus = bus_settings(b.get("interface", "socketcan"), b.get("channel", "can0"), b.get("bitrate", 500_000),
                       where=f"{source}: bus.")

    tm = c.table(data, "timing", required=False)
    c.check_keys(tm, "timing.", ("control_period_s", "heartbeat_period_s", "heartbeat_timeout_s", "move_timeout_s",
                                 "status_timeout_s", "gcs_heartbeat_timeout_s"))
    period = c.number(tm, "control_period_s", "timing.", default=0.01, lo=0.001, hi=0.1)
    hb = c.number(tm, "heartbeat_period_s", "timing.", default=0.1, lo=0.01, hi=10.0)
    hb_to = c.number(tm, "heartbeat_timeout_s", "timing.", default=1.5 * hb, lo=hb, lo_open=True)
    if hb_to >= 2.0 * hb:
        c.fail("timing.heartbeat_timeout_s", hb_to,
               f"less than two heartbeat periods (2 * timing.heartbeat_period_s = {2 * hb:g} s)")
    move_to = c.number(tm, "move_timeout_s", "timing.", default=10.0, lo=0.1)
    st_to = c.number(tm, "status_timeout_s", "timing.", default=max(0.1, 3 * period), lo=2 * period)
    gcs_to = c.number(tm, "gcs_heartbeat_timeout_s", "timing.", default=3 * hb, lo=hb, lo_open=True, hi=65.0)
    timing = RigTiming(period, hb, hb_to, move_to, st_to, gcs_to)

    d = c.table(data, "deck")
    c.check_keys(d, "deck.", ("neutral_heave_m", "world_position_m", "heave_m", "roll_max_rad", "pitch_max_rad"))
    limits = DeckLimits(c.interval(d, "heave_m", "deck."),
                        c.number(d, "roll_max_rad", "deck.", lo=0.0, lo_open=True, hi=math.pi / 2),
                        c.number(d, "pitch_max_rad", "deck.", lo=0.0, lo_open=True, hi=math.pi / 2))
    neutral = c.number(d, "neutral_heave_m", "deck.")
    if not limits.heave_m[0] <= neutral <= limits.heave_m[1]:
        c.fail("deck.neutral_heave_m", neutral,
               f"a heave within deck.heave_m = [{limits.heave_m[0]:g}, {limits.heave_m[1]:g}]")
    world = c.vector(d, "world_position_m", "deck.", 3)

    h = c.table(data, "heave")
    c.check_keys(h, "heave.", _HEAVE_KEYS)
    lead = c.number(h, "lead_m_per_rev", "heave.", lo=0.0, lo_open=True)
    cpr = c.number(h, "counts_per_rev", "heave.", lo=0.0, lo_open=True)
    heave = _parse_axis(c, h, "heave", cpr / lead, base)

    servos, links = [], []
    for nm in ("roll", "pitch"):
        s = c.table(data, nm)
        c.check_keys(s, f"{nm}.", _SERVO_KEYS)
        cpr = c.number(s, "counts_per_rev", f"{nm}.", lo=0.0, lo_open=True)
        servos.append(_parse_axis(c, s, nm, cpr / (2.0 * math.pi), base))
        links.append(_parse_linkage(c, s, nm))
    ids = [heave.node_id, servos[0].node_id, servos[1].node_id]
    if len(set(ids)) != 3:
        c.fail("pitch.node_id", ids[2] if ids[2] in ids[:2] else ids[1], "node ids different from each other")
    return RigConfig(name, bus, timing, limits, neutral, world, heave, servos[0], servos[1], lead,
                     links[0], links[1], source)


def load_rig(path: str | Path) -> RigConfig:
    """Read and check a rig file; raises :class:`RigConfigError` with a one-line message."""
    return rig_from_dict(read_toml(path, "TOML rig file", RigConfigError), str(path))


def bus_settings(interface, channel, bitrate, where: str = "--") -> BusSettings:
    """Checked bus settings; ``where`` prefixes the key in messages (``--`` for CLI options)."""
    if not isinstance(interface, str) or interface not in INTERFACES:
        raise RigConfigError(f"{where}interface: found {interface!r}, expected one of {', '.join(INTERFACES)}")
    if not isinstance(channel, str) or not channel:
        raise RigConfigError(f"{where}channel: found {channel!r}, expected a channel name such as can0, PCAN_USBBUS1 or /dev/ttyACM0")
    if interface == "udp":
        from rig.udp_can import UdpCanError, parse_address
        try:
            parse_address(channel[len("listen:"):] if channel.startswith("listen:") else channel)
        except UdpCanError as exc:
            raise RigConfigError(f"{where}channel: {exc}") from None
    if isinstance(bitrate, bool) or not isinstance(bitrate, int) or not 10_000 <= bitrate <= 1_000_000:
        raise RigConfigError(f"{where}bitrate: found {bitrate!r}, expected a bit rate from 10000 to 1000000 bit/s")
    return BusSettings(interface, channel, bitrate)


def rigs_dir() -> Path:
    """The rig files shipped with the project: package data of ``rig`` (in a checkout, also ``rigs/``)."""
    return Path(str(importlib.resources.files("rig").joinpath("rigs")))


def default_rig_path() -> Path:
    return rigs_dir() / "lab-rig.toml"


def default_eds_path() -> Path:
    return Path(str(importlib.resources.files("rig").joinpath("cia402_drive.eds")))
