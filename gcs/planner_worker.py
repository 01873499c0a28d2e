"""The planner in its own process, so that a solve never delays a setpoint (DESIGN "Timing").

:class:`PlannerWorker` starts a 'spawn' process (a fresh interpreter: no fork of the threads and
sockets of the ground station) that compiles one NLP and answers :class:`PlanRequest` s with
:class:`PlanAnswer` s through two channels (timebase.channel), warm-starting each solve from the previous one
(planner.api.Replanner). Requests are answered in order; :meth:`PlannerWorker.poll` never blocks.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import queue
import time
from dataclasses import dataclass

from planner.guess import Guess
from planner.scenario import Approach, Obstacle, PlatformMotion, StartState, Vehicle
from planner.trajectory import Trajectory
import timebase
from timebase import faults
from timebase.channel import Channel, ChannelError
from timebase.lifetime import end_with_parent

# The dry run's stated model of the planner's latency (timebase.computing's charge, in lockstep):
# what the work costs on a core of its own of a quiet 2-core host, so that a replan is as late in
# every dry run as in a flight and the run does not depend on how busy the host was. Per solve,
# SOLVE_OVERHEAD_S + iterations x variables x SOLVE_S_PER_ITERATION_VARIABLE; bench_lockstep
# measures the CPU time against it.
SOLVE_S_PER_ITERATION_VARIABLE = 5.0e-6
SOLVE_OVERHEAD_S = 0.02
BUILD_S = 1.5                    # compiling one NLP (casadi + IPOPT set-up)
FIT_S_PER_SAMPLE = 1.0e-4        # the deck-motion fit, per pose of its window
FIT_OVERHEAD_S = 0.01
SOLVE_HOLD_S = 13.0              # CPU seconds of one request (2 guesses x 6 s + 1) before a stuck solve lets the clock move


def _off_grid(seconds: float) -> float:
    """Up to the next whole ms, plus 0.5 ms: an answer never lands on an instant of the loops that
    read it (10 ms and 50 ms grids from the request's instant), where it would race them."""
    return math.ceil(seconds * 1e3) * 1e-3 + 0.0005


def solve_charge_s(iterations: int, variables: int) -> float:
    """The model's latency of a request that took ``iterations`` IPOPT iterations over an NLP of
    ``variables`` decision variables (s)."""
    return _off_grid(SOLVE_OVERHEAD_S + max(0, iterations) * variables * SOLVE_S_PER_ITERATION_VARIABLE)


def fit_charge_s(samples: int) -> float:
    """The model's latency of a deck-motion fit over ``samples`` poses (s)."""
    return _off_grid(FIT_OVERHEAD_S + samples * FIT_S_PER_SAMPLE)


@dataclass(frozen=True)
class PlanRequest:
    id: int
    start: StartState
    motion: PlatformMotion       # t measured from the plan's start (t0_s = 0 in the NLP's terms)
    t0_mono_ns: int              # the monotonic instant the plan's t = 0 stands for
    obstacles: tuple[Obstacle, ...] = ()
    warm: bool = True            # warm-start from the previous solution (a replan of the same flight)
    approach_share: float | None = None   # the approach over this last share of the plan (None: Approach.share)
    guess: Guess | None = None   # the rest of the plan flown (planner.guess.tail_guess), for a replan


@dataclass(frozen=True)
class PlanAnswer:
    id: int
    t0_mono_ns: int
    solved: bool
    status: str
    solve_time_s: float
    warm: bool
    trajectory: Trajectory | None
    deck_clearance: bool = False   # the plan keeps the approach's rotor clearance (planner.api.solve_cold)
    iterations: int = 0            # IPOPT iterations of every solve of the request
    measured_s: float = float("nan")   # the solve's own time (CPU in lockstep), beside solve_time_s (the model's there)


PARENT_WATCH_S = 0.1     # a worker whose parent is gone exits within this (host time)


def _exit_with_parent(parent_pid: int) -> None:
    """End this worker as soon as the process that started it is gone, however it died (a SIGKILL
    runs no clean-up there): a thread that looks at the parent pid, on the host's clock, and ends
    the process at once (a solve inside IPOPT would not answer SIGTERM)."""
    import threading
    import time as _time

    def watch():
        while os.getppid() == parent_pid:
            _time.sleep(PARENT_WATCH_S)
        os._exit(0)

    # the kernel's SIGKILL first (a thread cannot run while a solver build holds the GIL); the watch
    # where the kernel does not take it. The flight starts its workers from the main thread and its
    # supervisor, which both live as long as the workers should (timebase.lifetime)
    end_with_parent(parent_pid)
    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _background() -> None:
    """Lower this process's CPU priority: a solve may take a whole core for seconds, and the loop,
    mocap and (in a dry run) the emulators must win the CPU over it (seen on 2 cores: mocap frames
    starved for 0.2 s during a cold solve, which is the mocap-stale failsafe). Not on a lockstep
    clock: there the world waits for the solve whatever its priority, and at nice 10 beside other
    work (a test suite's other dry runs) the whole world waits on the process the host serves last."""
    import os
    if timebase.clock().lockstep:
        return
    try:
        os.nice(10)
    except (AttributeError, OSError):
        pass


def flight_solver_options(modelled: bool | None = None):
    """The IPOPT bounds of the flight's planner: 1000 iterations, 6 s per solve.

    Flyable problems from a cold guess take a few hundred IPOPT iterations at N=100, so the bound
    leaves room above that; a plan that comes after seconds is no use in flight, so the time bound
    is short (IPOPT's default would hold the hover a minute on a degenerate warm start).

    ``modelled``: the 6 s are the latency model's (the iterations it charges 6 s for), so a solve
    stops where it would on any host; else wall time, as in a real flight. None: modelled on a
    lockstep clock (a dry run), wall time on the host's."""
    from planner.nlp import SolverOptions
    if modelled is None:
        modelled = timebase.clock().lockstep
    # MUMPS' AMF ordering, not AMD (SolverOptions' default): where a cold flyable solve wanders (an
    # ill-conditioned KKT, pivots delayed) AMD's factors fill in and each iteration costs 4-8 x more;
    # on the solves that converge the two cost the same (bench.bench_ordering). And MUMPS' scaling
    # on (IPOPT's defaults, off in SolverOptions): without it such a solve's pivots were delayed until
    # MUMPS' workspace grew 1000-fold and an iteration took a second, so a plan ran into the CPU guard
    # (bench.bench_scaling)
    ipopt = {**SolverOptions().ipopt, "ipopt.mumps_pivot_order": 2, "ipopt.mumps_scaling": 77,
             "ipopt.mumps_permuting_scaling": 7}
    return SolverOptions(max_iter=1000, max_wall_time_s=6.0, cpu_time_limit=modelled, ipopt=ipopt,
                         model_s_per_iteration_variable=SOLVE_S_PER_ITERATION_VARIABLE if modelled else None)


def _serve(requests, answers, joined, parent_pid: int, vehicle: Vehicle, n: int, motion_like: PlatformMotion,
           n_obstacles: int, approach: Approach | None, solve_hold_s: float = SOLVE_HOLD_S) -> None:
    _exit_with_parent(parent_pid)
    faults.arm()
    _background()
    # on a lockstep clock a solve takes the model's simulated time (timebase.computing's charge)
    timebase.enroll("planner")
    joined.set()
    lockstep = timebase.clock().lockstep
    try:
        from planner.api import Replanner
        with timebase.computing("build", hold_s=solve_hold_s) as work:
            rp = Replanner(vehicle, n, motion_like, n_obstacles, flight_solver_options(), approach=approach)
            work.charge_s = _off_grid(BUILD_S)
        answers.put(("ready", work.charge_s if lockstep else rp.build_time_s))
    except Exception as exc:   # a solver that cannot be built: tell the flight, which fails safe
        answers.put(("error", f"{type(exc).__name__}: {exc}"))
        return
    variables = len(rp.nlp.lbx)
    while True:
        try:
            req = requests.get()
        except ChannelError as exc:     # a request with altered bytes: say so and end (the flight fails safe)
            answers.put(("error", f"planner request channel: {exc}"))
            return
        if req is None:
            return
        try:
            with timebase.computing("solve", hold_s=solve_hold_s) as work:
                it0, cpu0 = rp.nlp.iterations_total, time.thread_time()
                sol, traj, secs, warm = rp.replan(req.start, req.motion, 0.0, req.obstacles, allow_warm=req.warm,
                                                  approach_share=req.approach_share, guess=req.guess)
                work.charge_s = solve_charge_s(rp.nlp.iterations_total - it0, variables)
            iterations = rp.nlp.iterations_total - it0
            measured = time.thread_time() - cpu0 if lockstep else secs
            if lockstep:
                secs = work.charge_s
            answers.put(PlanAnswer(req.id, req.t0_mono_ns, sol.success, "solved" if sol.success else sol.status,
                                   secs, warm, traj if sol.success else None, sol.success and sol.clearance,
                                   iterations, measured))
        except Exception as exc:
            answers.put(PlanAnswer(req.id, req.t0_mono_ns, False, f"{type(exc).__name__}: {exc}", 0.0, False, None))


_ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class _Worker:
    """A 'spawn' process serving requests from a channel (None ends it), answering through another.
    In lockstep, starting it keeps the clock still until the process has joined it."""

    _proc: mp.Process
    _requests: Channel
    _answers: Channel
    _joined: object     # a multiprocessing Event: the process has joined the clock

    def _start_process(self) -> None:
        # one thread of BLAS/OpenMP in the worker: threaded reductions sum in another order each run
        # (a dry run's solves then differ in their last bits and their iterations), and on two cores
        # a solve's threads would take the loop's core
        saved = {k: os.environ.get(k) for k in _ONE_THREAD}
        os.environ.update(_ONE_THREAD)
        try:
            self._proc.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        timebase.hold_until(lambda: self._joined.is_set() or not self._proc.is_alive(), 60.0)

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def _respawn(self) -> None:
        """Kill the process, drop its channels and start a fresh one (``_make`` builds it)."""
        self._proc.kill()
        timebase.join(self._proc, 2.0)
        for q in (self._requests, self._answers):
            q.close()
        self._make()
        self.restarts += 1
        self._start_process()

    def close(self, timeout_s: float = 3.0) -> None:
        try:
            self._requests.put(None)
        except (OSError, ValueError):
            pass
        timebase.join(self._proc, timeout_s)
        if self._proc.is_alive():
            self._proc.terminate()
            timebase.join(self._proc, timeout_s)
        for q in (self._requests, self._answers):
            q.close()


class PlannerWorker(_Worker):
    """One planner process for one NLP structure (vehicle, N, deck-motion structure, obstacles)."""

    def __init__(self, vehicle: Vehicle, n: int, motion_like: PlatformMotion, n_obstacles: int = 0,
                 approach: Approach | None = None, solve_hold_s: float = SOLVE_HOLD_S):
        """``solve_hold_s``: on a lockstep clock, the CPU seconds a solve holds the clock still."""
        self._args = (vehicle, n, motion_like, n_obstacles, approach, float(solve_hold_s))
        self._make()
        self.error: str | None = None
        self.build_time_s: float | None = None
        self.restarts = 0
        self._restarting = False

    def _make(self) -> None:
        ctx = mp.get_context("spawn")
        self._requests = Channel(ctx)
        self._answers = Channel(ctx)
        self._joined = ctx.Event()
        self._proc = ctx.Process(target=_serve, name="planner", daemon=True,
                                 args=(self._requests, self._answers, self._joined, os.getpid()) + self._args)
        self.ready = False
        self.in_flight = 0
        self._submitted: dict[int, float] = {}    # request id -> monotonic s when submitted
        self._ready_at: float | None = None        # monotonic s when the solver was built

    def start(self) -> "PlannerWorker":
        self._start_process()
        return self

    def busy_s(self, now_s: float | None = None) -> float:
        """How long the oldest unanswered request has been served (s): since it was submitted or
        since the solver was ready, whichever is later; 0 when none or while the solver is built."""
        if not self._submitted or self._ready_at is None:
            return 0.0
        return (timebase.monotonic() if now_s is None else now_s) - max(min(self._submitted.values()), self._ready_at)

    def restart(self) -> None:
        """Kill the process and start a fresh one (the unanswered requests are lost). For a solve
        stuck inside one IPOPT iteration, where the wall-time bound is not looked at: a
        pathological factorisation once took 206 s for 35 iterations under a 15 s bound."""
        self._restarting = True     # `alive` stays true: this is not the planner dying
        self._respawn()
        self._restarting = False

    @property
    def alive(self) -> bool:
        return self._restarting or self._proc.is_alive()

    def wait_ready(self, timeout_s: float) -> bool:
        """Block (before the flight loop starts) until the solver is compiled, bounded by timeout_s."""
        t_end = timebase.monotonic() + timeout_s
        while not self.ready and self.error is None and timebase.monotonic() < t_end and self.alive:
            self.poll()
            timebase.sleep_poll(0.02)
        return self.ready

    def submit(self, req: PlanRequest) -> None:
        self.in_flight += 1
        self._submitted[req.id] = timebase.monotonic()
        self._requests.put(req)

    def poll(self) -> list[PlanAnswer]:
        """Answers that have arrived (never blocks)."""
        out = []
        while True:
            try:
                item = self._answers.get_nowait()
            except queue.Empty:
                break
            except ChannelError as exc:     # an answer with altered bytes: no later one is trusted either
                self.error = f"planner channel: {exc}"
                break
            if isinstance(item, tuple):
                kind, val = item
                if kind == "ready":
                    self.ready, self.build_time_s = True, float(val)
                    self._ready_at = timebase.monotonic()
                else:
                    self.error = str(val)
                continue
            self.in_flight -= 1
            self._submitted.pop(item.id, None)
            out.append(item)
        return out



def _estimate_serve(requests, answers, joined, parent_pid: int, config) -> None:
    _exit_with_parent(parent_pid)
    faults.arm()
    _background()
    import numpy as np
    from frames import quat_to_euler
    from gcs.motion_estimator import estimate_motion
    timebase.enroll("estimator")
    joined.set()
    answers.put(("ready", 0.0))
    while True:
        req = requests.get()
        if req is None:
            return
        rid, t_s, p, q = req
        try:
            with timebase.computing("fit", hold_s=SOLVE_HOLD_S) as work:
                eul = np.array([quat_to_euler(x) for x in q])
                est = estimate_motion(t_s, p, eul, config)
                work.charge_s = fit_charge_s(len(t_s))
            answers.put((rid, est))
        except Exception as exc:   # noqa: BLE001 - reported, the flight keeps its last estimate
            answers.put((rid, f"{type(exc).__name__}: {exc}"))


class EstimatorWorker(_Worker):
    """gcs.motion_estimator in its own 'spawn' process: a fit of 20 s of deck poses costs ~0.1-0.3 s
    of CPU, which in the flight's process would take the GIL from the 100 Hz loop."""

    def __init__(self, config):
        self._config = config
        self._make()
        self.restarts = 0

    def _make(self) -> None:
        ctx = mp.get_context("spawn")
        self._requests = Channel(ctx)
        self._answers = Channel(ctx)
        self._joined = ctx.Event()
        self._proc = ctx.Process(target=_estimate_serve, name="estimator", daemon=True,
                                 args=(self._requests, self._answers, self._joined, os.getpid(), self._config))
        self.busy = False
        self._id = 0

    def start(self) -> "EstimatorWorker":
        self._start_process()
        return self

    def restart(self) -> None:
        """A fresh process for one that died (its unanswered fit is lost; the flight asks again)."""
        self._respawn()

    def submit(self, t_s, p_world_m, q_world_body) -> None:
        """Deck poses: t (n,) s, p (n, 3) m world ENU, q (n, 4) world <- deck (w first)."""
        self._id += 1
        self.busy = True
        self._requests.put((self._id, t_s, p_world_m, q_world_body))

    def poll(self):
        """The latest answer (MotionEstimate, NotEnoughData or an error string) or None; never blocks."""
        out = None
        while True:
            try:
                item = self._answers.get_nowait()
            except queue.Empty:
                return out
            except ChannelError as exc:     # reported as a failed fit: the flight keeps its last estimate
                self.busy = False
                return f"estimator channel: {exc}"
            if item[0] == "ready":
                continue
            self.busy = False
            out = item[1]

