"""Preflight: is the vehicle that answers the one the flight assumes, and is it set up safely?

:func:`check_vehicle_params` is pure (parameters in, problems out); :func:`run_preflight` reads
what it needs over a :class:`gcs.link.VehicleLink`.

What is checked, per autopilot:

* PX4: ``COM_OF_LOSS_T`` read and 0.6 <= t <= 1.0 s (how long the vehicle flies on the last setpoint
  once the stream stops; longer than the ground station's 0.5 s to see a silent link); the
  offboard-loss action lands or holds: ``COM_OBL_RC_ACT`` 4 (Land mode)
  or 5 (Hold mode), as PX4 v1.14+ numbers it; on older firmware that still has ``COM_OBL_ACT``
  (the action without RC: -1 Disabled, 0 Land, 1 Hold, 2 Return, ...), it must be 0 or 1 too.
* PX4's estimator on mocap: ``EKF2_EV_CTRL`` fuses external-vision horizontal and vertical position
  and yaw (bits 0, 1, 3), ``EKF2_HGT_REF`` 3 (Vision: the height from mocap, not the baro),
  ``EKF2_EV_DELAY`` within ``PreflightExpect.ev_delay_ms`` (the mocap-to-estimator latency the lab
  measured; 0, PX4's default, fuses every pose as if it were fresh).
* PX4's geofence: ``GF_ACTION`` 2 (Hold mode) or 5 (Land mode), ``GF_MAX_HOR_DIST`` and
  ``GF_MAX_VER_DIST`` set (> 0: 0 is no fence) and no larger than ``PreflightExpect``'s.
* ArduPilot: ``GUID_OPTIONS`` bit 3 set, so SET_ATTITUDE_TARGET's thrust is read as thrust and not
  as a climb rate (the controller sends thrust); EKF3's position and yaw from external navigation
  (``EK3_SRC1_POSXY``, ``EK3_SRC1_POSZ``, ``EK3_SRC1_YAW`` 6), ``VISO_TYPE`` 1 (MAVLink),
  ``VISO_DELAY_MS`` within the expected delay, ``FENCE_ENABLE`` 1.
* Both: the battery (SYS_STATUS battery_remaining) at or above ``PreflightExpect.battery_floor_pct``;
  once mocap streams, the autopilot's own estimate (LOCAL_POSITION_NED, ATTITUDE_QUATERNION) against
  the vehicle's mocap pose, position and yaw within ``PreflightExpect`` (:func:`check_estimator`):
  a frame or axis mismatch between mocap and the estimator shows here, on the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

import frames
from gcs.link import LinkError

PX4_OF_LOSS_T_MAX_S = 1.0
# the flight sees a silent link after FailsafeLimits.link_timeout_s (0.5 s) and a tick: PX4's own
# offboard-loss action must come later, so that the deck is stopped and the loss logged first
PX4_OF_LOSS_T_MIN_S = 0.6
PX4_OBL_RC_ACT_OK = {4: "Land mode", 5: "Hold mode"}
PX4_OBL_RC_ACT_NAMES = {-1: "Disabled", 0: "Position mode", 1: "Altitude mode", 2: "Stabilized", 3: "Return mode",
                        4: "Land mode", 5: "Hold mode", 6: "Terminate", 7: "Disarm"}
PX4_OBL_ACT_OK = {0: "Land mode", 1: "Hold mode"}
PX4_OBL_ACT_NAMES = {-1: "Disabled", 0: "Land mode", 1: "Hold mode", 2: "Return mode", 3: "Terminate", 4: "Lockdown"}
APM_GUID_OPTIONS_THRUST_BIT = 3

PX4_EV_CTRL_BITS = {0: "horizontal position", 1: "vertical position", 3: "yaw"}
PX4_HGT_REF_NAMES = {0: "Barometric pressure", 1: "GPS", 2: "Range sensor", 3: "Vision"}
PX4_GF_ACTION_OK = {2: "Hold mode", 5: "Land mode"}
PX4_GF_ACTION_NAMES = {0: "None", 1: "Warning", 2: "Hold mode", 3: "Return mode", 4: "Terminate", 5: "Land mode"}
APM_SOURCE_EXTNAV = 6
APM_SOURCE_NAMES = {0: "None", 1: "Baro", 2: "RangeFinder", 3: "GPS", 4: "Beacon", 5: "OpticalFlow", 6: "ExternalNAV",
                    8: "GSF", 9: "Compass"}
APM_VISO_TYPE_NAMES = {0: "None", 1: "MAVLink", 2: "IntelT265", 3: "VOXL"}


@dataclass(frozen=True)
class PreflightExpect:
    """What the lab's set-up must match (the lab file's ``[preflight]``)."""

    ev_delay_ms: tuple[float, float] = (5.0, 50.0)   # mocap to estimator: NatNet latency + the link's
    fence_horizontal_max_m: float = 10.0              # the geofence no wider than the lab
    fence_vertical_max_m: float = 5.0
    battery_floor_pct: float = 60.0                   # a landing campaign starts on a charged battery
    estimator_position_m: float = 0.05                # the autopilot's position against mocap's
    estimator_yaw_deg: float = 5.0                    # ... and its heading
    link_share_max: float = 0.5                       # the setpoint stream may use this much of a serial link
    link_latency_max_s: float = 0.025                 # one way (half the median TIMESYNC round trip)
    link_lost_max: int = 2                            # of the TIMESYNC requests unanswered

    def __post_init__(self):
        lo, hi = self.ev_delay_ms
        if not (0.0 <= lo <= hi):
            raise ValueError(f"ev_delay_ms: found {self.ev_delay_ms}, expected 0 <= low <= high (ms)")
        for name in ("fence_horizontal_max_m", "fence_vertical_max_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: found {getattr(self, name)}, expected > 0 m")
        if not 0.0 <= self.battery_floor_pct <= 100.0:
            raise ValueError(f"battery_floor_pct: found {self.battery_floor_pct}, expected 0 to 100 %")


REQUIRED = {"px4": ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_EV_DELAY",
                    "GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"),
            "ardupilot": ("GUID_OPTIONS", "EK3_SRC1_POSXY", "EK3_SRC1_POSZ", "EK3_SRC1_YAW", "VISO_TYPE",
                          "VISO_DELAY_MS", "FENCE_ENABLE")}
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


def _number(x) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _check_delay(name: str, value, expect: PreflightExpect) -> str | None:
    lo, hi = expect.ev_delay_ms
    v = _number(value)
    if value is None:
        return f"{name}: not read from the vehicle; expected {lo:g} to {hi:g} ms"
    if v is None or not lo <= v <= hi:
        return (f"{name}: found {value!r} ms, expected {lo:g} to {hi:g} ms (the mocap-to-estimator latency: "
                "the estimator fuses each pose this late)")
    return None


def _check_px4_estimator_and_fence(params: dict, expect: PreflightExpect) -> list[str]:
    problems = []
    c = params.get("EKF2_EV_CTRL")
    need = sum(1 << b for b in PX4_EV_CTRL_BITS)
    if c is None:
        problems.append(f"EKF2_EV_CTRL: not read from the vehicle; expected bits 0, 1 and 3 set ({need}: "
                        "external-vision horizontal and vertical position and yaw)")
    elif _as_int(c) is None or _as_int(c) & need != need:
        missing = [w for b, w in PX4_EV_CTRL_BITS.items() if _as_int(c) is None or not _as_int(c) >> b & 1]
        problems.append(f"EKF2_EV_CTRL: found {c:g}, expected bits 0, 1 and 3 set ({need}, or {need | 4} with "
                        f"velocity): mocap's {', '.join(missing)} not fused")
    h = params.get("EKF2_HGT_REF")
    if h is None:
        problems.append("EKF2_HGT_REF: not read from the vehicle; expected 3 (Vision)")
    elif _as_int(h) != 3:
        problems.append(f"EKF2_HGT_REF: found {_named(h, PX4_HGT_REF_NAMES)}, expected 3 (Vision): the height "
                        "from mocap, not from the baro")
    d = _check_delay("EKF2_EV_DELAY", params.get("EKF2_EV_DELAY"), expect)
    if d:
        problems.append(d)
    a = params.get("GF_ACTION")
    if a is None:
        problems.append("GF_ACTION: not read from the vehicle; expected 2 (Hold mode) or 5 (Land mode)")
    elif _as_int(a) not in PX4_GF_ACTION_OK:
        problems.append(f"GF_ACTION: found {_named(a, PX4_GF_ACTION_NAMES)}, expected 2 (Hold mode) or 5 (Land mode) "
                        "on a geofence breach")
    for name, top in (("GF_MAX_HOR_DIST", expect.fence_horizontal_max_m), ("GF_MAX_VER_DIST", expect.fence_vertical_max_m)):
        v = params.get(name)
        if v is None:
            problems.append(f"{name}: not read from the vehicle; expected more than 0 and at most {top:g} m")
        elif _number(v) is None or not 0.0 < _number(v) <= top:
            problems.append(f"{name}: found {v!r} m, expected more than 0 (0: no fence) and at most {top:g} m "
                            "(the lab's size)")
    return problems


def _check_apm_estimator_and_fence(params: dict, expect: PreflightExpect) -> list[str]:
    problems = []
    for name in ("EK3_SRC1_POSXY", "EK3_SRC1_POSZ", "EK3_SRC1_YAW"):
        v = params.get(name)
        if v is None:
            problems.append(f"{name}: not read from the vehicle; expected 6 (ExternalNAV)")
        elif _as_int(v) != APM_SOURCE_EXTNAV:
            problems.append(f"{name}: found {_named(v, APM_SOURCE_NAMES)}, expected 6 (ExternalNAV): from mocap")
    v = params.get("VISO_TYPE")
    if v is None:
        problems.append("VISO_TYPE: not read from the vehicle; expected 1 (MAVLink)")
    elif _as_int(v) != 1:
        problems.append(f"VISO_TYPE: found {_named(v, APM_VISO_TYPE_NAMES)}, expected 1 (MAVLink)")
    d = _check_delay("VISO_DELAY_MS", params.get("VISO_DELAY_MS"), expect)
    if d:
        problems.append(d)
    v = params.get("FENCE_ENABLE")
    if v is None:
        problems.append("FENCE_ENABLE: not read from the vehicle; expected 1 (the fence on)")
    elif _as_int(v) != 1:
        problems.append(f"FENCE_ENABLE: found {v!r}, expected 1 (the fence on)")
    return problems


def check_battery(remaining_pct, expect: PreflightExpect = PreflightExpect()) -> list[str]:
    """The battery floor: SYS_STATUS battery_remaining (%; None or -1 when the vehicle does not say)."""
    if remaining_pct is None or remaining_pct < 0:
        return [f"battery: remaining charge not reported (SYS_STATUS battery_remaining); expected at least "
                f"{expect.battery_floor_pct:g} %"]
    if remaining_pct < expect.battery_floor_pct:
        return [f"battery: found {remaining_pct:g} %, expected at least {expect.battery_floor_pct:g} %"]
    return []


MAVLINK2_FRAME_BYTES = 12        # header 10 + checksum 2 around the payload
MAVLINK2_SIGNATURE_BYTES = 13


def stream_bytes_per_s(setpoint_hz: float, odometry_hz: float, signed: bool) -> float:
    """What the ground station sends every second in flight (bytes/s, frames at their full length):
    SET_ATTITUDE_TARGET at ``setpoint_hz`` and ODOMETRY at ``odometry_hz``."""
    from pymavlink.dialects.v20 import common as m
    extra = MAVLINK2_FRAME_BYTES + (MAVLINK2_SIGNATURE_BYTES if signed else 0)
    return (setpoint_hz * (m.MAVLink_set_attitude_target_message.unpacker.size + extra)
            + odometry_hz * (m.MAVLink_odometry_message.unpacker.size + extra))


def check_link(kind: str, baud: int | None, rtt_s, setpoint_hz: float, odometry_hz: float, signed: bool,
               expect: PreflightExpect = PreflightExpect(), samples: int = 10) -> list[str]:
    """The link against the stream: a serial link's capacity (baud / 10 bytes/s: 8N1) must carry the
    stream within ``link_share_max`` of it (a 57600-baud radio carries a third of it); half the
    median TIMESYNC round trip ``rtt_s`` (s) must be within ``link_latency_max_s``, and no more than
    ``link_lost_max`` of ``samples`` requests may go unanswered. One line per problem."""
    problems = []
    need = stream_bytes_per_s(setpoint_hz, odometry_hz, signed)
    if kind == "serial" and baud:
        cap = baud / 10.0
        if need > expect.link_share_max * cap:
            problems.append(f"link: {baud} baud carries {cap:.0f} B/s; the setpoint stream needs {need:.0f} B/s "
                            f"({setpoint_hz:g} Hz SET_ATTITUDE_TARGET, {odometry_hz:g} Hz ODOMETRY), expected at most "
                            f"{100 * expect.link_share_max:.0f} % of the link: {int(need / expect.link_share_max * 10):d} baud "
                            "or more (USB or a 921600-baud port), or UDP over Ethernet or Wi-Fi")
    rtt = sorted(float(x) for x in rtt_s)
    lost = samples - len(rtt)
    if lost > expect.link_lost_max:
        problems.append(f"link: {lost} of {samples} TIMESYNC requests unanswered, expected at most {expect.link_lost_max} "
                        "(a lossy link, or an autopilot that does not answer TIMESYNC)")
    if rtt:
        one_way = 0.5 * rtt[len(rtt) // 2]
        if one_way > expect.link_latency_max_s:
            problems.append(f"link: latency {1e3 * one_way:.1f} ms (half the median TIMESYNC round trip), "
                            f"expected at most {1e3 * expect.link_latency_max_s:.0f} ms")
    return problems


def _heading_rad(R) -> float:
    """Heading of a body's forward axis (FLU x) in the ENU world, from its rotation matrix."""
    return math.atan2(R[1, 0], R[0, 0])


def check_estimator(p_ned_m, q_ned_frd, p_world_m, q_world_body, expect: PreflightExpect = PreflightExpect()) -> list[str]:
    """The autopilot's estimate (world NED, q_ned_frd) against the vehicle's mocap pose (world ENU,
    body FLU): position and heading within ``expect``'s bounds, compared in the ENU world."""
    if p_ned_m is None or q_ned_frd is None:
        return ["estimator: no LOCAL_POSITION_NED and ATTITUDE_QUATERNION from the vehicle; expected its "
                "estimate on mocap"]
    p_est = frames.ned_to_enu(np.asarray(p_ned_m, float))
    R_est = frames.quat_to_matrix(frames.q_ned_frd_to_q_enu_flu(np.asarray(q_ned_frd, float)))
    R_moc = frames.quat_to_matrix(np.asarray(q_world_body, float))
    problems = []
    d = float(np.linalg.norm(p_est - np.asarray(p_world_m, float)))
    if not d <= expect.estimator_position_m:
        problems.append(f"estimator: position {d:.3f} m from mocap's (autopilot {np.round(p_est, 3).tolist()} m, "
                        f"mocap {np.round(np.asarray(p_world_m, float), 3).tolist()} m, world ENU), expected within "
                        f"{expect.estimator_position_m:g} m: EKF2/EK3 not on mocap, or the frames disagree")
    dy = math.degrees(abs(math.remainder(_heading_rad(R_est) - _heading_rad(R_moc), 2 * math.pi)))
    if not dy <= expect.estimator_yaw_deg:
        problems.append(f"estimator: heading {dy:.1f} deg from mocap's, expected within {expect.estimator_yaw_deg:g} deg: "
                        "the yaw not fused from mocap, or the rigid body's axes not the vehicle's")
    return problems


def check_vehicle_params(autopilot: str, params: dict, expect: PreflightExpect = PreflightExpect()) -> list[str]:
    """Problems with the vehicle's parameters, each a one-line sentence naming the parameter,
    what was found and what is expected; empty when all is well."""
    problems = []
    if autopilot == "px4":
        t = params.get("COM_OF_LOSS_T")
        if t is None:
            problems.append(f"COM_OF_LOSS_T: not read from the vehicle; expected {PX4_OF_LOSS_T_MIN_S:g} to "
                            f"{PX4_OF_LOSS_T_MAX_S:g} s")
        elif not (isinstance(t, (int, float)) and math.isfinite(t) and PX4_OF_LOSS_T_MIN_S <= t <= PX4_OF_LOSS_T_MAX_S):
            problems.append(f"COM_OF_LOSS_T: found {t:g} s, expected {PX4_OF_LOSS_T_MIN_S:g} to {PX4_OF_LOSS_T_MAX_S:g} s "
                            "(the time the vehicle flies on a stale setpoint; longer than the ground station's "
                            "0.5 s to see the link gone)")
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
        problems += _check_px4_estimator_and_fence(params, expect)
    elif autopilot == "ardupilot":
        g = params.get("GUID_OPTIONS")
        bit = 1 << APM_GUID_OPTIONS_THRUST_BIT
        if g is None:
            problems.append("GUID_OPTIONS: not read from the vehicle; expected bit 3 (8, thrust as thrust) set")
        elif _as_int(g) is None or not _as_int(g) & bit:
            problems.append(f"GUID_OPTIONS: found {g:g}, expected bit 3 (8) set so SET_ATTITUDE_TARGET "
                            "thrust is read as thrust, not as a climb rate")
        problems += _check_apm_estimator_and_fence(params, expect)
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


def run_preflight(link, timeout_s: float = 10.0, expect: PreflightExpect = PreflightExpect()) -> PreflightReport:
    """Heartbeat, autopilot, the parameters :func:`check_vehicle_params` needs, the battery; never
    raises for a vehicle that is wrong or silent: its problems are in the report."""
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
    # SYS_STATUS comes at 1 Hz: wait up to one period and a half for it
    tel = link.wait_telemetry(lambda t: t.battery_remaining_pct is not None, timeout_s=min(1.5, timeout_s / 4))
    problems = tuple(check_vehicle_params(ap, params, expect) + check_battery(tel.battery_remaining_pct, expect))
    return PreflightReport(not problems, ap, tel.system_id, tel.mode, tel.armed, params, problems)
