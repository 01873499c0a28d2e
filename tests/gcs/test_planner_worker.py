"""The flight's worker processes (planner, deck-motion estimator) end with the process that started
them, however it dies, and a dead estimator is replaced."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np

from gcs.motion_estimator import EstimatorConfig
from gcs.planner_worker import EstimatorWorker

# What starts the workers: a ground station in miniature, killed from outside once both are up.
PARENT = textwrap.dedent("""
    import sys
    from gcs.motion_estimator import EstimatorConfig
    from gcs.planner_worker import EstimatorWorker, PlannerWorker
    from planner.scenario import load_scenario, scenarios_dir
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    p = PlannerWorker(sc.vehicle, 20, sc.platform).start()
    e = EstimatorWorker(EstimatorConfig()).start()
    print(p._proc.pid, e._proc.pid, flush=True)
    sys.stdin.read()     # until killed
""")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_killed_parent_leaves_no_worker_behind():
    parent = subprocess.Popen([sys.executable, "-c", PARENT], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True, cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    try:
        line = parent.stdout.readline()
        pids = [int(x) for x in line.split()]
        assert len(pids) == 2 and all(_alive(p) for p in pids), line
        parent.send_signal(signal.SIGKILL)     # no clean-up runs in the parent
        parent.wait(10)
        t_end = time.monotonic() + 8.0   # bounded; the workers look every 0.1 s
        while any(_alive(p) for p in pids) and time.monotonic() < t_end:
            time.sleep(0.02)
        left = [p for p in pids if _alive(p)]
        assert not left, f"workers still running after their parent was killed: {left}"
    finally:
        if parent.poll() is None:
            parent.kill()
        for p in (pids if "pids" in locals() else []):
            if _alive(p):
                os.kill(p, signal.SIGKILL)


def test_a_dead_estimator_is_replaced_and_fits_again():
    t = np.arange(0.0, 12.0, 0.01)
    p = np.column_stack([np.zeros_like(t), np.zeros_like(t), 0.2 * np.sin(1.3 * t)])
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    e = EstimatorWorker(EstimatorConfig()).start()
    try:
        e._proc.kill()
        e._proc.join(10)
        assert not e.alive
        e.restart()
        assert e.alive and e.restarts == 1
        e.submit(t, p, q)
        got, t_end = None, time.monotonic() + 60.0
        while got is None and time.monotonic() < t_end:
            got = e.poll()
            time.sleep(0.01)
        # the heave's sine, from the fresh process
        assert got is not None and hasattr(got, "motion"), got
        heave = max(got.motion.heave, key=lambda s: s.amplitude)
        assert abs(heave.amplitude - 0.2) < 0.01 and abs(heave.omega_radps - 1.3) < 0.01, heave
    finally:
        e.close()
