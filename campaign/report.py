"""The campaign's files beside results.jsonl, written from its rows at the end of every run (a
resumed one too): results.parquet and results.csv (campaign.results: one row per case, sorted by
case), the plots (matplotlib Figures on the Agg canvas, no pyplot state) and report.html
(self-contained: the PNGs inlined as base64, no network). Every file is written to a temporary
file in the folder and then replaced, so a reader never sees half of one.

The figures are pure functions of the rows (each ``plot_*`` returns a Figure, or None when no row
has what it draws); the numbers come from campaign.summary.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import math
import os
from pathlib import Path
from typing import Callable

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from campaign.case import AIM_ATTITUDE_DEG, AIM_POSITION_M, AIM_SPEED_MPS, TRAJECTORY_KEY, CaseTrajectory
from campaign.results import result_table
from campaign.summary import aim_ratio, binned_success, one_row_per_case, summary_table, worst_cases

PARQUET = "results.parquet"
CSV = "results.csv"
REPORT = "report.html"
DPI = 100
WORST = 10          # cases in the worst-cases plot and table
WORST_DRAWN = 6     # the worst cases whose trajectories are drawn (two panels each)
PLOTS = ("touchdown_errors", "success_by_deck_phase", "success_by_deck_vertical_speed", "worst_cases",
         "worst_trajectories")
CAPTIONS = {
    "touchdown_errors": "Touchdown errors of the cases that touched the deck (dashed: the aims)",
    "success_by_deck_phase": "Share within the aims by deck phase (error bars: Wilson 95 %; n above each bar)",
    "success_by_deck_vertical_speed": "Share within the aims by the deck's vertical speed at touchdown "
                                      "(cases that touched down; Wilson 95 %)",
    "worst_cases": "The cases furthest from the aims that touched down: each error over its aim (> 1: outside)",
    "worst_trajectories": "The worst cases' flights (no touchdown first): left, the vehicle's and the tracked "
                          "plan's height above the deck centre against their horizontal distance from it from the "
                          "plan's start; right, "
                          "the vehicle's, the plan's and the deck centre's height over the plan's clock "
                          "(x: the touchdown)",
}


def _atomic(path: Path, write: Callable[[Path], None]) -> Path:
    """``write(tmp)`` then ``tmp`` replaces ``path`` (a reader sees the old file or the new one)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


# ---------------------------------------------------------------- the tables

def write_tables(rows: list[dict], out_dir: Path) -> tuple[Path, Path]:
    """results.parquet and results.csv: the same columns and rows (empty cell / null: no value)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols, values = result_table(rows)

    def column(j: int):
        data = [v[j] for v in values]
        try:
            return pa.array(data)
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError):   # mixed kinds: kept as text
            return pa.array([None if x is None else str(x) for x in data], pa.string())

    table = pa.table({c: column(j) for j, c in enumerate(cols)})

    def csv_file(tmp: Path) -> None:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            w.writerows([["" if x is None else x for x in v] for v in values])

    return (_atomic(out_dir / PARQUET, lambda tmp: pq.write_table(table, tmp)),
            _atomic(out_dir / CSV, csv_file))


# ---------------------------------------------------------------- the plots

def _bin_count(n: int) -> int:
    """Bins for n cases: about sqrt(n), from 1 to 10."""
    return min(10, max(1, round(math.sqrt(n))))


def _values(rows: list[dict], key: str) -> np.ndarray:
    return np.array([r[key] for r in rows if r.get(key) is not None], float)


def plot_touchdown_errors(rows: list[dict]) -> Figure | None:
    rows = one_row_per_case(rows)
    panels = (("touchdown_position_error_m", 100.0, "position error [cm]", (100.0 * AIM_POSITION_M,)),
              ("touchdown_relative_velocity_mps", 1.0, "speed along the deck normal [m/s]", (-AIM_SPEED_MPS, AIM_SPEED_MPS)),
              ("touchdown_attitude_error_deg", 1.0, "attitude error [deg]", (AIM_ATTITUDE_DEG,)))
    if not any(len(_values(rows, k)) for k, *_ in panels):
        return None
    fig = Figure(figsize=(12, 3.6), layout="constrained")
    for ax, (key, scale, label, aims) in zip(fig.subplots(1, 3), panels):
        v = _values(rows, key) * scale
        if len(v):
            ax.hist(v, bins=int(np.clip(2 * math.sqrt(len(v)), 5, 40)), color="tab:blue", alpha=0.8)
        for a in aims:
            ax.axvline(a, color="tab:red", ls="--", lw=1)
        ax.set_xlabel(label)
        ax.set_ylabel("cases")
        ax.set_title(f"{len(v)} cases", fontsize=10)
    return fig


def _plot_bins(bins, xlabel: str, title: str) -> Figure:
    fig = Figure(figsize=(7, 3.8), layout="constrained")
    ax = fig.subplots()
    full = [b for b in bins if b.cases]
    x = np.array([(b.lo + b.hi) / 2 for b in full])
    rate = np.array([b.success_rate for b in full])
    err = np.clip([[b.success_rate - b.wilson95[0] for b in full], [b.wilson95[1] - b.success_rate for b in full]], 0.0, None)
    ax.bar(x, rate, width=[0.9 * (b.hi - b.lo) for b in full], color="tab:green", alpha=0.6)
    ax.errorbar(x, rate, yerr=err, fmt="o", color="black", ms=3, capsize=3, lw=1)   # a marker: 0 % shows too
    for xi, b in zip(x, full):
        ax.annotate(f"n={b.cases}", (xi, b.wilson95[1]), textcoords="offset points", xytext=(0, 3),
                    ha="center", fontsize=8)
    ax.set_ylim(0.0, 1.12)
    ax.set_xlim(bins[0].lo, bins[-1].hi)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("share within the aims")
    ax.set_title(title, fontsize=10)
    return fig


def plot_success_by_deck_phase(rows: list[dict]) -> Figure | None:
    rows = [r for r in one_row_per_case(rows) if r.get("deck_phase") is not None]
    if not rows:
        return None
    bins = binned_success(rows, "deck_phase", np.linspace(0.0, 1.0, _bin_count(len(rows)) + 1))
    return _plot_bins(bins, "deck phase [fraction of the deck's period]", f"{len(rows)} cases")


def plot_success_by_deck_vertical_speed(rows: list[dict]) -> Figure | None:
    key = "touchdown_deck_vertical_velocity_mps"
    rows = [r for r in one_row_per_case(rows) if r.get(key) is not None]
    if not rows:
        return None
    v = _values(rows, key)
    lo, hi = float(v.min()), float(v.max())
    if hi - lo < 1e-3:
        lo, hi = lo - 0.005, hi + 0.005
    bins = binned_success(rows, key, np.linspace(lo, hi, _bin_count(len(rows)) + 1))
    return _plot_bins(bins, "deck's vertical velocity at touchdown [m/s] (positive: rising)",
                      f"{len(rows)} cases that touched down")


def _case_label(r: dict) -> str:
    return f"case {r['case']} ({r.get('scenario', '?')}, {r['outcome']})"


def plot_worst_cases(rows: list[dict], k: int = WORST) -> Figure | None:
    worst = [r for r in worst_cases([r for r in rows if math.isfinite(aim_ratio(r))], k)]
    if not worst:
        return None
    fig = Figure(figsize=(9, 1.2 + 0.45 * len(worst)), layout="constrained")
    ax = fig.subplots()
    y = np.arange(len(worst))[::-1]
    parts = (("touchdown_position_error_m", AIM_POSITION_M, "position", "tab:blue"),
             ("touchdown_relative_velocity_mps", AIM_SPEED_MPS, "speed", "tab:orange"),
             ("touchdown_attitude_error_deg", AIM_ATTITUDE_DEG, "attitude", "tab:purple"))
    h = 0.27
    for j, (key, aim, label, colour) in enumerate(parts):
        ax.barh(y + (1 - j) * h, [abs(r[key]) / aim for r in worst], height=h, color=colour, label=label)
    ax.axvline(1.0, color="tab:red", ls="--", lw=1)
    ax.set_yticks(y, [_case_label(r) for r in worst], fontsize=8)
    ax.set_xlabel("error / aim")
    ax.legend(fontsize=8, loc="lower right")
    return fig


def plot_case_trajectory(row: dict, axes=None) -> Figure | None:
    """One case's flight (its record's trajectory): the vehicle's and the tracked plan's height above
    the deck centre against their horizontal distance from it, and the three heights over the plan's
    clock; ``axes``: the two axes to draw into (a figure of its own when None). None: no trajectory."""
    d = row.get(TRAJECTORY_KEY)
    if not d:
        return None
    tr = CaseTrajectory.from_dict(d)
    fig = None
    if axes is None:
        fig = Figure(figsize=(11, 3.8), layout="constrained")
        axes = fig.subplots(1, 2)
    t = np.array(tr.t_s)
    veh, ref, deck = (np.array(x, float).reshape(-1, 3) for x in (tr.vehicle_m, tr.reference_m, tr.deck_m))
    side, height = axes
    # the side view from the plan's start (in the hover the deck's heave only draws a vertical line)
    flying = t >= 0.0 if np.any(t >= 0.0) else np.ones(len(t), bool)
    for p, label, style in ((veh, "vehicle", dict(color="tab:blue")), (ref, "plan", dict(color="tab:orange", ls="--"))):
        d = p[flying] - deck[flying]
        side.plot(np.hypot(d[:, 0], d[:, 1]), d[:, 2], label=label, lw=1.2, **style)
    side.axhline(0.0, color="grey", lw=0.8)
    height.plot(t, veh[:, 2], color="tab:blue", lw=1.2, label="vehicle")
    height.plot(t, ref[:, 2], color="tab:orange", ls="--", lw=1.2, label="plan")
    height.plot(t, deck[:, 2], color="grey", lw=1.2, label="deck centre")
    if tr.touched_down:
        side.plot([math.hypot(*(veh[-1, :2] - deck[-1, :2]))], [veh[-1, 2] - deck[-1, 2]], "x", color="tab:red")
        height.plot([t[-1]], [veh[-1, 2]], "x", color="tab:red")
    side.set_xlabel("horizontal distance from the deck centre [m]")
    side.set_ylabel("height above the deck centre [m]")
    height.set_xlabel("plan clock [s] (< 0: hover)")
    height.set_ylabel("z [m]")
    side.set_title(_case_label(row) + (f": {row['detail']}" if row.get("detail") else ""), fontsize=9)
    height.legend(fontsize=7, loc="best")
    return fig


def plot_worst_trajectories(rows: list[dict], k: int = WORST_DRAWN) -> Figure | None:
    """The trajectories of the ``k`` worst cases that flew (campaign.summary.worst_cases' order)."""
    flown = [r for r in one_row_per_case(rows) if r.get(TRAJECTORY_KEY)]
    worst = worst_cases(flown, k)
    if not worst:
        return None
    fig = Figure(figsize=(11, 3.2 * len(worst)), layout="constrained")
    grid = fig.subplots(len(worst), 2, squeeze=False)
    for r, axes in zip(worst, grid):
        plot_case_trajectory(r, axes)
    return fig


def _png(fig: Figure) -> bytes:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=DPI, format="png")
    return buf.getvalue()


def write_case_plot(record: dict, plot_dir: Path) -> Path | None:
    """``plot_dir``/case-N.png: one case's trajectory (:func:`plot_case_trajectory`); None when it has none."""
    fig = plot_case_trajectory(record)
    if fig is None:
        return None
    plot_dir = Path(plot_dir)
    plot_dir.mkdir(parents=True, exist_ok=True)
    data = _png(fig)
    return _atomic(plot_dir / f"case-{record['case']}.png", lambda tmp: tmp.write_bytes(data))


def write_plots(rows: list[dict], out_dir: Path) -> list[Path]:
    """The PNGs of :data:`PLOTS` the rows have data for (one left from an earlier run that now has
    nothing to draw is removed); returns the paths written."""
    figs = {"touchdown_errors": plot_touchdown_errors(rows), "success_by_deck_phase": plot_success_by_deck_phase(rows),
            "success_by_deck_vertical_speed": plot_success_by_deck_vertical_speed(rows),
            "worst_cases": plot_worst_cases(rows), "worst_trajectories": plot_worst_trajectories(rows)}
    paths = []
    for name in PLOTS:
        p = out_dir / f"{name}.png"
        if figs[name] is None:
            p.unlink(missing_ok=True)
            continue
        data = _png(figs[name])
        paths.append(_atomic(p, lambda tmp: tmp.write_bytes(data)))
    return paths


# ---------------------------------------------------------------- the HTML report

def _fmt(v, scale: float = 1.0, fmt: str = ".3g") -> str:
    return "-" if v is None else f"{v * scale:{fmt}}"


def _worst_line(r: dict) -> str:
    e = html.escape
    cells = [str(r["case"]), r.get("scenario", ""), r["outcome"], r.get("detail") or "",
             _fmt(r.get("touchdown_position_error_m"), 100.0, ".2f"), _fmt(r.get("touchdown_relative_velocity_mps"), 1.0, "+.3f"),
             _fmt(r.get("touchdown_attitude_error_deg"), 1.0, ".2f"), _fmt(r.get("deck_phase"), 1.0, ".3f"),
             _fmt(r.get("touchdown_deck_vertical_velocity_mps"), 1.0, "+.3f"), _fmt(r.get("mass_scale"), 1.0, ".3f"),
             _fmt(r.get("wind_speed_mps"), 1.0, ".2f")]
    return f'<tr id="case-{r["case"]}">' + "".join(f"<td>{e(str(c))}</td>" for c in cells) + "</tr>"


SPOT_HEAD = ("case", "closed loop", "dry run (truth)", "the flight's outcome", "position cm (closed loop / dry run)",
             "speed m/s", "attitude deg", "dry run's log")


def _spot_line(s: dict) -> str:
    e = html.escape
    pair = lambda k, scale, f: f"{_fmt(s.get('closed_loop_' + k), scale, f)} / {_fmt(s.get('dry_run_' + k), scale, f)}"  # noqa: E731
    cells = [str(s["case"]), s.get("closed_loop_outcome") or "-", s.get("dry_run_outcome") or "-",
             (s.get("dry_run_flight_outcome") or "-") + (f" ({s['dry_run_failsafe']})" if s.get("dry_run_failsafe") else ""),
             pair("touchdown_position_error_m", 100.0, ".2f"), pair("touchdown_relative_velocity_mps", 1.0, "+.3f"),
             pair("touchdown_attitude_error_deg", 1.0, ".2f"), s.get("dry_run_run_dir") or "-"]
    return "<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in cells) + "</tr>"


def _spot_section(summary: dict) -> str:
    spot = summary.get("spot_checks") or []
    if not spot:
        return ""
    agree = sum(1 for s in spot if s.get("closed_loop_outcome") == s.get("dry_run_outcome"))
    head = "".join(f"<th>{html.escape(h)}</th>" for h in SPOT_HEAD)
    return (f"<h2>Spot checks: full dry runs</h2><p>{len(spot)} cases also flown as <code>land fly --dry-run</code> "
            f"(the flight's processes and sockets on one lockstep clock; the touchdown: the software vehicle's truth); "
            f"the outcome the same as the closed loop's in {agree} of {len(spot)}. The dry run meets the deck at its own "
            f"point of the cycle (it takes off and waits for its estimate), so the errors compare in size, not "
            f"instant by instant.</p><table><tr>{head}</tr>{''.join(_spot_line(s) for s in spot)}</table>")


def report_html(summary: dict, rows: list[dict], pngs: dict[str, bytes]) -> str:
    """The report's text: the summary table (campaign.summary.summary_table), the failure reasons,
    the plots (``pngs``: name -> PNG bytes, inlined) and one line per worst case."""
    e = html.escape
    groups, table = summary_table(summary)
    head = "<tr><th></th>" + "".join(f"<th>{e(g)}</th>" for g in groups) + "</tr>"
    body = "".join(f"<tr><th>{e(label)}</th>" + "".join(f"<td class=v>{e(c)}</td>" for c in cells) + "</tr>"
                   for label, cells in table)
    reasons = "".join(f"<li>{n} x {e(k)}</li>" for k, n in summary["failure_reasons"].items()) or "<li>none</li>"
    imgs = "\n".join(f'<figure><img alt="{e(name)}" src="data:image/png;base64,{base64.b64encode(data).decode()}">'
                     f"<figcaption>{e(CAPTIONS.get(name, name))}</figcaption></figure>" for name, data in pngs.items())
    worst = worst_cases(rows, WORST)
    wh = "".join(f"<th>{e(h)}</th>" for h in ("case", "scenario", "outcome", "detail", "position cm", "speed m/s",
                                                  "attitude deg", "deck phase", "deck vz m/s", "mass scale", "wind m/s"))
    title = e(f"Campaign {summary['campaign']}: {summary['cases']} cases, {summary['landed']} within the aims")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1400px}}table{{border-collapse:collapse;margin-bottom:1em}}
th,td{{border:1px solid #ccc;padding:3px 8px;text-align:left;font-size:13px}}th{{background:#f4f4f4;font-weight:normal}}
td.v{{text-align:right;font-variant-numeric:tabular-nums}}img{{max-width:100%;border:1px solid #eee}}
figcaption{{font-size:13px;color:#444;margin:0.3em 0 1.5em}}</style></head>
<body><h1>{title}</h1>
<p>{summary['ran']} run by the last call. Aims: {100 * AIM_POSITION_M:g} cm, {AIM_SPEED_MPS:g} m/s, {AIM_ATTITUDE_DEG:g} deg;
errors over the cases that touched the deck. Files: <a href="{CSV}">{CSV}</a>, <a href="{PARQUET}">{PARQUET}</a>,
<a href="summary.json">summary.json</a>, <a href="results.jsonl">results.jsonl</a>.</p>
<h2>Summary</h2><table>{head}{body}</table>
<h2>Failures by reason</h2><ul>{reasons}</ul>
<h2>Plots</h2>
{imgs}
<h2>The {len(worst)} worst cases</h2>
<p>Furthest from the aims first (the largest error over its aim; no touchdown first; the row's id is
<code>case-N</code>). The first {WORST_DRAWN} that flew are drawn in the worst trajectories' plot; any case's
record: <code>land review OUT --case N</code>.</p>
<table><tr>{wh}</tr>{''.join(_worst_line(r) for r in worst)}</table>
{_spot_section(summary)}
</body></html>
"""


def write_outputs(rows: list[dict], summary: dict, out_dir: Path) -> list[Path]:
    """results.parquet, results.csv, the plots and report.html from the rows; returns the paths."""
    out_dir = Path(out_dir)
    tables = list(write_tables(rows, out_dir))
    pngs = write_plots(rows, out_dir)
    doc = report_html(summary, rows, {p.stem: p.read_bytes() for p in pngs})
    report = _atomic(out_dir / REPORT, lambda tmp: tmp.write_text(doc, encoding="utf-8"))
    return tables + pngs + [report]
