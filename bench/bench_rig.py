"""Benchmark of the rig's profile streaming loop: achieved rate and jitter at 100 Hz for 30 s.

The loop streams lab-deck's platform motion to the software rig (three emulated CiA 402 drives
on python-can's virtual bus, in this process, as in ``rig move --dry-run``): per period three
RPDOs and a SYNC out, three TPDOs back. Run: ``.venv/bin/python -m bench.bench_rig [--runs N]``.
Figures are medians over the runs (and each run's own p99/max).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import uuid

import numpy as np

from planner.scenario import load_scenario, scenarios_dir
from rig.bus import CanBus
from rig.config import BusSettings, default_rig_path, load_rig
from rig.kinematics import DeckPose
from rig.profile import scenario_profile
from rig.rig import Rig
from rig.stream import lateness_stats, loop_stats, stream_profile, tracking_errors
from sim.rig_emulator import SoftwareRig


def one_run(duration_s: float) -> dict:
    cfg = load_rig(default_rig_path())
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    prof = scenario_profile(cfg, sc.platform, duration_s, fade_s=1.0)
    ch = f"bench-rig-{uuid.uuid4().hex}"
    with SoftwareRig(cfg, ch):
        with Rig(cfg, CanBus(BusSettings("virtual", ch)).open()) as rig:
            rig.home()
            rig.move_to(DeckPose.from_array(prof.poses[0]))
            c0 = time.process_time()
            res = stream_profile(rig, prof)
            cpu = time.process_time() - c0
    tr = tracking_errors(cfg, res)
    # the same errors away from disturbances: drop the 20 periods after any period longer than 1.5 T
    err = tr["errors"]                               # row j-1: SYNC j against the command of SYNC j-1
    late = np.flatnonzero(np.diff(res.t_sent_ns) > 1.5 * res.period_s * 1e9)   # SYNC late+1 came late
    calm = np.ones(len(err), bool)
    for i in late:
        calm[i:i + 20] = False
    e = err[calm & np.all(np.isfinite(err), axis=1)]
    out = {**loop_stats(res.t_sent_ns, res.period_s), **lateness_stats(res.t_sched_ns, res.t_sent_ns),
           "completed": res.completed, "stop_reason": res.stop_reason, "cpu_s_per_s": cpu / duration_s,
           "track_max_heave_mm": float(tr["max_abs"][0] * 1e3), "track_rms_heave_mm": float(tr["rms"][0] * 1e3),
           "track_max_roll_deg": float(tr["max_abs"][1] * 57.29578), "track_max_pitch_deg": float(tr["max_abs"][2] * 57.29578),
           "calm_periods": int(len(e)), "calm_max_heave_mm": float(np.max(np.abs(e[:, 0])) * 1e3),
           "calm_max_roll_deg": float(np.degrees(np.max(np.abs(e[:, 1])))),
           "calm_max_pitch_deg": float(np.degrees(np.max(np.abs(e[:, 2])))),
           "slipped_periods": res.slipped_periods}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0)
    a = ap.parse_args()
    runs = [one_run(a.duration) for _ in range(a.runs)]
    keys = [k for k in runs[0] if isinstance(runs[0][k], (int, float)) and not isinstance(runs[0][k], bool)]
    med = {k: statistics.median(r[k] for r in runs) for k in keys}
    print(json.dumps({"runs": a.runs, "duration_s": a.duration, "median": med,
                      "per_run": runs, "all_completed": all(r["completed"] for r in runs)}, indent=1))


if __name__ == "__main__":
    main()
