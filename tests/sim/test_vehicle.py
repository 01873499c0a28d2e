"""The software vehicle's physics against closed forms: free fall, hover, rotor lag, torque spin-up,
drag and wind, contact with ground and a moving deck."""

from __future__ import annotations

import math

import numpy as np
import pytest

from frames import euler_to_matrix, quat_to_matrix, rotation_angle_between
from planner.scenario import PlatformMotion, SineTerm
from sim.autopilot import autopilot_params_for, throttle_of_thrust
from sim.vehicle import (RotorParams, Surfaces, VehicleParams, VehicleState, Wind, hover_state, landed_state,
                         step)

G = 9.81


def params(drag=(0.0, 0.0, 0.0), tau=0.03, mass=0.8, inertia=(8e-3, 9e-3, 1.4e-2)) -> VehicleParams:
    return VehicleParams(mass, inertia, RotorParams(5.0, 0.6, tau, 0.016), 0.17, drag)


def free(p, v=(0.0, 0.0, 0.0), f=(0.0, 0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0)):
    return VehicleState(0.0, np.array(p, float), np.array(v, float), np.array(q, float), np.array(omega, float),
                        np.array(f, float))


def run(s, throttle, P, t_s, dt=0.002, **kw):
    for _ in range(int(round(t_s / dt))):
        s = step(s, throttle, P, dt, **kw).state
    return s


def throttle_for(P: VehicleParams, f_n: float) -> float:
    """Invert the true curve f = f_max (k u^2 + (1 - k) u) in closed form."""
    k, fm = P.rotor.curve_quadratic, P.rotor.thrust_max_n
    return (-(1 - k) + math.sqrt((1 - k) ** 2 + 4 * k * f_n / fm)) / (2 * k)


def test_free_fall_is_parabolic():
    P = params()
    s = run(free((1.0, 2.0, 50.0), v=(0.5, 0.0, 1.0)), np.zeros(4), P, 2.0)
    assert s.t_s == pytest.approx(2.0)
    np.testing.assert_allclose(s.p_world_m, [1.0 + 0.5 * 2.0, 2.0, 50.0 + 1.0 * 2.0 - 0.5 * G * 4.0], atol=1e-9)
    np.testing.assert_allclose(s.v_world_mps, [0.5, 0.0, 1.0 - G * 2.0], atol=1e-9)


def test_free_fall_with_linear_drag_matches_exponential():
    P = params(drag=(0.1, 0.1, 0.2))
    s = run(free((0.0, 0.0, 100.0)), np.zeros(4), P, 1.5)
    c, m = 0.2, P.mass_kg
    vz = -(m * G / c) * (1.0 - math.exp(-c * 1.5 / m))
    assert s.v_world_mps[2] == pytest.approx(vz, rel=1e-8)


def test_hover_throttle_holds_position_and_matches_autopilot_inverse():
    P = params()
    u = throttle_for(P, P.mass_kg * G / 4)
    ap = autopilot_params_for(P)
    assert throttle_of_thrust(np.array([P.mass_kg * G / 4]), ap)[0] == pytest.approx(u, rel=1e-12)
    s = run(hover_state(P, (0.0, 0.0, 2.0)), np.full(4, u), P, 3.0)
    np.testing.assert_allclose(s.p_world_m, [0.0, 0.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(s.rotor_thrust_n, P.mass_kg * G / 4, rtol=1e-12)


def test_rotor_lag_is_first_order():
    P = params(tau=0.05)
    s = free((0.0, 0.0, 100.0))
    s1 = run(s, np.ones(4), P, 0.05, dt=0.001)
    # f(t) = f_max (1 - exp(-t / tau)); RK4 at dt = tau / 50 is exact to ~1e-9
    np.testing.assert_allclose(s1.rotor_thrust_n, 5.0 * (1 - math.exp(-1.0)), rtol=1e-8)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_pure_torque_spin_up(axis):
    P = params()
    M = P.allocation()
    f0 = P.mass_kg * G / 4
    tau = np.zeros(3)
    tau[axis] = 0.02 if axis == 2 else 0.1
    f = np.linalg.solve(M, np.concatenate([[4 * f0], tau]))
    u = np.array([throttle_for(P, fi) for fi in f])
    s0 = free((0.0, 0.0, 100.0), f=f)                    # rotors already at their thrust: no lag
    t = 0.3
    s = run(s0, u, P, t)
    alpha = tau[axis] / P.inertia_kgm2[axis]
    expected = np.zeros(3)
    expected[axis] = alpha * t
    np.testing.assert_allclose(s.omega_body_radps, expected, atol=1e-9)
    angle = 0.5 * alpha * t * t
    e = np.zeros(3)
    e[axis] = angle
    assert rotation_angle_between(quat_to_matrix(s.q_world_body), euler_to_matrix(e)) < 1e-8


def test_steady_wind_pushes_to_wind_speed_through_drag():
    P = params(drag=(0.15, 0.15, 0.1))
    u = throttle_for(P, P.mass_kg * G / 4)
    wind = Wind(steady_mps=(2.0, -1.0, 0.0))
    s = run(hover_state(P, (0.0, 0.0, 10.0)), np.full(4, u), P, 2.0, wind=wind)
    k = 0.15 / P.mass_kg
    np.testing.assert_allclose(s.v_world_mps[:2], np.array([2.0, -1.0]) * (1 - math.exp(-k * 2.0)), rtol=1e-8)


def test_gusts_are_reproducible_and_of_the_asked_size():
    w1, w2 = Wind((1.0, 0.0, 0.0), gust_mps=0.5, seed=3), Wind((1.0, 0.0, 0.0), gust_mps=0.5, seed=4)
    t = np.arange(0.0, 600.0, 0.05)
    a = np.array([w1.velocity(x) for x in t])
    np.testing.assert_array_equal(a[100], Wind((1.0, 0.0, 0.0), gust_mps=0.5, seed=3).velocity(t[100]))
    assert not np.allclose(a[100], w2.velocity(t[100]))
    assert a[:, 0].mean() == pytest.approx(1.0, abs=0.05)
    assert a[:, 0].std() == pytest.approx(0.5, rel=0.15) and a[:, 1].std() == pytest.approx(0.5, rel=0.15)


def test_drop_onto_level_deck_reports_contact():
    P = params()
    deck = PlatformMotion(position_m=(0.0, 0.0, 1.0))
    surf = Surfaces(ground_z_m=None, deck_motion=deck)
    s = free((0.1, -0.05, 1.5))
    ev = None
    for _ in range(1000):
        r = step(s, np.zeros(4), P, 0.001, surfaces=surf)
        s = r.state
        if r.event:
            ev = r.event
            break
    t_hit = math.sqrt(2 * 0.5 / G)
    assert ev is not None and ev.surface == "deck"
    assert ev.t_s == pytest.approx(t_hit, abs=0.0011)
    assert ev.relative_normal_speed_mps == pytest.approx(-G * t_hit, abs=G * 0.0011)
    assert ev.position_error_plane_m == pytest.approx(math.hypot(0.1, 0.05), abs=1e-9)
    assert ev.attitude_error_rad == pytest.approx(0.0, abs=1e-9)
    # then held on the deck with the rotors off
    s = run(s, np.zeros(4), P, 0.5, dt=0.001, surfaces=surf)
    assert s.landed and s.p_world_m[2] == pytest.approx(1.0)


def test_contact_with_heaving_tilted_deck_uses_relative_velocity_and_tilt():
    P = params()
    # deck heaving at 0.5 m/s upward through z = 0 at t = 0, rolled 0.2 rad
    deck = PlatformMotion(position_m=(0.0, 0.0, 0.0), euler_rad=(0.2, 0.0, 0.0),
                          heave=(SineTerm(0.5, 1.0, 0.0),))
    surf = Surfaces(ground_z_m=None, deck_motion=deck)
    s = free((0.0, 0.0, 0.002), v=(0.0, 0.0, -0.3))
    r = step(s, np.zeros(4), P, 0.002, surfaces=surf)
    for _ in range(50):
        if r.event:
            break
        r = step(r.state, np.zeros(4), P, 0.002, surfaces=surf)
    ev = r.event
    assert ev is not None
    n = euler_to_matrix((0.2, 0.0, 0.0))[:, 2]
    v_rel = np.array([0.0, 0.0, -0.3 - G * ev.t_s - 0.5 * math.cos(ev.t_s)])
    assert ev.relative_normal_speed_mps == pytest.approx(v_rel @ n, abs=1e-3)
    assert ev.attitude_error_rad == pytest.approx(0.2, abs=1e-6)
    assert ev.tilt_error_rad == pytest.approx(0.2, abs=1e-6)
    # held on the moving deck: follows its heave
    s = run(r.state, np.zeros(4), P, 0.3, surfaces=surf)
    assert s.landed
    r_deck = euler_to_matrix((0.2, 0.0, 0.0)) @ np.array(s.contact.p_surface_m)
    np.testing.assert_allclose(s.p_world_m, np.array([0.0, 0.0, 0.5 * math.sin(s.t_s)]) + r_deck, atol=1e-12)
    assert abs(s.contact.p_surface_m[1]) < 2e-3       # it stays where it touched down


def test_on_ground_until_thrust_exceeds_weight_then_lifts_off():
    P = params()
    s = landed_state(P, (1.0, 2.0, 5.0))
    below = throttle_for(P, 0.95 * P.mass_kg * G / 4)
    above = throttle_for(P, 1.2 * P.mass_kg * G / 4)
    s = run(s, np.full(4, below), P, 1.0)
    assert s.landed and s.p_world_m[2] == 0.0
    lifted = False
    for _ in range(500):
        r = step(s, np.full(4, above), P, 0.002)
        s = r.state
        lifted |= r.lifted_off
    assert lifted and not s.landed and s.p_world_m[2] > 0.05


def test_far_below_a_tilted_deck_is_not_on_it():
    # a vehicle on the floor 2.2 m below a deck rolled 0.4 rad, whose projection along the deck
    # normal falls on the plate: under the plate, not touching it (it was put onto the deck)
    P = params()
    R = euler_to_matrix((0.4, 0.0, 0.0))
    deck = PlatformMotion(position_m=(1.0, 1.0, 0.0), euler_rad=(0.4, 0.0, 0.0))
    p = np.array([1.0, 1.0, 0.0]) - 2.2 * R[:, 2] + 0.1 * R[:, 0]
    surf = Surfaces(ground_z_m=float(p[2]) - 1.0, deck_motion=deck)
    r = step(free(p, v=(0.0, 0.0, 0.5)), np.zeros(4), P, 0.002, surfaces=surf)
    assert r.event is None and not r.state.landed
    # just below the plate's plane (within one step's travel) it is touching
    p_near = np.array([1.0, 1.0, 0.0]) - 0.003 * R[:, 2] + 0.1 * R[:, 0]
    r = step(free(p_near, v=(0.0, 0.0, -0.5)), np.zeros(4), P, 0.002, surfaces=surf)
    assert r.event is not None and r.event.surface == "deck"


class _VibratingDeck:
    """A deck provider: heave sin(t) (1 m/s at t = 0) plus a 100 Hz velocity dither of
    +-0.03 m/s (+-19 m/s^2, 0.05 mm), as the emulated drives' CSP loop gives the dry-run deck."""

    def __call__(self, t_s):
        from sim.vehicle import DeckPose
        w = 2 * math.pi * 100.0
        z = math.sin(t_s) + 0.03 / w * math.sin(w * t_s)
        vz = math.cos(t_s) + 0.03 * math.cos(w * t_s)
        return DeckPose(np.array([0.0, 0.0, z]), np.array([0.0, 0.0, vz]), np.eye(3), np.zeros(3))


def test_an_unpowered_vehicle_rests_on_a_vibrating_heaving_deck():
    # the deck decelerates at under 1 m/s^2 (heave) while its dither reaches +-19 m/s^2: a vehicle
    # without thrust stays on it (the lift-off test takes the deck's acceleration over 20 ms)
    P = params()
    deck = _VibratingDeck()
    surf = Surfaces(ground_z_m=None, deck_provider=deck, deck_top_m=2.0)
    s = free((0.0, 0.0, 0.001), v=(0.0, 0.0, 0.9))
    lifts = touches = 0
    for _ in range(1000):       # 2 s, from mid-heave over the top
        r = step(s, np.zeros(4), P, 0.002, surfaces=surf)
        lifts += r.lifted_off
        touches += r.event is not None
        s = r.state
    assert touches == 1 and lifts == 0 and s.landed
    assert s.p_world_m[2] == pytest.approx(deck(s.t_s).p_world_m[2], abs=1e-12)
    # and thrust above its weight still lifts it off
    above = throttle_for(P, 1.2 * P.mass_kg * G / 4)
    lifted = False
    for _ in range(200):
        r = step(s, np.full(4, above), P, 0.002, surfaces=surf)
        lifted |= r.lifted_off
        s = r.state
    assert lifted and not s.landed
