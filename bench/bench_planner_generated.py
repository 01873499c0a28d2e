"""The planner on 50 generated scenarios against the planner before the staged solve, in one run.

    .venv/bin/python -m bench.bench_planner_generated [--count 50] [--seed 2026] [--starts 8]
        [--old-wall-s 20] [--runs 5] [--no-write]

Per scenario (planner.generate, seed --seed): the default plan (planner.api.plan: staged, no polish),
the same plan with the polish stage (``plan(polish=True)``: how far it moves t_f, at what cost),
the best of --starts random starts (``plan(seed=k)``, the paper's randomised guesses through the
same staged solve) as the reference t_f, and the old planner (git commit 7c72ec3, exported into a
temporary folder and run in a worker process of its own, fed the scenario as a TOML file) on the
same scenario right after, so both see the same machine load. Solve times exclude building the
solver (reported apart). The old planner's solves are bounded by --old-wall-s of wall time each
(its own default is 60 s).

Then paper-fig6 and paper-fig7 at N=185: cold solve (medians of --runs), the warm replan of
bench_planner (deck phase +0.05 s, start moved up to 5 cm), both planners alternating.

Writes its section of bench/RESULTS.md between its markers (``--no-write``: print only).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import write_results_section
from planner.api import CHECK_TOLERANCE, Replanner, plan
from planner.generate import BENCH_SEED, generate, scenario_to_toml
from planner.scenario import StartState, load_scenario

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- ==== planner generated (bench_planner_generated) ==== -->", "<!-- ==== end planner generated ==== -->"
OLD_COMMIT = "7c72ec3"

# The old planner's worker: reads one JSON request per line, answers one JSON line.
_WORKER = r'''
import json, sys, time
import numpy as np
from planner.api import plan, Replanner
from planner.nlp import SolverOptions
from planner.scenario import load_scenario, StartState
for line in sys.stdin:
    req = json.loads(line)
    s = load_scenario(req["path"])
    opts = SolverOptions(max_wall_time_s=req["wall_s"])
    if req["kind"] == "plan":
        t = time.perf_counter()
        r = plan(s, options=opts)
        ans = {"status": r.status, "t_f_s": r.t_f_s, "solve_s": r.solve_time_s, "build_s": r.build_time_s,
               "iterations": r.iterations, "max_violation": r.check.max_violation}
    else:   # warm replan as bench_planner: last = a cold plan, start moved, deck phase +0.05 s
        rng = np.random.default_rng(req["seed"])
        rp = Replanner(s.vehicle, s.planner.segments, s.platform, len(s.obstacles), opts)
        rp.last = plan(s, options=opts).solution
        moved = StartState(tuple(np.array(s.start.position_m) + rng.uniform(-0.05, 0.05, 3)), s.start.velocity_mps, s.start.euler_rad)
        sol, _, dt, warm = rp.replan(moved, s.platform, 0.05, s.obstacles)
        ans = {"warm_s": dt, "iterations": sol.iterations, "ok": bool(warm and sol.success)}
    print(json.dumps(ans), flush=True)
'''


class OldPlanner:
    """The planner of commit 7c72ec3 in a process of its own (its modules share our names)."""

    def __init__(self, tmp: Path):
        src = tmp / "old"
        src.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", OLD_COMMIT], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
        (tmp / "worker.py").write_text(_WORKER)
        self.proc = subprocess.Popen([sys.executable, str(tmp / "worker.py")], cwd=src, env={**os.environ, "PYTHONPATH": str(src)},
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)

    def ask(self, **req) -> dict:
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(30)


def _pct(a: float, b: float) -> float:
    return 100.0 * (a / b - 1.0)


def _q(xs, q):
    return float(np.percentile(np.asarray(xs, float), q)) if xs else float("nan")


def generated(old: OldPlanner, tmp: Path, seed: int, count: int, starts: int, old_wall_s: float):
    rows = []
    for s in generate(seed, count):
        path = tmp / f"{s.name}.toml"
        path.write_text(scenario_to_toml(s))
        r = plan(s)
        rp = plan(s, polish=True)
        refs = [plan(s, seed=k) for k in range(starts)]
        ok_refs = [x.t_f_s for x in refs if x.solved]
        best = min(ok_refs) if ok_refs else float("nan")
        o = old.ask(kind="plan", path=str(path), wall_s=old_wall_s)
        row = {"name": s.name, "n": s.planner.segments, "obstacle": bool(s.obstacles),
               "solved": r.solved and r.check.max_violation <= CHECK_TOLERANCE, "status": r.status,
               "t_f_s": r.t_f_s, "solve_s": r.solve_time_s, "build_s": r.build_time_s, "iterations": r.iterations,
               "polish_ms": 1e3 * rp.polish_delta_t_f_s, "polish_kept": rp.polished,
               "polish_extra_s": rp.solve_time_s - r.solve_time_s, "polish_it": rp.iterations - r.iterations,
               "best_s": best, "refs_converged": len(ok_refs),
               "gap_pct": _pct(r.t_f_s, best) if r.solved and ok_refs else float("nan"),
               "old_solved": o["status"] == "solved" and o["max_violation"] <= CHECK_TOLERANCE,
               "old_status": o["status"], "old_t_f_s": o["t_f_s"], "old_solve_s": o["solve_s"],
               "old_iterations": o["iterations"],
               "old_gap_pct": _pct(o["t_f_s"], best) if o["status"] == "solved" and ok_refs else float("nan")}
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def papers(old: OldPlanner, runs: int, old_wall_s: float):
    out = []
    for name in ("paper-fig6", "paper-fig7"):
        path = ROOT / "scenarios" / f"{name}.toml"
        s = load_scenario(path)
        cold, cold_it, old_cold, old_it, tf, old_tf, build = [], [], [], [], None, None, None
        for _ in range(runs):
            r = plan(s)
            build = r.build_time_s if build is None else build
            cold.append(r.solve_time_s)
            cold_it.append(r.iterations)
            tf = r.t_f_s
            o = old.ask(kind="plan", path=str(path), wall_s=old_wall_s)
            old_cold.append(o["solve_s"])
            old_it.append(o["iterations"])
            old_tf = o["t_f_s"]
        rng = np.random.default_rng(1)
        rp = Replanner(s.vehicle, s.planner.segments, s.platform, len(s.obstacles))
        warm, warm_it, warm_ok, old_warm, old_warm_it = [], [], 0, [], []
        for k in range(runs):
            rp.last = plan(s).solution
            moved = StartState(tuple(np.array(s.start.position_m) + rng.uniform(-0.05, 0.05, 3)),
                               s.start.velocity_mps, s.start.euler_rad)
            sol, _, dt, was_warm = rp.replan(moved, s.platform, 0.05, s.obstacles)
            warm.append(dt)
            warm_it.append(sol.iterations)
            warm_ok += int(was_warm and sol.success)
            o = old.ask(kind="warm", path=str(path), wall_s=old_wall_s, seed=k)
            old_warm.append(o["warm_s"])
            old_warm_it.append(o["iterations"])
        out.append({"name": name, "t_f_s": tf, "old_t_f_s": old_tf, "build_s": build,
                    "cold_s": statistics.median(cold), "cold_it": statistics.median(cold_it),
                    "old_cold_s": statistics.median(old_cold), "old_cold_it": statistics.median(old_it),
                    "warm_s": statistics.median(warm), "warm_it": statistics.median(warm_it), "warm_ok": warm_ok,
                    "old_warm_s": statistics.median(old_warm), "old_warm_it": statistics.median(old_warm_it)})
        print(json.dumps(out[-1]), flush=True)
    return out


def report(rows, paper_rows, a) -> str:
    n = len(rows)
    new_t = [r["solve_s"] for r in rows]
    old_t = [r["old_solve_s"] for r in rows]
    gaps = [r["gap_pct"] for r in rows if np.isfinite(r["gap_pct"])]
    old_gaps = [r["old_gap_pct"] for r in rows if np.isfinite(r["old_gap_pct"])]
    ratio = [o / x for o, x in zip(old_t, new_t)]
    f = lambda x, spec=".3f": "-" if x is None or not np.isfinite(x) else format(x, spec)  # noqa: E731
    lines = [BEGIN, "## Planner on generated scenarios (bench_planner_generated)", "",
             f"`python -m bench.bench_planner_generated --count {a.count} --seed {a.seed} --starts {a.starts} "
             f"--old-wall-s {a.old_wall_s:g} --runs {a.runs}` on the shared 2-core machine. New: planner.api.plan "
             f"(staged: N=25, then N warm with the multipliers; no polish). Old: commit {OLD_COMMIT}, in its own "
             f"process, each scenario right after the new one; its solves bounded by {a.old_wall_s:g} s of wall time. "
             f"Reference: the best of {a.starts} random starts (the paper's randomised guesses, new solve). "
             f"Solved = IPOPT converged and planner.check within {CHECK_TOLERANCE:g}.", "",
             "| | new | old | old / new |", "|---|---|---|---|",
             f"| solved and checker-clean | {sum(r['solved'] for r in rows)}/{n} | {sum(r['old_solved'] for r in rows)}/{n} | |",
             f"| t_f vs best of {a.starts}: median / worst | {f(_q(gaps, 50), '+.3f')} % / {f(max(gaps) if gaps else None, '+.3f')} % "
             f"| {f(_q(old_gaps, 50), '+.3f')} % / {f(max(old_gaps) if old_gaps else None, '+.3f')} % (solved only) | |",
             f"| within 1 % of the best | {sum(g <= 1.0 for g in gaps)}/{n} | {sum(g <= 1.0 for g in old_gaps)}/{n} | |",
             f"| within 0.3 % of the best | {sum(g <= 0.3 for g in gaps)}/{n} | {sum(g <= 0.3 for g in old_gaps)}/{n} | |",
             f"| solve s p50 / p95 / max | {_q(new_t, 50):.3f} / {_q(new_t, 95):.3f} / {max(new_t):.3f} "
             f"| {_q(old_t, 50):.3f} / {_q(old_t, 95):.3f} / {max(old_t):.3f} "
             f"| {_q(old_t, 50) / _q(new_t, 50):.2f} / {_q(old_t, 95) / _q(new_t, 95):.2f} / {max(old_t) / max(new_t):.2f} |",
             f"| per-scenario time ratio old/new: median (min-max) | | | {_q(ratio, 50):.2f} ({min(ratio):.2f}-{max(ratio):.2f}) |",
             f"| iterations p50 / max | {_q([r['iterations'] for r in rows], 50):.0f} / {max(r['iterations'] for r in rows)} "
             f"| {_q([r['old_iterations'] for r in rows], 50):.0f} / {max(r['old_iterations'] for r in rows)} | |",
             f"| with --polish: kept / took off t_f median, max ms / extra s median, max | "
             f"{sum(r['polish_kept'] for r in rows)}/{n} / {_q([r['polish_ms'] for r in rows], 50):.3f}, "
             f"{max(r['polish_ms'] for r in rows):.3f} / {_q([r['polish_extra_s'] for r in rows], 50):.3f}, "
             f"{max(r['polish_extra_s'] for r in rows):.3f} | | |",
             f"| solver build s (once per structure; N and N=25): median | {_q([r['build_s'] for r in rows], 50):.2f} | | |",
             "", "Not solved, or more than 1 % above the best:", ""]
    bad = [r for r in rows if not r["solved"] or not np.isfinite(r["gap_pct"]) or r["gap_pct"] > 1.0]
    lines += [f"- {r['name']} (N={r['n']}{', sphere' if r['obstacle'] else ''}): new {r['status']}, "
              f"{f(r['gap_pct'], '+.2f')} %; old {r['old_status']}" for r in bad] or ["- none"]
    old_fail = [r for r in rows if not r["old_solved"]]
    lines += ["", f"The old planner did not solve {len(old_fail)}: " +
              "; ".join(f"{r['name']} ({r['old_status']}, {r['old_solve_s']:.1f} s)" for r in old_fail) or "-"]
    lines += ["", "| scenario, N=185 | t_f new / old s | cold new s (it) | cold old s (it) | old / new "
              "| warm replan new s (it, ok) | warm old s (it) | old / new | build new s |",
              "|---|---|---|---|---|---|---|---|---|"]
    for p in paper_rows:
        lines.append(f"| {p['name']} | {p['t_f_s']:.4f} / {p['old_t_f_s']:.4f} | {p['cold_s']:.3f} ({p['cold_it']:.0f}) | "
                     f"{p['old_cold_s']:.3f} ({p['old_cold_it']:.0f}) | {p['old_cold_s'] / p['cold_s']:.2f} | "
                     f"{p['warm_s']:.3f} ({p['warm_it']:.0f}, {p['warm_ok']}/{a.runs}) | {p['old_warm_s']:.3f} "
                     f"({p['old_warm_it']:.0f}) | {p['old_warm_s'] / p['warm_s']:.2f} | {p['build_s']:.2f} |")
    p6 = next((p for p in paper_rows if p["name"] == "paper-fig6"), None)
    p7 = next((p for p in paper_rows if p["name"] == "paper-fig7"), None)
    yes = lambda ok: "met" if ok else "NOT met"  # noqa: E731
    solved = sum(r["solved"] for r in rows)
    within = sum(g <= 1.0 for g in gaps)
    lines += ["", "The planner's targets, this run: "
              f"at least 49/50 solved and checker-clean: {solved}/{n}, {yes(solved >= n - 1)}; "
              f"each within 1 % of the best: {within}/{n}, {yes(within == n)}; "
              f"p50 below 0.5 s: {_q(new_t, 50):.3f} s, {yes(_q(new_t, 50) < 0.5)}; "
              f"p95 below 2 s: {_q(new_t, 95):.3f} s, {yes(_q(new_t, 95) < 2.0)}; "
              f"none over 10 s: max {max(new_t):.3f} s, {yes(max(new_t) <= 10.0)}"
              + ("" if p6 is None else
                 f"; paper-fig6 cold below 0.3 s: {p6['cold_s']:.3f} s, {yes(p6['cold_s'] < 0.3)}; "
                 f"warm below 30 ms: {1e3 * p6['warm_s']:.0f} ms, {yes(p6['warm_s'] < 0.03)}; "
                 f"t_f within 0.3 % of 0.6125 s: {_pct(p6['t_f_s'], 0.6125):+.2f} %, "
                 f"{yes(abs(_pct(p6['t_f_s'], 0.6125)) <= 0.3)}")
              + ("" if p7 is None else f"; paper-fig7 cold below 0.6 s: {p7['cold_s']:.3f} s, {yes(p7['cold_s'] < 0.6)}")
              + ". Why the paper-fig6/7 times are not met: docs/planner.md."]
    lines += ["", f"Medians over {a.runs} runs, new and old alternating. Times are wall seconds on a machine shared "
              "with another engineer's test runs: the ratios, measured side by side, are the figures to compare.", END]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--seed", type=int, default=BENCH_SEED)
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--old-wall-s", type=float, default=20.0)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_planner_generated_") as tmp:
        old = OldPlanner(Path(tmp))
        try:
            rows = generated(old, Path(tmp), a.seed, a.count, a.starts, a.old_wall_s)
            paper_rows = papers(old, a.runs, a.old_wall_s)
        finally:
            old.close()
    text = report(rows, paper_rows, a)
    print(text)
    print(f"({time.perf_counter() - t0:.0f} s)")
    if not a.no_write:
        write_results_section(BEGIN, END, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
