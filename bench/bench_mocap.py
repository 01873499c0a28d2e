"""Mocap benchmark: how many NatNet frames per second the reader decodes, its latency from the
emulator's send to the decoded pose, and how long the platform-motion estimate takes.

    .venv/bin/python -m bench.bench_mocap [--quick]

Figures are medians over several runs (the machines are shared and noisy). Latency is measured
on one host with the emulator in its own process (as Motive is): it stamps each frame with
time.monotonic_ns() just before encoding it, the reader's on_frame callback reads the same
system-wide clock after decoding and publishing the snapshot.
"""

from __future__ import annotations

import argparse
import math
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from gcs import natnet as nn
from gcs.mocap import MocapClient, MocapConfig
from gcs.motion_estimator import estimate_motion
from planner.platform import platform_pose_series
from planner.scenario import load_scenario, scenarios_dir
from sim.natnet_server import EmulatedBody, EmulatorConfig, NatNetEmulator, merge_sources, motion_source

DECK = load_scenario(scenarios_dir() / "lab-deck.toml").platform
BODIES = (EmulatedBody("deck", 1), EmulatedBody("vehicle", 2))


def _vehicle(t_s):
    from frames import euler_to_quat
    return {"vehicle": (np.array([math.cos(t_s), math.sin(t_s), 1.0]), euler_to_quat([0.1, 0.0, t_s]))}


SOURCE = merge_sources(motion_source(DECK), _vehicle)


def _armed_client(version) -> MocapClient:
    client = MocapClient(MocapConfig())
    client.send_connect()
    client.handle_datagram(nn.encode_server_info(nn.ServerInfo("Motive", (3, 1, 0, 0), (*version, 0, 0), 10**9)), 0)
    return client


def decode_rate(version, n: int, runs: int) -> tuple[float, float]:
    """(frames/s through handle_datagram, frames/s through decode_frame alone), medians."""
    emu = NatNetEmulator(SOURCE, BODIES, EmulatorConfig(version=version))
    packets = [nn.encode_frame(emu.make_frame(i / 120), version) for i in range(n)]
    full, raw = [], []
    for _ in range(runs):
        client = _armed_client(version)
        t0 = time.perf_counter()
        for i, p in enumerate(packets):
            client.handle_datagram(p, i)
        full.append(n / (time.perf_counter() - t0))
        assert client.snapshot().counters.frames == n
        t0 = time.perf_counter()
        for p in packets:
            nn.decode_frame(memoryview(p)[4:], version)
        raw.append(n / (time.perf_counter() - t0))
    return statistics.median(full), statistics.median(raw)


def udp_rate(version, n: int, runs: int, in_flight: int = 64) -> tuple[float, float]:
    """(decoded frames/s, fraction decoded) for frames sent over 127.0.0.1 as fast as the reader
    takes them: at most ``in_flight`` frames sent and not yet decoded (so the socket buffer, not
    the reader, is never what limits the figure)."""
    emu = NatNetEmulator(SOURCE, BODIES, EmulatorConfig(version=version))
    packets = [nn.encode_frame(emu.make_frame(i / 120), version) for i in range(n)]
    rates, got = [], []
    for _ in range(runs):
        server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        server.bind(("127.0.0.1", 0))
        client = MocapClient(MocapConfig(command_port=server.getsockname()[1]))
        try:
            client.open()
            client.send_connect()
            server.settimeout(2.0)
            _, addr = server.recvfrom(2048)
            server.sendto(nn.encode_server_info(nn.ServerInfo("Motive", (3, 1, 0, 0), (*version, 0, 0), 10**9)), addr)
            client.connect()
            client.start()
            base = client.snapshot().counters.frames
            t0 = time.perf_counter()
            deadline = time.monotonic() + 30.0
            sent = 0
            while sent < n and time.monotonic() < deadline:
                done = client.snapshot().counters.frames - base
                if sent - done < in_flight:
                    server.sendto(packets[sent], addr)
                    sent += 1
                else:
                    time.sleep(0)  # hand the GIL to the reader's thread
            while client.snapshot().counters.frames - base < sent and time.monotonic() < deadline:
                time.sleep(0.0005)
            decoded = client.snapshot().counters.frames - base
            rates.append(decoded / (time.perf_counter() - t0))
            got.append(decoded / n)
        finally:
            client.close()
            server.close()
    return statistics.median(rates), statistics.median(got)


def latency(rate_hz: float, n_frames: int, runs: int, natnet: str = "4.1") -> dict:
    """Send-to-decoded-pose latency (ms): the emulator (`land sim-mocap`, lab-deck) in its own
    process, as Motive is; CLOCK_MONOTONIC is the same in both processes."""
    root = Path(__file__).resolve().parent.parent
    med, p95, p99 = [], [], []
    for _ in range(runs):
        lat: list[int] = []
        done = threading.Event()

        def on_frame(frame, snap):
            lat.append(time.monotonic_ns() - frame.stamp_transmit)
            if len(lat) >= n_frames:
                done.set()

        proc = subprocess.Popen([sys.executable, "-m", "cli", "sim-mocap", "--scenario", str(root / "scenarios/lab-deck.toml"),
                                 "--port", "0", "--frame-rate", str(rate_hz), "--natnet-version", natnet,
                                 "--duration", str(n_frames / rate_hz * 3 + 5)],
                                cwd=root, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        client = None
        try:
            port = int(proc.stdout.readline().split("127.0.0.1:")[1].split(",")[0])
            client = MocapClient(MocapConfig(command_port=port), on_frame=on_frame)
            client.start()
            done.wait(timeout=n_frames / rate_hz * 3 + 2)
        finally:
            if client is not None:
                client.close()
            proc.terminate()
            proc.wait(timeout=5)
        a = np.asarray(lat[10:]) * 1e-6
        med.append(float(np.median(a)))
        p95.append(float(np.percentile(a, 95)))
        p99.append(float(np.percentile(a, 99)))
    return {"median_ms": statistics.median(med), "p95_ms": statistics.median(p95), "p99_ms": statistics.median(p99)}


def estimator_time(duration_s: float, rate_hz: float, runs: int) -> float:
    rng = np.random.default_rng(0)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    P, E = platform_pose_series(DECK, t)
    P, E = P + rng.normal(0, 1e-3, P.shape), E + rng.normal(0, math.radians(0.2), E.shape)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        estimate_motion(t, P, E)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames and runs (a smoke run)")
    args = ap.parse_args()
    runs = 3 if args.quick else 5
    n = 2000 if args.quick else 10000
    print("NatNet reader, 2 rigid bodies (+ their marker sets) per frame; medians of", runs, "runs\n")
    print("| NatNet | frame bytes | decode_frame fps | reader (decode + world + snapshot) fps | over UDP fps | UDP received |")
    print("|---|---|---|---|---|---|")
    for v in ((3, 0), (4, 0), (4, 1)):
        size = len(nn.encode_frame(NatNetEmulator(SOURCE, BODIES, EmulatorConfig(version=v)).make_frame(0.0), v))
        full, raw = decode_rate(v, n, runs)
        udp, got = udp_rate(v, n, runs)
        print(f"| {v[0]}.{v[1]} | {size} | {raw:,.0f} | {full:,.0f} | {udp:,.0f} | {got:.1%} |")
    print("\nLatency, emulator (own process) send -> pose decoded and published (NatNet 4.1, 2 bodies):\n")
    print("| rate | median | p95 | p99 |")
    print("|---|---|---|---|")
    for rate in (120.0, 240.0):
        r = latency(rate, 300 if args.quick else 1000, runs)
        print(f"| {rate:.0f} Hz | {r['median_ms']:.3f} ms | {r['p95_ms']:.3f} ms | {r['p99_ms']:.3f} ms |")
    print("\nPlatform-motion estimate (6 DOF, lab-deck with 1 mm / 0.2 deg noise):\n")
    print("| window | samples | time |")
    print("|---|---|---|")
    for dur, rate in ((6.7, 100.0), (20.0, 100.0), (20.0, 240.0)):
        print(f"| {dur:g} s at {rate:g} Hz | {int(dur * rate)} | {estimator_time(dur, rate, runs) * 1e3:.0f} ms |")


if __name__ == "__main__":
    main()
