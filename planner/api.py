"""What the rest of the project calls: plan a landing, and re-plan it warm in flight.

``plan(scenario)`` builds (or reuses) the compiled NLP for the scenario's structure, makes the
initial guess, solves, exports the trajectory with u* (eq. 19) and checks it independently
(:mod:`planner.check`). :class:`Replanner` keeps one compiled NLP and the previous solution with
its multipliers, for replanning at intervals (start state, deck motion and clock offset change).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from frames import quat_to_euler
from planner.check import PlanCheck, check_plan
from planner.guess import Guess, bends_round_obstacles, default_guesses, polynomial_guess, random_guess
from planner.nlp import LandingNlp, NlpKey, NlpSolution, SolverOptions, approach_first_sample
from planner.staged import COARSE_N, COARSE_TOL, REGULARISATION_SCALE, infeasibility_reason, staged_solve
from planner.scenario import Approach, Obstacle, PlatformMotion, Scenario, StartState, Vehicle
from planner.trajectory import Trajectory

_CACHE: dict[tuple, LandingNlp] = {}


@dataclass(frozen=True)
class PlanResult:
    status: str                 # "solved", or why not
    t_f_s: float
    solve_time_s: float         # wall time of guess + solve(s), without building the solver
    build_time_s: float         # 0 when the compiled solver was reused
    iterations: int             # IPOPT iterations of the kept solve
    segments: int
    trajectory: Trajectory | None     # None: refused before a solve (status says why)
    check: PlanCheck | None
    ipopt_status: str
    starts: int = 1             # initial guesses tried
    starts_converged: int = 1   # of which IPOPT converged
    solution: NlpSolution | None = None
    # the polish stage (regularisers off, warm from the regularised answer): how much it took off t_f
    # (s; 0 when it did not run or was not kept), and whether it was kept
    polish_delta_t_f_s: float = 0.0
    polished: bool = False
    stages: tuple[str, ...] = ()   # what the solve went through, e.g. ("coarse N=25 28 it", "N=80 14 it", "polish 6 it")

    @property
    def deck_clearance(self) -> bool:
        """Whether the plan keeps the approach's deck clearance (Approach.clearance_radius_m)."""
        return self.solution is not None and self.solution.clearance

    @property
    def solved(self) -> bool:
        return self.status == "solved"

    def summary(self) -> dict:
        """The JSON contract of `land plan --json` (see docs/planner.md)."""
        c = self.check
        if c is None:   # refused before a solve: no plan to report on
            return {"status": self.status, "t_f_s": None, "solve_time_s": self.solve_time_s,
                    "build_time_s": self.build_time_s, "iterations": 0, "segments": self.segments,
                    "starts": self.starts, "starts_converged": 0, "ipopt_status": self.ipopt_status,
                    "polished": False, "polish_delta_t_f_s": 0.0, "t_f_before_polish_s": None,
                    "polish_ran": False, "stages": []}
        return {
            "status": self.status, "t_f_s": self.t_f_s, "solve_time_s": self.solve_time_s,
            "build_time_s": self.build_time_s, "iterations": self.iterations, "segments": self.segments,
            "max_violation": c.max_violation, "min_obstacle_clearance_m": c.min_obstacle_clearance_m,
            "terminal_position_error_m": c.terminal_position_error_m,
            "terminal_velocity_error_mps": c.terminal_velocity_error_mps,
            "terminal_attitude_error_rad": c.terminal_attitude_error_rad,
            "terminal_body_rate_error_radps": c.terminal_body_rate_error_radps,
            "open_loop_position_drift_m": c.open_loop_position_drift_m,
            "open_loop_attitude_drift_rad": c.open_loop_attitude_drift_rad,
            "violations": c.violations, "starts": self.starts, "starts_converged": self.starts_converged,
            "ipopt_status": self.ipopt_status, "deck_clearance": self.deck_clearance,
            "polished": self.polished, "polish_delta_t_f_s": self.polish_delta_t_f_s,
            "t_f_before_polish_s": self.t_f_s + self.polish_delta_t_f_s,
            "polish_ran": any(x.startswith("polish") for x in self.stages),
            "stages": list(self.stages),
        }


def compiled_nlp(vehicle: Vehicle, n: int, motion: PlatformMotion, n_obstacles: int,
                 options: SolverOptions = SolverOptions(), approach: Approach | None = None,
                 solvers: tuple[str, ...] = ("cold", "warm")) -> tuple[LandingNlp, float]:
    """The compiled NLP for this structure (built once per process) with the IPOPT instances
    ``solvers`` ready (LandingNlp.solver), and the seconds building took now."""
    key = NlpKey(vehicle, n, motion.structure(), n_obstacles, approach)
    cache_key = (key, options.tol, options.max_iter, options.max_wall_time_s, options.cpu_time_limit,
                 options.model_s_per_iteration_variable,
                 options.spin_regularisation, options.mu_strategy,
                 tuple(sorted(options.ipopt.items())))
    t = time.perf_counter()
    nlp = _CACHE.get(cache_key)
    if nlp is None:
        nlp = _CACHE[cache_key] = LandingNlp(key, options, solvers=())
    for kind in solvers:
        nlp.solver(kind)
    return nlp, time.perf_counter() - t


def solution_trajectory(nlp: LandingNlp, sol: NlpSolution) -> Trajectory:
    u = nlp.unpack(sol.w, sol.params)
    n = nlp.n
    t = np.linspace(0.0, u["t_f_s"], n)
    euler = np.array([quat_to_euler(q) for q in u["q"]])
    return Trajectory(t, u["p"], u["v"], u["a"], euler, u["body_rate"], u["thrust_n"], u["torque"])


def _w0(nlp: LandingNlp, g: Guess) -> np.ndarray:
    return nlp.pack_w(g.t_f_s, g.position_m, g.velocity_mps, g.acceleration_mps2, g.yaw_rad)


def solve_clock(nlp: LandingNlp):
    """The clock a solve's time bounds are read on (s): under a time model
    (SolverOptions.model_s_per_iteration_variable) the iterations so far x variables x its figure;
    else the thread's CPU time where the options bound CPU time, else the wall clock."""
    k = nlp.options.model_s_per_iteration_variable
    if k is not None:
        return lambda: nlp.iterations_total * nlp.n_w * k
    return time.thread_time if nlp.options.cpu_time_limit else time.perf_counter


def solve_cold(nlp: LandingNlp, params: np.ndarray, w0: np.ndarray, approach_from: int | None = None,
               stage_until: float = float("inf")) -> NlpSolution:
    """A cold solve from w0: without the approach's deck clearance, then with it warm from that
    answer when the first came before ``stage_until`` (on :func:`solve_clock`); the first answer is
    kept when the second does not solve (``NlpSolution.clearance`` says which it is, and
    ``clearance_skipped`` that the second was not tried for want of time).

    Why two: the guesses' attitude follows their acceleration, not the deck's, and from them the
    clearance can stall IPOPT; warm from the plan without it the clearance solves in a few
    iterations, or is found locally infeasible (a steep deck within the sink-rate bound and the
    cone), and the plan without it is kept."""
    first = nlp.solve(params, w0, approach_from=approach_from, clearance=False)
    if not nlp.has_clearance or not first.success:
        return first
    if solve_clock(nlp)() > stage_until:
        return replace(first, clearance_skipped=True)
    second = nlp.solve(params, first.w, first.lam_x, first.lam_g, approach_from=approach_from, clearance=True)
    kept = second if second.success else first
    return replace(kept, iterations=first.iterations + second.iterations,
                   solve_time_s=first.solve_time_s + second.solve_time_s)


def _checked_scenario(scenario: Scenario, sol: NlpSolution) -> Scenario:
    """The scenario as the plan kept it: without the deck clearance when the plan is without it."""
    ap = scenario.planner.approach
    if ap is None or ap.clearance_radius_m is None or sol.clearance:
        return scenario
    return replace(scenario, planner=replace(scenario.planner, approach=replace(ap, clearance_radius_m=None)))


# A plan is "solved" only if the independent check (planner.check) finds every bound, the start and
# the touchdown state within this (in each constraint's own unit: N, N m, rad, m, m/s): IPOPT's
# own tolerance is on the scaled rows, and the check is what a user reads.
CHECK_TOLERANCE = 1e-4


def _unsolved(scenario: Scenario, n: int, reason: str, solve_s: float, build_s: float) -> PlanResult:
    """A result with no trajectory: the problem was refused before a solve (``reason``)."""
    return PlanResult(reason, float("nan"), solve_s, build_s, 0, n, None, None, "not run", 0, 0, None)


def plan(scenario: Scenario, segments: int | None = None, *, seed: int | None = None, starts: int = 1,
         t0_s: float = 0.0, start: StartState | None = None, options: SolverOptions = SolverOptions(),
         on_progress=None, method: str = "auto", polish: bool = False, polish_scale: float | None = None) -> PlanResult:
    """Time-optimal landing for a scenario.

    ``seed`` None: the default initial guess (the shortest feasible quintic, :mod:`planner.guess`);
    with a seed, the paper's randomised guesses, ``starts`` of them, the best converged one kept.
    ``on_progress(text)`` is told what is happening (for a progress display).
    ``method``: "staged" (coarse N=25, then N, optionally a polish: :mod:`planner.staged`), "single" (one
    solve at N from the guess, t_f in T_BOUNDS_S: the solve before the staged one), "auto" (staged
    without a touchdown approach; single with one, the path ``land fly``'s plans were tuned on).
    ``polish``: the staged solve's last stage (regularisers off, at most POLISH_MAX_ITER iterations,
    kept only if it converged and ended no later). Off by default: with the main stages'
    regularisers at a tenth it moves t_f by well under a per cent (docs/planner.md).
    """
    if method not in ("auto", "staged", "single"):
        raise ValueError(f"plan: method {method!r}, expected 'auto', 'staged' or 'single'")
    n = segments or scenario.planner.segments
    start = scenario.start if start is None else start
    say = on_progress or (lambda text: None)
    approach = scenario.planner.approach
    staged = method == "staged" or (method == "auto" and approach is None)
    t_start = time.perf_counter()
    reason = infeasibility_reason(scenario.vehicle, start, scenario.platform, t0_s, scenario.obstacles)
    if reason is not None:
        return _unsolved(scenario, n, reason, time.perf_counter() - t_start, 0.0)
    say(f"building the NLP (N={n})")
    # the staged solve: N=25 cold, then N warm and the polish; the other instances (a fallback cold
    # solve at N, a widened coarse one) are built if needed, inside the solve's time
    use_coarse = staged and n > COARSE_N
    kinds = ("cold", "warm") if not staged else ("warm",) + (("polish",) if polish else ()) + (() if use_coarse else ("cold",))
    nlp, build_s = compiled_nlp(scenario.vehicle, n, scenario.platform, len(scenario.obstacles), options, approach, kinds)
    coarse = None
    if use_coarse:
        coarse, b = compiled_nlp(scenario.vehicle, COARSE_N, scenario.platform, len(scenario.obstacles),
                                 replace(options, tol=max(options.tol, COARSE_TOL)), approach, ("cold",))
        build_s += b
    params = nlp.pack_params(start, scenario.platform, t0_s, scenario.obstacles)
    t_start = time.perf_counter()
    t_bound = solve_clock(nlp)()      # the solve's bounds are read on this clock (a model's, CPU or wall)
    rng = None if seed is None else np.random.default_rng(seed)
    if rng is None:
        count, until_solved = (1 if staged else None), True
    else:
        count, until_solved = max(1, starts), False

    def guesses():
        if rng is None and not staged:
            # in turn, each only if the one before did not converge (planner.guess.default_guesses)
            yield from ((lambda m, g=g: g) for g in default_guesses(scenario.vehicle, start, scenario.platform, t0_s,
                                                                   scenario.obstacles, n, approach))
            return
        for _ in range(count):
            if rng is None:
                yield lambda m: polynomial_guess(scenario.vehicle, start, scenario.platform, t0_s, scenario.obstacles,
                                                 m, approach=approach)
            else:
                # a seed per start from the plan's seed: the same random path at every N of the staged solve
                sub = int(rng.integers(2 ** 62))
                yield lambda m, sub=sub: random_guess(scenario.vehicle, start, scenario.platform, t0_s,
                                                      scenario.obstacles, m, np.random.default_rng(sub), approach)

    def far_side_guesses():
        """The default guess round the other side of the spheres it meets, where it meets one: on
        generated-2026-35 (bench seed) the near side ended 1.8 % above the far side's 0.8891 s."""
        if not scenario.obstacles:
            return ()

        def far(m):   # None: it meets none (then it is the default guess)
            g = polynomial_guess(scenario.vehicle, start, scenario.platform, t0_s, scenario.obstacles, m,
                                 approach=approach, far_side=True)
            return g if bends_round_obstacles(start, scenario.platform, t0_s, scenario.obstacles, g.t_f_s) else None
        return (far,)

    best, best_staged, converged, tried = None, None, 0, 0
    for guess_at in guesses():
        tried += 1
        say(f"solving from guess {tried}" + ("" if until_solved else f"/{count}"))
        if staged:
            st = staged_solve(nlp, coarse, start, scenario.platform, t0_s, scenario.obstacles, guess_at, polish,
                              polish_scale, alternatives=far_side_guesses() if rng is None else ())
            sol = replace(st.sol, iterations=st.iterations)
        else:
            g = guess_at(n)
            st = None
            # the clearance stage only while no more than one solve's wall-time bound has gone
            sol = solve_cold(nlp, params, _w0(nlp, g), stage_until=t_bound + options.max_wall_time_s)
        if sol.success:
            converged += 1
        if best is None or (sol.success and (not best.success or sol.t_f_s < best.t_f_s)):
            best, best_staged = sol, st
        if until_solved and sol.success:
            break
    solve_s = time.perf_counter() - t_start
    say("checking the plan")
    traj = solution_trajectory(nlp, best)
    chk = check_plan(traj, _checked_scenario(scenario, best), t0_s, start)
    status = "solved" if best.success else f"not solved: IPOPT {best.status}"
    if best.success and chk.max_violation > CHECK_TOLERANCE:
        name = max(chk.violations, key=chk.violations.get)
        status = f"not solved: the check found {name} off by {chk.violations[name]:.2e} (tolerance {CHECK_TOLERANCE:g})"
    extra = {} if best_staged is None else {"polish_delta_t_f_s": best_staged.polish_delta_t_f_s,
                                            "polished": best_staged.polished, "stages": best_staged.stages}
    return PlanResult(status, best.t_f_s, solve_s, build_s, best.iterations, n, traj, chk, best.status,
                      tried, converged, best, **extra)


class Replanner:
    """Warm re-solves of one compiled NLP: what replanning in flight calls.

    Each :meth:`replan` starts from the previous solution and its multipliers; if that fails it
    falls back to a cold solve from the default guesses, so a replan never returns a worse answer
    than planning from scratch would. A replan given the rest of the plan in flight as its guess
    is solved once from it (see :meth:`replan`).
    """

    def __init__(self, vehicle: Vehicle, n: int, motion_structure_like: PlatformMotion, n_obstacles: int,
                 options: SolverOptions = SolverOptions(), approach: Approach | None = None,
                 clearance_stage_s: float | None = None):
        """``clearance_stage_s``: a cold solve's clearance stage (solve_cold) only while no more
        than this has gone since the replan began (s; None: one solve's wall-time bound)."""
        self.nlp, self.build_time_s = compiled_nlp(vehicle, n, motion_structure_like, n_obstacles, options, approach,
                                                   ("cold", "warm", "replan"))
        self.vehicle = vehicle
        self.approach = approach
        self.clearance_stage_s = options.max_wall_time_s if clearance_stage_s is None else float(clearance_stage_s)
        self.last: NlpSolution | None = None
        # the last cold solve had no time left for the clearance stage (replan): a refresh owes it
        self.clearance_owed = False

    def replan(self, start: StartState, motion: PlatformMotion, t0_s: float,
               obstacles: tuple[Obstacle, ...] = (), allow_warm: bool = True,
               approach_share: float | None = None, guess: Guess | None = None) -> tuple[NlpSolution, Trajectory, float, bool]:
        """(solution, trajectory, wall seconds, warm) for a start state and the deck clock at t0_s.
        ``allow_warm=False`` solves from the default guess (a previous plan for another deck phase
        can be a worse start than the guess). ``approach_share``: the approach holds over this last
        share of the plan's samples (None: the compiled ``Approach.share``); a replan from inside
        the landing's approach keeps it from its own start. ``guess``: the rest of the plan being
        flown (planner.guess.tail_guess), solved once with the last multipliers and nothing else
        tried: warm-started from the last solution instead, a replan from inside a landing can
        converge to a plan much longer than what was left (bench/bench_replan.py)."""
        params = self.nlp.pack_params(start, motion, t0_s, obstacles)
        if self.last is not None:
            # the regularisers' weights of the plan warm-started from (a staged plan's are a tenth of
            # the options'): the same problem, or its multipliers are a start for another one
            # (several times the iterations); after a polished plan (none) the staged
            # solve's (without them the problem is degenerate, planner.staged)
            w = self.last.params[-5:]
            params[-5:] = w if np.any(w) else self.nlp.with_regularisation(params, REGULARISATION_SCALE)[-5:]
        approach, k0 = self.approach, None
        if approach is not None and approach_share is not None:
            approach = replace(approach, share=min(1.0, max(0.0, float(approach_share))))
            k0 = approach_first_sample(self.nlp.n, approach)
        clock = solve_clock(self.nlp)
        t = clock()
        sol, warm = None, False
        if guess is not None:
            # one solve only, warm on the replan instance (at most REPLAN_MAX_ITER iterations): a
            # replan that does not converge from the rest of the plan is not worth waiting for (the
            # flight keeps flying that plan), and cold fallbacks take seconds;
            # with the deck clearance as the plan flown kept it: the rest of a plan without it is
            # no start for a problem with it
            lam = (self.last.lam_x, self.last.lam_g) if self.last is not None and allow_warm else (None, None)
            clear = self.last.clearance if self.last is not None else True
            if lam[0] is None and clear:
                sol = solve_cold(self.nlp, params, _w0(self.nlp, guess), approach_from=k0)
            else:
                sol = self.nlp.solve(params, _w0(self.nlp, guess), *lam, approach_from=k0, clearance=clear,
                                     replan=lam[0] is not None)
            warm = sol.success and lam[0] is not None
        elif self.last is not None and allow_warm:
            sol = self.nlp.solve(params, self.last.w, self.last.lam_x, self.last.lam_g, approach_from=k0,
                                 clearance=self.last.clearance)
            warm = sol.success
            if sol.success and not sol.clearance and self.clearance_owed \
                    and clock() < t + self.nlp.options.max_wall_time_s:
                # the cold solve had no time left for the clearance (solve_cold): the next refresh
                # tries it, warm from its own answer, once: where it is locally infeasible every
                # refresh would spend seconds finding that again
                self.clearance_owed = False
                up = self.nlp.solve(params, sol.w, sol.lam_x, sol.lam_g, approach_from=k0, clearance=True)
                if up.success:
                    sol = up
        if guess is None and (sol is None or not sol.success):
            for g in default_guesses(self.vehicle, start, motion, t0_s, obstacles, self.nlp.n, approach):
                sol = solve_cold(self.nlp, params, _w0(self.nlp, g), approach_from=k0,
                                 stage_until=t + self.clearance_stage_s)
                if sol.success:
                    self.clearance_owed = sol.clearance_skipped
                    break
        elapsed = clock() - t
        if sol.success:
            self.last = sol
        return sol, solution_trajectory(self.nlp, sol), elapsed, warm
