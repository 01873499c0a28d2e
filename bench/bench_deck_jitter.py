"""How smoothly the emulated rig moves paper-fig6's deck: the heave drive's rate against a smooth fit.

    .venv/bin/python -m bench.bench_deck_jitter [--runs 3] [--duration 8] [--busy 0.6]

paper-fig6's platform motion streamed (CSP, 100 Hz SYNC) to the dry run's software rig (three
emulated CiA 402 drives on python-can's virtual bus, this process), its true state sampled every
4 ms as the dry run's truth feed samples it. Figure: the heave joint's rate minus the slope of a
cubic fitted over +-0.1 s, where it moves faster than 0.3 m/s: rms, p99 and max (m/s). This is
the deck velocity the software vehicle touches down against. ``--busy F``: a thread of this
process keeps the interpreter busy for fraction F of every 5 ms, as the ground station's other
threads do in a dry run, so the SYNCs go out late or early by milliseconds (their interval's
standard deviation is reported). Variants, alternating run by run:

- today: the drives latch SYNC at the sender's stamp and run their interpolation cycle on a
  PLL locked to the SYNCs, extrapolating a late one's period (sim.cia402_emulator.SYNC_PLL_GAIN,
  CSP_EXTRAPOLATE_PERIODS);
- each SYNC restarting the cycle at its stamp (SYNC_PLL_GAIN = 1, no extrapolation: the sixth
  session's drives);
- each SYNC restarting it when the emulator handled it (SYNC_BACKDATE_MAX_S = 0 as well: before that).

Medians over the runs.
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time
import uuid

import numpy as np


def one_run(duration_s: float, busy: float = 0.0) -> dict:
    from planner.scenario import load_scenario, scenarios_dir
    from rig.bus import CanBus
    from rig.config import BusSettings
    from rig.kinematics import DeckPose
    from rig.profile import scenario_profile
    from rig.rig import Rig
    from rig.stream import stream_profile
    from sim.rig_emulator import SoftwareRig
    from sim.world import dry_run_rig_config
    sc = load_scenario(scenarios_dir() / "paper-fig6.toml")
    cfg = dry_run_rig_config(sc)
    prof = scenario_profile(cfg, sc.platform, duration_s, fade_s=1.0)
    ch = f"bench-deck-{uuid.uuid4().hex}"
    samples, stop = [], threading.Event()

    def hog():   # holds the interpreter (GIL) for busy * 5 ms, then sleeps the rest
        while not stop.is_set():
            t_end = time.perf_counter() + busy * 0.005
            while time.perf_counter() < t_end:
                pass
            time.sleep((1.0 - busy) * 0.005)
    with SoftwareRig(cfg, ch) as sr:
        with Rig(cfg, CanBus(BusSettings("virtual", ch)).open()) as rig:
            rig.home()
            rig.move_to(DeckPose.from_array(prof.poses[0]))

            def sample():
                while not stop.wait(0.004):
                    j, r, t = sr.true_state()
                    samples.append((t, j[0], r[0]))
            th = threading.Thread(target=sample, daemon=True)
            th.start()
            busy_th = threading.Thread(target=hog, daemon=True) if busy > 0 else None
            if busy_th is not None:
                busy_th.start()
            try:
                res = stream_profile(rig, prof)
            finally:
                stop.set()
                th.join()
                if busy_th is not None:
                    busy_th.join()
    a = np.array(samples)
    t, x, v = a[:, 0], a[:, 1], a[:, 2]
    dv = []
    for i in np.flatnonzero(np.abs(v) > 0.3):
        w = np.abs(t - t[i]) < 0.1
        if w.sum() >= 20:
            dv.append(v[i] - np.polyfit(t[w] - t[i], x[w], 3)[-2])
    dv = np.abs(np.array(dv))
    sync_dt_ms = np.diff(res.t_sent_ns) * 1e-6
    return {"rms_mps": float(np.sqrt(np.mean(dv ** 2))), "p99_mps": float(np.percentile(dv, 99)),
            "max_mps": float(dv.max()), "samples": int(dv.size), "sync_sd_ms": float(np.std(sync_dt_ms))}


VARIANTS = {   # label: (SYNC_BACKDATE_MAX_S, SYNC_PLL_GAIN, CSP_EXTRAPOLATE_PERIODS); None: today's
    "today (PLL cycle)": None,
    "cycle restarted at each SYNC's stamp": (None, 1.0, 0.0),
    "cycle restarted at each SYNC's handling": (0.0, 1.0, 0.0),
}
_KNOBS = ("SYNC_BACKDATE_MAX_S", "SYNC_PLL_GAIN", "CSP_EXTRAPOLATE_PERIODS")


def main() -> None:
    import sim.cia402_emulator as emu
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--busy", type=float, default=0.0, help="fraction of every 5 ms a thread holds the interpreter")
    a = ap.parse_args()
    if a.runs < 1:
        ap.error(f"--runs {a.runs}: expected at least 1")
    if a.duration < 4.0:   # 1 s fades in and out, and fits of +-0.1 s where the heave is fast
        ap.error(f"--duration {a.duration}: expected at least 4 s")
    if not 0.0 <= a.busy < 1.0:
        ap.error(f"--busy {a.busy}: expected a fraction from 0 up to (not including) 1")
    today = tuple(getattr(emu, k) for k in _KNOBS)
    rows = {label: [] for label in VARIANTS}
    try:
        for _ in range(a.runs):
            for label, knobs in VARIANTS.items():
                for k, v_today, v in zip(_KNOBS, today, knobs or today):
                    setattr(emu, k, v_today if v is None else v)
                rows[label].append(one_run(a.duration, a.busy))
    finally:
        for k, v in zip(_KNOBS, today):
            setattr(emu, k, v)
    print(f"busy {a.busy:.2f}")
    print("| drives' cycle | runs | SYNC interval sd (ms) | heave rate jitter rms / p99 / max (m/s), medians |")
    print("|---|---|---|---|")
    for label, rs in rows.items():
        med = {k: statistics.median(r[k] for r in rs) for k in ("rms_mps", "p99_mps", "max_mps", "sync_sd_ms")}
        print(f"| {label} | {len(rs)} | {med['sync_sd_ms']:.2f} | "
              f"{med['rms_mps']:.4f} / {med['p99_mps']:.4f} / {med['max_mps']:.4f} |")
    first, *others = rows
    for label in others:   # rms ratio within each round (the variants ran back to back), median
        ratio = statistics.median(a["rms_mps"] / b["rms_mps"] for a, b in zip(rows[first], rows[label]))
        print(f"rms, {first} / {label}: {ratio:.2f} (median of the rounds' ratios)")


if __name__ == "__main__":
    main()
