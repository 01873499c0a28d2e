"""The ground station SIGKILLed in the middle of a dry run: nothing of the run is left running, and
every record reads back up to the kill with the field's own readers.

The ground station is a child process running `land fly --dry-run`'s own code (gcs.fly.dry_run) whose
on_wait hook writes the flight's phase to a file. The test kills it with SIGKILL once the phase it
wants has begun twice the recorder's flush interval ago on the run's clock (the recorder flushes on
that clock; a solve holds a lockstep clock still), and finds the run's processes by a tag in their
environment, which every process of the run inherits (the world, the clock's master, the planner,
estimator and rig workers).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid

import pytest

from bench.readback import FLUSH_BUDGET_S, can_frames, mcap_messages, tagged, tlog_packets, wait_gone
from flightlog.review import review_run

pytestmark = pytest.mark.exclusive      # how soon the kernel reaps the run is timed on the host's clock

CHILD = r"""
import sys
from pathlib import Path
from gcs.fly import dry_run
from gcs.flight import FlightSettings
from planner.scenario import load_scenario, scenarios_dir
import timebase
marker, logs, work = (Path(a) for a in sys.argv[1:4])
def on_wait(flight):
    tmp = marker.with_suffix(".tmp")
    tmp.write_text(f"{flight.phase} {timebase.monotonic():.3f} {flight.phase_t_ns * 1e-9:.3f}")
    tmp.replace(marker)
dry_run(load_scenario(scenarios_dir() / "lab-deck.toml"), log_dir=logs, workdir=work,
        settings=FlightSettings(max_flight_s=60.0), on_wait=on_wait, clock_rate=0.0)
"""

LEFT_WITHIN_S = 1.0        # the rule: no process of the run left a second after the kill


@pytest.mark.parametrize("phase", ["hover", "execute"])
def test_a_killed_ground_station_leaves_nothing_running_and_its_records_read_back(tmp_path, phase):
    tag = uuid.uuid4().hex
    marker, logs, work = tmp_path / "phase.txt", tmp_path / "logs", tmp_path / "world"
    env = dict(os.environ, LAND_TEST_RUN=tag)
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(marker), str(logs), str(work)], env=env,
                            stdout=subprocess.DEVNULL, stderr=open(tmp_path / "child.err", "w"))
    try:
        # the phase's event is stamped (and queued) when the phase begins: for execute, when the plan
        # starts, which may come after the flight has taken the plan and says "execute"
        end, t_phase = time.monotonic() + 240.0, None
        while time.monotonic() < end and proc.poll() is None:
            name, t_now, t_begun = (marker.read_text().split() if marker.exists() else ["", "0", "0"])
            if name == phase and float(t_now) >= float(t_begun) + 2 * FLUSH_BUDGET_S:
                t_phase = float(t_begun)
                break
            time.sleep(0.02)
        assert proc.poll() is None and t_phase is not None, \
            f"the flight ended before {phase}: {(tmp_path / 'child.err').read_text()[-500:]}"
        running = tagged(tag)
        assert len(running) >= 7, running      # the station, the clock, 3 world roles, planner, estimator, rig ...
        proc.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        proc.wait(10.0)
        left, gone_after_s = wait_gone(tag, t_kill)
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid, _ in tagged(tag):             # never leave them to the next test, whatever failed
            os.kill(pid, signal.SIGKILL)
    assert not left, left
    assert gone_after_s < LEFT_WITHIN_S, f"the run's processes took {gone_after_s:.2f} s to end"

    (run_dir,) = [d for d in logs.iterdir() if d.is_dir()]
    # run.mcap with mcap's own reader: the phase's event is there
    msgs = mcap_messages(run_dir / "run.mcap")
    events = [json.loads(m.data) for m in msgs if m.data[:1] == b"{"]
    assert any(e.get("kind") == "phase" and e.get("phase") == phase for e in events), \
        (sorted({e.get("phase") for e in events if e.get("kind") == "phase"}), t_phase,
         max(m.publish_time for m in msgs) * 1e-9, len(msgs), (run_dir / "run.mcap").stat().st_size)
    # mavlink.tlog with pymavlink: every packet up to the kill, the setpoints among them
    kinds = {}
    for _, k in tlog_packets(run_dir / "mavlink.tlog"):
        kinds[k] = kinds.get(k, 0) + 1
    assert kinds.get("SET_ATTITUDE_TARGET", 0) > 100 and kinds.get("HEARTBEAT", 0) > 2, kinds
    # can.log with python-can's own reader: the rig's frames, the last line whole
    frames = can_frames(run_dir / "can.log")
    assert len(frames) > 100
    assert (run_dir / "can.log").read_bytes().endswith(b"\n")
    # summary.json says the run did not end; the review says so in words
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary.get("closed") is False, summary
    rv = review_run(run_dir)
    assert rv.metrics["truncated"] is True
    assert any("did not close this run" in w for w in rv.warnings), rv.warnings
    # and says where the record ends: in the phase the ground station was killed in
    assert rv.metrics["outcome"].startswith("unknown: no outcome recorded (log truncated); the record ends at ")
    assert f", in phase {phase} (since " in rv.metrics["outcome"], rv.metrics["outcome"]
