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
