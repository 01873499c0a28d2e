"""LQR feedback of eq. (21) on the translational part of eq. (20), from python-control.

The gain K maps the tracking error e = x* - x of (p, v) to (roll, pitch, dT); since
d(v)/dt = G u about hover (G = the lower block of B), the same law as an acceleration is
``a_fb = G K e``, which :mod:`controller.tracking` turns back into attitude and thrust through the
nonlinear thrust-vector map (exact at hover, consistent at large tilt).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from controller.model import G_MPS2, translational_model


def lqr_gain(A, B, Q, R) -> np.ndarray:
    """K of the infinite-horizon continuous LQR (u = -K x), from control.lqr."""
    K, _, _ = control.lqr(np.asarray(A, float), np.asarray(B, float), np.asarray(Q, float), np.asarray(R, float))
    return np.asarray(K, float)


@dataclass(frozen=True)
class LqrWeights:
    """Diagonal weights of the cost: position (1/m^2), velocity (s^2/m^2), tilt (1/rad^2) and
    thrust as the vertical acceleration it makes (s^4/m^2; the LQR's R on dT is this / m^2, so
    the vertical loop does not change with the mass). The defaults give about 11 1/s^2 and
    6 1/s horizontally, 16 1/s^2 and 7.5 1/s vertically: position loops near 3.5-4 rad/s,
    below the autopilot's attitude loop."""

    position: tuple[float, float, float] = (20.0, 20.0, 30.0)
    velocity: tuple[float, float, float] = (2.0, 2.0, 3.0)
    tilt: float = 15.0
    thrust_accel: float = 0.12


@dataclass(frozen=True)
class TranslationalLqr:
    K: np.ndarray        # (3, 6): (roll, pitch, dT) = K (e_p, e_v)
    G: np.ndarray        # (3, 3): acceleration = G (roll, pitch, dT) about hover
    A: np.ndarray        # (6, 6) open loop
    B: np.ndarray        # (6, 3)

    @property
    def K_acc(self) -> np.ndarray:
        """(3, 6): acceleration feedback per unit tracking error (1/s^2, 1/s). Computed once (G and
        K do not change; the loop asks twice a tick): a read-only array, the same numbers."""
        k = self.__dict__.get("_K_acc")
        if k is None:
            k = self.G @ self.K
            k.setflags(write=False)
            object.__setattr__(self, "_K_acc", k)
        return k

    @property
    def A_cl(self) -> np.ndarray:
        """Closed-loop error dynamics A - B K (Hurwitz): the MRAC's reference model."""
        return self.A - self.B @ self.K


def design_translational_lqr(mass_kg: float, weights: LqrWeights = LqrWeights(),
                             g_mps2: float = G_MPS2) -> TranslationalLqr:
    A, B = translational_model(mass_kg, g_mps2)
    Q = np.diag(list(weights.position) + list(weights.velocity))
    R = np.diag([weights.tilt, weights.tilt, weights.thrust_accel / mass_kg ** 2])
    K = lqr_gain(A, B, Q, R)
    return TranslationalLqr(K, B[3:6, :].copy(), A, B)
