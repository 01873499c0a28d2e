"""PX4-like inner loops of the software vehicle: attitude (quaternion) and rate control, mixer.

Takes what PX4 takes from SET_ATTITUDE_TARGET: an attitude quaternion ``q_world_body`` (here in
world ENU / body FLU; the MAVLink endpoint converts from NED/FRD), a body-rate feed-forward (FLU,
rad/s) and a normalised thrust 0..1, and returns four rotor throttles 0..1.

The structure follows PX4's multicopter controllers:

* attitude: the reduced-attitude (thrust direction first, yaw weighted by ``yaw_weight``) quaternion
  error, ``rate_sp = 2 sign(qe_w) qe_xyz * att_p``, plus the body-rate feed-forward, limited to
  ``rate_max_radps``; the setpoint's tilt is limited to ``tilt_max_rad`` first.
* rate: PID on the body rates with the D term on the measured rate, an integrator clamped
  to ``rate_int_lim``; the output is an angular acceleration, turned into torque with the
  autopilot's idea of the inertia (tuning), so gains carry over between vehicles.
* thrust: the normalised thrust scales the autopilot's idea of the maximum collective thrust
  (PX4 with THR_MDL_FAC matched: normalised thrust is linear in thrust); the mixer allocates
  collective and torques to the rotors, gives roll/pitch priority over yaw and thrust when
  saturated (PX4 without airmode), then inverts the autopilot's model of the rotor thrust curve.

Pure functions over frozen dataclasses. PX4 proper ignores the roll/pitch body rates of
SET_ATTITUDE_TARGET when an attitude is given; ``use_rate_feedforward`` switches the
feed-forward off to fly like that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from frames import quat_multiply
from sim.vehicle import VehicleParams, allocation_matrix


@dataclass(frozen=True)
class AutopilotParams:
    """Tuning of the inner loops; the ``nominal_*`` fields are what the autopilot believes."""

    nominal_inertia_kgm2: tuple[float, float, float]
    nominal_rotor_thrust_max_n: float
    nominal_curve_quadratic: float = 0.7
    nominal_arm_length_m: float = 0.17
    nominal_yaw_moment_per_thrust_m: float = 0.016
    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)          # 1/s  (MC_ROLL_P, MC_PITCH_P, MC_YAW_P)
    yaw_weight: float = 0.4                                      # MC_YAW_WEIGHT
    rate_p: tuple[float, float, float] = (30.0, 30.0, 12.0)      # rad/s^2 per rad/s
    rate_i: tuple[float, float, float] = (20.0, 20.0, 10.0)      # rad/s^2 per rad
    rate_d: tuple[float, float, float] = (0.3, 0.3, 0.0)         # rad/s^2 per rad/s^2
    rate_int_lim: tuple[float, float, float] = (3.0, 3.0, 3.0)   # rad/s^2
    rate_max_radps: tuple[float, float, float] = (3.8, 3.8, 3.5)  # MC_*RATE_MAX (220 deg/s, 200 deg/s)
    tilt_max_rad: float = math.radians(45.0)                     # MPC_TILTMAX_AIR
    use_rate_feedforward: bool = True

    @property
    def nominal_thrust_max_n(self) -> float:
        return 4.0 * self.nominal_rotor_thrust_max_n


def autopilot_params_for(vehicle: VehicleParams, **kw) -> AutopilotParams:
    """An autopilot tuned for ``vehicle`` (as if its inertia and motors had been identified)."""
    base = dict(nominal_inertia_kgm2=vehicle.inertia_kgm2, nominal_rotor_thrust_max_n=vehicle.rotor.thrust_max_n,
                nominal_curve_quadratic=vehicle.rotor.curve_quadratic, nominal_arm_length_m=vehicle.arm_length_m,
                nominal_yaw_moment_per_thrust_m=vehicle.rotor.yaw_moment_per_thrust_m)
    base.update(kw)
    return AutopilotParams(**base)


# the software vehicle's inner-loop tilt limit (MPC_TILTMAX_AIR): the scenario's roll limit, within these
TILT_MAX_FLOOR_RAD = math.radians(45.0)
TILT_MAX_CEILING_RAD = math.radians(70.0)


def scenario_autopilot_params(vehicle: VehicleParams, euler_limit_rad) -> AutopilotParams:
    """The software vehicle's autopilot for a scenario's vehicle (``euler_limit_rad``: its
    [vehicle] roll, pitch, yaw limits, rad): tuned for ``vehicle``, its tilt limit the roll
    limit held within 45-70 deg. One rule for the dry run's vehicle, the MAVLink endpoint and
    the simulation benches."""
    tilt = min(TILT_MAX_CEILING_RAD, max(TILT_MAX_FLOOR_RAD, float(euler_limit_rad[0])))
    return autopilot_params_for(vehicle, tilt_max_rad=tilt)


@dataclass(frozen=True)
class AttitudeCommand:
    """The content of SET_ATTITUDE_TARGET, in world ENU / body FLU."""

    q_world_body: np.ndarray | None          # (4,) w, x, y, z; None: rate mode (attitude ignored)
    body_rate_radps: np.ndarray              # (3,) feed-forward, FLU
    thrust_normalized: float                 # 0..1


@dataclass(frozen=True)
class AutopilotState:
    rate_integral: np.ndarray = field(default_factory=lambda: np.zeros(3))   # rad/s^2
    last_omega_radps: np.ndarray | None = None


def _quat_conj(q):
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _qmul(a, b):
    """Hamilton product on 4-tuples of floats (the hot path: no numpy per call)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _body_z(q):
    w, x, y, z = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))


def _quat_between(a, b):
    """Shortest rotation taking unit vector a onto b, as a quaternion (4-tuple)."""
    cx, cy, cz = a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]
    d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    if d < -1.0 + 1e-9:  # opposite: any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return (0.0, float(axis[0]), float(axis[1]), float(axis[2]))
    n = math.sqrt((1.0 + d) ** 2 + cx * cx + cy * cy + cz * cz)
    return ((1.0 + d) / n, cx / n, cy / n, cz / n)


def limit_tilt(q_sp: np.ndarray, tilt_max_rad: float) -> np.ndarray:
    """The setpoint with its thrust axis tilted at most ``tilt_max_rad`` from vertical (yaw kept)."""
    z = _body_z(q_sp)
    tilt = math.acos(min(max(z[2], -1.0), 1.0))
    if tilt <= tilt_max_rad:
        return q_sp
    # rotate the setpoint back about the horizontal axis e3 x z by the excess
    axis = np.array([-z[1], z[0], 0.0])
    axis /= np.linalg.norm(axis)
    back = tilt - tilt_max_rad
    qb = np.array([math.cos(-back / 2), *(math.sin(-back / 2) * axis)])
    return quat_multiply(qb, q_sp)


def attitude_rate_setpoint(q: np.ndarray, q_sp: np.ndarray, rate_ff_radps: np.ndarray, P: AutopilotParams) -> np.ndarray:
    """PX4's quaternion attitude law: body-rate setpoint (FLU, rad/s)."""
    q = tuple(float(v) for v in q)
    q_sp = tuple(float(v) for v in q_sp)
    e_z, e_z_d = _body_z(q), _body_z(q_sp)
    q_red = _qmul(_quat_between(e_z, e_z_d), q)        # q rotated to point its z where the setpoint does
    q_mix = _qmul((q_red[0], -q_red[1], -q_red[2], -q_red[3]), q_sp)   # what is left: a rotation about z
    if q_mix[0] < 0.0:
        q_mix = tuple(-v for v in q_mix)
    w = min(max(q_mix[0], -1.0), 1.0)
    zc = min(max(q_mix[3], -1.0), 1.0)
    qd = _qmul(q_red, (math.cos(P.yaw_weight * math.acos(w)), 0.0, 0.0, math.sin(P.yaw_weight * math.asin(zc))))
    qe = _qmul((q[0], -q[1], -q[2], -q[3]), qd)
    sgn = 2.0 if qe[0] >= 0.0 else -2.0
    gain = np.array(P.att_p, float)
    if P.yaw_weight > 1e-4:  # as PX4: the yaw gain is rescaled so the weight only shapes the path
        gain[2] /= P.yaw_weight
    rate_sp = sgn * np.array(qe[1:]) * gain
    if P.use_rate_feedforward:
        rate_sp = rate_sp + rate_ff_radps
    else:  # PX4: only the yaw rate is fed forward, about the world z axis
        w_, x_, y_, z_ = q
        world_z_in_body = np.array([2 * (x_ * z_ - w_ * y_), 2 * (y_ * z_ + w_ * x_), 1 - 2 * (x_ * x_ + y_ * y_)])
        rate_sp = rate_sp + world_z_in_body * float(rate_ff_radps[2])
    lim = np.array(P.rate_max_radps)
    return np.minimum(np.maximum(rate_sp, -lim), lim)


_MIX_CACHE: dict = {}


def _mixer_inverse(arm_length_m: float, yaw_moment_per_thrust_m: float) -> np.ndarray:
    key = (arm_length_m, yaw_moment_per_thrust_m)
    if key not in _MIX_CACHE:
        _MIX_CACHE[key] = np.linalg.inv(allocation_matrix(arm_length_m, yaw_moment_per_thrust_m))
    return _MIX_CACHE[key]


def mix(thrust_n: float, torque_nm, P: AutopilotParams) -> np.ndarray:
    """Rotor thrusts (N, 4) for a collective and torques, roll/pitch first when saturated."""
    return np.array(_mix_list(thrust_n, torque_nm, P))


def _mix_list(thrust_n: float, torque_nm, P: AutopilotParams) -> list[float]:
    """:func:`mix` in plain floats: it runs at the physics rate and numpy's per-call cost on
    4-vectors was most of its time."""
    Minv = _mixer_inverse_lists(P.nominal_arm_length_m, P.nominal_yaw_moment_per_thrust_m)
    fmax = P.nominal_rotor_thrust_max_n
    tx, ty, tz = float(torque_nm[0]), float(torque_nm[1]), float(torque_nm[2])
    rp = [row[1] * tx + row[2] * ty for row in Minv]
    yaw = [row[3] * tz for row in Minv]
    # roll/pitch alone must fit in [0, fmax]: scale them down if their spread is too wide
    spread = max(rp) - min(rp)
    if spread > fmax:
        rp = [x * fmax / spread for x in rp]
    f = [row[0] * thrust_n + x for row, x in zip(Minv, rp)]
    # shift the collective to fit roll/pitch (thrust gives way, as PX4 without airmode)
    lo, hi = min(f), max(f)
    if hi > fmax:
        f = [x - (hi - fmax) for x in f]
    elif lo < 0.0:
        f = [x - lo for x in f]
    # yaw last: scale it to whatever room is left
    k = 1.0
    for fi, yi in zip(f, yaw):
        if yi > 1e-12:
            k = min(k, (fmax - fi) / yi)
        elif yi < -1e-12:
            k = min(k, fi / -yi)
    k = max(k, 0.0)
    return [min(max(fi + k * yi, 0.0), fmax) for fi, yi in zip(f, yaw)]


_MIX_LISTS: dict = {}


def _mixer_inverse_lists(arm_length_m: float, yaw_moment_per_thrust_m: float):
    key = (arm_length_m, yaw_moment_per_thrust_m)
    if key not in _MIX_LISTS:
        _MIX_LISTS[key] = _mixer_inverse(arm_length_m, yaw_moment_per_thrust_m).tolist()
    return _MIX_LISTS[key]


def throttle_of_thrust(f_n, P: AutopilotParams) -> np.ndarray:
    """Invert the autopilot's rotor model f/f_max = k u^2 + (1 - k) u (THR_MDL_FAC)."""
    return np.array(_throttles_list(np.asarray(f_n, float).tolist(), P))


def _throttles_list(f_n: list[float], P: AutopilotParams) -> list[float]:
    """:func:`throttle_of_thrust` of plain floats."""
    fm = P.nominal_rotor_thrust_max_n
    k = P.nominal_curve_quadratic
    out = []
    for f in f_n:
        rel = min(max(f / fm, 0.0), 1.0)
        if k < 1e-6:
            out.append(rel)
            continue
        b = (1.0 - k) / (2.0 * k)
        out.append(min(max(-b + math.sqrt(b * b + rel / k), 0.0), 1.0))
    return out


def autopilot_step(state: AutopilotState, cmd: AttitudeCommand, q_world_body: np.ndarray,
                   omega_body_radps: np.ndarray, dt_s: float, P: AutopilotParams) -> tuple[AutopilotState, np.ndarray]:
    """One tick of attitude + rate control: returns the new state and the rotor throttles (4,)."""
    if cmd.q_world_body is None:   # rate mode (SET_ATTITUDE_TARGET with the attitude ignored)
        rate_sp = rate_mode_setpoint_list(cmd, P)
    else:
        q_sp = limit_tilt(np.asarray(cmd.q_world_body, float), P.tilt_max_rad)
        rate_sp = attitude_rate_setpoint(q_world_body, q_sp, np.asarray(cmd.body_rate_radps, float), P).tolist()
    w = omega_body_radps.tolist() if isinstance(omega_body_radps, np.ndarray) else [float(x) for x in omega_body_radps]
    last = state.last_omega_radps
    if last is not None:
        last = last.tolist() if isinstance(last, np.ndarray) else [float(x) for x in last]
    integ = state.rate_integral
    integ = integ.tolist() if isinstance(integ, np.ndarray) else [float(x) for x in integ]
    integ, throttles = rate_loop_list(rate_sp, float(cmd.thrust_normalized), w, last, integ, dt_s, P)
    return AutopilotState(np.array(integ), np.array(w)), np.array(throttles)


def rate_mode_setpoint_list(cmd: AttitudeCommand, P: AutopilotParams) -> list[float]:
    """A rate-mode command's body rates, limited (:func:`autopilot_step`'s ``rate_sp`` in rate mode)."""
    return [min(max(float(r), -l), l) for r, l in zip(cmd.body_rate_radps, P.rate_max_radps)]


def rate_loop_list(rate_sp: list[float], thrust_normalized: float, w: list[float], last: list[float] | None,
                   integ: list[float], dt_s: float, P: AutopilotParams) -> tuple[list[float], list[float]]:
    """The rate loop, mixer and throttle curve of one :func:`autopilot_step` in plain floats: from the
    rate setpoint, the thrust, the body rates ``w`` now and ``last`` step (None: none yet) and the
    integrator, the new integrator and the four throttles."""
    thrust_norm = min(max(thrust_normalized, 0.0), 1.0)
    integ = list(integ)
    torque = [0.0, 0.0, 0.0]
    rate_i, rate_p, rate_d, inertia = P.rate_i, P.rate_p, P.rate_d, P.nominal_inertia_kgm2
    for i in range(3):
        err = rate_sp[i] - w[i]
        if thrust_norm > 0.05:  # PX4 freezes the integrator near zero thrust (on the ground)
            lim = P.rate_int_lim[i]
            integ[i] = min(max(integ[i] + rate_i[i] * err * dt_s, -lim), lim)
        w_dot = 0.0 if last is None else (w[i] - last[i]) / dt_s
        torque[i] = inertia[i] * (rate_p[i] * err + integ[i] - rate_d[i] * w_dot)
    f = _mix_list(thrust_norm * P.nominal_thrust_max_n, torque, P)
    return integ, _throttles_list(f, P)
