"""The planner against closed forms, the paper's cases and an independent re-check of the CSV."""

import math
from dataclasses import replace

import numpy as np
import pytest

from frames import euler_to_matrix, rotation_angle_between
from planner.api import Replanner, plan
from planner.platform import platform_state
from planner.scenario import G_MPS2, PlatformMotion, StartState
from planner.trajectory import read_csv, write_csv


def bang_bang_descent_time(h_m, mass_kg, t_min_n, t_max_n):
    """Rest-to-rest vertical descent of h: fall on T_min, then brake on T_max."""
    a1 = G_MPS2 - t_min_n / mass_kg          # downward acceleration while falling
    a2 = t_max_n / mass_kg - G_MPS2          # upward acceleration while braking
    t1 = math.sqrt(2 * h_m * a2 / (a1 * (a1 + a2)))
    return t1 + a1 * t1 / a2


def test_vertical_descent_matches_the_bang_bang_time(scenario):
    base = scenario("paper-fig6")
    s = replace(base, start=StartState((0.0, 0.0, 2.0)), platform=PlatformMotion((0.0, 0.0, 0.5)))
    r = plan(s)
    expected = bang_bang_descent_time(1.5, s.vehicle.mass_kg, s.vehicle.thrust_min_n, s.vehicle.thrust_max_n)
    assert r.solved
    assert r.t_f_s == pytest.approx(expected, rel=0.01)
    assert r.t_f_s >= expected * (1 - 1e-6)      # a discretised plan cannot beat the continuous optimum
    # the thrust is on its bounds, first low then high
    thrust = r.trajectory.thrust_n
    assert thrust[len(thrust) // 3] == pytest.approx(s.vehicle.thrust_min_n, rel=1e-3)
    assert thrust[-2] == pytest.approx(s.vehicle.thrust_max_n, rel=1e-3)


def test_fig6_lands_within_paper_bound_and_the_csv_meets_every_bound(fig6_plan, scenario, tmp_path):
    s = scenario("paper-fig6")
    assert fig6_plan.solved and fig6_plan.segments == 185
    assert fig6_plan.t_f_s <= 0.62
    tr = read_csv(write_csv(fig6_plan.trajectory, tmp_path / "f6.csv"))
    tol_n = 1e-6 * s.vehicle.thrust_max_n      # IPOPT's feasibility tolerance, relative to the bound
    assert tr.thrust_n.min() >= s.vehicle.thrust_min_n - tol_n
    assert tr.thrust_n.max() <= s.vehicle.thrust_max_n + tol_n
    assert np.abs(tr.torque_nm).max() <= max(s.vehicle.torque_max_nm) + 1e-6
    assert np.abs(tr.euler_rad[:, :2]).max() <= math.pi / 2 + 1e-6
    deck = platform_state(s.platform, tr.t_f_s)
    assert np.linalg.norm(tr.position_m[-1] - deck.position_m) < 1e-6
    assert np.linalg.norm(tr.velocity_mps[-1] - deck.velocity_mps) < 1e-6
    assert rotation_angle_between(euler_to_matrix(tr.euler_rad[-1]), euler_to_matrix(deck.euler_rad)) < 1e-5
    assert np.linalg.norm(tr.body_rate_radps[-1] - deck.body_rate_radps) < 1e-4
    # start: the scenario's hover
    assert np.linalg.norm(tr.position_m[0] - np.array(s.start.position_m)) < 1e-9
    assert np.linalg.norm(tr.body_rate_radps[0]) < 1e-6


def test_fig6_open_loop_feedforward_reproduces_the_plan(fig6_plan):
    # eq. (1) integrated under u* alone stays close: u* is consistent with x*
    assert fig6_plan.check.open_loop_position_drift_m < 0.05
    assert fig6_plan.check.open_loop_attitude_drift_rad < 0.1


def test_fig7_keeps_the_clearance_at_and_between_samples(fig7_plan, scenario):
    s = scenario("paper-fig7")
    ob = s.obstacles[0]
    tr = fig7_plan.trajectory
    assert fig7_plan.solved
    d_samples = np.linalg.norm(tr.position_m - np.array(ob.center_m), axis=1)
    assert d_samples.min() >= ob.clearance_m
    # between samples: the cubic through (p, v) at each end, 50 points per interval
    s_ = np.linspace(0, 1, 51)
    worst = np.inf
    for k in range(tr.n - 1):
        h = tr.t_s[k + 1] - tr.t_s[k]
        p = (np.outer(2 * s_**3 - 3 * s_**2 + 1, tr.position_m[k]) + np.outer((s_**3 - 2 * s_**2 + s_) * h, tr.velocity_mps[k])
             + np.outer(-2 * s_**3 + 3 * s_**2, tr.position_m[k + 1]) + np.outer((s_**3 - s_**2) * h, tr.velocity_mps[k + 1]))
        worst = min(worst, np.linalg.norm(p - np.array(ob.center_m), axis=1).min())
    assert worst >= ob.clearance_m
    assert fig7_plan.check.min_obstacle_clearance_m >= 0.0
    # the sphere is in the way: the path is longer than fig6's
    assert fig7_plan.t_f_s >= 0.6


def test_experiment_respects_rate_and_jerk_limits(scenario):
    s = scenario("paper-experiment")
    r = plan(s)
    assert r.solved
    tr = r.trajectory
    assert np.abs(tr.body_rate_radps).max() <= max(s.vehicle.body_rate_limit_radps) + 1e-5
    jerk = np.diff(tr.acceleration_mps2, axis=0) / np.diff(tr.t_s)[:, None]
    assert np.all(np.abs(jerk) <= np.array(s.vehicle.jerk_limit_mps3) + 1e-4)
    assert r.check.violations["jerk_mps3"] < 1e-4


def test_lab_deck_tilt_limits(scenario):
    s = scenario("lab-deck")
    r = plan(s)
    assert r.solved
    assert np.abs(r.trajectory.euler_rad[:, :2]).max() <= 0.6 + 1e-6


def test_warm_replan_is_cheaper_and_lands_on_the_moved_deck(scenario):
    s = scenario("lab-deck")
    rp = Replanner(s.vehicle, s.planner.segments, s.platform, 0)
    cold, _, _, warm0 = rp.replan(s.start, s.platform, 0.0)
    assert cold.success and not warm0
    moved = StartState((-0.77, 0.02, 1.48))
    sol, tr, _, warm = rp.replan(moved, s.platform, 0.05)
    assert sol.success and warm
    assert sol.iterations < cold.iterations
    deck = platform_state(s.platform, 0.05 + tr.t_f_s)
    assert np.linalg.norm(tr.position_m[-1] - deck.position_m) < 1e-6
    assert np.linalg.norm(tr.position_m[0] - np.array(moved.position_m)) < 1e-9


def test_random_starts_are_reproducible_and_counted(scenario):
    s = scenario("lab-deck")
    a = plan(s, 60, seed=3, starts=3)
    b = plan(s, 60, seed=3, starts=3)
    assert a.starts == 3 and 1 <= a.starts_converged <= 3
    assert a.t_f_s == b.t_f_s and a.starts_converged == b.starts_converged


def test_optional_rotor_bounds_keep_every_rotor_within_its_range(scenario):
    from planner.flatness import allocation_matrix
    s0 = scenario("lab-deck")
    s = replace(s0, vehicle=replace(s0.vehicle, arm_length_m=0.17, yaw_moment_per_thrust_m=0.016))
    r = plan(s)
    assert r.solved
    f = np.linalg.solve(allocation_matrix(0.17, 0.016), np.column_stack([r.trajectory.thrust_n, r.trajectory.torque_nm]).T)
    tol = 1e-6 * s.vehicle.thrust_max_n
    assert f.min() >= s.vehicle.thrust_min_n / 4 - tol and f.max() <= s.vehicle.thrust_max_n / 4 + tol
    # sharing the rotors costs time against bounding thrust and torques apart (eq. 24)
    assert r.t_f_s > plan(s0).t_f_s


def test_a_solve_is_bounded_in_wall_time(scenario):
    from planner.nlp import SolverOptions
    r = plan(scenario("lab-deck"), 30, options=SolverOptions(max_wall_time_s=1e-3))
    assert not r.solved and "WallTime" in r.status


def test_an_acceptable_but_infeasible_point_is_not_a_plan(scenario):
    # IPOPT stops "acceptable" on loose criteria (here: any point after one iteration); such a
    # point breaks the dynamics by far more than IPOPT's own 1e-4, and must not be flown
    from planner.nlp import ACCEPTABLE_VIOLATION, SolverOptions
    loose = {**SolverOptions().ipopt, "ipopt.acceptable_tol": 1e20, "ipopt.acceptable_iter": 1,
             "ipopt.acceptable_constr_viol_tol": 1e20, "ipopt.acceptable_dual_inf_tol": 1e20,
             "ipopt.acceptable_compl_inf_tol": 1e20}
    # one solve from the guess (method="single"): the point this test is about
    r = plan(scenario("lab-deck"), 30, options=SolverOptions(ipopt=loose), method="single")
    assert r.ipopt_status == "Solved_To_Acceptable_Level"
    assert r.check.max_violation > 100 * ACCEPTABLE_VIOLATION
    assert not r.solved
    # the staged solve (planner.staged) stops on such points at every stage and reports none as a plan
    r = plan(scenario("lab-deck"), 30, options=SolverOptions(ipopt=loose))
    assert r.ipopt_status == "Solved_To_Acceptable_Level" and not r.solved
