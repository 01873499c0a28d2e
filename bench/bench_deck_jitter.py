"""How smoothly the emulated rig moves paper-fig6's deck: the heave drive's rate against a smooth fit.

    .venv/bin/python -m bench.bench_deck_jitter [--runs 3] [--duration 8]

paper-fig6's platform motion streamed (CSP, 100 Hz SYNC) to the dry run's software rig (three
emulated CiA 402 drives on python-can's virtual bus, this process), its true state sampled every
4 ms as the dry run's truth feed samples it. Figure: the heave joint's rate minus the slope of a
cubic fitted over +-0.1 s, where it moves faster than 0.3 m/s: rms, p99 and max (m/s). This is
the deck velocity the software vehicle touches down against. Variants, alternating run by run: the
drives latching SYNC at the sender's stamp (sim.cia402_emulator.SYNC_BACKDATE_MAX_S, today) and
at the emulator's handling (SYNC_BACKDATE_MAX_S = 0, before). Medians over the runs.
"""

from __future__ import annotations

import argparse
import statistics
import threading
import uuid

import numpy as np


def one_run(duration_s: float) -> dict:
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
            try:
                stream_profile(rig, prof)
            finally:
                stop.set()
                th.join()
    a = np.array(samples)
    t, x, v = a[:, 0], a[:, 1], a[:, 2]
    dv = []
    for i in np.flatnonzero(np.abs(v) > 0.3):
        w = np.abs(t - t[i]) < 0.1
        if w.sum() >= 20:
            dv.append(v[i] - np.polyfit(t[w] - t[i], x[w], 3)[-2])
    dv = np.abs(np.array(dv))
    return {"rms_mps": float(np.sqrt(np.mean(dv ** 2))), "p99_mps": float(np.percentile(dv, 99)),
            "max_mps": float(dv.max()), "samples": int(dv.size)}


def main() -> None:
    import sim.cia402_emulator as emu
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=8.0)
    a = ap.parse_args()
    today = emu.SYNC_BACKDATE_MAX_S
    rows = {"at the sender's stamp": [], "at the handling": []}
    try:
        for _ in range(a.runs):
            for label, backdate in (("at the sender's stamp", today), ("at the handling", 0.0)):
                emu.SYNC_BACKDATE_MAX_S = backdate
                rows[label].append(one_run(a.duration))
    finally:
        emu.SYNC_BACKDATE_MAX_S = today
    print("| SYNC latched | runs | heave rate jitter rms / p99 / max (m/s), medians |")
    print("|---|---|---|")
    for label, rs in rows.items():
        med = {k: statistics.median(r[k] for r in rs) for k in ("rms_mps", "p99_mps", "max_mps")}
        print(f"| {label} | {len(rs)} | {med['rms_mps']:.4f} / {med['p99_mps']:.4f} / {med['max_mps']:.4f} |")


if __name__ == "__main__":
    main()
