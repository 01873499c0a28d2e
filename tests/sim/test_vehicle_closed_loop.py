"""Closed loop at 100 Hz without sockets: flatness plan -> LQR (+MRAC) -> PX4-like loops -> physics -> deck."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.tracking import make_controller
from planner.scenario import load_scenario, scenarios_dir
from sim.vehicle import Wind, vehicle_params_from_scenario
from sim.vehicle_closed_loop import LoopTiming, fly_trajectory, polynomial_landing_trajectory, trajectory_from_flat_outputs


@pytest.fixture(scope="module")
def lab():
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    return sc, polynomial_landing_trajectory(sc, 3.0)


def test_polynomial_plan_ends_on_the_deck_with_its_attitude(lab):
    from frames import euler_to_matrix, rotation_angle_between
    from planner.platform import platform_state
    sc, traj = lab
    st = platform_state(sc.platform, traj.t_f_s)
    np.testing.assert_allclose(traj.position_m[-1], st.position_m, atol=1e-9)
    np.testing.assert_allclose(traj.velocity_mps[-1], st.velocity_mps, atol=1e-9)
    assert rotation_angle_between(euler_to_matrix(traj.euler_rad[-1]), euler_to_matrix(st.euler_rad)) < 1e-6
    np.testing.assert_allclose(traj.position_m[0], sc.start.position_m, atol=1e-12)


def test_flatness_map_of_a_circle():
    """Level circle at radius r, rate w: thrust m sqrt(g^2 + (r w^2)^2), tilt atan(r w^2 / g)."""
    r, w, m = 0.5, 2.0, 0.5
    t = np.linspace(0.0, 3.0, 301)
    c, s = np.cos(w * t), np.sin(w * t)
    P = np.column_stack([r * c, r * s, np.ones_like(t)])
    V = np.column_stack([-r * w * s, r * w * c, 0 * t])
    A = np.column_stack([-r * w * w * c, -r * w * w * s, 0 * t])
    J = np.column_stack([r * w ** 3 * s, -r * w ** 3 * c, 0 * t])
    tr = trajectory_from_flat_outputs(t, P, V, A, J, m, (2e-3, 2e-3, 4e-3))
    np.testing.assert_allclose(tr.thrust_n, m * math.hypot(9.81, r * w * w), rtol=1e-12)
    tilt = np.arccos(np.cos(tr.euler_rad[:, 0]) * np.cos(tr.euler_rad[:, 1]))
    np.testing.assert_allclose(tilt, math.atan2(r * w * w, 9.81), atol=1e-9)
    # the thrust axis turns at w about the vertical: |(p, q)| = w sin(tilt)
    np.testing.assert_allclose(np.hypot(tr.body_rate_radps[:, 0], tr.body_rate_radps[:, 1]),
                               w * math.sin(math.atan2(r * w * w, 9.81)), rtol=1e-9)


def test_nominal_vehicle_lands_on_lab_deck_within_the_aims(lab):
    sc, traj = lab
    truth = vehicle_params_from_scenario(sc.vehicle)
    r = fly_trajectory(traj, sc, truth, make_controller(sc.vehicle), timing=LoopTiming(t_hover_s=1.0))
    c = r.contact
    assert r.landed_on_deck
    assert c.position_error_plane_m < 0.03
    assert -0.15 < c.relative_normal_speed_mps < 0.0
    assert math.degrees(c.attitude_error_rad) < 3.0
    assert r.rms_position_error_m < 0.02


def test_mrac_beats_lqr_alone_on_a_heavier_vehicle_in_wind(lab):
    sc, traj = lab
    truth = vehicle_params_from_scenario(sc.vehicle, mass_scale=1.2)
    wind = Wind(steady_mps=(2.0, 0.0, 0.0))
    lqr = fly_trajectory(traj, sc, truth, make_controller(sc.vehicle, use_mrac=False), wind,
                         timing=LoopTiming(t_hover_s=2.0))
    mrac = fly_trajectory(traj, sc, truth, make_controller(sc.vehicle, use_mrac=True), wind,
                          timing=LoopTiming(t_hover_s=2.0))
    assert lqr.landed_on_deck and mrac.landed_on_deck
    assert mrac.rms_position_error_m < 0.4 * lqr.rms_position_error_m
    assert mrac.contact.position_error_plane_m < 0.4 * lqr.contact.position_error_plane_m
    assert mrac.contact.position_error_plane_m < 0.05


def test_rotor_demand_of_a_hover_and_of_a_torque_beyond_the_rotors():
    from planner.trajectory import Trajectory
    from sim.vehicle_closed_loop import rotor_demand
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    P = vehicle_params_from_scenario(sc.vehicle)
    n = 3
    z = np.zeros((n, 3))
    w = sc.vehicle.mass_kg * 9.81
    hover = Trajectory(np.arange(n) * 0.1, z, z, z, z, z, np.full(n, w), z)
    d = rotor_demand(hover, P)
    assert d["f_min_n"] == pytest.approx(w / 4) and d["f_max_n"] == pytest.approx(w / 4) and d["infeasible_share"] == 0
    # T_min with a roll torque: some rotor would have to pull negative thrust
    tau = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0]])
    low = Trajectory(np.arange(n) * 0.1, z, z, z, z, z, np.full(n, sc.vehicle.thrust_min_n), tau)
    d = rotor_demand(low, P)
    assert d["f_min_n"] < 0 and d["infeasible_share"] == pytest.approx(1 / 3)


def test_flies_the_planners_paper_experiment_plan():
    """The real plan (planner.api.plan, ~3 s solve) of paper-experiment, nominal and with model error."""
    from planner.api import plan
    from sim.vehicle_closed_loop import lab_tuned_autopilot, rotor_demand
    sc = load_scenario(scenarios_dir() / "paper-experiment.toml")
    res = plan(sc)
    assert res.status == "solved"
    traj = res.trajectory
    assert rotor_demand(traj, vehicle_params_from_scenario(sc.vehicle))["infeasible_share"] < 0.05
    truth = vehicle_params_from_scenario(sc.vehicle)
    r = fly_trajectory(traj, sc, truth, make_controller(sc.vehicle),
                       autopilot=lab_tuned_autopilot(truth, sc.vehicle), timing=LoopTiming(t_hover_s=2.0))
    c = r.contact
    assert r.landed_on_deck
    # the aims: within 3 cm, below 0.15 m/s, within 3 deg of the deck
    assert c.position_error_plane_m < 0.03 and math.degrees(c.attitude_error_rad) < 3.0
    assert -0.15 < c.relative_normal_speed_mps < 0.0
    heavy = vehicle_params_from_scenario(sc.vehicle, mass_scale=1.2)
    wind = Wind(steady_mps=(2.0, 0.0, 0.0))
    runs = {m: fly_trajectory(traj, sc, heavy, make_controller(sc.vehicle, use_mrac=m), wind,
                              autopilot=lab_tuned_autopilot(heavy, sc.vehicle), timing=LoopTiming(t_hover_s=2.0))
            for m in (False, True)}
    assert runs[True].rms_position_error_m < 0.5 * runs[False].rms_position_error_m
    assert runs[True].contact.position_error_plane_m < 0.5 * runs[False].contact.position_error_plane_m
