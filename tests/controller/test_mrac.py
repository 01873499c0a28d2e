"""MRAC of eqs. (22)-(23): Lyapunov solution, adaptation on a plant with a seeded mismatch, projection."""

from __future__ import annotations

import numpy as np
import pytest

from controller.lqr import design_translational_lqr
from controller.mrac import MracParams, MracState, design_mrac, mrac_output, mrac_update, regressor

G = 9.81


def test_P_solves_the_lyapunov_equation_and_is_positive_definite():
    lqr = design_translational_lqr(0.5)
    d = design_mrac(lqr)
    Q = np.diag([d.params.q_position] * 3 + [d.params.q_velocity] * 3)
    np.testing.assert_allclose(lqr.A_cl.T @ d.P + d.P @ lqr.A_cl, -Q, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(0.5 * (d.P + d.P.T)) > 0)


def fly_plant(use_mrac: bool, seed: int, t_s: float = 12.0, dt: float = 0.01, params=MracParams()):
    """A point mass whose thrust effectiveness and drag differ from the model, plus a steady push.

    True plant: a = lam (a_cmd + g e3) - g e3 - c v + d; the controller assumes lam = 1, c = 0, d = 0.
    The reference is a slow circle, so the error is excited all the time.
    """
    rng = np.random.default_rng(seed)
    lam = rng.uniform(0.75, 0.9)                 # 11-33 % heavier than modelled
    c = rng.uniform(0.1, 0.3)
    d = rng.uniform(-1.0, 1.0, 3) * np.array([1.0, 1.0, 0.3])
    lqr = design_translational_lqr(0.5)
    design = design_mrac(lqr, params)
    st = MracState()
    p, v = np.zeros(3), np.zeros(3)
    errs = []
    for k in range(int(t_s / dt)):
        t = k * dt
        w = 1.0
        pr = np.array([np.cos(w * t) - 1.0, np.sin(w * t), 0.2 * np.sin(0.5 * t)])
        vr = np.array([-w * np.sin(w * t), w * np.cos(w * t), 0.1 * np.cos(0.5 * t)])
        ar = np.array([-w * w * np.cos(w * t), -w * w * np.sin(w * t), -0.05 * np.sin(0.5 * t)])
        e = np.concatenate([pr - p, vr - v])
        u_ref = ar + np.array([0.0, 0.0, G])
        a_cmd = ar + lqr.K_acc @ e
        if use_mrac:
            eta = regressor(u_ref, v)
            a_cmd = a_cmd + mrac_output(design, st, eta)
            st = mrac_update(design, st, e, eta, dt)
        a = lam * (a_cmd + np.array([0.0, 0.0, G])) - np.array([0.0, 0.0, G]) - c * v + d
        v = v + a * dt
        p = p + v * dt
        errs.append(np.linalg.norm(e[:3]))
    return np.array(errs), st, design


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_adaptation_drives_the_tracking_error_down(seed):
    e_lqr, _, _ = fly_plant(False, seed)
    e_mrac, st, design = fly_plant(True, seed)
    n = len(e_lqr)
    last = slice(int(0.75 * n), n)
    # LQR alone keeps a steady error; with MRAC the error of the last quarter is far smaller ...
    assert e_mrac[last].mean() < 0.25 * e_lqr[last].mean()
    # ... and it decreases as the gains adapt
    assert e_mrac[last].mean() < 0.5 * e_mrac[int(0.05 * n):int(0.3 * n)].mean()
    assert np.all(np.abs(st.theta) <= design.bound + 1e-12)


def test_projection_keeps_gains_in_their_box_under_huge_adaptation_rates():
    p = MracParams(gamma_ref=1e4, gamma_vel=1e4, gamma_bias=1e4)
    errs, st, design = fly_plant(True, 5, t_s=3.0, params=p)
    assert np.all(np.abs(st.theta) <= design.bound + 1e-12)
    assert np.count_nonzero(np.isclose(np.abs(st.theta), design.bound) & (design.bound > 0)) > 0
    assert np.all(np.isfinite(errs))
    # structure: the u* and v blocks stay diagonal
    assert np.all(st.theta[:6][~np.vstack([np.eye(3), np.eye(3)]).astype(bool)] == 0.0)


def test_output_is_bounded():
    design = design_mrac(design_translational_lqr(0.5))
    st = MracState(np.full((7, 3), 0.0) + design.bound)
    a = mrac_output(design, st, regressor(np.array([50.0, 50.0, 50.0]), np.array([10.0, 10.0, 10.0])))
    assert np.linalg.norm(a) == pytest.approx(design.params.max_accel_mps2)
