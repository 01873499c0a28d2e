"""`land fly --dry-run` benchmark: a ~60 s dry run with replanning, on lab-deck.

    .venv/bin/python -m bench.bench_fly [--runs 3] [--hover 40] [--scenario lab-deck] [--keep DIR] [--rt-priority none|N]

Each run is the whole dry run (software vehicle, NatNet emulator and emulated rig as separate
processes on 127.0.0.1; planner and estimator processes; the ground station's loop, mocap, rig
and recorder threads). The vehicle hovers ``--hover`` seconds at the start while the planner
replans continuously (each plan hands over to the next, warm-started, as in flight), then lands.
Reported per run and as medians: setpoint period p50 / p99 / max, p99 |period - 10 ms|, deadline
misses (period > 15 ms), skipped slots, the tick's own time p99, replan solve time p50 / p90 / max,
replans that arrived after their start (dropped), the outcome and the touchdown (truth). For the
replans asked while the landing flies: how many were asked, solved and took over, their solve
times, and the largest shift of the landing instant a plan that took over brought (time-consistent
hand-over: ~0). And how often the host itself stalled for >= 120 ms (sim.host_stall: a separate
process that sleeps 5 ms at a time), which explains a long period or a mocap-stale abort.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
from pathlib import Path

import numpy as np


def _run_figures(run_dir: Path) -> tuple[list[dict], dict]:
    """From the run's log, read once: every ``replan`` event's fields, and the replans asked after
    the landing started (flightlog.metrics.in_flight_replans) as this bench reports them."""
    from flightlog.metrics import in_flight_replans
    from flightlog.reader import read_run
    from flightlog.series import extract
    d = extract(read_run(run_dir).mcap.messages)
    r = in_flight_replans(d)
    solved, shifts = r["solved_s"], [abs(x) for x in r["end_shift_s"]]
    return [e.fields for e in d.events if e.kind == "replan"], {
        "flight_replans_asked": len(r["asked"]), "flight_replans_solved": len(solved),
        "flight_replans_took_over": len(r["took_over"]),
        "flight_replan_s_p50": float(np.median(solved)) if solved else None,
        "flight_replan_s_max": float(max(solved)) if solved else None,
        "flight_replan_end_shift_s_max": float(max(shifts)) if shifts else None,
        "flight_replan_start_jump_m_max": float(max(r["start_jump_m"])) if r["start_jump_m"] else None}


def one_run(hover_s: float, scenario: str = "lab-deck", keep_dir: str | None = None,
            rt_priority: int | None = None) -> dict:
    from gcs.flight import FlightSettings
    from gcs.flight_settings import LoopSettings
    from gcs.phase import PhaseTimes
    from gcs.fly import dry_run
    from planner.scenario import load_scenario, scenarios_dir
    from sim.host_stall import HostStallWitness
    sc = load_scenario(scenarios_dir() / f"{scenario}.toml")
    with tempfile.TemporaryDirectory() as tmp, HostStallWitness() as witness:
        rep, truth = dry_run(sc, log_dir=Path(keep_dir or tmp) / "logs", workdir=Path(tmp) / "world",
                             settings=FlightSettings(phases=PhaseTimes(hover_min_s=hover_s), max_flight_s=hover_s + 60.0,
                                                     loop=LoopSettings(rt_priority=rt_priority)),
                             clock_rate=None)   # free-running: this bench measures the loop's wall-clock timing
        ev, flight_replans = _run_figures(rep.run_dir)
        loop = dict(rep.loop)
    solves = [e["solve_time_s"] for e in ev if e.get("status") == "solved" and e.get("solve_time_s")]
    warm = solves[1:]   # the first is the cold solve
    deck = [c for c in (truth or {}).get("contacts", []) if c["surface"] == "deck"]
    return {"outcome": rep.outcome, "ticks": loop.get("ticks"), "duration_s": loop.get("ticks", 0) / 100.0,
            "period_ms_p50": loop.get("period_ms_p50"), "period_ms_p99": loop.get("period_ms_p99"),
            "period_ms_max": loop.get("period_ms_max"), "abs_error_ms_p99": loop.get("abs_error_ms_p99"),
            "misses": loop.get("misses"), "skipped_slots": loop.get("skipped_slots"),
            "tick_ms_p99": loop.get("tick_ms_p99"), "cold_solve_s": solves[0] if solves else None,
            "replans": len(warm), "replan_s_p50": float(np.median(warm)) if warm else None,
            "replan_s_p90": float(np.percentile(warm, 90)) if warm else None,
            "replan_s_max": float(max(warm)) if warm else None, "replans_late": rep.replans_late,
            **flight_replans,
            "host_stalls": len(witness.stalls), "host_stall_ms_max": 1e3 * max((g for _, g in witness.stalls), default=0.0),
            "touchdown_cm": 100.0 * deck[0]["position_error_plane_m"] if deck else None,
            "touchdown_normal_mps": deck[0]["relative_normal_speed_mps"] if deck else None,
            "touchdown_attitude_deg": math.degrees(deck[0]["attitude_error_rad"]) if deck else None}


def _priority(text: str) -> int | None:
    if text.strip().lower() == "none":
        return None
    try:
        v = int(text)
    except ValueError:
        v = 0
    if not 1 <= v <= 99:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a SCHED_FIFO priority 1-99 or 'none'")
    return v


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--hover", type=float, default=40.0)
    ap.add_argument("--scenario", default="lab-deck")
    ap.add_argument("--keep", default=None, help="keep the runs' logs in this folder")
    ap.add_argument("--rt-priority", default=None, type=_priority,
                    help="the loop thread's SCHED_FIFO priority 1-99, or 'none' (the default)")
    a = ap.parse_args(argv)
    rows = []
    for i in range(a.runs):
        r = one_run(a.hover, a.scenario, a.keep, a.rt_priority)
        rows.append(r)
        print(json.dumps(r), flush=True)
    keys = ("duration_s", "period_ms_p50", "period_ms_p99", "period_ms_max", "abs_error_ms_p99", "misses",
            "skipped_slots", "tick_ms_p99", "cold_solve_s", "replans", "replan_s_p50", "replan_s_p90",
            "replan_s_max", "replans_late", "flight_replans_asked", "flight_replans_solved",
            "flight_replans_took_over", "flight_replan_s_p50", "flight_replan_s_max", "flight_replan_end_shift_s_max",
            "flight_replan_start_jump_m_max",
            "touchdown_cm", "touchdown_normal_mps", "touchdown_attitude_deg", "host_stalls", "host_stall_ms_max")
    print("\n| figure | " + " | ".join(f"run {i + 1}" for i in range(len(rows))) + " | median |")
    print("|---|" + "---|" * (len(rows) + 1))
    for k in keys:
        vals = [r[k] for r in rows]
        ok = [v for v in vals if v is not None]
        med = statistics.median(ok) if ok else None
        f = lambda v: "-" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))  # noqa: E731
        print(f"| {k} | " + " | ".join(f(v) for v in vals) + f" | {f(med)} |")
    print("| outcome | " + " | ".join(r["outcome"] for r in rows) + " | |")


if __name__ == "__main__":
    main()
