"""The deadline loop the flight runs at 100 Hz, and the statistics of its periods.

Deadlines are absolute, ``t0 + slot * period`` (no drift however long it runs). Before each
deadline the loop sleeps until about ``spin_s`` before it, then spins on the clock (a sleep alone
wakes up late by a scheduler quantum). When a tick overruns, the loop does not bunch ticks to
catch up: a slot whose deadline passed less than half a period ago runs at once (late); slots
further behind are skipped, counted as missed, and the loop waits for the next deadline ahead.

Clock and sleep are injectable, so tests run it on a fake clock, deterministically.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import timebase


@dataclass(frozen=True)
class LoopRecord:
    """Every tick of a run; times on the loop's clock (ns)."""

    period_s: float
    t0_ns: int
    slot: np.ndarray          # (n,) the schedule slot each tick ran in (deadline = t0 + slot * period)
    deadline_ns: np.ndarray   # (n,)
    start_ns: np.ndarray      # (n,) when tick() was called
    duration_ns: np.ndarray   # (n,) how long tick() took
    missed: np.ndarray        # (n,) slots skipped just before this tick
    stopped_by: str           # "tick", "should_stop" or "max_ticks"

    @property
    def ticks(self) -> int:
        return int(self.start_ns.size)

    @property
    def missed_slots(self) -> int:
        return int(self.missed.sum())


def run_deadline_loop(tick, period_s: float, *, clock_ns=timebase.monotonic_ns, sleep=timebase.sleep,
                      should_stop=lambda: False, spin_s: float = 0.001, max_ticks: int | None = None,
                      max_spin: int = 50_000_000, sleep_until_ns=None) -> LoopRecord:
    """Call ``tick(k, t_deadline_ns, t_start_ns) -> bool`` on the deadlines ``t0 + slot * period_s``
    until it returns False, ``should_stop()`` is true or ``max_ticks`` ticks ran.

    ``clock_ns`` is a monotonic clock (ns) and ``sleep(seconds)`` its sleep. ``max_spin`` bounds
    the spin on the clock (a clock that stands still would otherwise hang the loop).
    ``sleep_until_ns(t)``, if given, replaces sleep and spin: a simulated (lockstep) clock wakes
    its participants exactly at the instant asked, and stands still while one spins. The schedule
    then starts on a multiple of the period, so that other loops' instants coincide with it.
    """
    if not period_s > 0.0:
        raise ValueError(f"period_s: expected > 0, found {period_s!r}")
    P = int(round(period_s * 1e9))
    spin_ns = max(0, int(spin_s * 1e9))
    half = P // 2
    slots, deadlines, starts, durations, missed = [], [], [], [], []
    t0 = clock_ns()
    if sleep_until_ns is not None:
        t0 = (t0 // P + 1) * P
    slot, k, skipped = 0, 0, 0
    stopped_by = "max_ticks"
    while max_ticks is None or k < max_ticks:
        if should_stop():
            stopped_by = "should_stop"
            break
        deadline = t0 + slot * P
        if sleep_until_ns is not None:
            sleep_until_ns(deadline)
        else:
            remaining = deadline - clock_ns()
            if remaining > spin_ns:
                sleep((remaining - spin_ns) * 1e-9)
            for _ in range(max_spin):
                if clock_ns() >= deadline:
                    break
        start = clock_ns()
        cont = tick(k, deadline, start)
        end = clock_ns()
        slots.append(slot)
        deadlines.append(deadline)
        starts.append(start)
        durations.append(end - start)
        missed.append(skipped)
        k += 1
        if cont is False:
            stopped_by = "tick"
            break
        # the next slot: the one after this, unless the clock is already past it
        now = clock_ns()
        behind = (now - t0) // P            # the latest slot whose deadline has passed
        nxt = slot + 1
        if behind >= nxt:
            nxt = behind if now - (t0 + behind * P) < half else behind + 1
        skipped = nxt - slot - 1
        slot = nxt
    return LoopRecord(period_s, t0, np.asarray(slots, np.int64), np.asarray(deadlines, np.int64),
                      np.asarray(starts, np.int64), np.asarray(durations, np.int64),
                      np.asarray(missed, np.int64), stopped_by)


def period_stats(record: LoopRecord, miss_factor: float = 1.5) -> dict:
    """Periods between tick starts (ms): p50, p99, max, p99 of |period - nominal|, and long periods
    (longer than ``miss_factor`` times nominal: 15 ms at 100 Hz); also the tick time (p99, max, ms),
    the lateness of tick starts after their deadlines (``start_late_ms_*``) and skipped slots. The
    flight's deadline misses are counted over its setpoints (flightlog.metrics.deadline_misses)."""
    nominal_ms = record.period_s * 1e3
    start = record.start_ns.astype(np.int64)
    periods_ms = np.diff(start) * 1e-6
    tick_ms = record.duration_ns * 1e-6
    late_ms = (record.start_ns - record.deadline_ns) * 1e-6

    def pct(a, q):
        return float(np.percentile(a, q)) if a.size else float("nan")

    return {
        "ticks": record.ticks,
        "periods": int(periods_ms.size),
        "period_ms_nominal": nominal_ms,
        "period_ms_p50": pct(periods_ms, 50),
        "period_ms_p99": pct(periods_ms, 99),
        "period_ms_max": float(periods_ms.max()) if periods_ms.size else float("nan"),
        "abs_error_ms_p99": pct(np.abs(periods_ms - nominal_ms), 99),
        "long_periods": int(np.count_nonzero(periods_ms > miss_factor * nominal_ms)),
        "skipped_slots": record.missed_slots,
        "tick_ms_p99": pct(tick_ms, 99),
        "tick_ms_max": float(tick_ms.max()) if tick_ms.size else float("nan"),
        "start_late_ms_p99": pct(late_ms, 99),
        "start_late_ms_max": float(late_ms.max()) if late_ms.size else float("nan"),
    }


def realtime_priority(priority: int | None) -> tuple[bool, str]:
    """Put the calling thread under SCHED_FIFO at ``priority`` (1-99; None: leave it). Returns
    (done, what happened). Needs CAP_SYS_NICE or an rtprio limit (``ulimit -r``, limits.conf);
    without it the thread stays at normal priority and the reason is returned, not raised. On a
    2-core host running the dry run's seven processes, a normal-priority loop thread waited for a
    core often enough to miss 1-5 deadlines in 30 s."""
    import os
    import threading
    if priority is None:
        return False, "normal priority (not asked for real-time)"
    if not hasattr(os, "sched_setscheduler"):
        return False, "normal priority (no SCHED_FIFO on this system)"
    # reset-on-fork: a thread or process started from this one does not inherit real-time priority
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        os.sched_setscheduler(threading.get_native_id(), policy, os.sched_param(int(priority)))
    except (OSError, ValueError) as exc:
        return False, f"normal priority (SCHED_FIFO {priority} refused: {exc})"
    return True, f"SCHED_FIFO {priority}"
