"""tests/host_stall: the witness sees a stall it is put through, and the retry rule."""

import os
import signal
import time
from types import SimpleNamespace

import pytest

from tests import host_stall
from sim.host_stall import HostStallWitness
from tests.host_stall import fly_unless_host_stalled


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


def _witness_seeing(stalls):
    """A real witness process whose report is replaced by ``stalls``: the retry rule alone."""
    class Witness(HostStallWitness):
        def __exit__(self, *exc):
            super().__exit__(*exc)
            self.stalls = list(stalls)
    return Witness


def _report(cause):
    return (SimpleNamespace(failsafe=None if cause is None else (cause, "why")),)


def test_flown_again_only_on_another_stall_cause_while_the_host_stalled(monkeypatch):
    Stalled = _witness_seeing([(0.0, 0.2)])
    calls = []

    def fly(seq):
        def f(i):
            calls.append(i)
            return _report(seq[i])
        return f
    monkeypatch.setattr(host_stall, "HostStallWitness", Stalled)
    with pytest.warns(UserWarning, match="host stalled 200 ms"):
        assert fly_unless_host_stalled(fly(["mocap_stale", None]))[0].failsafe is None
    assert calls == [0, 1]
    calls.clear()
    # the failsafe the test provokes, a landing, or a cause a stall does not make: not flown again
    for seq, expect in ((["mocap_stale"], "mocap_stale"), ([None], None), (["planner_failed"], None)):
        fly_unless_host_stalled(fly(seq), expect)
    assert calls == [0, 0, 0]
    calls.clear()
    # a second failure stands
    with pytest.warns(UserWarning):
        assert fly_unless_host_stalled(fly(["rig_fault", "rig_fault"]))[0].failsafe[0] == "rig_fault"
    assert calls == [0, 1]


def test_not_flown_again_when_the_host_did_not_stall(monkeypatch):
    Quiet = _witness_seeing([])
    monkeypatch.setattr(host_stall, "HostStallWitness", Quiet)
    calls = []
    out = fly_unless_host_stalled(lambda i: calls.append(i) or _report("mocap_stale"))
    assert out[0].failsafe[0] == "mocap_stale" and calls == [0]


def test_a_refused_reaction_time_is_flown_again_only_across_a_stall(monkeypatch):
    Stalled = _witness_seeing([(0.0, 0.09)])

    def check(out):
        assert out[0].failsafe[1] == "quick", "too slow"
    calls = []

    def fly(seq):
        def f(i):
            calls.append(i)
            return (SimpleNamespace(failsafe=("heartbeat_lost", seq[i])),)
        return f
    monkeypatch.setattr(host_stall, "HostStallWitness", Stalled)
    with pytest.warns(UserWarning, match="failed too slow while the host stalled 90 ms"):
        out = fly_unless_host_stalled(fly(["slow", "quick"]), "heartbeat_lost", check=check)
    assert out[0].failsafe[1] == "quick" and calls == [0, 1]
    calls.clear()
    with pytest.warns(UserWarning), pytest.raises(AssertionError, match="too slow"):   # twice: it stands
        fly_unless_host_stalled(fly(["slow", "slow"]), "heartbeat_lost", check=check)
    assert calls == [0, 1]


def test_a_refused_reaction_time_stands_without_a_stall(monkeypatch):
    Quiet = _witness_seeing([])
    monkeypatch.setattr(host_stall, "HostStallWitness", Quiet)

    def check(out):
        raise AssertionError("too slow")
    with pytest.raises(AssertionError, match="too slow"):
        fly_unless_host_stalled(lambda i: (SimpleNamespace(failsafe=("heartbeat_lost", "")),), "heartbeat_lost",
                                check=check)


@pytest.mark.parametrize("key, failsafe, stall_s", [
    # the witness saw nothing, but the software vehicle's report lists its own loop standing still
    ("loop_stalls", "mocap_stale", 0.25),
    # the rig emulator handled its SYNCs 0.42 s late (its heartbeat threads beating on) and the
    # rig's status watchdog ended the flight
    ("rig_sync_stalls", "rig_fault", 0.42),
])
def test_a_stand_still_of_the_emulated_world_counts_as_the_hosts(monkeypatch, key, failsafe, stall_s):
    """Flown again; a shorter stand-still than the threshold does not count."""
    monkeypatch.setattr(host_stall, "HostStallWitness", _witness_seeing([]))
    calls = []

    def fly(gap_s):
        def f(i):
            calls.append(i)
            report = SimpleNamespace(failsafe=(failsafe, "why") if i == 0 else None)
            return report, {"loop_stalls": [], "rig_sync_stalls": [], key: [[123.0, gap_s]]}
        return f
    with pytest.warns(UserWarning, match=f"host stalled {stall_s * 1e3:.0f} ms"):
        out = fly_unless_host_stalled(fly(stall_s))
    assert out[0].failsafe is None and calls == [0, 1]
    calls.clear()
    out = fly_unless_host_stalled(fly(0.03))
    assert out[0].failsafe[0] == failsafe and calls == [0]
