"""The tracking law's outputs: attitude, body-rate feed-forward and normalised thrust."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controller.model import ThrustModel
from controller.tracking import (Reference, VehicleMeasurement, attitude_from_thrust_direction, make_controller, step)
from frames import euler_to_matrix, matrix_to_euler, matrix_to_quat, quat_to_matrix, rotation_angle_between
from planner.scenario import load_scenario, scenarios_dir

G = 9.81


@pytest.fixture(scope="module")
def vehicle():
    return load_scenario(scenarios_dir() / "lab-deck.toml").vehicle


def test_on_reference_it_commands_the_feedforward(vehicle):
    c = make_controller(vehicle, use_mrac=False)
    ref = Reference(np.array([1.0, 2.0, 3.0]), np.zeros(3), np.zeros(3), 0.6, np.array([0.0, 0.0, 0.2]))
    meas = VehicleMeasurement(np.array([1.0, 2.0, 3.0]), np.zeros(3))
    c, sp = step(c, ref, meas, 0.01)
    assert sp.thrust_n == pytest.approx(vehicle.mass_kg * G)
    assert sp.thrust_normalized == pytest.approx(vehicle.mass_kg * G / vehicle.thrust_max_n)
    assert rotation_angle_between(quat_to_matrix(sp.q_world_body), euler_to_matrix((0.0, 0.0, 0.6))) < 1e-12
    np.testing.assert_array_equal(sp.body_rate_radps, [0.0, 0.0, 0.2])


def test_position_error_tilts_towards_the_reference(vehicle):
    c = make_controller(vehicle, use_mrac=False)
    ref = Reference.hold((0.1, 0.0, 1.0))      # 10 cm east of the vehicle
    c, sp = step(c, ref, VehicleMeasurement(np.array([0.0, 0.0, 1.0]), np.zeros(3)), 0.01)
    e = matrix_to_euler(quat_to_matrix(sp.q_world_body))
    a_x = c.config.lqr.K_acc[0, 0] * 0.1
    assert e[1] == pytest.approx(math.atan2(a_x, G), abs=1e-9)   # pitch forward (+x) with z up
    assert abs(e[0]) < 1e-12
    # a reference above: more thrust
    c, sp = step(c, Reference.hold((0.0, 0.0, 1.1)), VehicleMeasurement(np.array([0.0, 0.0, 1.0]), np.zeros(3)), 0.01)
    assert sp.thrust_n == pytest.approx(vehicle.mass_kg * (G + c.config.lqr.K_acc[2, 2] * 0.1))


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5])
def test_attitude_from_thrust_direction_keeps_zyx_yaw(yaw):
    b3 = np.array([0.3, -0.4, 0.8])
    b3 /= np.linalg.norm(b3)
    R = attitude_from_thrust_direction(b3, yaw)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R[:, 2], b3, atol=1e-12)
    assert matrix_to_euler(R)[2] == pytest.approx(yaw, abs=1e-12)


def test_tilt_and_thrust_limits(vehicle):
    c = make_controller(vehicle, use_mrac=False, tilt_max_rad=math.radians(20.0))
    c, sp = step(c, Reference.hold((50.0, 0.0, 1.0)), VehicleMeasurement(np.array([0.0, 0.0, 1.0]), np.zeros(3)), 0.01)
    tilt = math.acos(quat_to_matrix(sp.q_world_body)[2, 2])
    assert math.degrees(tilt) == pytest.approx(20.0, abs=1e-9)
    c, sp = step(c, Reference.hold((0.0, 0.0, 100.0)), VehicleMeasurement(np.array([0.0, 0.0, 1.0]), np.zeros(3)), 0.01)
    assert sp.thrust_n == vehicle.thrust_max_n and sp.thrust_normalized == 1.0


def test_normalised_thrust_follows_the_thrust_curve(vehicle):
    c = make_controller(vehicle, use_mrac=False, thrust_model=ThrustModel(vehicle.thrust_max_n, 0.7))
    _, sp = step(c, Reference.hold((0, 0, 1)), VehicleMeasurement(np.array([0.0, 0.0, 1.0]), np.zeros(3)), 0.01)
    s = sp.thrust_normalized
    assert vehicle.thrust_max_n * (0.7 * s * s + 0.3 * s) == pytest.approx(vehicle.mass_kg * G)


def test_frozen_adaptation_keeps_gains(vehicle):
    c = make_controller(vehicle, use_mrac=True)
    meas = VehicleMeasurement(np.array([0.0, 0.0, 0.9]), np.zeros(3))
    c1, _ = step(c, Reference.hold((0, 0, 1)), meas, 0.01, adapt=False)
    np.testing.assert_array_equal(c1.mrac.theta, c.mrac.theta)
    c2, _ = step(c, Reference.hold((0, 0, 1)), meas, 0.01)
    c2, _ = step(c2, Reference.hold((0, 0, 1)), meas, 0.01)   # the reference model rises, the vehicle does not
    assert c2.mrac.theta[6, 2] > 0.0    # it lags the model: the bias pushes up


@pytest.mark.parametrize("reference_model", [True, False])
def test_a_reference_step_is_no_model_error(vehicle, reference_model):
    """A nominal vehicle (ideal inner loop: it gets the commanded acceleration) told to jump 0.5 m.

    On x_m - x (the reference model) nothing is adapted; on the paper's raw x* - x the gains move
    although the vehicle is exactly the model."""
    from controller.mrac import MracParams
    c = make_controller(vehicle, mrac_params=MracParams(reference_model=reference_model))
    p, v = np.zeros(3), np.zeros(3)
    for _ in range(300):
        c, sp = step(c, Reference.hold((0.5, 0.0, 0.3)), VehicleMeasurement(p.copy(), v.copy()), 0.01)
        v = v + sp.accel_cmd_mps2 * 0.01
        p = p + v * 0.01
    drift = np.abs(c.mrac.theta).max()
    if reference_model:
        assert drift < 1e-9
        assert np.linalg.norm(p - [0.5, 0.0, 0.3]) < 0.01
    else:
        assert drift > 1e-2



def test_feedback_across_thrust_scales_only_the_part_that_tilts():
    from controller.tracking import feedback_across_thrust
    a = np.array([0.3, -0.2, 0.5])
    np.testing.assert_array_equal(feedback_across_thrust(a, np.array([0.0, 0.0, G]), 1.0), a)
    np.testing.assert_allclose(feedback_across_thrust(a, np.array([0.0, 0.0, G]), 0.25), [0.075, -0.05, 0.5], atol=1e-15)
    u = np.array([2.0, -1.0, G])                 # a tilted thrust axis
    n = u / np.linalg.norm(u)
    for k in (0.0, 0.4):
        b = feedback_across_thrust(a, u, k)
        assert b @ n == pytest.approx(a @ n, abs=1e-15)                       # thrust unchanged
        np.testing.assert_allclose(np.cross(n, b), k * np.cross(n, a), atol=1e-15)   # tilt scaled


def test_touchdown_tilt_feedback_is_none_at_t_f_and_full_a_window_away():
    from controller.tracking import touchdown_tilt_feedback
    w = 0.2
    assert touchdown_tilt_feedback(0.0, w) == 0.0
    for t in (0.2, 0.5, -0.2, -3.0):
        assert touchdown_tilt_feedback(t, w) == 1.0
    assert touchdown_tilt_feedback(0.1, w) == pytest.approx(0.5)
    assert touchdown_tilt_feedback(0.05, w) == pytest.approx(touchdown_tilt_feedback(-0.05, w)) == pytest.approx(0.15625)
    assert touchdown_tilt_feedback(0.0, 0.0) == 1.0


def test_without_tilt_feedback_the_setpoint_keeps_the_references_attitude(vehicle):
    """Position and velocity errors, the reference's thrust axis tilted (its acceleration): with
    none of the feedback across the axis the attitude is the reference's, and the thrust still
    takes the part along it; with all of it the thrust tilts by the closed form."""
    c = make_controller(vehicle, use_mrac=False)
    a_ref = np.array([1.5, -0.5, 0.3])
    ref = Reference(np.array([0.0, 0.0, 1.0]), np.zeros(3), a_ref, 0.2)
    meas = VehicleMeasurement(np.array([-0.02, 0.03, 0.99]), np.array([0.04, -0.03, 0.01]))
    u = a_ref + [0.0, 0.0, G]
    R_ref = attitude_from_thrust_direction(u / np.linalg.norm(u), 0.2)
    e = np.concatenate([ref.position_m - meas.position_m, ref.velocity_mps - meas.velocity_mps])
    a_fb = c.config.lqr.K_acc @ e
    _, held = step(c, ref, meas, 0.01, tilt_feedback=0.0)
    assert rotation_angle_between(quat_to_matrix(held.q_world_body), R_ref) < 1e-9
    n = u / np.linalg.norm(u)
    assert held.thrust_n == pytest.approx(vehicle.mass_kg * np.linalg.norm(u + (a_fb @ n) * n), rel=1e-12)
    _, full = step(c, ref, meas, 0.01)
    F = u + a_fb
    tilt = math.acos(F @ n / np.linalg.norm(F))
    assert tilt > math.radians(0.5)              # what the errors ask: most of a degree
    assert rotation_angle_between(quat_to_matrix(full.q_world_body), R_ref) == pytest.approx(tilt, abs=1e-3)


def test_the_reference_model_is_cut_as_the_vehicle_is(vehicle):
    """A nominal vehicle (ideal inner loop) held 5 cm off sideways with the tilting feedback cut
    (tilt_feedback = 0): it stays there, and so does the MRAC's reference model, so nothing is
    adapted. A model with the whole feedback flew to the reference without the vehicle, and the
    gains moved on that difference."""
    c = make_controller(vehicle)
    p, v = np.array([0.05, 0.0, 0.3]), np.zeros(3)
    for _ in range(50):
        c, sp = step(c, Reference.hold((0.0, 0.0, 0.35)), VehicleMeasurement(p.copy(), v.copy()), 0.01,
                     tilt_feedback=0.0)
        v = v + sp.accel_cmd_mps2 * 0.01
        p = p + v * 0.01
    assert np.abs(c.mrac.theta).max() < 1e-9
    assert p[0] == pytest.approx(0.05, abs=1e-12)    # not pulled sideways ...
    assert p[2] > 0.33                               # ... while the thrust still climbs

def test_press_into_deck_ramps_smoothly_to_the_offset():
    from controller.tracking import press_into_deck
    n = euler_to_matrix((0.2, 0.0, 0.0))[:, 2]
    ref = Reference(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3))
    far = press_into_deck(ref, n, 1.0, depth_m=0.03, window_s=0.4)
    np.testing.assert_array_equal(far.position_m, ref.position_m)
    mid = press_into_deck(ref, n, 0.2, depth_m=0.03, window_s=0.4)
    np.testing.assert_allclose(mid.position_m, ref.position_m - 0.015 * n, atol=1e-12)   # smoothstep(0.5) = 0.5
    end = press_into_deck(ref, n, 0.0, depth_m=0.03, speed_mps=0.1)
    np.testing.assert_allclose(end.position_m, ref.position_m - 0.03 * n, atol=1e-12)
    np.testing.assert_allclose(end.velocity_mps, -0.1 * n, atol=1e-12)


def test_deck_following_reference_thrusts_along_the_deck_normal(vehicle):
    from controller.tracking import deck_following_reference
    R = euler_to_matrix((0.1, -0.15, 0.0))
    ref = deck_following_reference(np.array([0.0, 0.0, 0.3]), np.array([0.0, 0.0, 0.2]), np.array([0.0, 0.0, -0.5]),
                                   R, np.zeros(3), 0.0)
    c = make_controller(vehicle, use_mrac=False)
    # on the reference point: the commanded body z is the deck normal, the vertical acceleration the deck's
    _, sp = step(c, ref, VehicleMeasurement(ref.position_m, ref.velocity_mps), 0.01)
    assert rotation_angle_between(quat_to_matrix(sp.q_world_body), R) < 1e-9
    assert ref.acceleration_mps2[2] == pytest.approx(-0.5)


def test_setpoint_in_mavlink_frames(vehicle):
    from frames import R_enu_flu_to_R_ned_frd
    c = make_controller(vehicle, use_mrac=False)
    ref = Reference(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.3, np.array([0.1, 0.2, 0.3]))
    _, sp = step(c, ref, VehicleMeasurement(np.array([0.0, 0.0, 1.0]), np.zeros(3)), 0.01)
    q_ned, w_frd, thrust = sp.to_ned_frd()
    R_ned = R_enu_flu_to_R_ned_frd(quat_to_matrix(sp.q_world_body))
    assert rotation_angle_between(quat_to_matrix(q_ned), R_ned) < 1e-12
    np.testing.assert_allclose(w_frd, [0.1, -0.2, -0.3])
    assert thrust == sp.thrust_normalized
    # accelerating east (ENU +x): the thrust axis (FRD -z) leans east, NED +y
    assert (-R_ned[:, 2])[1] > 0.0


def test_sampler_agrees_with_trajectory_sample():
    from controller.tracking import TrajectorySampler
    from planner.trajectory import Trajectory
    rng = np.random.default_rng(0)
    n = 30
    t = np.cumsum(rng.uniform(0.01, 0.1, n)) - 0.01
    tr = Trajectory(t, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)),
                    rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=n), rng.normal(size=(n, 3)))
    smp = TrajectorySampler(tr)
    for tq in np.concatenate([[-1.0, t[0], t[-1], t[-1] + 1.0], rng.uniform(t[0], t[-1], 50)]):
        a, b = Reference.from_trajectory(tr, tq), smp.reference(tq)
        for f in ("position_m", "velocity_mps", "acceleration_mps2", "body_rate_radps"):
            np.testing.assert_allclose(getattr(b, f), getattr(a, f), atol=1e-12)
        assert b.yaw_rad == pytest.approx(a.yaw_rad, abs=1e-12)


def test_rate_command_closes_the_attitude_loop(vehicle):
    from controller.tracking import attitude_error_rates
    from frames import euler_to_quat
    q = euler_to_quat((0.0, 0.0, 0.0))
    w = attitude_error_rates(q, euler_to_quat((0.05, 0.0, 0.0)), (10.0, 10.0, 2.8))
    np.testing.assert_allclose(w, [10.0 * 0.05, 0.0, 0.0], rtol=1e-3)
    w = attitude_error_rates(euler_to_quat((0.0, 0.0, 1.0)), euler_to_quat((0.0, 0.0, 0.9)), (10.0, 10.0, 2.8))
    np.testing.assert_allclose(w, [0.0, 0.0, -0.1 * 2.8], rtol=1e-3)
    c = make_controller(vehicle, use_mrac=False)
    ref = Reference.hold((0.0, 0.0, 1.0))
    _, sp = step(c, ref, VehicleMeasurement(np.array([0.0, 0.0, 1.0]), np.zeros(3), euler_to_quat((0.1, 0.0, 0.0))), 0.01)
    assert sp.body_rate_cmd_radps[0] < -0.9     # rolled 0.1 rad right of a level setpoint: roll back


def test_rate_feedforward_is_passed_in_the_vehicles_body_frame(vehicle):
    """The plan's body rates are about the plan's axes; a vehicle yawed 90 deg away from the plan
    gets the same angular velocity about its own axes (world x = its -y)."""
    from frames import euler_to_quat
    c = make_controller(vehicle, use_mrac=False)
    ref = Reference(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), 0.0, np.array([1.0, 0.0, 0.0]),
                    np.zeros(3))
    meas = VehicleMeasurement(np.array([0.0, 0.0, 1.0]), np.zeros(3), euler_to_quat((0.0, 0.0, math.pi / 2)))
    _, sp = step(c, ref, meas, 0.01)
    np.testing.assert_allclose(sp.body_rate_radps, [0.0, -1.0, 0.0], atol=1e-12)
    _, sp = step(c, ref, VehicleMeasurement(np.array([0.0, 0.0, 1.0]), np.zeros(3)), 0.01)
    np.testing.assert_allclose(sp.body_rate_radps, [1.0, 0.0, 0.0], atol=1e-12)


def test_descent_reference_is_consistent_over_a_tilted_deck():
    """Above a deck tilted 0.6 rad: h along its normal, sinking relative to it, and the deck centre's
    own acceleration (a thrust along the normal would push the vehicle sideways off the deck)."""
    from controller.tracking import descent_reference
    from frames import euler_to_matrix
    R = euler_to_matrix((0.6, 0.0, 0.0))
    n = R[:, 2]
    ref = descent_reference([1.0, 1.0, -0.5], [0.0, 0.0, 0.8], [0.0, 0.0, -0.3], R, [0.4, 0.0, 0.0], 0.2, 0.05, 0.1)
    assert np.allclose(ref.position_m, np.array([1.0, 1.0, -0.5]) + 0.05 * n)
    assert np.allclose(ref.velocity_mps, np.array([0.0, 0.0, 0.8]) - 0.1 * n)
    assert np.allclose(ref.acceleration_mps2, [0.0, 0.0, -0.3]) and ref.yaw_rad == 0.2


def test_prediction_against_closed_forms():
    from controller.tracking import predict_measurement
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    m = VehicleMeasurement(np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.0, -0.2]), q0, np.array([0.0, 0.0, 2.0]))
    # level, hover thrust: no acceleration, yaw turns by w dt
    p = predict_measurement(m, 9.81, 0.03)
    assert np.allclose(p.position_m, m.position_m + 0.03 * m.velocity_mps)
    assert np.allclose(p.velocity_mps, m.velocity_mps)
    assert rotation_angle_between(quat_to_matrix(p.q_world_body), euler_to_matrix((0.0, 0.0, 0.06))) < 1e-9
    # no thrust: free fall
    f = predict_measurement(replace(m, body_rate_radps=np.zeros(3)), 0.0, 0.05)
    assert np.allclose(f.velocity_mps, m.velocity_mps + np.array([0.0, 0.0, -9.81 * 0.05]))
    assert np.allclose(f.position_m, m.position_m + 0.05 * m.velocity_mps + np.array([0.0, 0.0, -0.5 * 9.81 * 0.05 ** 2]))
    # rolling at 3 rad/s for 20 ms with 1 g of thrust: the attitude turns 0.06 rad about x, and the
    # thrust's sideways pull is along the mean axis (-y for a positive roll)
    r = predict_measurement(replace(m, body_rate_radps=np.array([3.0, 0.0, 0.0])), 9.81, 0.02)
    assert rotation_angle_between(quat_to_matrix(r.q_world_body), euler_to_matrix((0.06, 0.0, 0.0))) < 1e-9
    assert r.velocity_mps[1] == pytest.approx(-9.81 * math.sin(0.03) * 0.02, rel=1e-3)
    assert predict_measurement(m, 9.81, 0.0) is m


def test_prediction_takes_the_thrusts_effectiveness_and_the_steady_push_the_hover_showed():
    from controller.tracking import HoverTrim, hover_thrust_accel, hover_trim, predict_measurement
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    m = VehicleMeasurement(np.array([0.0, 0.0, 1.5]), np.zeros(3), q0, np.zeros(3))
    for none in (hover_trim(None), hover_trim(np.zeros(3)), HoverTrim()):
        assert none.effectiveness == 1.0 and not none.push_mps2.any()
    # a vehicle 17 % heavy in a steady hover commands 1.17 g: averaged over the hover (first order,
    # from its first tick), that is its thrust acceleration, and g over it its effectiveness
    a = None
    for _ in range(500):
        a = hover_thrust_accel(a, 1.17 * G, q0, 0.01, tau_s=1.0)
    assert np.allclose(a, [0.0, 0.0, 1.17 * G], rtol=1e-12)
    trim = hover_trim(a)
    assert trim.effectiveness == pytest.approx(1.0 / 1.17) and np.allclose(trim.push_mps2, 0.0)
    # with it, the same hover predicts no motion; without it, a climb at 1.17 g - g
    p = predict_measurement(m, 1.17 * G, 0.012, trim=trim)
    assert np.allclose(p.velocity_mps, 0.0, atol=1e-12) and p.position_m[2] == pytest.approx(1.5, abs=1e-12)
    assert predict_measurement(m, 1.17 * G, 0.012).velocity_mps[2] == pytest.approx(0.17 * G * 0.012)
    # a step is followed as 1 - exp(-t / tau) (per tick: 1 - 0.99^k)
    b = np.array([0.0, 0.0, G])
    for _ in range(100):
        b = hover_thrust_accel(b, 1.5 * G, q0, 0.01, tau_s=1.0)
    assert b[2] == pytest.approx(1.5 * G - 0.5 * G * 0.99 ** 100, rel=1e-9)
    # leaning 5 deg into a wind (roll about x tilts the thrust to -y): the push is the wind's,
    # g tan(5 deg) towards +y, and the lean predicts no drift
    lean = matrix_to_quat(euler_to_matrix((math.radians(5.0), 0.0, 0.0)))
    c = G / math.cos(math.radians(5.0))
    trim = hover_trim(hover_thrust_accel(None, c, lean, 0.01))
    assert trim.effectiveness == pytest.approx(1.0)
    assert np.allclose(trim.push_mps2, [0.0, G * math.tan(math.radians(5.0)), 0.0])
    p = predict_measurement(VehicleMeasurement(m.position_m, np.zeros(3), lean, np.zeros(3)), c, 0.012, trim=trim)
    assert np.allclose(p.velocity_mps, 0.0, atol=1e-12)
    assert predict_measurement(VehicleMeasurement(m.position_m, np.zeros(3), lean, np.zeros(3)), c,
                               0.012).velocity_mps[1] == pytest.approx(-G * math.tan(math.radians(5.0)) * 0.012)


def _hover_error_m(vehicle, mass_scale: float, predict_s: float, hover_s: float, wind_mps=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The closed loop hovering ``hover_s`` on a point with the measurement carried ``predict_s``
    forward (as gcs.flight does) on a vehicle ``mass_scale`` x its nominal mass, in a steady wind:
    the reference less the true position (world, m) over the hover's last second."""
    from planner.scenario import load_scenario
    from planner.trajectory import Trajectory
    from sim.vehicle import Wind, vehicle_params_from_scenario
    from sim.vehicle_closed_loop import LoopTiming, Measurement, Tracking, fly_trajectory
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    t = np.linspace(0.0, 0.5, 6)
    hold = np.tile(np.asarray(sc.start.position_m, float), (6, 1))
    z = np.zeros((6, 3))
    traj = Trajectory(t, hold, z, z, z, z, np.full(6, vehicle.mass_kg * G), z)
    truth = vehicle_params_from_scenario(vehicle, mass_scale=mass_scale)
    r = fly_trajectory(traj, sc, truth, make_controller(vehicle), Wind(wind_mps),
                       timing=LoopTiming(t_hover_s=hover_s, t_extra_s=0.0),
                       measurement=Measurement(delay_ticks=1),
                       tracking=Tracking(setpoint_mode="rates", predict_s=predict_s, press_depth_m=0.0))
    last = (r.t_s >= -1.0) & (r.t_s < 0.0)
    return (r.reference_m - r.position_m)[last]


@pytest.mark.parametrize("mass_scale", [0.8, 1.18])
def test_a_vehicle_heavier_or_lighter_than_its_model_hovers_on_its_point_with_prediction(vehicle, mass_scale):
    # the MRAC takes the mass error; the measurement's prediction must not read the extra thrust as
    # a climb (or, light, the missing thrust as a sink): read so, the loop held a vehicle 18 % heavy
    # 5.9 cm low for good (and its landings met the deck 0.3-0.4 s early, 10-13 deg off)
    e = _hover_error_m(vehicle, mass_scale, 0.015, hover_s=20.0)
    assert np.abs(e).max() < 0.003, np.abs(e).max(axis=0)     # (0.2 mm both on the dev machine)


def test_a_vehicle_in_a_steady_wind_hovers_on_its_point_with_prediction(vehicle):
    # leaning into a 6 m/s wind, the thrust's sideways part is the wind's push, not a drift: read as
    # one, the loop held the vehicle 3.2 cm downwind for good (1.6 cm at 3 m/s)
    e = _hover_error_m(vehicle, 1.0, 0.015, hover_s=20.0, wind_mps=(6.0, 0.0, 0.0))
    assert np.abs(e).max() < 0.003, np.abs(e).max(axis=0)     # (0.1 mm on the dev machine)


def test_prediction_makes_tracking_insensitive_to_latency():
    # the lab-deck flyable plan flown with the state 30 ms late (mocap + link + autopilot): without
    # prediction the error grows several-fold, with it the plan is tracked as with no delay
    from planner.api import plan
    from planner.flyable import flyable
    from sim.vehicle import vehicle_params_from_scenario
    from sim.vehicle_closed_loop import LoopTiming, Measurement, Tracking, fly_trajectory
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    r = plan(flyable(sc), 100)
    assert r.solved
    truth = vehicle_params_from_scenario(sc.vehicle)

    def fly(delay_ticks, predict_s):
        return fly_trajectory(r.trajectory, sc, truth, make_controller(sc.vehicle),
                              timing=LoopTiming(t_hover_s=2.0, t_extra_s=0.0),
                              measurement=Measurement(delay_ticks=delay_ticks),
                              tracking=Tracking(setpoint_mode="rates", predict_s=predict_s, press_depth_m=0.01)).max_position_error_m
    e0, e_late, e_pred = fly(0, 0.0), fly(3, 0.0), fly(3, 0.03)
    assert e_late > 1.5 * e0 and e_pred < 0.5 * e_late     # (4.6 cm, 9.4 cm, 3.9 cm on the dev machine)
    assert e_pred < 1.1 * e0 and e_pred < 0.05


def test_rate_lead_takes_only_the_body_rates_later():
    from controller.tracking import TrajectorySampler
    from planner.trajectory import Trajectory
    t = np.linspace(0.0, 1.0, 11)
    z = np.zeros((11, 3))
    lin = np.column_stack([t, 2 * t, 3 * t])
    traj = Trajectory(t, lin, lin + 1, lin + 2, lin * 0.1, lin * 10, np.ones(11), z)
    s = TrajectorySampler(traj)
    r0, r = s.reference(0.4), s.reference(0.4, rate_lead_s=0.05)
    assert np.allclose(r.body_rate_radps, 10 * np.array([0.45, 0.9, 1.35]))
    for a, b in ((r.position_m, r0.position_m), (r.velocity_mps, r0.velocity_mps),
                 (r.acceleration_mps2, r0.acceleration_mps2), (r.euler_rad, r0.euler_rad)):
        assert np.allclose(a, b)
    assert np.allclose(s.reference(0.98, rate_lead_s=0.05).body_rate_radps, 10 * np.array([1.0, 2.0, 3.0]))   # held at t_f


def test_descent_reference_matching_the_deck_attitude():
    """With match_attitude: the thrust along the deck normal (tilted 0.3 rad), the vertical
    acceleration the deck centre's, and the deck's rates; position and velocity as without."""
    from controller.tracking import descent_reference
    R = euler_to_matrix((0.3, 0.0, 0.0))
    n = R[:, 2]
    args = ([1.0, 1.0, -0.5], [0.0, 0.0, 0.8], [0.0, 0.0, -0.3], R, [0.4, 0.0, 0.0], 0.2, 0.05, 0.1)
    plain, matched = descent_reference(*args), descent_reference(*args, match_attitude=True)
    assert np.allclose(matched.position_m, plain.position_m) and np.allclose(matched.velocity_mps, plain.velocity_mps)
    f = matched.acceleration_mps2 + np.array([0.0, 0.0, 9.81])
    assert np.linalg.norm(np.cross(f, n)) < 1e-12 and f @ n > 0           # thrust along the normal
    assert matched.acceleration_mps2[2] == pytest.approx(-0.3)
    assert np.allclose(matched.body_rate_radps, [0.4, 0.0, 0.0]) and np.allclose(plain.body_rate_radps, 0.0)
    # what the controller makes of it at rest on the reference: the deck's attitude
    st = make_controller(load_scenario(scenarios_dir() / "lab-deck.toml").vehicle)
    _, sp = step(st, matched, VehicleMeasurement(matched.position_m, matched.velocity_mps), 0.01, adapt=False)
    assert math.acos(min(1.0, float(quat_to_matrix(sp.q_world_body)[:, 2] @ n))) < 1e-6


def test_rate_lead_brings_the_touchdown_attitude_to_the_deck():
    """lab-deck's flyable plan at 4 deck phases, flown in rate mode through 30 ms of latency (predicted):
    the vehicle lags the plan's last swing into the deck's attitude by the rate loop's and rotors'
    response unless the rates are fed forward that much early (8.1 -> 3.3 deg median over 8 phases
    on the dev machine, bench/RESULTS.md)."""
    from gcs.planner_worker import flight_solver_options
    from planner.api import plan
    from planner.flyable import flyable
    from sim.vehicle import vehicle_params_from_scenario
    from sim.vehicle_closed_loop import LoopTiming, Measurement, Tracking, fly_trajectory
    sc = flyable(load_scenario(scenarios_dir() / "lab-deck.toml"))
    truth = vehicle_params_from_scenario(sc.vehicle)
    att = {0.0: [], 0.05: []}
    for t0 in (0.0, 1.0, 2.0, 3.0):
        s = replace(sc, platform=sc.platform.shifted(t0))
        r = plan(s, 100, options=flight_solver_options(modelled=True))   # as the flight plans
        assert r.solved
        for lead in att:
            res = fly_trajectory(r.trajectory, s, truth, make_controller(s.vehicle),
                                 timing=LoopTiming(t_hover_s=2.0), measurement=Measurement(delay_ticks=3),
                                 tracking=Tracking(setpoint_mode="rates", predict_s=0.03, press_depth_m=0.01,
                                                   rate_lead_s=lead))
            assert res.landed_on_deck
            att[lead].append(math.degrees(res.contact.attitude_error_rad))
    assert max(att[0.05]) < 5.0 and np.median(att[0.05]) < 3.0, att
    assert np.median(att[0.0]) > 1.5 * np.median(att[0.05]), att


def _sine_reference(t_s: float) -> Reference:
    amp_m, w = np.array([0.6, 0.3, 0.4]), 2.0
    return Reference(amp_m * np.sin(w * t_s) + [0.0, 0.0, 1.0], amp_m * w * np.cos(w * t_s),
                     -amp_m * w * w * np.sin(w * t_s))


def _fly_ideal(vehicle, stalls_s=()):
    """A vehicle that gets exactly the commanded acceleration (the controller's own model) flying
    a 2 rad/s sine for 4 s; in a stall (start, duration) the controller does not run, the vehicle
    keeps the last command and the next step is told the time since the previous one, as the
    flight's loop does. Returns (largest |Theta|, largest position error m)."""
    c = make_controller(vehicle)
    r0 = _sine_reference(0.0)
    p, v, a_cmd = r0.position_m.copy(), r0.velocity_mps.copy(), np.zeros(3)
    t_last, e_max = None, 0.0
    for k in range(400):
        t = k * 0.01
        if not any(s <= t < s + d - 1e-9 for s, d in stalls_s):
            c, sp = step(c, _sine_reference(t), VehicleMeasurement(p.copy(), v.copy()),
                         0.01 if t_last is None else t - t_last)
            a_cmd, t_last = sp.accel_cmd_mps2, t
        for _ in range(10):
            v = v + a_cmd * 0.001
            p = p + v * 0.001
        e_max = max(e_max, float(np.linalg.norm(p - _sine_reference(t + 0.01).position_m)))
    return float(np.abs(c.mrac.theta).max()), e_max


def test_a_loop_stall_is_no_model_error(vehicle):
    """Told the real time since its last step, the MRAC flies its reference model through a stall
    of the loop as the vehicle flew it (on the last command): the gains move as little as without
    one. Stepping the model by one period whatever the time (the flight's old way) left it 70 ms
    behind after each 80 ms stall and the gains drifted 13x as far (0.070 against 0.0055), the
    vehicle 5 cm off; integrating the whole stall in one Euler step and adapting over all of it,
    3.4x and 1.8 cm."""
    theta0, e0 = _fly_ideal(vehicle)
    theta, e = _fly_ideal(vehicle, ((1.0, 0.08), (2.03, 0.08), (3.1, 0.05)))
    assert theta0 < 0.01 and e0 < 0.005, (theta0, e0)     # the vehicle is the model: little to adapt
    assert theta < 1.5 * theta0, (theta, theta0)          # (0.0057 against 0.0055 on the dev machine)
    assert e < 0.005, e                                   # (2.6 mm; 3.8 mm without the stalls)


def test_a_stall_longer_than_the_restart_limit_restarts_the_reference_model(vehicle):
    c = make_controller(vehicle)
    meas = VehicleMeasurement(np.array([0.0, 0.0, 1.0]), np.zeros(3))
    c, _ = step(c, Reference.hold((0.0, 0.0, 1.0)), meas, 0.01)
    far = VehicleMeasurement(np.array([0.5, 0.0, 1.2]), np.array([0.3, 0.0, 0.0]))
    ref = Reference.hold((0.5, 0.0, 1.2))
    theta = c.mrac.theta.copy()
    # 0.3 s unseen (beyond model_restart_s): the model starts again from the measurement, one period on
    c1, _ = step(c, ref, far, 0.3)
    x_m = c1.mrac.x_m
    np.testing.assert_allclose(x_m[:3], far.position_m + 0.01 * x_m[3:], atol=1e-12)
    assert np.linalg.norm(x_m[3:] - far.velocity_mps) < 0.01 * 10.0     # one 10 ms step of at most 10 m/s^2
    np.testing.assert_allclose(c1.mrac.theta, theta, atol=1e-12)       # no model error at the restart
    # 0.2 s (within the limit): the model flew on from where it was, on its last acceleration (the
    # hold's: none), and is compared with the vehicle there
    c2, _ = step(c, ref, far, 0.2)
    np.testing.assert_allclose(c2.mrac.x_m[:3], [0.0, 0.0, 1.0], atol=0.01 * 10.0 * 0.01)


def test_loop_gaps_near_the_deck_do_not_cost_the_touchdown():
    """lab-deck's flyable plan flown as the flight flies it (rate mode, 30 ms latency predicted,
    rates led, 1 cm press) with one 80 ms stall of the loop at each of seven instants in the last
    2 s: every flight touches within 0.1 s of t_f and within the controller issue's aims (with no
    stall -0.02 s, 0.4 cm, 1.2 deg on the dev machine; with one, -0.04..+0.02 s, at most 1.25 cm
    and 2.7 deg). Before the reference model flew through stalls, the same stalls brought contact
    0.2-0.54 s early at 4.7-13 deg (the flight's fixed step), or 1.3-3.0 cm off and up to 0.16 s
    late (one Euler step over the stall)."""
    from planner.api import plan
    from planner.flyable import flyable
    from sim.vehicle import vehicle_params_from_scenario
    from sim.vehicle_closed_loop import LoopTiming, Measurement, Tracking, fly_trajectory
    sc0 = load_scenario(scenarios_dir() / "lab-deck.toml")
    sc = flyable(sc0)
    r = plan(sc, 100)
    assert r.solved
    traj = r.trajectory
    truth = vehicle_params_from_scenario(sc0.vehicle)
    for before_s in (None, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0):
        gaps = () if before_s is None else ((traj.t_f_s - before_s, 0.08),)
        # the press as it was when this was measured (always, not gated on the attitude: the
        # flight's default since, test_a_press_gated_on_the_attitude_brings_contact_to_t_f). Gated,
        # the stall 0.8 s before t_f touches at 3.3 deg (2.7 here), the other six within the aims too.
        res = fly_trajectory(traj, sc, truth, make_controller(sc0.vehicle),
                             timing=LoopTiming(t_hover_s=2.0, loop_gaps_s=gaps),
                             measurement=Measurement(delay_ticks=3),
                             tracking=Tracking(setpoint_mode="rates", predict_s=0.03, press_depth_m=0.01,
                                               rate_lead_s=0.05, press_align_deg=None))
        c = res.contact
        assert res.landed_on_deck, (before_s, c)
        if gaps:   # the stall held the last setpoint: no new thrust in it
            held = res.thrust_normalized[(res.t_s >= gaps[0][0] - 1e-9) & (res.t_s < gaps[0][0] + 0.08 - 1e-9)]
            assert held.size == 8 and np.ptp(held) == 0.0
        dt_s, att_deg = c.t_s - traj.t_f_s, math.degrees(c.attitude_error_rad)
        assert abs(dt_s) < 0.1 and c.position_error_plane_m < 0.03 and att_deg < 3.0, (before_s, dt_s, c)
        assert -0.15 <= c.relative_normal_speed_mps < 0.0, (before_s, c)


def test_the_press_waits_for_the_plans_attitude_to_meet_the_decks():
    from controller.tracking import press_into_deck
    n = np.array([0.0, 0.0, 1.0])

    def ref(tilt_deg):
        return Reference(np.zeros(3), np.zeros(3), np.zeros(3), euler_rad=np.array([math.radians(tilt_deg), 0.0, 0.0]))
    gate = (math.radians(2.0), math.radians(10.0))
    full = press_into_deck(ref(0.0), n, 0.0, depth_m=0.01, speed_mps=0.05)
    assert full.position_m[2] == pytest.approx(-0.01) and full.velocity_mps[2] == pytest.approx(-0.05)
    for tilt, share in ((1.0, 1.0), (6.0, 0.5), (10.0, 0.0), (20.0, 0.0)):
        r = press_into_deck(ref(tilt), n, 0.0, depth_m=0.01, speed_mps=0.05, align_rad=gate)
        assert r.position_m[2] == pytest.approx(-0.01 * share, abs=1e-12), tilt
        assert r.velocity_mps[2] == pytest.approx(-0.05 * share, abs=1e-12), tilt
    # without the plan's attitude there is nothing to wait for
    plain = Reference(np.zeros(3), np.zeros(3), np.zeros(3))
    assert press_into_deck(plain, n, 0.0, depth_m=0.01, align_rad=gate).position_m[2] == pytest.approx(-0.01)


def test_a_press_gated_on_the_attitude_brings_contact_to_t_f():
    """lab-deck's flyable plan at four deck phases, flown as the flight flies it: pressed into the
    deck only as the plan's attitude meets the deck's, the vehicle touches within 0.06 s of t_f and
    within the aims (+0.01..+0.03 s and -0.04 s, 1.6-2.0 deg on the dev machine). Pressed from
    0.4 s before t_f whatever the attitude, it touched 0.06-0.11 s early, while the plan was still
    swinging into the deck's attitude a few millimetres above it, at up to 4.7 deg.
    On the plans it was measured on, before the approach kept the rotors clear of the deck: with
    the clearance the plans meet the deck's attitude higher up, the press comes in earlier, and at
    the +0.5 s phase (a plan of 6.7 s, not 3.1 s) contact came 0.08 s early, within the aims (2.2 deg)."""
    from gcs.planner_worker import flight_solver_options
    from planner.api import plan
    from planner.flyable import FlightEnvelope, flyable
    from sim.vehicle import vehicle_params_from_scenario
    from sim.vehicle_closed_loop import LoopTiming, Measurement, Tracking, fly_trajectory
    sc0 = load_scenario(scenarios_dir() / "lab-deck.toml")
    truth = vehicle_params_from_scenario(sc0.vehicle)
    att = []
    for shift_s in (0.5, 1.0, 2.0, 2.5):
        f = flyable(sc0, FlightEnvelope(deck_clearance=False))
        s = replace(f, platform=f.platform.shifted(shift_s))
        r = plan(s, 100, options=flight_solver_options(modelled=True))   # as the flight plans
        assert r.solved
        res = fly_trajectory(r.trajectory, s, truth, make_controller(sc0.vehicle), timing=LoopTiming(t_hover_s=2.0),
                             measurement=Measurement(delay_ticks=3),
                             tracking=Tracking(setpoint_mode="rates", predict_s=0.03, rate_lead_s=0.05,
                                               press_depth_m=0.01, press_align_deg=(2.0, 10.0)))
        c = res.contact
        assert res.landed_on_deck, (shift_s, c)
        dt_s, deg = c.t_s - r.trajectory.t_f_s, math.degrees(c.attitude_error_rad)
        assert abs(dt_s) < 0.06 and c.position_error_plane_m < 0.03 and deg < 3.0, (shift_s, dt_s, c)
        assert -0.15 <= c.relative_normal_speed_mps < 0.0, (shift_s, c)
        att.append(deg)
    assert np.median(att) < 2.5, att


def test_fading_the_tilting_feedback_out_at_t_f_brings_the_touchdown_attitude_to_the_plans():
    """lab-deck's flyable plan (with the rotor clearance, as the flight plans) at three deck phases,
    flown as the flight flies it. The plan's attitude at t_f is the deck's; with the feedback
    across the thrust axis faded out over the last 0.2 s (FlightSettings.descent.tilt_align_s) the vehicle
    touches within 1.5 deg of the deck and nearer than with the whole feedback at every phase, at
    least half a degree nearer where the whole feedback leaves it beyond that 1.5 deg, and the
    position it gives up stays under a centimetre. Planned on the latency model's bounds (as a dry
    run plans), phase 2.0's plan has the clearance: 1.18 deg with the whole feedback, 1.00 faded;
    without it (its stage skipped when the first guess had used the wall-time bound) the figures
    were 1.1 against 2.4 deg."""
    from gcs.planner_worker import flight_solver_options
    from planner.api import plan
    from planner.flyable import FlightEnvelope, flyable
    from sim.vehicle import vehicle_params_from_scenario
    from sim.vehicle_closed_loop import LoopTiming, Measurement, Tracking, fly_trajectory
    sc0 = load_scenario(scenarios_dir() / "lab-deck.toml")
    truth = vehicle_params_from_scenario(sc0.vehicle)
    f = flyable(sc0, FlightEnvelope())
    for shift_s in (0.0, 1.0, 2.0):
        s = replace(f, platform=f.platform.shifted(shift_s))
        r = plan(s, 100, options=flight_solver_options(modelled=True))
        assert r.solved
        deg = {}
        for align_s in (0.0, 0.2):
            res = fly_trajectory(r.trajectory, s, truth, make_controller(sc0.vehicle),
                                 timing=LoopTiming(t_hover_s=2.0), measurement=Measurement(delay_ticks=3),
                                 tracking=Tracking(setpoint_mode="rates", predict_s=0.03, rate_lead_s=0.05,
                                                   press_depth_m=0.01, press_align_deg=(2.0, 10.0),
                                                   tilt_align_s=align_s))
            c = res.contact
            assert res.landed_on_deck, (shift_s, align_s, c)
            assert abs(c.t_s - r.trajectory.t_f_s) < 0.06 and c.position_error_plane_m < 0.01, (shift_s, align_s, c)
            assert -0.15 <= c.relative_normal_speed_mps < 0.0, (shift_s, align_s, c)
            deg[align_s] = math.degrees(c.attitude_error_rad)
        assert deg[0.2] < 1.5 and deg[0.2] < deg[0.0], (shift_s, deg)
        if deg[0.0] > 1.5:
            assert deg[0.2] < deg[0.0] - 0.5, (shift_s, deg)

