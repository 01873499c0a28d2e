"""Vehicle-model maps shared by the NLP, the initial guess and the software vehicle.

Roll and pitch of a thrust direction (the two zero rows of eq. 8), the torques of eq. (8) from body
rates and their derivative, and the quad-X rotor allocation. Functions with ``xp`` work on numpy
or casadi values alike.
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


def torque_from_rates(inertia, omega, domega, xp=np):
    """Eq. (8), second line: tau = I dOmega + Omega x I Omega (diagonal I, body frame)."""
    Ix, Iy, Iz = inertia
    w0, w1, w2 = omega
    return [Ix * domega[0] + (Iz - Iy) * w1 * w2,
            Iy * domega[1] + (Ix - Iz) * w2 * w0,
            Iz * domega[2] + (Iy - Ix) * w0 * w1]
