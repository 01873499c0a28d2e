"""Eq. (20) against a numerical Jacobian of eq. (1); the LQR against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.lqr import LqrWeights, design_translational_lqr, lqr_gain
from controller.model import ThrustModel, hover_linear_model, translational_model
from frames import body_rates_to_euler_rates, euler_to_matrix

G = 9.81


def f_eq1(x, u, m, I):
    """Eq. (1)-(2) in the state (p, v, theta, Omega), written independently of controller.model."""
    v, th, om = x[3:6], x[6:9], x[9:12]
    R = euler_to_matrix(th)
    acc = R @ np.array([0.0, 0.0, u[0]]) / m - np.array([0.0, 0.0, G])
    th_dot = body_rates_to_euler_rates(th, om)
    om_dot = (u[1:] - np.cross(om, I * om)) / I
    return np.concatenate([v, acc, th_dot, om_dot])


@pytest.mark.parametrize("yaw", [0.0, 0.7])
def test_hover_model_is_the_jacobian_of_eq1(yaw):
    m, I = 0.5, np.array([2.3e-3, 2.4e-3, 4.0e-3])
    x0 = np.zeros(12)
    x0[8] = yaw
    u0 = np.array([m * G, 0.0, 0.0, 0.0])
    A, B = hover_linear_model(m, I, yaw)
    h = 1e-6
    An = np.column_stack([(f_eq1(x0 + h * e, u0, m, I) - f_eq1(x0 - h * e, u0, m, I)) / (2 * h) for e in np.eye(12)])
    Bn = np.column_stack([(f_eq1(x0, u0 + h * e, m, I) - f_eq1(x0, u0 - h * e, m, I)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(A, An, atol=1e-6)
    np.testing.assert_allclose(B, Bn, atol=1e-6)


def double_integrator_gain(q1, q2, r, b=1.0):
    """Closed form of the LQR of x'' = b u with cost q1 x^2 + q2 x'^2 + r u^2."""
    rb = r / b ** 2
    k1 = math.sqrt(q1 / rb)
    k2 = math.sqrt(q2 / rb + 2.0 * k1)
    return np.array([k1, k2]) / b


def test_lqr_matches_double_integrator_closed_form():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    K = lqr_gain(A, B, np.diag([9.0, 2.0]), np.array([[0.5]]))
    np.testing.assert_allclose(K[0], double_integrator_gain(9.0, 2.0, 0.5), rtol=1e-9)


def test_translational_lqr_is_three_decoupled_double_integrators():
    m = 0.71
    w = LqrWeights()
    lqr = design_translational_lqr(m, w)
    # x'' = g pitch, y'' = -g roll, z'' = dT / m
    kx = double_integrator_gain(w.position[0], w.velocity[0], w.tilt, G)
    ky = double_integrator_gain(w.position[1], w.velocity[1], w.tilt, -G)
    kz = double_integrator_gain(w.position[2], w.velocity[2], w.thrust_accel / m ** 2, 1.0 / m)
    np.testing.assert_allclose(lqr.K[1, [0, 3]], kx, rtol=1e-8)   # pitch from x errors
    np.testing.assert_allclose(lqr.K[0, [1, 4]], ky, rtol=1e-8)   # roll from y errors
    np.testing.assert_allclose(lqr.K[2, [2, 5]], kz, rtol=1e-8)
    off = lqr.K.copy()
    off[1, [0, 3]] = off[0, [1, 4]] = off[2, [2, 5]] = 0.0
    assert np.abs(off).max() < 1e-9
    # as accelerations the vertical loop does not depend on the mass (the cross terms are rounding
    # noise, ~1e-15, whose digits change with the BLAS: compared absolutely)
    lqr2 = design_translational_lqr(2 * m, w)
    np.testing.assert_allclose(lqr.K_acc, lqr2.K_acc, rtol=1e-8, atol=1e-12)
    assert np.all(np.linalg.eigvals(lqr.A_cl).real < 0)


def test_translational_model_is_rows_of_eq20():
    A, B = translational_model(0.5)
    A12, B12 = hover_linear_model(0.5, (1.0, 1.0, 1.0))
    np.testing.assert_array_equal(A, A12[:6, :6])
    np.testing.assert_array_equal(B[:, 2], B12[:6, 0])
    np.testing.assert_array_equal(B[:, :2], A12[:6, 6:8])


@pytest.mark.parametrize("k", [0.0, 0.3, 1.0])
def test_thrust_model_round_trip(k):
    tm = ThrustModel(20.0, k)
    for T in (0.0, 1.0, 6.96, 19.9):
        assert tm.thrust_n(tm.normalized(T)) == pytest.approx(T, abs=1e-9)
    assert tm.normalized(25.0) == 1.0 and tm.normalized(-1.0) == 0.0
