"""MUMPS' fill-reducing ordering inside IPOPT: AMD against AMF on the flight's cold solves.

    .venv/bin/python -m bench.bench_ordering [--scenario lab-deck] [--phases 8] [--n 100]

For each of --phases deck phases (t0 = 0, 4/phases, ... s) lab-deck's flyable problem is solved
cold from each of the flight's default guesses (planner.guess.default_guesses: the polynomial
one, the deck-riding one), without the deck clearance (solve_cold's first stage), once per
ordering, on the flight's bounds in a dry run (gcs.planner_worker.flight_solver_options on the
latency model). Reported per ordering: solves that converged, their CPU ms per IPOPT iteration
(median), the same for the solves that did not converge (IPOPT wandering: where the KKT is
ill-conditioned and MUMPS delays pivots), and all the CPU; the ratios are this run's, AMD / AMF.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from gcs.planner_worker import flight_solver_options
from planner.api import _w0, compiled_nlp
from planner.flyable import flyable
from planner.guess import default_guesses
from planner.scenario import load_scenario
from bench import sweep_parser

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
ORDERINGS = {"AMD": 0, "AMF": 2}


def run(name: str, phases: int, n: int) -> dict:
    f = flyable(load_scenario(SCENARIOS / f"{name}.toml"))
    base = flight_solver_options(modelled=True)
    out = {}
    for label, order in ORDERINGS.items():
        opts = replace(base, ipopt={**base.ipopt, "ipopt.mumps_pivot_order": order})
        nlp, _ = compiled_nlp(f.vehicle, n, f.platform, len(f.obstacles), opts, f.planner.approach, ("cold",))
        rows = []       # (converged, iterations, CPU s, t_f)
        for t0 in np.linspace(0.0, 4.0, phases, endpoint=False):
            s = replace(f, platform=f.platform.shifted(float(t0)))
            params = nlp.pack_params(s.start, s.platform, 0.0, s.obstacles)
            for g in default_guesses(s.vehicle, s.start, s.platform, 0.0, s.obstacles, n, s.planner.approach):
                c = time.process_time()
                sol = nlp.solve(params, _w0(nlp, g), clearance=False)
                rows.append((sol.success, max(1, sol.iterations), time.process_time() - c, sol.t_f_s))
        out[label] = rows
    return out


def _ms_per_it(rows, converged: bool) -> float:
    x = [1e3 * cpu / it for ok, it, cpu, _ in rows if ok == converged]
    return statistics.median(x) if x else float("nan")


def main() -> None:
    ap = sweep_parser(__doc__)
    a = ap.parse_args()
    res = run(a.scenario, a.phases, a.n)
    print(f"| ordering ({a.scenario}, N = {a.n}, cold solves) | converged | ms / iteration, converged (p50) "
          "| ms / iteration, not converged (p50) | CPU, all (s) |")
    print("|---|---|---|---|---|")
    for label, rows in res.items():
        print(f"| {label} | {sum(r[0] for r in rows)} / {len(rows)} | {_ms_per_it(rows, True):.1f} "
              f"| {_ms_per_it(rows, False):.1f} | {sum(r[2] for r in rows):.1f} |")
    amd, amf = res["AMD"], res["AMF"]
    same = sum(1 for x, y in zip(amd, amf) if x[0] and y[0] and abs(x[3] - y[3]) <= 1e-4)
    both = sum(1 for x, y in zip(amd, amf) if x[0] and y[0])
    print(f"\nAMD / AMF in this run: ms per iteration converged {_ms_per_it(amd, True) / _ms_per_it(amf, True):.2f}, "
          f"not converged {_ms_per_it(amd, False) / _ms_per_it(amf, False):.2f}, all CPU "
          f"{sum(r[2] for r in amd) / sum(r[2] for r in amf):.2f}; t_f within 1e-4 s on {same} of the {both} "
          "solves both converged")


if __name__ == "__main__":
    main()
