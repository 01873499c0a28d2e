"""Preflight: is the vehicle that answers the one the flight assumes, and is it set up safely?

:func:`check_vehicle_params` is pure (parameters in, problems out); :func:`run_preflight` reads
what it needs over a :class:`gcs.link.VehicleLink`.

What is checked, per autopilot:

* PX4: ``COM_OF_LOSS_T`` read and 0 <= t <= 1.0 s (how long the vehicle flies on the last setpoint
  once the stream stops); the offboard-loss action lands or holds: ``COM_OBL_RC_ACT`` 4 (Land mode)
  or 5 (Hold mode), as PX4 v1.14+ numbers it; on older firmware that still has ``COM_OBL_ACT``
  (the action without RC: -1 Disabled, 0 Land, 1 Hold, 2 Return, ...), it must be 0 or 1 too.
* ArduPilot: ``GUID_OPTIONS`` bit 3 set, so SET_ATTITUDE_TARGET's thrust is read as thrust and not
  as a climb rate (the controller sends thrust).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gcs.link import LinkError

PX4_OF_LOSS_T_MAX_S = 1.0
PX4_OBL_RC_ACT_OK = {4: "Land mode", 5: "Hold mode"}
PX4_OBL_RC_ACT_NAMES = {-1: "Disabled", 0: "Position mode", 1: "Altitude mode", 2: "Stabilized", 3: "Return mode",
                        4: "Land mode", 5: "Hold mode", 6: "Terminate", 7: "Disarm"}
PX4_OBL_ACT_OK = {0: "Land mode", 1: "Hold mode"}
PX4_OBL_ACT_NAMES = {-1: "Disabled", 0: "Land mode", 1: "Hold mode", 2: "Return mode", 3: "Terminate", 4: "Lockdown"}
APM_GUID_OPTIONS_THRUST_BIT = 3

REQUIRED = {"px4": ("COM_OF_LOSS_T", "COM_OBL_RC_ACT"), "ardupilot": ("GUID_OPTIONS",)}
OPTIONAL = {"px4": ("COM_OBL_ACT",), "ardupilot": ()}


def _as_int(x) -> int | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return int(round(v)) if math.isfinite(v) else None


def _named(value, names) -> str:
    v = _as_int(value)
    return f"{value:g} ({names[v]})" if v in names else f"{value!r}"


def check_vehicle_params(autopilot: str, params: dict) -> list[str]:
    """Problems with the vehicle's parameters, each a one-line sentence naming the parameter,
    what was found and what is expected; empty when all is well."""
    problems = []
    if autopilot == "px4":
        t = params.get("COM_OF_LOSS_T")
        if t is None:
            problems.append(f"COM_OF_LOSS_T: not read from the vehicle; expected 0 to {PX4_OF_LOSS_T_MAX_S:g} s")
        elif not (isinstance(t, (int, float)) and math.isfinite(t) and 0.0 <= t <= PX4_OF_LOSS_T_MAX_S):
            problems.append(f"COM_OF_LOSS_T: found {t:g} s, expected 0 to {PX4_OF_LOSS_T_MAX_S:g} s "
                            "(the time the vehicle flies on a stale setpoint)")
        a = params.get("COM_OBL_RC_ACT")
        if a is None:
            problems.append("COM_OBL_RC_ACT: not read from the vehicle; expected 4 (Land mode) or 5 (Hold mode)")
        elif _as_int(a) not in PX4_OBL_RC_ACT_OK:
            problems.append(f"COM_OBL_RC_ACT: found {_named(a, PX4_OBL_RC_ACT_NAMES)}, expected 4 (Land mode) "
                            "or 5 (Hold mode) on offboard loss")
        b = params.get("COM_OBL_ACT")
        if b is not None and _as_int(b) not in PX4_OBL_ACT_OK:
            problems.append(f"COM_OBL_ACT: found {_named(b, PX4_OBL_ACT_NAMES)}, expected 0 (Land mode) or 1 "
                            "(Hold mode) on offboard loss")
    elif autopilot == "ardupilot":
        g = params.get("GUID_OPTIONS")
        bit = 1 << APM_GUID_OPTIONS_THRUST_BIT
        if g is None:
            problems.append("GUID_OPTIONS: not read from the vehicle; expected bit 3 (8, thrust as thrust) set")
        elif _as_int(g) is None or not _as_int(g) & bit:
            problems.append(f"GUID_OPTIONS: found {g:g}, expected bit 3 (8) set so SET_ATTITUDE_TARGET "
                            "thrust is read as thrust, not as a climb rate")
    else:
        problems.append(f"autopilot: found {autopilot!r}, expected px4 or ardupilot")
    return problems


@dataclass(frozen=True)
class PreflightReport:
    ok: bool
    autopilot: str | None
    system_id: int | None
    mode: str
    armed: bool
    params: dict = field(default_factory=dict)
    problems: tuple = ()

    def summary(self) -> str:
        """One line for the operator."""
        head = f"vehicle sysid {self.system_id} ({self.autopilot or 'unknown'}, {self.mode or '?'}, " \
               f"{'armed' if self.armed else 'disarmed'})"
        if self.ok:
            return f"preflight OK: {head}"
        return f"preflight refused: {head}: " + "; ".join(self.problems)


def run_preflight(link, timeout_s: float = 10.0) -> PreflightReport:
    """Heartbeat, autopilot, the parameters :func:`check_vehicle_params` needs; never raises for
    a vehicle that is wrong or silent: its problems are in the report."""
    try:
        tel = link.wait_heartbeat(timeout_s=min(timeout_s, 5.0))
    except LinkError as exc:
        return PreflightReport(False, None, None, "", False, {}, (str(exc),))
    ap = tel.autopilot
    if ap not in REQUIRED:
        return PreflightReport(False, ap, tel.system_id, tel.mode, tel.armed, {},
                               ("autopilot: HEARTBEAT.autopilot is neither PX4 nor ArduPilot",))
    params = link.read_params(REQUIRED[ap], timeout_s=max(1.0, timeout_s / 2))
    if OPTIONAL[ap]:
        # absent on current firmware: a short wait, no retry storm
        params.update(link.read_params(OPTIONAL[ap], timeout_s=min(1.0, timeout_s / 4)))
    problems = tuple(check_vehicle_params(ap, params))
    tel = link.telemetry
    return PreflightReport(not problems, ap, tel.system_id, tel.mode, tel.armed, params, problems)
