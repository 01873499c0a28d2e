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
from flightlog.metrics import active_plan_reference  # noqa: E402
from flightlog.series import FlightData  # noqa: E402
from frames import quat_to_euler  # noqa: E402

_EVENT_COLOURS = {T.EVENT_TOUCHDOWN: "tab:green", T.EVENT_FAILSAFE: "tab:red", T.EVENT_REPLAN: "tab:purple",
                  T.EVENT_OUTCOME: "black"}


def _touchdown_t(data: FlightData) -> float | None:
    return next((e.t_s for e in data.events if e.kind == T.EVENT_TOUCHDOWN), None)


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
    td = _touchdown_t(data)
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
    td = _touchdown_t(data)
    for a in ax:
        if td is not None:
            a.axvline(td, color="tab:green", ls=":", label="touchdown")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    ax[0].set_ylabel("|error| [m]"), ax[1].set_ylabel("error [m]"), ax[1].set_xlabel("t [s]")
    ax[0].set_title("tracking error (flown minus the active plan)")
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
    ax[0].set_title("inputs against bounds (dotted)")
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


def write_plots(data: FlightData, metrics: dict, out_dir: str | Path) -> list[Path]:
    """Write every plot the run has data for as PNG into ``out_dir``; returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figs = {"trajectory": plot_trajectory(data), "tracking": plot_tracking(data), "inputs": plot_inputs(data),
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


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return "null" if v is None else str(v)


def write_report(metrics: dict, pngs: list[Path], path: str | Path) -> Path:
    """One HTML file with the metrics table and every PNG inlined (opens offline in any browser)."""
    path = Path(path)
    rows = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(_fmt(v))}</td></tr>"
                     for k, v in metrics.items() if k != "warnings")
    warn = "".join(f"<li>{html.escape(w)}</li>" for w in metrics.get("warnings") or [])
    imgs = "\n".join(
        f'<h2>{html.escape(p.stem)}</h2><img alt="{html.escape(p.stem)}" '
        f'src="data:image/png;base64,{base64.b64encode(p.read_bytes()).decode()}">' for p in pngs)
    title = html.escape(f"review: {metrics.get('run_name', '')}")
    doc = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1600px}}table{{border-collapse:collapse}}
th,td{{border:1px solid #ccc;padding:3px 8px;text-align:left;font-size:13px}}th{{background:#f4f4f4}}
img{{max-width:100%;border:1px solid #eee}}</style></head>
<body><h1>{title}</h1><p><b>outcome:</b> {html.escape(str(metrics.get('outcome')))}</p>
{'<h2>warnings</h2><ul>' + warn + '</ul>' if warn else ''}
<h2>metrics</h2><table>{rows}</table>
{imgs}
</body></html>
"""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(doc)
    return path
