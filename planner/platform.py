"""Deck motion: offsets plus sine terms per DOF, evaluated numerically (numpy) or symbolically (casadi).

The same code serves both: pass ``xp=numpy`` (the default) or ``xp=casadi``; amplitudes, rates and
phases may be numbers or casadi symbols, so a compiled planner can take the motion as parameters.
World frame ENU; Euler angles roll, pitch, yaw Z-Y-X.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.scenario import PLATFORM_DOFS, PlatformMotion


@dataclass(frozen=True)
class PlatformState:
    """Deck state at one time: the paper's x_d (position, velocity, Euler angles, rates)."""

    t_s: float
    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    euler_rad: np.ndarray
    euler_rate_radps: np.ndarray
    body_rate_radps: np.ndarray


def dof_series(offset, terms, t, xp=np):
    """Value, first and second time derivative of ``offset + sum A sin(w t + phi)``.

    ``terms`` is a sequence of (amplitude, omega, phase) triples (numbers or symbols).
    """
    val, d1, d2 = offset, 0.0, 0.0
    for amp, omega, phase in terms:
        arg = omega * t + phase
        s, c = xp.sin(arg), xp.cos(arg)
        val = val + amp * s
        d1 = d1 + amp * omega * c
        d2 = d2 - amp * omega * omega * s
    return val, d1, d2


def euler_rate_matrix(roll, pitch, xp=np):
    """W with body_rates = W @ euler_rates (eq. 2); entries as a nested list for either backend."""
    sa, ca, sb, cb = xp.sin(roll), xp.cos(roll), xp.sin(pitch), xp.cos(pitch)
    return [[1.0, 0.0, -sb], [0.0, ca, cb * sa], [0.0, -sa, ca * cb]]


def motion_terms(motion: PlatformMotion) -> dict[str, list[tuple[float, float, float]]]:
    return {d: [(t.amplitude, t.omega_radps, t.phase_rad) for t in motion.terms(d)] for d in PLATFORM_DOFS}


def motion_offsets(motion: PlatformMotion) -> list[float]:
    return [motion.offset(d) for d in PLATFORM_DOFS]


def platform_state_generic(offsets, terms: dict, t, xp=np):
    """(pos, vel, acc, euler, euler_rate, body_rate) as lists of 3 entries each, any backend."""
    series = [dof_series(offsets[i], terms[d], t, xp) for i, d in enumerate(PLATFORM_DOFS)]
    pos = [series[i][0] for i in range(3)]
    vel = [series[i][1] for i in range(3)]
    acc = [series[i][2] for i in range(3)]
    eul = [series[i][0] for i in range(3, 6)]
    eul_rate = [series[i][1] for i in range(3, 6)]
    W = euler_rate_matrix(eul[0], eul[1], xp)
    body = [W[r][0] * eul_rate[0] + W[r][1] * eul_rate[1] + W[r][2] * eul_rate[2] for r in range(3)]
    return pos, vel, acc, eul, eul_rate, body


def platform_state(motion: PlatformMotion, t_s: float) -> PlatformState:
    """Numerical deck state at time t_s (s since the plan's clock started)."""
    pos, vel, acc, eul, eul_rate, body = platform_state_generic(
        motion_offsets(motion), motion_terms(motion), float(t_s), np)
    f = lambda v: np.array([float(x) for x in v])  # noqa: E731
    return PlatformState(float(t_s), f(pos), f(vel), f(acc), f(eul), f(eul_rate), f(body))


def platform_pose_series(motion: PlatformMotion, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 3) m and Euler angles (n, 3) rad of the deck at the times t_s (n,)."""
    t = np.asarray(t_s, dtype=float)
    pos, _, _, eul, _, _ = platform_state_generic(motion_offsets(motion), motion_terms(motion), t, np)
    P = np.stack([np.broadcast_to(np.asarray(x, float), t.shape) for x in pos], axis=-1)
    E = np.stack([np.broadcast_to(np.asarray(x, float), t.shape) for x in eul], axis=-1)
    return P, E
