"""Deck pose <-> actuator positions of the rig: pure functions of a :class:`RigConfig`.

Pose: heave (m, the gimbal centre's height on the lead screw), roll and pitch (rad, Z-Y-X Euler
with yaw 0, so the deck's rotation is ``R = Ry(pitch) Rx(roll)``, the gimbal's). Joints: heave (m)
for the stepper, servo angles (rad) for the roll and pitch servos. The servos ride on the
carriage, so their angles depend on roll and pitch only.

Inverse kinematics is closed form (a crank of radius r and a rod of length L, the classic rotary
actuator equation ``du cos(a) + dv sin(a) = (|D|^2 + r^2 - L^2) / (2 r)``); forward kinematics
solves the two rod constraints for roll and pitch by Newton's method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from frames import euler_to_matrix, matrix_to_quat
from rig.config import RigConfig, ServoLinkage


class UnreachableError(ValueError):
    """A pose the linkages cannot reach (a rod too short or too long for it)."""


@dataclass(frozen=True)
class DeckPose:
    """Deck pose: heave (m), roll and pitch (rad)."""

    heave_m: float
    roll_rad: float
    pitch_rad: float

    def as_array(self) -> np.ndarray:
        return np.array([self.heave_m, self.roll_rad, self.pitch_rad])

    @staticmethod
    def from_array(a) -> "DeckPose":
        return DeckPose(float(a[0]), float(a[1]), float(a[2]))


def deck_rotation(roll_rad, pitch_rad) -> np.ndarray:
    """R = Ry(pitch) Rx(roll) for scalars (3, 3) or arrays (n, 3, 3)."""
    a, b = np.asarray(roll_rad, float), np.asarray(pitch_rad, float)
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    z = np.zeros_like(a)
    return np.stack([np.stack([cb, sb * sa, sb * ca], -1),
                     np.stack([z, ca, -sa], -1),
                     np.stack([-sb, cb * sa, cb * ca], -1)], -2)


def _servo_angle(link: ServoLinkage, P: np.ndarray) -> np.ndarray:
    """Servo angle(s) (rad) putting the rod end on the attachment point(s) P (..., 3), carriage frame."""
    u = np.asarray(link.horn_zero_dir)
    w = np.cross(link.shaft_axis, u)
    D = P - np.asarray(link.shaft_m)
    du, dv = D @ u, D @ w
    r, L = link.horn_radius_m, link.rod_length_m
    k = (np.sum(D * D, axis=-1) + r * r - L * L) / (2.0 * r)
    rho = np.hypot(du, dv)
    ratio = k / np.maximum(rho, 1e-12)
    if np.any(np.abs(ratio) > 1.0):
        raise UnreachableError(f"the rod ({L:g} m) cannot join the horn ({r:g} m) to the attachment point")
    phi, delta = np.arctan2(dv, du), np.arccos(ratio)
    # the two assembly modes: keep the one nearer the horn's zero (the mode the rig is built in)
    a1 = np.angle(np.exp(1j * (phi - delta)))
    a2 = np.angle(np.exp(1j * (phi + delta)))
    return np.where(np.abs(a1) <= np.abs(a2), a1, a2)


def servo_angles(cfg: RigConfig, roll_rad, pitch_rad) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch servo angles (rad) for deck roll/pitch (scalars or arrays)."""
    R = deck_rotation(roll_rad, pitch_rad)
    Pr = R @ np.asarray(cfg.roll_linkage.attachment_m)
    Pp = R @ np.asarray(cfg.pitch_linkage.attachment_m)
    return _servo_angle(cfg.roll_linkage, Pr), _servo_angle(cfg.pitch_linkage, Pp)


def inverse_kinematics(cfg: RigConfig, pose) -> np.ndarray:
    """Joint positions (heave m, roll servo rad, pitch servo rad) of a pose.

    ``pose`` is a :class:`DeckPose`, a (3,) array or an (n, 3) array of (heave, roll, pitch);
    the result has the same shape. Raises :class:`UnreachableError`.
    """
    p = pose.as_array() if isinstance(pose, DeckPose) else np.asarray(pose, dtype=float)
    qr, qp = servo_angles(cfg, p[..., 1], p[..., 2])
    return np.stack([p[..., 0], qr, qp], axis=-1)


def _tip(link: ServoLinkage, q: float) -> tuple[float, float, float]:
    u = link.horn_zero_dir
    a = link.shaft_axis
    w = (a[1] * u[2] - a[2] * u[1], a[2] * u[0] - a[0] * u[2], a[0] * u[1] - a[1] * u[0])
    c, s_ = math.cos(q), math.sin(q)
    r = link.horn_radius_m
    return tuple(link.shaft_m[i] + r * (c * u[i] + s_ * w[i]) for i in range(3))


def _residual_jacobian(links, tips, roll: float, pitch: float):
    """Rod-length errors f (m, scaled by 1/(2L)) and their Jacobian d f / d (roll, pitch)."""
    ca, sa, cb, sb = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    f, J = [], []
    for link, tip in zip(links, tips):
        ax, ay, az = link.attachment_m
        px = cb * ax + sb * sa * ay + sb * ca * az          # P = Ry(pitch) Rx(roll) A
        py = ca * ay - sa * az
        pz = -sb * ax + cb * sa * ay + cb * ca * az
        dx, dy, dz = px - tip[0], py - tip[1], pz - tip[2]
        L = link.rod_length_m
        f.append((dx * dx + dy * dy + dz * dz - L * L) / (2.0 * L))
        da = (sb * ca * ay - sb * sa * az, -sa * ay - ca * az, cb * ca * ay - cb * sa * az)
        db = (pz, 0.0, -px)
        J.append(((dx * da[0] + dy * da[1] + dz * da[2]) / L, (dx * db[0] + dy * db[1] + dz * db[2]) / L))
    return f, J


def forward_kinematics(cfg: RigConfig, joints, *, guess: tuple[float, float] | None = None,
                       tol_m: float = 1e-12, max_iter: int = 50) -> DeckPose:
    """Deck pose of joint positions (heave m, roll servo rad, pitch servo rad) (3,).

    Newton's method (analytic Jacobian, plain floats: ~tens of us) on the two rod-length
    constraints, from ``guess`` (roll, pitch) or the level deck; raises :class:`UnreachableError`
    if it does not converge (no assembly for these servo angles).
    """
    h, qr, qp = (float(x) for x in joints)
    links = (cfg.roll_linkage, cfg.pitch_linkage)
    tips = (_tip(links[0], qr), _tip(links[1], qp))
    a, b = guess if guess is not None else (0.0, 0.0)
    for _ in range(max_iter):
        f, J = _residual_jacobian(links, tips, a, b)
        if abs(f[0]) < tol_m and abs(f[1]) < tol_m:
            return DeckPose(h, a, b)
        det = J[0][0] * J[1][1] - J[0][1] * J[1][0]
        if abs(det) < 1e-300:
            break
        da = (J[1][1] * f[0] - J[0][1] * f[1]) / det
        db = (-J[1][0] * f[0] + J[0][0] * f[1]) / det
        a -= max(-0.2, min(0.2, da))
        b -= max(-0.2, min(0.2, db))
    raise UnreachableError(f"no deck pose for servo angles roll {qr:.4f} rad, pitch {qp:.4f} rad")


def pose_to_counts(cfg: RigConfig, pose) -> np.ndarray:
    """Drive targets (counts, int64) of a pose (3,) or poses (n, 3): heave, roll, pitch order."""
    q = inverse_kinematics(cfg, pose)
    return np.stack([ax.to_counts(q[..., i]) for i, ax in enumerate(cfg.axes)], axis=-1)


def counts_to_joints(cfg: RigConfig, counts) -> np.ndarray:
    c = np.asarray(counts, dtype=float)
    return np.stack([c[..., i] / ax.counts_per_unit for i, ax in enumerate(cfg.axes)], axis=-1)


def counts_to_pose(cfg: RigConfig, counts) -> DeckPose:
    return forward_kinematics(cfg, counts_to_joints(cfg, counts))


def deck_world_pose(cfg: RigConfig, pose: DeckPose) -> tuple[np.ndarray, np.ndarray]:
    """Deck centre position (m, world ENU) and attitude q_world_deck (w, x, y, z).

    The rig stands level with its axes along the world's; the gimbal centre is at
    ``deck.world_position_m`` when the heave equals ``deck.neutral_heave_m``.
    """
    p = np.asarray(cfg.world_position_m, float) + np.array([0.0, 0.0, pose.heave_m - cfg.neutral_heave_m])
    return p, matrix_to_quat(euler_to_matrix([pose.roll_rad, pose.pitch_rad, 0.0]))
