"""The lockstep clock: what a round costs, and dry runs on it against free-running ones.

    .venv/bin/python -m bench.bench_lockstep [--runs 2] [--scenarios lab-deck paper-fig6] [--busy 0|2]
                                             [--rounds 20000] [--no-write]

1. **Rounds**: k participant threads of one process (1, 4, 8), each waking every 1 ms of the clock
   at rate 0 (as fast as possible): wall microseconds per round and per participant wake-up.
2. **Dry runs**: ``land fly --dry-run`` of each scenario on the lockstep clock at rate 0 and
   free-running (the host's clock, real time), the variants alternating run by run. Per run: the
   outcome, any failsafe, the first deck contact (truth: cm from the centre, m/s along the normal,
   deg), the setpoint loop's periods on the flight's clock (p50 / max, misses over 15 ms), the wall
   time of the whole dry run, the clock's speed (simulated s per wall s, its master's report) and, in
   lockstep, the median CPU time of a solve over the simulated time the latency model charged.
   ``--busy 2`` runs two CPU burners beside each dry run (nice -19, 0.3 s on, 0.2 s off; the
   tests use 0.5 s on, 0.3 s off). Medians over ``--runs``.

The tables replace the "Lockstep clock" section of bench/RESULTS.md (``--no-write``: print only).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from bench import write_results_section

BEGIN, END = "<!-- ==== lockstep (bench_lockstep) ==== -->", "<!-- ==== end lockstep ==== -->"


def rounds(k: int, n: int) -> dict:
    from timebase.lockstep import MasterProcess
    with tempfile.TemporaryDirectory() as d, MasterProcess(Path(d) / "clock", rate=0.0) as m:
        clock = m.clock

        def loop():
            with clock.participant("p"):
                t = (clock.monotonic_ns() // 1_000_000 + 1) * 1_000_000
                for _ in range(n):
                    clock.sleep_until_ns(t)
                    t += 1_000_000
        th = [threading.Thread(target=loop) for _ in range(k)]
        w0 = time.perf_counter()
        for t in th:
            t.start()
        for t in th:
            t.join()
        wall = time.perf_counter() - w0
    return {"participants": k, "rounds": n, "us_per_round": 1e6 * wall / n, "us_per_wake": 1e6 * wall / (n * k)}


def dry(scenario: str, clock_rate, busy: int) -> dict:
    import json
    from gcs.flight import FlightSettings
    from gcs.fly import dry_run
    from planner.scenario import load_scenario, scenarios_dir
    sc = load_scenario(scenarios_dir() / f"{scenario}.toml")
    from sim.host_load import start_burners, stop_burners
    burners = start_burners(busy, seconds=600.0, on_s=0.3, off_s=0.2)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            w0 = time.perf_counter()
            rep, truth = dry_run(sc, log_dir=Path(tmp) / "logs", workdir=Path(tmp) / "world",
                                 settings=FlightSettings(max_flight_s=60.0), clock_rate=clock_rate)
            wall = time.perf_counter() - w0
            summary = json.loads((rep.run_dir / "summary.json").read_text())
            cpu_per_charge = _cpu_per_charge(rep.run_dir) if clock_rate is not None else None
    finally:
        stop_burners(burners)
    deck = [c for c in truth.get("contacts", []) if c["surface"] == "deck"]
    c = deck[0] if deck else None
    clock = summary.get("clock", {})
    return {"scenario": scenario, "clock": "free-running" if clock_rate is None else f"lockstep x{clock_rate:g}",
            "outcome": rep.outcome, "failsafe": rep.failsafe[0] if rep.failsafe else None,
            "cm": None if c is None else 100 * c["position_error_plane_m"],
            "mps": None if c is None else c["relative_normal_speed_mps"],
            "deg": None if c is None else math.degrees(c["attitude_error_rad"]),
            "p50_ms": rep.loop.get("period_ms_p50"), "max_ms": rep.loop.get("period_ms_max"),
            "misses": rep.loop.get("misses"), "wall_s": wall, "speed": clock.get("speed"),
            "cpu_per_charge": cpu_per_charge}


def _cpu_per_charge(run_dir) -> float | None:
    """The review's figure: the median over the run's solved plans of their CPU over the charge."""
    from flightlog.metrics import planner_cpu_over_model
    from flightlog.reader import read_run
    from flightlog.series import extract
    return planner_cpu_over_model(extract(read_run(run_dir).mcap.messages))


def _med(rows, key):
    v = [r[key] for r in rows if r[key] is not None]
    return statistics.median(v) if v else None


def _f(x, fmt):
    return "-" if x is None else format(x, fmt)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--scenarios", nargs="+", default=["lab-deck", "paper-fig6"])
    ap.add_argument("--busy", type=int, default=0, choices=(0, 1, 2, 3, 4))
    ap.add_argument("--rounds", type=int, default=20000)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    if a.runs < 1 or a.rounds < 100:
        ap.error("--runs must be >= 1 and --rounds >= 100")
    out = [BEGIN, "## Lockstep clock (bench_lockstep)", "",
           f"`python -m bench.bench_lockstep --runs {a.runs} --busy {a.busy}` on the 2-core machine "
           f"(timebase.lockstep; the dry run's processes all on one simulated clock).", "",
           "| participants | µs per round | µs per wake-up |", "|---|---|---|"]
    for k in (1, 4, 8):
        r = rounds(k, a.rounds // k)
        print(r, flush=True)
        out.append(f"| {k} | {r['us_per_round']:.1f} | {r['us_per_wake']:.1f} |")
    out += ["", "| scenario | clock | landed | failsafes | contact cm | m/s | deg | loop p50 / max ms | misses "
            "| wall s | clock speed | solve CPU / charge |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for sc in a.scenarios:
        rows = {0.0: [], None: []}
        for _ in range(a.runs):
            for rate in (0.0, None):
                r = dry(sc, rate, a.busy)
                print(r, flush=True)
                rows[rate].append(r)
        for rate, rs in rows.items():
            fs = sorted({r["failsafe"] for r in rs if r["failsafe"]})
            out.append(f"| {sc} | {rs[0]['clock']} | {sum(r['outcome'] == 'landed' for r in rs)}/{len(rs)} | "
                       f"{', '.join(fs) or '-'} | {_f(_med(rs, 'cm'), '.2f')} | {_f(_med(rs, 'mps'), '+.3f')} | "
                       f"{_f(_med(rs, 'deg'), '.2f')} | {_f(_med(rs, 'p50_ms'), '.2f')} / {_f(_med(rs, 'max_ms'), '.2f')} | "
                       f"{_f(_med(rs, 'misses'), '.0f')} | {_f(_med(rs, 'wall_s'), '.0f')} | {_f(_med(rs, 'speed'), '.2f')} | "
                       f"{_f(_med(rs, 'cpu_per_charge'), '.2f')} |")
    out += ["", f"Medians over {a.runs} run(s) per row; the rows of one scenario alternated run by run. The clock's "
            "speed: simulated over wall time from the first participant's join to the last instant one asked for. "
            "Solve CPU / charge: the median over a run's "
            "solved plans of the CPU time a solve took here over the simulated time the planner worker's "
            "latency model charged for it (gcs/planner_worker.py).", END]
    text = "\n".join(out)
    print(text)
    if not a.no_write:
        write_results_section(BEGIN, END, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
