"""A child process's lifetime bound to its parent's: it ends when the parent dies, however it dies.

:func:`end_with_parent` asks the kernel (Linux ``prctl(PR_SET_PDEATHSIG)``) to send this process a
signal the moment its parent goes, so the end does not wait on a Python thread that a long call
holding the GIL would keep from running (a planner worker inside a solver build outlived a
SIGKILLed ground station by 1.2 s with a polling thread alone). The signal comes when the *thread*
that started the child ends: start children from a thread that lives as long as they should.
Elsewhere than Linux it returns False and the caller's own watch (polling ``os.getppid``) is the
only one.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys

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
