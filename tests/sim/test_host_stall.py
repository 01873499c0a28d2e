"""sim.host_stall: the witness sees a stall it is put through, and nothing else (bench/bench_fly.py
counts the host's stalls with it in free-running dry runs)."""

import os
import signal
import time

import pytest

from sim.host_stall import HostStallWitness


@pytest.mark.exclusive       # another test's load beside it would be a stall the witness reports
def test_the_witness_reports_a_stall_and_nothing_else():
    with HostStallWitness(min_gap_s=0.12) as w:
        time.sleep(0.3)
    assert w.stalls == []
    with HostStallWitness(min_gap_s=0.12) as w:
        time.sleep(0.1)
        os.kill(w._p.pid, signal.SIGSTOP)     # what the host's stall does to every process
        time.sleep(0.3)
        os.kill(w._p.pid, signal.SIGCONT)
        time.sleep(0.1)
    assert len(w.stalls) == 1 and 0.25 <= w.stalls[0][1] <= 0.6, w.stalls
