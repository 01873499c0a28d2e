"""bench.readback: a run's records read back with the field's own readers, and what it says is missing."""

from __future__ import annotations

import json
import shutil

import pytest

from bench.readback import problems, read_back
from flightlog.recorder import RecorderSettings
from flightlog.synthetic import SyntheticFlight, write_synthetic_flight


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    run_dir, _ = write_synthetic_flight(tmp_path_factory.mktemp("rb"), SyntheticFlight(seed=3),
                                        settings=RecorderSettings(chunk_size_bytes=8 * 1024))
    return run_dir


def _copy(run, tmp_path):
    dst = tmp_path / run.name
    shutil.copytree(run, dst)
    return dst


def _last_ns(rb):
    """The monotonic instant every record reaches (the earliest of their ends)."""
    end_wall_ns = min(max(m.log_time for m in rb.mcap), int(rb.tlog[-1][0] * 1e9))
    return end_wall_ns - rb.summary["wall0_ns"] + rb.summary["mono0_ns"]


def test_a_whole_run_reads_back_and_its_review_names_the_outcome(run):
    rb = read_back(run)
    outcome = rb.review.metrics["outcome"]
    assert rb.mcap and rb.tlog and not rb.errors
    assert problems(rb, fault_t_ns=_last_ns(rb), closed=True, failsafe=None, failsafe_t_ns=None, outcome=outcome,
                    with_rig=False) == []
    # another outcome, a failsafe that is not there, a closed run said to be open: each is named
    got = problems(rb, fault_t_ns=None, closed=False, failsafe="rig_fault", failsafe_t_ns=None, outcome="landed?",
                   with_rig=False)
    assert [g.split(":")[0] for g in got] == ["summary.json", "land review", "land review"], got


def test_a_record_cut_before_the_fault_is_named_with_how_much_is_missing(run, tmp_path):
    rb0 = read_back(run)
    fault_ns = _last_ns(rb0)
    cut = _copy(run, tmp_path)
    data = (cut / "run.mcap").read_bytes()
    (cut / "run.mcap").write_bytes(data[:len(data) // 3])          # a third of it: far more than a flush lost
    tlog = (cut / "mavlink.tlog").read_bytes()
    (cut / "mavlink.tlog").write_bytes(tlog[:len(tlog) // 3])
    rb = read_back(cut)
    got = problems(rb, fault_t_ns=fault_ns, closed=True, failsafe=None, failsafe_t_ns=None, outcome=None,
                   with_rig=False)
    assert any(g.startswith("run.mcap: ends ") and g.endswith(" s before the fault") for g in got), got
    assert any(g.startswith("mavlink.tlog: ends ") for g in got), got


def test_a_torn_can_log_line_or_a_missing_summary_is_named(run, tmp_path):
    cut = _copy(run, tmp_path)
    (cut / "can.log").write_text("(1.000000) can0 701#05\n(1.100000) can0 70")
    (cut / "summary.json").unlink()
    rb = read_back(cut)
    got = problems(rb, fault_t_ns=None, closed=True, failsafe=None, failsafe_t_ns=None,
                   outcome=rb.review.metrics["outcome"] if rb.review else None)
    assert any(g.startswith("can.log") for g in got), got
    assert any(g.startswith("summary.json") for g in got), got
    assert json.loads((run / "summary.json").read_text())      # the original is untouched


def test_wait_gone_sees_tagged_processes_end_and_names_those_left():
    import os
    import subprocess
    import sys
    import time
    import uuid

    from bench.readback import tagged, wait_gone
    tag = uuid.uuid4().hex
    env = dict(os.environ, LAND_TEST_RUN=tag)
    short = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.3)"], env=env)
    long = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"],
                            env=dict(os.environ, LAND_TEST_RUN=tag + "x"))
    try:
        t0 = time.monotonic()
        assert [p for p, _ in tagged(tag)] == [short.pid]
        short.wait(10.0)     # reaped, so /proc no longer has it
        left, after_s = wait_gone(tag, t0)
        assert left == [] and 0.0 <= after_s < 10.0
        t1 = time.monotonic()
        left, after_s = wait_gone(tag + "x", t1, limit_s=0.3)
        assert [p for p, _ in left] == [long.pid] and after_s >= 0.3
    finally:
        long.kill()
        long.wait(10.0)
        short.kill()
