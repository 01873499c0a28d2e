"""Review metrics against closed forms: synthetic runs with known answers and hand-built arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightlog import topics as T
from flightlog.metrics import (ReviewParams, active_plan_reference, in_flight_replans, mocap_metrics, outcome,
                               planner_cpu_over_model, review_metrics, setpoint_metrics, velocity_before)
from flightlog.review import review_run
from flightlog.series import (EventRecord, FlightData, PlanRecord, PoseSeries, QualitySeries, SetpointSeries)
from flightlog.synthetic import SyntheticFlight, poly_eval, write_synthetic_flight
from planner.trajectory import Trajectory

REQUIRED_KEYS = ("outcome", "touchdown_position_error_m", "touchdown_relative_velocity_mps",
                 "touchdown_attitude_error_deg", "time_to_land_s", "planned_t_f_s", "tracking_rms_m",
                 "setpoint_rate_hz", "setpoint_period_p50_ms", "setpoint_period_p99_ms", "setpoint_period_max_ms",
                 "deadline_misses", "replans", "mocap_dropouts", "failsafe_events")


def _empty(**kw) -> FlightData:
    base = dict(t0_mono_ns=0, time_origin="plan", vehicle=None, deck=None, plans=(), setpoints=None,
                controller=None, events=(), quality=None, rig_commanded=None, rig_measured=None, drives=None,
                bounds=None)
    base.update(kw)
    return FlightData(**base)


def test_synthetic_flight_review_matches_closed_forms(flight):
    run_dir, truth = flight
    m = review_run(run_dir).metrics
    for k in REQUIRED_KEYS:
        assert k in m
    assert m["outcome"] == "landed" and m["run_kind"] == "flight" and m["truncated"] is False
    # Tracking: |e| = A at every pose sample; the reference is the plan's 185 samples interpolated
    # linearly, whose error is at most h^2/8 max|p''| (h the plan's sample spacing).
    p = truth.plan
    h = p.t_s[1] - p.t_s[0]
    interp_bound = h * h / 8 * np.max(np.linalg.norm(p.acceleration_mps2, axis=1))
    assert abs(m["tracking_rms_m"] - truth.tracking_error_m) <= interp_bound
    assert abs(m["tracking_peak_m"] - truth.tracking_error_m) <= interp_bound
    assert m["tracking_samples"] > 300
    # Touchdown at a pose sample: the position error is exactly A, the attitude error is the angle of
    # the relative rotation (here checked against 2 acos|q_v . q_d|, an independent formula).
    assert m["touchdown_source"] == "poses"
    assert m["touchdown_position_error_m"] == pytest.approx(truth.touchdown_position_error_m, abs=1e-9)
    assert m["touchdown_attitude_error_deg"] == pytest.approx(truth.touchdown_attitude_error_deg, abs=1e-6)
    # Relative velocity from a quadratic least-squares fit over the window W before touchdown: a
    # cubic term (j/6) t^3 leaves a slope error of 0.1 j W^2 at the window's end (Legendre: the
    # residual of x^3 is (2/5) P3, P3'(1) = 6, on a half-width of W/2). j bounds the third
    # derivative of vehicle minus deck: the plan's jerk + A w^3 of the tracking error + the heave's.
    W = ReviewParams().velocity_window_s
    jerk_plan = np.max(np.abs(np.gradient(p.acceleration_mps2, p.t_s, axis=0)))
    j = jerk_plan + truth.tracking_error_m * 5.0 ** 3 + 0.10 * math.pi ** 3
    assert abs(m["touchdown_relative_velocity_mps"] - truth.touchdown_relative_velocity_mps) <= 0.1 * j * W * W
    assert m["time_to_land_s"] == pytest.approx(truth.t_f_s, abs=1e-9)
    assert m["planned_t_f_s"] == pytest.approx(truth.t_f_s)
    # Setpoints: 300 sent, 3 sent 0.7 periods late and 1 slot skipped -> 4 deadline misses.
    assert m["setpoints"] == truth.setpoints
    assert m["deadline_misses"] == truth.late_setpoints + truth.skipped_setpoints
    assert m["setpoint_period_max_ms"] == pytest.approx(20.0, abs=0.6)  # the skipped slot, +- jitter
    assert m["setpoint_period_p50_ms"] == pytest.approx(10.0, abs=0.1)
    assert m["setpoint_late_max_ms"] == pytest.approx(7.0, abs=1e-6)
    span_s = 3.0 + 0.2e-3  # first to last send, +- jitter of a fraction of a ms
    assert m["setpoint_rate_hz"] == pytest.approx((truth.setpoints - 1) / span_s, rel=1e-3)
    assert m["replans"] == truth.replans and m["replan_solve_times_s"] == list(truth.replan_solve_times_s)
    assert m["replan_solve_time_max_s"] == max(truth.replan_solve_times_s)
    assert m["mocap_dropouts"] == truth.mocap_dropouts
    assert m["mocap_dropout_longest_s"] == pytest.approx(0.2 + 1 / 120, abs=1e-6)  # gap 1.5..1.7 s, 120 Hz
    assert m["failsafe_events"] == truth.failsafe_events and m["failsafes"][0]["t_s"] == pytest.approx(1.6)
    assert m["mavlink_packets_by_sysid"] == {"1": truth.vehicle_heartbeats,
                                             "255": truth.gcs_heartbeats + truth.attitude_targets}
    for k in ("rig_heave_rms_error_m", "rig_roll_rms_error_deg", "rig_pitch_rms_error_deg", "rig_drive_faults",
              "rig_lag_s", "rig_heave_rms_error_lagged_m"):
        assert m[k] is None


def test_metrics_are_plain_json(flight):
    import json
    m = review_run(flight[0]).metrics
    assert json.loads(json.dumps(m, allow_nan=False)) == m   # no NaN, no numpy types


def test_touchdown_numbers_from_the_event_take_precedence(tmp_path):
    run_dir, truth = write_synthetic_flight(tmp_path, SyntheticFlight(touchdown_fields=True, replans_at_s=(), replan_solve_s=()))
    m = review_run(run_dir).metrics
    assert m["touchdown_source"] == "event"
    assert m["touchdown_relative_velocity_mps"] == truth.touchdown_relative_velocity_mps  # exact: the event's number
    assert m["touchdown_attitude_error_deg"] == truth.touchdown_attitude_error_deg
    assert m["replans"] == 0 and m["replan_solve_times_s"] == []


def test_rig_move_review_matches_closed_forms(rig_move):
    run_dir, truth = rig_move
    m = review_run(run_dir).metrics
    assert m["run_kind"] == "rig" and m["outcome"] == "completed" and m["mode"] == "rig move"
    # measured = commanded delayed by tau: RMS error sqrt(2) A sin(w tau / 2) over whole periods
    assert m["rig_heave_rms_error_m"] == pytest.approx(truth.heave_rms_error_m, rel=1e-3)
    assert m["rig_roll_rms_error_deg"] == pytest.approx(truth.roll_rms_error_deg, rel=1e-3)
    assert m["rig_pitch_rms_error_deg"] == pytest.approx(truth.pitch_rms_error_deg, rel=1e-3)
    # the best-fitting delay is the one put in, and removing it leaves only interpolation error
    # (commanded at 100 Hz, linear: |error| <= A w^2 h^2 / 8, h = 10 ms)
    assert m["rig_lag_s"] == pytest.approx(truth.delay_s, abs=1e-9)
    assert m["rig_heave_rms_error_lagged_m"] <= 0.10 * math.pi ** 2 * 0.01 ** 2 / 8
    assert m["rig_roll_rms_error_lagged_deg"] <= math.degrees(0.1745 * 2.5132741 ** 2 * 0.01 ** 2 / 8)
    assert m["rig_pitch_rms_error_lagged_deg"] <= math.degrees(0.1745 * 1.8849556 ** 2 * 0.01 ** 2 / 8)
    assert m["rig_drive_faults"] == truth.drive_faults
    assert m["can_frames"] == truth.can_frames
    for k in REQUIRED_KEYS:
        if k not in ("outcome", "failsafe_events"):
            assert m[k] is None, k
    assert m["failsafe_events"] == 0


def test_setpoint_metrics_on_exact_arrays():
    P = 0.01
    k = np.arange(101)
    sched = k * P
    sent = sched + 0.001
    sp = lambda s, d: SetpointSeries(s, d, np.ones(s.size), np.ones(s.size), np.zeros((s.size, 3)),  # noqa: E731
                                     np.tile([1.0, 0, 0, 0], (s.size, 1)), np.zeros(s.size, bool))
    m = setpoint_metrics(sp(sent, sched), ReviewParams())
    assert m["setpoint_rate_hz"] == pytest.approx(100.0)
    assert m["setpoint_period_p50_ms"] == pytest.approx(10.0)
    assert m["setpoint_period_max_ms"] == pytest.approx(10.0)
    assert m["deadline_misses"] == 0 and m["setpoint_late_max_ms"] == pytest.approx(1.0)
    late = sent.copy()
    late[50] = sched[50] + 0.51 * P          # just past half a period: a miss
    late[60] = sched[60] + 0.49 * P          # just inside: not a miss
    m = setpoint_metrics(sp(late, sched), ReviewParams())
    assert m["deadline_misses"] == 1
    keep = np.ones(101, bool)
    keep[[20, 70, 71]] = False               # three empty slots
    m = setpoint_metrics(sp(sent[keep], sched[keep]), ReviewParams())
    assert m["deadline_misses"] == 3 and m["setpoint_period_max_ms"] == pytest.approx(30.0)
    assert setpoint_metrics(None, ReviewParams())["setpoint_rate_hz"] is None


def test_velocity_before_is_exact_on_a_quadratic_and_ignores_samples_after():
    t = np.arange(0, 1.0, 1 / 120)
    p = np.column_stack([1 + 2 * t - 3 * t ** 2, 0 * t, 0.5 * t ** 2])
    p[t > 0.5] = 0.0                               # what happens after the instant must not count
    v = velocity_before(PoseSeries(t, p, np.tile([1.0, 0, 0, 0], (t.size, 1))), 0.5, 0.1)
    assert v == pytest.approx([2 - 6 * 0.5, 0.0, 0.5], abs=1e-9)


def test_mocap_dropouts_merge_overlapping_gap_and_invalid_flags():
    t = np.arange(0, 3.0, 0.01)
    keep = ~((t >= 1.0) & (t < 1.2))
    q = np.tile([1.0, 0, 0, 0], (t.size, 1))
    vehicle = PoseSeries(t[keep], np.zeros((keep.sum(), 3)), q[keep])
    deck = PoseSeries(t, np.zeros((t.size, 3)), q)
    valid_v = ~((t >= 1.1) & (t < 1.3))           # overlaps the vehicle's gap: one dropout
    valid_d = ~((t >= 2.0) & (t < 2.05))          # the deck's own: a second
    quality = QualitySeries(np.concatenate([t, t]), np.array(["vehicle"] * t.size + ["deck"] * t.size),
                            np.concatenate([valid_v, valid_d]))
    m = mocap_metrics(_empty(vehicle=vehicle, deck=deck, quality=quality), ReviewParams())
    assert m["mocap_dropouts"] == 2
    assert m["mocap_dropout_longest_s"] == pytest.approx(1.3 - 0.99, abs=1e-9)  # last good before to first good after
    assert mocap_metrics(_empty(), ReviewParams())["mocap_dropouts"] is None


def test_active_plan_reference_switches_to_the_latest_plan():
    ts = np.linspace(0, 2, 21)
    mk = lambda x: Trajectory(ts, np.column_stack([np.full(21, x), ts, 0 * ts]), np.zeros((21, 3)),  # noqa: E731
                              np.zeros((21, 3)), np.zeros((21, 3)), np.zeros((21, 3)), np.ones(21), np.zeros((21, 3)))
    plans = (PlanRecord(0.0, 2.0, 0.5, "solved", mk(1.0), None), PlanRecord(1.0, 2.0, 0.1, "solved", mk(5.0), None))
    ref = active_plan_reference(plans, np.array([-0.5, 0.5, 1.5, 2.9, 3.1]))
    assert np.isnan(ref[0]).all() and np.isnan(ref[4]).all()     # before any plan, after the last ends
    assert ref[1] == pytest.approx([1.0, 0.5, 0.0])                # plan 0, 0.5 s into it
    assert ref[2] == pytest.approx([5.0, 0.5, 0.0])                # plan 1 took over at t = 1 s
    assert ref[3] == pytest.approx([5.0, 1.9, 0.0])


def test_in_flight_replans_measure_the_hand_over_against_the_plan_before():
    ts = np.linspace(0, 2, 21)

    def plan(t0, x0, t_f):   # along x at 1 m/s from x0, landing at t0 + t_f
        tr = Trajectory(ts, np.column_stack([x0 + ts, 0 * ts, 0 * ts]), np.zeros((21, 3)), np.zeros((21, 3)),
                        np.zeros((21, 3)), np.zeros((21, 3)), np.ones(21), np.zeros((21, 3)))
        return PlanRecord(t0, t_f, 0.5, "solved", tr, None)
    # a refresh at the start instant, a replan on it (0.5 s in: x 0.5), one 3 cm off the one before it
    plans = (plan(0.0, 0.0, 2.0), plan(0.0, 0.0, 2.0), plan(0.5, 0.5, 1.5), plan(1.2, 1.23, 0.85))
    ev = (EventRecord(0.0, T.EVENT_START, "landing plan starts", {}),
          EventRecord(0.1, "plan_request", "", {"plan": 3}), EventRecord(0.45, T.EVENT_REPLAN, "", {"plan": 3,
                                                                                                   "status": "solved",
                                                                                                   "solve_time_s": 0.35}))
    r = in_flight_replans(_empty(plans=plans, events=ev))
    assert r["asked"] == [3] and r["solved_s"] == [0.35]
    assert [p.t0_s for p in r["took_over"]] == [0.5, 1.2]
    assert r["end_shift_s"] == pytest.approx([0.0, 0.05])
    assert r["start_jump_m"] == pytest.approx([0.0, 0.03])     # plan 3 was at x = 0.5 + 0.7 there


def test_outcome_precedence():
    ev = (EventRecord(1.0, T.EVENT_OUTCOME, "aborted: mocap stale", {}),
          EventRecord(2.0, T.EVENT_OUTCOME, "aborted: failsafe climb", {}))
    assert outcome(_empty(events=ev), {"outcome": "landed"}, False) == "aborted: failsafe climb"
    assert outcome(_empty(), {"outcome": "landed"}, False) == "landed"
    assert outcome(_empty(), None, True) == "unknown: no outcome recorded (log truncated)"
    # a ground station killed in the landing: where its record ends, in which phase, and the last event
    cut = (EventRecord(1.0, T.EVENT_PHASE, "hovering", {"phase": "hover"}),
           EventRecord(9.5, T.EVENT_PHASE, "executing plan 2 (t_f 2.576 s)", {"phase": "execute"}),
           EventRecord(10.25, "handover", "plan 3 takes over", {"plan": 3}))
    assert outcome(_empty(events=cut), None, True) == (
        "unknown: no outcome recorded (log truncated); the record ends at 10.25 s, in phase execute "
        "(since 9.50 s), last event handover: plan 3 takes over")
    m = review_metrics(_empty())
    assert m["run_kind"] == "other" and m["failsafe_events"] == 0 and m["touchdown_position_error_m"] is None


def test_synthetic_plan_helpers_are_consistent():
    # the generator's quintic meets its boundary conditions (what every closed form above relies on)
    from flightlog.synthetic import quintic
    c = quintic([0, 0, 2], [0, 0, 0], [0, 0, 0], [1, 1, 0.3], [0.1, 0, -0.3], [0, 0, 0.5], 3.0)
    assert poly_eval(c, 0.0)[0] == pytest.approx([0, 0, 2])
    assert poly_eval(c, 3.0)[0] == pytest.approx([1, 1, 0.3])
    assert poly_eval(c, 3.0, 1)[0] == pytest.approx([0.1, 0, -0.3])
    assert poly_eval(c, 3.0, 2)[0] == pytest.approx([0, 0, 0.5])


def test_deadline_misses_by_hand():
    from flightlog.metrics import deadline_misses
    # 10 ms deadlines; slot 3 has no setpoint; the setpoint of slot 5 went out 6 ms late (> 5 ms),
    # that of slot 6 4 ms late (not a miss)
    sched = np.array([0, 1, 2, 4, 5, 6, 7], float) * 0.01
    sent = sched + np.array([0.0, 0.0, 0.0, 0.0, 0.006, 0.004, 0.0])
    d = deadline_misses(sched, sent)
    assert d["misses"] == 2 and d["skipped_slots"] == 1
    assert d["late_ms_max"] == pytest.approx(6.0)
    assert d["late_ms_p99"] == pytest.approx(np.percentile([0, 0, 0, 0, 6, 4, 0], 99))
    assert deadline_misses(sched[:1], sent[:1])["misses"] is None


def test_planner_cpu_over_model_is_the_median_ratio_of_the_solved_plans():
    def ev(kind, **f):
        return EventRecord(0.0, kind, "", f)
    events = (ev(T.EVENT_REPLAN, status="solved", solve_time_s=1.0, measured_s=3.0),
              ev(T.EVENT_REPLAN, status="solved", solve_time_s=0.5, measured_s=0.5),
              ev(T.EVENT_REPLAN, status="solved", solve_time_s=0.2, measured_s=0.5),
              ev(T.EVENT_REPLAN, status="not solved: IPOPT Maximum_Iterations_Exceeded", solve_time_s=6.0,
                 measured_s=30.0),                                          # not a plan
              ev(T.EVENT_REPLAN, status="solved", solve_time_s=0.1, measured_s=float("nan")),   # no measurement
              ev(T.EVENT_REPLAN),                                            # a request: no fields
              ev("plan_request", status="solved", solve_time_s=1.0, measured_s=100.0))   # another kind
    assert planner_cpu_over_model(_empty(events=events)) == pytest.approx(2.5)   # median of 3, 1, 2.5
    assert planner_cpu_over_model(_empty(events=events[3:])) is None
    assert planner_cpu_over_model(_empty()) is None


@pytest.mark.parametrize("clock, expected", [({"kind": "lockstep", "rate": 0.0}, 2.0), (None, None),
                                             ({"kind": "host"}, None)])
def test_the_review_compares_a_dry_runs_solves_with_the_latency_model_on_lockstep_only(tmp_path, clock, expected):
    # three replans charged 0.15, 0.2 and 0.21 s that took 0.3, 0.3 and 0.63 s: 2, 1.5 and 3 x, median 2
    spec = SyntheticFlight(replans_at_s=(1.0, 1.5, 2.0), replan_solve_s=(0.15, 0.2, 0.21),
                           replan_measured_s=(0.3, 0.3, 0.63), clock=clock)
    run_dir, _ = write_synthetic_flight(tmp_path, spec)
    m = review_run(run_dir).metrics
    assert m["clock"] == (None if clock is None else clock["kind"])
    assert m["planner_cpu_over_model"] == (pytest.approx(expected) if expected is not None else None)
