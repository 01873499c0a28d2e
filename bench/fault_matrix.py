"""The fault matrix: each process of a lab-deck dry run killed or stopped in each phase, the observed outcome beside the expected one.

    .venv/bin/python -m bench.fault_matrix [--processes planner,vehicle,mocap,rig] [--faults kill,stop0.5,stop3]
                                           [--phases preflight,hover,landing] [--no-write]

(`make faults` runs it all and writes its section of bench/RESULTS.md.) Processes: the planner
worker (the ground station's), the software vehicle, the mocap emulator and the emulated rig (the
world's). Faults: SIGKILL; SIGSTOP for 0.5 s or 3 s of the host's time, then SIGCONT. Phases:
preflight (a world role as soon as the world is up; the planner once the preflight has passed),
hover, landing (the plan being flown), deck (touched down, before the disarm). A run of some cells
replaces those rows of the RESULTS.md table and keeps the others. The ground station itself killed is
tests/gcs/test_fly_killed.py's: nothing of the run is left a second later.

What is expected is data (:data:`EXPECTED`), written before the runs: a SIGSTOP of any process
changes nothing but the wall time, because every process of a dry run is on one lockstep clock
(a stopped participant stops the clock for all); a SIGKILL is the failsafe that watches that
process, within its limit and a tick of the run's clock.
"""

from __future__ import annotations

import argparse
import os
import signal
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

PROCESSES = ("planner", "vehicle", "mocap", "rig")
FAULTS = ("kill", "stop0.5", "stop3")
PHASES = ("preflight", "hover", "landing", "deck")
TICK_S = 0.01


@dataclass(frozen=True)
class Expect:
    outcome: str                 # "landed", "refused" (the preflight refuses to fly), or a failsafe's name
    within_s: float | None = None   # the failsafe this long after the fault at most (the run's clock)


def _kill_expect(process: str, phase: str) -> Expect:
    from gcs.flight_logic import FailsafeLimits
    lim = FailsafeLimits()
    if phase == "deck":
        # touched down, thrust cut: nothing lifts it off the deck again (gcs.phase.judged_health); only a
        # vehicle gone silent is still a failsafe there: its disarm cannot be confirmed, the stream stops
        return Expect("heartbeat_lost", lim.link_timeout_s + 2 * TICK_S) if process == "vehicle" else Expect("landed")
    if phase == "preflight":
        # the world's roles before the preflight: it finds no vehicle, mocap or rig; the planner
        # after it: the loop's first tick sees it dead
        return Expect("planner_failed", 0.1) if process == "planner" else Expect("refused")
    return {
        "planner": Expect("planner_failed", 0.1),
        # the autopilot gone, its body still where mocap sees it (the emulator keeps the last truth,
        # as Motive keeps tracking a dead vehicle's markers): nothing from the vehicle, then a tick
        "vehicle": Expect("heartbeat_lost", lim.link_timeout_s + 2 * TICK_S),
        "mocap": Expect("mocap_stale", lim.mocap_stale_s + 1 / 120 + 2 * TICK_S),
        # the emulated drives' heartbeats stop: the rig's watchdog (0.15 s in lab-rig.toml) then a tick
        "rig": Expect("rig_fault", 0.15 + 0.1),
    }[process]


EXPECTED: dict[tuple[str, str, str], Expect] = {
    (p, f, ph): (_kill_expect(p, ph) if f == "kill" else Expect("landed"))
    for p in PROCESSES for f in FAULTS for ph in PHASES
}


@dataclass(frozen=True)
class Observed:
    outcome: str
    after_s: float | None        # the failsafe's time after the fault (the run's clock)
    detail: str = ""
    injected: bool = True


def _signal(pid: int, fault: str) -> None:
    if fault == "kill":
        os.kill(pid, signal.SIGKILL)
        return
    os.kill(pid, signal.SIGSTOP)
    # the host's time, not the run's: a stall is what a busy host does
    t = threading.Timer(float(fault[len("stop"):]), os.kill, (pid, signal.SIGCONT))
    t.daemon = True
    t.start()


def run_cell(scenario, process: str, fault: str, phase: str) -> Observed:
    """One dry run of ``scenario`` (lockstep, as fast as the CPU allows) with the fault injected."""
    import timebase
    from gcs.fly import FlyError, dry_run
    from gcs.flight import FlightSettings
    from gcs.plan_policy import RequestPolicy

    box: dict = {}

    def pid_of(flight=None) -> int:
        if process == "planner":
            return flight.planner._proc.pid
        return box["world"].procs[process].pid

    def inject(flight=None) -> None:
        box["t_ns"] = timebase.monotonic_ns()
        _signal(pid_of(flight), fault)

    def on_world(world):
        box["world"] = world
        if phase == "preflight" and process != "planner":
            inject()

    def on_flight(flight):
        if phase == "preflight" and process == "planner":
            inject(flight)

    def on_wait(flight):
        box["flight"] = flight
        if "t_ns" in box:
            return
        if (phase == "hover" and flight.phase == "hover") or (
                phase == "landing" and flight.phase == "execute" and flight._active is not None) or (
                phase == "deck" and flight.phase == "touchdown"):
            inject(flight)

    settings = FlightSettings(max_flight_s=60.0, requests=RequestPolicy(first_plan_lead_s=3.0))
    with tempfile.TemporaryDirectory(prefix="fault-matrix-") as tmp:
        try:
            report, _ = dry_run(scenario, log_dir=Path(tmp) / "logs", workdir=Path(tmp) / "world", settings=settings,
                                on_world=on_world, on_flight=on_flight, on_wait=on_wait, clock_rate=0.0, settle_s=0.3)
        except FlyError as exc:
            return Observed("refused", None, str(exc)[:120], "t_ns" in box)
    flight = box.get("flight")
    after = None
    if report.failsafe is not None and flight is not None and flight.failsafe_t_ns is not None and "t_ns" in box:
        after = (flight.failsafe_t_ns - box["t_ns"]) * 1e-9
    if report.failsafe is not None:
        return Observed(report.failsafe[0], after, report.outcome[:120], "t_ns" in box)
    return Observed("landed" if report.outcome == "landed" else report.outcome[:60], None, report.outcome[:120],
                    "t_ns" in box)


def agrees(e: Expect, o: Observed) -> bool:
    if not o.injected or o.outcome != e.outcome:
        return False
    return e.within_s is None or (o.after_s is not None and 0.0 <= o.after_s <= e.within_s)


def table(rows: list[tuple[tuple[str, str, str], Expect, Observed]]) -> str:
    out = ["| process | fault | phase | expected | observed | agrees |", "|---|---|---|---|---|---|"]
    for (p, f, ph), e, o in rows:
        exp = e.outcome + (f" within {e.within_s:.3f} s" if e.within_s is not None else "")
        obs = o.outcome + (f" after {o.after_s:.3f} s" if o.after_s is not None else "")
        if not o.injected:
            obs += " (the fault was never injected)"
        out.append(f"| {p} | {f} | {ph} | {exp} | {obs} | {'yes' if agrees(e, o) else '**no**'} |")
    return "\n".join(out)


def _merge(old_section: str, new_rows: list[str]) -> list[str]:
    """The table rows of ``old_section`` with those of the same cell replaced by ``new_rows``, in
    the matrix's order."""
    def key(row: str) -> tuple:
        c = [x.strip() for x in row.strip("|").split("|")]
        return tuple(c[:3])
    rows = {key(r): r for r in old_section.splitlines() if r.startswith("| ") and not r.startswith("| process")}
    rows.update({key(r): r for r in new_rows})
    order = {(p, f, ph): i for i, (p, f, ph) in enumerate(EXPECTED)}
    return [rows[k] for k in sorted(rows, key=lambda k: order.get(k, len(order)))]


def main(argv=None) -> int:
    from bench import write_results_section
    from planner.scenario import load_scenario, scenarios_dir

    ap = argparse.ArgumentParser(prog="python -m bench.fault_matrix", description=__doc__.splitlines()[0])
    ap.add_argument("--processes", default=",".join(PROCESSES))
    ap.add_argument("--faults", default=",".join(FAULTS))
    ap.add_argument("--phases", default=",".join(PHASES))
    ap.add_argument("--no-write", action="store_true", help="print only; bench/RESULTS.md untouched")
    a = ap.parse_args(argv)
    picked = [tuple(x.split(",")) for x in (a.processes, a.faults, a.phases)]
    for names, known, what in zip(picked, (PROCESSES, FAULTS, PHASES), ("--processes", "--faults", "--phases")):
        bad = [n for n in names if n not in known]
        if bad:
            ap.error(f"{what} {','.join(bad)}: expected some of {','.join(known)}")
    scenario = load_scenario(scenarios_dir() / "lab-deck.toml")
    rows = []
    t0 = time.perf_counter()
    for p in picked[0]:
        for f in picked[1]:
            for ph in picked[2]:
                o = run_cell(scenario, p, f, ph)
                rows.append(((p, f, ph), EXPECTED[(p, f, ph)], o))
                print(table([rows[-1]]).splitlines()[-1], flush=True)
    text = table(rows)
    n_ok = sum(agrees(e, o) for _, e, o in rows)
    summary = f"{n_ok} of {len(rows)} cells as expected; {time.perf_counter() - t0:.0f} s, {os.cpu_count()} cores"
    print(text)
    print(summary)
    if not a.no_write:
        from bench import RESULTS
        begin, end = "<!-- ==== fault_matrix ==== -->", "<!-- ==== end fault_matrix ==== -->"
        old = RESULTS.read_text() if RESULTS.exists() else ""
        old_section = old[old.index(begin):old.index(end)] if begin in old and end in old else ""
        merged = _merge(old_section, text.splitlines()[2:])
        n_all = sum(1 for r in merged if r.endswith("| yes |"))
        head = "\n".join(text.splitlines()[:2])
        write_results_section(begin, end, f"{begin}\n## The fault matrix: lab-deck dry runs with a process killed or "
                                          f"stopped (bench.fault_matrix)\n\n`python -m bench.fault_matrix`, last run "
                                          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} ({summary} in that run); "
                                          f"{n_all} of {len(merged)} cells in the table as expected.\n\n"
                                          f"{head}\n" + "\n".join(merged) + f"\n{end}")
    return 0 if n_ok == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
