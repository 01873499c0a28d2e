"""Suite-wide: the collection order (the modules of long tests first) and the lockstep fixture.

xdist hands tests to its workers in collection order; a 60-130 s dry run collected late runs on one
worker after the others have finished (the longest first is what packs workers evenly). The order
changes nothing about what a test does: every test sets up its own world.
"""

import pytest

import timebase


@pytest.fixture()
def lockstep():
    """A lockstep clock as fast as the CPU allows, the test thread one of its participants: the
    vehicle and the test move with it, so what a test measures is the same on a busy host."""
    from timebase.lockstep import session
    with session(rate=0.0):
        timebase.enroll("test")
        try:
            yield timebase.clock()
        finally:
            timebase.leave()


# modules with dry runs or closed-loop flights of 20-130 s each, the longest first
LONG_FIRST = (
    "tests/gcs/test_fly_dry_run.py",
    "tests/gcs/test_fly_failsafes.py",
    "tests/gcs/test_fly_lockstep.py",
    "tests/controller/test_tracking.py",
    "tests/campaign/test_engine.py",
    "tests/planner/test_flyable.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {m: i for i, m in enumerate(LONG_FIRST)}

    def key(item):
        path = item.nodeid.split("::", 1)[0]
        return rank.get(path, len(LONG_FIRST))

    items.sort(key=key)    # stable: the order inside a module and among the rest is kept
