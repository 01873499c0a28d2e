"""timebase.lifetime: a child whose parent is SIGKILLed ends at once, even while it holds the GIL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

# the parent starts the child and waits; the child binds its life to the parent's and then spins
# in pure Python (no thread of its own could run a watch: the kernel's signal is what ends it)
PARENT = r"""
import subprocess, sys, time
child = subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2]])
time.sleep(120)
"""
CHILD = r"""
import os, sys
from pathlib import Path
from timebase.lifetime import end_with_parent
taken = end_with_parent(os.getppid())
Path(sys.argv[1]).write_text(f"{os.getpid()} {taken}")
while True:
    pass
"""


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl(PR_SET_PDEATHSIG) is Linux's")
def test_a_child_bound_to_its_parent_dies_with_it_while_it_spins(tmp_path):
    info = tmp_path / "child.txt"
    parent = subprocess.Popen([sys.executable, "-c", PARENT, CHILD, str(info)],
                              env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    try:
        end = time.monotonic() + 60.0
        while not info.exists() and time.monotonic() < end and parent.poll() is None:
            time.sleep(0.02)
        pid_text, taken = info.read_text().split()
        child = int(pid_text)
        assert taken == "True" and alive(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10.0)
        end = time.monotonic() + 10.0
        while alive(child) and time.monotonic() < end:
            time.sleep(0.01)
        assert not alive(child)
    finally:
        if parent.poll() is None:
            parent.kill()
        if info.exists():
            pid = int(info.read_text().split()[0])
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_parent_already_gone_ends_the_child_at_once(tmp_path):
    code = "from timebase.lifetime import end_with_parent; end_with_parent(-12345); print('still here')"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    assert r.returncode == 0 and "still here" not in r.stdout
