"""A witness of the host stalling: a separate process that sleeps 5 ms at a time and reports
every wake-up later than ``min_gap_s``.

On a shared VM the whole guest sometimes stops for 0.18-0.33 s (the hypervisor's steal time): this
witness saw a 188 ms gap at the same instant as the flight's 181 ms loop gap, and once the mocap
poses and the rig's drive heartbeats went stale together. A dry run then takes the failsafe it
must (mocap stale after 0.2 s); the witness tells that from a fault of the code.
"""

from __future__ import annotations

import subprocess
import sys
import time

_SCRIPT = r"""
import sys, time
gap = float(sys.argv[1])
prev = time.monotonic()
while True:
    time.sleep(0.005)
    now = time.monotonic()
    if now - prev > gap:
        print(f"{prev:.6f} {now - prev:.6f}", flush=True)
    prev = now
"""


class HostStallWitness:
    """``with HostStallWitness() as w: ...``; afterwards ``w.stalls`` lists (monotonic s, gap s)."""

    def __init__(self, min_gap_s: float = 0.12):
        self.min_gap_s = min_gap_s
        self.stalls: list[tuple[float, float]] = []     # (monotonic s when it slept, gap s)

    def __enter__(self) -> "HostStallWitness":
        self._p = subprocess.Popen([sys.executable, "-c", _SCRIPT, repr(self.min_gap_s)],
                                   stdout=subprocess.PIPE, text=True)
        time.sleep(0.05)
        return self

    def __exit__(self, *exc) -> None:
        self._p.terminate()
        out, _ = self._p.communicate(timeout=5.0)
        self.stalls = [tuple(float(x) for x in line.split()) for line in out.splitlines() if line.strip()]
