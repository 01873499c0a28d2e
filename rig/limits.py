"""Safety checks owned by our code: every target is checked against the rig's limits before
anything is sent. A refusal says which limit and by how much (one line, for the operator).

Pure functions of a :class:`RigConfig` and poses (heave m, roll rad, pitch rad).
"""

from __future__ import annotations

import math

import numpy as np

from rig.config import RigConfig
from rig.kinematics import DeckPose, UnreachableError, inverse_kinematics

_JOINT_UNITS = ("m", "rad", "rad")


class RigLimitError(ValueError):
    """A target or profile beyond a limit of the rig; ``str()`` names the limit and the excess."""


def _fmt(value: float, unit: str) -> str:
    if unit == "rad":
        return f"{value:.4f} rad ({math.degrees(value):.2f} deg)"
    return f"{value:.4f} {unit}"


def pose_violations(cfg: RigConfig, pose: DeckPose) -> list[str]:
    """Every pose and joint limit the pose breaks, as messages (empty: the pose is allowed)."""
    out = []
    lim = cfg.limits
    lo, hi = lim.heave_m
    if pose.heave_m < lo:
        out.append(f"heave {_fmt(pose.heave_m, 'm')} is below deck.heave_m min {lo:g} m by {lo - pose.heave_m:.4f} m")
    if pose.heave_m > hi:
        out.append(f"heave {_fmt(pose.heave_m, 'm')} is above deck.heave_m max {hi:g} m by {pose.heave_m - hi:.4f} m")
    for name, v, vmax in (("roll", pose.roll_rad, lim.roll_max_rad), ("pitch", pose.pitch_rad, lim.pitch_max_rad)):
        if abs(v) > vmax:
            out.append(f"{name} {_fmt(v, 'rad')} is beyond deck.{name}_max_rad {_fmt(vmax, 'rad')} "
                       f"by {_fmt(abs(v) - vmax, 'rad')}")
    if out:
        return out
    try:
        q = inverse_kinematics(cfg, pose)
    except UnreachableError as exc:
        return [f"pose {pose} is unreachable: {exc}"]
    for i, ax in enumerate(cfg.axes):
        lo, hi = ax.travel
        if q[i] < lo:
            out.append(f"{ax.name} joint {_fmt(q[i], _JOINT_UNITS[i])} is below {ax.name}.travel min "
                       f"{lo:g} by {_fmt(lo - q[i], _JOINT_UNITS[i])}")
        if q[i] > hi:
            out.append(f"{ax.name} joint {_fmt(q[i], _JOINT_UNITS[i])} is above {ax.name}.travel max "
                       f"{hi:g} by {_fmt(q[i] - hi, _JOINT_UNITS[i])}")
    return out


def check_pose(cfg: RigConfig, pose: DeckPose) -> np.ndarray:
    """Joint positions of an allowed pose; raises :class:`RigLimitError` naming the first broken limit."""
    v = pose_violations(cfg, pose)
    if v:
        raise RigLimitError(f"refused: {v[0]}" + (f" (and {len(v) - 1} more)" if len(v) > 1 else ""))
    return inverse_kinematics(cfg, pose)


def check_profile(cfg: RigConfig, t_s: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Joint positions (n, 3) of a sampled profile (uniform t_s, poses (n, 3)) inside every limit.

    Checks pose limits and joint travel at every sample, joint velocity and acceleration by
    finite differences against each axis' velocity_max and acceleration_max; raises
    :class:`RigLimitError` naming the sample time, the limit and the excess.
    """
    t_s = np.asarray(t_s, float)
    poses = np.asarray(poses, float)
    lim = cfg.limits
    checks = [(poses[:, 0] - lim.heave_m[1], "heave above deck.heave_m max", "m", lim.heave_m[1]),
              (lim.heave_m[0] - poses[:, 0], "heave below deck.heave_m min", "m", lim.heave_m[0]),
              (np.abs(poses[:, 1]) - lim.roll_max_rad, "|roll| beyond deck.roll_max_rad", "rad", lim.roll_max_rad),
              (np.abs(poses[:, 2]) - lim.pitch_max_rad, "|pitch| beyond deck.pitch_max_rad", "rad", lim.pitch_max_rad)]
    for excess, what, unit, bound in checks:
        _raise_worst(t_s, excess, what, unit, bound)
    try:
        q = inverse_kinematics(cfg, poses)
    except UnreachableError as exc:
        raise RigLimitError(f"refused: the profile leaves the linkages' reach ({exc})") from None
    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 0.0
    for i, ax in enumerate(cfg.axes):
        u = _JOINT_UNITS[i]
        _raise_worst(t_s, q[:, i] - ax.travel[1], f"{ax.name} joint above {ax.name}.travel max", u, ax.travel[1])
        _raise_worst(t_s, ax.travel[0] - q[:, i], f"{ax.name} joint below {ax.name}.travel min", u, ax.travel[0])
        if dt > 0.0 and len(t_s) > 2:
            v = np.diff(q[:, i]) / dt
            a = np.diff(q[:, i], 2) / dt ** 2
            _raise_worst(t_s[1:], np.abs(v) - ax.velocity_max, f"{ax.name} speed beyond {ax.name}.velocity_max",
                         u + "/s", ax.velocity_max)
            _raise_worst(t_s[1:-1], np.abs(a) - ax.acceleration_max,
                         f"{ax.name} acceleration beyond {ax.name}.acceleration_max", u + "/s^2", ax.acceleration_max)
    return q


def _raise_worst(t_s, excess, what, unit, bound):
    if len(excess) and np.max(excess) > 0.0:
        k = int(np.argmax(excess))
        raise RigLimitError(f"refused: {what} {bound:g} {unit} at t = {t_s[k]:.3f} s by {excess[k]:.4g} {unit}")
