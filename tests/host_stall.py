"""Telling a stalled host from a failing flight, for the dry-run tests.

The flight takes the failsafe it must when the whole host stalls (sim.host_stall), and a test
expecting a landing then fails on the host, not on the code. :func:`fly_unless_host_stalled` flies
again, once, only when the witness saw the host stall during a flight that ended on a stall-type failsafe other
than the one the test provokes, or whose reaction time the test's ``check`` refused; every such
retry is reported as a warning. A second failure stands.
"""

from __future__ import annotations

import warnings

from sim.host_stall import HostStallWitness

STALL_CAUSES = ("mocap_stale", "heartbeat_lost", "rig_fault", "tracking_error")


def fly_unless_host_stalled(fly, expect: str | None = None, tries: int = 2, check=None, min_gap_s: float = 0.06):
    """``fly(attempt) -> (report, ...)``, flown again (up to ``tries`` in all) only while the host
    stalled (>= ``min_gap_s``) during a flight that either ended on a failsafe in STALL_CAUSES
    other than ``expect``, or failed ``check(out)`` (which raises AssertionError: a reaction time
    measured across a stall measures the host). On the last try ``check`` raises as it is."""
    for attempt in range(tries):
        with HostStallWitness(min_gap_s) as w:
            out = fly(attempt)
        last = attempt == tries - 1
        fs = out[0].failsafe
        why = None
        if fs is not None and fs[0] != expect and fs[0] in STALL_CAUSES:
            why = f"ended on {fs[0]} ({fs[1]})"
        elif check is not None:
            try:
                check(out)
            except AssertionError as exc:
                if last or not w.stalls:
                    raise
                why = f"failed {str(exc).splitlines()[0] if str(exc) else 'a check'}"
        if why is None or not w.stalls or last:
            return out
        worst = max(g for _, g in w.stalls)
        warnings.warn(f"dry run {why} while the host stalled {worst * 1e3:.0f} ms "
                      f"({len(w.stalls)} stall(s) >= {w.min_gap_s * 1e3:.0f} ms): flown again")
    return out
