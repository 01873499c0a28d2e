"""Streamed motion profiles: poses sampled at the control period (pure).

A scenario's deck motion (planner.platform.platform_state) plays on the rig as follows: heave
is the scenario's deck height about its mean, ``heave = deck.neutral_heave_m + (z(t) - z_0)`` with
``z_0 = platform.position_m[2]``, so the scenario's mean height plays at the rig's neutral; roll and
pitch are played as they are (offsets included). Surge, sway and yaw cannot be played by this rig
and are ignored. A raised-cosine fade (``fade_s``) blends from the neutral pose into the motion and
back at the end, so the profile starts and ends at rest; between the fades the rig plays exactly
the scenario's motion, with the scenario's t = 0 at the first sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.platform import platform_pose_series
from planner.scenario import PlatformMotion
from rig.config import RigConfig


@dataclass(frozen=True)
class Profile:
    """Poses (n, 3) of (heave m, roll rad, pitch rad) at t_s = k * period_s."""

    t_s: np.ndarray
    poses: np.ndarray
    period_s: float
    name: str = "profile"


def neutral_pose(cfg: RigConfig) -> np.ndarray:
    return np.array([cfg.neutral_heave_m, 0.0, 0.0])


def fade_weights(t_s: np.ndarray, duration_s: float, fade_s: float) -> np.ndarray:
    """0 -> 1 raised cosine over [0, fade_s], 1, then 1 -> 0 over the last fade_s."""
    if fade_s <= 0.0:
        return np.ones_like(t_s)
    up = np.clip(t_s / fade_s, 0.0, 1.0)
    down = np.clip((duration_s - t_s) / fade_s, 0.0, 1.0)
    s = np.minimum(up, down)
    return 0.5 - 0.5 * np.cos(np.pi * s)


def scenario_profile(cfg: RigConfig, motion: PlatformMotion, duration_s: float, *,
                     period_s: float | None = None, fade_s: float = 1.0, name: str = "scenario") -> Profile:
    """The scenario's deck motion over [0, duration_s] as a rig profile (see the module doc)."""
    T = cfg.timing.control_period_s if period_s is None else period_s
    n = int(round(duration_s / T)) + 1
    t = np.arange(n) * T
    P, E = platform_pose_series(motion, t)
    target = np.stack([cfg.neutral_heave_m + (P[:, 2] - motion.position_m[2]), E[:, 0], E[:, 1]], axis=-1)
    w = fade_weights(t, t[-1], min(fade_s, 0.5 * t[-1]))[:, None]
    neutral = neutral_pose(cfg)[None, :]
    return Profile(t, neutral + w * (target - neutral), T, name)


def level_tail(cfg: RigConfig, poses: np.ndarray, k: int, level_s: float, period_s: float) -> np.ndarray:
    """Poses from sample ``k`` of ``poses`` to the neutral (level) pose over ``level_s``: the
    profile blended into neutral by a raised cosine, so the deck leaves its motion without a jump
    in pose or speed and ends at rest. Samples past the profile's end hold its last pose."""
    m = max(2, int(math.ceil(level_s / period_s)))
    idx = np.minimum(k + np.arange(m + 1), len(poses) - 1)
    w = (0.5 + 0.5 * np.cos(np.pi * np.arange(m + 1) / m))[:, None]
    neutral = neutral_pose(cfg)[None, :]
    return neutral + w * (np.asarray(poses, float)[idx] - neutral)
