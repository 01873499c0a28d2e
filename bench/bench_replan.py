"""Replans from inside a landing: warm from the last solution against the rest of the flown plan.

    .venv/bin/python -m bench.bench_replan [--scenario lab-deck] [--phases 8] [--n 100]

For each of --phases deck phases (t0 = 0, 4/phases, ... s) a flyable plan is solved cold; then
replans start on it at 0.6, 1.0 and 1.4 s (when at least 0.8 s is left, as the flight's
``no_replan_last_s``), from its own state there, held to the landing's approach from where it began
(gcs.flight_logic.replan_approach_share), each solved three ways on the same compiled NLP:

* ``warm, last solution``: warm-started from the first plan's primal and multipliers (what
  Replanner did before the tail guess);
* ``cold, tail guess``: from the rest of the plan (planner.guess.tail_guess), cold;
* ``warm, tail guess``: the same primal with the first plan's multipliers (what the flight does).

"Consistent" counts replans that land within 2 % of when the plan they replace does (the rest
of a time-optimal plan is time-optimal from there on). Solves bounded to 6 s and 1000 iterations.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from controller.tracking import TrajectorySampler
from gcs.flight_logic import replan_approach_share, start_on_plan
from planner.api import Replanner, _w0
from planner.flyable import flyable
from planner.guess import tail_guess
from planner.nlp import SolverOptions, approach_first_sample
from planner.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
HANDOVERS_S = (0.6, 1.0, 1.4)
VARIANTS = ("warm, last solution", "cold, tail guess", "warm, tail guess")


def run(name: str, phases: int, n: int) -> dict:
    sc = flyable(load_scenario(SCENARIOS / f"{name}.toml"))
    ap = sc.planner.approach
    rp = Replanner(sc.vehicle, n, sc.platform, 0, SolverOptions(max_iter=1000, max_wall_time_s=6.0), approach=ap)
    res = {v: [] for v in VARIANTS}     # (solved, t_f / time left, seconds)
    for t0 in np.linspace(0.0, 4.0, phases, endpoint=False):
        first, traj, _, _ = rp.replan(sc.start, sc.platform, float(t0), allow_warm=False)
        if not first.success:
            continue
        k0 = approach_first_sample(n, ap)
        for th in HANDOVERS_S:
            left = traj.t_f_s - th
            if left < 0.8:
                continue
            share = replan_approach_share(0, traj.t_f_s, int(traj.t_s[k0] * 1e9), int(th * 1e9), ap)
            start = start_on_plan(TrajectorySampler(traj), th)
            rp.last = first
            sol, _, secs, _ = rp.replan(start, sc.platform, float(t0) + th, approach_share=share)
            res[VARIANTS[0]].append((sol.success, sol.t_f_s / left, secs))
            g = tail_guess(traj.position_m, traj.velocity_mps, traj.acceleration_mps2, traj.euler_rad[:, 2],
                           traj.t_s, th, n)
            params = rp.nlp.pack_params(start, sc.platform, float(t0) + th, ())
            kk = approach_first_sample(n, replace(ap, share=share))
            for v, lam in ((VARIANTS[1], (None, None)), (VARIANTS[2], (first.lam_x, first.lam_g))):
                t = time.perf_counter()
                sol = rp.nlp.solve(params, _w0(rp.nlp, g), *lam, approach_from=kk)
                res[v].append((sol.success, sol.t_f_s / left, time.perf_counter() - t))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="lab-deck")
    ap.add_argument("--phases", type=int, default=8)
    ap.add_argument("--n", type=int, default=100)
    a = ap.parse_args()
    res = run(a.scenario, a.phases, a.n)
    print(f"| replan start ({a.scenario}, N = {a.n}) | solved | consistent (t_f within 2 % of the time left) "
          "| t_f / time left, max | solve p50 (s) | solve max (s) |")
    print("|---|---|---|---|---|---|")
    for v, rows in res.items():
        ok = [r for r in rows if r[0]]
        cons = [r for r in ok if abs(r[1] - 1.0) <= 0.02]
        print(f"| {v} | {len(ok)} / {len(rows)} | {len(cons)} / {len(rows)} | "
              f"{max((r[1] for r in ok), default=float('nan')):.2f} | {statistics.median(r[2] for r in rows):.2f} "
              f"| {max(r[2] for r in rows):.2f} |")


if __name__ == "__main__":
    main()
