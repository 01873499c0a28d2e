"""The socket-free closed loop's speed against real time, this tree against another commit, in one run.

    .venv/bin/python -m bench.bench_closed_loop [--against 39f0d67] [--cases 3] [--rounds 5] [--reps 3] [--no-write]

The first ``--cases`` cases of campaigns/lab-deck.toml are planned once here (as campaign.case
plans them: the deck estimated, the flight's solver bounds, cold); then each round flies every plan
``--reps`` times in sim.vehicle_closed_loop.fly_trajectory, as campaign.case.run_case does (the
true vehicle, wind and gusts, mocap noise and latency, MRAC, rate mode, a 2 s hover (the same on both trees); without the
replans, whose solves are the planner's time, not the loop's), once in a child process on this
tree's code and once on ``--against``'s (``git archive`` of it into a temporary folder, the same
venv), the order of the two alternating round by round. x real time: simulated over wall seconds
of one flight; per tree the median over rounds of each case's fastest repeat, pooled over the
cases (their simulated seconds over their wall seconds); the ratio is this tree's over the other's.
The touchdown of every flight (time, position, speed and attitude errors as repr of the floats)
and a SHA-256 of its flown samples (position, reference, thrust at every tick) are compared
between the trees: "identical" means every bit.

The table replaces the "closed loop" section of bench/RESULTS.md (``--no-write``: print only).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import write_results_section

# the default to compare with: the commit before the loop's float paths (`make bench` then shows what they brought)
BEFORE_FLOAT_PATHS = "39f0d67"
BEGIN, END = "<!-- ==== closed loop (bench_closed_loop) ==== -->", "<!-- ==== end closed loop ==== -->"
ROOT = Path(__file__).resolve().parent.parent

# what a child runs (cwd and sys.path[0]: the tree measured): fly each pickled (case, plan) reps times
CHILD = r"""
import hashlib, json, math, pickle, sys, time
import numpy as np
import sim
from campaign.case import case_scenario
HOVER_S = 2.0     # not campaign.case's: the trees compared fly the same flight, whatever their campaign models
from controller.tracking import make_controller
from gcs.flight import FlightSettings
from sim.vehicle import Wind, vehicle_params_from_scenario
from sim.vehicle_closed_loop import LoopTiming, Measurement, Tracking, fly_trajectory, lab_tuned_autopilot

def fly(case, traj):
    i = case.inputs
    settings = FlightSettings(segments=i.planner_segments)
    sc = case_scenario(case)
    truth = vehicle_params_from_scenario(sc.vehicle, mass_scale=i.mass_scale)
    a = math.radians(i.wind_direction_deg)
    wind = Wind((i.wind_speed_mps * math.cos(a), i.wind_speed_mps * math.sin(a), 0.0), gust_mps=i.wind_gust_mps,
                seed=i.flight_seed % 2 ** 32)
    return fly_trajectory(traj, sc, truth, make_controller(sc.vehicle, use_mrac=settings.use_mrac), wind,
                          autopilot=lab_tuned_autopilot(truth, sc.vehicle),
                          deck_half_size_m=settings.touchdown.deck_half_size_m,
                          timing=LoopTiming(rate_hz=settings.loop.rate_hz, t_hover_s=HOVER_S),
                          measurement=Measurement(delay_ticks=int(round(i.mocap_delay_s * settings.loop.rate_hz)),
                                                  position_noise_m=i.mocap_position_noise_m,
                                                  velocity_noise_mps=i.mocap_velocity_noise_mps, seed=i.flight_seed),
                          tracking=Tracking(press_depth_m=settings.descent.press_depth_m,
                                            press_align_deg=settings.descent.press_align_deg,
                                            tilt_align_s=settings.descent.tilt_align_s,
                                            rate_lead_s=settings.descent.rate_lead_s,
                                            setpoint_mode="rates" if settings.rate_mode else "attitude+rates"))

plans = pickle.load(open(sys.argv[1], "rb"))
reps = int(sys.argv[2])
out = {"sim": sim.__file__, "cases": []}
for case, traj in plans:
    walls, cpus = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.thread_time()
        r = fly(case, traj)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.thread_time() - c0)
    c = r.contact
    digest = hashlib.sha256(b"".join(np.ascontiguousarray(a, float).tobytes()
                                     for a in (r.t_s, r.position_m, r.reference_m, r.thrust_normalized))).hexdigest()
    out["cases"].append({"case": case.inputs.index, "walls": walls, "cpus": cpus, "simulated_s": HOVER_S + float(r.t_s[-1]) + 0.01,
                         "touchdown": None if c is None else [c.surface, repr(c.t_s), repr(c.position_error_plane_m),
                                                              repr(c.relative_normal_speed_mps), repr(c.attitude_error_rad)],
                         "sha256": digest})
print(json.dumps(out))
"""


def _plans(n: int, path: Path) -> None:
    from campaign.case import first_plan
    from campaign.spec import campaigns_dir, case_spec, load_campaign

    spec = load_campaign(campaigns_dir() / "lab-deck.toml")
    plans = []
    for k in range(n * 3):          # the first n cases that plan (a case may have no plan)
        case = case_spec(spec, k)
        fp = first_plan(case)
        if fp.solved:
            plans.append((case, fp.trajectory))
        if len(plans) == n:
            break
    path.write_bytes(pickle.dumps(plans))


def _child(tree: Path, plans: Path, reps: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", CHILD, str(plans), str(reps)], cwd=tree, env=env, check=True,
                         capture_output=True, text=True, timeout=900)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if Path(res["sim"]).resolve().parent.parent != tree.resolve():
        raise RuntimeError(f"the child in {tree} imported {res['sim']}")
    return res


def _x_real_time(rounds: list[dict], key: str = "walls") -> tuple[float, list[float]]:
    """(pooled, per case): each case's median over rounds of its fastest repeat (``key``: wall or CPU seconds)."""
    n = len(rounds[0]["cases"])
    walls = [statistics.median(min(r["cases"][k][key]) for r in rounds) for k in range(n)]
    sims = [rounds[0]["cases"][k]["simulated_s"] for k in range(n)]
    return sum(sims) / sum(walls), [s / w for s, w in zip(sims, walls)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", default=BEFORE_FLOAT_PATHS, help="the commit (or branch) to compare with")
    ap.add_argument("--cases", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    found = subprocess.run(["git", "rev-parse", "--short", "--verify", "--quiet", a.against + "^{commit}"], cwd=ROOT,
                           capture_output=True, text=True)
    if found.returncode != 0:
        print(f"--against {a.against}: expected a commit of this checkout's history (a shallow clone may not have it)",
              file=sys.stderr)
        return 2
    rev = found.stdout.strip()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, check=True, capture_output=True,
                          text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, check=True,
                           capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="bench-closed-loop-") as d:
        d = Path(d)
        other = d / "other"
        other.mkdir()
        archive = subprocess.run(["git", "archive", a.against], cwd=ROOT, check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(other)], input=archive, check=True)
        plans = d / "plans.pkl"
        _plans(a.cases, plans)
        runs = {"this": [], "other": []}
        for k in range(a.rounds):
            order = ("this", "other") if k % 2 == 0 else ("other", "this")
            for name in order:
                runs[name].append(_child(ROOT if name == "this" else other, plans, a.reps))
            print(f"  round {k + 1}/{a.rounds}", file=sys.stderr, flush=True)
    wall = time.perf_counter() - t0
    this, this_cases = _x_real_time(runs["this"])
    that, that_cases = _x_real_time(runs["other"])
    this_cpu, that_cpu = _x_real_time(runs["this"], "cpus")[0], _x_real_time(runs["other"], "cpus")[0]
    same = all(r["cases"][k]["touchdown"] == runs["other"][0]["cases"][k]["touchdown"]
               and r["cases"][k]["sha256"] == runs["other"][0]["cases"][k]["sha256"]
               for r in runs["this"] + runs["other"] for k in range(len(r["cases"])))
    load = os.getloadavg()[0]
    label = f"{head}{' + uncommitted changes' if dirty else ''}"
    out = [BEGIN, "## The closed loop against real time (bench_closed_loop)", "",
           f"`python -m bench.bench_closed_loop --against {a.against} --cases {a.cases} --rounds {a.rounds} --reps {a.reps}` "
           f"on the {os.cpu_count()}-core machine (load average {load:.1f} at the end, shared with other work; {wall:.0f} s "
           f"in all): the plans of {a.cases} campaigns/lab-deck.toml cases flown by sim.vehicle_closed_loop as a campaign "
           "case flies them (no replans), this tree and the other in alternating child processes.", "",
           "| code | x real time (wall, pooled) | per case (wall) | x real time (CPU, pooled) | touchdown and every flown "
           "sample |",
           "|---|---|---|---|---|",
           f"| {a.against} ({rev}) | {that:.1f} | {', '.join(f'{x:.1f}' for x in that_cases)} | {that_cpu:.1f} | - |",
           f"| this tree ({label}) | {this:.1f} | {', '.join(f'{x:.1f}' for x in this_cases)} | {this_cpu:.1f} | "
           f"{'identical (every bit)' if same else 'DIFFERENT'} |", "",
           f"This tree / {a.against}: {this / that:.2f}x on wall seconds, {this_cpu / that_cpu:.2f}x on CPU seconds "
           "(the thread's: less disturbed by the other work on a shared host). x real time: a flight's simulated "
           "seconds (2 s hover and the landing) over its wall (or CPU) seconds; per case the median over the rounds "
           "of its fastest repeat, pooled: the cases' simulated seconds over their seconds (target: 20).", END]
    text = "\n".join(out)
    print(text)
    if not a.no_write:
        write_results_section(BEGIN, END, text)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
