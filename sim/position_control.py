"""PX4's multicopter position controller, for the software vehicle's position and velocity modes.

The structure and the defaults are those of PX4's ``mc_pos_control`` (PositionControl.cpp) with
the parameters it reads:

* position: ``v_sp = MPC_XY_P / MPC_Z_P * (p_sp - p) + v_ff``; the horizontal part limited to
  ``MPC_XY_VEL_MAX`` (the position's pull kept first, the feed-forward cut), the vertical to
  ``MPC_Z_VEL_MAX_UP`` / ``MPC_Z_VEL_MAX_DN``;
* velocity: ``a_sp = P (v_sp - v) + integral - D dv/dt`` plus the acceleration feed-forward, gains
  ``MPC_XY_VEL_{P,I,D}_ACC`` and ``MPC_Z_VEL_{P,I,D}_ACC``; the vertical integral frozen while the
  thrust is saturated in the direction of the error (PX4's anti-windup);
* acceleration to thrust: the thrust axis along ``(-a_x, -a_y, g)`` (NED) tilted at most
  ``MPC_TILTMAX_AIR``; the collective ``(a_z * hover / g - hover) / cos(tilt)``, within
  ``MPC_THR_MIN`` .. ``MPC_THR_MAX``; the attitude from that axis and the yaw setpoint.

Frames: world ENU here (the MAVLink endpoint converts NED targets with :mod:`frames`). A NaN
component of a target is "not set", as in PX4's trajectory_setpoint. The hover thrust is the
vehicle's true one: PX4's hover-thrust estimator (MPC_USE_HTE, on by default) converged.
Pure functions over frozen dataclasses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

import frames


@dataclass(frozen=True)
class PositionControlParams:
    """PX4's MPC_* parameters, PX4's defaults."""

    xy_p: float = 0.95              # MPC_XY_P, 1/s
    z_p: float = 1.0                # MPC_Z_P, 1/s
    xy_vel_p: float = 1.8           # MPC_XY_VEL_P_ACC, m/s^2 per m/s
    xy_vel_i: float = 0.4           # MPC_XY_VEL_I_ACC
    xy_vel_d: float = 0.2           # MPC_XY_VEL_D_ACC
    z_vel_p: float = 4.0            # MPC_Z_VEL_P_ACC
    z_vel_i: float = 2.0            # MPC_Z_VEL_I_ACC
    z_vel_d: float = 0.0            # MPC_Z_VEL_D_ACC
    xy_vel_max_mps: float = 12.0    # MPC_XY_VEL_MAX
    z_vel_max_up_mps: float = 3.0   # MPC_Z_VEL_MAX_UP
    z_vel_max_dn_mps: float = 1.5   # MPC_Z_VEL_MAX_DN
    tilt_max_rad: float = math.radians(45.0)   # MPC_TILTMAX_AIR
    thr_min: float = 0.12           # MPC_THR_MIN
    thr_max: float = 1.0            # MPC_THR_MAX
    g_mps2: float = 9.80665


@dataclass(frozen=True)
class PositionTarget:
    """What a trajectory setpoint asks, world ENU; NaN components are not set."""

    p_world_m: tuple = (math.nan, math.nan, math.nan)
    v_world_mps: tuple = (math.nan, math.nan, math.nan)
    a_world_mps2: tuple = (math.nan, math.nan, math.nan)
    yaw_rad: float = math.nan       # ENU yaw; NaN: keep the yaw the vehicle has
    yaw_rate_radps: float = math.nan


@dataclass(frozen=True)
class PositionControlState:
    vel_int_mps2: tuple = (0.0, 0.0, 0.0)
    v_prev_world_mps: tuple | None = None
    yaw_hold_rad: float | None = None


@dataclass(frozen=True)
class PositionControlOutput:
    q_world_body: np.ndarray
    thrust_normalized: float
    yaw_rate_radps: float
    v_sp_world_mps: np.ndarray = field(repr=False)
    a_sp_world_mps2: np.ndarray = field(repr=False)


def _nan_to(x, default: float) -> np.ndarray:
    a = np.asarray(x, float)
    return np.where(np.isfinite(a), a, default)


def velocity_setpoint(target: PositionTarget, p_world_m, prm: PositionControlParams) -> np.ndarray:
    """PX4's _positionControl: the P pull to the position plus the velocity feed-forward, limited."""
    p_sp = np.asarray(target.p_world_m, float)
    gains = np.array([prm.xy_p, prm.xy_p, prm.z_p])
    v_pos = _nan_to(gains * (p_sp - np.asarray(p_world_m, float)), 0.0)
    v_ff = _nan_to(target.v_world_mps, 0.0)
    v_sp = v_pos + v_ff
    # horizontal: the position's pull first, the feed-forward only as far as the limit leaves room
    v_sp[:2] = _constrain_xy(v_pos[:2], v_ff[:2], prm.xy_vel_max_mps)
    v_sp[2] = float(np.clip(v_sp[2], -prm.z_vel_max_dn_mps, prm.z_vel_max_up_mps))
    return v_sp


def _constrain_xy(v0: np.ndarray, v1: np.ndarray, max_norm: float) -> np.ndarray:
    """PX4's ControlMath::constrainXY: v0 + s v1 with the largest s in [0, 1] whose norm is within
    max_norm; v0 alone scaled down when it is over by itself."""
    if np.linalg.norm(v0 + v1) <= max_norm:
        return v0 + v1
    n0 = float(np.linalg.norm(v0))
    if n0 >= max_norm:
        return v0 * (max_norm / n0)
    # |v0 + s v1| = max_norm: a quadratic in s, the positive root
    a = float(v1 @ v1)
    b = 2.0 * float(v0 @ v1)
    c = n0 * n0 - max_norm * max_norm
    s = (-b + math.sqrt(max(0.0, b * b - 4.0 * a * c))) / (2.0 * a)
    return v0 + s * v1


def limit_tilt(axis: np.ndarray, tilt_max_rad: float) -> np.ndarray:
    """The unit axis rotated towards up until it is at most tilt_max_rad from it (ControlMath::limitTilt)."""
    up = np.array([0.0, 0.0, 1.0])
    tilt = math.acos(float(np.clip(axis @ up, -1.0, 1.0)))
    if tilt <= tilt_max_rad:
        return axis
    horizontal = axis - (axis @ up) * up
    h = float(np.linalg.norm(horizontal))
    if h < 1e-12:
        return up
    return math.cos(tilt_max_rad) * up + math.sin(tilt_max_rad) * horizontal / h


def attitude_from_thrust_axis(b3: np.ndarray, yaw_rad: float) -> np.ndarray:
    """The attitude quaternion (world ENU <- body FLU) whose z axis is b3 and whose heading is yaw."""
    y_c = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    b1 = np.cross(y_c, b3)
    b1 /= np.linalg.norm(b1)
    R = np.column_stack([b1, np.cross(b3, b1), b3])
    return frames.matrix_to_quat(R)


def position_control_step(state: PositionControlState, target: PositionTarget, p_world_m, v_world_mps,
                          yaw_now_rad: float, hover_thrust: float, dt_s: float,
                          prm: PositionControlParams = PositionControlParams()
                          ) -> tuple[PositionControlState, PositionControlOutput]:
    """One step of the controller: the attitude and normalised thrust to track ``target``."""
    v = np.asarray(v_world_mps, float)
    v_sp = velocity_setpoint(target, p_world_m, prm)
    if not np.any(np.isfinite(target.p_world_m)) and not np.any(np.isfinite(target.v_world_mps)):
        v_sp = np.zeros(3)           # neither set: stop (PX4 refuses such a setpoint before it gets here)
    err = v_sp - v
    v_prev = v if state.v_prev_world_mps is None else np.asarray(state.v_prev_world_mps, float)
    v_dot = (v - v_prev) / dt_s if dt_s > 0 else np.zeros(3)
    kp = np.array([prm.xy_vel_p, prm.xy_vel_p, prm.z_vel_p])
    ki = np.array([prm.xy_vel_i, prm.xy_vel_i, prm.z_vel_i])
    kd = np.array([prm.xy_vel_d, prm.xy_vel_d, prm.z_vel_d])
    vel_int = np.asarray(state.vel_int_mps2, float)
    a_sp = kp * err + vel_int - kd * v_dot + _nan_to(target.a_world_mps2, 0.0)

    g = prm.g_mps2
    b3 = np.array([a_sp[0], a_sp[1], g])
    b3 = limit_tilt(b3 / np.linalg.norm(b3), prm.tilt_max_rad)
    collective = (g + a_sp[2]) * hover_thrust / g / max(float(b3[2]), 1e-6)
    thrust = float(np.clip(collective, prm.thr_min, prm.thr_max))

    # anti-windup: no vertical integration while the thrust is saturated the way the error pushes it
    err_i = err.copy()
    if (collective <= prm.thr_min and err[2] <= 0.0) or (collective >= prm.thr_max and err[2] >= 0.0):
        err_i[2] = 0.0
    vel_int = vel_int + ki * err_i * dt_s

    if math.isfinite(target.yaw_rad):
        yaw_sp, yaw_hold = float(target.yaw_rad), None
    else:
        yaw_hold = yaw_now_rad if state.yaw_hold_rad is None else state.yaw_hold_rad
        yaw_sp = yaw_hold
    yaw_rate = float(target.yaw_rate_radps) if math.isfinite(target.yaw_rate_radps) else 0.0
    if math.isfinite(target.yaw_rate_radps) and not math.isfinite(target.yaw_rad):
        yaw_sp, yaw_hold = yaw_now_rad, None          # a yaw rate alone: follow the vehicle's own yaw
    q = attitude_from_thrust_axis(b3, yaw_sp)
    new = PositionControlState(tuple(float(x) for x in vel_int), tuple(float(x) for x in v), yaw_hold)
    return new, PositionControlOutput(q, thrust, yaw_rate, v_sp, a_sp)
