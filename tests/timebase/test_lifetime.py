"""timebase.lifetime: a child whose parent is SIGKILLed ends at once, even while it holds the GIL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import wait_for_file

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
tmp = Path(sys.argv[1] + ".tmp")      # written whole, then renamed: the parent never reads half of it
tmp.write_text(f"{os.getpid()} {taken}")
os.replace(tmp, sys.argv[1])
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


# the main thread holds a multiprocessing Event's lock (as inside its own is_set) when SIGTERM comes;
# the action sets that Event, and a marker file says when it ran and when the lock was free again
HELD = r"""
import multiprocessing as mp, os, signal, sys, threading, time
from pathlib import Path
from timebase.lifetime import on_signals
out = Path(sys.argv[1])
stop = mp.get_context("spawn").Event()
def action():
    out.with_suffix(".ran").write_text(threading.current_thread().name)
    stop.set()
    out.with_suffix(".set").write_text("set")
    os._exit(3)
on_signals((signal.SIGTERM,), action, name="the-watch")
with stop._cond:
    out.write_text(str(os.getpid()))
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        time.sleep(0.01)
time.sleep(60.0)
os._exit(4)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the test's child is Linux's")
def test_a_signal_runs_its_action_in_a_thread_of_its_own_beside_a_lock_the_main_thread_holds(tmp_path):
    held_s = 1.0
    marker = tmp_path / "child.txt"
    child = subprocess.Popen([sys.executable, "-c", HELD, str(marker), str(held_s)],
                             env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    try:
        assert wait_for_file(marker, child), "the child never took the lock"
        child.send_signal(signal.SIGTERM)
        # a handler in the main thread would wait on its own lock forever; the watch waits only
        # until the main thread lets the lock go, then sets the Event and ends the process
        assert child.wait(30.0) == 3
    finally:
        if child.poll() is None:
            child.kill()
    assert marker.with_suffix(".ran").read_text() == "the-watch"
    assert marker.with_suffix(".set").read_text() == "set"


def test_the_scratch_directories_of_runs_no_longer_running_are_removed_and_no_others(tmp_path):
    from timebase.lifetime import OWNER_FILE, claim_dir, remove_orphaned_dirs
    # a run that ended without cleaning up: its owner process is gone
    gone = subprocess.run([sys.executable, "-c", "import os, sys; from timebase.lifetime import claim_dir; "
                           "os.mkdir(sys.argv[1]); claim_dir(sys.argv[1]); open(sys.argv[1] + '/x', 'w').write('x')",
                           str(tmp_path / "run-gone")], env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)),
                          timeout=60)
    assert gone.returncode == 0 and (tmp_path / "run-gone" / "x").exists()
    # a run still running (this process), one whose pid is reused by a later process, one without an owner
    (tmp_path / "run-mine").mkdir()
    claim_dir(tmp_path / "run-mine")
    (tmp_path / "run-reused").mkdir()
    (tmp_path / "run-reused" / OWNER_FILE).write_text(f"{os.getpid()} 1\n")   # this pid, another start
    (tmp_path / "run-unknown").mkdir()
    (tmp_path / "other-gone").mkdir()
    (tmp_path / "other-gone" / OWNER_FILE).write_text((tmp_path / "run-gone" / OWNER_FILE).read_text())
    removed = remove_orphaned_dirs(tmp_path, "run-")
    assert sorted(Path(p).name for p in removed) == (["run-gone", "run-reused"] if sys.platform.startswith("linux")
                                                     else ["run-gone"])
    assert not (tmp_path / "run-gone").exists() and (tmp_path / "run-mine").exists()
    assert (tmp_path / "run-unknown").exists() and (tmp_path / "other-gone").exists()
