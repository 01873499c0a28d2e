"""Touchdowns at 8 deck phases in pure simulation, with the press into the deck gated or not.

    .venv/bin/python -m bench.bench_touchdown [--scenario lab-deck paper-fig6] [--phases 8] [--no-clearance]

The flight's flyable plan (N = 100, the flight's solver bounds) for the deck's motion shifted by 0, 0.5, ... s, flown as the
flight flies it (sim.vehicle_closed_loop: rate mode, 30 ms of latency predicted, rates led 50 ms)
by the dry run's software vehicle and autopilot. ``press``: the reference aimed 1 cm into the deck
over the plan's last 0.4 s (controller.tracking.press_into_deck) ``gated`` as the plan's attitude
meets the deck's (full within 2 deg, none beyond 10 deg: the flight's default), ``always``, or
``none``; each with the feedback across the thrust axis faded out over the plan's last 0.2 s
(controller.tracking.touchdown_tilt_feedback, the flight's FlightSettings.descent.tilt_align_s), and
``gated, whole feedback`` without that fade. The figures are the vehicle's truth at first contact: how many touched within the
controller issue's aims (3 cm, 3 deg, -0.15..0 m/s), contact time against t_f, and the spread.
``--no-clearance``: plans without the approach's rotor clearance over the deck (before 2026-12-18's
third session; planner.flyable.FlightEnvelope.deck_clearance). Per phase, whether the plan kept it.
``--align COST WINDOW``: the approach's align cost (planner.scenario.Approach.final_align_cost_s)
for every scenario, whatever its heave (default: the envelope's, on for paper-fig6 only).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
# press depth (m), press gate (deg), tilt-feedback fade (s)
VARIANTS = {"gated": (0.01, (2.0, 10.0), 0.2), "gated, whole feedback": (0.01, (2.0, 10.0), 0.0),
            "always": (0.01, None, 0.2), "none": (0.0, None, 0.2)}


def phase_plans(scenario: str, phases: int, clearance: bool = True, align: tuple[float, float] | None = None):
    """(scenario, [(shifted flyable scenario, trajectory or None, plan kept the clearance)]).
    ``align``: (cost s, window s) of the approach's align cost for every scenario (None: the envelope's)."""
    from gcs.planner_worker import flight_solver_options
    from planner.api import plan
    from planner.flyable import FlightEnvelope, flyable
    from planner.scenario import load_scenario
    sc0 = load_scenario(SCENARIOS / f"{scenario}.toml")
    out = []
    env = FlightEnvelope(deck_clearance=clearance)
    if align is not None:
        env = replace(env, align_cost_s=align[0], align_window_s=align[1], align_from_heave_mps=0.0)
    base = flyable(sc0, env)
    for k in range(phases):
        s = replace(base, platform=base.platform.shifted(0.5 * k))
        r = plan(s, 100, options=flight_solver_options(modelled=True))
        out.append((s, r.trajectory if r.solved else None, r.deck_clearance))
    return sc0, out


def fly(sc0, plans, variant: str) -> list:
    from controller.tracking import make_controller
    from sim.autopilot import scenario_autopilot_params
    from sim.vehicle import vehicle_params_from_scenario
    from sim.vehicle_closed_loop import LoopTiming, Measurement, Tracking, fly_trajectory
    truth = vehicle_params_from_scenario(sc0.vehicle)
    ap = scenario_autopilot_params(truth, sc0.vehicle.euler_limit_rad)
    depth, align, tilt_align_s = VARIANTS[variant]
    rows = []
    for s, traj, _ in plans:
        if traj is None:
            rows.append("unsolved")
            continue
        res = fly_trajectory(traj, s, truth, make_controller(sc0.vehicle), autopilot=ap,
                             timing=LoopTiming(t_hover_s=2.0), measurement=Measurement(delay_ticks=3),
                             tracking=Tracking(setpoint_mode="rates", predict_s=0.03, rate_lead_s=0.05,
                                               press_depth_m=depth, press_align_deg=align,
                                               tilt_align_s=tilt_align_s))
        c = res.contact
        rows.append(None if c is None or c.surface != "deck" else
                    (c.t_s - traj.t_f_s, 100 * c.position_error_plane_m, math.degrees(c.attitude_error_rad),
                     c.relative_normal_speed_mps))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["lab-deck", "paper-fig6"])
    ap.add_argument("--phases", type=int, default=8)
    ap.add_argument("--no-clearance", action="store_true", help="plans without the rotor clearance over the deck")
    ap.add_argument("--align", type=float, nargs=2, metavar=("COST_S", "WINDOW_S"), default=None,
                    help="the approach's align cost and window for every scenario (0 0: none; default: the envelope's)")
    a = ap.parse_args(argv)
    print("| scenario | press | within aims | contact - t_f (s) median [min, max] | position max (cm) "
          "| attitude median / max (deg) | normal speed (m/s) |")
    print("|---|---|---|---|---|---|---|")
    for name in a.scenario:
        sc0, plans = phase_plans(name, a.phases, clearance=not a.no_clearance, align=None if a.align is None else tuple(a.align))
        per = [fly(sc0, plans, v) for v in VARIANTS]
        for variant, rows in zip(VARIANTS, per):
            L = [x for x in rows if isinstance(x, tuple)]
            ok = [x for x in L if x[1] < 3.0 and x[2] < 3.0 and -0.15 <= x[3] < 0.0]
            if not L:
                print(f"| {name} | {variant} | 0/{len(rows)} | - | - | - | - |")
                continue
            dt = [x[0] for x in L]
            print(f"| {name} | {variant} | {len(ok)}/{len(rows)} | {np.median(dt):+.3f} [{min(dt):+.2f}, {max(dt):+.2f}] "
                  f"| {max(x[1] for x in L):.2f} | {np.median([x[2] for x in L]):.1f} / {max(x[2] for x in L):.1f} "
                  f"| {min(x[3] for x in L):+.3f}..{max(x[3] for x in L):+.3f} |", flush=True)
        for k in range(len(plans)):
            cells = ["unsolved" if isinstance(r[k], str) else "no deck contact" if r[k] is None else
                     f"{r[k][0]:+.2f} s {r[k][1]:.2f} cm {r[k][2]:.1f} deg {r[k][3]:+.3f}" for r in per]
            kept = "plan with the clearance" if plans[k][2] else "plan without the clearance"
            print(f"<!-- {name} phase +{0.5 * k:.1f} s ({kept}): " + " | ".join(f"{v}: {c}" for v, c in zip(VARIANTS, cells)) + " -->")


if __name__ == "__main__":
    main()
