"""Tracking through latency, with and without the controller's state prediction.

    .venv/bin/python -m bench.bench_latency [--scenario lab-deck] [--phases 4] [--n 100]

The flyable plan for each of --phases deck phases is flown in the closed-loop simulation
(sim/vehicle_closed_loop: software vehicle, PX4-like rate loop in rate mode, LQR + MRAC, 2 s of
hover first) with the state the controller sees 0-40 ms old. "predicted" carries that state
forward by the same delay (controller.tracking.predict_measurement), as `land fly` does with the
pose's age. Figures: the largest tracking error over the phases, and the median touchdown.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path

import numpy as np

from controller.tracking import make_controller
from planner.api import plan
from planner.flyable import flyable
from planner.scenario import load_scenario
from sim.autopilot import scenario_autopilot_params
from sim.vehicle import vehicle_params_from_scenario
from sim.vehicle_closed_loop import LoopTiming, Measurement, Tracking, fly_trajectory
from bench import sweep_parser

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
DELAYS_TICKS = (0, 1, 2, 3, 4)


def _shifted(scenario, t0_s: float):
    """The scenario with its deck clock started t0_s later (another deck phase at the plan's t = 0)."""
    from dataclasses import replace
    return replace(scenario, platform=scenario.platform.shifted(t0_s))


def run(name: str, phases: int, n: int) -> list[dict]:
    sc = flyable(load_scenario(SCENARIOS / f"{name}.toml"))
    truth = vehicle_params_from_scenario(sc.vehicle)
    ap = scenario_autopilot_params(truth, sc.vehicle.euler_limit_rad)
    cases = []
    for t0 in np.linspace(0.0, 4.0, phases, endpoint=False):
        s = _shifted(sc, float(t0))
        r = plan(s, n)
        if r.solved:
            cases.append((s, r.trajectory))
    rows = []
    for predicted in (False, True):
        for d in DELAYS_TICKS:
            errs, touch = [], []
            for s, traj in cases:
                res = fly_trajectory(traj, s, truth, make_controller(s.vehicle), autopilot=ap,
                                     timing=LoopTiming(t_hover_s=2.0), measurement=Measurement(delay_ticks=d),
                                     tracking=Tracking(setpoint_mode="rates",
                                                       predict_s=0.01 * d if predicted else 0.0, press_depth_m=0.01))
                errs.append(res.max_position_error_m)
                if res.contact is not None and res.contact.surface == "deck":
                    c = res.contact
                    touch.append((c.position_error_plane_m, c.relative_normal_speed_mps, math.degrees(c.attitude_error_rad)))
            rows.append({"predicted": predicted, "delay_ms": 10 * d, "plans": len(cases), "max_error_m": max(errs),
                         "on_deck": len(touch),
                         "touchdown_median": tuple(statistics.median(x[i] for x in touch) for i in range(3)) if touch else None})
    return rows


def main() -> None:
    ap = sweep_parser(__doc__, phases=4)
    a = ap.parse_args()
    rows = run(a.scenario, a.phases, a.n)
    print(f"| state seen | delay (ms) | max tracking error over {rows[0]['plans']} plans (cm) | on the deck | "
          "median touchdown: position (cm), normal speed (m/s), attitude (deg) |")
    print("|---|---|---|---|---|")
    for r in rows:
        td = r["touchdown_median"]
        tds = "-" if td is None else f"{100 * td[0]:.1f}, {td[1]:+.3f}, {td[2]:.1f}"
        print(f"| {'predicted' if r['predicted'] else 'as measured'} | {r['delay_ms']} | {100 * r['max_error_m']:.1f} "
              f"| {r['on_deck']} / {r['plans']} | {tds} |")


if __name__ == "__main__":
    main()
