"""timebase.lockstep: one simulated clock for many threads and processes, in lockstep.

Each test starts its own master (timebase.master) in a temporary folder; participants are threads of
this process or child processes. Every wait in these tests is bounded.
"""

import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time

import pytest

import timebase
from timebase.lockstep import MasterProcess

MS = 1_000_000


@pytest.fixture
def master(tmp_path):
    m = MasterProcess(tmp_path / "clock", rate=0.0)
    yield m
    m.stop()


def _run(threads, timeout_s=30.0):
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout_s)
        assert not t.is_alive(), f"{t.name} did not finish within {timeout_s} s"


def test_participants_wake_exactly_at_the_instants_they_ask_for(master):
    clock = master.clock
    woke = {"a": [], "b": []}

    def loop(name, period_ns, n):
        with clock.participant(name):
            t = (clock.monotonic_ns() // period_ns + 1) * period_ns
            for _ in range(n):
                clock.sleep_until_ns(t)
                woke[name].append((t, clock.monotonic_ns()))
                t += period_ns
    _run([threading.Thread(target=loop, args=("a", 2 * MS, 200)), threading.Thread(target=loop, args=("b", 10 * MS, 40))])
    for name in woke:
        assert len(woke[name]) > 0
        assert all(got == asked for asked, got in woke[name]), name


def test_the_clock_never_passes_an_instant_a_busy_participant_is_due_at(master):
    """One participant works 0.3 s of wall time at each of its instants: the others see the clock
    standing still meanwhile, and no instant is skipped or late (what a stalled process does)."""
    clock = master.clock
    seen = []

    def slow():
        with clock.participant("slow"):
            t = clock.monotonic_ns()
            for _ in range(3):
                t += 5 * MS
                clock.sleep_until_ns(t)
                before = clock.monotonic_ns()
                time.sleep(0.3)
                seen.append((before, clock.monotonic_ns()))

    fast_late = []

    def fast():
        with clock.participant("fast"):
            t = clock.monotonic_ns()
            for _ in range(20):
                t += 1 * MS
                clock.sleep_until_ns(t)
                fast_late.append(clock.monotonic_ns() - t)
    _run([threading.Thread(target=slow), threading.Thread(target=fast)])
    assert [a == b for a, b in seen] == [True, True, True]
    assert fast_late == [0] * 20


_CHILD = textwrap.dedent("""
    import os, sys, time
    sys.path.insert(0, sys.argv[1])
    import timebase
    with timebase.participant("child"):
        t = timebase.monotonic_ns()
        for _ in range(400):
            t += 1_000_000
            timebase.sleep_until_ns(t)
            print(t, flush=True)
""")


def test_a_stopped_process_stops_the_clock_for_everyone(tmp_path):
    """SIGSTOP of a participant process for 0.5 s: the clock stands still meanwhile, and when it goes
    on, the other participants have missed none of their instants."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    with MasterProcess(tmp_path / "clock", rate=1.0) as m:
        clock = m.clock
        child = subprocess.Popen([sys.executable, "-c", _CHILD, root], stdout=subprocess.PIPE, text=True,
                                 env={**os.environ, **m.env()})
        try:
            first = child.stdout.readline()        # the child is in the clock's lockstep
            assert first.strip().isdigit()
            os.kill(child.pid, signal.SIGSTOP)
            t_stop = clock.monotonic_ns()
            time.sleep(0.5)
            t_after = clock.monotonic_ns()
            os.kill(child.pid, signal.SIGCONT)
            # at most the one instant the child had already asked for can pass after it stopped
            assert t_after - t_stop <= 1 * MS, (t_after - t_stop) / MS
            lines = [first] + child.stdout.readlines()
            assert child.wait(20) == 0
        finally:
            if child.poll() is None:
                os.kill(child.pid, signal.SIGCONT)
                child.kill()
    ts = [int(x) for x in lines]
    assert len(ts) == 400 and all(b - a == MS for a, b in zip(ts, ts[1:]))


def test_a_datagram_sent_at_an_instant_is_handled_at_that_instant(master):
    """A receiver waiting on its socket is woken at the instant the datagram was sent, before the
    clock moves on: no polling step, and nothing waits for a slow host."""
    clock = master.clock
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    got = []
    rx_joined = threading.Event()

    def rx():
        with clock.participant("rx"):
            rx_joined.set()
            while len(got) < 50:
                if clock.wait_readable([b], 2.0):
                    got.append((int(b.recv(64)), clock.monotonic_ns()))

    def tx():
        # the receiver joins first: a clock it is not yet on moves without it, past the sends
        assert rx_joined.wait(30.0), "rx never joined the clock"
        with clock.participant("tx"):
            t = clock.monotonic_ns()
            for k in range(50):
                t += 3 * MS + k * 1000           # instants no other grid shares
                clock.sleep_until_ns(t)
                a.sendto(str(clock.monotonic_ns()).encode(), b.getsockname())
    try:
        _run([threading.Thread(target=rx), threading.Thread(target=tx)])
    finally:
        a.close()
        b.close()
    assert len(got) == 50 and all(sent == handled for sent, handled in got)


def test_a_wait_shorter_than_a_nanosecond_still_lets_the_clock_move(master):
    """A float timeout below 1 ns (a deadline minus a float now) waits 1 ns, not 0: rounded to 0 the
    wait returned at once and a loop until the deadline held the clock for ever."""
    clock = master.clock
    with clock.participant("tiny"):
        t0 = clock.monotonic_ns()
        clock.sleep(1e-12)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        try:
            assert clock.wait_readable([s], 4e-10) == []
        finally:
            s.close()
        assert clock.monotonic_ns() == t0 + 2


def test_the_clock_is_never_faster_than_real_time_at_rate_one(tmp_path):
    with MasterProcess(tmp_path / "clock", rate=1.0) as m:
        clock = m.clock
        with clock.participant("p"):
            w0, s0 = time.monotonic_ns(), clock.monotonic_ns()
            t = s0
            for _ in range(100):
                t += 2 * MS
                clock.sleep_until_ns(t)
            wall, sim = time.monotonic_ns() - w0, clock.monotonic_ns() - s0
    assert sim == 200 * MS
    assert wall >= sim - 2 * MS          # paced: 0.2 s simulated took at least 0.2 s of wall time


def test_released_and_bystander_threads_do_not_hold_the_clock(master):
    clock = master.clock
    stop = threading.Event()
    done = []

    def ticking():
        with clock.participant("ticking"):
            t = clock.monotonic_ns()
            for _ in range(100):
                t += MS
                clock.sleep_until_ns(t)
            done.append(clock.monotonic_ns() - t)

    def blocked():
        with clock.participant("blocked"), clock.released():
            stop.wait(20.0)              # waits outside the clock: must not hold it
    th = [threading.Thread(target=ticking), threading.Thread(target=blocked)]
    th[1].start()
    th[0].start()
    th[0].join(20.0)
    stop.set()
    th[1].join(20.0)
    assert done == [0]
    t0 = clock.monotonic_ns()
    clock.sleep(0.05)                    # a bystander (this thread never joined) waits on the clock
    assert clock.monotonic_ns() - t0 >= 50 * MS


def test_a_computation_takes_the_simulated_time_of_its_cpu_time(master):
    """timebase.computing: a solve's answer is due at its start plus the CPU time it used; the clock
    does not run ahead of the work meanwhile, however fast the rest of the world goes."""
    clock = master.clock
    out = {}

    def worker():
        with clock.participant("worker"):
            t0 = clock.monotonic_ns()
            c0 = time.thread_time_ns()
            with clock.computing("burn"):
                x = 0
                while time.thread_time_ns() - c0 < 200 * MS:
                    x += 1
            out["cpu"] = time.thread_time_ns() - c0
            out["took"] = clock.monotonic_ns() - t0

    ahead = []

    def world():
        with clock.participant("world"):
            t = clock.monotonic_ns()
            while "took" not in out and len(ahead) < 2000:
                t += MS
                clock.sleep_until_ns(t)
                ahead.append(clock.monotonic_ns())
    _run([threading.Thread(target=worker), threading.Thread(target=world)])
    assert out["cpu"] >= 200 * MS
    # due at start + CPU time (the helper's own few reads of the clock count as the work's)
    assert abs(out["took"] - out["cpu"]) < 5 * MS, (out["took"] / MS, out["cpu"] / MS)
    assert len(ahead) >= 150          # the world went on while it computed


def test_host_clock_is_what_a_real_flight_runs_on():
    assert timebase.clock() is timebase.HOST
    assert not timebase.clock().lockstep
    t0 = timebase.monotonic_ns()
    assert timebase.wait_until(lambda: timebase.monotonic_ns() - t0 > 5 * MS, 1.0)
    with timebase.participant("nothing"), timebase.released(), timebase.computing():
        pass


def test_the_report_counts_the_run_from_the_first_join_to_the_last_instant_asked(tmp_path):
    """The clock starts at the same instant in every run, stands there until the first participant
    joins, and its report's sim_s is the last instant a participant asked for: the wall time before
    the first join and after the last leave (the clock idling at its pace) count in neither figure."""
    from timebase.master import SIM0_NS
    w0 = time.monotonic()
    m = MasterProcess(tmp_path / "clock", rate=0.0)
    try:
        clock = m.clock
        time.sleep(0.3)                            # nobody joined yet: the clock stands at its start
        assert clock.monotonic_ns() == SIM0_NS

        def loop():
            with clock.participant("p"):
                for k in range(1, 101):
                    clock.sleep_until_ns(SIM0_NS + k * MS)
        _run([threading.Thread(target=loop)])
        time.sleep(0.3)                            # nobody left: the clock idles at real time
        rep = m.stop()
        span_s = time.monotonic() - w0
    finally:
        m.stop()
    assert rep["sim_s"] == pytest.approx(0.1, abs=1e-12)
    assert rep["wall_s"] <= span_s - 0.6, (rep, span_s)     # neither the 0.3 s before nor the 0.3 s after
    assert rep["advances"] == 100
