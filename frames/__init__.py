"""The one module that converts between the project's frames, MAVLink's and rotation representations.

Frames used in the project:

* ``world`` -- the paper's frame and the project's: ENU (x east, y north, z up), gravity along -z.
  Scenarios, the planner, the controller, the software vehicle's physics and the logs use it.
* ``body``  -- FLU (x forward, y left, z up, thrust along +z), the paper's body frame.
* ``ned`` / ``frd`` -- what MAVLink speaks for world and body (PX4, ArduPilot).

OptiTrack Motive's streaming frame (y up by default, its axis mapping configurable per lab) is
NatNet's and converted there: :class:`gcs.natnet.MotiveAxes`.

Quaternions are scalar-first ``(w, x, y, z)`` everywhere, as MAVLink has them, and a
quaternion ``q_a_b`` rotates vectors from frame b into frame a (``v_a = R(q_a_b) v_b``).
Euler angles are roll, pitch, yaw in Z-Y-X order (the paper's eq. 2): ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

Pure numpy, no I/O, and it imports none of the project's rooms: the bottom layer, beside
:mod:`timebase`, that every room may import (docs/layers.md).
"""

from __future__ import annotations

import math

import numpy as np

# v_ned = M_NED_ENU @ v_enu (swap x/y, flip z); the same matrix is its own inverse.
M_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# v_flu = M_FLU_FRD @ v_frd
M_FLU_FRD = np.diag([1.0, -1.0, -1.0])


# ---------------------------------------------------------------- rotations

def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_matrix(euler_rad) -> np.ndarray:
    """R(roll, pitch, yaw), Z-Y-X order, as eq. (2) of the paper. Accepts (3,) or (n, 3)."""
    e = np.asarray(euler_rad, dtype=float)
    if e.ndim == 2:
        return np.stack([euler_to_matrix(row) for row in e])
    return rot_z(e[2]) @ rot_y(e[1]) @ rot_x(e[0])


def matrix_to_euler(R) -> np.ndarray:
    """Roll, pitch, yaw (rad, Z-Y-X) of a rotation matrix (3, 3) or a stack (n, 3, 3)."""
    R = np.asarray(R, dtype=float)
    if R.ndim == 3:
        return np.stack([matrix_to_euler(m) for m in R])
    pitch = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    if abs(R[2, 0]) > 1.0 - 1e-12:
        # Gimbal lock: only yaw -+ roll is defined; report it all as yaw so R round-trips.
        return np.array([0.0, pitch, np.arctan2(-R[0, 1], R[1, 1])])
    roll = np.arctan2(R[2, 1], R[2, 2])
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def matrix_to_quat(R) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0.0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z); normalises first."""
    # plain floats for the products (numpy scalars' arithmetic costs more than the numbers; the same bits)
    w, x, y, z = (np.asarray(q, dtype=float) / np.linalg.norm(q)).tolist()
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def euler_to_quat(euler_rad) -> np.ndarray:
    return matrix_to_quat(euler_to_matrix(euler_rad))


def quat_to_euler(q) -> np.ndarray:
    return matrix_to_euler(quat_to_matrix(q))


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def rotvec_to_quat(r) -> np.ndarray:
    """Quaternion (w first) of the rotation vector r (rad): the turn of a body rate over a time step
    (right-multiplied for body axes, left for world axes)."""
    a = float(np.linalg.norm(r))
    if a < 1e-12:
        return np.array([1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2]]) / math.sqrt(1.0 + 0.25 * a * a)
    s = math.sin(0.5 * a) / a
    return np.array([math.cos(0.5 * a), s * r[0], s * r[1], s * r[2]])


def rotation_angle_between(R_a, R_b) -> float:
    """Angle (rad) of the relative rotation R_a^T R_b: how to compare two attitudes."""
    R_rel = np.asarray(R_a).T @ np.asarray(R_b)
    return float(np.arccos(np.clip((np.trace(R_rel) - 1.0) / 2.0, -1.0, 1.0)))


def euler_rates_to_body_rates(euler_rad, euler_rate_radps) -> np.ndarray:
    """Body rates (p, q, r) from Z-Y-X Euler rates, eq. (2) of the paper."""
    roll, pitch, _ = euler_rad
    sa, ca, sb, cb = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    W = np.array([[1.0, 0.0, -sb], [0.0, ca, cb * sa], [0.0, -sa, ca * cb]])
    return W @ np.asarray(euler_rate_radps, dtype=float)


def body_rates_to_euler_rates(euler_rad, body_rate_radps) -> np.ndarray:
    """Inverse of :func:`euler_rates_to_body_rates` (singular at pitch = +-90 deg)."""
    roll, pitch, _ = euler_rad
    sa, ca, sb, cb = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    W = np.array([[1.0, 0.0, -sb], [0.0, ca, cb * sa], [0.0, -sa, ca * cb]])
    return np.linalg.solve(W, np.asarray(body_rate_radps, dtype=float))


# ---------------------------------------------------------------- world ENU/FLU <-> MAVLink NED/FRD

def enu_to_ned(v_enu) -> np.ndarray:
    """A world-frame vector (ENU, z up) in NED. Works on (3,) and (n, 3)."""
    v = np.asarray(v_enu, dtype=float)
    return v @ M_NED_ENU.T


def ned_to_enu(v_ned) -> np.ndarray:
    v = np.asarray(v_ned, dtype=float)
    return v @ M_NED_ENU.T


def flu_to_frd(v_flu) -> np.ndarray:
    """A body-frame vector (rates, torques) from FLU to FRD."""
    return np.asarray(v_flu, dtype=float) @ M_FLU_FRD.T


def frd_to_flu(v_frd) -> np.ndarray:
    return np.asarray(v_frd, dtype=float) @ M_FLU_FRD.T


def R_enu_flu_to_R_ned_frd(R_enu_flu) -> np.ndarray:
    return M_NED_ENU @ np.asarray(R_enu_flu) @ M_FLU_FRD


def R_ned_frd_to_R_enu_flu(R_ned_frd) -> np.ndarray:
    return M_NED_ENU @ np.asarray(R_ned_frd) @ M_FLU_FRD


def q_enu_flu_to_q_ned_frd(q_enu_flu) -> np.ndarray:
    """Attitude quaternion world ENU <- body FLU into MAVLink's NED <- FRD."""
    return matrix_to_quat(R_enu_flu_to_R_ned_frd(quat_to_matrix(q_enu_flu)))


def q_ned_frd_to_q_enu_flu(q_ned_frd) -> np.ndarray:
    return matrix_to_quat(R_ned_frd_to_R_enu_flu(quat_to_matrix(q_ned_frd)))


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """A heading from north, clockwise (NED yaw), as a yaw from east, counter-clockwise (ENU), in (-pi, pi]."""
    y = math.pi / 2.0 - float(yaw_ned_rad)
    return math.atan2(math.sin(y), math.cos(y))


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    y = math.pi / 2.0 - float(yaw_enu_rad)
    return math.atan2(math.sin(y), math.cos(y))
