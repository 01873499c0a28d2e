"""The closed loop's plain-float paths give the bits of the numpy code they replace: the RK4 step,
the gusts, the rotor curve, the touchdown check near the deck, a tick of rate-mode substeps, and
the controller's attitude from a thrust direction (np.cross)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.scenario import load_scenario, scenarios_dir
from sim import vehicle as V
from sim.autopilot import AttitudeCommand, AutopilotState, autopilot_params_for, autopilot_step
from sim.vehicle_closed_loop import _rate_mode_substeps

SC = load_scenario(scenarios_dir() / "lab-deck.toml")
TRUTH = V.vehicle_params_from_scenario(SC.vehicle, mass_scale=1.13)


def _state(rng, p, jitter_m: float = 0.0):
    q = rng.normal(size=4) * np.array([1.0, 0.1, 0.1, 0.3]) + np.array([3.0, 0.0, 0.0, 0.0])
    return V.VehicleState(0.37, np.array(p) + rng.normal(0, jitter_m, 3), rng.normal(0, 0.5, 3), q / np.linalg.norm(q),
                          rng.normal(0, 0.8, 3), rng.uniform(1.0, 4.0, 4))


def test_the_rk4_step_in_floats_is_the_numpy_step_to_the_bit():
    rng = np.random.default_rng(11)
    mdl = V._model(TRUTH)
    for _ in range(300):
        x = V.pack(_state(rng, (0.1, -0.2, 1.2), 0.05))
        f, w = rng.uniform(0.0, 5.0, 4), rng.normal(0, 2.0, 3)
        assert V.rk4_step_list(x.tolist(), f.tolist(), w.tolist(), mdl, 0.002) == V.rk4_step(x, f, w, mdl, 0.002).tolist()


def test_gusts_and_the_rotor_curve_in_floats_are_numpys():
    rng = np.random.default_rng(12)
    wind = V.Wind((0.4, -1.1, 0.0), gust_mps=0.3, seed=77)
    assert all(wind.velocity_list(t) == wind.velocity(t).tolist() for t in rng.uniform(-3.0, 30.0, 300).tolist())
    assert V.Wind((0.4, -1.1, 0.0)).velocity_list(1.0) == [0.4, -1.1, 0.0]
    for u in rng.uniform(-0.2, 1.2, (200, 4)):
        assert TRUTH.rotor.thrust_of_throttle_list(u.tolist()) == TRUTH.rotor.thrust_of_throttle(u).tolist()


def test_the_touchdown_check_skips_the_exact_pose_only_clear_of_the_deck():
    surf = V.Surfaces(ground_z_m=None, deck_motion=SC.platform, deck_half_size_m=0.4)
    rng = np.random.default_rng(13)
    skipped = touched = 0
    for t in rng.uniform(0.0, 10.0, 400).tolist():
        deck = V.deck_pose(surf, t)
        n = deck.R_world_deck[:, 2]
        # from 5 cm above the deck's plane to 1 cm into it, over the plate and beside it
        p = deck.p_world_m + deck.R_world_deck @ np.array([*rng.uniform(-0.5, 0.5, 2), 0.0]) + rng.uniform(-0.01, 0.05) * n
        s = V.VehicleState(t, p, np.array([0.0, 0.0, -0.3]), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.ones(4))
        clear = V.surely_clear(surf, t, p.tolist())
        d = float((p - deck.p_world_m) @ n)
        assert clear == (d > V.DECK_CLEAR_MARGIN_M) or abs(d - V.DECK_CLEAR_MARGIN_M) < 1e-12
        ev = V._touchdown(s, TRUTH, surf)
        if clear:
            skipped += 1
            assert ev is None
        touched += ev is not None
    assert skipped > 100 and touched > 20


@pytest.mark.parametrize("height_m", [0.9, 0.006])   # far above the deck; touching down within the tick
def test_a_tick_of_rate_mode_substeps_is_the_step_by_step_loop(height_m):
    rng = np.random.default_rng(14)
    ap = autopilot_params_for(TRUTH)
    wind = V.Wind((1.0, -0.5, 0.0), gust_mps=0.2, seed=3)
    surf = V.Surfaces(ground_z_m=None, deck_motion=SC.platform, deck_half_size_m=0.4)
    contacts = 0
    for k in range(40):
        t = 2.0 + 0.01 * k
        deck = V.deck_pose(surf, t)
        s = _state(rng, deck.p_world_m + height_m * deck.R_world_deck[:, 2])
        s = V.VehicleState(t, s.p_world_m, np.array([0.0, 0.0, -1.5]), s.q_world_body, s.omega_body_radps,
                           s.rotor_thrust_n)
        aps = AutopilotState(rng.normal(0, 0.5, 3), None if k == 0 else rng.normal(0, 0.5, 3))
        cmd = AttitudeCommand(None, rng.normal(0, 2.0, 3), float(rng.uniform(0.2, 0.8)))
        fs, faps, fev = _rate_mode_substeps(s, aps, cmd, TRUTH, ap, 0.002, 5, wind, surf)
        ev = None
        for _ in range(5):
            aps, th = autopilot_step(aps, cmd, s.q_world_body, s.omega_body_radps, 0.002, ap)
            r = V.step(s, th, TRUTH, 0.002, wind, surf)
            s = r.state
            if r.event is not None:
                ev = r.event
                break
        assert fs.t_s == s.t_s and (fev is None) == (ev is None) and fs.contact == s.contact
        for a, b in ((fs.p_world_m, s.p_world_m), (fs.v_world_mps, s.v_world_mps), (fs.q_world_body, s.q_world_body),
                     (fs.omega_body_radps, s.omega_body_radps), (fs.rotor_thrust_n, s.rotor_thrust_n),
                     (faps.rate_integral, aps.rate_integral), (faps.last_omega_radps, aps.last_omega_radps)):
            assert np.array_equal(a, b)
        if ev is not None:
            contacts += 1
            assert fev.t_s == ev.t_s and fev.position_error_plane_m == ev.position_error_plane_m
    assert (contacts == 0) if height_m > 0.5 else (contacts > 30)


def test_the_attitude_from_a_thrust_direction_is_np_crosss():
    from controller.tracking import attitude_from_thrust_direction
    rng = np.random.default_rng(15)
    for _ in range(500):
        b3 = rng.normal(size=3)
        b3[2] = abs(b3[2]) + 0.05
        b3 /= np.linalg.norm(b3)
        yaw = float(rng.uniform(-math.pi, math.pi))
        y_c = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        b1 = np.cross(y_c, b3)
        b1 /= np.linalg.norm(b1)
        assert np.array_equal(attitude_from_thrust_direction(b3, yaw), np.column_stack([b1, np.cross(b3, b1), b3]))
