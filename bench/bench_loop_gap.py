"""What one stall of the flight's 100 Hz loop in the landing does to the touchdown (pure simulation).

    .venv/bin/python -m bench.bench_loop_gap [--scenario lab-deck paper-fig6] [--gaps 0.05 0.08]

The flight's flyable plan (N = 100) flown as the flight flies it (sim.vehicle_closed_loop: rate
mode, 30 ms of mocap latency predicted, rates led 50 ms, 1 cm press, not gated on the attitude
as the flight's is since: bench_touchdown) by the dry run's software
vehicle and autopilot, with one stall of ``gap`` s at each of 24 instants from 0.5 to 2.8 s
before t_f: the controller does not run, the autopilot keeps the last setpoint. ``now``: the
controller is told the time since its last step (what the flight does). ``fixed step``: it is
told one period whatever the time (what the flight did before 2026-12-18). The figures are the
software vehicle's truth at first contact: how many flights touched within the controller
issue's aims (3 cm, 3 deg, -0.15..0 m/s) and within 0.1 s of t_f, and the spread.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def sweep(scenario: str, gap_s: float, fixed_step: bool) -> dict:
    import sim.vehicle_closed_loop as V
    from controller.tracking import make_controller, step
    from planner.api import plan
    from planner.flyable import flyable
    from planner.scenario import load_scenario
    from sim.autopilot import scenario_autopilot_params
    from sim.vehicle import vehicle_params_from_scenario
    sc0 = load_scenario(SCENARIOS / f"{scenario}.toml")
    sc = flyable(sc0)
    r = plan(sc, 100)
    if not r.solved:
        return {"scenario": scenario, "error": f"plan {r.status}"}
    traj = r.trajectory
    truth = vehicle_params_from_scenario(sc0.vehicle)
    # the dry run's autopilot (sim/world.py)
    ap = scenario_autopilot_params(truth, sc0.vehicle.euler_limit_rad)
    saved = V.controller_step
    if fixed_step:
        V.controller_step = lambda c, ref, meas, dt_s, **kw: step(c, ref, meas, 0.01, **kw)
    rows = []
    try:
        for before_s in [None] + [round(x, 1) for x in np.arange(0.5, 2.81, 0.1)]:
            gaps = () if before_s is None else ((traj.t_f_s - before_s, gap_s),)
            res = V.fly_trajectory(traj, sc, truth, make_controller(sc0.vehicle), autopilot=ap,
                                   timing=V.LoopTiming(t_hover_s=2.0, loop_gaps_s=gaps),
                                   measurement=V.Measurement(delay_ticks=3),
                                   tracking=V.Tracking(setpoint_mode="rates", predict_s=0.03, press_depth_m=0.01,
                                                       rate_lead_s=0.05))
            c = res.contact
            rows.append((before_s, None if c is None or c.surface != "deck" else
                         (c.t_s - traj.t_f_s, c.position_error_plane_m, math.degrees(c.attitude_error_rad),
                          c.relative_normal_speed_mps)))
    finally:
        V.controller_step = saved
    base, flights = rows[0][1], rows[1:]
    landed = [x for _, x in flights if x is not None]
    ok = [x for x in landed if abs(x[0]) < 0.1 and x[1] < 0.03 and x[2] < 3.0 and -0.15 <= x[3] < 0.0]
    return {"scenario": scenario, "gap_ms": round(gap_s * 1e3), "way": "fixed step" if fixed_step else "now",
            "t_f_s": traj.t_f_s, "no_stall": base, "flights": len(flights), "on_deck": len(landed),
            "within": len(ok), "dt_s": (min(x[0] for x in landed), max(x[0] for x in landed)) if landed else None,
            "cm_max": 100 * max(x[1] for x in landed) if landed else None,
            "deg_median": float(np.median([x[2] for x in landed])) if landed else None,
            "deg_max": max(x[2] for x in landed) if landed else None}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["lab-deck", "paper-fig6"])
    ap.add_argument("--gaps", nargs="+", type=float, default=[0.05, 0.08], help="stall lengths (s)")
    a = ap.parse_args(argv)
    print("| scenario | stall | controller told | within aims and 0.1 s of t_f | contact - t_f (s) "
          "| position max (cm) | attitude median / max (deg) |")
    print("|---|---|---|---|---|---|---|")
    for name in a.scenario:
        for gap in a.gaps:
            for fixed in (True, False):
                t0 = time.perf_counter()
                r = sweep(name, gap, fixed)
                if "error" in r:
                    print(f"| {name} | - | - | {r['error']} | | | |")
                    continue
                b = r["no_stall"]
                lo, hi = r["dt_s"] or (math.nan, math.nan)
                print(f"| {name} | {r['gap_ms']} ms | {'one period' if fixed else 'the time since the last step'} "
                      f"| {r['within']}/{r['flights']} | {lo:+.2f}..{hi:+.2f} | {r['cm_max']:.2f} "
                      f"| {r['deg_median']:.1f} / {r['deg_max']:.1f} |", flush=True)
            print(f"<!-- {name}: t_f {r['t_f_s']:.3f} s; no stall: contact {b[0]:+.3f} s, {100 * b[1]:.2f} cm, "
                  f"{b[2]:.1f} deg, {b[3]:+.3f} m/s; {time.perf_counter() - t0:.0f} s per sweep -->", flush=True)


if __name__ == "__main__":
    main()
