"""Every benchmark in turn, each with its defaults, as `make bench` runs them.

    .venv/bin/python -m bench.run_all [--only bench_planner bench_rig ...] [--no-write]

Each runs in its own process, one at a time (they time things: nothing else should run beside
them), its output shown as it comes. The benchmarks that write their own section of
bench/RESULTS.md (SELF_WRITING) do so; the output of each of the others becomes its section
there, between its markers, with the command and the date. So RESULTS.md holds the figures of
the last run of each benchmark, and history lives in git. The whole set takes over an hour.
"""

from __future__ import annotations

import argparse
import ast
import datetime
import os
import subprocess
import sys
import time
from pathlib import Path

from bench import write_results_section

BENCHES = ("bench_planner", "bench_planner_generated", "bench_phases", "bench_replan", "bench_ordering", "bench_scaling",
           "bench_vehicle",
           "bench_latency", "bench_loop_gap", "bench_touchdown", "bench_catch_up", "bench_link", "bench_mocap",
           "bench_rig", "bench_deck_jitter", "bench_flightlog", "bench_fly", "bench_lockstep", "bench_campaign",
           "bench_closed_loop")
SELF_WRITING = ("bench_planner_generated", "bench_lockstep", "bench_campaign", "bench_closed_loop")


def markers(name: str) -> tuple[str, str]:
    return f"<!-- ==== {name} ==== -->", f"<!-- ==== end {name} ==== -->"


def _title(name: str) -> str:
    """The first sentence of a benchmark's docstring (its first paragraph, up to a full stop)."""
    doc = ast.get_docstring(ast.parse((Path(__file__).parent / f"{name}.py").read_text())) or ""
    para = " ".join(doc.strip().split("\n\n")[0].split())
    return (para.split(". ")[0].rstrip(".") or name) if para else name


def section(name: str, output: str, seconds: float, when: datetime.datetime) -> str:
    """A benchmark's printed report as its RESULTS.md section."""
    begin, end = markers(name)
    title = _title(name)
    head = (f"## {title} ({name})\n\n`python -m bench.{name}` with its defaults, {when:%Y-%m-%d %H:%M} UTC, "
            f"{os.cpu_count()} cores, {seconds:.0f} s. Its output:\n\n")
    return f"{begin}\n{head}```\n{output.rstrip()}\n```\n{end}"


def run(name: str) -> tuple[int, str, float]:
    """Run one benchmark, echoing its output; (exit code, output, wall seconds)."""
    t = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", f"bench.{name}"], stdout=subprocess.PIPE, text=True)
    lines = []
    for line in p.stdout:
        sys.stdout.write(line)
        sys.stdout.flush()
        lines.append(line)
    return p.wait(), "".join(lines), time.monotonic() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=BENCHES, default=None)
    ap.add_argument("--no-write", action="store_true", help="print only; RESULTS.md is left as it is")
    a = ap.parse_args(argv)
    failed = []
    for name in a.only or BENCHES:
        print(f"\n## {name}\n", flush=True)
        when = datetime.datetime.now(datetime.timezone.utc)
        rc, out, seconds = run(name)
        print(f"\n({name}: {seconds:.0f} s, exit {rc})", flush=True)
        if rc != 0:
            failed.append(name)
        elif name not in SELF_WRITING and not a.no_write:
            write_results_section(*markers(name), section(name, out, seconds, when))
    if failed:
        print("failed: " + ", ".join(failed), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
