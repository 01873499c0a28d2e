"""Campaign throughput: cases per minute on 1 and 2 worker processes of this machine, and where a
case's time goes.

    .venv/bin/python -m bench.bench_campaign [--repeats 2] [--cases 3] [--no-write]

For each worker count w, one LocalCluster (127.0.0.1, no dashboard, one thread per worker) is
started and warmed with w cases (each worker builds its NLP once); then ``--repeats`` campaigns of
``--cases`` cases of campaigns/lab-deck.toml (another seed each: other deck phases, masses and
winds; the same cases for both worker counts, as a case's cost varies 1-25 s with its phase) go
through campaign.engine.run_campaign against it. Cases per minute: cases over the wall time from
submitting to the last result; the median over the repeats, all repeats pooled, and the ratio
of 2 workers to 1. The per-case split (median wall seconds of the deck's estimate, the plan's
solve, its build, the replans' solves and the closed loop without them) and the closed loop's
speed (simulated over wall seconds, the cases' median and pooled) are over every case that got
that far.

The table replaces the "campaign" section of bench/RESULTS.md (``--no-write``: print only).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from bench import write_results_section

BEGIN, END = "<!-- ==== campaign (bench_campaign) ==== -->", "<!-- ==== end campaign ==== -->"


def _measure(workers: int, repeats: int, n: int, tmp: Path) -> dict:
    from distributed import LocalCluster

    from campaign.engine import read_results, run_campaign
    from campaign.spec import campaigns_dir, load_campaign

    base = load_campaign(campaigns_dir() / "lab-deck.toml")
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, silence_logs=50,
                           env={"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})
    rates, rows, walls = [], [], []
    try:
        warm = dataclasses.replace(base, seed=9000 + workers, fingerprint=f"warm{workers}")
        run_campaign(warm, tmp / f"w{workers}-warm", count=workers, scheduler=cluster.scheduler_address)
        for r in range(repeats):
            spec = dataclasses.replace(base, seed=100 + r, fingerprint=f"b{workers}-{r}")
            t = time.perf_counter()
            run_campaign(spec, tmp / f"w{workers}-{r}", count=n, scheduler=cluster.scheduler_address)
            walls.append(time.perf_counter() - t)
            rates.append(n / walls[-1] * 60.0)
            rows += read_results(tmp / f"w{workers}-{r}" / "results.jsonl")
            print(f"  {workers} worker(s), repeat {r + 1}: {rates[-1]:.1f} cases/min", file=sys.stderr, flush=True)
    finally:
        cluster.close()
    fly = [x for x in rows if x.get("fly_time_s")]
    med = lambda key, rs: statistics.median(x[key] for x in rs) if rs else float("nan")  # noqa: E731
    # the split over the cases that got that far: a case with no estimate has no plan, one with no
    # plan is not flown
    fitted = [x for x in rows if x.get("estimate_fitted")]
    planned = [x for x in fitted if x.get("solve_wall_s")]
    return {"workers": workers, "rate": statistics.median(rates), "rates": rates, "cases": len(rows),
            "pooled": len(rows) / sum(walls) * 60.0,
            "estimate_s": med("estimate_time_s", fitted), "plan_s": med("solve_wall_s", planned),
            "build_s": med("build_time_s", planned), "fly_s": med("fly_time_s", fly),
            "replan_s": med("replan_time_s", fly), "replans": med("replans", fly),
            "x_real_time_median": med("fly_x_real_time", fly),
            "x_real_time": sum(x["simulated_s"] for x in fly) / sum(x["fly_time_s"] for x in fly) if fly else float("nan"),
            "landed": sum(x["outcome"] == "landed" for x in rows)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # 3 x 3 (with the estimate and the replans) took 648 s on the 2-core host at load 4-8.7 from other
    # work, 529 s of CPU: 2 x 3 keeps a run near 6 minutes there
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--cases", type=int, default=3)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        res = [_measure(w, a.repeats, a.cases, Path(d)) for w in (1, 2)]
    wall = time.perf_counter() - t0
    load = os.getloadavg()[0]
    out = [BEGIN, "## Campaigns (bench_campaign)", "",
           f"`python -m bench.bench_campaign --repeats {a.repeats} --cases {a.cases}` on the "
           f"{os.cpu_count()}-core machine (load average {load:.1f} at the end, shared with other work; {wall:.0f} s in all): "
           "campaigns/lab-deck.toml cases (N = 100, deck phase, mass +-20 %, wind 0-3 m/s, the deck estimated "
           "from 20 s of 120 Hz mocap with 0.5 mm of noise) on a LocalCluster.", "",
           "| workers | cases/min (median) | per repeat | pooled | cases timed | estimate s | plan s | build s | replans "
           "(median) | replan s | fly s | closed loop x real time (median / pooled) | within the aims |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res:
        out.append(f"| {r['workers']} | {r['rate']:.1f} | {', '.join(f'{x:.1f}' for x in r['rates'])} | {r['pooled']:.1f} | "
                   f"{r['cases']} | {r['estimate_s']:.2f} | {r['plan_s']:.2f} | {r['build_s']:.2f} | {r['replans']:g} | "
                   f"{r['replan_s']:.2f} | {r['fly_s']:.2f} | "
                   f"{r['x_real_time_median']:.1f} / {r['x_real_time']:.1f} | {r['landed']}/{r['cases']} |")
    out += ["", f"2 workers / 1 worker: {res[1]['rate'] / res[0]['rate']:.2f}x (medians), "
            f"{res[1]['pooled'] / res[0]['pooled']:.2f}x (pooled). Per case, medians of wall seconds: estimate (the "
            "deck's fit), plan (the solve), build (the NLP's, 0 once a worker has it), replan (the solves of the "
            "replans while it lands, summed per case), fly (the closed loop without them). Closed "
            "loop x real time: simulated seconds (hover and landing) over the loop's wall seconds, the median of the "
            "cases and their sums' ratio (target: 20). Each worker built its NLP in a warm-up case first (not timed). "
            "Cases per minute: cases over the wall time from submitting them to the last result, one run_campaign "
            "per repeat against the running cluster.", END]
    text = "\n".join(out)
    print(text)
    if not a.no_write:
        write_results_section(BEGIN, END, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
