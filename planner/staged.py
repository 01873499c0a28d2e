"""The staged solve of the landing NLP: what makes it converge on vehicles and decks it was not tuned on.

Why IPOPT wandered (planner.generate.hand_case: 400 iterations, t_f 26.6 s): every input bound of the
normalised-time NLP scales with T^2 (thrust T^2 c_max, torques T^2 tau_max), so from an infeasible
start the cheapest way to feasibility is a longer T. With T free up to 30 s the first iterations
took T to 17-30 s, where C = T^2 c is in the thousands and the attitude free (nothing is near a
bound), and IPOPT crawled back for hundreds of iterations. Two things remove it:

* t_f bounded around the guess: the guess is a feasible quintic at T_g, so the optimum is below
  about T_g; t_f in [0.25, 2.5] T_g (widened and solved again if the answer lies on the upper
  bound). The hand case then solves in 56 iterations at N=80 instead of failing at 400.
* coarse to fine: the same problem at N=25 first (about 30 iterations of a 6 x smaller KKT), then
  at N warm from it, its multipliers carried over (:meth:`planner.nlp.LandingNlp.transfer`); the
  guess's body rates are the start's and the deck's at the ends, which the end constraints ask
  (the differenced ones broke them by up to 8 rad/s).

The main stages carry the regularisers at a tenth of SolverOptions' weights (REGULARISATION_SCALE):
at full weight they lengthen the plan measurably, at a tenth negligibly, for about twice the
iterations. An optional polish stage solves the plain time-optimal problem (regularisers off) warm
from that answer, at most POLISH_MAX_ITER iterations: without the regularisers the problem is
degenerate where t_f does not care (free spin, singular arcs) and IPOPT wanders there; the polish
moves t_f by well under a per cent (docs/planner.md has the figures).

A problem that cannot be solved is told apart before any solve where it can be
(:func:`infeasibility_reason`): a deck whose attitude is beyond the vehicle's Euler limits at
every time in T_BOUNDS_S, a start inside an obstacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.guess import Guess
from planner.nlp import HALF_PI, NX, T_BOUNDS_S, LandingNlp, NlpSolution
from planner.platform import platform_pose_series, platform_state
from planner.scenario import Obstacle, PlatformMotion, StartState, Vehicle

COARSE_N = 25                 # the first stage's samples (coarse N=25, then N)
T_BRACKET = (0.25, 2.5)       # t_f bounds as multiples of the guess's T
T_BRACKET_MIN_S = 1.0         # ... the upper one at least this (a fast guess is no cap on a slow optimum)
UPPER_ACTIVE = 0.995          # an answer above this share of its upper t_f bound is re-solved wider
MAX_WIDENINGS = 3
COARSE_TOL = 1e-3             # the coarse answer is a start, not a plan: IPOPT's tol there
# The regularisers' weights, times SolverOptions' (the weights land fly's flyable plans were tuned
# with): a tenth in the main stages, none in the polish (see the module's docstring).
REGULARISATION_SCALE = 0.1
POLISH_SCALE = 0.0
OBSTACLE_ACTIVE_M = 0.02       # a coarse answer this close to a sphere's clearance is shaped by it (_touches_obstacle)
POLISH_SLACK_S = 1e-6          # a polish is kept if it ends no later than this (IPOPT converges to tol 1e-7, not to 0)


@dataclass(frozen=True)
class StagedSolution:
    sol: NlpSolution            # the kept answer (on the fine NLP)
    iterations: int             # all stages
    stages: tuple[str, ...]     # what ran, with iterations, e.g. "coarse N=25: 28 it"
    polish_delta_t_f_s: float   # t_f before polish - after (s), 0 if not kept
    polished: bool


def infeasibility_reason(vehicle: Vehicle, start: StartState, motion: PlatformMotion, t0_s: float,
                         obstacles: tuple[Obstacle, ...]) -> str | None:
    """Why no plan can exist, in one line, or None. Only sure causes: the touchdown attitude is the
    deck's (eq. 14), so a deck beyond the Euler limits (or upside down) at every t_f the solver may
    take has no landing; a start inside an obstacle's clearance has no feasible first sample."""
    for i, ob in enumerate(obstacles):
        d = float(np.linalg.norm(np.asarray(start.position_m) - np.asarray(ob.center_m)))
        if d <= ob.clearance_m:
            return (f"the start is inside obstacle {i} ({d:.3f} m from its centre, clearance {ob.clearance_m:.3f} m), "
                    f"expected it outside")
    t = t0_s + np.arange(T_BOUNDS_S[0], T_BOUNDS_S[1], 0.005)
    _, eul = platform_pose_series(motion, t)
    lim = np.asarray(vehicle.euler_limit_rad, float)
    ok = np.cos(eul[:, 0]) * np.cos(eul[:, 1]) > 0.0    # the vehicle must stay upright
    for j in range(2):
        if lim[j] < HALF_PI:
            ok &= np.abs(eul[:, j]) <= lim[j]
    if lim[2] < math.pi - 1e-6:
        ok &= np.abs(np.angle(np.exp(1j * eul[:, 2]))) <= lim[2]
    if ok.any():
        return None
    worst = ", ".join(f"{name} {np.min(np.abs(eul[:, j])):.3f} rad against a limit of {lim[j]:.3f}"
                      for j, name in enumerate(("roll", "pitch", "yaw"))
                      if lim[j] < (HALF_PI if j < 2 else math.pi - 1e-6) and np.min(np.abs(eul[:, j])) > lim[j])
    return (f"infeasible: the deck's attitude is beyond the vehicle's Euler limits at every touchdown time "
            f"{T_BOUNDS_S[0]:g}-{T_BOUNDS_S[1]:g} s (closest: {worst or 'upside down'})")


def t_bracket(t_guess_s: float) -> tuple[float, float]:
    lo = max(T_BOUNDS_S[0], T_BRACKET[0] * t_guess_s)
    hi = min(T_BOUNDS_S[1], max(T_BRACKET[1] * t_guess_s, T_BRACKET_MIN_S, 1.05 * lo))
    return lo, hi


def _end_rates(start: StartState, motion: PlatformMotion, t0_s: float, t_f_s: float):
    return start.body_rate_radps, platform_state(motion, t0_s + t_f_s).body_rate_radps


def pack_guess(nlp: LandingNlp, g: Guess, start: StartState, motion: PlatformMotion, t0_s: float) -> np.ndarray:
    return nlp.pack_w(g.t_f_s, g.position_m, g.velocity_mps, g.acceleration_mps2, g.yaw_rad,
                      end_rates_radps=_end_rates(start, motion, t0_s, g.t_f_s))


def _touches_obstacle(nlp: LandingNlp, sol: NlpSolution, obstacles: tuple[Obstacle, ...]) -> bool:
    """Whether a sample of the answer is within OBSTACLE_ACTIVE_M of a sphere's clearance: where
    none is, the spheres do not shape the answer and a path round their other side is a detour
    (10 of the bench's 15 scenarios with a sphere pass it by 9-55 cm)."""
    p = np.asarray(sol.w[1:]).reshape((NX, nlp.n), order="F")[0:3].T
    return any(np.min(np.linalg.norm(p - np.asarray(ob.center_m), axis=1)) - ob.clearance_m < OBSTACLE_ACTIVE_M
               for ob in obstacles)


def _bounded_solve(nlp: LandingNlp, params, w0, lam_x, lam_g, bounds, label, stages) -> tuple[NlpSolution, tuple]:
    """Solve; where the answer sits on the upper t_f bound, widen it and solve again warm."""
    sol = nlp.solve(params, w0, lam_x, lam_g, t_bounds_s=bounds)
    stages.append(f"{label}: {sol.iterations} it{'' if sol.success else ' ' + sol.status}")
    widen = 0
    while sol.success and sol.t_f_s > UPPER_ACTIVE * bounds[1] and bounds[1] < T_BOUNDS_S[1] and widen < MAX_WIDENINGS:
        widen += 1
        bounds = (bounds[0], min(T_BOUNDS_S[1], 2.0 * bounds[1]))
        sol = nlp.solve(params, sol.w, sol.lam_x, sol.lam_g, t_bounds_s=bounds)
        stages.append(f"{label}, t_f up to {bounds[1]:.2f} s: {sol.iterations} it")
    return sol, bounds


def staged_solve(nlp: LandingNlp, coarse: LandingNlp | None, start: StartState, motion: PlatformMotion, t0_s: float,
                 obstacles: tuple[Obstacle, ...], guess_at, polish: bool = True,
                 polish_scale: float | None = None, alternatives=()) -> StagedSolution:
    """Coarse (``coarse``, None: skipped) then fine then polish. ``guess_at(n)`` is the initial
    guess sampled at n points (the same path for both N). ``alternatives``: more such guesses
    (returning None where there is no other), solved at the coarse N too where the first coarse
    answer failed or touches a sphere; the one with the shortest coarse t_f goes on to N."""
    stages: list[str] = []
    its = 0
    params = nlp.pack_params(start, motion, t0_s, obstacles, regularisation_scale=REGULARISATION_SCALE)
    sol = None
    if coarse is not None:
        g = guess_at(coarse.n)
        bounds = t_bracket(g.t_f_s)
        pc = coarse.pack_params(start, motion, t0_s, obstacles, regularisation_scale=REGULARISATION_SCALE)
        csol, bounds = _bounded_solve(coarse, pc, pack_guess(coarse, g, start, motion, t0_s), None, None, bounds,
                                      f"N={coarse.n}", stages)
        its += csol.iterations
        shaped = not csol.success or _touches_obstacle(coarse, csol, obstacles)
        for j, alt in enumerate(alternatives if shaped else ()):
            ga = alt(coarse.n)
            if ga is None:
                continue
            asol, abounds = _bounded_solve(coarse, pc, pack_guess(coarse, ga, start, motion, t0_s), None, None,
                                           t_bracket(ga.t_f_s), f"N={coarse.n} from alternative {j + 1}", stages)
            its += asol.iterations
            if asol.success and (not csol.success or asol.t_f_s < csol.t_f_s):
                csol, bounds = asol, abounds
        if csol.success:
            w0, lx, lg = nlp.transfer(coarse, csol)
            # the fine problem is not the coarse one: let t_f move beyond the coarse bracket a little
            sol, _ = _bounded_solve(nlp, params, w0, lx, lg, (bounds[0], max(bounds[1], 1.5 * csol.t_f_s)),
                                    f"N={nlp.n} from N={coarse.n}", stages)
            its += sol.iterations
            if not sol.success:   # the same start without the coarse multipliers
                sol, _ = _bounded_solve(nlp, params, w0, None, None, bounds, f"N={nlp.n} from N={coarse.n}, cold", stages)
                its += sol.iterations
    if sol is None or not sol.success:
        g = guess_at(nlp.n)
        fsol, _ = _bounded_solve(nlp, params, pack_guess(nlp, g, start, motion, t0_s), None, None, t_bracket(g.t_f_s),
                                 f"N={nlp.n} from the guess", stages)
        its += fsol.iterations
        sol = fsol if sol is None or fsol.success or not sol.success else sol
    delta, polished = 0.0, False
    if polish and sol.success:
        p0 = nlp.with_regularisation(params, POLISH_SCALE if polish_scale is None else polish_scale)
        psol = nlp.solve(p0, sol.w, sol.lam_x, sol.lam_g, t_bounds_s=(T_BOUNDS_S[0], max(1.5 * sol.t_f_s, 1.0)),
                         polish=True)
        its += psol.iterations
        stages.append(f"polish: {psol.iterations} it{'' if psol.success else ' ' + psol.status}")
        # kept only when it solved and did not end later (a polish that wanders is no polish)
        if psol.success and psol.t_f_s <= sol.t_f_s + POLISH_SLACK_S:
            delta, polished = sol.t_f_s - psol.t_f_s, True
            sol = psol
    return StagedSolution(sol, its, tuple(stages), delta, polished)
