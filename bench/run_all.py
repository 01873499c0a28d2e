"""Every benchmark in turn, each with its defaults, as `make bench` runs them.

    .venv/bin/python -m bench.run_all [--only bench_planner bench_rig ...]

Each runs in its own process, one at a time (they time things: nothing else should run beside
them), its output as it comes. The figures and what they mean are in bench/RESULTS.md. The whole
set takes the better part of an hour; bench_fly alone ~4 min, bench_phases ~10 min.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

BENCHES = ("bench_planner", "bench_phases", "bench_replan", "bench_vehicle", "bench_latency", "bench_loop_gap",
           "bench_touchdown", "bench_catch_up", "bench_link", "bench_mocap", "bench_rig", "bench_deck_jitter",
           "bench_flightlog", "bench_fly", "bench_lockstep")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=BENCHES, default=None)
    a = ap.parse_args(argv)
    failed = []
    for name in a.only or BENCHES:
        print(f"\n## {name}\n", flush=True)
        t = time.monotonic()
        rc = subprocess.call([sys.executable, "-m", f"bench.{name}"])
        print(f"\n({name}: {time.monotonic() - t:.0f} s, exit {rc})", flush=True)
        if rc != 0:
            failed.append(name)
    if failed:
        print("failed: " + ", ".join(failed), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
