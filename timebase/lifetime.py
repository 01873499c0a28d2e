"""A child process's lifetime bound to its parent's: it ends when the parent dies, however it dies.

:func:`end_with_parent` asks the kernel (Linux ``prctl(PR_SET_PDEATHSIG)``) to send this process a
signal the moment its parent goes, so the end does not wait on a Python thread that a long call
holding the GIL would keep from running (a planner worker inside a solver build outlived a
SIGKILLed ground station by 1.2 s with a polling thread alone). The signal comes when the *thread*
that started the child ends: start children from a thread that lives as long as they should.
Elsewhere than Linux it returns False and the caller's own watch (polling ``os.getppid``) is the
only one.

:func:`on_signals` runs what a signal asks for in a thread of its own, never inside the thread the
signal interrupted.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading

PR_SET_PDEATHSIG = 1


def end_with_parent(parent_pid: int, sig: int = signal.SIGKILL) -> bool:
    """Have ``sig`` sent to this process when its parent dies; True if the kernel took it. A parent
    already gone before the call (the race the kernel cannot see) ends this process at once."""
    taken = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            taken = libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
        except (OSError, AttributeError):
            taken = False
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), sig) if sig != signal.SIGKILL else os._exit(0)
    return taken


def on_signals(sigs: tuple[int, ...], action, name: str = "signal-watch") -> None:
    """Run ``action()`` once, in a daemon thread of its own, when one of ``sigs`` arrives.

    The interpreter's C handler writes the signal's number to a pipe (``signal.set_wakeup_fd``) at
    the instant it comes, and the thread is blocked reading that pipe: nothing runs inside the
    interrupted thread, which may hold a lock the action needs (a Python handler calling a
    multiprocessing Event's ``set`` deadlocks when it interrupts the same Event's ``is_set``), and
    the action does not wait for the main thread to come back from a C call. Call it from the main
    thread, once per process: the wake-up fd is the process's one."""
    wanted = {int(s) for s in sigs}
    r, w = os.pipe()
    os.set_blocking(w, False)
    signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    for sig in wanted:
        signal.signal(sig, lambda *_: None)    # the C handler still writes to the wake-up fd

    def watch():
        while True:
            data = os.read(r, 64)
            if not data:
                return
            if wanted.intersection(data):
                action()
                return

    threading.Thread(target=watch, name=name, daemon=True).start()


OWNER_FILE = ".owner"     # in a run's scratch directory: "pid start-ticks" of the process it belongs to


def _start_ticks(pid: int) -> int | None:
    """The process's start time in clock ticks since boot (/proc/PID/stat field 22), None if there
    is no such process: with the pid it names one process, never a later one given the same pid."""
    try:
        stat = open(f"/proc/{pid}/stat").read()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[19])


def _running(pid: int, ticks: int) -> bool:
    """Whether the process ``pid`` that started at ``ticks`` still runs (-1: start unknown, where
    there is no /proc: any process with that pid counts)."""
    if ticks != -1:
        return _start_ticks(pid) == ticks
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def claim_dir(path) -> None:
    """Mark a scratch directory as this process's (see :func:`remove_orphaned_dirs`)."""
    from pathlib import Path
    ticks = _start_ticks(os.getpid())
    (Path(path) / OWNER_FILE).write_text(f"{os.getpid()} {ticks if ticks is not None else -1}\n")


def remove_orphaned_dirs(parent, prefix: str) -> list[str]:
    """Remove the directories ``parent/prefix*`` whose owner (claim_dir) is no longer running: what a
    run killed with SIGKILL leaves, since nothing of it runs to clean up. A directory without an
    owner file, or whose owner still runs, is kept. Returns the paths removed."""
    import shutil
    from pathlib import Path
    removed = []
    for d in Path(parent).glob(prefix + "*"):
        try:
            pid_text, ticks_text = (d / OWNER_FILE).read_text().split()
            pid, ticks = int(pid_text), int(ticks_text)
        except (OSError, ValueError):
            continue
        if _running(pid, ticks):
            continue
        shutil.rmtree(d, ignore_errors=True)
        if not d.exists():
            removed.append(str(d))
    return removed
