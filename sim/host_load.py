"""CPU burners: processes that take the CPU from a dry run in bursts, as a loaded host does.

Each burner raises its priority far above the dry run's processes (nice -19, where allowed: root) and
spins ``on_s`` of every ``on_s + off_s`` seconds, for ``seconds`` at most (it stops by itself).
"""

from __future__ import annotations

import subprocess
import sys

_BURNER = """
import os, sys, time
try:
    os.nice(-19)
except OSError:
    pass
seconds, on_s, off_s = (float(x) for x in sys.argv[1:4])
end = time.monotonic() + seconds
while time.monotonic() < end:
    t = time.monotonic() + on_s
    while time.monotonic() < t:
        pass
    time.sleep(off_s)
"""


def start_burners(n: int = 2, seconds: float = 300.0, on_s: float = 0.5, off_s: float = 0.3) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", _BURNER, repr(seconds), repr(on_s), repr(off_s)]) for _ in range(n)]


def stop_burners(procs) -> None:
    for p in procs:
        p.kill()
        p.wait(10)
