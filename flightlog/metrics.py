"""Review metrics: pure functions over :class:`flightlog.series.FlightData` (arrays in, numbers out).

Every key of :func:`review_metrics` is documented in docs/flightlog.md (the review keys). ``None`` (JSON
null) means the run has no such thing (no touchdown, no setpoints, no plan, ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightlog import topics as T
from flightlog.series import FlightData, PlanRecord, PoseSeries, RigSeries, SetpointSeries
from frames import quat_to_matrix, rotation_angle_between


@dataclass(frozen=True)
class ReviewParams:
    """Thresholds of the review (SI units)."""

    late_fraction: float = 0.5        # sent more than this many nominal periods after its deadline: a miss
    max_pose_gap_s: float = 0.1       # no mocap pose for longer than this: a dropout
    velocity_window_s: float = 0.1    # touchdown velocities: quadratic least squares over [t_td - w, t_td]
    rig_lag_max_s: float = 0.2        # deck tracking: delays searched for the best fit ...
    rig_lag_step_s: float = 0.001     # ... on this grid
    rig_lag_ticks: int | None = None  # or a known pipeline delay in ticks (no search)


# ---------------------------------------------------------------- small helpers

def _f(x) -> float | None:
    """A finite float or None (JSON null)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def interp_position(s: PoseSeries, t_s: float) -> np.ndarray:
    return np.array([np.interp(t_s, s.t_s, s.p_m[:, i]) for i in range(3)])


def nearest_attitude(s: PoseSeries, t_s: float) -> np.ndarray:
    """Rotation matrix of the last pose sample at or before t_s (the first if none)."""
    i = int(np.searchsorted(s.t_s, t_s, side="right")) - 1
    return quat_to_matrix(s.q_wxyz[max(i, 0)])


def velocity_before(s: PoseSeries, t_s: float, window_s: float) -> np.ndarray | None:
    """Velocity (m/s) at t_s from the samples in [t_s - window_s, t_s]: the slope at t_s of a
    least-squares quadratic (a line with fewer than 4 samples; None with fewer than 2).

    Only samples before the instant count: after touchdown the vehicle moves with the deck. The
    quadratic removes the lag a straight line would have (half the window times the acceleration).
    """
    m = (s.t_s >= t_s - window_s - 1e-12) & (s.t_s <= t_s + 1e-12)
    n = int(np.count_nonzero(m))
    if n < 2:
        return None
    t = s.t_s[m] - t_s
    A = np.column_stack([t ** 2, t, np.ones_like(t)]) if n >= 4 else np.column_stack([t, np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(A, s.p_m[m], rcond=None)
    return coef[-2]


def active_plan_reference(plans: tuple[PlanRecord, ...], t_s: np.ndarray) -> np.ndarray:
    """Planned position (n, 3) at each run time: the latest plan started at or before t, nan outside
    every plan's [t0, t0 + t_f]."""
    ref = np.full((len(t_s), 3), np.nan)
    starts = np.array([p.t0_s for p in plans])
    idx = np.searchsorted(starts, t_s, side="right") - 1
    for k, p in enumerate(plans):
        m = idx == k
        if not np.any(m):
            continue
        tau = t_s[m] - p.t0_s
        inside = (tau >= 0.0) & (tau <= p.traj.t_s[-1] + 1e-9)
        r = np.column_stack([np.interp(tau, p.traj.t_s, p.traj.position_m[:, i]) for i in range(3)])
        r[~inside] = np.nan
        ref[m] = r
    return ref


def merge_intervals(iv: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for a, b in sorted(iv):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


# ---------------------------------------------------------------- metric groups

def outcome(data: FlightData, summary_run: dict | None, truncated: bool) -> str:
    """The last ``outcome`` event's text; else the summary's ``run.outcome``; else unknown, with
    where the record ends (a killed ground station's run: its last phase and event, and when)."""
    outs = [e for e in data.events if e.kind == T.EVENT_OUTCOME]
    if outs:
        return outs[-1].text
    if isinstance(summary_run, dict) and isinstance(summary_run.get("outcome"), str):
        return summary_run["outcome"]
    text = "unknown: no outcome recorded" + (" (log truncated)" if truncated else "")
    if not data.events:
        return text
    last = data.events[-1]
    phase = next((e for e in reversed(data.events) if e.kind == T.EVENT_PHASE), None)
    where = f"; the record ends at {last.t_s:.2f} s"
    if phase is not None:
        where += f", in phase {phase.fields.get('phase') or phase.text} (since {phase.t_s:.2f} s)"
    return text + where + f", last event {last.kind}: {last.text[:80]}"


def touchdown_metrics(data: FlightData, params: ReviewParams) -> dict:
    """Touchdown errors against the deck: the detector's numbers in the ``touchdown`` event where it
    gave them, else computed from /vehicle/pose and /deck/pose at the event's time."""
    keys = ("touchdown_time_s", "touchdown_source", "touchdown_position_error_m",
            "touchdown_relative_velocity_mps", "touchdown_attitude_error_deg")
    out = dict.fromkeys(keys)
    tds = [e for e in data.events if e.kind == T.EVENT_TOUCHDOWN]
    if not tds:
        return out
    ev = tds[0]
    t = ev.t_s
    out["touchdown_time_s"] = t
    computed = {}
    v, d = data.vehicle, data.deck
    if v is not None and d is not None and v.t_s[0] <= t and d.t_s[0] <= t:
        computed["touchdown_position_error_m"] = float(np.linalg.norm(interp_position(v, t) - interp_position(d, t)))
        vv, vd = velocity_before(v, t, params.velocity_window_s), velocity_before(d, t, params.velocity_window_s)
        if vv is not None and vd is not None:
            computed["touchdown_relative_velocity_mps"] = float(np.linalg.norm(vv - vd))
        computed["touchdown_attitude_error_deg"] = math.degrees(
            rotation_angle_between(nearest_attitude(v, t), nearest_attitude(d, t)))
    sources = set()
    for k, name in (("touchdown_position_error_m", "position_error_m"),
                    ("touchdown_relative_velocity_mps", "relative_velocity_mps"),
                    ("touchdown_attitude_error_deg", "attitude_error_deg")):
        if _f(ev.fields.get(name)) is not None:
            out[k] = _f(ev.fields[name])
            sources.add("event")
        elif k in computed:
            out[k] = _f(computed[k])
            sources.add("poses")
    out["touchdown_source"] = "+".join(sorted(sources)) if sources else None
    return out


def tracking_metrics(data: FlightData) -> dict:
    """RMS and peak of |p_flown - p_planned| (m) over the samples inside an active plan, up to touchdown."""
    out = {"tracking_rms_m": None, "tracking_peak_m": None, "tracking_samples": 0}
    v = data.vehicle
    if v is None or not data.plans:
        return out
    t_end = next((e.t_s for e in data.events if e.kind == T.EVENT_TOUCHDOWN), np.inf)
    m = v.t_s <= t_end
    ref = active_plan_reference(data.plans, v.t_s[m])
    e = np.linalg.norm(v.p_m[m] - ref, axis=1)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return out
    out.update(tracking_rms_m=float(np.sqrt(np.mean(e ** 2))), tracking_peak_m=float(np.max(e)),
               tracking_samples=int(e.size))
    return out


def deadline_misses(t_sched_s, t_sent_s, late_fraction: float = 0.5) -> dict:
    """The one definition of the setpoint loop's deadline misses (the flight's summary, its printout
    and the review all use it). A miss is a setpoint sent more than ``late_fraction`` of the nominal
    period (the median spacing of the deadlines) after its deadline, or a deadline slot between two
    setpoints with none. Returns ``misses``, ``skipped_slots`` (those of them without a setpoint),
    ``late_ms_p99`` and ``late_ms_max`` (sent minus deadline); None where fewer than two deadlines."""
    sched = np.asarray(t_sched_s, float)
    sent = np.asarray(t_sent_s, float)
    ok = np.isfinite(sched) & np.isfinite(sent)
    out = {"misses": None, "skipped_slots": None, "late_ms_p99": None, "late_ms_max": None}
    if np.count_nonzero(ok) < 2:
        return out
    ds = np.diff(sched[ok])
    nominal = float(np.median(ds))
    late = sent[ok] - sched[ok]
    skipped = int(np.sum(np.maximum(np.round(ds / nominal) - 1, 0))) if nominal > 0 else 0
    out.update(misses=int(np.count_nonzero(late > late_fraction * nominal)) + skipped, skipped_slots=skipped,
               late_ms_p99=float(np.percentile(late, 99) * 1e3), late_ms_max=float(np.max(late) * 1e3))
    return out


def setpoint_metrics(sp: SetpointSeries | None, params: ReviewParams) -> dict:
    """Rate and jitter of the setpoint stream from t_sent; deadline misses from t_sched.

    Deadline misses as :func:`deadline_misses` counts them.
    """
    keys = ("setpoints", "setpoint_rate_hz", "setpoint_period_p50_ms", "setpoint_period_p99_ms",
            "setpoint_period_max_ms", "setpoint_late_p99_ms", "setpoint_late_max_ms", "deadline_misses",
            "setpoints_failsafe")
    out = dict.fromkeys(keys)
    if sp is None or sp.t_sent_s.size == 0:
        return out
    n = sp.t_sent_s.size
    out["setpoints"] = int(n)
    out["setpoints_failsafe"] = int(np.count_nonzero(sp.failsafe))
    if n < 2:
        return out
    periods_ms = np.diff(sp.t_sent_s) * 1e3
    span = sp.t_sent_s[-1] - sp.t_sent_s[0]
    out["setpoint_rate_hz"] = _f((n - 1) / span) if span > 0 else None
    out["setpoint_period_p50_ms"] = float(np.percentile(periods_ms, 50))
    out["setpoint_period_p99_ms"] = float(np.percentile(periods_ms, 99))
    out["setpoint_period_max_ms"] = float(np.max(periods_ms))
    dm = deadline_misses(sp.t_sched_s, sp.t_sent_s, params.late_fraction)
    out.update(deadline_misses=dm["misses"], setpoint_late_p99_ms=dm["late_ms_p99"],
               setpoint_late_max_ms=dm["late_ms_max"])
    return out


def replan_metrics(data: FlightData) -> dict:
    plans = data.plans
    out = {"planned_t_f_s": None, "initial_solve_time_s": None, "replans": None,
           "replan_solve_times_s": None, "replan_solve_time_max_s": None}
    if not plans:
        return out
    out["planned_t_f_s"] = _f(plans[0].t_f_s)
    out["initial_solve_time_s"] = _f(plans[0].solve_time_s)
    times = [_f(p.solve_time_s) for p in plans[1:]]
    out["replans"] = len(plans) - 1
    out["replan_solve_times_s"] = times
    known = [t for t in times if t is not None]
    out["replan_solve_time_max_s"] = max(known) if known else None
    return out


def planner_cpu_over_model(data: FlightData) -> float | None:
    """The median, over the run's solved plans, of the solve's own time (``measured_s``: its CPU
    on a lockstep clock) over the time the flight used (``solve_time_s``: the planner worker's
    latency model there); None without such a plan. On a lockstep clock above 1, the dry run's
    plans came sooner than this host would have made them in flight (on the host's clock the two
    times are one)."""
    r = [float(e.fields["measured_s"]) / float(e.fields["solve_time_s"]) for e in data.events
         if e.kind == T.EVENT_REPLAN and e.fields.get("status") == "solved"
         and _positive(e.fields.get("measured_s")) and _positive(e.fields.get("solve_time_s"))]
    return float(np.median(r)) if r else None


def _positive(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def in_flight_replans(data: FlightData) -> dict:
    """The replans asked after the landing's ``start`` event: ``asked`` (their plan ids), the solve
    times of those ``solved`` (s), ``took_over`` (the plans that started after the landing's
    start) and, for each of those, ``end_shift_s``: how far from the started plan's end it lands
    (a time-consistent hand-over: ~0), and ``start_jump_m``: how far its first position is from
    the plan before it (by start time) at that instant (a replan that starts on the flown plan: ~0).
    Empty when there was no start."""
    starts = [e.t_s for e in data.events if e.kind == T.EVENT_START]
    out = {"asked": [], "solved_s": [], "took_over": [], "end_shift_s": [], "start_jump_m": []}
    if not starts:
        return out
    t_start = starts[0]
    asked = [e.fields.get("plan") for e in data.events if e.kind == "plan_request" and e.t_s > t_start]
    out["asked"] = asked
    out["solved_s"] = [e.fields.get("solve_time_s") for e in data.events if e.kind == T.EVENT_REPLAN
                       and e.fields.get("plan") in asked and e.fields.get("status") == "solved"]
    started = [p for p in data.plans if abs(p.t0_s - t_start) < 1e-6]
    handed = {e.fields.get("plan") for e in data.events if e.kind == "handover" and e.t_s >= t_start}
    # a plan replaced before its start never took over: where plans carry their ids, the hand-over
    # events say which did
    out["took_over"] = [p for p in data.plans if p.t0_s > t_start + 1e-6
                        and (p.plan_id is None or p.plan_id in handed)]
    if started:
        end = started[-1].t0_s + started[-1].t_f_s
        out["end_shift_s"] = [p.t0_s + p.t_f_s - end for p in out["took_over"]]
    for p in out["took_over"]:
        prev = None
        for q in data.plans:      # the latest start before p's; of equal ones the last logged
            if t_start - 1e-6 <= q.t0_s < p.t0_s - 1e-6 and (prev is None or q.t0_s >= prev.t0_s):
                prev = q
        t = p.t0_s - prev.t0_s
        at = [np.interp(t, prev.traj.t_s, prev.traj.position_m[:, i]) for i in range(3)]
        out["start_jump_m"].append(float(np.linalg.norm(p.traj.position_m[0] - np.asarray(at))))
    return out


def mocap_metrics(data: FlightData, params: ReviewParams) -> dict:
    """Dropouts: intervals in which a tracked body had no pose for longer than ``max_pose_gap_s`` or
    was flagged ``tracking_valid = false``; overlapping intervals of one body count once."""
    out = {"mocap_dropouts": None, "mocap_dropout_longest_s": None}
    bodies: dict[str, list[tuple[float, float]]] = {}
    have = False
    for name, s in (("vehicle", data.vehicle), ("deck", data.deck)):
        if s is None:
            continue
        have = True
        gaps = np.diff(s.t_s)
        for i in np.nonzero(gaps > params.max_pose_gap_s)[0]:
            bodies.setdefault(name, []).append((float(s.t_s[i]), float(s.t_s[i + 1])))
    q = data.quality
    if q is not None:
        have = True
        for name in np.unique(q.body):
            m = q.body == name
            t, valid = q.t_s[m], q.tracking_valid[m]
            i = 0
            while i < t.size:
                if not valid[i]:
                    j = i
                    while j + 1 < t.size and not valid[j + 1]:
                        j += 1
                    end = t[j + 1] if j + 1 < t.size else t[j]
                    bodies.setdefault(str(name), []).append((float(t[i]), float(end)))
                    i = j + 1
                else:
                    i += 1
    if not have:
        return out
    merged = [iv for ivs in bodies.values() for iv in merge_intervals(ivs)]
    out["mocap_dropouts"] = len(merged)
    out["mocap_dropout_longest_s"] = max((b - a for a, b in merged), default=0.0)
    return out


def failsafe_metrics(data: FlightData) -> dict:
    fs = [e for e in data.events if e.kind == T.EVENT_FAILSAFE]
    return {"failsafe_events": len(fs), "failsafes": [{"t_s": e.t_s, "text": e.text} for e in fs]}


def _same_tick_index(cmd: RigSeries, meas: RigSeries) -> np.ndarray | None:
    """Index of the commanded sample logged at exactly each measured sample's time, if every
    measured sample has one (a rig loop that logs both per tick); else None."""
    if cmd.t_s.size < 2 or meas.t_s.size == 0:
        return None
    idx = np.clip(np.searchsorted(cmd.t_s, meas.t_s), 0, cmd.t_s.size - 1)
    return idx if np.array_equal(cmd.t_s[idx], meas.t_s) else None


def _rig_errors(cmd: RigSeries, meas: RigSeries, attr: str, lag_s: float = 0.0, shift: int | None = None):
    """measured - commanded, the command taken ``shift`` ticks earlier (same-tick logs) or at t - lag_s."""
    c, y = getattr(cmd, attr), getattr(meas, attr)
    if shift is not None:
        idx = _same_tick_index(cmd, meas) - shift
        ok = idx >= 0
        e = y[ok] - c[idx[ok]]
    else:
        t = meas.t_s
        m = (t - lag_s >= cmd.t_s[0]) & (t - lag_s <= cmd.t_s[-1])
        e = y[m] - np.interp(t[m] - lag_s, cmd.t_s, c)
    return e[np.isfinite(e)]


def _rms(e: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(e ** 2))) if e.size else None


def _rms_against(cmd: RigSeries, meas: RigSeries, attr: str) -> float | None:
    """RMS of measured(t) - commanded(t) over the measured samples the command covers."""
    if cmd.t_s.size < 2:
        return None
    return _rms(_rig_errors(cmd, meas, attr))


_RIG_DOFS = ("heave_m", "roll_rad", "pitch_rad")


def rig_lag(cmd: RigSeries, meas: RigSeries, params: ReviewParams) -> tuple[float, int | None] | None:
    """The delay by which the measured deck pose best follows the command: (lag_s, ticks or None).

    When every measured sample was logged on the tick of a commanded one, the delay is a whole
    number of ticks (measured k against commanded k - n, as a CSP pipeline pairs them) and lag_s is
    n times the median tick; otherwise a time delay on a ``rig_lag_step_s`` grid with the command
    interpolated. Up to ``rig_lag_max_s``; best = least sum over DOFs of the squared error, each
    DOF scaled by its commanded spread so metres and radians weigh alike. None if nothing moves.
    """
    if cmd.t_s.size < 2:
        return None
    scale = {a: float(np.nanstd(getattr(cmd, a))) for a in _RIG_DOFS}
    dofs = [a for a in _RIG_DOFS if scale[a] > 1e-9]
    if not dofs:
        return None
    tick = float(np.median(np.diff(cmd.t_s)))
    same_tick = _same_tick_index(cmd, meas) is not None
    if params.rig_lag_ticks is not None:
        n = int(params.rig_lag_ticks)
        return (n * tick, n) if same_tick else (n * tick, None)
    if same_tick and tick > 0:
        cands = [(n * tick, n) for n in range(int(round(params.rig_lag_max_s / tick)) + 1)]
    else:
        cands = [(float(x), None) for x in np.arange(0.0, params.rig_lag_max_s + 1e-12, params.rig_lag_step_s)]
    best, best_cost = None, np.inf
    for lag, n in cands:
        r = [_rms(_rig_errors(cmd, meas, a, lag, n)) for a in dofs]
        if any(x is None for x in r):
            continue
        cost = sum((x / scale[a]) ** 2 for x, a in zip(r, dofs))
        if cost < best_cost - 1e-15:
            best, best_cost = (lag, n), cost
    return best


def rig_metrics(data: FlightData, params: ReviewParams = ReviewParams()) -> dict:
    """Deck tracking (measured minus commanded at the same instant, commanded interpolated; and again
    after removing the best-fitting delay) and drive faults (onsets of a fault per node)."""
    out = {"rig_heave_rms_error_m": None, "rig_roll_rms_error_deg": None, "rig_pitch_rms_error_deg": None,
           "rig_lag_s": None, "rig_heave_rms_error_lagged_m": None, "rig_roll_rms_error_lagged_deg": None,
           "rig_pitch_rms_error_lagged_deg": None, "rig_drive_faults": None}
    c, m = data.rig_commanded, data.rig_measured
    deg = lambda x: None if x is None else math.degrees(x)  # noqa: E731
    if c is not None and m is not None:
        out["rig_heave_rms_error_m"] = _rms_against(c, m, "heave_m")
        out["rig_roll_rms_error_deg"] = deg(_rms_against(c, m, "roll_rad"))
        out["rig_pitch_rms_error_deg"] = deg(_rms_against(c, m, "pitch_rad"))
        best = rig_lag(c, m, params)
        if best is not None:
            lag, n = best
            out["rig_lag_s"] = lag
            out["rig_heave_rms_error_lagged_m"] = _rms(_rig_errors(c, m, "heave_m", lag, n))
            out["rig_roll_rms_error_lagged_deg"] = deg(_rms(_rig_errors(c, m, "roll_rad", lag, n)))
            out["rig_pitch_rms_error_lagged_deg"] = deg(_rms(_rig_errors(c, m, "pitch_rad", lag, n)))
    d = data.drives
    if d is not None:
        onsets = 0
        for node in np.unique(d.node_id):
            f = d.fault[d.node_id == node]
            onsets += int(f[0]) + int(np.count_nonzero(f[1:] & ~f[:-1]))
        out["rig_drive_faults"] = onsets
    return out


def run_kind(data: FlightData) -> str:
    if data.setpoints is not None or data.vehicle is not None or data.plans:
        return "flight"
    if data.rig_commanded is not None or data.rig_measured is not None or data.drives is not None:
        return "rig"
    return "other"


def review_metrics(data: FlightData, *, summary_run: dict | None = None, truncated: bool = False,
                   params: ReviewParams = ReviewParams()) -> dict:
    """All review metrics as one flat dict (the ``land review --json`` object, minus run bookkeeping)."""
    out: dict = {"run_kind": run_kind(data), "outcome": outcome(data, summary_run, truncated),
                 "time_origin": data.time_origin}
    td = touchdown_metrics(data, params)
    out.update(td)
    rp = replan_metrics(data)
    # Time to land runs from the first plan's start (the moment the vehicle began to fly it).
    out["time_to_land_s"] = (td["touchdown_time_s"] - data.plans[0].t0_s
                             if (td["touchdown_time_s"] is not None and data.plans) else None)
    out["planned_t_f_s"] = rp["planned_t_f_s"]
    out.update(tracking_metrics(data))
    out.update(setpoint_metrics(data.setpoints, params))
    out.update({k: v for k, v in rp.items() if k != "planned_t_f_s"})
    out.update(mocap_metrics(data, params))
    out.update(failsafe_metrics(data))
    out.update(rig_metrics(data, params))
    return out
