"""The fault matrix: each process of a lab-deck dry run killed, stopped, cut off or corrupted in each phase.

The observed outcome is written beside the expected one.

    .venv/bin/python -m bench.fault_matrix [--processes gcs,planner,vehicle,mocap,rig]
                                           [--faults kill,stop0.5,stop3,cut,corrupt]
                                           [--phases preflight,hover,landing,deck] [--no-write]

(`make faults` runs it all and writes its section of bench/RESULTS.md.) Processes: the ground
station (run as a child process of the harness, `land fly --dry-run`'s own code), its planner
worker, the software vehicle, the mocap emulator and the emulated rig (the world's). Faults:
SIGKILL; SIGSTOP for 0.5 s or 3 s of the host's time, then SIGCONT; ``cut``, its sockets and
channels cut off, and ``corrupt``, one byte of each datagram or message it sends inverted
(timebase.faults: the process's own send and receive paths, started by a signal as the others are).
Phases: preflight (a world role or the ground station as soon as the world is up; the planner once
the preflight has passed), hover, landing (the plan being flown), deck (touched down, before the
disarm). A run of some cells replaces those rows of the RESULTS.md table and keeps the others.

Every cell also reads the run's records back with the field's own readers (bench.readback):
run.mcap, mavlink.tlog, can.log, summary.json up to the fault, and ``land review`` naming the outcome
and the failsafe at its instant; a cell agrees only if they do. For the ground station killed, its
outcome is ``killed``: no process of the run is left a second after the kill.

What is expected is data (:data:`EXPECTED`), written before the runs: a SIGSTOP of any process
changes nothing but the wall time, because every process of a dry run is on one lockstep clock
(a stopped participant stops the clock for all); a SIGKILL, a cut or a corruption is the failsafe
that watches that process's output, within its limit and a tick of the run's clock (the reasons
are beside each entry below).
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

PROCESSES = ("gcs", "planner", "vehicle", "mocap", "rig")
FAULTS = ("kill", "stop0.5", "stop3", "cut", "corrupt")
PHASES = ("preflight", "hover", "landing", "deck")
TICK_S = 0.01
LEFT_WITHIN_S = 1.0        # the ground station killed: no process of the run left this long after (host s)


@dataclass(frozen=True)
class Expect:
    # "landed", "refused" (the preflight refuses to fly), "killed" (the ground station: nothing of the
    # run left), or a failsafe's name; "a|b": whichever of two failsafes comes first
    outcome: str
    within_s: float | None = None   # the failsafe this long after the fault at most (the run's clock)

    def allows(self, outcome: str) -> bool:
        return outcome in self.outcome.split("|")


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


def _link_expect(process: str, fault: str, phase: str) -> Expect:
    """A process cut off, or its output corrupted (one byte per message, timebase.faults)."""
    from gcs.flight_logic import FailsafeLimits
    from gcs.plan_policy import RequestPolicy
    lim, req = FailsafeLimits(), RequestPolicy()
    silent_vehicle = Expect("heartbeat_lost", lim.link_timeout_s + 2 * TICK_S)
    stale_mocap = Expect("mocap_stale", lim.mocap_stale_s + 1 / 120 + 2 * TICK_S)
    if process == "vehicle":
        # MAVLink 2's CRC-16 finds every single-byte error: a corrupted packet is dropped by the
        # parser, so a corrupting vehicle is a silent one, as a cut one is (on the deck too: its
        # disarm cannot be confirmed); before the flight there is no heartbeat to start from
        return Expect("refused") if phase == "preflight" else silent_vehicle
    if process == "rig":
        # a CAN frame with a byte altered fails the receivers' CRC on the wire and is never
        # delivered: cut or corrupted, the drives' frames stop; the rig's heartbeat watchdog (0.15 s
        # in lab-rig.toml) then a tick. Before the flight the rig does not home; on the deck the rig
        # is not judged
        return {"preflight": Expect("refused"), "deck": Expect("landed")}.get(phase, Expect("rig_fault", 0.15 + 0.1))
    if process == "mocap":
        if fault == "cut":
            return {"preflight": Expect("refused"), "deck": Expect("landed")}.get(phase, stale_mocap)
        # NatNet has no checksum. One byte in ~200 of a frame: most frames keep the vehicle's and the
        # deck's poses whole; what the reader can see is dropped (malformed sizes, unknown ids, frame
        # numbers, non-finite or non-unit quaternions, jumps beyond max_speed_mps, and times that do
        # not fit the stream), so the poses stay fresh and the flight goes on. Before the flight too:
        # written first as "refused" (no usable server info or model definitions), the run landed.
        # The reader sends NAT_CONNECT again until a reply parses and the altered byte moves with
        # each reply; 249 of a server info's 283 bytes are the app name's NUL padding (the reply
        # decodes the same), 11 places are rejected, 23 decode to other values (versions, clock
        # rate, port, multicast fields), so a usable reply soon comes
        return Expect("landed")
    if process == "planner":
        if fault == "cut":
            # nothing answered: a request unanswered planner_stuck_s restarts the worker (a fresh one,
            # not cut), whose plan comes before first_plan_timeout_s; in the landing the plan in hand
            # is flown (its replans lost); on the deck the planner is not judged
            return Expect("landed")
        # an answer with a byte altered fails the channel's CRC-32 (timebase.channel): the planner has
        # failed at its first answer after the fault: in the hover or before, the first plan's,
        # which comes before first_plan_timeout_s; in the landing the next replan's (asked every
        # replan_every_s, its solve modelled well under a second); on the deck the planner is not judged
        return {"preflight": Expect("planner_failed", lim.first_plan_timeout_s),
                "hover": Expect("planner_failed", lim.first_plan_timeout_s),
                "landing": Expect("planner_failed", req.replan_every_s + 1.0 + 2 * TICK_S),
                "deck": Expect("landed")}[phase]
    # the ground station: cut, it hears neither mocap (the first failsafe to trip, mocap_stale_s)
    # nor the vehicle (on the deck the only one judged); before the flight, no heartbeat: refused
    if fault == "cut":
        return {"preflight": Expect("refused"), "deck": silent_vehicle}.get(phase, stale_mocap)
    # corrupted, what it sends is lost (MAVLink's CRC, the channels' CRC-32; its CAN bus is its rig
    # worker's, another process, as its cut leaves the rig's frames to that worker). The vehicle
    # hears no setpoint: PX4's COM_OF_LOSS_T (1 s in the software vehicle) leaves OFFBOARD, which the
    # ground station sees in the next HEARTBEAT (5 Hz) as a mode it did not ask for; the planner's
    # next request fails its CRC in the worker, which ends (planner_failed) if one is asked first.
    # Before the flight no parameter request is answered: refused
    if phase == "preflight":
        return Expect("refused")
    # On the deck: written first as pilot_takeover within 1.22 s; the run landed. The ground station
    # does not judge the mode once touched down (gcs.flight._pilot_mode), and the vehicle's own
    # offboard-loss action (COM_OBL_RC_ACT: AUTO.LAND) and COM_DISARM_LAND (2 s) disarm it there
    if phase == "deck":
        return Expect("landed")
    return Expect("pilot_takeover|planner_failed", 1.0 + 0.2 + 2 * TICK_S)


def _expect(process: str, fault: str, phase: str) -> Expect:
    if fault.startswith("stop"):
        return Expect("landed")
    if fault == "kill":
        return Expect("killed") if process == "gcs" else _kill_expect(process, phase)
    return _link_expect(process, fault, phase)


# Disagreements seen in runs, and what was done about them (written under the table).
NOTES: dict[tuple[str, str, str], str] = {
    ("mocap", "corrupt", "preflight"): (
        "expected `refused` when first written, observed `landed`: the reader sends NAT_CONNECT again until a "
        "reply parses and the altered byte's place moves with each reply; 249 of a server info's 283 bytes are "
        "the app name's NUL padding (the reply decodes the same), so a usable reply soon comes. The expectation "
        "was wrong and is now `landed`. What remains: 23 places decode to other values (NatNet and app "
        "versions, the clock rate, the data port, the multicast fields), which the reader cannot tell."),
    ("gcs", "corrupt", "deck"): (
        "expected `pilot_takeover` within 1.22 s when first written, observed `landed`: once touched down the "
        "ground station does not judge the vehicle's mode (gcs.flight._pilot_mode), and the vehicle's own "
        "offboard-loss action (AUTO.LAND) and COM_DISARM_LAND (2 s) disarm it on the deck, which the ground "
        "station sees. The expectation was wrong and is now `landed`."),
    ("planner", "corrupt", "landing"): (
        "without the channel's CRC-32 this cell lands with no failsafe: the corrupted answer raised "
        "UnicodeDecodeError in the flight's supervisor thread, which died unseen (no more plans or estimates). "
        "Fixed at the cause (the CRC-32: planner_failed) and in the flight: a supervisor thread that raises is "
        "the internal_error failsafe at the loop's next tick."),
}

EXPECTED: dict[tuple[str, str, str], Expect] = {
    (p, f, ph): _expect(p, f, ph) for p in PROCESSES for f in FAULTS for ph in PHASES
}


@dataclass(frozen=True)
class Observed:
    outcome: str
    after_s: float | None        # the failsafe's time after the fault (the run's clock)
    detail: str = ""
    injected: bool = True
    records: tuple[str, ...] | None = ()   # where the records fall short (bench.readback); None: not read


def _signal(pid: int, fault: str) -> None:
    from timebase import faults
    if fault == "kill":
        os.kill(pid, signal.SIGKILL)
        return
    if fault in faults.FAULTS:
        os.kill(pid, faults.signal_for(fault))
        return
    os.kill(pid, signal.SIGSTOP)
    # the host's time, not the run's: a stall is what a busy host does
    t = threading.Timer(float(fault[len("stop"):]), os.kill, (pid, signal.SIGCONT))
    t.daemon = True
    t.start()


def _phase_reached(phase: str, flight) -> bool:
    return ((phase == "hover" and flight.phase == "hover")
            or (phase == "landing" and flight.phase == "execute" and flight._active is not None)
            or (phase == "deck" and flight.phase == "touchdown"))


def _settings():
    from gcs.flight import FlightSettings
    from gcs.plan_policy import RequestPolicy
    return FlightSettings(max_flight_s=60.0, requests=RequestPolicy(first_plan_lead_s=3.0))


def _records(run_dir: Path | None, *, fault_t_ns, closed: bool, failsafe, failsafe_t_ns, outcome,
             refused: bool = False) -> tuple[str, ...]:
    """bench.readback's problems with the run's records (a refused run: read back and closed only)."""
    from bench.readback import problems, read_back
    if run_dir is None or not run_dir.is_dir():
        return ("no run folder",)
    rb = read_back(run_dir)
    if refused:
        out = list(rb.errors)
        if not rb.mcap:
            out.append("run.mcap: no message read back")
        if rb.summary is None or rb.summary.get("closed") is not True:
            out.append("summary.json: the run is not closed")
        return tuple(out)
    return tuple(problems(rb, fault_t_ns=fault_t_ns, closed=closed, failsafe=failsafe, failsafe_t_ns=failsafe_t_ns,
                          outcome=outcome))


def _one_run_dir(logs: Path) -> Path | None:
    dirs = [d for d in logs.iterdir() if d.is_dir()] if logs.is_dir() else []
    return dirs[0] if len(dirs) == 1 else None


def run_cell(scenario, process: str, fault: str, phase: str) -> Observed:
    """One dry run of ``scenario`` (lockstep, as fast as the CPU allows) with the fault injected,
    its records read back. The ground station's cells run it as a child process (:func:`_run_gcs_cell`)."""
    import timebase
    from gcs.fly import FlyError, dry_run
    from timebase import faults

    if process == "gcs":
        return _run_gcs_cell(scenario, fault, phase)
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
        if "t_ns" not in box and _phase_reached(phase, flight):
            inject(flight)

    saved = os.environ.get(faults.ENV)
    os.environ[faults.ENV] = "1"     # the world's processes and the workers take the faults' signals
    try:
        with tempfile.TemporaryDirectory(prefix="fault-matrix-") as tmp:
            logs = Path(tmp) / "logs"
            try:
                report, _ = dry_run(scenario, log_dir=logs, workdir=Path(tmp) / "world", settings=_settings(),
                                    on_world=on_world, on_flight=on_flight, on_wait=on_wait, clock_rate=0.0,
                                    settle_s=0.3)
            except FlyError as exc:
                return Observed("refused", None, str(exc)[:120], "t_ns" in box,
                                _records(_one_run_dir(logs), fault_t_ns=None, closed=True, failsafe=None,
                                         failsafe_t_ns=None, outcome=None, refused=True))
            flight = box.get("flight")
            fs_t_ns = None if flight is None else flight.failsafe_t_ns
            records = _records(report.run_dir, fault_t_ns=box.get("t_ns"), closed=True,
                               failsafe=report.failsafe[0] if report.failsafe else None, failsafe_t_ns=fs_t_ns,
                               outcome=report.outcome)
    finally:
        if saved is None:
            os.environ.pop(faults.ENV, None)
        else:
            os.environ[faults.ENV] = saved
    return _observed(report.outcome, report.failsafe, fs_t_ns, box.get("t_ns"), records)


def _observed(outcome: str, failsafe, failsafe_t_ns, fault_t_ns, records) -> Observed:
    after = None
    if failsafe is not None and failsafe_t_ns is not None and fault_t_ns is not None:
        after = (failsafe_t_ns - fault_t_ns) * 1e-9
    if failsafe is not None:
        return Observed(failsafe[0], after, outcome[:120], fault_t_ns is not None, records)
    return Observed("landed" if outcome == "landed" else outcome[:60], None, outcome[:120], fault_t_ns is not None,
                    records)


# The ground station as a child process: `land fly --dry-run`'s own code (gcs.fly.dry_run). When the
# phase it was given is reached it writes the run's clock to the marker and holds the clock (its
# main thread is a participant) until the harness has injected the fault and written the go file:
# the fault's instant is the marker's, whatever the host's delay. A SIGSTOP is sent after the go,
# so that it stops the ground station while it runs (a stop while it holds the clock would stop nothing).
GCS_CHILD = r"""
import json, sys, time
from pathlib import Path
import timebase
from timebase import faults
from bench.fault_matrix import _phase_reached, _settings
from gcs.fly import FlyError, dry_run
from planner.scenario import load_scenario
phase, scenario_path, marker, go, result, logs, work = sys.argv[1:8]
marker, go, result, logs, work = (Path(a) for a in (marker, go, result, logs, work))
faults.arm()
box = {}
def hold():
    box["t_ns"] = timebase.monotonic_ns()
    tmp = marker.with_suffix(".tmp")
    tmp.write_text(str(box["t_ns"]))
    tmp.replace(marker)
    end = time.monotonic() + 60.0
    while not go.exists() and time.monotonic() < end:
        time.sleep(0.005)
def on_world(world):
    if phase == "preflight" and "t_ns" not in box:
        hold()
def on_wait(flight):
    box["flight"] = flight
    if "t_ns" not in box and _phase_reached(phase, flight):
        hold()
out = {}
try:
    report, _ = dry_run(load_scenario(scenario_path), log_dir=logs, workdir=work, settings=_settings(),
                        on_world=on_world, on_wait=on_wait, clock_rate=0.0, settle_s=0.3)
    fl = box.get("flight")
    out = {"outcome": report.outcome, "failsafe": list(report.failsafe) if report.failsafe else None,
           "failsafe_t_ns": None if fl is None else fl.failsafe_t_ns, "run_dir": str(report.run_dir)}
except FlyError as exc:
    out = {"refused": str(exc)}
result.write_text(json.dumps(out))
"""


def _run_gcs_cell(scenario, fault: str, phase: str) -> Observed:
    import json
    import subprocess
    import sys
    import uuid

    from bench.readback import tagged, wait_gone
    from timebase import faults
    tag = uuid.uuid4().hex
    with tempfile.TemporaryDirectory(prefix="fault-matrix-gcs-") as tmp:
        tmp = Path(tmp)
        marker, go, result, logs, work = (tmp / n for n in ("marker", "go", "result.json", "logs", "world"))
        sc_path = Path(scenario.source) if getattr(scenario, "source", None) else None
        if sc_path is None or not sc_path.is_file():
            from planner.scenario import scenarios_dir
            sc_path = scenarios_dir() / "lab-deck.toml"
        env = {k: v for k, v in os.environ.items() if k != "LAND_CLOCK"}
        env.update({faults.ENV: "1", "LAND_TEST_RUN": tag})
        err = open(tmp / "child.err", "w")
        proc = subprocess.Popen([sys.executable, "-c", GCS_CHILD, phase, str(sc_path), str(marker), str(go), str(result),
                                 str(logs), str(work)], env=env, stdout=subprocess.DEVNULL, stderr=err,
                                cwd=Path(__file__).resolve().parent.parent)
        t_ns = None
        try:
            end = time.monotonic() + 300.0
            while time.monotonic() < end and proc.poll() is None and not marker.exists():
                time.sleep(0.01)
            if marker.exists():
                t_ns = int(marker.read_text())
                if fault.startswith("stop"):
                    go.write_text("go")      # stopped while it runs, at whatever instant the host stops it
                _signal(proc.pid, fault)
                t_kill = time.monotonic()
                go.write_text("go")
            if fault == "kill" and t_ns is not None:
                proc.wait(10.0)
                left, gone_s = wait_gone(tag, t_kill)
                if phase == "preflight" and _one_run_dir(logs) is None:
                    records = ()        # killed as the world came up: before fly() opened the run's records
                else:
                    records = _records(_one_run_dir(logs), fault_t_ns=t_ns, closed=False, failsafe=None,
                                       failsafe_t_ns=None, outcome=None)
                if left or gone_s >= LEFT_WITHIN_S:
                    return Observed(f"{len(left)} processes left after {gone_s:.2f} s", None, str(left)[:120], True,
                                    records)
                return Observed("killed", None, f"nothing left after {gone_s:.2f} s (host)", True, records)
            proc.wait(max(1.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            return Observed("timeout", None, "the ground station did not end in 300 s", t_ns is not None, None)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10.0)
            for pid, _ in tagged(tag):       # never leave them to the next cell, whatever failed
                os.kill(pid, signal.SIGKILL)
            err.close()
        if not result.exists():
            return Observed(f"exit {proc.returncode}", None, (tmp / "child.err").read_text()[-120:], t_ns is not None,
                            None)
        out = json.loads(result.read_text())
        if "refused" in out:
            return Observed("refused", None, out["refused"][:120], t_ns is not None,
                            _records(_one_run_dir(logs), fault_t_ns=None, closed=True, failsafe=None,
                                     failsafe_t_ns=None, outcome=None, refused=True))
        records = _records(Path(out["run_dir"]), fault_t_ns=t_ns, closed=True,
                           failsafe=out["failsafe"][0] if out["failsafe"] else None,
                           failsafe_t_ns=out["failsafe_t_ns"], outcome=out["outcome"])
        return _observed(out["outcome"], out["failsafe"], out["failsafe_t_ns"], t_ns, records)


def agrees(e: Expect, o: Observed) -> bool:
    if not o.injected or not e.allows(o.outcome) or o.records is None or o.records:
        return False
    return e.within_s is None or (o.after_s is not None and 0.0 <= o.after_s <= e.within_s)


def table(rows: list[tuple[tuple[str, str, str], Expect, Observed]]) -> str:
    out = ["| process | fault | phase | expected | observed | records | agrees |", "|---|---|---|---|---|---|---|"]
    for (p, f, ph), e, o in rows:
        exp = e.outcome.replace("|", " or ") + (f" within {e.within_s:.3f} s" if e.within_s is not None else "")
        obs = o.outcome + (f" after {o.after_s:.3f} s" if o.after_s is not None else "")
        if not o.injected:
            obs += " (the fault was never injected)"
        rec = "not read" if o.records is None else ("read back" if not o.records else "; ".join(o.records)[:100])
        rec = rec.replace("|", "/")
        out.append(f"| {p} | {f} | {ph} | {exp} | {obs} | {rec} | {'yes' if agrees(e, o) else '**no**'} |")
    return "\n".join(out)


def notes() -> str:
    """The disagreements seen and what was done about them, one line each."""
    return "Disagreements and what was done:\n\n" + "\n".join(
        f"- {p} {f} {ph}: {text}" for (p, f, ph), text in NOTES.items()) + "\n"


def _merge(old_section: str, new_rows: list[str]) -> list[str]:
    """The table rows of ``old_section`` with those of the same cell replaced by ``new_rows``, in
    the matrix's order."""
    def key(row: str) -> tuple:
        c = [x.strip() for x in row.strip("|").split("|")]
        return tuple(c[:3])
    def widened(row: str) -> str:
        # a row of a run before the records were read back: say so in their column
        c = row.strip().strip("|").split("|")
        return row if len(c) >= 7 else "|" + "|".join(c[:5] + [" not read (an earlier run) "] + c[5:]) + "|"
    rows = {key(r): widened(r) for r in old_section.splitlines() if r.startswith("| ") and not r.startswith("| process")}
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
        write_results_section(begin, end, f"{begin}\n## The fault matrix: lab-deck dry runs with a process killed, "
                                          f"stopped, cut off or corrupted (bench.fault_matrix)\n\n"
                                          f"`python -m bench.fault_matrix`, last run "
                                          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} ({summary} in that run); "
                                          f"{n_all} of {len(merged)} cells in the table as expected. \"records\": "
                                          f"run.mcap, mavlink.tlog, can.log and summary.json read back to the fault "
                                          f"with their own readers and `land review` naming the outcome and the "
                                          f"failsafe at its instant (bench.readback); \"not read\": a row of a run "
                                          f"before they were.\n\n"
                                          f"{head}\n" + "\n".join(merged) + "\n\n" + notes() + f"\n{end}")
    return 0 if n_ok == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
