"""Recorder cost per message and throughput against the 100 Hz loop's message rate.

Run: .venv/bin/python -m bench.bench_flightlog   (about half a minute; figures into bench/RESULTS.md)

1. Producer cost: ns per call of log / log_pose / event / mavlink, with the writer thread running
   (what the 100 Hz loop pays), median over REPEATS runs of N calls.
2. Writer throughput: queue items per second the writer thread turns into files (JSON, MCAP with
   zstd chunks, .tlog), draining a pre-filled queue of the flight's mix; median over REPEATS.
3. The flight's message rate: per second, 100 setpoints + 100 controller records + 100 MAVLink
   packets out + ~10 in, and 120 Hz mocap of two bodies (pose + quality each) = LOOP_RATE items/s.
4. A real 100 Hz loop (sleep to ~1 ms before the deadline, then spin) for LOOP_S seconds, logging
   that mix, against the same loop without a recorder, alternated in one run: period p50/p99/max.
"""

from __future__ import annotations

import statistics
import tempfile
import time

import numpy as np

from flightlog import topics as T
from flightlog.recorder import Recorder, RecorderSettings

N = 20_000
REPEATS = 5
LOOP_S = 3.0
LOOP_RATE = 100 * 3 + 10 + 120 * 2 * 2  # items/s: see the module docstring


def _setpoint(k: int) -> dict:
    return {"q_enu_flu": [1.0, 0.0, 0.0, 0.0], "body_rate_radps": [0.01, -0.02, 0.0], "thrust_norm": 0.4,
            "thrust_n": 7.0, "t_sched_ns": k * 10_000_000, "t_sent_ns": k * 10_000_000 + 200_000, "period_ms": 10.0}


def _mav_packet() -> bytes:
    from pymavlink.dialects.v20 import common as mavlink2
    m = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    return m.set_attitude_target_encode(0, 1, 1, 0, [1.0, 0, 0, 0], 0.0, 0.0, 0.0, 0.5).pack(m)


def producer_cost(tmp: str, writer_running: bool = True) -> dict[str, float]:
    pkt = _mav_packet()
    q = (1.0, 0.0, 0.0, 0.0)
    p = (0.1, 0.2, 1.0)
    calls = {
        "log(/setpoint)": lambda rec, k: rec.log(T.SETPOINT, _setpoint(k)),
        "log_pose": lambda rec, k: rec.log_pose(T.VEHICLE_POSE, p, q),
        "event": lambda rec, k: rec.event("info", "x"),
        "mavlink": lambda rec, k: rec.mavlink("out", pkt),
    }
    out = {}
    for name, fn in calls.items():
        runs = []
        for _ in range(REPEATS):
            settings = RecorderSettings() if writer_running else RecorderSettings(max_queue=10**7, poll_interval_s=60.0)
            with Recorder.create(tmp, "bench-producer", settings=settings) as rec:
                time.sleep(0.02)
                t0 = time.perf_counter_ns()
                for k in range(N):
                    fn(rec, k)
                runs.append((time.perf_counter_ns() - t0) / N)
                assert rec.dropped == 0
        out[name] = statistics.median(runs)
    return out


def _dict_cost() -> float:
    runs = []
    for _ in range(REPEATS):
        t0 = time.perf_counter_ns()
        for k in range(N):
            _setpoint(k)
        runs.append((time.perf_counter_ns() - t0) / N)
    return statistics.median(runs)


def _mix_tick(rec: Recorder, k: int, pkt: bytes) -> None:
    """What one 10 ms tick of a flight logs (mocap at 120 Hz: 1.2 frames of two bodies per tick)."""
    rec.log(T.SETPOINT, _setpoint(k))
    rec.log(T.CONTROLLER, {"position_error_m": [0.01, 0.0, -0.02], "velocity_error_mps": [0.0, 0.1, 0.0],
                           "adaptive_gains": [1.0, 0.0, 0.01]})
    rec.mavlink("out", pkt)
    frames = 2 if k % 5 == 0 else 1
    for _ in range(frames):
        for body, topic in (("vehicle", T.VEHICLE_POSE), ("deck", T.DECK_POSE)):
            rec.log_pose(topic, (0.1, 0.2, 1.0), (1.0, 0.0, 0.0, 0.0))
            rec.log(T.MOCAP_QUALITY, {"body": body, "tracking_valid": True, "mean_error_m": 2e-4,
                                      "frame_number": k, "latency_ms": 4.0})
    if k % 10 == 0:
        rec.mavlink("in", pkt)


def writer_throughput(tmp: str) -> float:
    pkt = _mav_packet()
    rates = []
    for _ in range(REPEATS):
        rec = Recorder.create(tmp, "bench-writer", settings=RecorderSettings(max_queue=10**7, poll_interval_s=60.0))
        time.sleep(0.05)  # the writer takes its first (empty) look, then sleeps: the queue fills undisturbed
        for k in range(3000):
            _mix_tick(rec, k, pkt)
        n = len(rec._q)
        t0 = time.perf_counter()
        rec.close()
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates)


def loop_periods(tmp: str) -> dict[str, dict[str, float]]:
    """A 100 Hz loop with and without the recorder, alternating 0.5 s blocks within one run."""
    pkt = _mav_packet()
    period_ns = 10_000_000
    periods = {"without": [], "with": []}
    lateness = {"without": [], "with": []}  # how long after its deadline the loop got to run (GIL, OS)
    tick_cost = []
    rec = Recorder.create(tmp, "bench-loop")
    try:
        k = 0
        t_next = time.monotonic_ns() + period_ns
        last = None
        block = 0
        t_end = time.monotonic_ns() + int(LOOP_S * 2 * 1e9)
        while time.monotonic_ns() < t_end:
            use = "with" if block % 2 else "without"
            for _ in range(50):
                while True:  # sleep to ~1 ms before the deadline, then spin on the clock
                    rem = t_next - time.monotonic_ns()
                    if rem <= 0:
                        break
                    if rem > 1_200_000:
                        time.sleep((rem - 1_000_000) / 1e9)
                now = time.monotonic_ns()
                lateness[use].append((now - t_next) / 1e3)
                if last is not None:
                    periods[use].append((now - last) / 1e6)
                last = now
                if use == "with":
                    c0 = time.perf_counter_ns()
                    _mix_tick(rec, k, pkt)
                    tick_cost.append((time.perf_counter_ns() - c0) / 1e3)
                k += 1
                t_next += period_ns
            block += 1
    finally:
        rec.close()
    stats = {}
    for key, v in periods.items():
        a = np.asarray(v[1:])
        late = np.asarray(lateness[key])
        stats[key] = {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
                      "max_ms": float(np.max(a)), "n": int(a.size),
                      "late_p50_us": float(np.percentile(late, 50)), "late_p99_us": float(np.percentile(late, 99)),
                      "late_max_us": float(np.max(late))}
    tc = np.asarray(tick_cost)
    stats["tick_cost_us"] = {"p50": float(np.percentile(tc, 50)), "p99": float(np.percentile(tc, 99)),
                             "max": float(np.max(tc))}
    stats["dropped"] = rec.dropped
    return stats


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        cost = producer_cost(tmp)
        cost_alone = producer_cost(tmp, writer_running=False)
        dict_ns = _dict_cost()
        thr = writer_throughput(tmp)
        loop = loop_periods(tmp)
    print("recorder producer cost, ns per call (median of %d x %d calls):" % (REPEATS, N))
    print(f"  {'call':16s} {'writer running':>15s} {'writer asleep':>14s}")
    for k, v in cost.items():
        print(f"  {k:16s} {v:12.0f} ns {cost_alone[k]:11.0f} ns")
    print(f"  (building the setpoint dict itself, outside the recorder: {dict_ns:.0f} ns)")
    print("  (a tight loop outruns the writer, so the queue backs up to ~10^5 items and Python's cyclic GC\n"
          "   over them shows in these figures; in the 100 Hz loop below the queue stays short)")
    print(f"writer throughput: {thr:,.0f} items/s (median of {REPEATS}); the flight needs {LOOP_RATE} items/s: "
          f"headroom x{thr / LOOP_RATE:.1f}")
    print(f"100 Hz loop, {LOOP_S:.0f} s with and {LOOP_S:.0f} s without the recorder, alternated in one run:")
    for key in ("without", "with"):
        s = loop[key]
        print(f"  {key:8s} period p50 {s['p50_ms']:.3f} ms  p99 {s['p99_ms']:.3f} ms  max {s['max_ms']:.3f} ms  (n={s['n']}); "
              f"wake after deadline p50 {s['late_p50_us']:.0f} us  p99 {s['late_p99_us']:.0f} us  max {s['late_max_us']:.0f} us")
    print(f"  recorder calls per tick (the whole flight mix, measured in the loop): "
          f"p50 {loop['tick_cost_us']['p50']:.1f} us, p99 {loop['tick_cost_us']['p99']:.1f} us, "
          f"max {loop['tick_cost_us']['max']:.1f} us; dropped {loop['dropped']}")
    print(f"  ratio p99 with/without: {loop['with']['p99_ms'] / loop['without']['p99_ms']:.3f}")


if __name__ == "__main__":
    main()
