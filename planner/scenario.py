"""Scenario files (TOML, contract in docs/planner.md "Scenario file") into frozen dataclasses.

World frame ENU, z up; SI units. Every problem with a file is reported as one
:class:`ScenarioError` that names the file, the key, what was found and what was expected.
"""

from __future__ import annotations

import difflib
import importlib.resources
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

G_MPS2 = 9.81

PLATFORM_DOFS = ("surge", "sway", "heave", "roll", "pitch", "yaw")  # x, y, z, roll, pitch, yaw
_LINEAR_DOFS = ("surge", "sway", "heave")


class ScenarioError(ValueError):
    """A scenario file that cannot be used; ``str()`` is the one-line message for the user."""


@dataclass(frozen=True)
class Vehicle:
    """Nominal vehicle of the planner: mass, inertia (body axes), input and state limits."""

    mass_kg: float
    inertia_kgm2: tuple[float, float, float]
    thrust_min_n: float
    thrust_max_n: float
    torque_max_nm: tuple[float, float, float]
    euler_limit_rad: tuple[float, float, float]
    body_rate_limit_radps: tuple[float, float, float] | None = None
    jerk_limit_mps3: tuple[float, float, float] | None = None
    # Optional quad-X geometry: with it, the planner bounds each rotor's thrust (f = M^-1 (T, tau)
    # within [T_min/4, T_max/4]) instead of thrust and torques apart (eq. 24), which a real
    # vehicle cannot do at once: at T_min or T_max there is no torque left.
    arm_length_m: float | None = None
    yaw_moment_per_thrust_m: float = 0.016
    # The mocap origin's height above a flat surface the vehicle rests on (its landing gear): the
    # flight's plan ends this far above the deck and its touchdown test looks for it there.
    gear_height_m: float = 0.0


@dataclass(frozen=True)
class StartState:
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    body_rate_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SineTerm:
    """One term ``amplitude * sin(omega * t + phase)``; amplitude in m or rad by the DOF."""

    amplitude: float
    omega_radps: float
    phase_rad: float


@dataclass(frozen=True)
class PlatformMotion:
    """Deck pose as offsets plus sine terms per DOF, t in seconds since the plan starts."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    surge: tuple[SineTerm, ...] = ()
    sway: tuple[SineTerm, ...] = ()
    heave: tuple[SineTerm, ...] = ()
    roll: tuple[SineTerm, ...] = ()
    pitch: tuple[SineTerm, ...] = ()
    yaw: tuple[SineTerm, ...] = ()

    def terms(self, dof: str) -> tuple[SineTerm, ...]:
        return getattr(self, dof)

    def offset(self, dof: str) -> float:
        i = PLATFORM_DOFS.index(dof)
        return self.position_m[i] if i < 3 else self.euler_rad[i - 3]

    def shifted(self, dt_s: float) -> "PlatformMotion":
        """The same motion seen from a clock started dt_s later (phases advanced by omega*dt)."""
        kw = {d: tuple(replace(t, phase_rad=t.phase_rad + t.omega_radps * dt_s) for t in self.terms(d))
              for d in PLATFORM_DOFS}
        return replace(self, **kw)

    def structure(self) -> tuple[int, ...]:
        """Number of sine terms per DOF: what a compiled planner depends on."""
        return tuple(len(self.terms(d)) for d in PLATFORM_DOFS)


@dataclass(frozen=True)
class Obstacle:
    """A sphere the vehicle centre must stay ``clearance_m`` away from (radius + safety)."""

    center_m: tuple[float, float, float]
    clearance_m: float


@dataclass(frozen=True)
class Approach:
    """A touchdown envelope the paper does not have. At every sample of the plan's last ``share``
    before t_f the vehicle is inside
    a cone above the deck centre, h >= cone_slope * r (h its height along the deck normal, r its
    distance from the normal through the centre, m), and sinks towards the deck no faster than
    ``speed_mps + h / time_constant_s``. A time-optimal plan otherwise skims the deck and brakes onto
    it at the last instant, so a vehicle lagging it by a centimetre hits the deck at ~1 m/s."""

    speed_mps: float = 0.1
    time_constant_s: float = 0.25
    cone_slope: float = 1.0       # tan of the cone's elevation above the deck plane (1.0: 45 deg; its tip rounded over 1 cm)
    share: float = 0.5            # over the plan's last half (in samples) only
    # The plan ends this far above the deck centre (along its normal) with the deck's velocity and
    # attitude; the last centimetres are a slow descent along the normal (controller.tracking.
    # descent_reference), so contact comes at a chosen speed with the attitude already matched.
    terminal_height_m: float = 0.0
    # Over the plan's last ``final_share`` the thrust axis stays within ``final_tilt_rad`` of the
    # deck normal (None: only at t_f), so that a vehicle touching a little early has the deck's attitude.
    final_tilt_rad: float | None = None
    final_share: float = 0.1
    # ... or, softer, a cost: this many seconds of t_f per unit of sin^2 of the thrust axis's tilt
    # from the deck normal, its mean over the last final_align_window_s before t_f weighted from 1 at
    # t_f down to 0 (0: none). A vehicle touching a little early then meets the deck nearer its attitude.
    final_align_cost_s: float = 0.0
    final_align_window_s: float = 0.25
    # The vehicle's extent (m) over the deck: at every approach sample its height along the deck
    # normal is at least clearance_radius_m * sin(angle between body z and the deck normal), so the
    # rim of a disc of that radius about the centre stays above the deck plane (None: the centre only).
    clearance_radius_m: float | None = None


@dataclass(frozen=True)
class PlannerSettings:
    segments: int = 185  # N: samples of the trajectory, t_s = t_f / (N - 1) (paper eq. 10)
    approach: Approach | None = None   # optional [planner] approach_speed_mps, approach_time_constant_s


@dataclass(frozen=True)
class FlightBox:
    """The lab's flight volume (world ENU, m): every reference the ground station sends stays inside
    it, and a vehicle found outside it is a failsafe (gcs.flight_logic). ``[flight_box]`` in a scenario."""

    min_m: tuple[float, float, float]
    max_m: tuple[float, float, float]

    def outside_m(self, p_m) -> float:
        """How far ``p_m`` is outside the box (0 inside)."""
        return math.hypot(*(max(lo - float(x), float(x) - hi, 0.0) for x, lo, hi in zip(p_m, self.min_m, self.max_m)))

    def clamp(self, p_m) -> tuple[float, float, float]:
        """The point of the box nearest ``p_m``."""
        return tuple(min(max(float(x), lo), hi) for x, lo, hi in zip(p_m, self.min_m, self.max_m))


@dataclass(frozen=True)
class Scenario:
    name: str
    vehicle: Vehicle
    start: StartState
    platform: PlatformMotion
    obstacles: tuple[Obstacle, ...] = ()
    planner: PlannerSettings = field(default_factory=PlannerSettings)
    source: str = "<memory>"
    raw: dict = field(default_factory=dict, compare=False, repr=False)  # the whole TOML, for other tables
    flight_box: FlightBox | None = None   # optional [flight_box]: where the vehicle may be, world ENU m


# ---------------------------------------------------------------- parsing helpers

class _Ctx:
    def __init__(self, path: str):
        self.path = path

    def fail(self, key: str, found, expected: str):
        shown = found if isinstance(found, str) and found.startswith("<") else repr(found)
        raise ScenarioError(f"{self.path}: {key}: found {shown}, expected {expected}")

    def table(self, data: dict, key: str, required: bool = True) -> dict:
        if key not in data:
            if required:
                self.fail(key, "<missing>", "a table")
            return {}
        value = data[key]
        if not isinstance(value, dict):
            self.fail(key, value, "a table")
        return value

    def check_keys(self, table: dict, prefix: str, allowed: tuple[str, ...]):
        for k in table:
            if k not in allowed:
                close = difflib.get_close_matches(k, allowed, n=1)
                hint = f"one of {', '.join(allowed)}" + (f" (did you mean {close[0]}?)" if close else "")
                self.fail(f"{prefix}{k}", "<an unknown key>", hint)

    def number(self, table: dict, key: str, prefix: str, *, required=True, default=None,
               lo=None, hi=None, lo_open=False) -> float:
        full = prefix + key
        if key not in table:
            if required:
                self.fail(full, "<missing>", "a number")
            return default
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(full, v, "a number")
        v = float(v)
        if not math.isfinite(v):
            self.fail(full, v, "a finite number")
        if lo is not None and (v <= lo if lo_open else v < lo):
            self.fail(full, v, f"a number {'>' if lo_open else '>='} {lo}")
        if hi is not None and v > hi:
            self.fail(full, v, f"a number <= {hi}")
        return v

    def vector(self, table: dict, key: str, prefix: str, n: int, *, required=True, default=None,
               lo=None, lo_open=False, hi=None) -> tuple[float, ...] | None:
        full = prefix + key
        if key not in table:
            if required:
                self.fail(full, "<missing>", f"a list of {n} numbers")
            return default
        v = table[key]
        if not isinstance(v, list) or len(v) != n:
            self.fail(full, v, f"a list of {n} numbers")
        out = []
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
                self.fail(f"{full}[{i}]", x, "a finite number")
            x = float(x)
            if lo is not None and (x <= lo if lo_open else x < lo):
                self.fail(f"{full}[{i}]", x, f"a number {'>' if lo_open else '>='} {lo}")
            if hi is not None and x > hi:
                self.fail(f"{full}[{i}]", x, f"a number <= {hi}")
            out.append(x)
        return tuple(out)


_VEHICLE_KEYS = ("mass_kg", "inertia_kgm2", "thrust_n", "torque_nm", "euler_limit_rad",
                 "body_rate_limit_radps", "jerk_limit_mps3", "arm_length_m", "yaw_moment_per_thrust_m",
                 "gear_height_m")
_START_KEYS = ("position_m", "velocity_mps", "euler_rad", "body_rate_radps")
_PLATFORM_KEYS = ("position_m", "euler_rad") + PLATFORM_DOFS


def _parse_vehicle(c: _Ctx, data: dict) -> Vehicle:
    t = c.table(data, "vehicle")
    c.check_keys(t, "vehicle.", _VEHICLE_KEYS)
    p = "vehicle."
    mass = c.number(t, "mass_kg", p, lo=0.0, lo_open=True)
    inertia = c.vector(t, "inertia_kgm2", p, 3, lo=0.0, lo_open=True)
    thrust = c.vector(t, "thrust_n", p, 2, lo=0.0)
    if thrust[1] <= thrust[0]:
        c.fail(p + "thrust_n", list(thrust), "[T_min, T_max] with T_min < T_max")
    weight = mass * G_MPS2
    if thrust[1] <= weight:
        c.fail(p + "thrust_n", list(thrust),
               f"T_max above the vehicle's weight m*g = {weight:.3f} N (mass_kg = {mass:g}), or it cannot climb")
    if thrust[0] >= weight:
        c.fail(p + "thrust_n", list(thrust),
               f"T_min below the vehicle's weight m*g = {weight:.3f} N, or it cannot descend")
    torque = c.vector(t, "torque_nm", p, 3, lo=0.0, lo_open=True)
    euler = c.vector(t, "euler_limit_rad", p, 3, lo=0.0, lo_open=True, hi=math.pi + 1e-6)
    rates = c.vector(t, "body_rate_limit_radps", p, 3, required=False, lo=0.0, lo_open=True)
    jerk = c.vector(t, "jerk_limit_mps3", p, 3, required=False, lo=0.0, lo_open=True)
    arm = c.number(t, "arm_length_m", p, required=False, lo=0.0, lo_open=True)
    kappa = c.number(t, "yaw_moment_per_thrust_m", p, required=False, default=0.016, lo=0.0, lo_open=True)
    gear = c.number(t, "gear_height_m", p, required=False, default=0.0, lo=0.0, hi=0.5)
    return Vehicle(mass, inertia, thrust[0], thrust[1], torque, euler, rates, jerk, arm, kappa, gear)


def _parse_start(c: _Ctx, data: dict, vehicle: Vehicle) -> StartState:
    t = c.table(data, "start")
    c.check_keys(t, "start.", _START_KEYS)
    p = "start."
    pos = c.vector(t, "position_m", p, 3)
    vel = c.vector(t, "velocity_mps", p, 3, required=False, default=(0.0, 0.0, 0.0))
    eul = c.vector(t, "euler_rad", p, 3, required=False, default=(0.0, 0.0, 0.0))
    rates = c.vector(t, "body_rate_radps", p, 3, required=False, default=(0.0, 0.0, 0.0))
    for i, name in enumerate(("roll", "pitch", "yaw")):
        if abs(eul[i]) > vehicle.euler_limit_rad[i]:
            c.fail(f"{p}euler_rad[{i}]", eul[i], f"a {name} within vehicle.euler_limit_rad[{i}] = {vehicle.euler_limit_rad[i]}")
    return StartState(pos, vel, eul, rates)


def _parse_terms(c: _Ctx, plat: dict, dof: str) -> tuple[SineTerm, ...]:
    if dof not in plat:
        return ()
    raw = plat[dof]
    prefix = f"platform.{dof}"
    if not isinstance(raw, list) or not all(isinstance(x, dict) for x in raw):
        c.fail(prefix, raw, f"an array of tables [[{prefix}]]")
    amp_key = "amplitude_m" if dof in _LINEAR_DOFS else "amplitude_rad"
    out = []
    for i, term in enumerate(raw):
        p = f"{prefix}[{i}]."
        c.check_keys(term, p, (amp_key, "omega_radps", "phase_rad"))
        amp = c.number(term, amp_key, p)
        omega = c.number(term, "omega_radps", p, lo=0.0)
        phase = c.number(term, "phase_rad", p, required=False, default=0.0)
        out.append(SineTerm(amp, omega, phase))
    return tuple(out)


def _parse_platform(c: _Ctx, data: dict) -> PlatformMotion:
    t = c.table(data, "platform")
    c.check_keys(t, "platform.", _PLATFORM_KEYS)
    pos = c.vector(t, "position_m", "platform.", 3)
    eul = c.vector(t, "euler_rad", "platform.", 3, required=False, default=(0.0, 0.0, 0.0))
    terms = {d: _parse_terms(c, t, d) for d in PLATFORM_DOFS}
    return PlatformMotion(pos, eul, **terms)


def _parse_obstacles(c: _Ctx, data: dict) -> tuple[Obstacle, ...]:
    if "obstacles" not in data:
        return ()
    raw = data["obstacles"]
    if not isinstance(raw, list) or not all(isinstance(x, dict) for x in raw):
        c.fail("obstacles", raw, "an array of tables [[obstacles]]")
    out = []
    for i, ob in enumerate(raw):
        p = f"obstacles[{i}]."
        c.check_keys(ob, p, ("center_m", "clearance_m"))
        out.append(Obstacle(c.vector(ob, "center_m", p, 3), c.number(ob, "clearance_m", p, lo=0.0, lo_open=True)))
    return tuple(out)


def _parse_flight_box(c: _Ctx, data: dict, start: StartState, platform: PlatformMotion) -> FlightBox | None:
    if "flight_box" not in data:
        return None
    t = c.table(data, "flight_box")
    c.check_keys(t, "flight_box.", ("min_m", "max_m"))
    lo, hi = c.vector(t, "min_m", "flight_box.", 3), c.vector(t, "max_m", "flight_box.", 3)
    for i, axis in enumerate("xyz"):
        if not hi[i] > lo[i]:
            c.fail(f"flight_box.max_m[{i}]", hi[i], f"a number > flight_box.min_m[{i}] {lo[i]:g} (the box's {axis} extent)")
    box = FlightBox(lo, hi)
    for what, p in (("start.position_m", start.position_m), ("platform.position_m", platform.position_m)):
        if box.outside_m(p) > 0.0:
            c.fail(what, list(p), f"a position inside [flight_box] {list(lo)} .. {list(hi)}")
    # the deck centre over its whole motion (a reference clamped above a deck that sinks below the
    # box's floor would never let the vehicle touch it)
    for i, dof in enumerate(("surge", "sway", "heave")):
        reach = sum(abs(t.amplitude) for t in platform.terms(dof))
        p0 = platform.position_m[i]
        if p0 - reach < lo[i] or p0 + reach > hi[i]:
            c.fail(f"platform.{dof}", f"<a deck centre moving {p0 - reach:g} .. {p0 + reach:g} m on {'xyz'[i]}>",
                   f"a motion inside [flight_box] {lo[i]:g} .. {hi[i]:g} m on {'xyz'[i]}")
    return box


def _parse_planner(c: _Ctx, data: dict) -> PlannerSettings:
    t = c.table(data, "planner", required=False)
    c.check_keys(t, "planner.", ("segments", "approach_speed_mps", "approach_time_constant_s",
                                 "approach_terminal_height_m", "approach_clearance_radius_m",
                                 "approach_align_cost_s", "approach_align_window_s"))
    n = t.get("segments", PlannerSettings.segments)
    if isinstance(n, bool) or not isinstance(n, int) or n < 5 or n > 2000:
        c.fail("planner.segments", n, "a whole number from 5 to 2000")
    speed = c.number(t, "approach_speed_mps", "planner.", required=False, lo=0.0, lo_open=True)
    tau = c.number(t, "approach_time_constant_s", "planner.", required=False, lo=0.0, lo_open=True)
    h = c.number(t, "approach_terminal_height_m", "planner.", required=False, default=0.0, lo=0.0, hi=1.0)
    if (speed is None) != (tau is None):
        missing = "approach_time_constant_s" if tau is None else "approach_speed_mps"
        c.fail("planner." + missing, "<missing>", "both approach_speed_mps and approach_time_constant_s, or neither")
    r = c.number(t, "approach_clearance_radius_m", "planner.", required=False, lo=0.0, lo_open=True, hi=1.0)
    cost = c.number(t, "approach_align_cost_s", "planner.", required=False, default=0.0, lo=0.0, hi=1000.0)
    window = c.number(t, "approach_align_window_s", "planner.", required=False, default=Approach.final_align_window_s,
                      lo=0.0, lo_open=True, hi=5.0)
    for key in ("approach_terminal_height_m", "approach_clearance_radius_m", "approach_align_cost_s", "approach_align_window_s"):
        if speed is None and key in t:
            c.fail("planner.approach_speed_mps", "<missing>", f"approach_speed_mps and approach_time_constant_s with {key}")
    return PlannerSettings(n, None if speed is None else Approach(speed, tau, terminal_height_m=h, clearance_radius_m=r,
                                                                  final_align_cost_s=cost, final_align_window_s=window))


def scenario_from_dict(data: dict, source: str = "<memory>") -> Scenario:
    c = _Ctx(source)
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        c.fail("name", name, "a non-empty string")
    vehicle = _parse_vehicle(c, data)
    start = _parse_start(c, data, vehicle)
    platform = _parse_platform(c, data)
    obstacles = _parse_obstacles(c, data)
    planner = _parse_planner(c, data)
    box = _parse_flight_box(c, data, start, platform)
    return Scenario(name, vehicle, start, platform, obstacles, planner, source, data, box)


def read_toml(path: str | Path, what: str, error: type[Exception]) -> dict:
    """The parsed TOML file at ``path``; ``error`` with a one-line message naming the file if not.

    ``what`` names the expected file in the message ("TOML scenario", "TOML rig file", ...); every
    config loader of the project reads its file through this.
    """
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot read the file ({exc.strerror or exc}), expected a readable {what}") from None
    try:
        return tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError:
        raise error(f"{path}: not UTF-8 text, expected a {what}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML ({exc}), expected a {what}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file; raises :class:`ScenarioError` with a one-line message."""
    return scenario_from_dict(read_toml(path, "TOML scenario", ScenarioError), str(path))


def scenarios_dir() -> Path:
    """The scenarios shipped with the project: package data of ``planner`` (in a checkout, also
    reached as ``scenarios/``), so an installed wheel has them too."""
    return Path(str(importlib.resources.files("planner").joinpath("scenarios")))


def default_scenario_path() -> Path:
    return scenarios_dir() / "paper-fig6.toml"


def with_vehicle_toml(text: str, **values) -> str:
    """The scenario TOML ``text`` with these keys of its ``[vehicle]`` table set to these numbers or
    lists of numbers (the rest of the file, comments included, as it was)."""
    import re

    def fmt(v):
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        t = f"{float(v):.6g}"
        return t if any(c in t for c in ".eni") else t + ".0"     # a TOML float, as the file's own
    lines = text.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines) if re.match(r"\s*\[vehicle\]\s*(#.*)?$", ln)), None)
    if start is None:
        raise ValueError("the scenario has no [vehicle] table")
    end = next((i for i in range(start + 1, len(lines)) if re.match(r"\s*\[", lines[i])), len(lines))
    for key, value in values.items():
        new = f"{key} = {fmt(value)}   # identified (land identify)\n"
        at = next((i for i in range(start + 1, end) if re.match(rf"\s*{key}\s*=", lines[i])), None)
        if at is None:
            lines.insert(start + 1, new)
            end += 1
        else:
            lines[at] = new
    out = "".join(lines)
    doc = tomllib.loads(out)
    for key, value in values.items():
        if fmt(doc["vehicle"][key]) != fmt(value):
            raise ValueError(f"[vehicle] {key} did not take {fmt(value)}")
    return out
