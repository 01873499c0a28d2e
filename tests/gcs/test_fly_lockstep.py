"""The dry run on one lockstep clock: a stalled or loaded host changes its wall time, never the flight.

Each disturbance is flown twice. On the lockstep clock the flight does not see it: it lands within
the aims with no failsafe, with the touchdown figures of an undisturbed run to a tenth of the aims
(the run is the same run), every setpoint period is exactly 10 ms of its clock, no mocap frame is
missing from its log, and the emulated drives handled every SYNC on time. Free-running (every
process on the host's clock), the same stop ends the flight on a failsafe, which is what shows that
the disturbance bites and that these tests can fail. What the burners do to a free-running flight
depends on how fast the host is, so it is a benchmark figure (`bench.bench_lockstep --busy 2`), not
a test.
"""

import math
import os
import signal
import time

import numpy as np
import pytest

import timebase
from gcs.flight import FlightSettings
from gcs.plan_policy import RequestPolicy
from gcs.fly import dry_run
from planner.scenario import load_scenario, scenarios_dir
from sim.host_load import start_burners, stop_burners

STOP_S = 0.5
# the first plan 3 s ahead, not 13 s (a real host's 2 guesses x 6 s): the dry run's latency model
# solves it in 1.1 s, and these tests are about the landing, not the hover before it
SETTINGS = FlightSettings(max_flight_s=60.0, requests=RequestPolicy(first_plan_lead_s=3.0))
# a tenth of the aims (1 cm, 0.12 m/s, 2 deg): what two lockstep runs of one flight may differ by
TENTH = {"position_error_plane_m": 0.001, "relative_normal_speed_mps": 0.012, "attitude_error_deg": 0.2}


@pytest.fixture(scope="module")
def lab():
    return load_scenario(scenarios_dir() / "lab-deck.toml")


def _fly(lab, path, on_wait=None, clock_rate=0.0, settings=SETTINGS):
    box = {}

    def on_world(world):
        box["world"] = world

    report, truth = dry_run(lab, log_dir=path / "logs", workdir=path / "world", settings=settings,
                            on_world=on_world, on_wait=None if on_wait is None else (lambda fl: on_wait(fl, box)),
                            clock_rate=clock_rate)
    return report, truth, box


@pytest.fixture(scope="module")
def undisturbed(lab, tmp_path_factory):
    """The deck contact of the same flight with nothing done to it."""
    report, truth, _ = _fly(lab, tmp_path_factory.mktemp("undisturbed"))
    assert report.outcome == "landed", (report.outcome, report.failsafe)
    return _deck_contact(truth)


def _deck_contact(truth) -> dict:
    deck = [c for c in truth["contacts"] if c["surface"] == "deck"]
    assert deck, truth["contacts"]
    c = deck[0]
    return {"position_error_plane_m": c["position_error_plane_m"],
            "relative_normal_speed_mps": c["relative_normal_speed_mps"],
            "attitude_error_deg": math.degrees(c["attitude_error_rad"])}


def _assert_the_same_touchdown(truth, undisturbed):
    got = _deck_contact(truth)
    far = {k: (got[k], undisturbed[k]) for k in TENTH if not abs(got[k] - undisturbed[k]) <= TENTH[k]}
    assert not far, f"touchdown (this run, undisturbed) more than a tenth of the aims apart: {far}"


def _frame_gaps_ms(run_dir) -> float:
    """The longest gap (ms of the flight's clock) between the mocap frames logged for the vehicle:
    the 100 Hz loop logs the newest of the 120 Hz frames, so 8.3 or 16.7 ms when none is missing."""
    from mcap.reader import make_reader
    with open(run_dir / "run.mcap", "rb") as f:
        t = np.array([m.publish_time for _, _, m in make_reader(f).iter_messages(topics=["/vehicle/pose"])], float)
    return float(np.max(np.diff(t))) * 1e-6


def _assert_the_flight_did_not_see_it(report, truth):
    assert report.outcome == "landed", (report.outcome, report.failsafe)
    assert report.failsafe is None
    deck = [c for c in truth["contacts"] if c["surface"] == "deck"]
    assert deck, truth["contacts"]
    c = deck[0]
    assert c["position_error_plane_m"] < 0.03 and -0.15 <= c["relative_normal_speed_mps"] < 0.0, c
    assert math.degrees(c["attitude_error_rad"]) < 3.0, c
    assert report.loop["period_ms_p50"] == report.loop["period_ms_max"] == 10.0, report.loop
    assert report.loop["misses"] == 0 and report.loop["skipped_slots"] == 0, report.loop
    assert _frame_gaps_ms(report.run_dir) < 1000.0 / 60.0 + 0.01
    assert truth["rig_sync_stalls"] == []


def _stop_mocap_in_the_landing(flight, box):
    """From the flight's main thread: the mocap process stopped for 0.5 s of wall time, 0.5 s of the
    run's clock into the landing (SIGSTOP: what a host stall does to a process)."""
    if "stopped" in box or flight.phase != "execute" or timebase.monotonic_ns() - flight.phase_t_ns < 5e8:
        return
    box["stopped"] = flight.phase
    pid = box["world"].procs["mocap"].pid
    os.kill(pid, signal.SIGSTOP)
    try:
        with timebase.released():    # this thread lets the clock go: the stopped process is what holds it
            time.sleep(STOP_S)
    finally:
        os.kill(pid, signal.SIGCONT)


def test_a_world_process_stopped_in_the_landing_changes_nothing_in_lockstep(lab, tmp_path, undisturbed):
    report, truth, box = _fly(lab, tmp_path, _stop_mocap_in_the_landing)
    assert box.get("stopped") == "execute", "the mocap process was never stopped in the landing"
    _assert_the_flight_did_not_see_it(report, truth)
    _assert_the_same_touchdown(truth, undisturbed)


@pytest.mark.exclusive       # free-running: another test's load beside it could end it before the stop
def test_the_same_stop_free_running_trips_a_watchdog(lab, tmp_path):
    report, truth, box = _fly(lab, tmp_path, _stop_mocap_in_the_landing, clock_rate=None)
    # stopped in the landing, mocap goes stale after 0.2 s; on a loaded host a free-running flight
    # can also end earlier, on another watchdog, before the stop: a failsafe either way
    assert report.failsafe is not None, (report.outcome, box.get("stopped"))
    if "stopped" in box:
        assert report.failsafe[0] == "mocap_stale", report.failsafe


@pytest.mark.exclusive
@pytest.mark.skipif(os.geteuid() != 0, reason="the burners need a negative nice value (root) to take the CPU")
def test_two_cpu_burners_beside_the_dry_run_change_nothing_in_lockstep(lab, tmp_path, undisturbed):
    procs = start_burners()
    try:
        report, truth, _ = _fly(lab, tmp_path)
    finally:
        stop_burners(procs)
    _assert_the_flight_did_not_see_it(report, truth)
    _assert_the_same_touchdown(truth, undisturbed)
