"""Telling a stalled host from a failing flight, for the dry-run tests.

The flight takes the failsafe it must when the whole host stalls (sim.host_stall), and a test
expecting a landing then fails on the host, not on the code. :func:`fly_unless_host_stalled` flies
again, once, only when a flight ended on a stall-type failsafe other than the one the test
provokes *and* the witness saw the host stall during it; every such retry is reported as a
warning. A second failure stands.
"""

from __future__ import annotations

import warnings

from sim.host_stall import HostStallWitness

STALL_CAUSES = ("mocap_stale", "heartbeat_lost", "rig_fault", "tracking_error")


def fly_unless_host_stalled(fly, expect: str | None = None, tries: int = 2):
    """``fly(attempt) -> (report, ...)``, flown again (up to ``tries`` in all) only while a flight
    ends on a failsafe in STALL_CAUSES other than ``expect`` and the host stalled during it."""
    for attempt in range(tries):
        with HostStallWitness() as w:
            out = fly(attempt)
        fs = out[0].failsafe
        if fs is None or fs[0] == expect or fs[0] not in STALL_CAUSES or not w.stalls or attempt == tries - 1:
            return out
        worst = max(g for _, g in w.stalls)
        warnings.warn(f"dry run ended on {fs[0]} ({fs[1]}) while the host stalled {worst * 1e3:.0f} ms "
                      f"({len(w.stalls)} stall(s) >= {w.min_gap_s * 1e3:.0f} ms): flown again")
    return out
