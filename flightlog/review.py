"""`land review`: read a run folder, compute the metrics, optionally write the plots and the HTML report.

The edge between files and the pure parts (:mod:`flightlog.series`, :mod:`flightlog.metrics`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from flightlog import topics as T
from flightlog.metrics import ReviewParams, planner_cpu_over_model, review_metrics
from flightlog.reader import RunFolderError, RunLog, read_candump, read_run, read_tlog_records
from flightlog.series import FlightData, autopilot_from_tlog, extract


class PlotDirError(ValueError):
    """The --plot folder cannot be used; ``str()`` is the one-line message for the user."""


@dataclass
class Review:
    run: RunLog
    data: FlightData
    metrics: dict                       # the --json object
    warnings: list[str] = field(default_factory=list)
    plots: list[Path] = field(default_factory=list)
    report: Path | None = None


def _scenario_bounds(run_dir: Path, warnings: list[str]) -> dict | None:
    p = run_dir / "scenario.toml"
    if not p.is_file():
        return None
    from planner.scenario import ScenarioError, load_scenario
    try:
        return T.vehicle_bounds(load_scenario(p).vehicle)
    except ScenarioError as exc:
        warnings.append(f"scenario.toml not used for bounds: {exc}")
        return None


def _tlog_records(run_dir: Path, warnings: list[str]) -> list | None:
    p = run_dir / T.TLOG_FILE
    if not p.is_file():
        return None
    try:
        return read_tlog_records(p)
    except OSError as exc:
        warnings.append(f"{T.TLOG_FILE}: unreadable ({exc})")
        return None


def _mavlink_counts(recs: list | None) -> tuple[int | None, dict[str, int] | None]:
    if recs is None:
        return None, None
    by_sys: dict[str, int] = {}
    for _, pkt in recs:
        sysid = pkt[3] if pkt[0] == 0xFE else pkt[5]
        by_sys[str(sysid)] = by_sys.get(str(sysid), 0) + 1
    return len(recs), dict(sorted(by_sys.items(), key=lambda kv: int(kv[0])))


def _can_count(run_dir: Path, warnings: list[str]) -> int | None:
    p = run_dir / T.CAN_FILE
    if not p.is_file():
        return None
    try:
        return len(read_candump(p))
    except (OSError, ValueError) as exc:
        warnings.append(f"{T.CAN_FILE}: unreadable ({exc})")
        return None


# The review in words: (section, ((label, metric key, unit), ...)); the CLI's table and the HTML
# report both read it, so a metric has one name and one unit wherever a person reads it.
REVIEW_SECTIONS: tuple[tuple[str, tuple[tuple[str, str, str], ...]], ...] = (
    ("Outcome", (("outcome", "outcome", ""), ("run kind", "run_kind", ""), ("mode", "mode", ""),
                 ("failsafe events", "failsafe_events", ""))),
    ("Touchdown", (("touchdown position error", "touchdown_position_error_m", "m"),
                   ("touchdown relative velocity", "touchdown_relative_velocity_mps", "m/s"),
                   ("touchdown attitude error", "touchdown_attitude_error_deg", "deg"),
                   ("touchdown numbers from", "touchdown_source", ""),
                   ("time to land", "time_to_land_s", "s"), ("planned t_f", "planned_t_f_s", "s"))),
    ("Tracking", (("tracking error RMS", "tracking_rms_m", "m"), ("tracking error peak", "tracking_peak_m", "m"))),
    ("Setpoint loop", (("setpoints", "setpoints", ""), ("setpoint rate", "setpoint_rate_hz", "Hz"),
                       ("setpoint period p50", "setpoint_period_p50_ms", "ms"),
                       ("setpoint period p99", "setpoint_period_p99_ms", "ms"),
                       ("setpoint period max", "setpoint_period_max_ms", "ms"),
                       ("deadline misses (late > half a period, or no setpoint)", "deadline_misses", ""),
                       ("setpoint lateness p99", "setpoint_late_p99_ms", "ms"),
                       ("setpoint lateness max", "setpoint_late_max_ms", "ms"))),
    ("Planner", (("initial solve time", "initial_solve_time_s", "s"), ("replans", "replans", ""),
                 ("replan solve times", "replan_solve_times_s", "s"),
                 ("solve CPU / latency model (lockstep)", "planner_cpu_over_model", ""))),
    ("Mocap", (("mocap dropouts", "mocap_dropouts", ""), ("longest mocap dropout", "mocap_dropout_longest_s", "s"))),
    ("Rig", (("rig heave error RMS", "rig_heave_rms_error_m", "m"), ("rig roll error RMS", "rig_roll_rms_error_deg", "deg"),
             ("rig pitch error RMS", "rig_pitch_rms_error_deg", "deg"), ("rig lag (best fit)", "rig_lag_s", "s"),
             ("rig heave error RMS after lag", "rig_heave_rms_error_lagged_m", "m"),
             ("rig roll error RMS after lag", "rig_roll_rms_error_lagged_deg", "deg"),
             ("rig pitch error RMS after lag", "rig_pitch_rms_error_lagged_deg", "deg"),
             ("rig drive faults", "rig_drive_faults", ""))),
    ("Records", (("MAVLink packets (.tlog)", "mavlink_packets", ""), ("CAN frames", "can_frames", ""),
                 ("recorder dropped", "recorder_dropped", ""), ("log truncated", "truncated", ""),
                 ("duration", "duration_s", "s"))),
    ("Clock", (("clock (host or lockstep)", "clock", ""), ("clock rate asked (x real time)", "clock_rate", ""),
               ("clock speed (simulated s per wall s)", "clock_speed", ""))),
)
REVIEW_ROWS = tuple(row for _, rows in REVIEW_SECTIONS for row in rows)


def review_value(v) -> str:
    """A metric's value in words: "-" for none, yes/no, 4 significant digits, lists joined."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return ", ".join(review_value(x) for x in v) or "-"
    return str(v)


def _jsonable(o):
    """Plain JSON types only: numpy scalars to Python, NaN and inf to None (JSON has neither)."""
    import math

    import numpy as np
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (int, np.integer)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(float(o)) else None
    return o


def review_run(run_dir: str | Path, *, plot_dir: str | Path | None = None,
               params: ReviewParams = ReviewParams()) -> Review:
    """Review one run folder. Raises :class:`RunFolderError` (one line) for a folder that is not a
    run or holds no messages; a truncated run is reviewed, with a warning."""
    if plot_dir is not None and Path(plot_dir).exists() and not Path(plot_dir).is_dir():
        raise PlotDirError(f"--plot {plot_dir}: is a file, expected a folder to write the plots into")
    run = read_run(run_dir)
    warnings = list(run.warnings)
    recs = _tlog_records(run.run_dir, warnings)
    n_tlog, by_sys = _mavlink_counts(recs)
    n_can = _can_count(run.run_dir, warnings)
    if run.message_count == 0 and not n_tlog and not n_can:
        size = run.mcap.bytes_total
        raise RunFolderError(f"{run.run_dir}: no messages recorded ({T.MCAP_FILE}: {size} bytes"
                             f"{', truncated' if run.truncated else ''}), expected a run with data")
    data = extract(run.mcap.messages, _scenario_bounds(run.run_dir, warnings))
    summ = run.summary or {}
    if recs and isinstance(summ.get("mono0_ns"), int) and isinstance(summ.get("wall0_ns"), int):
        data = replace(data, autopilot=autopilot_from_tlog(recs, data.t0_mono_ns, summ["mono0_ns"], summ["wall0_ns"]))
    summary_run = summ.get("run") if isinstance(summ.get("run"), dict) else None
    metrics: dict = {
        "run_dir": str(run.run_dir),
        "run_name": summ.get("name", run.run_dir.name),
        "mode": (summary_run.get("mode") or summary_run.get("command")) if summary_run else None,
        "truncated": run.truncated,
        "recorder_closed": bool(summ.get("closed", False)),
        "recorder_dropped": summ.get("dropped"),
    }
    # which clock the run flew on: the host's, or a dry run's lockstep clock (its master's report)
    clock = {**((summary_run or {}).get("clock") or {}), **(summ.get("clock") or {})}
    metrics["clock"] = clock.get("kind")
    metrics["clock_rate"] = clock.get("rate")
    metrics["clock_speed"] = clock.get("speed")
    metrics.update(review_metrics(data, summary_run=summary_run, truncated=run.truncated, params=params))
    # on the host's clock a solve's own time is the time the flight waited: the ratio says nothing
    metrics["planner_cpu_over_model"] = planner_cpu_over_model(data) if metrics["clock"] == "lockstep" else None
    all_t = [m.t_mono_ns for msgs in run.mcap.messages.values() for m in (msgs[0], msgs[-1])]
    metrics["duration_s"] = (max(all_t) - min(all_t)) / 1e9 if all_t else None
    metrics["messages"] = {k: len(v) for k, v in sorted(run.mcap.messages.items())}
    metrics["mavlink_packets"] = n_tlog
    metrics["mavlink_packets_by_sysid"] = by_sys
    metrics["can_frames"] = n_can
    metrics["warnings"] = warnings
    metrics = _jsonable(metrics)
    rv = Review(run, data, metrics, warnings)
    if plot_dir is not None:
        from flightlog.plots import write_plots, write_report
        out = Path(plot_dir)
        try:
            rv.plots = write_plots(data, metrics, out)
            rv.report = write_report(metrics, rv.plots, out / "report.html", REVIEW_SECTIONS, data)
        except OSError as exc:
            raise PlotDirError(f"--plot {plot_dir}: cannot write ({exc.strerror or exc})") from None
    return rv


__all__ = ["REVIEW_ROWS", "REVIEW_SECTIONS", "review_value", "PlotDirError", "Review", "ReviewParams", "RunFolderError", "review_run"]
