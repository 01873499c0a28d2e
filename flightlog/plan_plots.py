"""Plots of a planned landing like the paper's figures (matplotlib, Agg, no pyplot state).

* ``<prefix>-side.png``: side view (horizontal distance along start -> deck vs z), Fig. 6a/7a;
* ``<prefix>-top.png``: top view (x vs y), Fig. 6b/7b;
* ``<prefix>-inputs.png``: thrust and torques against time with their bounds, plus body rates
  and attitude (Fig. 8/9);
* :func:`write_sweep_plot`: t_f and solve time against N (Fig. 5).

The vehicle and the deck are drawn at the instants :func:`snapshot_times` (every ``every_s``
seconds from the plan's start). In the side view the vehicle is a 0.2 m bar through its centre,
perpendicular to its thrust axis (body z) within the view plane, and the deck a 0.4 m bar along
its tilted surface; in the top view they are the projections of the vehicle's body x/y arms and
of the 0.4 m deck square. Obstacles are circles of radius ``clearance_m`` (the keep-out of the
vehicle centre) cut by the view plane (side) or projected (top).

Figures are built with :class:`matplotlib.figure.Figure` and ``FigureCanvasAgg`` only, so nothing
is left in pyplot's global state.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from frames import euler_to_matrix
from planner.platform import platform_state

VEHICLE_BAR_M = 0.2
DECK_BAR_M = 0.4
DPI = 110

# gid of the artists holding one segment (or polygon) per snapshot, for tests and callers.
GID_VEHICLE = "vehicle-snapshots"
GID_DECK = "deck-snapshots"

_C_PATH, _C_VEH, _C_DECK, _C_OBST, _C_FINAL = "tab:blue", "black", "tab:red", "tab:gray", "tab:green"


# ---------------------------------------------------------------- helpers

def snapshot_times(traj, every_s: float) -> np.ndarray:
    """Times (s, plan clock) at which the vehicle and deck are drawn: t_0, t_0 + every_s, ... <= t_f.

    There are ``floor((t_f - t_0) / every_s) + 1`` of them (t_0 = first sample, normally 0).
    """
    every_s = float(every_s)
    if not math.isfinite(every_s) or every_s <= 0.0:
        raise ValueError(f"every_s: found {every_s!r}, expected a positive number of seconds")
    t0, tf = float(traj.t_s[0]), float(traj.t_s[-1])
    span = max(tf - t0, 0.0)
    n = int(math.floor(span / every_s + 1e-9)) + 1
    return t0 + every_s * np.arange(n)


def _prepare_dir(out_dir) -> Path:
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise NotADirectoryError(f"{out_dir}: exists and is not a folder, expected a folder for the plots")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise FileExistsError(f"{out_dir}: cannot create the folder (a file is in the way)") from None
    except NotADirectoryError:
        raise NotADirectoryError(f"{out_dir}: cannot create the folder (a parent is a file, not a folder)") from None
    except OSError as exc:
        raise OSError(f"{out_dir}: cannot create the folder ({exc.strerror or exc})") from None
    return out_dir


def _prepare_file(out_path) -> Path:
    out_path = Path(out_path)
    if out_path.is_dir():
        raise IsADirectoryError(f"{out_path}: is a folder, expected a PNG file path")
    _prepare_dir(out_path.parent)
    return out_path


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=DPI, format="png")
    return path


def _unit(v, fallback) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else np.asarray(fallback, dtype=float)


class _Scene:
    """Poses at the snapshot instants plus the side view's horizontal axis."""

    def __init__(self, traj, scenario, t0_s: float, every_s: float):
        self.traj, self.scenario, self.t0_s = traj, scenario, float(t0_s)
        self.times = snapshot_times(traj, every_s)
        samples = [traj.sample(t) for t in self.times]
        self.veh_p = np.array([s["position_m"] for s in samples]).reshape(-1, 3)
        self.veh_R = np.array([euler_to_matrix(s["euler_rad"]) for s in samples]).reshape(-1, 3, 3)
        decks = [platform_state(scenario.platform, self.t0_s + t) for t in self.times]
        self.deck_p = np.array([d.position_m for d in decks]).reshape(-1, 3)
        self.deck_R = np.array([euler_to_matrix(d.euler_rad) for d in decks]).reshape(-1, 3, 3)
        tf = traj.t_f_s
        fin = platform_state(scenario.platform, self.t0_s + tf)
        self.deck_p_final = fin.position_m
        self.deck_R_final = euler_to_matrix(fin.euler_rad)
        self.veh_p_final = np.asarray(traj.position_m[-1], dtype=float)
        self.veh_R_final = euler_to_matrix(traj.euler_rad[-1])
        deck_path = [platform_state(scenario.platform, self.t0_s + t).position_m
                     for t in np.linspace(traj.t_s[0], tf, 60)]
        self.deck_path = np.array(deck_path)
        # Side view: horizontal unit u from the start towards the deck at t_f (x if straight down).
        p_start = np.asarray(traj.position_m[0], dtype=float)
        d = self.deck_p_final - p_start
        self.origin = p_start
        self.u = _unit([d[0], d[1], 0.0], [1.0, 0.0, 0.0])
        self.along_x = bool(np.allclose(self.u, [1.0, 0.0, 0.0], atol=1e-6))
        self.n_side = np.cross(self.u, [0.0, 0.0, 1.0])  # normal of the side view plane

    # projection into the side view: (distance along u from the start, z)
    def side(self, P) -> np.ndarray:
        P = np.atleast_2d(np.asarray(P, dtype=float))
        s = (P - self.origin) @ self.u if not self.along_x else P[:, 0]
        return np.column_stack([s, P[:, 2]])

    def side_label(self) -> str:
        if self.along_x:
            return "x [m]"
        return f"horizontal distance towards the deck [m] (direction {self.u[0]:+.2f} x {self.u[1]:+.2f} y)"

    def side_bar(self, p, axis_normal, length) -> np.ndarray:
        """Endpoints (2, 2) in the side view of a bar through p, in the view plane, perpendicular to axis_normal."""
        d = _unit(np.cross(self.n_side, axis_normal), self.u)
        return self.side(np.array([p - 0.5 * length * d, p + 0.5 * length * d]))


# ---------------------------------------------------------------- figures

def _obstacle_circles_side(ax, sc: _Scene):
    first = True
    for ob in sc.scenario.obstacles:
        c = np.asarray(ob.center_m, dtype=float)
        off = abs(float((c - sc.origin) @ sc.n_side))  # distance of the centre from the view plane
        # Radius of the keep-out sphere cut by the view plane through the start and the deck.
        r_cut = math.sqrt(max(ob.clearance_m ** 2 - off ** 2, 0.0))
        cx, cz = sc.side(c)[0]
        if off > 1e-6:  # centre off the view plane: the projected sphere differs from the cut
            ax.add_patch(Circle((cx, cz), ob.clearance_m, fill=False, ec=_C_OBST, ls="--", lw=1.0,
                                label="obstacle keep-out (projected)" if first else None))
        if r_cut > 0:
            ax.add_patch(Circle((cx, cz), r_cut, fc=_C_OBST, ec=_C_OBST, alpha=0.25, lw=0.8,
                                label="obstacle keep-out (in the view plane)" if first else None))
        first = False


def _obstacle_circles_top(ax, sc: _Scene):
    for k, ob in enumerate(sc.scenario.obstacles):
        c = ob.center_m
        ax.add_patch(Circle((c[0], c[1]), ob.clearance_m, fc=_C_OBST, ec=_C_OBST, alpha=0.25, lw=0.8,
                            label="obstacle keep-out" if k == 0 else None))


def _title(kind: str, traj, scenario) -> str:
    return f"{scenario.name}: {kind}, t_f = {traj.t_f_s:.3f} s"


def side_figure(sc: _Scene, every_s: float) -> Figure:
    traj = sc.traj
    fig = Figure(figsize=(8, 5.5))
    ax = fig.add_subplot(1, 1, 1)
    P = sc.side(traj.position_m)
    ax.plot(P[:, 0], P[:, 1], color=_C_PATH, lw=1.3, label="vehicle centre")
    D = sc.side(sc.deck_path)
    ax.plot(D[:, 0], D[:, 1], color=_C_DECK, lw=0.8, ls=":", label="deck centre")
    _obstacle_circles_side(ax, sc)
    veh = [sc.side_bar(p, R[:, 2], VEHICLE_BAR_M) for p, R in zip(sc.veh_p, sc.veh_R)]
    deck = [sc.side_bar(p, R[:, 2], DECK_BAR_M) for p, R in zip(sc.deck_p, sc.deck_R)]
    ax.add_collection(LineCollection(veh, colors=_C_VEH, linewidths=2.2, gid=GID_VEHICLE,
                                     label=f"vehicle every {every_s:g} s"))
    # thrust axis ticks (short, along body z) so the tilt reads at a glance
    ticks = [np.vstack([sc.side(p)[0], sc.side(p + 0.06 * R[:, 2])[0]]) for p, R in zip(sc.veh_p, sc.veh_R)]
    ax.add_collection(LineCollection(ticks, colors=_C_VEH, linewidths=1.0))
    ax.add_collection(LineCollection(deck, colors=_C_DECK, linewidths=2.2, gid=GID_DECK,
                                     label=f"deck every {every_s:g} s"))
    ax.add_collection(LineCollection([sc.side_bar(sc.veh_p_final, sc.veh_R_final[:, 2], VEHICLE_BAR_M)],
                                     colors=_C_FINAL, linewidths=2.6, label="vehicle at t_f"))
    ax.add_collection(LineCollection([sc.side_bar(sc.deck_p_final, sc.deck_R_final[:, 2], DECK_BAR_M)],
                                     colors=_C_DECK, linewidths=1.2, linestyles="--", label="deck at t_f"))
    ax.set_xlabel(sc.side_label())
    ax.set_ylabel("z [m]")
    ax.set_title(_title("side view", traj, sc.scenario))
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.margins(0.08)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def _square(p, R, side) -> np.ndarray:
    h = 0.5 * side
    corners = [(h, h), (-h, h), (-h, -h), (h, -h), (h, h)]
    return np.array([p + a * R[:, 0] + b * R[:, 1] for a, b in corners])


def top_figure(sc: _Scene, every_s: float) -> Figure:
    traj = sc.traj
    fig = Figure(figsize=(7, 6.5))
    ax = fig.add_subplot(1, 1, 1)
    P = np.asarray(traj.position_m)
    ax.plot(P[:, 0], P[:, 1], color=_C_PATH, lw=1.3, label="vehicle centre")
    ax.plot(sc.deck_path[:, 0], sc.deck_path[:, 1], color=_C_DECK, lw=0.8, ls=":", label="deck centre")
    _obstacle_circles_top(ax, sc)
    h = 0.5 * VEHICLE_BAR_M
    arms_x = [np.array([p - h * R[:, 0], p + h * R[:, 0]])[:, :2] for p, R in zip(sc.veh_p, sc.veh_R)]
    arms_y = [np.array([p - h * R[:, 1], p + h * R[:, 1]])[:, :2] for p, R in zip(sc.veh_p, sc.veh_R)]
    ax.add_collection(LineCollection(arms_x, colors=_C_VEH, linewidths=2.2, gid=GID_VEHICLE,
                                     label=f"vehicle every {every_s:g} s (body x arm)"))
    ax.add_collection(LineCollection(arms_y, colors=_C_VEH, linewidths=1.0))
    squares = [_square(p, R, DECK_BAR_M)[:, :2] for p, R in zip(sc.deck_p, sc.deck_R)]
    ax.add_collection(LineCollection(squares, colors=_C_DECK, linewidths=1.2, alpha=0.7, gid=GID_DECK,
                                     label=f"deck every {every_s:g} s"))
    pf, Rf = sc.veh_p_final, sc.veh_R_final
    ax.add_collection(LineCollection([np.array([pf - h * Rf[:, 0], pf + h * Rf[:, 0]])[:, :2],
                                      np.array([pf - h * Rf[:, 1], pf + h * Rf[:, 1]])[:, :2]],
                                     colors=_C_FINAL, linewidths=2.6, label="vehicle at t_f"))
    ax.plot(P[0, 0], P[0, 1], "o", color=_C_PATH, ms=5, label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(_title("top view", traj, sc.scenario))
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.margins(0.08)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def inputs_figure(traj, scenario, t0_s: float = 0.0) -> Figure:
    veh = scenario.vehicle
    t = np.asarray(traj.t_s, dtype=float)
    fig = Figure(figsize=(11, 8.5))
    axes = fig.subplots(3, 2, sharex=True)
    ax = axes[0, 0]
    ax.plot(t, traj.thrust_n, color="tab:blue", label="T")
    for b in (veh.thrust_min_n, veh.thrust_max_n):
        ax.axhline(b, color="k", ls="--", lw=1.0)
    ax.set_ylabel("thrust T [N]")
    for k, (name, a) in enumerate(zip(("tau_x", "tau_y", "tau_z"), (axes[0, 1], axes[1, 0], axes[1, 1]))):
        a.plot(t, traj.torque_nm[:, k], color="tab:blue")
        lim = veh.torque_max_nm[k]
        a.axhline(lim, color="k", ls="--", lw=1.0)
        a.axhline(-lim, color="k", ls="--", lw=1.0)
        a.set_ylabel(f"torque {name} [N m]")
    ax = axes[2, 0]
    for k, (name, c) in enumerate(zip(("p", "q", "r"), ("tab:blue", "tab:orange", "tab:green"))):
        ax.plot(t, traj.body_rate_radps[:, k], color=c, label=name)
        if veh.body_rate_limit_radps is not None:
            lim = veh.body_rate_limit_radps[k]
            ax.axhline(lim, color=c, ls="--", lw=0.8)
            ax.axhline(-lim, color=c, ls="--", lw=0.8)
    ax.set_ylabel("body rates [rad/s]")
    ax.legend(loc="best", fontsize=8)
    ax = axes[2, 1]
    deck_eul = np.array([platform_state(scenario.platform, t0_s + tt).euler_rad for tt in t])
    for k, (name, c) in enumerate(zip(("roll", "pitch"), ("tab:blue", "tab:orange"))):
        ax.plot(t, traj.euler_rad[:, k], color=c, label=f"vehicle {name}")
        ax.plot(t, deck_eul[:, k], color=c, ls=":", label=f"deck {name}")
    ax.set_ylabel("attitude [rad]")
    ax.legend(loc="best", fontsize=8)
    for a in axes.flat:
        a.grid(True, alpha=0.3)
    for a in axes[2]:
        a.set_xlabel("t [s]")
    fig.suptitle(_title("inputs (dashed: bounds)", traj, scenario))
    fig.tight_layout()
    return fig


def plan_figures(traj, scenario, *, t0_s: float = 0.0, every_s: float = 0.15) -> dict[str, Figure]:
    """The three figures by kind ("side", "top", "inputs"), unsaved."""
    sc = _Scene(traj, scenario, t0_s, every_s)
    return {"side": side_figure(sc, every_s), "top": top_figure(sc, every_s),
            "inputs": inputs_figure(traj, scenario, t0_s)}


def write_plan_plots(traj, scenario, out_dir, *, t0_s: float = 0.0, every_s: float = 0.15,
                     prefix: str | None = None) -> list[Path]:
    """Write ``<prefix>-side.png``, ``<prefix>-top.png`` and ``<prefix>-inputs.png`` into out_dir.

    ``t0_s`` is the platform clock at the plan's start (deck pose at t is platform_state(t0_s + t)).
    Raises NotADirectoryError / FileExistsError (one-line message) if out_dir is not usable as a folder.
    """
    snapshot_times(traj, every_s)  # validate before touching the disk
    out = _prepare_dir(out_dir)
    prefix = scenario.name if prefix is None else prefix
    figs = plan_figures(traj, scenario, t0_s=t0_s, every_s=every_s)
    return [_save(fig, out / f"{prefix}-{kind}.png") for kind, fig in figs.items()]


def sweep_figure(rows) -> Figure:
    rows = sorted(rows, key=lambda r: r.segments)
    n = np.array([r.segments for r in rows], dtype=float)
    tf = np.array([r.t_f_s for r in rows], dtype=float)
    st = np.array([r.solve_time_s for r in rows], dtype=float)
    failed = ~np.isfinite(tf)
    fig = Figure(figsize=(8, 5))
    ax = fig.add_subplot(1, 1, 1)
    ax2 = ax.twinx()
    ok = ~failed
    # nan t_f breaks the solid line at a failed solve instead of bridging it
    l1 = ax.plot(n, tf, "-o", color="tab:blue", ms=4, label="time to land t_f")
    l2 = ax2.plot(n, st, "--s", color="tab:orange", ms=4, label="solve time")
    handles = l1 + l2
    if failed.any():
        l3 = ax2.plot(n[failed], st[failed], "x", color="tab:red", ms=10, mew=2.2,
                      label=f"failed solve ({int(failed.sum())})")
        for x in n[failed]:
            ax.axvline(x, color="tab:red", ls=":", lw=1.0)
        handles += l3
    ax.set_xlabel("number of samples N")
    ax.set_ylabel("t_f [s] (solid)")
    ax2.set_ylabel("solve time [s] (dashed)")
    ax.grid(True, alpha=0.3)
    ax2.legend(handles=handles, loc="best", fontsize=8)  # on the top axes, so no curve hides it
    if ok.any():
        i = int(np.nanargmin(np.where(ok, tf, np.nan)))
        ax.set_title(f"t_f and solve time against N (best t_f = {tf[i]:.3f} s at N = {int(n[i])})")
    else:
        ax.set_title("t_f and solve time against N (no solve succeeded)")
    fig.tight_layout()
    return fig


def write_sweep_plot(rows, out_path) -> Path:
    """The paper's Fig. 5 from sweep rows (segments, t_f_s (nan if failed), solve_time_s, status)."""
    rows = list(rows)
    if not rows:
        raise ValueError("write_sweep_plot: no rows to plot")
    path = _prepare_file(out_path)
    return _save(sweep_figure(rows), path)
