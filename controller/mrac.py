"""Model reference adaptive control of eqs. (22)-(23), with projection onto bounded gains.

Set in the acceleration form of the translational loop (see :mod:`controller.lqr`): the plant
error e = x* - x of (p, v), the reference model the LQR closed loop ``A_m = A - B K`` (Hurwitz),
the matched input direction ``B_a = [0; I]`` (accelerations). The adaptive part of the command is

    a_ad = Theta^T eta,   eta = (u*, v, 1)

where u* = a* + g e3 is the reference input of eq. (22) per unit mass (thrust vector over mass),
v the measured velocity (the K_x x term, drag) and 1 a bias (steady wind, thrust offset).
The error the law adapts on is e = x_m - x, x_m the state of the reference model (the nominal
vehicle under the same LQR law, driven by x*, started at the measured state): for a feasible plan
x_m = x*, as in the paper, but a reference that jumps (a hold point, a replan) does not read as a
model error. With ``reference_model=False`` it is the paper's e = x* - x. Theta is structured: the
u* and v blocks are diagonal (K_r and K_x of eq. 22 restricted to
what a mass/thrust error and a drag can do: each scales its own axis), the bias row is full.
A full Theta was tried first: in hover u*_z = g and the bias are collinear, so the x/y columns
drifted to their bounds and the hover oscillated. The
law of eq. (23), Theta' = Gamma eta e^T P B_a, with P from ``control.lyap``
(A_m^T P + P A_m = -Q), is integrated at the controller's rate and then projected onto a box
|Theta_ij| <= bound_ij (the Euclidean projection onto a box is the clip): the gains stay bounded
whatever the excitation, without the steady bias that sigma-modification would add.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np

from controller.lqr import TranslationalLqr

N_REGRESSOR = 7   # u* (3), v (3), 1


@dataclass(frozen=True)
class MracParams:
    """Adaptation rates (Gamma, per regressor group) and bounds of the adaptive gains.

    The rates are deliberately low: faster adaptation helps a heavy vehicle in wind, but on nominal
    aggressive flights the gains then adapt to the inner loop's lag, which is no model error, and
    push the touchdown attitude far off.
    """

    gamma_ref: float = 0.05       # for the u* rows (gain per (m/s^2)^2 s, Q as below)
    gamma_vel: float = 0.3        # for the v rows
    gamma_bias: float = 4.0       # for the bias row
    bound_ref: float = 0.5        # |Theta| on u*: +-50 % thrust effectiveness
    bound_vel: float = 1.0        # 1/s: a drag of up to 1 N s/m per kg
    bound_bias: float = 4.0       # m/s^2: a steady push of 0.4 g
    q_position: float = 50.0      # Q = diag(q_position I, q_velocity I) of the Lyapunov equation,
    q_velocity: float = 50.0      # scaled so that P B_a is of order 1 for errors in m and m/s
    max_accel_mps2: float = 6.0   # |a_ad| is clipped to this
    normalize_mps2: float = 0.0   # > 0: divide the rate by 1 + |a* |^2 / this^2 (slower while manoeuvring)
    shared_effectiveness: bool = False  # one gain for the three u* entries (K_r = theta I: a mass/thrust error)
    vertical_bias: bool = True    # adapt a vertical bias (collinear with u*_z = g in hover)
    reference_model: bool = True  # adapt on x_m - x (x_m: the nominal LQR loop driven by x*), not x* - x


@dataclass(frozen=True)
class MracDesign:
    params: MracParams
    P: np.ndarray          # (6, 6) solution of A_m^T P + P A_m = -Q
    PB: np.ndarray         # (6, 3) P @ B_a
    gamma: np.ndarray      # (7,) per regressor row
    bound: np.ndarray      # (7, 3)
    mask: np.ndarray       # (7, 3) 1 where Theta may adapt


@dataclass(frozen=True)
class MracState:
    theta: np.ndarray = field(default_factory=lambda: np.zeros((N_REGRESSOR, 3)))  # (7, 3)
    x_m: np.ndarray | None = None   # (6,) reference-model state (p, v); None until adaptation starts
    a_m: np.ndarray | None = None   # (3,) the model's acceleration over its last step (m/s^2)
    ahead_s: float = 0.0            # how far that step carried x_m past the tick that made it (s)
    error: np.ndarray | None = None  # (6,) x_m - x (p, v) that step adapted on (for logs)


def design_mrac(lqr: TranslationalLqr, params: MracParams = MracParams()) -> MracDesign:
    A_m = lqr.A_cl
    Q = np.diag([params.q_position] * 3 + [params.q_velocity] * 3)
    # control.lyap(A, Q) solves A X + X A^T + Q = 0; pass A_m^T for A_m^T P + P A_m + Q = 0
    P = np.asarray(control.lyap(A_m.T, Q), float)
    B_a = np.vstack([np.zeros((3, 3)), np.eye(3)])
    gamma = np.array([params.gamma_ref] * 3 + [params.gamma_vel] * 3 + [params.gamma_bias])
    bound = np.vstack([np.full((3, 3), params.bound_ref), np.full((3, 3), params.bound_vel),
                       np.full((1, 3), params.bound_bias)])
    mask = np.vstack([np.eye(3), np.eye(3), np.ones((1, 3))])
    if not params.vertical_bias:
        mask[6, 2] = 0.0
    return MracDesign(params, P, P @ B_a, gamma, bound * mask, mask)


def regressor(u_ref_mps2: np.ndarray, v_mps: np.ndarray) -> np.ndarray:
    return np.concatenate([u_ref_mps2, v_mps, [1.0]])


def mrac_output(design: MracDesign, state: MracState, eta: np.ndarray) -> np.ndarray:
    """Adaptive acceleration a_ad = Theta^T eta (m/s^2), clipped in norm."""
    a = state.theta.T @ eta
    n = float(np.linalg.norm(a))
    lim = design.params.max_accel_mps2
    return a * (lim / n) if n > lim else a


def mrac_update(design: MracDesign, state: MracState, e: np.ndarray, eta: np.ndarray, dt_s: float) -> MracState:
    """One Euler step of eq. (23) followed by the projection onto the gain box."""
    theta_dot = design.mask * ((design.gamma[:, None] * eta[:, None]) @ (e @ design.PB)[None, :])
    nz = design.params.normalize_mps2
    if nz > 0.0:
        a_ref = eta[:3] - np.array([0.0, 0.0, 9.81])   # u* - g e3: the reference acceleration
        theta_dot = theta_dot / (1.0 + float(a_ref @ a_ref) / (nz * nz))
    if design.params.shared_effectiveness:
        # the gradient of a shared scalar is the sum over the axes; the three entries stay equal
        theta_dot[0, 0] = theta_dot[1, 1] = theta_dot[2, 2] = theta_dot[0, 0] + theta_dot[1, 1] + theta_dot[2, 2]
    theta = np.clip(state.theta + dt_s * theta_dot, -design.bound, design.bound)
    # the constructor, not dataclasses.replace (the same state; replace's field walk cost more than the step)
    return MracState(theta, state.x_m, state.a_m, state.ahead_s, state.error)
