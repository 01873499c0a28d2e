"""A case's replans while its landing flies, as the flight's supervisor asks for them.

:class:`FlightReplans` is the closed loop's ``plans`` hook (sim.vehicle_closed_loop.fly_trajectory):
called at each tick of the plan's clock it returns the plan to fly then. Every
:data:`SUPERVISOR_PERIOD_S` it asks gcs.plan_policy.next_request what the flight would ask for; a
replan is solved at once on the case's Replanner (warm, from the rest of the plan flown:
planner.guess.tail_guess, held to the landing's approach: gcs.flight_logic.replan_approach_share),
against the same deck estimate (the flight fits none while the landing flies). Its answer comes
back after the dry run's latency model's time for its iterations (gcs.planner_worker.solve_charge_s,
so a case replans the same on any host): a plan that comes after its start is late and dropped, as
the flight drops it (Flight._accept); one on time takes over at its start. State lives in the
object (one per case); the decisions are the pure policy's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

from planner.scenario import PlatformMotion, StartState
from planner.trajectory import Trajectory

SUPERVISOR_PERIOD_S = 0.05    # gcs.flight.SUPERVISOR_PERIOD_S: the policy is asked this often


@dataclass(frozen=True)
class _Held:
    traj: Trajectory
    t0_s: float                       # its start, plan clock
    plan_id: int
    approach_t0_s: float | None       # where its approach constraints start to hold (plan clock)


@dataclass(frozen=True)
class ReplanCounts:
    asked: int
    taken_over: int                   # flown from their start
    late: int                         # solved after their start: dropped
    failed: int                       # not solved
    solve_wall_s: float               # wall seconds of every replan's solve


class FlightReplans:
    """The replans of one case (see the module's docstring). ``rp``: the planner.api.Replanner that
    solved ``first`` (its last solution is the warm start); ``motion``: the deck estimate the plans
    are asked with, t from the first plan's start; ``approach``: the problem's (None: none)."""

    def __init__(self, rp, first: Trajectory, motion: PlatformMotion, obstacles, approach, estimate_window_s: float,
                 cold_solve_s: float, policy=None):
        from gcs.plan_policy import RequestPolicy
        from planner.nlp import approach_first_sample
        self._rp, self._motion, self._obstacles, self._approach = rp, motion, tuple(obstacles), approach
        self._policy = policy if policy is not None else RequestPolicy()
        self._window_s, self._cold = estimate_window_s, (cold_solve_s,)
        a0 = None
        if approach is not None:
            a0 = float(first.t_s[min(approach_first_sample(len(first.t_s), approach), len(first.t_s) - 1)])
        self._flown = _Held(first, 0.0, 0, a0)
        self._pending: _Held | None = None
        self._answer: tuple[float, _Held | None, bool] | None = None   # (arrives at, plan or None, late)
        self._last_solved_id, self._next_id = 0, 1
        self._last_request_s = -math.inf
        self._next_supervise_s = 0.0
        self._replan_solves: list[float] = []
        self._asked = self._taken = self._late = self._failed = 0
        self._wall_s = 0.0

    @property
    def counts(self) -> ReplanCounts:
        return ReplanCounts(self._asked, self._taken, self._late, self._failed, self._wall_s)

    def __call__(self, t_s: float) -> tuple[Trajectory, float]:
        if self._answer is not None and t_s >= self._answer[0]:
            _, plan, late = self._answer
            self._answer = None
            if plan is not None and not late:
                self._pending = plan
        if self._pending is not None and t_s >= self._pending.t0_s:
            self._flown, self._pending = self._pending, None
            self._taken += 1
        if t_s >= self._next_supervise_s - 1e-9:
            self._next_supervise_s = t_s + SUPERVISOR_PERIOD_S
            self._supervise(t_s)
        return self._flown.traj, self._flown.t0_s

    def _supervise(self, t_s: float) -> None:
        from gcs.phase import Phase
        from gcs.plan_policy import HeldPlan, RequestKind, RequestState, next_request
        ns = lambda x: int(round(x * 1e9))  # noqa: E731 - the policy's clock is integer ns
        held = lambda h: None if h is None else HeldPlan(ns(h.t0_s), h.traj.t_f_s)  # noqa: E731
        st = RequestState(Phase.EXECUTE, ns(t_s), self._last_request_s, self._window_s, False,
                          self._answer is not None, True, held(self._pending), held(self._flown),
                          self._cold, (), tuple(self._replan_solves))
        ask = next_request(self._policy, st)
        if ask is None or ask.kind != RequestKind.REPLAN:
            return
        self._last_request_s = t_s
        self._replan(t_s, self._pending if ask.on_pending else self._flown, ask.t0_ns * 1e-9, ask.t_plan_s)

    def _replan(self, t_s: float, plan: _Held, t0_s: float, t_plan_s: float) -> None:
        from controller.tracking import TrajectorySampler
        from gcs.flight_logic import replan_approach_share, start_on_plan
        from gcs.planner_worker import solve_charge_s
        from planner.guess import tail_guess
        from planner.nlp import approach_first_sample
        tr = plan.traj
        start: StartState = start_on_plan(TrajectorySampler(tr), t_plan_s)
        ns = lambda x: int(round(x * 1e9))  # noqa: E731
        share = replan_approach_share(ns(plan.t0_s), tr.t_f_s, None if plan.approach_t0_s is None else ns(plan.approach_t0_s),
                                      ns(t0_s), self._approach)
        guess = tail_guess(tr.position_m, tr.velocity_mps, tr.acceleration_mps2, tr.euler_rad[:, 2], tr.t_s, t_plan_s,
                           len(tr.t_s))
        rid, self._next_id = self._next_id, self._next_id + 1
        self._asked += 1
        it0, wall0 = self._rp.nlp.iterations_total, time.perf_counter()
        sol, traj, _, _ = self._rp.replan(start, self._motion.shifted(t0_s), 0.0, self._obstacles,
                                          allow_warm=self._last_solved_id == plan.plan_id, approach_share=share,
                                          guess=guess)
        self._wall_s += time.perf_counter() - wall0
        charge_s = solve_charge_s(self._rp.nlp.iterations_total - it0, len(self._rp.nlp.lbx))
        arrives_s = t_s + charge_s
        if not sol.success:
            self._failed += 1
            self._answer = (arrives_s, None, False)
            return
        self._last_solved_id = rid
        self._replan_solves.append(charge_s)
        late = bool(arrives_s >= t0_s)
        self._late += int(late)
        a0 = None
        if self._approach is not None:
            ap = self._approach if share is None else replace(self._approach, share=share)
            a0 = t0_s + float(traj.t_s[min(approach_first_sample(len(traj.t_s), ap), len(traj.t_s) - 1)])
        self._answer = (arrives_s, _Held(traj, t0_s, rid, a0), late)
