"""Initial guesses for the landing NLP: a flatness-consistent polynomial sweep, and the paper's random starts.

The default guess (:func:`polynomial_guess`) sweeps candidate final times T and, for each, joins the
start state to the deck's state at T with a quintic per axis (position, velocity and a thrust
direction along the deck normal at T), bent around obstacle spheres; the shortest T whose samples
respect the thrust and tilt bounds is the guess. It costs microseconds per candidate and brings a
near-feasible start.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np
from numpy.polynomial import Polynomial

from planner.flatness import euler_from_flat
from planner.platform import platform_state
from planner.scenario import G_MPS2, Approach, Obstacle, PlatformMotion, StartState, Vehicle
from frames import euler_to_matrix


@dataclass(frozen=True)
class Guess:
    t_f_s: float
    position_m: np.ndarray      # (N, 3)
    velocity_mps: np.ndarray    # (N, 3)
    acceleration_mps2: np.ndarray  # (N, 3)
    yaw_rad: np.ndarray         # (N,)


def _hover_accel(euler_rad) -> np.ndarray:
    """Acceleration with the thrust along the body z of this attitude, vertical component zero."""
    z = euler_to_matrix(euler_rad)[:, 2]
    c = G_MPS2 / max(z[2], 0.2)
    return c * z - np.array([0.0, 0.0, G_MPS2])


def _quintic(x0, v0, a0, x1, v1, a1, T) -> Polynomial:
    """Quintic in s = t/T (0..1) matching value, first and second time derivatives at both ends."""
    d0, d1 = v0 * T, v1 * T
    dd0, dd1 = a0 * T * T, a1 * T * T
    A = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
                  [1, 1, 1, 1, 1, 1], [0, 1, 2, 3, 4, 5], [0, 0, 2, 6, 12, 20]], float)
    return Polynomial(np.linalg.solve(A, [x0, d0, dd0, x1, d1, dd1]))


def _bump(s_star: float) -> Polynomial:
    """A bump with value 1 at s_star and zero value, slope and curvature at s = 0 and 1."""
    s_star = float(np.clip(s_star, 0.15, 0.85))
    m = int(round(3 * max(1.0, s_star / (1 - s_star))))
    k = int(round(3 * max(1.0, (1 - s_star) / s_star)))
    p = Polynomial([0, 1]) ** m * Polynomial([1, -1]) ** k
    s_pk = m / (m + k)
    return p / p(s_pk)


def _path(start: StartState, motion: PlatformMotion, t0_s: float, T: float, obstacles, bumps=None,
          terminal_height_m: float = 0.0, far_side: bool = False):
    ds = platform_state(motion, t0_s + T)
    if terminal_height_m:
        ds = replace(ds, position_m=ds.position_m + terminal_height_m * euler_to_matrix(ds.euler_rad)[:, 2])
    a0 = _hover_accel(start.euler_rad)
    a1 = _hover_accel(ds.euler_rad)
    polys = [_quintic(start.position_m[i], start.velocity_mps[i], a0[i],
                      ds.position_m[i], ds.velocity_mps[i], a1[i], T) for i in range(3)]
    if bumps is None:
        bumps = _obstacle_bumps(polys, obstacles, far_side)
    return polys, bumps, ds


def _obstacle_bumps(polys, obstacles: tuple[Obstacle, ...], far_side: bool = False):
    """Displacements (vector, bump polynomial) that take the quintic outside each sphere: round
    the side the quintic passes nearer the surface, or with ``far_side`` round the other one."""
    s = np.linspace(0, 1, 201)
    P = np.stack([p(s) for p in polys], axis=1)
    bumps = []
    for ob in obstacles:
        c = np.asarray(ob.center_m)
        d = np.linalg.norm(P - c, axis=1)
        i = int(np.argmin(d))
        need = ob.clearance_m * 1.15 + 0.05 - d[i]
        if need <= 0:
            continue
        away = P[i] - c
        tangent = np.gradient(P, axis=0)[i]
        tangent /= np.linalg.norm(tangent) + 1e-12
        away = away - tangent * (away @ tangent)
        if np.linalg.norm(away) < 1e-6:  # through the centre: go round sideways
            away = np.cross(tangent, [0.0, 0.0, 1.0])
            if np.linalg.norm(away) < 1e-6:
                away = np.array([1.0, 0.0, 0.0])
        away /= np.linalg.norm(away)
        if far_side:   # from c + d u to c - margin u
            need, away = ob.clearance_m * 1.15 + 0.05 + d[i], -away
        bumps.append((away * need, _bump(s[i])))
    return bumps


def _sample(polys, bumps, T, s):
    p = np.stack([q(s) for q in polys], axis=1)
    v = np.stack([q.deriv(1)(s) for q in polys], axis=1) / T
    a = np.stack([q.deriv(2)(s) for q in polys], axis=1) / T ** 2
    for vec, b in bumps:
        p = p + np.outer(b(s), vec)
        v = v + np.outer(b.deriv(1)(s), vec) / T
        a = a + np.outer(b.deriv(2)(s), vec) / T ** 2
    return p, v, a


def _feasible(vehicle: Vehicle, a: np.ndarray, T: float) -> bool:
    f = a + np.array([0.0, 0.0, G_MPS2])
    c = np.linalg.norm(f, axis=1)
    thrust = vehicle.mass_kg * c
    if thrust.max() > vehicle.thrust_max_n or thrust.min() < vehicle.thrust_min_n or f[:, 2].min() <= 0:
        return False
    dt = T / (len(a) - 1)
    if vehicle.jerk_limit_mps3 is not None or vehicle.body_rate_limit_radps is not None:
        j = np.diff(a, axis=0) / dt
        if vehicle.jerk_limit_mps3 is not None and np.any(np.abs(j) > np.asarray(vehicle.jerk_limit_mps3)):
            return False
        if vehicle.body_rate_limit_radps is not None:
            # |Omega_xy| = |jerk across the thrust axis| / c (flatness, eq. 19)
            zb = f[:-1] / c[:-1, None]
            j_perp = j - (np.sum(j * zb, axis=1))[:, None] * zb
            if np.any(np.linalg.norm(j_perp, axis=1) / c[:-1] > min(vehicle.body_rate_limit_radps[:2])):
                return False
    roll, pitch = euler_from_flat(a.T, 0.0)
    return bool(np.all(np.abs(roll) <= vehicle.euler_limit_rad[0]) and np.all(np.abs(pitch) <= vehicle.euler_limit_rad[1]))


def _inside_approach(approach: Approach, motion: PlatformMotion, t0_s: float, T: float, s, p, v) -> bool:
    """The samples before t_f within planner.scenario.Approach's cone and sink-rate bound."""
    for k in range(len(s) - 1):
        if s[k] < 1.0 - approach.share:
            continue
        st = platform_state(motion, t0_s + s[k] * T)
        nrm = euler_to_matrix(st.euler_rad)[:, 2]
        rel = p[k] - st.position_m
        h = float(nrm @ rel)
        r = float(np.linalg.norm(rel - h * nrm))
        if h < approach.cone_slope * r or nrm @ (v[k] - st.velocity_mps) < -(approach.speed_mps + h / approach.time_constant_s):
            return False
    return True


def _smooth_fall(u):
    """1 at u <= 0 to 0 at u >= 1 (quintic smoothstep reversed: zero slope and curvature at both ends)."""
    u = np.clip(u, 0.0, 1.0)
    return 1.0 - u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u), -30.0 * u * u * (1.0 - u) ** 2


def _approach_path(start: StartState, motion: PlatformMotion, t0_s: float, T: float, approach: Approach, s):
    """A path that is inside the approach by construction (samples at s = t/T in 0..1).

    Over the approach (the last ``share`` of the plan) it rides the deck: the point ``h`` above
    the deck centre along the deck's own normal, h falling smoothly to the terminal height at 80 %
    of the sink-rate bound. Before it, a quintic joins the start to that point's state. A quintic
    from the start straight to the deck (the default guess) enters the approach's cone late or
    not at all for some deck phases, and IPOPT then stalls in the restoration phase.
    """
    s_g = 1.0 - approach.share
    D = approach.share * T
    tau, v_td, h_td = approach.time_constant_s, approach.speed_mps, approach.terminal_height_m
    u = np.linspace(0.0, 1.0, 101)
    f, df = _smooth_fall(u)
    k = -df / D - f / tau           # descent speed per metre of drop beyond what the bound allows
    dh = 0.8 * float(np.min((v_td + h_td / tau) / k[k > 0])) if np.any(k > 0) else 1.0
    dh = min(dh, 2.0)

    def ride(t):
        st = platform_state(motion, t)
        h = h_td + dh * _smooth_fall((t - t0_s - s_g * T) / D)[0]
        return st.position_m + h * euler_to_matrix(st.euler_rad)[:, 2]

    def state(t, dt=1e-3):
        a, b, c = ride(t - dt), ride(t), ride(t + dt)
        return b, (c - a) / (2 * dt), (c - 2 * b + a) / (dt * dt)

    pg, vg, ag = state(t0_s + s_g * T)
    a0 = _hover_accel(start.euler_rad)
    Tg = s_g * T
    polys = [_quintic(start.position_m[i], start.velocity_mps[i], a0[i], pg[i], vg[i], ag[i], Tg) for i in range(3)]
    s = np.asarray(s, float)
    p, v, a = np.zeros((len(s), 3)), np.zeros((len(s), 3)), np.zeros((len(s), 3))
    before = s < s_g
    if before.any():
        p[before], v[before], a[before] = _sample(polys, [], Tg, s[before] / s_g)
    for i in np.nonzero(~before)[0]:
        p[i], v[i], a[i] = state(t0_s + s[i] * T)
    return p, v, a


def polynomial_guess(vehicle: Vehicle, start: StartState, motion: PlatformMotion, t0_s: float,
                     obstacles: tuple[Obstacle, ...], n: int, t_range_s=(0.1, 20.0),
                     approach: Approach | None = None, far_side: bool = False) -> Guess:
    """Shortest-T feasible quintic (see module doc), sampled at n points; with ``approach``, also
    inside its cone and sink-rate bound; ``far_side``: bent round each sphere it meets on the
    other side (:func:`_obstacle_bumps`)."""
    s_chk = np.linspace(0.0, 1.0, 60)
    h_td = 0.0 if approach is None else approach.terminal_height_m
    T_best, T_dyn = None, None
    for T in np.geomspace(t_range_s[0], t_range_s[1], 160):
        polys, bumps, _ = _path(start, motion, t0_s, T, obstacles, terminal_height_m=h_td, far_side=far_side)
        p, v, a = _sample(polys, bumps, T, s_chk)
        if not _feasible(vehicle, a, T):
            continue
        if T_dyn is None:
            T_dyn = float(T)
        if approach is None or _inside_approach(approach, motion, t0_s, T, s_chk, p, v):
            T_best = float(T)
            break
        if T > 3.0 * T_dyn:
            break     # a quintic that never enters the approach: IPOPT does better from a quick one
    if T_best is None:
        # the quickest dynamically feasible quintic, a little slower: a slow guess far from the
        # optimum makes IPOPT run out of iterations
        T_best = 1.2 * T_dyn if T_dyn is not None else float(t_range_s[1])
    return _guess_at(start, motion, t0_s, obstacles, T_best, n, terminal_height_m=h_td, far_side=far_side)


def bends_round_obstacles(start: StartState, motion: PlatformMotion, t0_s: float, obstacles: tuple[Obstacle, ...],
                          t_f_s: float) -> bool:
    """Whether the quintic of duration t_f_s meets a sphere (and is bent round it)."""
    return bool(obstacles) and bool(_path(start, motion, t0_s, t_f_s, obstacles)[1])


def approach_guess(vehicle: Vehicle, start: StartState, motion: PlatformMotion, t0_s: float, n: int,
                   approach: Approach, t_range_s=(0.1, 20.0)) -> Guess | None:
    """The shortest-T path that rides the deck through the approach (see :func:`_approach_path`)
    and keeps the thrust, jerk, rate and tilt bounds, sampled at n points; None if there is none.
    Obstacles are not bent around: it is the second guess, for the deck phases where the default
    one leaves IPOPT stalled."""
    if not 0.0 < approach.share < 1.0:
        return None
    s_chk = np.linspace(0.0, 1.0, 60)
    for T in np.geomspace(t_range_s[0], t_range_s[1], 160):
        _, _, a = _approach_path(start, motion, t0_s, T, approach, s_chk)
        if _feasible(vehicle, a, T):
            s = np.linspace(0.0, 1.0, n)
            p, v, a = _approach_path(start, motion, t0_s, T, approach, s)
            yaw_f = platform_state(motion, t0_s + T).euler_rad[2]
            return Guess(float(T), p, v, a, start.euler_rad[2] + (yaw_f - start.euler_rad[2]) * s)
    return None


def default_guesses(vehicle: Vehicle, start: StartState, motion: PlatformMotion, t0_s: float,
                    obstacles: tuple[Obstacle, ...], n: int, approach: Approach | None = None) -> Iterator[Guess]:
    """The guesses a cold solve tries in turn: the polynomial guess, then (with an approach and no
    obstacles) the deck-riding one. Lazy: the second is built only if the caller asks for it (its
    T sweep costs up to ~0.5 s)."""
    yield polynomial_guess(vehicle, start, motion, t0_s, obstacles, n, approach=approach)
    if approach is not None and not obstacles:
        g = approach_guess(vehicle, start, motion, t0_s, n, approach)
        if g is not None:
            yield g


def tail_guess(position_m, velocity_mps, acceleration_mps2, yaw_rad, t_s, t_from_s: float, n: int) -> Guess:
    """The rest of a plan from ``t_from_s`` (s into it) to its end, resampled at n points: the guess
    for a replan that starts on that plan at that instant. Warm-starting from the previous solution
    instead, whose samples start at its own start, can take a replan to a local optimum much
    longer than what is left of the plan. Arrays as in :class:`Guess`, samples at ``t_s``."""
    t = np.asarray(t_s, float)
    t_from = min(max(float(t_from_s), float(t[0])), float(t[-1]))
    T = float(t[-1]) - t_from
    if T <= 0.0:
        raise ValueError(f"tail_guess: t_from_s {t_from_s} is at or after the plan's end {t[-1]}")
    tn = t_from + np.linspace(0.0, T, n)

    def col(a):
        a = np.asarray(a, float)
        return np.column_stack([np.interp(tn, t, a[:, j]) for j in range(a.shape[1])])
    yaw = np.interp(tn, t, np.unwrap(np.asarray(yaw_rad, float)))
    return Guess(T, col(position_m), col(velocity_mps), col(acceleration_mps2), yaw)


def _guess_at(start, motion, t0_s, obstacles, T, n, bumps=None, terminal_height_m: float = 0.0,
              far_side: bool = False) -> Guess:
    polys, bumps, ds = _path(start, motion, t0_s, T, obstacles, bumps, terminal_height_m, far_side)
    s = np.linspace(0.0, 1.0, n)
    p, v, a = _sample(polys, bumps, T, s)
    yaw = start.euler_rad[2] + (ds.euler_rad[2] - start.euler_rad[2]) * s
    return Guess(T, p, v, a, yaw)


def random_guess(vehicle: Vehicle, start: StartState, motion: PlatformMotion, t0_s: float,
                 obstacles: tuple[Obstacle, ...], n: int, rng: np.random.Generator,
                 approach: Approach | None = None) -> Guess:
    """The paper's randomised initial guess: a random final time and a randomly bent path.

    T is drawn in [0.5, 2] times the polynomial guess's, and the path is displaced by a random bump of
    up to 0.5 m (seeded ``rng``: reproducible).
    """
    base = polynomial_guess(vehicle, start, motion, t0_s, obstacles, n, approach=approach)
    T = base.t_f_s * float(rng.uniform(0.5, 2.0))
    h_td = 0.0 if approach is None else approach.terminal_height_m
    polys, bumps, _ = _path(start, motion, t0_s, T, obstacles, terminal_height_m=h_td)
    vec = rng.normal(size=3)
    vec *= rng.uniform(0.0, 0.5) / (np.linalg.norm(vec) + 1e-12)
    bumps = list(bumps) + [(vec, _bump(float(rng.uniform(0.2, 0.8))))]
    return _guess_at(start, motion, t0_s, obstacles, T, n, bumps, h_td)
