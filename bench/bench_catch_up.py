"""What a rig stall does to the deck-motion prediction: slip only, or slip then catch up.

    .venv/bin/python -m bench.bench_catch_up [--scenario lab-deck] [--trials 12] [--seed 1]

The deck's true motion is the scenario's, played by a rig whose streaming loop stalled once,
``stall`` s at a random instant inside the estimator's 20 s window (at least 0.5 s before its
end). ``slip``: the profile goes on from the same sample, a phase step for ever after (what
rig.stream did before). ``catch up r``: then plays up to r faster by rig.stream.next_catch_up (ramped over 50 periods)
until it is back on schedule; ``left out``: and the stall and catch-up (with 0.05 s before and 0.3 s
after) are left out of the window, as the flight does. ``none``: no stall. Mocap: 120 Hz, 0.2 mm and 1 mrad of white noise.
The flight's estimator (its configuration and negligible-term limits, fitted to the planner's
structure) predicts the deck 1, 2 and 3 s past the window; the figure is the deck centre's
position error there (cm) against the stalled rig's own motion, median and max over the trials
that gave an estimate ("no estimate": the estimator refused, e.g. a slow term fitted to the step).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from gcs.flight import FlightSettings, fit_to_structure
from gcs.motion_estimator import EstimatorConfig, MotionEstimate, estimate_motion
from planner.platform import platform_pose_series
from planner.scenario import load_scenario
from gcs.flight_logic import outside_rig_disturbances
from rig.stream import next_catch_up

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
HORIZONS_S = (1.0, 2.0, 3.0)
PERIOD_S = 0.01


def lag_s(t_s: np.ndarray, t_stall_s: float, stall_s: float, catch_up: float) -> np.ndarray:
    """How far the played profile is behind its schedule at each t_s (s), catching up at up to
    ``catch_up`` faster (0: never)."""
    if catch_up <= 0.0:
        return np.where(t_s >= t_stall_s, stall_s, 0.0)
    ts, ls = _catch_up_curve(t_stall_s, stall_s, catch_up)
    return np.where(t_s >= t_stall_s, np.interp(t_s, ts, ls), 0.0)


def _catch_up_curve(t_stall_s: float, stall_s: float, catch_up: float) -> tuple[list, list]:
    """Times (s) and lags (s), one per period, from the stall until back on schedule (the last time)."""
    lag, rate, ts, ls = stall_s / PERIOD_S, 0.0, [t_stall_s], [stall_s]
    while lag > 0.0:
        rate = next_catch_up(rate, lag, catch_up, catch_up / 50)
        lag = lag - rate if lag - rate > 1e-9 else 0.0
        ts.append(ts[-1] + PERIOD_S)
        ls.append(lag * PERIOD_S)
    return ts, ls


def run(scenario: str, trials: int, seed: int, stalls_s=(0.05, 0.15), rates=(0.05,)) -> list[dict]:
    sc = load_scenario(SCENARIOS / f"{scenario}.toml")
    fs = FlightSettings()
    cfg = EstimatorConfig(negligible_position_m=fs.estimate.negligible_position_m,
                          negligible_angle_rad=fs.estimate.negligible_angle_rad)
    rng = np.random.default_rng(seed)
    win, t_end = fs.estimate.window_s, 30.0
    t = np.arange(t_end - win, t_end, 1 / 120)
    rows = []
    for stall in stalls_s:
        seed_stall = int(rng.integers(1 << 32))
        kinds = ("none", "slip") + tuple(f"catch up {100 * x:g} %" for x in rates) \
            + tuple(f"catch up {100 * x:g} %, left out" for x in rates)
        for kind in kinds:
            errs, fit_s, refused = {h: [] for h in HORIZONS_S}, [], 0
            r = np.random.default_rng(seed_stall)      # the same stall instants and noise for every kind
            for _ in range(trials):
                t_stall = r.uniform(t_end - win, t_end - 0.5)
                rate = float(kind.split()[2]) / 100 if kind.startswith("catch up") else 0.0
                played = lambda tt: tt - (lag_s(tt, t_stall, stall, rate) if kind != "none" else 0.0)  # noqa: E731
                p, e = platform_pose_series(sc.platform, played(t))
                p = p + r.normal(0.0, 2e-4, p.shape)
                e = e + r.normal(0.0, 1e-3, e.shape)
                t0 = time.perf_counter()
                keep = np.ones(len(t), bool)
                if kind.endswith("left out"):   # as the flight does with the rig's report (gcs.rig_runner.RigRunner)
                    keep = outside_rig_disturbances(t, [(t_stall, _catch_up_curve(t_stall, stall, rate)[0][-1])], t[-1])
                est = estimate_motion(t[keep], p[keep], e[keep], cfg)
                fit_s.append(time.perf_counter() - t0)
                if not isinstance(est, MotionEstimate):
                    refused += 1            # e.g. a slow term fitted to the phase step: no answer
                    continue
                motion = fit_to_structure(est.motion)
                th = np.array([t_end + h for h in HORIZONS_S])
                p_true, _ = platform_pose_series(sc.platform, played(th))
                p_pred, _ = platform_pose_series(motion, th - est.t0_s)
                for h, d in zip(HORIZONS_S, np.linalg.norm(p_pred - p_true, axis=1)):
                    errs[h].append(100 * d)
            rows.append({"stall_s": stall, "kind": kind, "fit_s": float(np.median(fit_s)), "refused": refused,
                         **{f"{h:g}s": (float(np.median(v)), float(np.max(v))) if v else (np.nan, np.nan)
                            for h, v in errs.items()}})
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="lab-deck")
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rates", default="0.05,0.1,0.2", help="catch-up rates to compare, comma-separated (0.05: 5 %% faster)")
    a = ap.parse_args(argv)
    if a.trials < 1:
        ap.error(f"--trials {a.trials}: expected at least 1")
    if not (SCENARIOS / f"{a.scenario}.toml").exists():
        ap.error(f"--scenario {a.scenario}: no {SCENARIOS / a.scenario}.toml")
    try:
        rates = tuple(float(x) for x in a.rates.split(","))
    except ValueError:
        ap.error(f"--rates {a.rates}: expected numbers separated by commas, e.g. 0.05,0.1")
    if any(not 0.0 < x <= 1.0 for x in rates):
        ap.error(f"--rates {a.rates}: expected each in (0, 1]")
    rows = run(a.scenario, a.trials, a.seed, rates=rates)
    print(f"{a.scenario}, {a.trials} stall instants each; deck position error (cm), median / max")
    print("| stall | rig | no estimate | " + " | ".join(f"{h:g} s ahead" for h in HORIZONS_S) + " |")
    print("|---|---|---|" + "---|" * len(HORIZONS_S))
    for r in rows:
        print(f"| {r['stall_s'] * 1e3:.0f} ms | {r['kind']} | {r['refused']} | "
              + " | ".join(f"{r[f'{h:g}s'][0]:.2f} / {r[f'{h:g}s'][1]:.2f}" for h in HORIZONS_S) + " |")


if __name__ == "__main__":
    main()
