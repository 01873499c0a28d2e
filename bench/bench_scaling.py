"""MUMPS' scaling inside IPOPT, off against on, on the first plan of campaign cases.

    .venv/bin/python -m bench.bench_scaling [--specs lab-deck,paper-fig6] [--cases 12]

For the first --cases cases of each campaign spec (campaigns/NAME.toml) the case's first plan is
solved as campaign.case.run_case solves it (the deck estimated from the case's simulated mocap, the
scenario made flyable, planner.api.Replanner cold from the flight's default guesses, the deck
clearance stage, the flight's bounds on the dry run's latency model) twice: with MUMPS' scaling off
(mumps_scaling 0, mumps_permuting_scaling 0: the flight's options before) and on (77 and 7, IPOPT's
defaults: gcs.planner_worker.flight_solver_options now), the order alternating case by case, each
on a solver built for it. Reported per variant: plans solved, CPU seconds of the plan (the thread's)
p50 / p95 / max and their sum, plans over 15 s of CPU (near IPOPT's 18 s CPU guard per solve,
whose stop depends on the host), iterations p50; then t_f of the plans both solved: equal (within
1 ms), shorter or longer with scaling on.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from dataclasses import replace

SPECS = ("lab-deck", "paper-fig6")
GUARD_NEAR_S = 15.0


def variants():
    from gcs.planner_worker import flight_solver_options
    on = flight_solver_options(modelled=True)
    off = replace(on, ipopt={**on.ipopt, "ipopt.mumps_scaling": 0, "ipopt.mumps_permuting_scaling": 0})
    return {"off": off, "on": on}


def plan_once(case, options) -> dict:
    """The case's first plan as campaign.case.run_case solves it, on ``options``."""
    from campaign.case import first_plan
    fp = first_plan(case, options)
    if not fp.estimate.fitted or fp.infeasible is not None:
        return {"estimate": False}
    sol = fp.solution
    return {"estimate": True, "ok": fp.solved, "status": sol.status, "iterations": int(sol.iterations),
            "cpu_s": fp.solve_cpu_s, "t_f_s": float(fp.trajectory.t_f_s) if fp.solved else None}


def _pct(x: list[float], q: float) -> float:
    x = sorted(x)
    return x[min(len(x) - 1, int(round(q * (len(x) - 1))))] if x else float("nan")


def table(rows: list[tuple[str, int, dict]]) -> str:
    out = ["| MUMPS scaling | plans solved | plan CPU s p50 / p95 / max | CPU s, all | plans over 15 s CPU | "
           "iterations p50 |", "|---|---|---|---|---|---|"]
    for v in ("off", "on"):
        rs = [r[v] for _, _, r in rows if r[v]["estimate"]]
        cpu = [r["cpu_s"] for r in rs]
        its = [r["iterations"] for r in rs]
        out.append(f"| {v} | {sum(r['ok'] for r in rs)} / {len(rs)} | {_pct(cpu, 0.5):.2f} / {_pct(cpu, 0.95):.2f} / "
                   f"{max(cpu):.2f} | {sum(cpu):.1f} | {sum(c > GUARD_NEAR_S for c in cpu)} | "
                   f"{statistics.median(its):.0f} |")
    both = [(r["off"]["t_f_s"], r["on"]["t_f_s"]) for _, _, r in rows
            if r["off"].get("ok") and r["on"].get("ok")]
    same = sum(abs(a - b) <= 1e-3 for a, b in both)
    shorter = [(b - a) for a, b in both if b < a - 1e-3]
    longer = [(b - a) for a, b in both if b > a + 1e-3]
    out.append("")
    out.append(f"t_f of the {len(both)} plans both solved: {same} equal within 1 ms, {len(shorter)} shorter with "
               f"scaling on ({', '.join(f'{d:+.2f}' for d in shorter) or '-'} s), {len(longer)} longer "
               f"({', '.join(f'{d:+.2f}' for d in longer) or '-'} s).")
    unsolved = [f"{spec} {k} ({v}: {r[v]['status']}, {r[v]['cpu_s']:.1f} s)" for spec, k, r in rows
                for v in ("off", "on") if r[v]["estimate"] and not r[v]["ok"]]
    out.append(f"Not solved: {'; '.join(unsolved) or 'none'}.")
    off = sum(r["off"]["cpu_s"] for _, _, r in rows if r["off"]["estimate"])
    on = sum(r["on"]["cpu_s"] for _, _, r in rows if r["on"]["estimate"])
    out.append(f"All CPU, off / on in this run: {off / on:.2f}.")
    return "\n".join(out)


def main(argv=None) -> int:
    from campaign.spec import campaigns_dir, case_spec, load_campaign
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--specs", default=",".join(SPECS), help="campaign specs in campaigns/, comma-separated")
    ap.add_argument("--cases", type=int, default=12, help="the first cases of each spec")
    a = ap.parse_args(argv)
    names = [s for s in a.specs.split(",") if s]
    missing = [s for s in names if not (campaigns_dir() / f"{s}.toml").exists()]
    if missing or not names:
        ap.error(f"--specs {a.specs}: expected names of campaigns/*.toml")
    if a.cases < 1:
        ap.error(f"--cases {a.cases}: expected at least 1")
    vs = variants()
    rows = []
    for name in names:
        spec = load_campaign(campaigns_dir() / f"{name}.toml")
        for k in range(a.cases):
            case = case_spec(spec, k)
            order = ("off", "on") if k % 2 == 0 else ("on", "off")
            r = {v: plan_once(case, vs[v]) for v in order}
            rows.append((name, k, r))
            print(f"  {name} {k}: " + ", ".join(f"{v} {r[v].get('status', 'no estimate')} {r[v].get('cpu_s', 0):.1f} s"
                                               for v in order), file=sys.stderr, flush=True)
    print(f"{a.cases} cases of each of {', '.join(names)}:\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
