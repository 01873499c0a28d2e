"""gcs.rig_runner's orphan rule: on SIGTERM (its parent's death) the rig process sets its stop and
ends RIG_ORPHAN_EXIT_S later, whatever its main thread holds."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from gcs.rig_runner import RIG_ORPHAN_EXIT_S
from tests.conftest import wait_for_file

# the main thread sits inside the stop Event's lock (its is_set takes it) for the whole run: a
# handler that set the Event there deadlocked; the process must still end on the exit timer
CHILD = r"""
import multiprocessing as mp, os, sys, time
from pathlib import Path
from gcs.rig_runner import end_when_orphaned
out = Path(sys.argv[1])
stop = mp.get_context("spawn").Event()
end_when_orphaned(stop)
with stop._cond:
    out.write_text("holding")
    end = time.monotonic() + 120.0
    while time.monotonic() < end:
        time.sleep(0.01)
os._exit(4)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the wake-up fd and the rig process are Linux's here")
def test_an_orphaned_rig_process_ends_even_while_its_main_thread_holds_the_stop_events_lock(tmp_path):
    marker = tmp_path / "child.txt"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(marker)],
                             env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    try:
        assert wait_for_file(marker, child), "the child never took the lock"
        t0 = time.monotonic()
        child.send_signal(signal.SIGTERM)
        code = child.wait(60.0)
        took_s = time.monotonic() - t0
    finally:
        if child.poll() is None:
            child.kill()
    # 0 is the exit timer's os._exit(0); 4 would be the main thread's own end after 120 s
    assert code == 0
    assert took_s >= RIG_ORPHAN_EXIT_S
