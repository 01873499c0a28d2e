"""The ground station's command line: Typer apps only (parse, call one function, render with rich).

Every user mistake ends in one line on stderr and exit code 2; a failed solve or run, exit code 1.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

land_app = typer.Typer(help="Time-optimal landing onto moving platforms: plan, fly, review.",
                       no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
rig_app = typer.Typer(help="Drive the landing deck (heave stepper, roll and pitch servos) over CAN.",
                      no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)

out = Console()
err = Console(stderr=True)


def fail(message: str, code: int = 2) -> None:
    """Print one line naming what was wrong and exit (2: the user's input, 1: a failed run)."""
    err.print(f"error: {message}", markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


# ==== planner (issue 2) =======================================================================
# ==== end planner =============================================================================

# ==== vehicle and controller (issue 3) ========================================================
# ==== end vehicle and controller ==============================================================

# ==== rig (issue 4) ===========================================================================
_RIG_FILE_HELP = "Rig file (TOML): geometry, limits, node ids, bus; default rigs/lab-rig.toml."


def _rig_setup(rig_file: Optional[Path], interface: Optional[str], channel: Optional[str],
               bitrate: Optional[int]):
    """The rig file and the bus (command-line options override the file's [bus]); exits 2 on bad input."""
    from rig.config import RigConfigError, bus_settings, default_rig_path, load_rig
    try:
        cfg = load_rig(rig_file if rig_file is not None else default_rig_path())
        b = cfg.bus
        bus = bus_settings(interface if interface is not None else b.interface,
                           channel if channel is not None else b.channel,
                           bitrate if bitrate is not None else b.bitrate)
    except RigConfigError as exc:
        fail(str(exc), 2)
    return cfg, bus


def _rig_run(fn):
    """Run a rig action: user errors exit 2, failed runs and Ctrl-C exit 1 (the rig is quick-stopped)."""
    from rig.bus import RigBusError
    from rig.drive import DriveError
    from rig.limits import RigLimitError
    from rig.rig import RigError
    try:
        return fn()
    except RigLimitError as exc:
        fail(str(exc), 2)
    except (RigError, RigBusError, DriveError) as exc:
        fail(str(exc), 1)
    except KeyboardInterrupt:
        fail("interrupted (Ctrl-C): the rig was quick-stopped", 1)


def _rig_status_table(statuses, title: str):
    from rich.table import Table
    t = Table(title=title)
    for col in ("drive", "node", "state", "NMT", "position (counts)", "homed", "fault", "heartbeat age (s)"):
        t.add_column(col)
    for s in statuses:
        t.add_row(s.name, str(s.node_id), s.state, s.nmt_state,
                  "-" if s.position_counts is None else str(s.position_counts), "yes" if s.homed else "no",
                  s.fault or "-", "-" if s.heartbeat_age_s is None else f"{s.heartbeat_age_s:.3f}")
    return t


_OPT_RIG = typer.Option(None, "--rig", help=_RIG_FILE_HELP)
_OPT_IFACE = typer.Option(None, "--interface", help="CAN interface: socketcan, pcan, slcan or virtual (default: the rig file's).")
_OPT_CHANNEL = typer.Option(None, "--channel", help="CAN channel, e.g. can0, PCAN_USBBUS1, /dev/ttyACM0 (default: the rig file's).")
_OPT_BITRATE = typer.Option(None, "--bitrate", help="CAN bit rate in bit/s (default: the rig file's).")
_OPT_DRY = typer.Option(False, "--dry-run", help="Drive the emulated rig on a virtual CAN bus inside this process.")


@rig_app.command("status")
def rig_status_cmd(rig_file: Optional[Path] = _OPT_RIG, interface: Optional[str] = _OPT_IFACE,
                   channel: Optional[str] = _OPT_CHANNEL, bitrate: Optional[int] = _OPT_BITRATE,
                   dry_run: bool = _OPT_DRY):
    """A table of each drive's state, position, homed flag and faults (read over SDO, nothing moves)."""
    cfg, bus = _rig_setup(rig_file, interface, channel, bitrate)
    from rig.app import rig_status
    statuses = _rig_run(lambda: rig_status(cfg, bus, dry_run))
    out.print(_rig_status_table(statuses, f"{cfg.name}{' (dry run)' if dry_run else ''}"))


@rig_app.command("stop")
def rig_stop_cmd(rig_file: Optional[Path] = _OPT_RIG, interface: Optional[str] = _OPT_IFACE,
                 channel: Optional[str] = _OPT_CHANNEL, bitrate: Optional[int] = _OPT_BITRATE,
                 dry_run: bool = _OPT_DRY):
    """Quick-stop every drive (controlword over SDO), then show their states."""
    cfg, bus = _rig_setup(rig_file, interface, channel, bitrate)
    from rig.app import rig_stop
    statuses = _rig_run(lambda: rig_stop(cfg, bus, dry_run))
    out.print(_rig_status_table(statuses, f"{cfg.name}: quick stop sent"))


@rig_app.command("home")
def rig_home_cmd(rig_file: Optional[Path] = _OPT_RIG, interface: Optional[str] = _OPT_IFACE,
                 channel: Optional[str] = _OPT_CHANNEL, bitrate: Optional[int] = _OPT_BITRATE,
                 dry_run: bool = _OPT_DRY):
    """Home every drive with its configured method (heave first, then the servos)."""
    cfg, bus = _rig_setup(rig_file, interface, channel, bitrate)
    from rig.app import rig_home
    statuses = _rig_run(lambda: rig_home(cfg, bus, dry_run))
    out.print(_rig_status_table(statuses, f"{cfg.name}: homed"))


def _rig_live(cfg, holder):
    from rich.table import Table
    from rig.app import snapshot_rows

    def render():
        rig = holder.get("rig")
        snap = None if rig is None else rig.snapshot
        t = Table(title=f"{cfg.name}: live" + (f" (period {snap.k}/{snap.n})" if snap is not None and snap.n else ""))
        for col in ("axis", "commanded", "measured"):
            t.add_column(col)
        for row in snapshot_rows(cfg, snap):
            t.add_row(*row)
        if rig is not None and rig.fault:
            t.caption = f"STOPPED: {rig.fault}"
        return t
    return render


@rig_app.command("move")
def rig_move_cmd(heave: Optional[float] = typer.Option(None, "--heave", help="Heave target in m (default: the rig's neutral)."),
                 roll: Optional[float] = typer.Option(None, "--roll", help="Roll target in DEGREES (default 0)."),
                 pitch: Optional[float] = typer.Option(None, "--pitch", help="Pitch target in DEGREES (default 0)."),
                 scenario: Optional[Path] = typer.Option(None, "--scenario", help="Play this scenario's platform motion as a streamed profile."),
                 duration: float = typer.Option(20.0, "--duration", help="With --scenario: seconds of motion to play."),
                 fade: float = typer.Option(1.0, "--fade", help="With --scenario: seconds of fade in and out from the neutral pose."),
                 home: bool = typer.Option(False, "--home", help="Home the rig first (needed in --dry-run: the emulated rig starts un-homed)."),
                 log_dir: Path = typer.Option(Path("logs"), "--log-dir", help="Folder for the run folder (commanded vs measured pose, CAN log)."),
                 rig_file: Optional[Path] = _OPT_RIG, interface: Optional[str] = _OPT_IFACE,
                 channel: Optional[str] = _OPT_CHANNEL, bitrate: Optional[int] = _OPT_BITRATE,
                 dry_run: bool = _OPT_DRY):
    """Move the deck to a pose (--heave M --roll DEG --pitch DEG) or play a scenario (--scenario FILE)."""
    import math
    cfg, bus = _rig_setup(rig_file, interface, channel, bitrate)
    from rich.live import Live
    from rig.app import move_pose, plan_scenario, play_scenario
    from rig.kinematics import DeckPose
    from rig.limits import RigLimitError
    holder = {}
    if scenario is not None:
        if any(v is not None for v in (heave, roll, pitch)):
            fail("--scenario: found together with --heave/--roll/--pitch, expected either a pose or a scenario", 2)
        if not (math.isfinite(duration) and 0.1 <= duration <= 3600.0):
            fail(f"--duration: found {duration:g}, expected seconds from 0.1 to 3600", 2)
        if not (math.isfinite(fade) and 0.0 <= fade <= duration / 2):
            fail(f"--fade: found {fade:g}, expected seconds from 0 to half the duration ({duration / 2:g})", 2)
        from planner.scenario import ScenarioError, load_scenario
        try:
            sc = load_scenario(scenario)
            plan_scenario(cfg, sc, duration, fade)
        except (ScenarioError, RigLimitError) as exc:
            fail(str(exc), 2)
        with Live(get_renderable=_rig_live(cfg, holder), refresh_per_second=4, console=out):
            rep = _rig_run(lambda: play_scenario(cfg, bus, sc, duration, fade_s=fade, dry_run=dry_run, home=home,
                                                 log_dir=log_dir, on_rig=lambda r: holder.update(rig=r)))
    else:
        vals = {"--heave": heave, "--roll": roll, "--pitch": pitch}
        for k, v in vals.items():
            if v is not None and not math.isfinite(v):
                fail(f"{k}: found {v}, expected a finite number", 2)
        pose = DeckPose(cfg.neutral_heave_m if heave is None else heave,
                        math.radians(roll or 0.0), math.radians(pitch or 0.0))
        from rig.limits import check_pose
        try:
            check_pose(cfg, pose)
        except RigLimitError as exc:
            fail(str(exc), 2)
        with Live(get_renderable=_rig_live(cfg, holder), refresh_per_second=4, console=out):
            rep = _rig_run(lambda: move_pose(cfg, bus, pose, dry_run=dry_run, home=home, log_dir=log_dir,
                                             on_rig=lambda r: holder.update(rig=r)))
    if rep.loop:
        lp = rep.loop
        out.print(f"loop: {lp.get('periods', 0)} periods at {lp.get('rate_hz', float('nan')):.2f} Hz, "
                  f"period p99 {lp.get('period_p99_ms', float('nan')):.2f} ms, max {lp.get('period_max_ms', float('nan')):.2f} ms")
    if rep.tracking:
        mx = rep.tracking["max_abs"]
        out.print(f"tracking (vs the previous period's command): max heave {mx['heave_m'] * 1e3:.2f} mm, "
                  f"roll {math.degrees(mx['roll_rad']):.3f} deg, pitch {math.degrees(mx['pitch_rad']):.3f} deg")
    if rep.measured is not None and rep.target is not None:
        m = rep.measured
        out.print(f"reached heave {m.heave_m:.4f} m, roll {math.degrees(m.roll_rad):.3f} deg, "
                  f"pitch {math.degrees(m.pitch_rad):.3f} deg")
    out.print(f"log: {rep.run_dir}")
    if not rep.completed:
        fail(f"rig stopped: {rep.stop_reason}", 1)
# ==== end rig =================================================================================

# ==== mocap (issue 5) =========================================================================
# ==== end mocap ===============================================================================

# ==== review (issue 6) ========================================================================

def _review_value(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return ", ".join(_review_value(x) for x in v) or "-"
    return str(v)


_REVIEW_ROWS = (
    ("outcome", "outcome", ""), ("run kind", "run_kind", ""), ("mode", "mode", ""),
    ("touchdown position error", "touchdown_position_error_m", "m"),
    ("touchdown relative velocity", "touchdown_relative_velocity_mps", "m/s"),
    ("touchdown attitude error", "touchdown_attitude_error_deg", "deg"),
    ("touchdown numbers from", "touchdown_source", ""),
    ("time to land", "time_to_land_s", "s"), ("planned t_f", "planned_t_f_s", "s"),
    ("tracking error RMS", "tracking_rms_m", "m"), ("tracking error peak", "tracking_peak_m", "m"),
    ("setpoints", "setpoints", ""), ("setpoint rate", "setpoint_rate_hz", "Hz"),
    ("setpoint period p50", "setpoint_period_p50_ms", "ms"), ("setpoint period p99", "setpoint_period_p99_ms", "ms"),
    ("setpoint period max", "setpoint_period_max_ms", "ms"), ("deadline misses", "deadline_misses", ""),
    ("initial solve time", "initial_solve_time_s", "s"), ("replans", "replans", ""),
    ("replan solve times", "replan_solve_times_s", "s"), ("mocap dropouts", "mocap_dropouts", ""),
    ("longest mocap dropout", "mocap_dropout_longest_s", "s"), ("failsafe events", "failsafe_events", ""),
    ("rig heave error RMS", "rig_heave_rms_error_m", "m"), ("rig roll error RMS", "rig_roll_rms_error_deg", "deg"),
    ("rig pitch error RMS", "rig_pitch_rms_error_deg", "deg"), ("rig drive faults", "rig_drive_faults", ""),
    ("MAVLink packets (.tlog)", "mavlink_packets", ""), ("CAN frames", "can_frames", ""),
    ("recorder dropped", "recorder_dropped", ""), ("log truncated", "truncated", ""),
    ("duration", "duration_s", "s"),
)


@land_app.command("review")
def review_cmd(
    logdir: Path = typer.Argument(..., help="A run folder logs/<date>-<time>-<name>/ written by the recorder."),
    json_out: bool = typer.Option(False, "--json", help="Print the metrics as one JSON object."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Write PNG plots and report.html into this folder."),
) -> None:
    """Review a run: outcome, touchdown errors, tracking, setpoint timing, replans, mocap, failsafes."""
    import json

    from flightlog.review import RunFolderError, review_run

    try:
        rv = review_run(logdir, plot_dir=plot)
    except RunFolderError as exc:
        fail(str(exc), 2)
    except OSError as exc:
        fail(f"{logdir}: cannot read ({exc.strerror or exc})", 2)
    for w in rv.warnings:
        err.print(f"warning: {w}", markup=False, highlight=False, soft_wrap=True)
    m = rv.metrics
    if json_out:
        print(json.dumps(m, indent=2))
        return
    from rich.table import Table

    table = Table(title=f"review: {m['run_name']}", show_header=False)
    table.add_column("metric", style="bold")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for label, key, unit in _REVIEW_ROWS:
        if m.get(key) is None and key not in ("outcome",):
            continue
        table.add_row(label, _review_value(m[key]), unit)
    out.print(table)
    for f in m.get("failsafes") or []:
        out.print(f"failsafe at t = {f['t_s']:.3f} s: {f['text']}", markup=False, highlight=False)
    if rv.report is not None:
        out.print(f"plots and report: {rv.report.parent} ({len(rv.plots)} PNG, {rv.report.name})",
                  markup=False, highlight=False)

# ==== end review ==============================================================================

# ==== fly (issue 7) ===========================================================================
# ==== end fly =================================================================================


def main() -> None:  # pragma: no cover - entry for `python cli.py`
    land_app()


if __name__ == "__main__":  # pragma: no cover
    main()
