"""The clock every process of the ground station and of the dry-run world reads.

A real flight runs on the host's monotonic clock (:class:`HostClock`). A dry run runs on one
simulated clock shared by all its processes (:mod:`timebase.lockstep`): it advances only when every
participant thread has finished the work due before the next instant, so a slow or stalled host
changes the wall time of a dry run, never what happens in it (PX4 SITL's lockstep).

Code reads time and waits through this module's functions (``monotonic_ns``, ``sleep``,
``wait_event``, ``wait_readable``...), which act on the clock installed in this process. A process
picks its clock once, at its entry: :func:`install`, or the environment variable ``LAND_CLOCK``
(``lockstep:<directory>``), which the dry-run wiring sets so that spawned children inherit it.
Classes that take a ``clock_ns``/``sleep`` keep taking them (tests drive fake clocks through them).

Participants: in lockstep, only threads that joined (:func:`participant`, :func:`enroll`) hold the
clock; the clock never passes an instant a participant asked to wake at before it has woken and
asked for the next. Other threads (dashboards, the recorder) wait on it as bystanders.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time as _time

from timebase.protocol import Work

ENV = "LAND_CLOCK"


class HostClock:
    """The host's monotonic clock: what a real flight runs on. Participation is a no-op."""

    kind = "host"
    lockstep = False

    monotonic_ns = staticmethod(_time.monotonic_ns)
    monotonic = staticmethod(_time.monotonic)
    time = staticmethod(_time.time)
    time_ns = staticmethod(_time.time_ns)
    sleep = staticmethod(_time.sleep)

    def sleep_until_ns(self, t_ns: int) -> None:
        d = t_ns - _time.monotonic_ns()
        if d > 0:
            _time.sleep(d * 1e-9)

    @staticmethod
    def wait_event(event: threading.Event, timeout_s: float | None) -> bool:
        return event.wait(timeout_s)

    @staticmethod
    def wait_readable(socks, timeout_s: float | None) -> list:
        try:
            return select.select(list(socks), [], [], None if timeout_s is None else max(timeout_s, 0.0))[0]
        except (OSError, ValueError):
            return []

    @staticmethod
    def join_for(thread: threading.Thread, timeout_s: float) -> None:
        thread.join(timeout_s)

    def enroll(self, name: str) -> bool:
        return False

    @staticmethod
    def start_thread(thread: threading.Thread, timeout_s: float) -> None:
        thread.start()

    @staticmethod
    def hold_until(predicate, timeout_s: float) -> bool:
        return True

    def leave(self) -> None:
        pass

    def participant(self, name: str):
        return contextlib.nullcontext()

    def released(self):
        return contextlib.nullcontext()

    def computing(self, name: str = "compute", hold_s: float | None = None):
        return contextlib.nullcontext(Work())

    def describe(self) -> dict:
        return {"kind": "host"}


HOST = HostClock()
_clock = HOST
_lock = threading.Lock()


def _from_env():
    spec = os.environ.get(ENV, "")
    if not spec:
        return None
    kind, _, arg = spec.partition(":")
    if kind == "lockstep" and arg:
        from timebase.lockstep import LockstepClock
        return LockstepClock(arg)
    raise RuntimeError(f"{ENV}={spec!r}: expected lockstep:<directory of the clock> or nothing")


def install(clock) -> object:
    """Make ``clock`` this process's clock; returns the one it replaces."""
    global _clock
    with _lock:
        old, _clock = _clock, clock
    return old


def clock():
    """The clock installed in this process."""
    return _clock


def monotonic_ns() -> int:
    return _clock.monotonic_ns()


def monotonic() -> float:
    return _clock.monotonic()


def time() -> float:
    """Seconds since the epoch, on this clock (a dry run's wall time moves with its simulated time)."""
    return _clock.time()


def time_ns() -> int:
    return _clock.time_ns()


def sleep(seconds: float) -> None:
    _clock.sleep(seconds)


def sleep_until_ns(t_ns: int) -> None:
    _clock.sleep_until_ns(t_ns)


def wait_event(event: threading.Event, timeout_s: float | None) -> bool:
    """``event.wait(timeout_s)`` with the timeout on this clock."""
    return _clock.wait_event(event, timeout_s)


def wait_readable(socks, timeout_s: float | None) -> list:
    """The sockets (or file descriptors) of ``socks`` that can be read, waiting up to ``timeout_s``
    on this clock (None: without limit); [] on a timeout or a closed socket."""
    return _clock.wait_readable(socks, timeout_s)


def wait_until(predicate, timeout_s: float, *, condition: threading.Condition | None = None,
               step_s: float = 0.001) -> bool:
    """Wait until ``predicate()`` is true (True) or ``timeout_s`` passed on this clock (its last
    value). On the host clock a ``condition`` (notified where the predicate changes) is waited on;
    in lockstep the predicate is looked at every ``step_s``, so the clock moves while it waits."""
    if condition is not None and not _clock.lockstep:
        with condition:
            return bool(condition.wait_for(predicate, timeout_s))
    end = _clock.monotonic_ns() + int(max(timeout_s, 0.0) * 1e9)
    step = max(1, int(step_s * 1e9))
    while True:
        if predicate():
            return True
        now = _clock.monotonic_ns()
        if now >= end:
            return bool(predicate())
        _clock.sleep_until_ns(min(end, poll_instant(now, step)))


POLL_PHASE_NS = 300_000


def poll_instant(now_ns: int, step_ns: int) -> int:
    """The next instant after ``now_ns`` on a ``step_ns`` grid 0.3 ms off the whole milliseconds.
    In lockstep, input arrives at the instants of the loops that send it (whole ms: SYNCs, setpoints,
    the vehicle's steps), where a look at state that input changes would race its handling; a poll
    in between sees it, every run, at the same look."""
    return ((now_ns - POLL_PHASE_NS) // step_ns + 1) * step_ns + POLL_PHASE_NS


def sleep_poll(seconds: float) -> None:
    """Sleep to the next instant of a ``seconds`` grid 0.3 ms off the whole milliseconds
    (:func:`poll_instant`): for a loop that looks at state its inputs change (a wait for a drive's
    status, a heartbeat), which then never races their handling within one lockstep instant."""
    _clock.sleep_until_ns(poll_instant(_clock.monotonic_ns(), max(1, int(seconds * 1e9))))


def join(thread: threading.Thread, timeout_s: float | None = None) -> None:
    """``thread.join(timeout_s)`` (wall seconds) without holding the clock, so that a participant
    thread being joined can reach the instant it stops at."""
    with _clock.released():
        thread.join(timeout_s)


def join_for(thread: threading.Thread, timeout_s: float) -> None:
    """Wait until ``thread`` ends or ``timeout_s`` of this clock passed (a dashboard's cadence)."""
    _clock.join_for(thread, timeout_s)


def start(thread: threading.Thread, timeout_s: float = 10.0) -> threading.Thread:
    """``thread.start()``; in lockstep, when the caller holds the clock, it keeps holding it until the
    new thread has joined (or ended, or ``timeout_s`` of wall time passed): the instant the thread's
    loop starts at is then the caller's, not how long the host took to start a thread."""
    _clock.start_thread(thread, timeout_s)
    return thread


def hold_until(predicate, timeout_s: float = 60.0) -> bool:
    """In lockstep, wait until ``predicate()`` (a spawned process has joined the clock) without letting
    the clock move if this thread holds it, bounded by ``timeout_s`` of wall time; the predicate must
    come true without simulated time passing. On the host clock: True at once (nothing to keep still)."""
    return _clock.hold_until(predicate, timeout_s)


def enroll(name: str) -> bool:
    """Make the calling thread a participant (idempotent); True if it joined now."""
    return _clock.enroll(name)


def leave() -> None:
    """The calling thread stops being a participant."""
    _clock.leave()


def participant(name: str):
    """``with participant("flight-loop"):`` the calling thread holds the clock while it works."""
    return _clock.participant(name)


def released():
    """``with released():`` a participant waits on something outside the clock (a queue, a join)
    without holding it."""
    return _clock.released()


def computing(name: str = "compute", hold_s: float | None = None):
    """``with computing() as work:`` the work inside takes the simulated time of its thread's CPU
    time (a solve is as late in a dry run as it would be in flight); nothing on the host clock.
    With ``hold_s``, the body's ``work.charge_s`` (a stated model of the work's latency) is the
    simulated time it takes instead, the clock held meanwhile (see LockstepClock.computing)."""
    return _clock.computing(name, hold_s)


def describe() -> dict:
    """What clock this process runs on, for summaries and reviews."""
    return _clock.describe()


_env_clock = _from_env()
if _env_clock is not None:
    _clock = _env_clock


class Ticker:
    """Periodic instants on an integer-nanosecond grid aligned to the clock (``k * period + phase``),
    so that loops of different processes with commensurate periods wake at the same instants (one
    lockstep round serves them all), and a ``phase`` keeps a loop off the instants of another it
    reads from (in lockstep, two participants woken at one instant run in either order).
    :meth:`wait` sleeps to the next instant and returns it; an instant already past is skipped,
    never bunched."""

    def __init__(self, period_s: float, phase_s: float = 0.0):
        if not period_s > 0.0:
            raise ValueError(f"period_s: expected > 0, found {period_s!r}")
        self.period_ns = int(round(period_s * 1e9))
        self.phase_ns = int(round(phase_s * 1e9)) % self.period_ns
        self.next_ns: int | None = None
        self.skipped = 0

    def _ahead(self, now: int) -> int:
        p, f = self.period_ns, self.phase_ns
        return ((now - f) // p + 1) * p + f

    def wait(self) -> int:
        now = monotonic_ns()
        p = self.period_ns
        if self.next_ns is None:
            self.next_ns = self._ahead(now)
        elif self.next_ns <= now:
            ahead = self._ahead(now)
            self.skipped += (ahead - self.next_ns) // p
            self.next_ns = ahead
        t = self.next_ns
        sleep_until_ns(t)
        self.next_ns = t + p
        return t
