"""Flyable planning across deck phases: how many cold solves succeed, and how fast.

    .venv/bin/python -m bench.bench_phases [--scenario lab-deck] [--n 100] [--phases 8] [--wall 6]

`land fly` asks its first plan at whatever phase of the deck's motion the hover happens to end,
so the flyable problem must solve from any of them. For each variant of the envelope and of the
guesses, one cold solve per deck phase t0 = 0, T/phases, ... (T = 4 s), each bounded to --wall
seconds and 1000 iterations, as the flight's planner process bounds them. Variants:

* ``final tilt, 1 guess``: the envelope before this bench (thrust axis within 3 deg of the deck
  normal over the last 10 %, no angular-acceleration bound), the polynomial guess alone;
* ``no tilt window, 1 guess``: today's envelope, the polynomial guess alone;
* ``today``: today's envelope, the polynomial guess and then the deck-riding guess;
* ``today + final tilt 3 / 6 deg``: the same with a final tilt window put back;
* ``today without the align cost``: today's envelope without its align cost (FlightEnvelope.align_cost_s,
  on for decks heaving at 0.5 m/s or more: paper-fig6, not lab-deck).

``--only K`` runs the K-th variant alone (0-based).
"""

from __future__ import annotations

import math
import statistics
from dataclasses import replace
from pathlib import Path

import numpy as np

from planner import guess as guess_mod
from planner.api import plan
from planner.flyable import FlightEnvelope, flyable
from planner.nlp import SolverOptions
from planner.scenario import Approach, load_scenario
from bench import sweep_parser

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def _variants(envelope: FlightEnvelope):
    old = replace(envelope, approach=Approach(0.05, 0.5, final_tilt_rad=math.radians(3.0)),
                  angular_accel_limit_radps2=(1e6, 1e6, 1e6))
    tilt3 = replace(envelope, approach=Approach(0.05, 0.5, final_tilt_rad=math.radians(3.0)))
    tilt6 = replace(envelope, approach=Approach(0.05, 0.5, final_tilt_rad=math.radians(6.0)))
    return [("final tilt, 1 guess", old, False), ("no tilt window, 1 guess", envelope, False),
            ("today", envelope, True), ("today + final tilt 3 deg", tilt3, True),
            ("today + final tilt 6 deg", tilt6, True),
            ("today without the align cost", replace(envelope, align_cost_s=0.0), True)]


def run(name: str, n: int, phases: int, wall_s: float, only: int | None = None) -> list[dict]:
    s = load_scenario(SCENARIOS / f"{name}.toml")
    opts = SolverOptions(max_iter=1000, max_wall_time_s=wall_s)
    rows = []
    original = guess_mod.approach_guess
    try:
        for i, (label, env, second_guess) in enumerate(_variants(FlightEnvelope())):
            if only is not None and i != only:
                continue
            guess_mod.approach_guess = original if second_guess else (lambda *a, **k: None)
            f = flyable(s, env)
            res = [plan(f, n, t0_s=float(t0), options=opts) for t0 in np.linspace(0.0, 4.0, phases, endpoint=False)]
            ok = [r for r in res if r.solved]
            rows.append({"variant": label, "solved": len(ok), "phases": phases,
                         "solve_p50_s": statistics.median(r.solve_time_s for r in res),
                         "solve_max_s": max(r.solve_time_s for r in res),
                         "t_f_range_s": (min(r.t_f_s for r in ok), max(r.t_f_s for r in ok)) if ok else None,
                         "failed": [f"t0={t0:.1f}: {r.ipopt_status}" for t0, r in
                                    zip(np.linspace(0.0, 4.0, phases, endpoint=False), res) if not r.solved]})
    finally:
        guess_mod.approach_guess = original
    return rows


def main() -> None:
    ap = sweep_parser(__doc__)
    ap.add_argument("--wall", type=float, default=6.0)
    ap.add_argument("--only", type=int, default=None)
    a = ap.parse_args()
    rows = run(a.scenario, a.n, a.phases, a.wall, a.only)
    print(f"| variant ({a.scenario}, N = {a.n}) | solved | solve p50 (s) | solve max (s) | t_f range (s) | failed at |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        tf = "-" if r["t_f_range_s"] is None else f"{r['t_f_range_s'][0]:.2f} .. {r['t_f_range_s'][1]:.2f}"
        print(f"| {r['variant']} | {r['solved']} / {r['phases']} | {r['solve_p50_s']:.2f} | {r['solve_max_s']:.2f} "
              f"| {tf} | {'; '.join(r['failed']) or '-'} |")


if __name__ == "__main__":
    main()
