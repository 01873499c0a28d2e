"""The PX4-like inner loops flying the physics: attitude steps, tilt limit, rate feed-forward, mixer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from frames import euler_to_matrix, euler_to_quat, quat_to_matrix, rotation_angle_between
from sim.autopilot import (AttitudeCommand, AutopilotState, autopilot_params_for, autopilot_step, mix,
                           scenario_autopilot_params)
from sim.vehicle import RotorParams, VehicleParams, hover_state, step

G = 9.81
P = VehicleParams(0.71, (8.1e-3, 8.1e-3, 14.2e-3), RotorParams(5.0), 0.17)


def fly(cmd, t_s, ap=None, s=None, dt=0.002):
    ap = ap or autopilot_params_for(P)
    s = s or hover_state(P, (0.0, 0.0, 50.0))
    st = AutopilotState()
    for _ in range(int(round(t_s / dt))):
        st, u = autopilot_step(st, cmd, s.q_world_body, s.omega_body_radps, dt, ap)
        s = step(s, u, P, dt).state
    return s


def hover_norm():
    return P.mass_kg * G / P.thrust_max_n


@pytest.mark.parametrize("euler", [(0.17, 0.0, 0.0), (0.0, -0.26, 0.0), (0.1, 0.1, 0.8)])
def test_attitude_step_settles(euler):
    cmd = AttitudeCommand(euler_to_quat(euler), np.zeros(3), hover_norm())
    s = fly(cmd, 2.5)
    assert rotation_angle_between(quat_to_matrix(s.q_world_body), euler_to_matrix(euler)) < math.radians(0.5)
    assert np.linalg.norm(s.omega_body_radps) < 0.02


def test_tilt_is_limited():
    ap = autopilot_params_for(P, tilt_max_rad=math.radians(30.0))
    s = fly(AttitudeCommand(euler_to_quat((0.0, math.radians(50.0), 0.0)), np.zeros(3), hover_norm()), 1.5, ap)
    tilt = math.acos(quat_to_matrix(s.q_world_body)[2, 2])
    assert math.degrees(tilt) == pytest.approx(30.0, abs=0.5)


def test_rate_feedforward_tracks_a_ramp():
    """A setpoint turning at 1 rad/s about z with that rate as feed-forward is followed closely."""
    ap = autopilot_params_for(P)
    s = hover_state(P, (0.0, 0.0, 50.0))
    st = AutopilotState()
    dt = 0.002
    errs = []
    for k in range(int(1.5 / dt)):
        t = k * dt
        cmd = AttitudeCommand(euler_to_quat((0.0, 0.0, 1.0 * t)), np.array([0.0, 0.0, 1.0]), hover_norm())
        st, u = autopilot_step(st, cmd, s.q_world_body, s.omega_body_radps, dt, ap)
        s = step(s, u, P, dt).state
        errs.append(rotation_angle_between(quat_to_matrix(s.q_world_body), euler_to_matrix((0, 0, t + dt))))
    assert s.omega_body_radps[2] == pytest.approx(1.0, abs=0.05)
    assert max(errs[-200:]) < math.radians(2.0)


def test_thrust_is_linear_in_the_normalised_setpoint():
    """PX4 with a matched thrust model: normalised thrust 0.5 -> half the maximum collective."""
    s = fly(AttitudeCommand(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), 0.5), 0.5)
    assert s.rotor_thrust_n.sum() == pytest.approx(0.5 * P.thrust_max_n, rel=1e-3)


def test_mixer_allocates_exactly_when_feasible_and_keeps_roll_pitch_when_saturated():
    ap = autopilot_params_for(P)
    M = P.allocation()
    f = mix(8.0, np.array([0.05, -0.03, 0.01]), ap)
    np.testing.assert_allclose(M @ f, [8.0, 0.05, -0.03, 0.01], atol=1e-12)
    # near full thrust with a big roll torque: thrust gives way, roll is kept, rotors in range
    f = mix(19.0, np.array([0.3, 0.0, 0.05]), ap)
    out = M @ f
    assert np.all(f >= 0.0) and np.all(f <= 5.0 + 1e-12)
    assert out[1] == pytest.approx(0.3, rel=1e-9) and out[0] < 19.0


def test_rate_mode_follows_the_commanded_rates():
    """Attitude ignored (q None): the rate loop tracks the body rates it is given."""
    s = fly(AttitudeCommand(None, np.array([0.0, 0.0, 1.5]), hover_norm()), 2.5)
    assert s.omega_body_radps[2] == pytest.approx(1.5, abs=0.03)
    assert abs(s.omega_body_radps[0]) < 0.01 and abs(s.omega_body_radps[1]) < 0.01


@pytest.mark.parametrize("name, tilt_deg", [("lab-deck", 45.0), ("paper-fig6", 70.0)])
def test_a_scenarios_autopilot_takes_its_roll_limit_within_45_to_70_deg(name, tilt_deg):
    """lab-deck's 0.6 rad (34 deg) roll limit is raised to 45 deg, the paper's 90 deg held at 70;
    tuned for the vehicle as autopilot_params_for is. A limit between the two is taken as it is."""
    from planner.scenario import load_scenario, scenarios_dir
    from sim.vehicle import vehicle_params_from_scenario
    sc = load_scenario(scenarios_dir() / f"{name}.toml")
    truth = vehicle_params_from_scenario(sc.vehicle)
    ap = scenario_autopilot_params(truth, sc.vehicle.euler_limit_rad)
    assert math.degrees(ap.tilt_max_rad) == pytest.approx(tilt_deg)
    assert ap.nominal_inertia_kgm2 == autopilot_params_for(truth).nominal_inertia_kgm2
    assert scenario_autopilot_params(truth, (math.radians(60.0), 0.0, 0.0)).tilt_max_rad == pytest.approx(math.radians(60.0))
