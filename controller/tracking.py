"""The tracking law: flatness feed-forward + LQR (eq. 21) + MRAC (eqs. 22-23) -> attitude setpoint.

One pure function, :func:`step`, called at the loop's rate (100 Hz) with the reference x*(t), u*(t)
and the measured state; it returns the new controller state and what SET_ATTITUDE_TARGET carries:
attitude (world ENU <- body FLU), body-rate feed-forward (FLU) and normalised thrust. World frame
ENU, z up. No clocks, sockets or files here.

    a_cmd = a* + G K (x* - x) + Theta^T eta          (acceleration, world)
    F     = m_nominal (a_cmd + g e3)                  (thrust vector, tilt-limited)
    thrust = |F|, body z = F / |F|, yaw = yaw*       (attitude by Z-Y-X with the reference yaw)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from controller.lqr import LqrWeights, TranslationalLqr, design_translational_lqr
from controller.model import G_MPS2, ThrustModel
from controller.mrac import MracDesign, MracParams, MracState, design_mrac, mrac_output, mrac_update, regressor
from frames import euler_to_matrix, matrix_to_quat, quat_multiply, quat_to_matrix, rotvec_to_quat


@dataclass(frozen=True)
class Reference:
    """x*(t), u*(t) at one time: world ENU, body rates FLU."""

    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    yaw_rad: float = 0.0
    body_rate_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    euler_rad: np.ndarray | None = None   # the plan's attitude: its body frame is the one body_rate_radps is in

    @staticmethod
    def from_trajectory(traj, t_s: float, lookahead_s: float = 0.0) -> "Reference":
        """The planner's trajectory (planner.trajectory.Trajectory) at t_s, clamped to its span.

        ``lookahead_s`` takes the feed-forward part (acceleration, so the thrust direction, yaw and
        body rates) that much ahead of the position and velocity: it leads the autopilot's
        attitude loop and the rotors, which lag the command by tens of milliseconds.
        """
        s = traj.sample(t_s)
        if lookahead_s > 0.0:
            a = traj.sample(t_s + lookahead_s)
            return Reference(s["position_m"], s["velocity_mps"], a["acceleration_mps2"], float(a["euler_rad"][2]),
                             a["body_rate_radps"])
        return Reference(s["position_m"], s["velocity_mps"], s["acceleration_mps2"], float(s["euler_rad"][2]),
                         s["body_rate_radps"])

    @staticmethod
    def hold(position_m, yaw_rad: float = 0.0) -> "Reference":
        return Reference(np.asarray(position_m, float), np.zeros(3), np.zeros(3), yaw_rad, np.zeros(3))


class TrajectorySampler:
    """Fast x*(t), u*(t) lookups on a planned trajectory: the table is built once, each lookup is a
    binary search and one linear interpolation (Trajectory.sample rebuilds its table per call)."""

    def __init__(self, traj):
        self.t = np.asarray(traj.t_s, float)
        self.table = np.column_stack([traj.position_m, traj.velocity_mps, traj.acceleration_mps2,
                                      traj.euler_rad, traj.body_rate_radps])
        self.t_f_s = float(self.t[-1])

    def row(self, t_s: float) -> np.ndarray:
        t = min(max(float(t_s), float(self.t[0])), self.t_f_s)
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        i = min(max(i, 0), len(self.t) - 2)
        h = self.t[i + 1] - self.t[i]
        w = 0.0 if h <= 0.0 else (t - self.t[i]) / h
        return self.table[i] + w * (self.table[i + 1] - self.table[i])

    def reference(self, t_s: float, lookahead_s: float = 0.0, rate_lead_s: float = 0.0) -> "Reference":
        """x*(t_s); the feed-forward (acceleration, yaw, attitude) from ``lookahead_s`` later and
        the body rates from ``rate_lead_s`` later (s): the rates the vehicle reaches that much
        after they are asked (its rate loop and rotors, ~50 ms for PX4's defaults). Without the
        lead the vehicle lags the plan's last swing into the deck's attitude and touches off it."""
        r = self.row(t_s)
        a = self.row(t_s + lookahead_s) if lookahead_s > 0.0 else r
        w = self.row(t_s + rate_lead_s) if rate_lead_s > 0.0 else a
        return Reference(r[0:3], r[3:6], a[6:9], float(a[11]), w[12:15], a[9:12])


@dataclass(frozen=True)
class VehicleMeasurement:
    """Measured state (mocap / estimator), world ENU, attitude world <- body FLU."""

    position_m: np.ndarray
    velocity_mps: np.ndarray
    q_world_body: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    body_rate_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))


HOVER_THRUST_TAU_S = 1.0   # the hover's thrust acceleration is averaged over about this long


def hover_thrust_accel(avg_mps2, thrust_accel_mps2: float, q_world_body, dt_s: float,
                       tau_s: float = HOVER_THRUST_TAU_S) -> np.ndarray:
    """The thrust acceleration of a steady hover, thrust / nominal mass along body z (world, (3,)),
    averaged (first order, ``tau_s``) over the hover's ticks; ``avg_mps2`` None: the first tick.
    It is g e3 when the vehicle's mass and thrust are the model's and nothing pushes it
    (:func:`hover_trim`)."""
    u = float(thrust_accel_mps2) * quat_to_matrix(q_world_body)[:, 2]
    if avg_mps2 is None:
        return u
    w = min(1.0, max(0.0, dt_s) / tau_s)
    return np.asarray(avg_mps2, float) + w * (u - np.asarray(avg_mps2, float))


@dataclass(frozen=True)
class HoverTrim:
    """What a steady hover shows of the model's error: the acceleration a newton of commanded
    thrust gives over what the model says (a vehicle heavier than its model: below 1), and the
    steady push that held the thrust off vertical (world, m/s^2; a steady wind)."""

    effectiveness: float = 1.0
    push_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))


def hover_trim(avg_thrust_accel_mps2, g_mps2: float = G_MPS2) -> HoverTrim:
    """The trim of a hover whose average thrust acceleration was ``avg_thrust_accel_mps2`` (world,
    :func:`hover_thrust_accel`): there the vehicle did not accelerate, so effectiveness x that
    average - g e3 + push = 0 with the push horizontal. None, or no upward thrust: the model's."""
    if avg_thrust_accel_mps2 is None:
        return HoverTrim()
    u = np.asarray(avg_thrust_accel_mps2, float)
    if not u[2] > 0.1 * g_mps2:
        return HoverTrim()
    eff = g_mps2 / float(u[2])
    push = np.array([0.0, 0.0, g_mps2]) - eff * u
    push[2] = 0.0
    return HoverTrim(eff, push)


def predict_measurement(meas: VehicleMeasurement, thrust_accel_mps2: float, dt_s: float,
                        g_mps2: float = G_MPS2, trim: HoverTrim | None = None) -> VehicleMeasurement:
    """The measurement carried ``dt_s`` (s) forward, to when the setpoint computed from it acts:
    the attitude turned by its body rates, velocity and position by the acceleration of
    ``thrust_accel_mps2`` (thrust / nominal mass, the last command) along body z plus gravity,
    with the hover's ``trim`` (drag left out). Mocap, the link and the autopilot add tens of
    milliseconds between the pose and its setpoint taking effect; fed back uncorrected, that delay
    costs an aggressive plan several times its tracking error (sim/vehicle_closed_loop).

    ``trim`` (:func:`hover_trim`: the thrust's effectiveness and a steady push): without it, a
    vehicle 17 % heavier than its model reads as climbing at 1.6 cm/s in a steady hover and the
    loop holds it 3 cm low, and one in a 3 m/s wind is held 1.6 cm downwind."""
    if dt_s <= 0.0:
        return meas
    q = quat_multiply(np.asarray(meas.q_world_body, float),
                      rotvec_to_quat(np.asarray(meas.body_rate_radps, float) * dt_s))
    # the thrust axis over the interval: the mean of the two ends
    z0 = quat_to_matrix(meas.q_world_body)[:, 2]
    z1 = quat_to_matrix(q)[:, 2]
    a = thrust_accel_mps2 * 0.5 * (z0 + z1) - np.array([0.0, 0.0, g_mps2])
    if trim is not None:
        a = a + (trim.effectiveness - 1.0) * thrust_accel_mps2 * 0.5 * (z0 + z1) + trim.push_mps2
    v = np.asarray(meas.velocity_mps, float)
    return replace(meas, position_m=np.asarray(meas.position_m, float) + v * dt_s + 0.5 * a * dt_s * dt_s,
                   velocity_mps=v + a * dt_s, q_world_body=q / np.linalg.norm(q))


@dataclass(frozen=True)
class AttitudeSetpoint:
    """What goes into SET_ATTITUDE_TARGET (after the frames module turns it into NED/FRD)."""

    q_world_body: np.ndarray      # (4,) w, x, y, z
    body_rate_radps: np.ndarray   # (3,) FLU feed-forward
    thrust_normalized: float      # 0..1 on the nominal thrust curve
    thrust_n: float               # the same as a force on the nominal vehicle
    accel_cmd_mps2: np.ndarray    # the commanded acceleration, world (for logs)
    accel_adaptive_mps2: np.ndarray  # the MRAC's share of it
    body_rate_cmd_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # ^ for an autopilot in rate mode (attitude ignored): feed-forward + the attitude loop closed
    #   here on the measured attitude (PX4 drops roll/pitch feed-forward when an attitude is given)

    def to_ned_frd(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(q_ned_frd, body_rate_frd_radps, thrust 0..1): the fields of SET_ATTITUDE_TARGET."""
        from frames import flu_to_frd, q_enu_flu_to_q_ned_frd
        return q_enu_flu_to_q_ned_frd(self.q_world_body), flu_to_frd(self.body_rate_radps), float(self.thrust_normalized)


@dataclass(frozen=True)
class ControllerConfig:
    mass_kg: float                 # nominal (the planner's)
    thrust_min_n: float
    thrust_max_n: float
    tilt_max_rad: float
    thrust_model: ThrustModel
    lqr: TranslationalLqr
    mrac: MracDesign | None        # None: LQR alone
    g_mps2: float = G_MPS2
    att_p: tuple[float, float, float] = (10.0, 10.0, 2.8)  # 1/s, for body_rate_cmd_radps (rate mode)
    model_step_s: float = 0.01     # the MRAC reference model's step (the loop's period); the longest adaptation step
    model_restart_s: float = 0.25  # a tick this long after the last restarts the reference model at the measurement


@dataclass(frozen=True)
class ControllerState:
    config: ControllerConfig
    mrac: MracState = field(default_factory=MracState)
    rms_accum_m2: float = 0.0       # sum of |e_p|^2 over ticks, for a running RMS
    ticks: int = 0

    @property
    def rms_position_error_m(self) -> float:
        return math.sqrt(self.rms_accum_m2 / self.ticks) if self.ticks else 0.0


def make_controller(vehicle, *, use_mrac: bool = True, weights: LqrWeights = LqrWeights(),
                    mrac_params: MracParams = MracParams(), thrust_model: ThrustModel | None = None,
                    tilt_max_rad: float | None = None) -> ControllerState:
    """Initial controller for the nominal vehicle of a scenario (planner.scenario.Vehicle).

    ``tilt_max_rad`` defaults to the smaller of the scenario's roll/pitch limits and 85 deg.
    """
    lqr = design_translational_lqr(vehicle.mass_kg, weights)
    tilt = tilt_max_rad if tilt_max_rad is not None else min(vehicle.euler_limit_rad[0], vehicle.euler_limit_rad[1],
                                                             math.radians(85.0))
    cfg = ControllerConfig(vehicle.mass_kg, vehicle.thrust_min_n, vehicle.thrust_max_n, tilt,
                           thrust_model or ThrustModel(vehicle.thrust_max_n), lqr,
                           design_mrac(lqr, mrac_params) if use_mrac else None)
    return ControllerState(cfg)


def attitude_error_rates(q_world_body, q_sp, att_p) -> np.ndarray:
    """Body rates (FLU) that turn q towards q_sp: 2 sign(qe_w) qe_xyz * att_p, qe = q^-1 q_sp."""
    w, x, y, z = np.asarray(q_world_body, float)
    qe = quat_multiply(np.array([w, -x, -y, -z]), np.asarray(q_sp, float))
    return (2.0 if qe[0] >= 0.0 else -2.0) * qe[1:] * np.asarray(att_p, float)


def attitude_from_thrust_direction(b3: np.ndarray, yaw_rad: float) -> np.ndarray:
    """R (world <- body) with body z along b3 and Z-Y-X yaw exactly yaw_rad (b3_z > 0)."""
    # the cross products in plain floats, each component as np.cross forms it (a1 b2 - a2 b1, ...):
    # the same bits at a tenth of np.cross's cost on 3-vectors (the loop runs this at 100 Hz)
    yx, yy, yz = -math.sin(yaw_rad), math.cos(yaw_rad), 0.0
    zx, zy, zz = (float(v) for v in b3)
    b1 = np.array([yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx])
    b1 /= np.linalg.norm(b1)
    xx, xy, xz = b1.tolist()
    return np.array([[xx, zy * xz - zz * xy, zx], [xy, zz * xx - zx * xz, zy], [xz, zx * xy - zy * xx, zz]])


def _limit_tilt(F: np.ndarray, tilt_max_rad: float) -> np.ndarray:
    Fz = max(F[2], 1e-6)
    h = F[:2]
    hn = float(np.linalg.norm(h))
    hmax = Fz * math.tan(tilt_max_rad)
    if hn > hmax:
        h = h * (hmax / hn)
    return np.array([h[0], h[1], Fz])


def _adapt(cfg: ControllerConfig, mrac: MracState, ref: Reference, meas: VehicleMeasurement, e: np.ndarray,
           a_ref: np.ndarray, u_ref: np.ndarray, eta: np.ndarray, dt_s: float, tilt_feedback: float = 1.0) -> MracState:
    """Eq. (23) on the model-following error, then one step of the reference model.

    Each step carries the model one ``model_step_s`` ahead, as the vehicle flies the command of
    this tick until the next. When the next tick comes later (a stall of the loop: ``dt_s`` is the
    real time since the last one) the model first flies the rest of the interval on its last
    acceleration, as the vehicle held its last setpoint, so that both are compared at the same
    instant. Left one period behind per stall, the model's lag would read as a model error and the
    gains push the vehicle off the plan. Beyond ``model_restart_s`` it restarts at the measured state.
    The model's feedback is cut across the thrust axis as the vehicle's is (``tilt_feedback``):
    otherwise the cut would read as a model error."""
    h = cfg.model_step_s
    if not cfg.mrac.params.reference_model:
        return mrac_update(cfg.mrac, mrac, e, eta, min(dt_s, h))
    x = np.concatenate([meas.position_m, meas.velocity_mps])
    x_m = mrac.x_m
    if x_m is None or dt_s > cfg.model_restart_s:
        x_m = x                                 # (re)started where the vehicle is
    elif mrac.a_m is not None and dt_s != mrac.ahead_s:
        rest = dt_s - mrac.ahead_s              # < 0 for an early tick: the same motion, back
        x_m = np.concatenate([x_m[:3] + x_m[3:] * rest + 0.5 * mrac.a_m * rest * rest, x_m[3:] + mrac.a_m * rest])
    # MracState(..) rather than dataclasses.replace: the same states, at a fraction of the cost
    mrac = mrac_update(cfg.mrac, MracState(mrac.theta, x_m, mrac.a_m, mrac.ahead_s, x_m - x), x_m - x, eta,
                       min(dt_s, h))
    x_star = np.concatenate([ref.position_m, ref.velocity_mps])
    a_m = a_ref + feedback_across_thrust(cfg.lqr.K_acc @ (x_star - x_m), u_ref, tilt_feedback)
    v_m = x_m[3:] + a_m * h                    # semi-implicit Euler: stable at 100 Hz for these gains
    return MracState(mrac.theta, np.concatenate([x_m[:3] + v_m * h, v_m]), a_m, h, mrac.error)


def feedback_across_thrust(a_fb_mps2: np.ndarray, u_ref_mps2: np.ndarray, scale: float) -> np.ndarray:
    """A feedback acceleration (world, m/s^2) with its part across the reference thrust axis
    ``u_ref_mps2`` (the plan's acceleration plus gravity) scaled by ``scale``: that part is what
    tilts the thrust off the plan's attitude; the part along the axis is thrust alone."""
    if scale == 1.0:
        return a_fb_mps2
    u = np.asarray(u_ref_mps2, float)
    nu = float(np.linalg.norm(u))
    if nu < 1e-6:
        return a_fb_mps2
    u = u / nu
    along = float(a_fb_mps2 @ u) * u
    return along + scale * (a_fb_mps2 - along)


def touchdown_tilt_feedback(t_to_go_s: float, window_s: float) -> float:
    """The share of the feedback across the thrust axis (``step``'s ``tilt_feedback``) around the
    plan's t_f: 1 beyond ``window_s`` either side, none at t_f, a smoothstep between (s).

    At t_f the plan's attitude is the deck's. Near t_f the feedback corrects millimetres and
    centimetres per second, which it cannot undo in the time left (0.35 m/s^2 over 0.1 s is
    under 2 mm), but every m/s^2 of it across the thrust axis tilts the vehicle 5.8 deg off the
    plan's attitude, so it is faded out towards t_f. After t_f the feedback comes back, as the
    descent that follows has to hold the deck's centre. ``window_s`` <= 0: always 1."""
    if window_s <= 0.0:
        return 1.0
    x = min(1.0, abs(float(t_to_go_s)) / window_s)
    return x * x * (3.0 - 2.0 * x)


def step(state: ControllerState, ref: Reference, meas: VehicleMeasurement, dt_s: float,
         adapt: bool = True, tilt_feedback: float = 1.0) -> tuple[ControllerState, AttitudeSetpoint]:
    """One tick of the tracking controller; ``dt_s`` (s) is the time since the previous tick (the
    loop's period, longer after a stall). ``adapt=False`` freezes the MRAC gains (on the ground).
    ``tilt_feedback`` (0..1): the share of the feedback (LQR and MRAC) across the reference's
    thrust axis (feedback_across_thrust; touchdown_tilt_feedback at touchdown)."""
    cfg = state.config
    e = np.concatenate([np.asarray(ref.position_m) - meas.position_m, np.asarray(ref.velocity_mps) - meas.velocity_mps])
    a_ref = np.asarray(ref.acceleration_mps2, float)
    u_ref = a_ref + np.array([0.0, 0.0, cfg.g_mps2])
    a_fb = cfg.lqr.K_acc @ e
    mrac = state.mrac
    a_ad = np.zeros(3)
    if cfg.mrac is not None:
        eta = regressor(u_ref, np.asarray(meas.velocity_mps, float))
        a_ad = mrac_output(cfg.mrac, mrac, eta)
        if adapt:
            mrac = _adapt(cfg, mrac, ref, meas, e, a_ref, u_ref, eta, dt_s, tilt_feedback)
        elif mrac.x_m is not None:
            mrac = replace(mrac, x_m=None, a_m=None, error=None)   # restart the reference model where the vehicle is
    a_cmd = a_ref + feedback_across_thrust(a_fb + a_ad, u_ref, tilt_feedback)
    F = _limit_tilt(cfg.mass_kg * (a_cmd + np.array([0.0, 0.0, cfg.g_mps2])), cfg.tilt_max_rad)
    thrust = float(min(max(float(np.linalg.norm(F)), cfg.thrust_min_n), cfg.thrust_max_n))   # np.clip's answer
    R = attitude_from_thrust_direction(F / np.linalg.norm(F), ref.yaw_rad)
    q_sp = matrix_to_quat(R)
    ff = np.asarray(ref.body_rate_radps, float).copy()
    if ref.euler_rad is not None:
        # the plan's rates are about the plan's body axes; the autopilot applies them about the
        # vehicle's: pass the same angular velocity (world) in the measured body frame
        ff = quat_to_matrix(meas.q_world_body).T @ (euler_to_matrix(ref.euler_rad) @ ff)
    sp = AttitudeSetpoint(q_sp, ff, cfg.thrust_model.normalized(thrust), thrust, a_cmd, a_ad,
                          ff + attitude_error_rates(meas.q_world_body, q_sp, cfg.att_p))
    new = ControllerState(cfg, mrac, state.rms_accum_m2 + float(e[:3] @ e[:3]), state.ticks + 1)
    return new, sp


def model_error_m(state: ControllerState) -> list[float] | None:
    """The MRAC's model-following error at its last step, reference model less vehicle position
    (m, world): what the gains adapted on; None while the model is not running."""
    e = state.mrac.error
    return None if e is None else [float(v) for v in e[:3]]


def press_into_deck(ref: Reference, deck_normal_world, t_to_go_s: float, depth_m: float = 0.03,
                    window_s: float = 0.4, speed_mps: float = 0.05,
                    align_rad: tuple[float, float] | None = None) -> Reference:
    """The reference moved into the deck over the last ``window_s`` before touchdown.

    The plan ends on the deck with zero relative velocity, a grazing contact that a lagging vehicle
    reaches late, while the deck keeps moving. Aiming ``depth_m`` below the deck surface (along
    its normal), with ``speed_mps`` of relative approach speed blended in, makes contact happen near
    t_f at a small, chosen approach speed. ``t_to_go_s`` <= 0 gives the full offset.

    ``align_rad`` = (full, none): the offset only as the plan's attitude meets the deck's, in full
    while its thrust axis is within ``full`` of the deck normal, none beyond ``none``, linear in
    between (needs ``ref.euler_rad``). A plan still swinging into the deck's attitude is a few
    millimetres above the deck in its last 0.2 s; pressed then, the vehicle touches early and
    tilted against the deck.
    """
    n = np.asarray(deck_normal_world, float)
    s = 1.0 if t_to_go_s <= 0.0 else max(0.0, 1.0 - t_to_go_s / window_s)
    s = s * s * (3.0 - 2.0 * s)   # smoothstep: no jump in the reference
    if align_rad is not None and ref.euler_rad is not None and s > 0.0:
        full, none = align_rad
        b3 = euler_to_matrix(ref.euler_rad)[:, 2]
        off = math.acos(min(1.0, max(-1.0, float(b3 @ n))))
        s *= min(1.0, max(0.0, (none - off) / (none - full)))
    return replace(ref, position_m=np.asarray(ref.position_m) - depth_m * s * n,
                   velocity_mps=np.asarray(ref.velocity_mps) - speed_mps * s * n)


def deck_following_reference(p_deck_m, v_deck_mps, a_deck_mps2, R_world_deck, body_rate_deck_radps,
                             yaw_rad: float, descend_mps: float = 0.1, below_m: float = 0.05,
                             g_mps2: float = G_MPS2) -> Reference:
    """After t_f (no touchdown yet): follow the deck point, press down along its normal at
    ``descend_mps`` towards ``below_m`` under the surface, with the thrust along the deck normal so
    the attitude matches the deck's. Deck state in world ENU (e.g. planner.platform.platform_state)."""
    n = np.asarray(R_world_deck, float)[:, 2]
    c = (g_mps2 + float(a_deck_mps2[2])) / max(n[2], 0.1)
    return Reference(np.asarray(p_deck_m, float) - below_m * n, np.asarray(v_deck_mps, float) - descend_mps * n,
                     c * n - np.array([0.0, 0.0, g_mps2]), yaw_rad, np.asarray(body_rate_deck_radps, float))


def descent_reference(p_deck_m, v_deck_mps, a_deck_mps2, R_world_deck, body_rate_deck_radps, yaw_rad: float,
                      height_m: float, descend_mps: float, g_mps2: float = G_MPS2,
                      match_attitude: bool = False) -> Reference:
    """The last centimetres: ``height_m`` above the deck centre along its normal (the caller
    lowers it at ``descend_mps``), moving with the deck centre and sinking at ``descend_mps``
    relative to it. Deck state in world ENU (e.g. planner.platform.platform_state or an estimate).

    The acceleration is the deck centre's: a reference with the thrust along a tilted deck's
    normal (its attitude) while holding the centre asks for g tan(tilt) sideways that the position
    and velocity refuse (g tan 0.6 rad is 6.7 m/s^2: the vehicle is pushed off the deck). So the
    attitude here is level-ish, not the deck's, unless
    ``match_attitude``: then the thrust is along the deck normal and the body rates are the deck's,
    for the moment just after a plan that ended a few millimetres above the deck (switching to
    level-ish there turned a vehicle 1 deg off the deck's attitude into one touching 12 deg off)."""
    n = np.asarray(R_world_deck, float)[:, 2]
    a = np.asarray(a_deck_mps2, float)
    rates = np.zeros(3)
    if match_attitude:
        a = (g_mps2 + float(a[2])) / max(float(n[2]), 0.1) * n - np.array([0.0, 0.0, g_mps2])
        rates = np.asarray(body_rate_deck_radps, float)
    return Reference(np.asarray(p_deck_m, float) + height_m * n, np.asarray(v_deck_mps, float) - descend_mps * n,
                     a, yaw_rad, rates)
