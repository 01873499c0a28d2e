"""The independent plan check: exact on consistent trajectories, and it catches what is wrong."""

from dataclasses import replace

import numpy as np
import pytest

from planner.check import check_plan, simulate_open_loop
from planner.scenario import G_MPS2, PlatformMotion, StartState
from planner.trajectory import Trajectory


def hover(n=50, t_f=1.0, z=1.0, mass=0.5):
    t = np.linspace(0, t_f, n)
    zeros = np.zeros((n, 3))
    p = np.tile([0.0, 0.0, z], (n, 1))
    return Trajectory(t, p, zeros.copy(), zeros.copy(), zeros.copy(), zeros.copy(), np.full(n, mass * G_MPS2), zeros.copy())


def test_open_loop_hover_stays_put():
    tr = hover()
    pos, rots = simulate_open_loop(tr, 0.5, (2.3e-3, 2.3e-3, 4e-3))
    assert np.abs(pos - tr.position_m).max() < 1e-9
    assert np.abs(rots - np.eye(3)).max() < 1e-12


def test_open_loop_torque_spin_up_matches_closed_form():
    tr = hover(n=101, t_f=0.5)
    tr = replace(tr, torque_nm=np.tile([0.0, 0.0, 0.01], (101, 1)))
    pos, rots = simulate_open_loop(tr, 0.5, (2.3e-3, 2.3e-3, 4e-3))
    yaw = np.arctan2(rots[-1][1, 0], rots[-1][0, 0])
    assert yaw == pytest.approx(0.5 * 0.01 / 4e-3 * 0.5**2, rel=1e-6)   # yaw = tau t^2 / (2 I_z)


def test_check_of_a_hover_at_a_still_deck_is_clean(scenario):
    s = replace(scenario("paper-fig6"), start=StartState((0.0, 0.0, 1.0)), platform=PlatformMotion((0.0, 0.0, 1.0)))
    c = check_plan(hover(), s)
    assert c.max_violation < 1e-12 and c.open_loop_position_drift_m < 1e-9


def test_check_flags_thrust_and_terminal_errors(scenario):
    s = replace(scenario("paper-fig6"), start=StartState((0.0, 0.0, 1.0)), platform=PlatformMotion((0.0, 0.0, 0.9)))
    tr = hover()
    thrust = tr.thrust_n.copy()
    thrust[10] = s.vehicle.thrust_max_n + 2.0
    c = check_plan(replace(tr, thrust_n=thrust), s)
    assert c.violations["thrust_max_n"] == pytest.approx(2.0)
    assert c.terminal_position_error_m == pytest.approx(0.1)
    assert c.max_violation >= 2.0
