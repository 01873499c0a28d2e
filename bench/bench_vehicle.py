"""Software vehicle and controller benchmark: simulated seconds per wall second, controller tick cost,
and the closed-loop landing tables (100 Hz controller, 500 Hz physics).

Run: .venv/bin/python -m bench.bench_vehicle [--quick] [--no-landing] [--csv DIR] [--standin]
(--csv DIR: fly DIR/<scenario>.csv, as written by `land plan --out`, where it exists;
--standin: fly the polynomial stand-in plans instead of the planner's)
Plans come from planner.api.plan when it exists and solves; otherwise from the polynomial stand-in
(sim.vehicle_closed_loop.fastest_polynomial_plan), and the table says which.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from controller.tracking import Reference, VehicleMeasurement, make_controller, step as controller_step
from planner.scenario import load_scenario, scenarios_dir
from sim.autopilot import AttitudeCommand, AutopilotState, autopilot_params_for, autopilot_step
from sim.vehicle import hover_state, step as vehicle_step, vehicle_params_from_scenario
from sim.vehicle_closed_loop import LoopTiming, fastest_polynomial_plan, fly_trajectory, landing_row, rotor_demand, rows_markdown

SCENARIOS = ("paper-fig6", "paper-fig7", "paper-experiment", "lab-deck")


def _median(fn, runs=5):
    return statistics.median(fn() for _ in range(runs))


def bench_rates(runs=5):
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    P = vehicle_params_from_scenario(sc.vehicle)
    ap = autopilot_params_for(P)
    dt = 0.002
    n = 1000  # 2 s simulated

    def physics():
        s = hover_state(P, (0.0, 0.0, 5.0))
        u = np.full(4, 0.55)
        t0 = time.perf_counter()
        for _ in range(n):
            s = vehicle_step(s, u, P, dt).state
        return n * dt / (time.perf_counter() - t0)

    def physics_autopilot():
        s = hover_state(P, (0.0, 0.0, 5.0))
        st = AutopilotState()
        cmd = AttitudeCommand(np.array([0.995, 0.0998, 0.0, 0.0]), np.zeros(3), 0.36)
        t0 = time.perf_counter()
        for _ in range(n):
            st, u = autopilot_step(st, cmd, s.q_world_body, s.omega_body_radps, dt, ap)
            s = vehicle_step(s, u, P, dt).state
        return n * dt / (time.perf_counter() - t0)

    traj = fastest_polynomial_plan(sc)

    ctrl = make_controller(sc.vehicle)   # the LQR/Lyapunov design is done once, outside the timing

    def closed_loop():
        t0 = time.perf_counter()
        r = fly_trajectory(traj, sc, P, ctrl, timing=LoopTiming(t_hover_s=1.0, t_extra_s=0.5))
        return (r.final_state.t_s + 1.0) / (time.perf_counter() - t0)

    def controller_us(tilt_feedback=1.0):
        c = make_controller(sc.vehicle)
        ref = Reference(np.array([0.1, 0.0, 1.0]), np.zeros(3), np.zeros(3))
        meas = VehicleMeasurement(np.zeros(3) + [0, 0, 1.0], np.array([0.1, 0.0, 0.0]))
        t0 = time.perf_counter()
        for _ in range(1000):
            c, _ = controller_step(c, ref, meas, 0.01, tilt_feedback=tilt_feedback)
        return (time.perf_counter() - t0) / 1000 * 1e6

    # the fade of the tilting feedback (the landing's last 0.4 s) against the whole feedback, in one run
    pairs = [(controller_us(1.0), controller_us(0.5)) for _ in range(runs)]
    return {"physics 500 Hz (sim s / wall s)": _median(physics, runs),
            "physics + autopilot 500 Hz (sim s / wall s)": _median(physics_autopilot, runs),
            "closed loop: controller 100 Hz + autopilot + physics 500 Hz (sim s / wall s)": _median(closed_loop, runs),
            "controller.tracking.step (us per tick)": float(np.median([a for a, _ in pairs])),
            "controller.tracking.step, tilt feedback faded (us per tick)": float(np.median([b for _, b in pairs])),
            "faded / whole (ratio, same run)": float(np.median([b / a for a, b in pairs]))}


def plan_for(sc, csv_dir=None, standin=False):
    if standin:
        return fastest_polynomial_plan(sc), "polynomial stand-in"
    if csv_dir is not None:
        from pathlib import Path
        from planner.trajectory import read_csv
        path = Path(csv_dir) / f"{sc.name}.csv"
        if path.exists():
            return read_csv(path), f"land plan CSV {path.name}"
    try:
        from planner.api import plan
    except ImportError:
        return fastest_polynomial_plan(sc), "polynomial stand-in (no planner.api)"
    t0 = time.perf_counter()
    res = plan(sc)
    if res.status != "solved":
        return fastest_polynomial_plan(sc), f"polynomial stand-in (planner: {res.status})"
    return res.trajectory, f"planner ({time.perf_counter() - t0:.1f} s solve)"


def flyable_tables(names=SCENARIOS):
    """`land fly`'s plans (planner.flyable: rotor bounds with margins, rate/jerk limits, touchdown
    approach) flown in rate mode with the 1 cm touchdown press `land fly` uses."""
    from planner.api import plan
    from planner.flyable import flyable
    from planner.nlp import SolverOptions
    nominal, compare, demand = [], [], []
    for name in names:
        sc = load_scenario(scenarios_dir() / f"{name}.toml")
        t0 = time.perf_counter()
        res = plan(flyable(sc), 100, options=SolverOptions(max_iter=1000))   # as `land fly` plans (N = 100)
        label = f"flyable ({time.perf_counter() - t0:.1f} s solve, {res.status})"
        traj = res.trajectory
        d = rotor_demand(traj, vehicle_params_from_scenario(sc.vehicle))
        peak = float(np.abs(traj.body_rate_radps).max())
        demand.append(f"| {name} | {label} | {traj.t_f_s:.3f} | {traj.thrust_n.min():.2f} .. {traj.thrust_n.max():.2f} | "
                      f"{peak:.1f} | {d['f_min_n']:.2f} .. {d['f_max_n']:.2f} (limit 0 .. {d['rotor_limit_n']:.2f}) | "
                      f"{100 * d['infeasible_share']:.0f} % |")
        kw = dict(setpoint_mode="rates", press_depth_m=0.01)
        nominal.append(landing_row(sc, traj, label, use_mrac=True, **kw))
        nominal.append(landing_row(sc, traj, label, use_mrac=True, mocap_delay_ticks=1, mocap_noise=(0.001, 0.01), **kw))
        for mrac in (False, True):
            compare.append(landing_row(sc, traj, label, use_mrac=mrac, mass_scale=1.2, wind_mps=(2.0, 0.0, 0.0), **kw))
    return nominal, compare, demand


def landing_tables(names=SCENARIOS, csv_dir=None, standin=False):
    nominal, compare, demand = [], [], []
    for name in names:
        sc = load_scenario(scenarios_dir() / f"{name}.toml")
        traj, label = plan_for(sc, csv_dir, standin)
        d = rotor_demand(traj, vehicle_params_from_scenario(sc.vehicle))
        peak = float(np.abs(traj.body_rate_radps).max())
        demand.append(f"| {name} | {label} | {traj.t_f_s:.3f} | {traj.thrust_n.min():.2f} .. {traj.thrust_n.max():.2f} | "
                      f"{peak:.1f} | {d['f_min_n']:.2f} .. {d['f_max_n']:.2f} (limit 0 .. {d['rotor_limit_n']:.2f}) | "
                      f"{100 * d['infeasible_share']:.0f} % |")
        nominal.append(landing_row(sc, traj, label, use_mrac=True))
        nominal.append(landing_row(sc, traj, label, use_mrac=True, tuned=False))
        nominal.append(landing_row(sc, traj, label, use_mrac=True, setpoint_mode="attitude"))
        nominal.append(landing_row(sc, traj, label, use_mrac=True, setpoint_mode="rates"))
        nominal.append(landing_row(sc, traj, label, use_mrac=True, mocap_delay_ticks=1, mocap_noise=(0.001, 0.01)))
        for mrac in (False, True):
            compare.append(landing_row(sc, traj, label, use_mrac=mrac, mass_scale=1.2, wind_mps=(2.0, 0.0, 0.0)))
    return nominal, compare, demand


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    print("## rates (median of 5 runs)\n")
    for k, v in bench_rates(3 if quick else 5).items():
        print(f"- {k}: {v:.1f}")
    if "--no-landing" in argv:
        return
    names = ("lab-deck",) if quick else SCENARIOS
    csv_dir = argv[argv.index("--csv") + 1] if "--csv" in argv else None
    if "--flyable" in argv:
        nominal, compare, demand = flyable_tables(names)
    else:
        nominal, compare, demand = landing_tables(names, csv_dir, "--standin" in argv)
    print("\n## what the plans ask of the rotors (u* through the vehicle's allocation)\n")
    print("| scenario | plan | t_f (s) | thrust (N) | peak body rate (rad/s) | rotor thrust asked (N) "
          "| samples no rotor setting can fly |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(demand))
    print("\n## closed-loop landings, true vehicle = nominal, LQR+MRAC (lab-tuned autopilot unless said)\n")
    print(rows_markdown(nominal))
    print("\n## 20 % heavier than the model, 2 m/s steady wind (east): LQR alone vs LQR+MRAC\n")
    print(rows_markdown(compare))


if __name__ == "__main__":
    main()
