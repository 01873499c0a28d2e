"""Typed arrays of a run (frozen dataclasses), extracted from the decoded MCAP messages.

Pure: takes :class:`flightlog.reader.RunLog` contents (lists of dicts) and returns arrays; no I/O.
Times are seconds since the run's time origin ``t0_mono_ns``: the first plan's start
(``/plan`` ``t0_mono_ns``) if there is a plan, else the first ``start`` event, else the first message.
World frame ENU, body FLU, quaternions (w, x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightlog import topics as T
from planner.trajectory import Trajectory


@dataclass(frozen=True)
class PoseSeries:
    t_s: np.ndarray       # (n,) sorted
    p_m: np.ndarray       # (n, 3) world ENU
    q_wxyz: np.ndarray    # (n, 4) world <- body


@dataclass(frozen=True)
class PlanRecord:
    t0_s: float                 # the plan's t_s = 0 on the run clock
    t_f_s: float
    solve_time_s: float | None
    status: str
    traj: Trajectory
    bounds: dict | None
    plan_id: int | None = None      # the flight's request id (the hand-over events name it)


@dataclass(frozen=True)
class SetpointSeries:
    t_sent_s: np.ndarray        # (n,) when each setpoint went out
    t_sched_s: np.ndarray       # (n,) its deadline (nan where not logged)
    thrust_n: np.ndarray        # (n,) nan where not logged
    thrust_norm: np.ndarray     # (n,)
    body_rate_radps: np.ndarray  # (n, 3) FLU
    q_enu_flu: np.ndarray       # (n, 4)
    failsafe: np.ndarray        # (n,) bool


@dataclass(frozen=True)
class EventRecord:
    t_s: float
    kind: str
    text: str
    fields: dict


@dataclass(frozen=True)
class QualitySeries:
    t_s: np.ndarray
    body: np.ndarray            # (n,) str
    tracking_valid: np.ndarray  # (n,) bool


@dataclass(frozen=True)
class ControllerSeries:
    t_s: np.ndarray
    position_error_m: np.ndarray  # (n, 3), nan where not logged
    phase: np.ndarray | None = None   # (n,) str: the flight's phase at each step ("" where not logged)


@dataclass(frozen=True)
class AutopilotSeries:
    """What the autopilot reported over MAVLink (from mavlink.tlog), on the run's time axis."""
    t_s: np.ndarray             # (n,) ATTITUDE receive times
    euler_enu_flu_rad: np.ndarray  # (n, 3) roll, pitch, yaw of the autopilot's attitude, world ENU <- body FLU
    mode_t_s: np.ndarray        # (m,) HEARTBEAT receive times
    mode: np.ndarray            # (m,) str: its flight mode (pymavlink's name), "+armed" when armed


@dataclass(frozen=True)
class RigSeries:
    t_s: np.ndarray
    heave_m: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray


@dataclass(frozen=True)
class DriveSeries:
    t_s: np.ndarray
    node_id: np.ndarray         # (n,) int
    fault: np.ndarray           # (n,) bool


@dataclass(frozen=True)
class FlightData:
    t0_mono_ns: int
    time_origin: str            # "plan", "start event" or "first message"
    vehicle: PoseSeries | None
    deck: PoseSeries | None
    plans: tuple[PlanRecord, ...]
    setpoints: SetpointSeries | None
    controller: ControllerSeries | None
    events: tuple[EventRecord, ...]
    quality: QualitySeries | None
    rig_commanded: RigSeries | None
    rig_measured: RigSeries | None
    drives: DriveSeries | None
    bounds: dict | None         # input/state bounds (from the plan, else the scenario)
    autopilot: AutopilotSeries | None = None    # from mavlink.tlog (flightlog.review adds it)


def _num(x, default=np.nan) -> float:
    try:
        return default if x is None else float(x)
    except (TypeError, ValueError):
        return default


def _vec(x, n: int) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return np.full(n, np.nan)
    return a if a.shape == (n,) else np.full(n, np.nan)


def _time_origin(messages: dict[str, list]) -> tuple[int, str]:
    for m in messages.get(T.PLAN, []):
        if isinstance(m.data.get("t0_mono_ns"), int):
            return min(int(p.data["t0_mono_ns"]) for p in messages[T.PLAN]
                       if isinstance(p.data.get("t0_mono_ns"), int)), "plan"
    for m in messages.get(T.EVENTS, []):
        if m.data.get("kind") == T.EVENT_START:
            return m.t_mono_ns, "start event"
    firsts = [v[0].t_mono_ns for v in messages.values() if v]
    return (min(firsts) if firsts else 0), "first message"


def _poses(msgs, t0: int) -> PoseSeries | None:
    rows = []
    for m in msgs:
        try:
            pose = m.data["pose"]
            p, o = pose["position"], pose["orientation"]
            rows.append(((m.t_mono_ns - t0) / 1e9, float(p["x"]), float(p["y"]), float(p["z"]),
                         float(o["w"]), float(o["x"]), float(o["y"]), float(o["z"])))
        except (KeyError, TypeError, ValueError):
            continue
    if not rows:
        return None
    a = np.array(sorted(rows))
    return PoseSeries(a[:, 0], a[:, 1:4], a[:, 4:8])


def _plans(msgs, t0: int) -> tuple[PlanRecord, ...]:
    out = []
    for m in msgs:
        d = m.data
        try:
            t_s = np.asarray(d["t_s"], float)
            n = t_s.shape[0]

            def col(key, w):
                v = d.get(key)
                a = np.full((n, w), np.nan) if v is None else np.asarray(v, float).reshape(n, w)
                return a if w > 1 else a[:, 0]
            traj = Trajectory(t_s, col("position_m", 3), col("velocity_mps", 3), col("acceleration_mps2", 3),
                              col("euler_rad", 3), col("body_rate_radps", 3), col("thrust_n", 1), col("torque_nm", 3))
            t0_plan = (int(d["t0_mono_ns"]) - t0) / 1e9
        except (KeyError, TypeError, ValueError):
            continue
        if n < 2:
            continue
        out.append(PlanRecord(t0_plan, _num(d.get("t_f_s"), float(t_s[-1])),
                              None if d.get("solve_time_s") is None else _num(d.get("solve_time_s")),
                              str(d.get("status", "solved")), traj,
                              d.get("bounds") if isinstance(d.get("bounds"), dict) else None,
                              d["plan_id"] if isinstance(d.get("plan_id"), int) else None))
    return tuple(sorted(out, key=lambda p: p.t0_s))


def _setpoints(msgs, t0: int) -> SetpointSeries | None:
    rows = []
    for m in msgs:
        d = m.data
        t_sent = d.get("t_sent_ns", m.t_mono_ns)
        if not isinstance(t_sent, (int, float)):
            continue
        t_sched = d.get("t_sched_ns")
        rows.append(((t_sent - t0) / 1e9, np.nan if not isinstance(t_sched, (int, float)) else (t_sched - t0) / 1e9,
                     _num(d.get("thrust_n")), _num(d.get("thrust_norm")), *_vec(d.get("body_rate_radps"), 3),
                     *_vec(d.get("q_enu_flu"), 4), 1.0 if d.get("failsafe") else 0.0))
    if not rows:
        return None
    a = np.array(rows)
    a = a[np.argsort(a[:, 0], kind="stable")]
    return SetpointSeries(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4:7], a[:, 7:11], a[:, 11] > 0.5)


def _rig(msgs, t0: int) -> RigSeries | None:
    rows = [((m.t_mono_ns - t0) / 1e9, _num(m.data.get("heave_m")), _num(m.data.get("roll_rad")),
             _num(m.data.get("pitch_rad"))) for m in msgs]
    if not rows:
        return None
    a = np.array(sorted(rows))
    return RigSeries(a[:, 0], a[:, 1], a[:, 2], a[:, 3])


def _fault_flag(v) -> bool:
    if isinstance(v, str):
        return v.strip().lower() not in ("", "none", "no", "false", "0", "ok")
    return bool(v)


def extract(messages: dict[str, list], scenario_bounds: dict | None = None) -> FlightData:
    """Arrays of every known topic (``messages``: topic -> list of :class:`flightlog.reader.Message`)."""
    t0, origin = _time_origin(messages)
    plans = _plans(messages.get(T.PLAN, []), t0)
    events = tuple(sorted((EventRecord((m.t_mono_ns - t0) / 1e9, str(m.data.get("kind", "")),
                                       str(m.data.get("text", "")),
                                       {k: v for k, v in m.data.items() if k not in ("kind", "text")})
                           for m in messages.get(T.EVENTS, [])), key=lambda e: e.t_s))
    q = messages.get(T.MOCAP_QUALITY, [])
    quality = None
    if q:
        order = np.argsort([m.t_mono_ns for m in q], kind="stable")
        quality = QualitySeries(np.array([(q[i].t_mono_ns - t0) / 1e9 for i in order]),
                                np.array([str(q[i].data.get("body", "vehicle")) for i in order]),
                                np.array([bool(q[i].data.get("tracking_valid", True)) for i in order]))
    c = messages.get(T.CONTROLLER, [])
    controller = None
    if c:
        order = np.argsort([m.t_mono_ns for m in c], kind="stable")
        a = np.array([((c[i].t_mono_ns - t0) / 1e9, *_vec(c[i].data.get("position_error_m"), 3)) for i in order])
        controller = ControllerSeries(a[:, 0], a[:, 1:4], np.array([str(c[i].data.get("phase") or "") for i in order]))
    dr = messages.get(T.RIG_DRIVE, [])
    drives = None
    if dr:
        rows = sorted(((m.t_mono_ns - t0) / 1e9, int(_num(m.data.get("node_id"), -1)), _fault_flag(m.data.get("fault")))
                      for m in dr)
        drives = DriveSeries(np.array([r[0] for r in rows]), np.array([r[1] for r in rows]),
                             np.array([r[2] for r in rows], dtype=bool))
    bounds = next((p.bounds for p in plans if p.bounds), None) or scenario_bounds
    return FlightData(t0, origin, _poses(messages.get(T.VEHICLE_POSE, []), t0), _poses(messages.get(T.DECK_POSE, []), t0),
                      plans, _setpoints(messages.get(T.SETPOINT, []), t0), controller, events, quality,
                      _rig(messages.get(T.RIG_COMMANDED, []), t0), _rig(messages.get(T.RIG_MEASURED, []), t0),
                      drives, bounds)


def autopilot_from_tlog(records, t0_mono_ns: int, mono0_ns: int, wall0_ns: int) -> AutopilotSeries | None:
    """The autopilot's ATTITUDE and HEARTBEAT messages of a .tlog (``records``: (t_us since the
    epoch, packet bytes), flightlog.reader.read_tlog_records) on the run's time axis: a record's
    wall time maps back to the monotonic clock through the recorder's (mono0, wall0) pair. The
    ground station's own heartbeats (MAV_TYPE_GCS) are left out. None without either message."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mavlink2

    from frames import euler_to_quat, q_ned_frd_to_q_enu_flu, quat_to_euler
    def parser():
        m = mavlink2.MAVLink(None)
        m.robust_parsing = True
        return m
    mav = parser()
    att_t, att, hb_t, modes = [], [], [], []
    for t_us, pkt in records:
        try:
            msgs = mav.parse_buffer(pkt) or []
        except Exception:  # noqa: BLE001 - a corrupt packet is skipped, as robust parsing does
            msgs = []
        if not msgs:    # each record is one packet: what a bad one left in the parser goes with it
            mav = parser()
            continue
        t_s = (mono0_ns + (int(t_us) * 1000 - wall0_ns) - t0_mono_ns) / 1e9
        for m in msgs:
            kind = m.get_type()
            if kind == "ATTITUDE":
                q = q_ned_frd_to_q_enu_flu(euler_to_quat([m.roll, m.pitch, m.yaw]))
                att_t.append(t_s)
                att.append(quat_to_euler(q))
            elif kind == "HEARTBEAT" and m.type != mavlink2.MAV_TYPE_GCS:
                armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                hb_t.append(t_s)
                modes.append(mavutil.mode_string_v10(m) + ("+armed" if armed else ""))
    if not att_t and not hb_t:
        return None
    return AutopilotSeries(np.array(att_t), np.array(att).reshape(-1, 3), np.array(hb_t), np.array(modes, dtype=str))
