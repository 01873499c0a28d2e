"""Link benchmark: the 100 Hz deadline loop driving the MAVLink link to the software vehicle.

    .venv/bin/python -m bench.bench_link [--seconds 10] [--runs 3]

Each run starts the software vehicle (PX4 flavour, default rates) in its own process, sending
over UDP on 127.0.0.1 to a VehicleLink; the loop then runs ``--seconds`` at 100 Hz, each tick
polling the link (draining telemetry, the GCS heartbeat when due), sending SET_ATTITUDE_TARGET,
and on every other tick ODOMETRY (50 Hz). Reported: tick-start period p50 / p99 / max, p99 of
|period - 10 ms|, misses (periods > 15 ms), skipped slots, the tick's own time, and how many
setpoints / odometry messages the vehicle counted. Figures are medians over the runs (the
machines are shared and noisy).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import time

import numpy as np

PERIOD_S = 0.01


def _vehicle_process(url: str, stop, out):
    from sim.mavlink_vehicle import run_sim_vehicle
    ep = run_sim_vehicle(url, should_stop=stop.is_set)
    out.put({"setpoints": ep.setpoints_received, "odometry": ep.external_vision.count})


def one_run(seconds: float) -> dict:
    import frames
    from gcs.link import VehicleLink
    from gcs.loop import period_stats, run_deadline_loop

    ctx = mp.get_context("spawn")
    stop, out = ctx.Event(), ctx.Queue()
    with VehicleLink("udpin:127.0.0.1:0") as link:
        proc = ctx.Process(target=_vehicle_process, args=(f"udpout:127.0.0.1:{link.local_port}", stop, out),
                           daemon=True)
        proc.start()
        try:
            link.wait_heartbeat(20.0)
            q = frames.q_enu_flu_to_q_ned_frd(frames.euler_to_quat((0.0, 0.0, 0.0)))
            p = np.array([0.0, -0.8, 0.0])
            rates = np.zeros(3)
            t0_ns = time.monotonic_ns()
            rx0 = link.telemetry.rx_total

            def tick(k, deadline_ns, start_ns):
                link.poll(start_ns)
                ms = (start_ns - t0_ns) // 1_000_000
                link.send_attitude_target(q, rates, 0.3, rate_mode=False, time_boot_ms=ms)
                if k % 2 == 0:
                    link.send_odometry((start_ns - t0_ns) // 1000, p, q, v_ned_mps=rates)
                return True

            rec = run_deadline_loop(tick, PERIOD_S, max_ticks=int(round(seconds / PERIOD_S)))
            rx = link.telemetry.rx_total - rx0
        finally:
            stop.set()
            got = out.get(timeout=20.0) if proc.is_alive() or not out.empty() else {}
            proc.join(10.0)
            if proc.is_alive():
                proc.terminate()
    s = period_stats(rec)
    s["rx_per_s"] = rx / seconds
    s["vehicle_setpoints"] = got.get("setpoints", -1)
    s["vehicle_odometry"] = got.get("odometry", -1)
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    runs = []
    for i in range(a.runs):
        s = one_run(a.seconds)
        runs.append(s)
        print(f"run {i + 1}: period p50 {s['period_ms_p50']:.3f} ms, p99 {s['period_ms_p99']:.3f} ms, "
              f"max {s['period_ms_max']:.3f} ms, p99 |error| {s['abs_error_ms_p99']:.3f} ms, long periods {s['long_periods']}, "
              f"skipped {s['skipped_slots']}, tick p99 {s['tick_ms_p99']:.3f} ms, max {s['tick_ms_max']:.3f} ms, "
              f"start late p99 {s['start_late_ms_p99']:.3f} ms; vehicle got {s['vehicle_setpoints']} setpoints, "
              f"{s['vehicle_odometry']} odometry; {s['rx_per_s']:.0f} msg/s in", flush=True)

    def med(key):
        return statistics.median(r[key] for r in runs)
    print(f"median of {len(runs)} x {a.seconds:g} s at 100 Hz: period p50 {med('period_ms_p50'):.3f} ms, "
          f"p99 {med('period_ms_p99'):.3f} ms, max {med('period_ms_max'):.3f} ms, "
          f"p99 |error| {med('abs_error_ms_p99'):.3f} ms, long periods {med('long_periods'):g}, "
          f"skipped slots {med('skipped_slots'):g}, tick p99 {med('tick_ms_p99'):.3f} ms")


if __name__ == "__main__":
    main()
