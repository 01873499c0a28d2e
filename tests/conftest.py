"""Suite-wide: the collection order (the modules of long tests first) and the lockstep fixture.

xdist hands tests to its workers in collection order; a 60-130 s dry run collected late runs on one
worker after the others have finished (the longest first is what packs workers evenly). The order
changes nothing about what a test does: every test sets up its own world.
"""

import contextlib
import threading

import pytest

import timebase


@contextlib.contextmanager
def lockstep_clock(rate: float):
    """A lockstep clock at ``rate`` (0: as fast as the CPU allows), the test thread one of its
    participants: what the test runs moves with it, so what it measures is the same on a busy host."""
    from timebase.lockstep import session
    with session(rate=rate):
        timebase.enroll("test")
        try:
            yield timebase.clock()
        finally:
            timebase.leave()


@pytest.fixture()
def lockstep():
    with lockstep_clock(0.0) as clock:
        yield clock


@contextlib.contextmanager
def vehicle_thread(port: int, config, patch=None):
    """The software vehicle sending to 127.0.0.1:``port``, in a participant thread of the installed
    clock; yields its endpoint once started. ``patch(ep)`` runs in that thread before its loop."""
    from sim.mavlink_vehicle import run_sim_vehicle
    box, stop, ready = {}, threading.Event(), threading.Event()

    def on_ready(ep):
        if patch is not None:
            patch(ep)
        box["ep"] = ep
        ready.set()

    def run():
        with timebase.participant("vehicle"):
            run_sim_vehicle(url=f"udpout:127.0.0.1:{port}", should_stop=stop.is_set, on_ready=on_ready, config=config)

    th = threading.Thread(target=run, name="vehicle", daemon=True)
    timebase.start(th)
    try:
        assert timebase.wait_event(ready, 10.0), "software vehicle did not start"
        yield box["ep"]
    finally:
        stop.set()
        timebase.join(th, 5.0)
    assert not th.is_alive()


# modules with dry runs or closed-loop flights of 20-130 s each, the longest first
LONG_FIRST = (
    "tests/gcs/test_fly_dry_run.py",
    "tests/gcs/test_fly_failsafes.py",
    "tests/gcs/test_fly_lockstep.py",
    "tests/controller/test_tracking.py",
    "tests/campaign/test_engine.py",
    "tests/planner/test_flyable.py",
    "tests/bench/test_fault_matrix.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {m: i for i, m in enumerate(LONG_FIRST)}

    def key(item):
        path = item.nodeid.split("::", 1)[0]
        return rank.get(path, len(LONG_FIRST))

    items.sort(key=key)    # stable: the order inside a module and among the rest is kept


def wait_for_file(path, child, limit_s: float = 60.0) -> bool:
    """Poll (host time, every 10 ms, at most ``limit_s``) until ``path`` exists or ``child`` (a
    Popen) has ended: whether it exists."""
    import time
    end = time.monotonic() + limit_s
    while not path.exists() and time.monotonic() < end and child.poll() is None:
        time.sleep(0.01)
    return path.exists()
