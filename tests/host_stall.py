"""Telling a stalled host from a failing flight, for the dry-run tests.

The flight takes the failsafe it must when the whole host stalls (sim.host_stall), and a test
expecting a landing then fails on the host, not on the code. :func:`fly_unless_host_stalled` flies
again, once, only when the witness saw the host stall (or the software vehicle's own loop stood
still, ``loop_stalls`` in its report, or the emulated rig handled its SYNCs late) during a flight that ended on a stall-type failsafe other
than the one the test provokes, or whose reaction time the test's ``check`` refused; every such
retry is reported as a warning. A second failure stands.
"""

from __future__ import annotations

import warnings

from sim.host_stall import HostStallWitness

STALL_CAUSES = ("mocap_stale", "heartbeat_lost", "rig_fault", "tracking_error")


def world_stalls(out, min_gap_s: float) -> list[tuple[float, float]]:
    """The software vehicle's own loop stalls and the emulated rig's late SYNCs (monotonic s,
    gap s) >= ``min_gap_s`` from the truth report in ``out[1]`` (sim.world's ``loop_stalls``,
    gcs.fly's ``rig_sync_stalls``), if there is one: a world that stood still is this machine's
    stall as much as one the witness sees (the witness, a process asleep most of the time, is
    scheduled when a busy one is not). Once the rig emulator handled its SYNCs 0.42 s late while
    its heartbeat threads beat on, and the rig's status watchdog (0.25 s) ended the flight."""
    truth = out[1] if len(out) > 1 and isinstance(out[1], dict) else {}
    stalls = list(truth.get("loop_stalls", ())) + list(truth.get("rig_sync_stalls", ()))
    return [(float(t), float(g)) for t, g in stalls if g >= min_gap_s]


def fly_unless_host_stalled(fly, expect: str | None = None, tries: int = 2, check=None, min_gap_s: float = 0.06):
    """``fly(attempt) -> (report, ...)``, flown again (up to ``tries`` in all) only while the host
    stalled (>= ``min_gap_s``) during a flight that either ended on a failsafe in STALL_CAUSES
    other than ``expect``, or failed ``check(out)`` (which raises AssertionError: a reaction time
    measured across a stall measures the host). On the last try ``check`` raises as it is."""
    for attempt in range(tries):
        with HostStallWitness(min_gap_s) as w:
            out = fly(attempt)
        stalls = list(w.stalls) + world_stalls(out, min_gap_s)
        last = attempt == tries - 1
        fs = out[0].failsafe
        why = None
        if fs is not None and fs[0] != expect and fs[0] in STALL_CAUSES:
            why = f"ended on {fs[0]} ({fs[1]})"
        elif check is not None:
            try:
                check(out)
            except AssertionError as exc:
                if last or not stalls:
                    raise
                why = f"failed {str(exc).splitlines()[0] if str(exc) else 'a check'}"
        if why is None or not stalls or last:
            return out
        worst = max(g for _, g in stalls)
        warnings.warn(f"dry run {why} while the host stalled {worst * 1e3:.0f} ms "
                      f"({len(stalls)} stall(s) >= {min_gap_s * 1e3:.0f} ms): flown again")
    return out
