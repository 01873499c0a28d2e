"""How the commands show things: rich tables, the flight's dashboard and the rig's live view.
Pure of the commands' logic: each function takes the values to show and returns a renderable or
a line; cli.py prints them."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:     # rich.table is imported where a table is drawn
    from rich.table import Table


def plan_table(scenario, r) -> "Table":
    from rich.table import Table
    c = r.check
    t = Table(title=f"land plan: {scenario.name} (N = {r.segments})")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    rows = [
        ("status", r.status), ("t_f", f"{r.t_f_s:.4f} s"), ("solve time", f"{r.solve_time_s:.3f} s"),
        ("solver build (once per structure)", f"{r.build_time_s:.3f} s"), ("IPOPT iterations", str(r.iterations)),
        ("polish (regularisers off) moved t_f", f"{r.t_f_s + r.polish_delta_t_f_s:.4f} s -> {r.t_f_s:.4f} s "
         f"({-r.polish_delta_t_f_s * 1e3:+.2f} ms)" if r.polished
         else "not kept" if any(x.startswith("polish") for x in r.stages) else "not run (--polish)"),
        ("stages", "; ".join(r.stages) or "-"),
        ("initial guesses converged", f"{r.starts_converged}/{r.starts}"),
        ("terminal position error", f"{c.terminal_position_error_m:.2e} m"),
        ("terminal velocity error", f"{c.terminal_velocity_error_mps:.2e} m/s"),
        ("terminal attitude error", f"{c.terminal_attitude_error_rad:.2e} rad"),
        ("terminal body-rate error", f"{c.terminal_body_rate_error_radps:.2e} rad/s"),
        ("max violation (re-checked on the samples)", f"{c.max_violation:.2e}"),
        ("min obstacle clearance (dense)", "-" if c.min_obstacle_clearance_m is None else f"{c.min_obstacle_clearance_m:.4f} m"),
        ("open-loop drift under u* at t_f", f"{c.open_loop_position_drift_m:.3f} m, {c.open_loop_attitude_drift_rad:.3f} rad"),
    ]
    for k, v in rows:
        t.add_row(k, v)
    return t


def rig_status_table(statuses, title: str):
    from rich.table import Table
    t = Table(title=title)
    for col in ("drive", "node", "state", "NMT", "position (counts)", "homed", "fault", "heartbeat age (s)"):
        t.add_column(col)
    for s in statuses:
        t.add_row(s.name, str(s.node_id), s.state, s.nmt_state,
                  "-" if s.position_counts is None else str(s.position_counts), "yes" if s.homed else "no",
                  s.fault or "-", "-" if s.heartbeat_age_s is None else f"{s.heartbeat_age_s:.3f}")
    return t


def rig_live(cfg, holder):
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


def mocap_table(snap, now_ns: int, title: str):
    import math

    from rich.table import Table

    from frames import quat_to_euler
    t = Table(title=title)
    for col in ("body (id)", "tracked", "x, y, z m", "roll, pitch, yaw deg", "age ms", "dropouts"):
        t.add_column(col, justify="right")
    for rb_id, st in sorted(snap.bodies.items()):
        pose = st.last_tracked
        if pose is not None:
            xyz = ", ".join(f"{v:.3f}" for v in pose.p_world_m)
            rpy = ", ".join(f"{math.degrees(a):.1f}" for a in quat_to_euler(pose.q_world_body))
        else:
            xyz = rpy = "-"
        age = st.age_s(now_ns)
        t.add_row(f"{st.latest.name or '?'} ({rb_id})", "yes" if st.latest.tracking_valid else "NO", xyz, rpy,
                  "-" if age == math.inf else f"{age * 1e3:.1f}", str(st.health.dropouts))
    c = snap.counters
    t.caption = (f"frames {c.frames}, missed {c.frames_missed}, malformed {c.malformed}, unknown {c.unknown}"
                 + (f", stale bodies: {', '.join(n for n in snap.ids_by_name if snap.is_stale(n, now_ns))}"
                    if any(snap.is_stale(n, now_ns) for n in snap.ids_by_name) else ""))
    return t


def campaign_table(s: dict) -> "Table":
    """One column per base scenario (and "all" with more than one), one row per figure."""
    from rich.table import Table

    from campaign.summary import summary_table
    t = Table(title=f"land campaign: {s['campaign']} ({s['cases']} cases, {s['ran']} run now)")
    groups, rows = summary_table(s)
    t.add_column("")
    for name in groups:
        t.add_column(name, justify="right")
    for label, cells in rows:
        t.add_row(label, *cells)
    t.caption = "aims: 3 cm, 0.15 m/s, 3 deg; errors over the cases that touched the deck"
    return t


def case_table(record: dict) -> "Table":
    """A campaign case's record (land review OUT --case N): its outcome, errors, inputs and timings, in
    the results table's order (campaign.results); the trajectory as its length only."""
    from rich.table import Table

    from campaign.case import TRAJECTORY_KEY
    from campaign.results import result_columns
    t = Table(title=f"campaign case {record['case']}: {record.get('outcome')}", show_header=False)
    t.add_column("key", style="bold")
    t.add_column("value")
    for key in result_columns([record]):
        v = record.get(key)
        t.add_row(key, "-" if v is None else (f"{v:.6g}" if isinstance(v, float) else str(v)))
    tr = record.get(TRAJECTORY_KEY)
    t.caption = (f"trajectory: {len(tr['t_s'])} samples, {tr['t_s'][0]:.2f} to {tr['t_s'][-1]:.2f} s"
                 f"{' (the last: the touchdown)' if tr['touched_down'] else ''}; --plot DIR draws it, --json prints it"
                 if tr else "no trajectory (the case did not fly)")
    return t


def truth_contact_line(c: dict) -> str:
    """The software vehicle's first contact (sim.world's report) in the words of the mocap line."""
    import math
    return (f"on the {c['surface']}, {c['position_error_plane_m'] * 100:.1f} cm from its centre, "
            f"{c['relative_normal_speed_mps']:+.3f} m/s along the normal, "
            f"attitude {math.degrees(c['attitude_error_rad']):.1f} deg (tilt {math.degrees(c['tilt_error_rad']):.1f} deg)")


def dashboard(st):
    from rich.table import Table
    t = Table(title=f"land fly: {st.phase}", show_header=False, expand=False)
    t.add_column("what", style="bold")
    t.add_column("value")
    f = lambda v, fmt: "-" if v is None or (isinstance(v, float) and v != v) else format(v, fmt)  # noqa: E731
    t.add_row("time", f"{st.t_s:.2f} s")
    t.add_row("vehicle", f"{st.mode or '?'}, {'armed' if st.armed else 'disarmed'}, heartbeat {f(st.heartbeat_age_s, '.2f')} s ago")
    t.add_row("position (ENU)", " ".join(f(x, "+.3f") for x in st.p_world_m) + " m")
    t.add_row("velocity (ENU)", " ".join(f(x, "+.2f") for x in st.v_world_mps) + " m/s")
    t.add_row("above deck", f(st.deck_height_m, ".3f") + " m")
    t.add_row("tracking error", f(st.tracking_error_m, ".3f") + " m")
    t.add_row("thrust", f"{st.thrust_01:.2f}")
    t.add_row("mocap age", f"vehicle {f(st.vehicle_pose_age_s * 1e3, '.0f')} ms, deck {f(st.deck_pose_age_s * 1e3, '.0f')} ms")
    t.add_row("deck estimate", st.estimate)
    t.add_row("plans", f"{st.plans} accepted, {st.replans_late} late, {st.replans_failed} failed, "
                       f"last solve {f(st.last_solve_s, '.3f')} s")
    t.add_row("next", st.next_event)
    if st.failsafe:
        t.add_row("FAILSAFE", st.failsafe, style="red")
    return t


def review_table(m: dict) -> "Table":
    """land review's table: flightlog.review.REVIEW_ROWS in words and units, rows without a value
    left out (the outcome always shown)."""
    from rich.table import Table

    from flightlog.review import REVIEW_ROWS, review_value
    table = Table(title=f"review: {m['run_name']}", show_header=False)
    table.add_column("metric", style="bold")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for label, key, unit in REVIEW_ROWS:
        if m.get(key) is None and key != "outcome":
            continue
        table.add_row(label, review_value(m.get(key)), unit)
    return table


def fly_result_lines(report, truth) -> list[str]:
    """What `land fly` prints when the flight ends: the outcome, the touchdown (mocap's and, in a
    dry run, the software vehicle's truth) and the setpoint loop's periods."""
    lines = [f"outcome: {report.outcome}"]
    if report.touchdown:
        td = report.touchdown
        lines.append(f"touchdown (mocap): {td['position_error_m'] * 100:.1f} cm from the deck centre, "
                     f"{td['relative_velocity_mps']:+.3f} m/s along the normal, attitude {td['attitude_error_deg']:.1f} deg")
    if truth and truth.get("contacts"):
        lines.append(f"touchdown (software vehicle, truth): {truth_contact_line(truth['contacts'][0])}")
    lp = report.loop
    if lp:
        lines.append(f"setpoint loop: period p50 {lp.get('period_ms_p50', float('nan')):.2f} ms, "
                     f"p99 {lp.get('period_ms_p99', float('nan')):.2f} ms, "
                     f"max {lp.get('period_ms_max', float('nan')):.2f} ms, deadline misses {lp.get('misses')}")
    return lines


def rig_move_lines(rep) -> list[str]:
    """rig move's closing lines: the loop's timing, the tracking, the pose reached, the log."""
    import math
    lines = []
    if rep.loop:
        lp = rep.loop
        lines.append(f"loop: {lp.get('periods', 0)} periods at {lp.get('rate_hz', float('nan')):.2f} Hz, "
                     f"period p99 {lp.get('period_p99_ms', float('nan')):.2f} ms, max {lp.get('period_max_ms', float('nan')):.2f} ms")
    if rep.tracking:
        mx = rep.tracking["max_abs"]
        lines.append(f"tracking (vs the previous period's command): max heave {mx['heave_m'] * 1e3:.2f} mm, "
                     f"roll {math.degrees(mx['roll_rad']):.3f} deg, pitch {math.degrees(mx['pitch_rad']):.3f} deg")
    if rep.measured is not None and rep.target is not None:
        m = rep.measured
        lines.append(f"reached heave {m.heave_m:.4f} m, roll {math.degrees(m.roll_rad):.3f} deg, "
                     f"pitch {math.degrees(m.pitch_rad):.3f} deg")
    lines.append(f"log: {rep.run_dir}")
    return lines


def identify_dict(r) -> dict:
    """land identify --json: the fit, not-a-number as null, and the span of the flight it used."""
    import dataclasses
    import math
    d = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in dataclasses.asdict(r.fit).items()}
    return {**d, "t_from_s": r.t_from_s, "t_to_s": r.t_to_s}


def identify_lines(r, mass_given: bool, thrust_given: bool) -> list[str]:
    """land identify's two lines: the mass, thrust and curve; the hover, delay, drag and the fit's residual."""
    f = r.fit
    given = f"mass {f.mass_kg:.4g} kg (given)" if mass_given else f"mass {f.mass_kg:.4g} kg"
    tm = f"maximum thrust {f.thrust_max_n:.4g} N" + (" (given)" if thrust_given else "")
    return [f"{given}, {tm}, curve k {f.quadratic:.3f}"
            + ("" if f.quadratic_fitted else " (not fitted: held at 0, the thrust spanned too little)"),
            f"hover thrust {f.hover_thrust_norm:.4f} (normalised), delay {f.delay_s * 1e3:.0f} ms, "
            f"drag along body z {f.drag_z_nspm:.3f} N/(m/s), residual {f.residual_rms_n:.3f} N RMS over "
            f"{f.samples} samples ({r.t_from_s:.2f} to {r.t_to_s:.2f} s, thrust "
            f"{f.thrust_range_norm[0]:.2f}-{f.thrust_range_norm[1]:.2f})"]


def spot_check_line(c: dict) -> str:
    """One spot check: the closed loop's outcome and touchdown beside the dry run's."""
    def td(prefix):
        p, v, a = (c.get(f"{prefix}touchdown_{k}") for k in ("position_error_m", "relative_velocity_mps", "attitude_error_deg"))
        return "no touchdown" if p is None else f"{100 * p:.1f} cm, {v:+.3f} m/s, {a:.1f} deg"
    flight = c.get("dry_run_flight_outcome")
    return (f"spot check case {c['case']}: closed loop {c.get('closed_loop_outcome')} ({td('closed_loop_')}); "
            f"dry run {c.get('dry_run_outcome')} ({td('dry_run_')}; the flight: {flight})")


def campaign_lines(s: dict, out_dir) -> list[str]:
    """land campaign's lines under its table: each failure reason, each spot check and where the results are."""
    return [f"failed: {v} x {k}" for k, v in s["failure_reasons"].items()] + \
        [spot_check_line(c) for c in s.get("spot_checks") or []] + \
        [f"results: {out_dir / 'results.jsonl'} ({out_dir / 'results.parquet'}, .csv), summary: {out_dir / 'summary.json'}"
         + (f", spot checks: {out_dir / 'spot_checks.jsonl'}" if s.get("spot_checks") else ""),
         f"report: {out_dir / 'report.html'}"]


def duration(seconds: float) -> str:
    """h:mm:ss, or m:ss under an hour."""
    s = int(round(max(0.0, seconds)))
    h, m = divmod(s // 60, 60)
    return f"{h}:{m:02d}:{s % 60:02d}" if h else f"{m}:{s % 60:02d}"


def campaign_progress(console):
    """land campaign's progress bar (on ``console``): cases done of the total, the rate and the time
    left as the caller sets them (the task's fields ``rate`` and ``left``), the time so far."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                    TimeElapsedColumn(), TextColumn("{task.fields[left]}"), console=console, transient=False)
