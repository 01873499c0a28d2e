"""Planner benchmark: cold solve, warm replan, and t_f against many random starts at N=400.

    .venv/bin/python -m bench.bench_planner [--runs 5] [--starts 8] [--scenarios paper-fig6,paper-fig7,lab-deck]

Cold: a new initial guess and a solve with the compiled solver (the build, once per structure,
is reported apart). Warm: the previous solution and multipliers, the deck's phase advanced by
0.05 s and the start moved by up to 5 cm (seeded). Medians over --runs.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from planner.api import Replanner, compiled_nlp, plan
from planner.scenario import StartState, load_scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def bench(name: str, runs: int, starts: int, n: int = 185, n_ref: int = 400) -> dict:
    s = load_scenario(SCENARIOS / f"{name}.toml")
    t = time.perf_counter()
    compiled_nlp(s.vehicle, n, s.platform, len(s.obstacles))
    build = time.perf_counter() - t
    cold, cold_it, tf = [], [], None
    for _ in range(runs):
        r = plan(s, n)
        assert r.solved, r.status
        cold.append(r.solve_time_s)
        cold_it.append(r.iterations)
        tf = r.t_f_s
    rng = np.random.default_rng(1)
    warm, warm_it, warm_ok = [], [], 0
    rp = Replanner(s.vehicle, n, s.platform, len(s.obstacles))
    for _ in range(runs):
        rp.last = plan(s, n).solution
        moved = StartState(tuple(np.array(s.start.position_m) + rng.uniform(-0.05, 0.05, 3)),
                           s.start.velocity_mps, s.start.euler_rad)
        sol, _, dt, was_warm = rp.replan(moved, s.platform, 0.05, s.obstacles)
        warm.append(dt)
        warm_it.append(sol.iterations)
        warm_ok += int(was_warm and sol.success)
    best, conv = np.inf, 0
    t = time.perf_counter()
    for seed in range(starts):
        r = plan(s, n_ref, seed=seed)
        conv += int(r.solved)
        if r.solved:
            best = min(best, r.t_f_s)
    ref_time = time.perf_counter() - t
    return {"scenario": name, "build_s": build, "cold_median_s": statistics.median(cold),
            "cold_iterations": statistics.median(cold_it),
            "t_f_s": tf, "warm_median_s": statistics.median(warm), "warm_iterations": statistics.median(warm_it),
            "warm_ok": f"{warm_ok}/{runs}", "best_t_f_N400_s": best, "random_starts_converged": f"{conv}/{starts}",
            "t_f_vs_best_pct": 100 * (tf / best - 1) if np.isfinite(best) else float("nan"), "ref_time_s": ref_time}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--scenarios", default="paper-fig6,paper-fig7,lab-deck")
    a = ap.parse_args()
    print("| scenario | build s | cold median s (iters) | warm median s (iters, warm ok) | t_f N=185 s "
          "| best t_f N=400 s (random starts converged) | t_f above best |")
    print("|---|---|---|---|---|---|---|")
    for name in a.scenarios.split(","):
        r = bench(name, a.runs, a.starts)
        print(f"| {name} | {r['build_s']:.2f} | {r['cold_median_s']:.3f} ({r['cold_iterations']:.0f}) | "
              f"{r['warm_median_s']:.3f} ({r['warm_iterations']:.0f}, {r['warm_ok']}) | {r['t_f_s']:.4f} | "
              f"{r['best_t_f_N400_s']:.4f} ({r['random_starts_converged']}) | {r['t_f_vs_best_pct']:+.2f} % |", flush=True)


if __name__ == "__main__":
    main()
