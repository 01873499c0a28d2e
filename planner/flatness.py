"""Differential-flatness maps of the paper's quadrotor (eqs. 1, 2, 8, 9, 19), symbolic and numeric.

Flat outputs: position p (world ENU) and yaw psi. From the acceleration a and yaw the thrust
direction fixes roll and pitch (Z-Y-X Euler); from the jerk j and the yaw rate the Euler rates and
body rates follow (eq. 2); from their derivative the torques (eq. 8, second line).

Every function takes ``xp`` (numpy or casadi) so the NLP and the numerical check share one formula.
"""

from __future__ import annotations

import math

import numpy as np

from planner.scenario import G_MPS2

# Rotor layout of a quad X in FLU (x forward, y left): front-right, rear-left, front-left, rear-right,
# with the spin sign of each rotor's drag moment about +z.
ROTOR_XY = np.array([[1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [-1.0, -1.0]]) / math.sqrt(2.0)
ROTOR_SPIN = np.array([1.0, 1.0, -1.0, -1.0])


def allocation_matrix(arm_length_m: float, yaw_moment_per_thrust_m: float) -> np.ndarray:
    """4x4 M with (T, tau_x, tau_y, tau_z) = M f for the rotor thrusts f (N) of a quad X (FLU)."""
    xy = ROTOR_XY * arm_length_m
    return np.vstack([np.ones(4), xy[:, 1], -xy[:, 0], ROTOR_SPIN * yaw_moment_per_thrust_m])


def _xp_sqrt(x, xp):
    return xp.sqrt(x)


def yaw_frame(f, psi, xp=np):
    """The specific thrust f = a + g e3 rotated into the yaw frame: Rz(-psi) f, entries (3)."""
    c, s = xp.cos(psi), xp.sin(psi)
    return [c * f[0] + s * f[1], -s * f[0] + c * f[1], f[2]]


def specific_thrust(a, xp=np):
    """f = a + g e3 (m/s^2): the thrust acceleration vector, world frame."""
    return [a[0], a[1], a[2] + G_MPS2]


def euler_from_flat(a, psi, xp=np):
    """Roll and pitch (rad, Z-Y-X) that point body z along a + g e3 with the given yaw.

    With R = Rz(psi) Ry(beta) Rx(alpha), Rz(-psi) z_b = (c_a s_b, -s_a, c_a c_b).
    """
    f = specific_thrust(a, xp)
    s = yaw_frame(f, psi, xp)
    norm = _xp_sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2], xp)
    roll = xp.arcsin(-s[1] / norm) if xp is np else xp.asin(-s[1] / norm)
    pitch = xp.arctan2(s[0], s[2]) if xp is np else xp.atan2(s[0], s[2])
    return roll, pitch


def body_rates_from_euler_rates(roll, pitch, droll, dpitch, dyaw, xp=np):
    """Eq. (2): Omega = W(roll, pitch) d(theta)/dt."""
    sa, ca, sb, cb = xp.sin(roll), xp.cos(roll), xp.sin(pitch), xp.cos(pitch)
    return [droll - sb * dyaw, ca * dpitch + cb * sa * dyaw, -sa * dpitch + ca * cb * dyaw]


def euler_rates_numeric(a, j, psi, dpsi, eps=1e-6):
    """Roll and pitch rates (rad/s) by central differences of :func:`euler_from_flat` along (j, dpsi).

    Used only in the numerical check and export; the NLP differentiates symbolically.
    """
    a = np.asarray(a, float)
    j = np.asarray(j, float)
    rp = euler_from_flat(a + eps * j, psi + eps * dpsi)
    rm = euler_from_flat(a - eps * j, psi - eps * dpsi)
    return (rp[0] - rm[0]) / (2 * eps), (rp[1] - rm[1]) / (2 * eps)


def torque_from_rates(inertia, omega, domega, xp=np):
    """Eq. (8), second line: tau = I dOmega + Omega x I Omega (diagonal I, body frame)."""
    Ix, Iy, Iz = inertia
    w0, w1, w2 = omega
    return [Ix * domega[0] + (Iz - Iy) * w1 * w2,
            Iy * domega[1] + (Ix - Iz) * w2 * w0,
            Iz * domega[2] + (Iy - Ix) * w0 * w1]


def thrust_from_flat(mass_kg, a, xp=np):
    """T = m |a + g e3| (N): the thrust of eq. (19) when body z is along a + g e3."""
    f = specific_thrust(a, xp)
    return mass_kg * _xp_sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2], xp)
