"""Review plots (matplotlib, Agg) and the self-contained HTML report (PNGs embedded as base64).

Each ``plot_*`` returns a Figure or None when the run has nothing to draw for it.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from flightlog import topics as T  # noqa: E402
from flightlog.landing import height_over_deck, landing_window, spans, touchdown_t  # noqa: E402
from flightlog.metrics import active_plan_reference  # noqa: E402
from flightlog.series import FlightData  # noqa: E402
from frames import quat_to_euler  # noqa: E402

_EVENT_COLOURS = {T.EVENT_TOUCHDOWN: "tab:green", T.EVENT_FAILSAFE: "tab:red", T.EVENT_REPLAN: "tab:purple",
                  T.EVENT_OUTCOME: "black"}


def _focus(axes, window: tuple[float, float] | None) -> None:
    """Time axes on the landing window, each y range fitted to what its lines show there."""
    if window is None:
        return
    t0, t1 = window
    for ax in axes:
        ax.set_xlim(t0, t1)
        lo, hi = np.inf, -np.inf
        for ln in ax.get_lines():
            if ln.get_transform() is not ax.transData:   # axhline / axvline: in axes units
                continue
            x, y = (np.asarray(a, float) for a in ln.get_data())
            sel = (x >= t0) & (x <= t1) & np.isfinite(y)
            if np.any(sel):
                lo, hi = min(lo, y[sel].min()), max(hi, y[sel].max())
        if np.isfinite(lo):
            pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1e-3) * 0.05
            ax.set_ylim(lo - pad, hi + pad)


def _window_note(window) -> str:
    return "" if window is None else f" (landing: {window[0]:.1f} to {window[1]:.1f} s; the whole flight in landing.png)"


def _euler_deg(q) -> np.ndarray:
    q = np.asarray(q, float)
    ok = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(np.nan_to_num(q), axis=1) > 0.5)
    out = np.full((q.shape[0], 3), np.nan)
    if np.any(ok):
        out[ok] = np.degrees(np.array([quat_to_euler(x) for x in q[ok]]))
    return out


def plot_landing(data: FlightData):
    """The landing: a small overview of the whole flight (heights, the window shaded), then over
    the landing window the vehicle's height over the deck, roll and pitch (setpoint, the
    autopilot's attitude, the deck's) and a timeline of the flight's phases and autopilot modes."""
    window = landing_window(data)
    hod = height_over_deck(data)
    if window is None or hod is None:
        return None
    fig = plt.figure(figsize=(11, 10))
    gs = fig.add_gridspec(5, 1, height_ratios=(0.8, 1.6, 1.3, 1.3, 0.9), hspace=0.45)
    ov = fig.add_subplot(gs[0])
    ov.plot(data.vehicle.t_s, data.vehicle.p_m[:, 2], color="tab:orange", lw=0.8, label="vehicle z")
    ov.plot(data.deck.t_s, data.deck.p_m[:, 2], color="tab:gray", lw=0.8, label="deck z")
    ov.axvspan(*window, color="tab:green", alpha=0.15, label="landing window")
    ov.set_title("whole flight (overview)", fontsize=9)
    ov.set_ylabel("z [m]", fontsize=8)
    ov.tick_params(labelsize=7)
    ov.legend(fontsize=7, loc="upper right")
    h = fig.add_subplot(gs[1])
    t_s, h_m = hod
    h.plot(t_s, h_m, color="k", lw=1.2, label="vehicle z - deck z")
    h.axhline(0.0, color="tab:gray", lw=0.8)
    h.set_ylabel("height over deck [m]")
    h.set_title("the landing")
    att = [fig.add_subplot(gs[2], sharex=h), fig.add_subplot(gs[3], sharex=h)]
    sp_eul = _euler_deg(data.setpoints.q_enu_flu) if data.setpoints is not None else None
    deck_eul = _euler_deg(data.deck.q_wxyz)
    ap = data.autopilot
    for i, name in enumerate(("roll", "pitch")):
        a = att[i]
        if sp_eul is not None:
            a.plot(data.setpoints.t_sent_s, sp_eul[:, i], color="tab:blue", lw=1, label="setpoint")
        if ap is not None and ap.t_s.size:
            a.plot(ap.t_s, np.degrees(ap.euler_enu_flu_rad[:, i]), color="tab:orange", lw=1, marker=".", ms=3,
                   label="autopilot (ATTITUDE)")
        a.plot(data.deck.t_s, deck_eul[:, i], color="tab:gray", lw=1, ls="--", label="deck")
        a.set_ylabel(f"{name} [deg]")
    tl = fig.add_subplot(gs[4], sharex=h)
    rows = []
    if data.controller is not None and data.controller.phase is not None:
        rows.append(("phase", spans(data.controller.t_s, data.controller.phase)))
    if ap is not None and ap.mode_t_s.size:
        rows.append(("autopilot", spans(ap.mode_t_s, ap.mode)))
    colours = plt.get_cmap("tab20").colors
    names = sorted({sp.label for _, row in rows for sp in row})
    for k, (row_name, row) in enumerate(rows):
        for sp in row:
            c = colours[names.index(sp.label) % len(colours)]
            tl.broken_barh([(sp.t0_s, max(sp.t1_s - sp.t0_s, 1e-3))], (k - 0.4, 0.8), color=c)
            mid = 0.5 * (max(sp.t0_s, window[0]) + min(sp.t1_s, window[1]))
            if sp.t1_s > window[0] and sp.t0_s < window[1]:
                tl.text(mid, k, sp.label, ha="center", va="center", fontsize=7, clip_on=True)
    tl.set_yticks(range(len(rows)), [r for r, _ in rows])
    tl.set_ylim(-0.6, max(len(rows), 1) - 0.4)
    tl.set_xlabel("t [s]")
    td = touchdown_t(data)
    for a in (h, *att, tl):
        if td is not None:
            a.axvline(td, color="tab:green", ls=":", label="touchdown" if a is h else None)
        a.grid(True, alpha=0.3)
    for a in (h, *att):
        a.legend(fontsize=7, loc="upper right")
    _focus((h, *att), window)
    tl.set_xlim(*window)
    return fig


def plot_trajectory(data: FlightData):
    """3-D, side (x-z) and top (x-y) views of the plans, the flown path and the deck."""
    if data.vehicle is None and not data.plans and data.deck is None:
        return None
    fig = plt.figure(figsize=(15, 5))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    axs = fig.add_subplot(1, 3, 2)
    axt = fig.add_subplot(1, 3, 3)
    series = []
    for k, p in enumerate(data.plans):
        series.append((p.traj.position_m, "tab:blue", "-" if k == 0 else "--", "plan" if k == 0 else
                       ("replans" if k == 1 else None)))
    if data.vehicle is not None:
        series.append((data.vehicle.p_m, "tab:orange", "-", "flown"))
    if data.deck is not None:
        series.append((data.deck.p_m, "tab:gray", "-", "deck"))
    for P, c, ls, lab in series:
        ax3.plot(P[:, 0], P[:, 1], P[:, 2], color=c, ls=ls, label=lab, lw=1.2)
        axs.plot(P[:, 0], P[:, 2], color=c, ls=ls, label=lab, lw=1.2)
        axt.plot(P[:, 0], P[:, 1], color=c, ls=ls, label=lab, lw=1.2)
    td = touchdown_t(data)
    if td is not None and data.vehicle is not None:
        i = int(np.clip(np.searchsorted(data.vehicle.t_s, td), 0, data.vehicle.t_s.size - 1))
        x, y, z = data.vehicle.p_m[i]
        ax3.scatter([x], [y], [z], color="tab:green", marker="x", s=60, label="touchdown")
        axs.plot([x], [z], "x", color="tab:green", ms=9)
        axt.plot([x], [y], "x", color="tab:green", ms=9)
    ax3.set_xlabel("x [m]"), ax3.set_ylabel("y [m]"), ax3.set_zlabel("z [m]")
    ax3.set_title("3-D (world ENU)")
    axs.set_xlabel("x [m]"), axs.set_ylabel("z [m]"), axs.set_title("side (x-z)")
    axt.set_xlabel("x [m]"), axt.set_ylabel("y [m]"), axt.set_title("top (x-y)")
    axt.set_aspect("equal", adjustable="datalim")
    for a in (axs, axt):
        a.grid(True, alpha=0.3)
    ax3.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig


def plot_tracking(data: FlightData):
    """Position error flown minus planned (norm and components) against time."""
    v = data.vehicle
    if v is None or not data.plans:
        return None
    ref = active_plan_reference(data.plans, v.t_s)
    e = v.p_m - ref
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    ax[0].plot(v.t_s, np.linalg.norm(e, axis=1), color="k", lw=1.2, label="|p - p*| (poses)")
    if data.controller is not None:
        ax[0].plot(data.controller.t_s, np.linalg.norm(data.controller.position_error_m, axis=1),
                   color="tab:red", lw=0.8, alpha=0.7, label="|e_p| (/controller)")
    for i, (name, c) in enumerate(zip("xyz", ("tab:blue", "tab:orange", "tab:green"))):
        ax[1].plot(v.t_s, e[:, i], color=c, lw=1, label=f"e_{name}")
    td = touchdown_t(data)
    for a in ax:
        if td is not None:
            a.axvline(td, color="tab:green", ls=":", label="touchdown")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    ax[0].set_ylabel("|error| [m]"), ax[1].set_ylabel("error [m]"), ax[1].set_xlabel("t [s]")
    window = landing_window(data)
    ax[0].set_title("tracking error (flown minus the active plan)" + _window_note(window))
    _focus(ax, window)
    fig.tight_layout()
    return fig


def plot_inputs(data: FlightData):
    """Commanded thrust, body rates and attitude against the vehicle's bounds."""
    sp = data.setpoints
    if sp is None:
        return None
    b = data.bounds or {}
    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    t = sp.t_sent_s
    if np.any(np.isfinite(sp.thrust_n)):
        ax[0].plot(t, sp.thrust_n, lw=1, label="thrust_n (setpoint)")
        for k, p in enumerate(data.plans):
            ax[0].plot(p.t0_s + p.traj.t_s, p.traj.thrust_n, "--", color="tab:blue", lw=0.8,
                       alpha=0.6, label="plan u*" if k == 0 else None)
        for lim in b.get("thrust_n") or ():
            ax[0].axhline(lim, color="tab:red", ls=":", lw=1)
        ax[0].set_ylabel("thrust [N]")
    else:  # only the normalised thrust was logged: its bounds are 0 and 1
        ax[0].plot(t, sp.thrust_norm, lw=1, label="thrust_norm (setpoint)")
        for lim in (0.0, 1.0):
            ax[0].axhline(lim, color="tab:red", ls=":", lw=1)
        ax[0].set_ylabel("thrust [0..1]")
    for i, (name, c) in enumerate(zip("pqr", ("tab:blue", "tab:orange", "tab:green"))):
        ax[1].plot(t, sp.body_rate_radps[:, i], color=c, lw=1, label=name)
        lim = (b.get("body_rate_limit_radps") or [None] * 3)[i]
        if lim:
            ax[1].axhline(lim, color=c, ls=":", lw=1)
            ax[1].axhline(-lim, color=c, ls=":", lw=1)
    ax[1].set_ylabel("body rate [rad/s]")
    q = sp.q_enu_flu
    ok = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(np.nan_to_num(q), axis=1) > 0.5)
    if np.any(ok):
        eul = np.array([quat_to_euler(x) for x in q[ok]])
        for i, (name, c) in enumerate(zip(("roll", "pitch"), ("tab:blue", "tab:orange"))):
            ax[2].plot(t[ok], eul[:, i], color=c, lw=1, label=name)
            lim = (b.get("euler_limit_rad") or [None] * 3)[i]
            if lim:
                ax[2].axhline(lim, color=c, ls=":", lw=1)
                ax[2].axhline(-lim, color=c, ls=":", lw=1)
    ax[2].set_ylabel("attitude [rad]"), ax[2].set_xlabel("t [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8, loc="upper right")
    window = landing_window(data)
    ax[0].set_title("inputs against bounds (dotted)" + _window_note(window))
    _focus(ax, window)
    fig.tight_layout()
    return fig


def plot_loop_period(data: FlightData, metrics: dict):
    sp = data.setpoints
    if sp is None or sp.t_sent_s.size < 3:
        return None
    periods = np.diff(sp.t_sent_s) * 1e3
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.hist(periods, bins=80, color="tab:blue", alpha=0.8)
    ax.set_yscale("log")
    for key, ls in (("setpoint_period_p50_ms", "-"), ("setpoint_period_p99_ms", "--"), ("setpoint_period_max_ms", ":")):
        if metrics.get(key) is not None:
            ax.axvline(metrics[key], color="k", ls=ls, lw=1, label=f"{key.split('_')[-2]} {metrics[key]:.2f} ms")
    ax.set_xlabel("setpoint period [ms]"), ax.set_ylabel("count")
    ax.set_title(f"loop period ({periods.size} periods, {metrics.get('deadline_misses')} deadline misses)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def plot_replans(data: FlightData):
    """Each plan: its solve (before it started) and its active span; events on the same time axis."""
    if not data.plans and not data.events:
        return None
    fig, ax = plt.subplots(figsize=(10, 1.5 + 0.35 * max(len(data.plans), 1)))
    for k, p in enumerate(data.plans):
        if p.solve_time_s is not None:
            ax.barh(k, p.solve_time_s, left=p.t0_s - p.solve_time_s, color="tab:orange", height=0.5,
                    label="solve" if k == 0 else None)
        ax.barh(k, p.t_f_s, left=p.t0_s, color="tab:blue", alpha=0.4, height=0.5,
                label="plan active span" if k == 0 else None)
    seen = set()
    for e in data.events:
        c = _EVENT_COLOURS.get(e.kind, "tab:gray")
        ax.axvline(e.t_s, color=c, lw=1, ls="--", label=None if e.kind in seen else e.kind)
        seen.add(e.kind)
    ax.set_yticks(range(len(data.plans)), [f"plan {k}" for k in range(len(data.plans))])
    ax.set_xlabel("t [s]")
    ax.set_title("replan timeline")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    return fig


def plot_rig(data: FlightData):
    c, m = data.rig_commanded, data.rig_measured
    if c is None and m is None:
        return None
    fig, ax = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for i, (attr, unit, scale) in enumerate((("heave_m", "m", 1.0), ("roll_rad", "deg", 180 / math.pi),
                                             ("pitch_rad", "deg", 180 / math.pi))):
        if c is not None:
            ax[i].plot(c.t_s, getattr(c, attr) * scale, color="tab:blue", lw=1, label="commanded")
        if m is not None:
            ax[i].plot(m.t_s, getattr(m, attr) * scale, color="tab:orange", lw=1, ls="--", label="measured")
        ax[i].set_ylabel(f"{attr.split('_')[0]} [{unit}]")
        ax[i].grid(True, alpha=0.3)
        ax[i].legend(fontsize=8)
    ax[2].set_xlabel("t [s]")
    ax[0].set_title("deck: commanded and measured")
    fig.tight_layout()
    return fig


def landing_figure(data: FlightData):
    """The landing as an interactive plotly figure (zoom and hover): height over the deck, roll and
    pitch (setpoint, autopilot, deck) on one time axis. It holds the whole flight and opens on the
    landing window (zoom out for the rest). None when :func:`plot_landing` has nothing to draw."""
    window = landing_window(data)
    hod = height_over_deck(data)
    if window is None or hod is None:
        return None
    from plotly.subplots import make_subplots
    fig = make_subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.05,
                        subplot_titles=("height over the deck [m]", "roll [deg]", "pitch [deg]"))
    fig.add_scatter(x=hod[0], y=hod[1], name="vehicle z - deck z", line=dict(color="black"), row=1, col=1)
    sp_eul = _euler_deg(data.setpoints.q_enu_flu) if data.setpoints is not None else None
    deck_eul = _euler_deg(data.deck.q_wxyz)
    ap = data.autopilot
    for i in (0, 1):
        first = i == 0
        if sp_eul is not None:
            fig.add_scatter(x=data.setpoints.t_sent_s, y=sp_eul[:, i], name="setpoint", legendgroup="setpoint",
                            showlegend=first, line=dict(color="#1f77b4"), row=2 + i, col=1)
        if ap is not None and ap.t_s.size:
            fig.add_scatter(x=ap.t_s, y=np.degrees(ap.euler_enu_flu_rad[:, i]), name="autopilot (ATTITUDE)",
                            legendgroup="autopilot", showlegend=first, mode="lines+markers",
                            line=dict(color="#ff7f0e"), marker=dict(size=3), row=2 + i, col=1)
        fig.add_scatter(x=data.deck.t_s, y=deck_eul[:, i], name="deck", legendgroup="deck", showlegend=first,
                        line=dict(color="gray", dash="dash"), row=2 + i, col=1)
    td = touchdown_t(data)
    if td is not None:
        fig.add_vline(x=td, line=dict(color="green", dash="dot"), annotation_text="touchdown")
    fig.update_xaxes(range=list(window))
    fig.update_xaxes(title_text="t [s]", row=3, col=1)
    fig.update_layout(height=750, hovermode="x unified", margin=dict(l=60, r=20, t=40, b=40))
    return fig


def write_plots(data: FlightData, metrics: dict, out_dir: str | Path) -> list[Path]:
    """Write every plot the run has data for as PNG into ``out_dir``; returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figs = {"landing": plot_landing(data), "trajectory": plot_trajectory(data), "tracking": plot_tracking(data),
            "inputs": plot_inputs(data),
            "loop_period": plot_loop_period(data, metrics), "replans": plot_replans(data), "rig": plot_rig(data)}
    paths = []
    for name, fig in figs.items():
        if fig is None:
            continue
        p = out_dir / f"{name}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


_CAPTIONS = {
    "landing": "The landing: height over the deck, roll and pitch (setpoint, autopilot, deck), phases and modes",
    "trajectory": "Plans, the flown path and the deck (world ENU)",
    "tracking": "Tracking error: flown minus the active plan",
    "inputs": "Inputs against the vehicle's bounds",
    "loop_period": "Setpoint loop periods",
    "replans": "Plans and their solves on the flight's time axis",
    "rig": "The deck as commanded and as measured by the drives",
}


def write_report(metrics: dict, pngs: list[Path], path: str | Path, sections=(), data: FlightData | None = None) -> Path:
    """One HTML file (opens offline in any browser): the metrics in words and units, section by
    section (``sections``: flightlog.review.REVIEW_SECTIONS), failsafes and warnings, the
    landing as an interactive figure (``data``; plotly.js inlined), every PNG inlined with a
    caption, and all metrics as JSON keys at the end for tools."""
    from flightlog.review import review_value
    path = Path(path)
    e = html.escape
    parts = []
    for title, rows in sections:
        shown = [(label, review_value(metrics.get(key)), unit) for label, key, unit in rows
                 if metrics.get(key) is not None]
        if shown:
            body = "".join(f"<tr><th>{e(label)}</th><td class=v>{e(v)}</td><td>{e(unit)}</td></tr>" for label, v, unit in shown)
            parts.append(f"<h2>{e(title)}</h2><table>{body}</table>")
    fs = "".join(f"<li>t = {f['t_s']:.3f} s: {e(str(f['text']))}</li>" for f in metrics.get("failsafes") or [])
    warn = "".join(f"<li>{e(w)}</li>" for w in metrics.get("warnings") or [])
    imgs = "\n".join(
        f'<figure><img alt="{e(p.stem)}" src="data:image/png;base64,{base64.b64encode(p.read_bytes()).decode()}">'
        f"<figcaption>{e(_CAPTIONS.get(p.stem, p.stem))}</figcaption></figure>" for p in pngs)
    fig = landing_figure(data) if data is not None else None
    live = "" if fig is None else ("<h2>The landing (interactive: drag to zoom, double-click to reset)</h2>"
                                   + fig.to_html(full_html=False, include_plotlyjs=True,
                                                               config={"displaylogo": False}))
    raw = e(json.dumps({k: v for k, v in metrics.items() if k != "warnings"}, indent=1, allow_nan=False, default=str))
    title = e(f"Review of {metrics.get('run_name', '')}")
    doc = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1400px}}table{{border-collapse:collapse;margin-bottom:1em}}
th,td{{border:1px solid #ccc;padding:3px 8px;text-align:left;font-size:13px}}th{{background:#f4f4f4;font-weight:normal}}
td.v{{text-align:right;font-variant-numeric:tabular-nums}}img{{max-width:100%;border:1px solid #eee}}
figcaption{{font-size:13px;color:#444;margin:0.3em 0 1.5em}}</style></head>
<body><h1>{title}</h1><p><b>Outcome:</b> {e(review_value(metrics.get('outcome')))}</p>
{'<h2>Failsafes</h2><ul>' + fs + '</ul>' if fs else ''}
{'<h2>Warnings</h2><ul>' + warn + '</ul>' if warn else ''}
{''.join(parts)}
{live}
<h2>Plots</h2>
{imgs}
<details><summary>All metrics (JSON, as <code>land review --json</code> prints them)</summary><pre>{raw}</pre></details>
</body></html>
"""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(doc)
    return path
