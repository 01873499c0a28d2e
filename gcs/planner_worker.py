"""The planner in its own process, so that a solve never delays a setpoint (DESIGN "Timing").

:class:`PlannerWorker` starts a 'spawn' process (a fresh interpreter: no fork of the threads and
sockets of the ground station) that compiles one NLP and answers :class:`PlanRequest` s with
:class:`PlanAnswer` s through two queues, warm-starting each solve from the previous one
(planner.api.Replanner). Requests are answered in order; :meth:`PlannerWorker.poll` never blocks.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import time
from dataclasses import dataclass

from planner.scenario import Approach, Obstacle, PlatformMotion, StartState, Vehicle
from planner.trajectory import Trajectory


@dataclass(frozen=True)
class PlanRequest:
    id: int
    start: StartState
    motion: PlatformMotion       # t measured from the plan's start (t0_s = 0 in the NLP's terms)
    t0_mono_ns: int              # the monotonic instant the plan's t = 0 stands for
    obstacles: tuple[Obstacle, ...] = ()


@dataclass(frozen=True)
class PlanAnswer:
    id: int
    t0_mono_ns: int
    solved: bool
    status: str
    solve_time_s: float
    warm: bool
    trajectory: Trajectory | None


def _serve(requests, answers, vehicle: Vehicle, n: int, motion_like: PlatformMotion, n_obstacles: int,
           approach: Approach | None) -> None:
    try:
        from planner.api import Replanner
        rp = Replanner(vehicle, n, motion_like, n_obstacles, approach=approach)
        answers.put(("ready", rp.build_time_s))
    except Exception as exc:   # a solver that cannot be built: tell the flight, which fails safe
        answers.put(("error", f"{type(exc).__name__}: {exc}"))
        return
    while True:
        req = requests.get()
        if req is None:
            return
        try:
            sol, traj, secs, warm = rp.replan(req.start, req.motion, 0.0, req.obstacles)
            answers.put(PlanAnswer(req.id, req.t0_mono_ns, sol.success, "solved" if sol.success else sol.status,
                                   secs, warm, traj if sol.success else None))
        except Exception as exc:
            answers.put(PlanAnswer(req.id, req.t0_mono_ns, False, f"{type(exc).__name__}: {exc}", 0.0, False, None))


class PlannerWorker:
    """One planner process for one NLP structure (vehicle, N, deck-motion structure, obstacles)."""

    def __init__(self, vehicle: Vehicle, n: int, motion_like: PlatformMotion, n_obstacles: int = 0,
                 approach: Approach | None = None):
        ctx = mp.get_context("spawn")
        self._requests = ctx.Queue()
        self._answers = ctx.Queue()
        self._proc = ctx.Process(target=_serve, name="planner", daemon=True,
                                 args=(self._requests, self._answers, vehicle, n, motion_like, n_obstacles, approach))
        self.ready = False
        self.error: str | None = None
        self.build_time_s: float | None = None
        self.in_flight = 0

    def start(self) -> "PlannerWorker":
        self._proc.start()
        return self

    def wait_ready(self, timeout_s: float) -> bool:
        """Block (before the flight loop starts) until the solver is compiled, bounded by timeout_s."""
        t_end = time.monotonic() + timeout_s
        while not self.ready and self.error is None and time.monotonic() < t_end and self.alive:
            self.poll()
            time.sleep(0.02)
        return self.ready

    def submit(self, req: PlanRequest) -> None:
        self.in_flight += 1
        self._requests.put(req)

    def poll(self) -> list[PlanAnswer]:
        """Answers that have arrived (never blocks)."""
        out = []
        while True:
            try:
                item = self._answers.get_nowait()
            except queue.Empty:
                break
            if isinstance(item, tuple):
                kind, val = item
                if kind == "ready":
                    self.ready, self.build_time_s = True, float(val)
                else:
                    self.error = str(val)
                continue
            self.in_flight -= 1
            out.append(item)
        return out

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def close(self, timeout_s: float = 3.0) -> None:
        try:
            self._requests.put(None)
        except (OSError, ValueError):
            pass
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout_s)
        for q in (self._requests, self._answers):
            q.cancel_join_thread()
            q.close()
