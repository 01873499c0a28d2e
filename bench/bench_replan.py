"""Replans from inside a landing: warm from the last solution against the rest of the flown plan.

    .venv/bin/python -m bench.bench_replan [--scenario lab-deck] [--phases 8] [--n 100]

For each of --phases deck phases (t0 = 0, 4/phases, ... s) a flyable plan is solved cold; then
replans start on it at 0.6, 1.0 and 1.4 s (when at least 0.8 s is left, as the flight's
``no_replan_last_s``), from its own state there, held to the landing's approach from where it began
(gcs.flight_logic.replan_approach_share), each solved three ways by the flight's
``Replanner.replan`` from the first plan (its multipliers, and its deck clearance or not, as the
flight's replans keep the plan's):

* ``warm, last solution``: warm-started from the first plan's primal and multipliers (what
  Replanner did before the tail guess);
* ``cold, tail guess``: from the rest of the plan (planner.guess.tail_guess), cold;
* ``warm, tail guess``: the same primal with the first plan's multipliers (what the flight does).

"Consistent" counts replans that land within 2 % of when the plan they replace does (the rest
of a time-optimal plan is time-optimal from there on). Solves are bounded as the flight's planner
bounds them in a dry run (gcs.planner_worker.flight_solver_options, on the latency model: 1000
iterations and the iterations it charges 6 s for), so the counts are the same on any host; the
times are this host's wall time.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from controller.tracking import TrajectorySampler
from gcs.flight_logic import replan_approach_share, start_on_plan
from gcs.planner_worker import flight_solver_options
from planner.api import Replanner
from planner.flyable import flyable
from planner.guess import tail_guess
from planner.nlp import approach_first_sample
from planner.scenario import load_scenario
from bench import sweep_parser

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
HANDOVERS_S = (0.6, 1.0, 1.4)
VARIANTS = ("warm, last solution", "cold, tail guess", "warm, tail guess")


def run(name: str, phases: int, n: int) -> dict:
    sc = flyable(load_scenario(SCENARIOS / f"{name}.toml"))
    ap = sc.planner.approach
    rp = Replanner(sc.vehicle, n, sc.platform, 0, flight_solver_options(modelled=True), approach=ap)
    res = {v: [] for v in VARIANTS}     # (solved, t_f / time left, wall seconds)
    for t0 in np.linspace(0.0, 4.0, phases, endpoint=False):
        rp.last = None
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
            g = tail_guess(traj.position_m, traj.velocity_mps, traj.acceleration_mps2, traj.euler_rad[:, 2],
                           traj.t_s, th, n)
            # each variant as Replanner.replan solves it, from the first plan (its multipliers, and
            # its deck clearance or not: the flight's replans keep the plan's)
            for v, kw in ((VARIANTS[0], {}), (VARIANTS[1], {"guess": g, "allow_warm": False}),
                          (VARIANTS[2], {"guess": g})):
                rp.last = first
                t = time.perf_counter()
                sol, _, _, _ = rp.replan(start, sc.platform, float(t0) + th, approach_share=share, **kw)
                res[v].append((sol.success, sol.t_f_s / left, time.perf_counter() - t))
    return res


def main() -> None:
    ap = sweep_parser(__doc__)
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
