"""Plan plots (side/top/inputs, like the paper's Fig. 6-9) and the sweep plot (Fig. 5)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from flightlog import plan_plots as pp
from planner.scenario import load_scenario
from planner.trajectory import Trajectory

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "paper-fig7.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _descent(n: int = 40, t_f: float = 0.8, p0=(0.0, 0.0, 2.0)) -> Trajectory:
    """A smooth descent from (0, 0, 2) to (1, 1, 0.2) with a gentle tilt; numbers only need to be plausible."""
    t = np.linspace(0.0, t_f, n)
    s = t / t_f
    blend = 3 * s**2 - 2 * s**3
    dblend = (6 * s - 6 * s**2) / t_f
    ddblend = (6 - 12 * s) / t_f**2
    p0, p1 = np.array(p0, dtype=float), np.array([1.0, 1.0, 0.2])
    pos = p0 + blend[:, None] * (p1 - p0)
    vel = dblend[:, None] * (p1 - p0)
    acc = ddblend[:, None] * (p1 - p0)
    eul = np.column_stack([-0.4 * np.sin(np.pi * s), 0.4 * np.sin(np.pi * s), np.zeros(n)])
    rates = np.gradient(eul, t, axis=0)
    thrust = 0.5 * 9.81 + 5.0 * np.cos(np.pi * s)
    torque = np.column_stack([2.0 * np.sin(2 * np.pi * s), -2.0 * np.sin(2 * np.pi * s), 0.1 * s])
    return Trajectory(t, pos, vel, acc, eul, rates, thrust, torque)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIO)


def _check_png(path: Path, min_w: int = 400, min_h: int = 300):
    assert path.is_file()
    assert path.read_bytes()[:8] == PNG_MAGIC
    img = mpimg.imread(path)
    h, w = img.shape[:2]
    assert w >= min_w and h >= min_h and w <= 4000 and h <= 4000
    # not blank: some pixels differ clearly from the background
    assert float(np.std(img[..., :3])) > 0.02


@pytest.mark.parametrize("t_f,every", [(0.8, 0.15), (0.75, 0.15), (0.6, 0.2), (0.1, 0.15), (1.0, 0.25)])
def test_snapshot_times_closed_form(t_f, every):
    tr = _descent(12, t_f)
    ts = pp.snapshot_times(tr, every)
    assert len(ts) == math.floor(t_f / every + 1e-9) + 1
    assert ts[0] == 0.0 and ts[-1] <= t_f + 1e-12
    np.testing.assert_allclose(np.diff(ts), every)


@pytest.mark.parametrize("bad", [0.0, -0.1, float("nan"), float("inf")])
def test_snapshot_times_rejects_bad_interval(bad):
    with pytest.raises(ValueError, match="every_s"):
        pp.snapshot_times(_descent(), bad)


def test_write_plan_plots_files(tmp_path, scenario):
    tr = _descent()
    out = tmp_path / "plots" / "nested"  # created on demand
    paths = pp.write_plan_plots(tr, scenario, out)
    assert [p.name for p in paths] == [f"{scenario.name}-side.png", f"{scenario.name}-top.png",
                                       f"{scenario.name}-inputs.png"]
    for p in paths:
        assert p.parent == out
        _check_png(p)
    named = pp.write_plan_plots(tr, scenario, out, prefix="run7", every_s=0.2, t0_s=1.0)
    assert [p.name for p in named] == ["run7-side.png", "run7-top.png", "run7-inputs.png"]


def test_marker_counts_and_labels(scenario):
    tr = _descent(40, 0.8)
    every = 0.15
    expected = math.floor(tr.t_f_s / every) + 1
    figs = pp.plan_figures(tr, scenario, every_s=every)
    for kind in ("side", "top"):
        ax = figs[kind].axes[0]
        by_gid = {c.get_gid(): c for c in ax.collections if c.get_gid()}
        assert len(by_gid[pp.GID_VEHICLE].get_segments()) == expected
        assert len(by_gid[pp.GID_DECK].get_segments()) == expected
        assert "t_f = 0.800 s" in ax.get_title()
        assert "[m]" in ax.get_xlabel() and "[m]" in ax.get_ylabel()
        assert ax.get_aspect() == 1.0
        assert len(ax.patches) >= 1  # the obstacle keep-out circle
    # side-view vehicle bars are 0.2 m long, deck bars 0.4 m (bars lie in the view plane)
    side = figs["side"].axes[0]
    by_gid = {c.get_gid(): c for c in side.collections if c.get_gid()}
    for gid, length in ((pp.GID_VEHICLE, pp.VEHICLE_BAR_M), (pp.GID_DECK, pp.DECK_BAR_M)):
        for seg in by_gid[gid].get_segments():
            assert np.linalg.norm(seg[1] - seg[0]) == pytest.approx(length)
    inputs = figs["inputs"]
    assert "t_f = 0.800 s" in inputs._suptitle.get_text()
    ylabels = [a.get_ylabel() for a in inputs.axes]
    assert any("thrust" in y and "[N]" in y for y in ylabels)
    assert sum("torque" in y and "[N m]" in y for y in ylabels) == 3
    assert any("body rates" in y and "[rad/s]" in y for y in ylabels)
    # bounds as dashed horizontal lines: thrust min/max, +-tau_max on each torque axis
    thrust_ax = next(a for a in inputs.axes if "thrust" in a.get_ylabel())
    dashed = sorted(ln.get_ydata()[0] for ln in thrust_ax.lines if ln.get_linestyle() == "--")
    assert dashed == [scenario.vehicle.thrust_min_n, scenario.vehicle.thrust_max_n]


def test_side_bar_is_perpendicular_to_thrust_axis(scenario):
    tr = _descent()
    sc = pp._Scene(tr, scenario, 0.0, 0.15)
    for p, R in zip(sc.veh_p, sc.veh_R):
        seg = sc.side_bar(p, R[:, 2], pp.VEHICLE_BAR_M)
        thrust_in_view = sc.side(p + R[:, 2])[0] - sc.side(p)[0]
        assert np.allclose((seg[0] + seg[1]) / 2, sc.side(p)[0])  # centred on the vehicle
        assert abs((seg[1] - seg[0]) @ thrust_in_view) < 1e-9  # perpendicular to the thrust axis in the view


def test_side_view_axis(scenario):
    # start -> deck diagonal: the side view's abscissa is the distance along it
    sc = pp._Scene(_descent(), scenario, 0.0, 0.15)
    np.testing.assert_allclose(sc.u, [math.sqrt(0.5), math.sqrt(0.5), 0.0])
    assert sc.side([1.0, 1.0, 0.3])[0] == pytest.approx([math.sqrt(2.0), 0.3])
    # straight down onto the deck: plain x
    sc = pp._Scene(_descent(p0=(1.0, 1.0, 2.0)), scenario, 0.0, 0.15)
    assert sc.side_label() == "x [m]"
    # t0_s moves the deck along its motion (heave 1 m sin(t))
    a = pp._Scene(_descent(), scenario, 0.0, 0.15).deck_p[0]
    b = pp._Scene(_descent(), scenario, math.pi / 2, 0.15).deck_p[0]
    assert a[2] == pytest.approx(0.0) and b[2] == pytest.approx(1.0)


def test_no_pyplot_state_left(tmp_path, scenario):
    import matplotlib.pyplot as plt
    before = plt.get_fignums()
    pp.write_plan_plots(_descent(), scenario, tmp_path)
    pp.write_sweep_plot([_Row(20, 0.8, 0.1, "solved")], tmp_path / "s.png")
    assert plt.get_fignums() == before


@dataclass
class _Row:
    segments: int
    t_f_s: float
    solve_time_s: float
    status: str


def test_write_sweep_plot_with_failed_row(tmp_path):
    rows = [_Row(20, 0.82, 0.05, "solved"), _Row(60, 0.77, 0.2, "solved"),
            _Row(100, float("nan"), 0.9, "not solved: IPOPT Maximum_Iterations_Exceeded"),
            _Row(140, 0.751, 0.6, "solved")]
    out = pp.write_sweep_plot(rows, tmp_path / "sub" / "sweep.png")
    assert out == tmp_path / "sub" / "sweep.png"
    _check_png(out)
    fig = pp.sweep_figure(rows)
    ax, ax2 = fig.axes
    labels = [ln.get_label() for ln in list(ax.lines) + list(ax2.lines)]
    assert any(lab.startswith("failed solve (1)") for lab in labels)
    tf_line = next(ln for ln in ax.lines if ln.get_label().startswith("time to land"))
    assert tf_line.get_linestyle() == "-" and list(tf_line.get_xdata()) == [20, 60, 100, 140]
    assert np.isnan(tf_line.get_ydata()[2])  # the solid line is broken at the failed solve
    st_line = next(ln for ln in ax2.lines if ln.get_label() == "solve time")
    assert st_line.get_linestyle() == "--" and len(st_line.get_xdata()) == 4
    assert "N" in ax.get_xlabel() and "[s]" in ax.get_ylabel() and "[s]" in ax2.get_ylabel()


def test_write_sweep_plot_all_failed(tmp_path):
    out = pp.write_sweep_plot([_Row(20, float("nan"), 0.1, "not solved")], tmp_path / "f.png")
    _check_png(out)


def test_out_dir_is_a_file(tmp_path, scenario):
    f = tmp_path / "not-a-dir"
    f.write_text("x")
    with pytest.raises((NotADirectoryError, FileExistsError)) as exc:
        pp.write_plan_plots(_descent(), scenario, f)
    msg = str(exc.value)
    assert str(f) in msg and "\n" not in msg and "folder" in msg
    # a folder under a regular file cannot be created either
    with pytest.raises((NotADirectoryError, FileExistsError)) as exc:
        pp.write_plan_plots(_descent(), scenario, f / "sub")
    assert str(f / "sub") in str(exc.value) and "\n" not in str(exc.value)
    # and a sweep PNG whose folder is a file
    with pytest.raises((NotADirectoryError, FileExistsError)):
        pp.write_sweep_plot([_Row(20, 0.8, 0.1, "solved")], f / "sweep.png")
    assert f.read_text() == "x"
