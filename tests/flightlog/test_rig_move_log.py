"""`land review` on a real `rig move --dry-run` log (the rig's own code, emulated drives on a virtual CAN bus)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightlog import topics as T
from flightlog.metrics import ReviewParams
from flightlog.review import review_run

ROOT = Path(__file__).resolve().parents[2]
RIG = Path(sys.executable).with_name("rig")


def test_review_of_a_rig_move_dry_run_agrees_with_the_rigs_own_tracking(tmp_path):
    # the dry run's rig and emulated drives share one lockstep clock: a loaded machine cannot make
    # the drives' heartbeats late, so the rig's watchdog has no cause to stop it
    out = tmp_path / "logs"
    r = subprocess.run([str(RIG), "move", "--dry-run", "--home", "--scenario", str(ROOT / "scenarios/lab-deck.toml"),
                        "--duration", "2", "--fade", "0.6", "--log-dir", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    (run_dir,) = [p for p in out.iterdir() if p.is_dir()]
    from tests.flightlog.test_schemas import validate_run
    counts, bad = validate_run(run_dir)
    assert not bad and counts.get("/rig/drive", 0) >= 6, (bad, counts)
    rv = review_run(run_dir)
    m = rv.metrics
    c = rv.data.rig_commanded
    cmd_heave, cmd_roll, cmd_pitch = c.heave_m, np.degrees(c.roll_rad), np.degrees(c.pitch_rad)
    assert rv.warnings == [] and m["run_kind"] == "rig" and m["outcome"] == "done" and not m["truncated"]
    assert m["can_frames"] == rv.run.summary["can_frames"] > 0
    own = rv.run.summary["run"]
    # the control period of the rig's absolute-deadline schedule (rigs/lab-rig.toml): review's tick is
    # the median commanded period, which is that; 1 / the mean rate is not under load (late ticks
    # lengthen the mean: 10.1 ms against 10.0, seen in CI)
    from rig.config import default_rig_path, load_rig
    tick_s = load_rig(default_rig_path()).timing.control_period_s
    # The rig compares each measured pose with the previous period's command (its CSP pipeline).
    # With that one-tick delay given, review's error is the rig's own RMS, to rounding:
    fixed = review_run(run_dir, params=ReviewParams(rig_lag_ticks=1)).metrics
    assert fixed["rig_lag_s"] == pytest.approx(tick_s, rel=0.01)
    rms = own["tracking"]["rms"]
    assert fixed["rig_heave_rms_error_lagged_m"] == pytest.approx(rms["heave_m"], rel=1e-9)
    assert fixed["rig_roll_rms_error_lagged_deg"] == pytest.approx(math.degrees(rms["roll_rad"]), rel=1e-9)
    assert fixed["rig_pitch_rms_error_lagged_deg"] == pytest.approx(math.degrees(rms["pitch_rad"]), rel=1e-9)
    # Searched, the delay is whole ticks, at least the pipeline's one (a loaded machine can make the
    # emulated drives a tick later), and fits at least as well as the one-tick pairing.
    n = round(m["rig_lag_s"] / tick_s)
    assert n >= 1 and m["rig_lag_s"] == pytest.approx(n * tick_s, rel=0.01)
    cost = lambda mm: sum((mm[k] / s) ** 2 for k, s in (  # noqa: E731 - the search's objective
        ("rig_heave_rms_error_lagged_m", np.nanstd(cmd_heave)), ("rig_roll_rms_error_lagged_deg", np.nanstd(cmd_roll)),
        ("rig_pitch_rms_error_lagged_deg", np.nanstd(cmd_pitch))))
    assert cost(m) <= cost(fixed) * (1 + 1e-12)
    # without removing the delay the error is far larger: the deck moves ~ v * 10 ms per period
    assert m["rig_heave_rms_error_m"] > 5 * m["rig_heave_rms_error_lagged_m"]
    assert m["rig_drive_faults"] == 0
    assert json.loads((run_dir / T.SUMMARY_FILE).read_text())["closed"] is True
