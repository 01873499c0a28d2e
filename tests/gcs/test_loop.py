"""gcs.loop on a fake clock: absolute schedule, overrun handling, statistics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.loop import LoopRecord, period_stats, run_deadline_loop

MS = 1_000_000


class FakeClock:
    """A clock (ns) that advances ``read_ns`` per read, and by what is slept (plus ``oversleep_ns``)."""

    def __init__(self, t0_ns=5 * 10**9, read_ns=1_000, oversleep_ns=0):
        self.t = t0_ns
        self.read_ns = read_ns
        self.oversleep_ns = oversleep_ns
        self.sleeps = []

    def __call__(self):
        self.t += self.read_ns
        return self.t

    def sleep(self, s):
        self.sleeps.append(s)
        self.t += int(round(s * 1e9)) + self.oversleep_ns

    def work(self, ns):
        self.t += ns


def test_absolute_schedule_does_not_drift_with_late_wakeups():
    clk = FakeClock(oversleep_ns=300_000)              # every sleep wakes 0.3 ms late (< spin 1 ms)

    def tick(k, deadline, start):
        clk.work(2 * MS)
        return True
    rec = run_deadline_loop(tick, 0.01, clock_ns=clk, sleep=clk.sleep, max_ticks=1000)
    assert rec.ticks == 1000 and rec.stopped_by == "max_ticks" and rec.missed_slots == 0
    assert np.array_equal(rec.slot, np.arange(1000))
    assert np.array_equal(rec.deadline_ns, rec.t0_ns + np.arange(1000) * 10 * MS)
    late = rec.start_ns - rec.deadline_ns
    assert late.min() >= 0 and late.max() <= 5_000    # the spin lands within a few clock reads
    assert rec.start_ns[-1] - rec.t0_ns == pytest.approx(999 * 10 * MS, abs=5_000)
    # it slept to about 1 ms before each deadline: 10 - 2 (work) - 1 (spin) = ~7 ms
    assert np.median(clk.sleeps) == pytest.approx(0.007, abs=1e-4)
    s = period_stats(rec)
    assert s["period_ms_p50"] == pytest.approx(10.0, abs=0.01) and s["long_periods"] == 0
    assert s["abs_error_ms_p99"] < 0.01 and s["tick_ms_max"] == pytest.approx(2.0, abs=0.01)


def test_overrun_skips_missed_slots_without_bunching():
    clk = FakeClock(read_ns=0)
    work_ms = {3: 25, 6: 10.2, 9: 17}                  # overruns at ticks 3, 6 and 9

    def tick(k, deadline, start):
        clk.work(int(work_ms.get(k, 1) * MS))
        return True
    rec = run_deadline_loop(tick, 0.01, clock_ns=clk, sleep=clk.sleep, max_ticks=14, spin_s=0.0)
    # tick 3 (slot 3) starts at 30 ms and ends at 55: slot 5 (50 ms) is 5 ms behind, not less than
    # half a period, so slots 4 and 5 are skipped and it waits for slot 6 (60 ms).
    # tick 6 (slot 8) ends at 90.2 ms: slot 9 is 0.2 ms behind -> it runs at once, late.
    # tick 9 (slot 11) ends at 127 ms: slot 12 is 7 ms behind -> skipped, it waits for slot 13.
    assert rec.slot.tolist() == [0, 1, 2, 3, 6, 7, 8, 9, 10, 11, 13, 14, 15, 16]
    assert rec.missed.tolist() == [0, 0, 0, 0, 2, 0, 0, 0, 0, 0, 1, 0, 0, 0]
    assert rec.missed_slots == 3
    start_ms = (rec.start_ns - rec.t0_ns) / MS
    assert start_ms.tolist() == pytest.approx([0, 10, 20, 30, 60, 70, 80, 90.2, 100, 110, 130, 140, 150, 160])
    s = period_stats(rec)
    # periods: 10, 10, 10, 30, 10, 10, 10.2, 9.8, 10, 20, 10, 10, 10
    periods = np.array([10, 10, 10, 30, 10, 10, 10.2, 9.8, 10, 20, 10, 10, 10])
    assert s["periods"] == 13
    assert s["period_ms_p50"] == pytest.approx(10.0)
    assert s["period_ms_max"] == pytest.approx(30.0)
    assert s["period_ms_p99"] == pytest.approx(np.percentile(periods, 99))
    # sorted: ..., 10.2, 20, 30; p99 at index 0.99 * 12 = 11.88: 20 + 0.88 * 10 = 28.8
    assert s["period_ms_p99"] == pytest.approx(28.8)
    assert s["abs_error_ms_p99"] == pytest.approx(10.0 + 0.88 * 10.0)  # |e| sorted: ..., 0.2, 10, 20
    assert s["long_periods"] == 2                           # 30 and 20 ms > 15 ms
    assert s["skipped_slots"] == 3
    assert s["start_late_ms_max"] == pytest.approx(0.2)


def test_stop_by_tick_and_by_should_stop():
    clk = FakeClock()
    rec = run_deadline_loop(lambda k, d, s: k < 4, 0.01, clock_ns=clk, sleep=clk.sleep)
    assert rec.ticks == 5 and rec.stopped_by == "tick"
    n = {"k": 0}

    def tick(k, d, s):
        n["k"] += 1
        return True
    rec = run_deadline_loop(tick, 0.01, clock_ns=clk, sleep=clk.sleep, should_stop=lambda: n["k"] >= 7)
    assert rec.ticks == 7 and rec.stopped_by == "should_stop"


def test_tick_gets_index_deadline_and_start():
    clk = FakeClock(read_ns=0)
    calls = []
    run_deadline_loop(lambda k, d, s: calls.append((k, d, s)) or True, 0.005, clock_ns=clk, sleep=clk.sleep,
                      max_ticks=3, spin_s=0.0)
    t0 = calls[0][1]
    assert calls == [(0, t0, t0), (1, t0 + 5 * MS, t0 + 5 * MS), (2, t0 + 10 * MS, t0 + 10 * MS)]


def test_a_clock_that_stands_still_cannot_hang_the_spin():
    rec = run_deadline_loop(lambda k, d, s: True, 0.01, clock_ns=lambda: 7, sleep=lambda s: None, max_ticks=3,
                            max_spin=1000)
    assert rec.ticks == 3


def test_period_stats_hand_computed():
    start = np.array([0, 10, 20, 31, 41, 60]) * MS      # periods 10, 10, 11, 10, 19
    rec = LoopRecord(0.01, 0, np.arange(6), start, start, np.full(6, 2 * MS), np.zeros(6, np.int64), "tick")
    s = period_stats(rec)
    assert s["period_ms_p50"] == pytest.approx(10.0)
    assert s["period_ms_max"] == pytest.approx(19.0)
    assert s["period_ms_p99"] == pytest.approx(11 + 0.96 * 8)          # index 3.96 in 10, 10, 10, 11, 19
    assert s["abs_error_ms_p99"] == pytest.approx(1 + 0.96 * 8)        # |e|: 0, 0, 0, 1, 9
    assert s["long_periods"] == 1 and s["tick_ms_p99"] == pytest.approx(2.0) and s["start_late_ms_max"] == 0.0


def test_bad_period():
    with pytest.raises(ValueError, match="period_s"):
        run_deadline_loop(lambda k, d, s: True, 0.0, max_ticks=1)


def test_realtime_priority_for_the_calling_thread_only_or_a_reason():
    import os
    import threading

    from gcs.loop import realtime_priority
    assert realtime_priority(None) == (False, "normal priority (not asked for real-time)")
    out = {}

    def worker():
        out["bad"] = realtime_priority(1000)        # outside 1-99: refused with the reason, not raised
        out["ok"] = realtime_priority(5)
        out["policy"] = os.sched_getscheduler(threading.get_native_id())
        child = threading.Thread(target=lambda: out.setdefault("child", os.sched_getscheduler(threading.get_native_id())))
        child.start()
        child.join(5.0)
    th = threading.Thread(target=worker)
    th.start()
    th.join(5.0)
    assert out["bad"][0] is False and "SCHED_FIFO 1000 refused" in out["bad"][1]
    done, how = out["ok"]
    if done:    # allowed here (CAP_SYS_NICE or an rtprio limit): that thread, and not this one
        assert how == "SCHED_FIFO 5" and out["policy"] & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
        assert out["child"] == os.SCHED_OTHER       # not inherited by what it starts
        assert os.sched_getscheduler(threading.get_native_id()) == os.SCHED_OTHER
    else:
        assert how.startswith("normal priority (SCHED_FIFO 5 refused") and out["policy"] == os.SCHED_OTHER
