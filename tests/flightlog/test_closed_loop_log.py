"""A dry-run-style log: the software vehicle's closed loop (sim.vehicle_closed_loop) recorded through
the Recorder the way `land fly` is to log (topic contract in flightlog/topics.py), then reviewed.

The review's numbers are checked against the simulation's: its flown positions against the plan
(sampled by the planner's own Trajectory.sample) and its touchdown report (the detector's numbers,
carried by the touchdown event).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightlog import topics as T
from flightlog.recorder import Recorder
from flightlog.review import review_run
from flightlog.synthetic import SimClock
from frames import euler_to_quat
from planner.platform import platform_state
from planner.scenario import load_scenario, scenarios_dir


def test_closed_loop_flight_log_reviews_to_the_simulations_numbers(tmp_path):
    from controller.tracking import make_controller
    from sim.vehicle import vehicle_params_from_scenario
    from sim.vehicle_closed_loop import LoopTiming, fly_trajectory, polynomial_landing_trajectory

    path = scenarios_dir() / "lab-deck.toml"
    sc = load_scenario(path)
    traj = polynomial_landing_trajectory(sc, 3.0)
    r = fly_trajectory(traj, sc, vehicle_params_from_scenario(sc.vehicle), make_controller(sc.vehicle),
                       timing=LoopTiming(t_hover_s=0.5))
    assert r.landed_on_deck

    t0_ns = 50_000_000_000
    ns = lambda t: t0_ns + int(round(t * 1e9))  # noqa: E731
    clock = SimClock(ns(r.t_s[0]))
    with Recorder.create(tmp_path, "closed-loop", files={"scenario.toml": path.read_text()}, clock_ns=clock) as rec:
        rec.log(T.PLAN, T.plan_record(traj, t0_ns, solve_time_s=0.0, bounds=T.vehicle_bounds(sc.vehicle)),
                t_mono_ns=ns(r.t_s[0]))
        rec.event(T.EVENT_START, "plan clock starts", t_mono_ns=t0_ns)
        for k, t in enumerate(r.t_s):
            st = platform_state(sc.platform, t)
            rec.log_pose(T.DECK_POSE, st.position_m, euler_to_quat(st.euler_rad), t_mono_ns=ns(t))
            # the loop saw the true position (a perfect mocap); FlightResult keeps no attitude per tick
            rec.log_pose(T.VEHICLE_POSE, r.position_m[k], (1.0, 0.0, 0.0, 0.0), t_mono_ns=ns(t))
            rec.log(T.SETPOINT, {"thrust_norm": float(r.thrust_normalized[k]), "t_sched_ns": ns(t),
                                 "t_sent_ns": ns(t)}, t_mono_ns=ns(t))
        c = r.contact
        rec.event(T.EVENT_TOUCHDOWN, f"touchdown on the {c.surface}", t_mono_ns=ns(c.t_s),
                  position_error_m=float(np.linalg.norm(c.position_error_m)),
                  relative_velocity_mps=float(np.linalg.norm(c.relative_velocity_mps)),
                  attitude_error_deg=math.degrees(c.attitude_error_rad))
        rec.event(T.EVENT_OUTCOME, "landed", t_mono_ns=ns(c.t_s))
    m = review_run(rec.run_dir).metrics
    assert m["outcome"] == "landed" and m["touchdown_source"] == "event"
    # tracking against the plan, computed here with the planner's own sampling (Trajectory.sample)
    # over the controller ticks inside [0, t_f]
    inside = (r.t_s >= 0.0) & (r.t_s <= traj.t_f_s)
    e = np.array([np.linalg.norm(r.position_m[k] - traj.sample(r.t_s[k])["position_m"])
                  for k in np.nonzero(inside)[0]])
    assert m["tracking_samples"] == e.size
    assert m["tracking_rms_m"] == pytest.approx(float(np.sqrt(np.mean(e ** 2))), rel=1e-9)
    assert m["tracking_peak_m"] == pytest.approx(float(e.max()), rel=1e-9)
    assert m["touchdown_position_error_m"] == pytest.approx(float(np.linalg.norm(c.position_error_m)))
    assert m["touchdown_relative_velocity_mps"] == pytest.approx(float(np.linalg.norm(c.relative_velocity_mps)))
    assert m["touchdown_attitude_error_deg"] == pytest.approx(math.degrees(c.attitude_error_rad))
    assert m["time_to_land_s"] == pytest.approx(c.t_s, abs=1e-9)
    assert m["planned_t_f_s"] == pytest.approx(3.0)
    assert m["setpoint_rate_hz"] == pytest.approx(100.0, rel=1e-9) and m["deadline_misses"] == 0
    assert m["mocap_dropouts"] == 0 and m["failsafe_events"] == 0 and m["replans"] == 0
