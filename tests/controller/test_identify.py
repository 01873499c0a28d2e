"""The thrust mapping from a flight, against closed forms and the socket-free software vehicle."""

import math

import numpy as np
import pytest

from controller.identify import IdentifyError, identify_thrust, smoothed_acceleration
from controller.model import ThrustModel

G = 9.81


def _vertical_flight(m=0.9, tmax=22.0, k=0.3, drag=0.06, delay=0.03, seed=0):
    """A vertical flight with a closed-form height; the normalised thrust that flies it, sent
    ``delay`` early, at 100 Hz; poses at 120 Hz."""
    rng = np.random.default_rng(seed)
    amp, om, ph = rng.uniform(0.15, 0.3, 3), rng.uniform(2.5, 4.0, 3), rng.uniform(0, 2 * math.pi, 3)

    def z(t):
        return 1.0 + sum(A * np.sin(w * t + f) for A, w, f in zip(amp, om, ph))

    def dz(t):
        return sum(A * w * np.cos(w * t + f) for A, w, f in zip(amp, om, ph))

    def ddz(t):
        return -sum(A * w * w * np.sin(w * t + f) for A, w, f in zip(amp, om, ph))

    model = ThrustModel(tmax, k)
    t_sp = np.arange(0.0, 12.0, 0.01)
    thrust = m * (ddz(t_sp + delay) + G) + drag * dz(t_sp + delay)
    s = np.array([model.normalized(x) for x in thrust])
    t_pose = np.arange(0.0, 12.0, 1 / 120)
    p = np.column_stack([np.zeros_like(t_pose), np.zeros_like(t_pose), z(t_pose)])
    return t_sp, s, t_pose, p, ddz(t_pose)


def test_smoothed_acceleration_of_a_parabola_is_exact():
    t = np.arange(0.0, 1.0, 1 / 120)
    p = np.column_stack([t, 0.5 * 3.0 * t * t, -0.5 * t * t])
    a = smoothed_acceleration(t, p)
    ok = np.isfinite(a[:, 0])
    assert ok.sum() > 100
    np.testing.assert_allclose(a[ok], np.tile([0.0, 3.0, -1.0], (ok.sum(), 1)), atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_given_the_mass_the_curve_delay_and_hover_thrust_come_back(seed):
    m, tmax, k, drag, delay = 0.9, 22.0, 0.3, 0.06, 0.03
    t_sp, s, t_pose, p, _ = _vertical_flight(m, tmax, k, drag, delay, seed)
    fit = identify_thrust(t_sp, s, t_pose, p, mass_kg=m)
    assert fit.quadratic_fitted and fit.thrust_range_norm[1] - fit.thrust_range_norm[0] >= 0.25
    assert fit.thrust_max_n == pytest.approx(tmax, rel=0.01)
    assert fit.quadratic == pytest.approx(k, abs=0.02)
    assert fit.delay_s == pytest.approx(delay, abs=0.0051)
    assert fit.hover_thrust_norm == pytest.approx(ThrustModel(tmax, k).normalized(m * G), rel=0.01)


@pytest.mark.parametrize("seed", range(4))
def test_given_the_curve_the_mass_comes_back(seed):
    m, tmax, drag, delay = 1.3, 30.0, 0.05, 0.02
    t_sp, s, t_pose, p, _ = _vertical_flight(m, tmax, 0.0, drag, delay, seed)
    fit = identify_thrust(t_sp, s, t_pose, p, thrust_max_n=tmax)
    assert fit.mass_kg == pytest.approx(m, rel=0.01) and fit.drag_z_nspm == pytest.approx(drag, abs=0.02)


def test_a_narrow_thrust_span_fits_no_curve():
    """A hover and a gentle climb (normalised thrust within a few per cent): k is not fitted (the
    noise would be taken for curvature) but held at 0, and said so."""
    m, tmax = 0.9, 22.0
    t = np.arange(0.0, 10.0, 0.01)
    z = 1.0 + 0.05 * np.sin(1.5 * t)
    s = m * (G - 0.05 * 1.5 ** 2 * np.sin(1.5 * t)) / tmax
    p = np.column_stack([np.zeros_like(t), np.zeros_like(t), z])
    fit = identify_thrust(t, s, t, p, mass_kg=m, delays_s=(0.0,))
    assert not fit.quadratic_fitted and fit.quadratic == 0.0
    assert fit.thrust_max_n == pytest.approx(tmax, rel=0.01)
    assert fit.hover_thrust_norm == pytest.approx(m * G / tmax, rel=0.01)


def test_one_of_mass_and_thrust_must_be_given_and_a_steady_hover_is_not_enough():
    t_sp, s, t_pose, p, _ = _vertical_flight()
    with pytest.raises(IdentifyError, match="exactly one of the mass"):
        identify_thrust(t_sp, s, t_pose, p)
    with pytest.raises(IdentifyError, match="need at least"):
        identify_thrust(t_sp[:10], s[:10], t_pose[:10], p[:10], mass_kg=1.0)


def test_the_software_vehicle_heavier_than_its_scenario_is_weighed_within_3_percent():
    """The socket-free software vehicle (its autopilot linearises the thrust: PX4 THR_MDL_FAC)
    20 % heavier than the scenario says, flying a landing: given the scenario's maximum thrust,
    the fit finds the true mass; given the true mass, the true maximum thrust."""
    from planner.scenario import load_scenario, scenarios_dir
    from sim.vehicle import vehicle_params_from_scenario
    from sim.vehicle_closed_loop import LoopTiming, fastest_polynomial_plan, fly_trajectory
    from controller.tracking import make_controller
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    truth = vehicle_params_from_scenario(sc.vehicle, mass_scale=1.2)
    traj = fastest_polynomial_plan(sc)
    r = fly_trajectory(traj, sc, truth, make_controller(sc.vehicle, use_mrac=True), timing=LoopTiming(t_hover_s=1.0))
    # airborne and off the deck: up to 0.2 s before the contact
    t_end = r.contact.t_s - 0.2 if r.contact is not None else r.t_s[-1]
    air = r.t_s < t_end
    t, p, s = r.t_s[air], r.position_m[air], r.thrust_normalized[air]
    fit = identify_thrust(t, s, t, p, thrust_max_n=truth.thrust_max_n)
    assert fit.mass_kg == pytest.approx(truth.mass_kg, rel=0.03), fit
    fit = identify_thrust(t, s, t, p, mass_kg=truth.mass_kg, quadratic=0.0)
    assert fit.thrust_max_n == pytest.approx(truth.thrust_max_n, rel=0.03), fit
