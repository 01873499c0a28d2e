"""Linearised models of the paper's eq. (20) about hover, and the nominal thrust curve.

State x = (p 3, v 3, theta 3, Omega 3) of eq. (1) (world ENU, Euler Z-Y-X, body rates FLU),
input u = (T, tau_x, tau_y, tau_z). Hover: theta = 0 (yaw ``yaw_rad``), Omega = 0, T = m g.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G_MPS2 = 9.81


def hover_linear_model(mass_kg: float, inertia_kgm2, yaw_rad: float = 0.0,
                       g_mps2: float = G_MPS2) -> tuple[np.ndarray, np.ndarray]:
    """A (12, 12), B (12, 4) of eq. (20): eq. (1)-(2) linearised about hover at yaw ``yaw_rad``.

    About hover the Euler rates equal the body rates, the translational acceleration is
    g (Rz(yaw) [pitch, -roll]) horizontally and dT/m vertically, and I dOmega/dt = tau.
    """
    A = np.zeros((12, 12))
    B = np.zeros((12, 4))
    A[0:3, 3:6] = np.eye(3)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    # d(R e3)/d(roll, pitch) at roll = pitch = 0: R e3 ~ (c*pitch + s*roll, s*pitch - c*roll, 1)
    A[3, 6], A[3, 7] = g_mps2 * s, g_mps2 * c
    A[4, 6], A[4, 7] = -g_mps2 * c, g_mps2 * s
    A[6:9, 9:12] = np.eye(3)
    B[5, 0] = 1.0 / mass_kg
    B[9:12, 1:4] = np.diag(1.0 / np.asarray(inertia_kgm2, float))
    return A, B


def translational_model(mass_kg: float, g_mps2: float = G_MPS2) -> tuple[np.ndarray, np.ndarray]:
    """A (6, 6), B (6, 3) of the position/velocity rows of eq. (20), inputs (roll, pitch, dT).

    This is eq. (20) with the attitude and rates taken as inputs: the attitude is what
    SET_ATTITUDE_TARGET commands and the torque channel is closed by the autopilot's attitude
    and rate loops, much faster than the translational dynamics.
    """
    A12, B12 = hover_linear_model(mass_kg, (1.0, 1.0, 1.0), 0.0, g_mps2)
    A = A12[0:6, 0:6]
    B = np.column_stack([A12[0:6, 6], A12[0:6, 7], B12[0:6, 0]])
    return A, B


@dataclass(frozen=True)
class ThrustModel:
    """Nominal collective thrust curve of the vehicle: T = T_max (k s^2 + (1 - k) s), s in 0..1.

    ``quadratic = 0`` is PX4 with THR_MDL_FAC matched to its motors (normalised thrust linear in
    thrust); set it to the motors' curvature when the autopilot does not linearise.
    """

    thrust_max_n: float
    quadratic: float = 0.0

    def normalized(self, thrust_n: float) -> float:
        rel = min(max(thrust_n / self.thrust_max_n, 0.0), 1.0)
        k = self.quadratic
        if k < 1e-9 or rel in (0.0, 1.0):  # linear, or saturated (exactly 0 or 1 on the wire)
            return rel
        b = (1.0 - k) / (2.0 * k)
        return float(min(max(-b + np.sqrt(b * b + rel / k), 0.0), 1.0))

    def thrust_n(self, normalized: float) -> float:
        s = min(max(normalized, 0.0), 1.0)
        return self.thrust_max_n * (self.quadratic * s * s + (1.0 - self.quadratic) * s)
