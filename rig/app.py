"""What the `rig` commands do, as plain functions (the CLI parses, calls one, renders).

``dry_run`` runs the software rig (sim/rig_emulator.py) on a python-can ``virtual`` bus inside
this process, in its own thread; everything else (driver, limits, watchdog, logs) is the same
code path as with hardware.

``rig move`` writes a run folder ``<log_dir>/<YYYYmmdd>-<HHMMSS>-rig-<name>/`` through
flightlog's Recorder: ``/rig/commanded`` and ``/rig/measured`` (heave_m, roll_rad, pitch_rad),
``/rig/drive`` (node_id, state, position in counts, fault) at start, end and on a stop,
``/events``, the raw CAN traffic in ``can.log`` (candump format, every frame sent and received)
and ``summary.json``. Measured poses are logged with the time their SYNC was sent.
"""

from __future__ import annotations

from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import canopen
import numpy as np
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from rig.bus import CanBus
from rig.cia402 import decode_state, timebase_sdo_timeout
from rig.config import BusSettings, RigConfig, default_eds_path
from rig.drive import DriveStatus
from rig.kinematics import DeckPose
from rig.limits import check_pose, check_profile
from rig.profile import Profile, scenario_profile
from rig.rig import Rig, RigSnapshot, RigStopped
from rig.stream import lateness_stats, loop_stats, stream_profile, tracking_errors
import timebase

RIG_TOPICS = ("/rig/commanded", "/rig/measured", "/rig/drive")


@dataclass(frozen=True)
class MoveReport:
    """Outcome of `rig move` (pose or scenario)."""

    completed: bool
    stop_reason: str | None
    run_dir: Path | None
    target: DeckPose | None = None
    measured: DeckPose | None = None
    joint_error: tuple[float, float, float] | None = None
    loop: dict | None = None
    tracking: dict | None = None
    drives: tuple[DriveStatus, ...] = ()


@contextmanager
def open_rig(cfg: RigConfig, bus: BusSettings, dry_run: bool, *, clock_ns=timebase.monotonic_ns,
             taps: tuple = ()) -> Iterator[Rig]:
    """A connected :class:`Rig` (configured drives, SYNC, watchdog); with dry_run, on the
    software rig. Any exception inside quick-stops the rig (Rig.__exit__)."""
    with ExitStack() as stack:
        sw = None
        if dry_run:
            sw, bus = stack.enter_context(_software_rig(cfg, bus))
        cb = CanBus(bus)
        for t in taps:
            cb.add_tap(t)
        cb.open()
        with Rig(cfg, cb, clock_ns=clock_ns) as rig:
            rig.software_rig = sw
            yield rig


@contextmanager
def dry_run_clock(dry_run: bool):
    """A dry run's rig command on a lockstep clock (timebase.lockstep.session, real-time pace)
    unless one is installed already; nothing for hardware."""
    if not dry_run or timebase.clock().lockstep:
        yield
        return
    from timebase.lockstep import session
    with session(rate=1.0):
        yield


@contextmanager
def _software_rig(cfg: RigConfig, bus: BusSettings):
    """The emulated rig in this process, on CAN over UDP on 127.0.0.1 (a socket the lockstep clock
    can watch, where python-can's virtual bus is a queue): yields (SoftwareRig, client settings)."""
    from rig.udp_can import UdpCanBus
    from sim.rig_emulator import SoftwareRig
    with ExitStack() as stack:
        stack.enter_context(dry_run_clock(True))
        server = UdpCanBus("listen:127.0.0.1:0")
        sw = SoftwareRig(cfg, bus=server).start()
        stack.callback(sw.close)
        yield sw, BusSettings("udp", f"127.0.0.1:{server.local_address[1]}", bus.bitrate)


@contextmanager
def _open_plain_bus(cfg: RigConfig, bus: BusSettings, dry_run: bool):
    with ExitStack() as stack:
        if dry_run:
            _, bus = stack.enter_context(_software_rig(cfg, bus))
        cb = CanBus(bus)
        stack.callback(cb.close)
        cb.open()
        yield cb


def _probe(cfg: RigConfig, cb: CanBus, *, quick_stop: bool = False) -> list[DriveStatus]:
    """Each drive's state over SDO without reconfiguring it (optionally quick-stopping it first);
    listens one heartbeat period for heartbeats."""
    nodes = []
    for ax in cfg.axes:
        node = canopen.RemoteNode(ax.node_id, ax.eds or str(default_eds_path()))
        timebase_sdo_timeout(node)
        cb.network.add_node(node)
        nodes.append(node)
    t_start = timebase.monotonic_ns()
    out = []
    for ax, node in zip(cfg.axes, nodes):
        try:
            if quick_stop:
                node.sdo[0x6040].raw = 0x0002
            sw = node.sdo[0x6041].raw
            pos = node.sdo[0x6064].raw
            err = node.sdo[0x603F].raw
            try:
                homed = bool(node.sdo[0x2000].raw)
            except SdoAbortedError:
                homed = False
            out.append([ax.name, ax.node_id, decode_state(sw), pos, homed, f"error code 0x{err:04X}" if err else ""])
        except (SdoCommunicationError, SdoAbortedError) as exc:
            out.append([ax.name, ax.node_id, "NO ANSWER", None, False, f"SDO: {exc}"])
    timebase.sleep(max(0.0, cfg.timing.heartbeat_period_s * 1.2 - (timebase.monotonic_ns() - t_start) * 1e-9))
    now = timebase.monotonic_ns()
    res = []
    for row, node in zip(out, nodes):
        age = None if node.nmt.timestamp is None else max(0.0, timebase.time() - node.nmt.timestamp)
        nmt = node.nmt.state if node.nmt.timestamp is not None else "-"
        name, nid, state, pos, homed, fault = row
        res.append(DriveStatus(name, nid, state, nmt, pos, homed, fault, age, now))
    return res


def rig_status(cfg: RigConfig, bus: BusSettings, dry_run: bool = False) -> list[DriveStatus]:
    """Each drive's state, position (counts), homed flag and fault, read over SDO."""
    with _open_plain_bus(cfg, bus, dry_run) as cb:
        return _probe(cfg, cb)


def rig_stop(cfg: RigConfig, bus: BusSettings, dry_run: bool = False) -> list[DriveStatus]:
    """Quick-stop every drive (controlword over SDO, works in any NMT state), then read them back."""
    with _open_plain_bus(cfg, bus, dry_run) as cb:
        return _probe(cfg, cb, quick_stop=True)


def rig_home(cfg: RigConfig, bus: BusSettings, dry_run: bool = False) -> list[DriveStatus]:
    with open_rig(cfg, bus, dry_run) as rig:
        rig.home()
        return rig.status()


def _rig_files(cfg: RigConfig, scenario=None) -> dict[str, str]:
    files = {}
    if cfg.source != "<memory>" and Path(cfg.source).is_file():
        files["rig.toml"] = Path(cfg.source).read_text()
    if scenario is not None and scenario.source != "<memory>" and Path(scenario.source).is_file():
        files["scenario.toml"] = Path(scenario.source).read_text()
    return files


def _pose_dict(p) -> dict:
    return {"heave_m": float(p[0]), "roll_rad": float(p[1]), "pitch_rad": float(p[2])}


def log_drives(rec, statuses, t_ns=None):
    for s in statuses:
        rec.log("/rig/drive", {"node_id": s.node_id, "name": s.name, "state": s.state,
                               "position": s.position_counts, "fault": s.fault or False}, t_ns)


def move_pose(cfg: RigConfig, bus: BusSettings, pose: DeckPose, *, dry_run: bool = False, home: bool = False,
              log_dir: Path | str = "logs", on_rig: Callable[[Rig], None] | None = None) -> MoveReport:
    """Home (optionally) and move to one pose with each drive's profile-position mode; logged."""
    check_pose(cfg, pose)                       # refuse before a bus is even opened
    from flightlog.recorder import Recorder
    with dry_run_clock(dry_run), Recorder.create(log_dir, f"rig-{cfg.name}-move", files=_rig_files(cfg)) as rec:
        tap = rec.can_listener()
        with open_rig(cfg, bus, dry_run, taps=(tap.on_message_received,)) as rig:
            rig.on_stop.append(lambda reason: rec.event("failsafe", f"rig quick stop: {reason}", action="quick_stop"))
            if on_rig is not None:
                on_rig(rig)
            log_drives(rec, rig.status())
            if home:
                rig.home()
            rec.event("start", f"rig move to heave {pose.heave_m:g} m, roll {pose.roll_rad:g} rad, pitch {pose.pitch_rad:g} rad")

            def progress():
                rec.log("/rig/commanded", _pose_dict(pose.as_array()))
                m = rig.measured_pose()
                if m is not None:
                    rec.log("/rig/measured", _pose_dict(m.as_array()))
            try:
                res = rig.move_to(pose, on_progress=progress)
            except RigStopped as exc:
                log_drives(rec, rig.status())
                rec.event("outcome", f"aborted: {exc}")
                report = MoveReport(False, str(exc), rec.run_dir, pose, rig.measured_pose(), None, None, None,
                                    tuple(rig.status()))
                rec.close({"command": "rig move", "completed": False, "stop_reason": str(exc)})
                return report
            progress()
            statuses = rig.status()
            log_drives(rec, statuses)
            rec.event("outcome", "done")
        summary = {"command": "rig move", "completed": True, "target": _pose_dict(pose.as_array()),
                   "measured": _pose_dict(res.measured.as_array()), "joint_error": list(res.joint_error),
                   "duration_s": res.duration_s}
        rec.close(summary)
    return MoveReport(True, None, rec.run_dir, pose, res.measured, res.joint_error, None, None, tuple(statuses))


def plan_scenario(cfg: RigConfig, scenario, duration_s: float, fade_s: float = 1.0) -> Profile:
    """The checked profile of a scenario's deck motion (RigLimitError before anything is opened)."""
    prof = scenario_profile(cfg, scenario.platform, duration_s, fade_s=fade_s, name=scenario.name)
    check_profile(cfg, prof.t_s, prof.poses)
    return prof


def play_scenario(cfg: RigConfig, bus: BusSettings, scenario, duration_s: float, *, fade_s: float = 1.0,
                  dry_run: bool = False, home: bool = False, log_dir: Path | str = "logs",
                  on_rig: Callable[[Rig], None] | None = None, clock_ns=timebase.monotonic_ns) -> MoveReport:
    """Play a scenario's platform motion as a streamed profile (CSP, SYNC at the control period)."""
    prof = plan_scenario(cfg, scenario, duration_s, fade_s)
    from flightlog.recorder import Recorder
    with dry_run_clock(dry_run), Recorder.create(log_dir, f"rig-{cfg.name}-{scenario.name}", files=_rig_files(cfg, scenario),
                         clock_ns=clock_ns) as rec:
        tap = rec.can_listener()
        with open_rig(cfg, bus, dry_run, clock_ns=clock_ns, taps=(tap.on_message_received,)) as rig:
            rig.on_stop.append(lambda reason: rec.event("failsafe", f"rig quick stop: {reason}", action="quick_stop"))
            if on_rig is not None:
                on_rig(rig)
            log_drives(rec, rig.status())
            if home:
                rig.home()
            rig.move_to(DeckPose.from_array(prof.poses[0]))
            rec.event("start", f"rig plays {scenario.name} for {duration_s:g} s (fade {fade_s:g} s)")
            try:
                with timebase.participant("rig-stream"):
                    result = stream_profile(rig, prof, clock_ns=clock_ns)
            except BaseException as exc:   # Ctrl-C included: the rig is stopped; log what was played
                partial = getattr(exc, "stream_result", None)
                if partial is not None:
                    log_stream(rec, cfg, partial)
                log_drives(rec, rig.status())
                rec.event("outcome", f"aborted: {rig.fault}")
                raise
            statuses = rig.status()
            log_drives(rec, statuses)
        loop, tr = log_stream(rec, cfg, result)
        rec.event("outcome", "done" if result.completed else f"aborted: {result.stop_reason}")
        rec.close({"command": "rig move --scenario", "scenario": scenario.name, "duration_s": duration_s,
                   "fade_s": fade_s, "completed": result.completed, "stop_reason": result.stop_reason,
                   "loop": loop, "tracking": tr})
    return MoveReport(result.completed, result.stop_reason, rec.run_dir, None, None, None, loop, tr, tuple(statuses))


def log_stream(rec, cfg: RigConfig, result) -> tuple[dict, dict | None]:
    """The pose topics from the recorded arrays (each at its SYNC's send time), loop and tracking figures."""
    track = tracking_errors(cfg, result)
    meas = track.get("measured")
    for k in range(len(result.t_sent_ns)):
        rec.log("/rig/commanded", _pose_dict(result.commanded[k]), int(result.t_sent_ns[k]))
        if meas is not None and np.all(np.isfinite(meas[k])):
            rec.log("/rig/measured", _pose_dict(meas[k]), int(result.t_sent_ns[k]))
    loop = {**loop_stats(result.t_sent_ns, result.period_s), **lateness_stats(result.t_sched_ns, result.t_sent_ns)}
    loop["slipped_periods"] = result.slipped_periods
    loop["lag_at_end_periods"] = float(result.lag_periods)     # 0: caught up with its schedule
    tr = None
    if track.get("samples"):
        tr = {"samples": track["samples"], "missing": track["missing"], "gaps": track["gaps"],
              "max_abs": {"heave_m": float(track["max_abs"][0]), "roll_rad": float(track["max_abs"][1]),
                          "pitch_rad": float(track["max_abs"][2])},
              "rms": {"heave_m": float(track["rms"][0]), "roll_rad": float(track["rms"][1]),
                      "pitch_rad": float(track["rms"][2])},
              "compared_with": "command of the previous control period (CSP pipeline delay)"}
    return loop, tr


def snapshot_rows(cfg: RigConfig, snap: RigSnapshot | None) -> list[tuple[str, str, str]]:
    """(axis, commanded, measured) rows for the live display, in CLI units (m, deg)."""
    from rig.kinematics import UnreachableError, counts_to_joints, forward_kinematics
    if snap is None:
        return []
    meas = None
    if snap.counts and all(c is not None and np.isfinite(c) for c in snap.counts):
        try:
            meas = forward_kinematics(cfg, counts_to_joints(cfg, np.array(snap.counts, float))).as_array()
        except UnreachableError:
            meas = None
    rows = []
    for i, (name, unit) in enumerate((("heave", "m"), ("roll", "deg"), ("pitch", "deg"))):
        f = (lambda v: f"{v:.4f}") if unit == "m" else (lambda v: f"{np.degrees(v):.2f}")
        c = "-" if snap.commanded is None else f(snap.commanded[i])
        m = "-" if meas is None else f(meas[i])
        rows.append((f"{name} ({unit})", c, m))
    return rows
