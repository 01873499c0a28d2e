"""The `rig` commands end to end (Typer's runner, dry run on the software rig)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from cli import rig_app

runner = CliRunner()


def _run(*args):
    return runner.invoke(rig_app, list(args), catch_exceptions=False)


def test_out_of_range_move_exits_2_before_opening_a_bus():
    # socketcan cannot open here: exit 2 (not 1) proves the limit check came first
    r = _run("move", "--roll", "25", "--interface", "socketcan")
    assert r.exit_code == 2
    assert "refused: roll 0.4363 rad (25.00 deg) is beyond deck.roll_max_rad" in r.output


@pytest.mark.parametrize("args, text", [
    (("move", "--interface", "kvaser"), "--interface: found 'kvaser'"),
    (("status", "--bitrate", "3"), "--bitrate: found 3"),
    (("move", "--scenario", "nope.toml"), "nope.toml: cannot read the file"),
    (("move", "--scenario", "scenarios/paper-fig6.toml", "--dry-run"), "heave above deck.heave_m max"),
    (("move", "--scenario", "scenarios/lab-deck.toml", "--heave", "0.1"), "expected either a pose or a scenario"),
    (("move", "--scenario", "scenarios/lab-deck.toml", "--duration", "2", "--fade", "3"), "--fade: found 3"),
    (("home", "--rig", "missing-rig.toml"), "missing-rig.toml: cannot read the file"),
])
def test_bad_input_is_one_line_exit_2(args, text):
    r = _run(*args)
    assert r.exit_code == 2, r.output
    assert text in r.output and "Traceback" not in r.output


def test_socketcan_missing_is_a_failed_run_exit_1():
    r = _run("status", "--interface", "socketcan", "--channel", "can0")
    assert r.exit_code == 1 and "cannot open CAN bus socketcan:can0" in r.output


def test_move_without_homing_in_dry_run_fails_with_the_reason():
    r = _run("move", "--dry-run", "--heave", "0.15")
    assert r.exit_code == 1 and "is not homed" in r.output


def test_status_and_stop_dry_run():
    r = _run("status", "--dry-run")
    assert r.exit_code == 0 and r.output.count("SWITCH ON") == 3
    r = _run("stop", "--dry-run")
    assert r.exit_code == 0 and "quick stop sent" in r.output


def test_move_pose_dry_run_logs_a_run_folder(tmp_path):
    r = _run("move", "--dry-run", "--home", "--heave", "0.16", "--roll", "5", "--pitch", "-4", "--log-dir", str(tmp_path))
    assert r.exit_code == 0, r.output
    assert "reached heave 0.1600 m, roll 5.0" in r.output
    (run,) = list(tmp_path.iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["run"]["completed"] is True
    assert abs(summary["run"]["measured"]["roll_rad"] - 0.0872665) < 0.003
    assert summary["messages"]["/rig/commanded"] >= 1 and summary["messages"]["/rig/measured"] >= 1
    assert summary["can_frames"] > 100 and (run / "rig.toml").is_file()
    lines = (run / "can.log").read_text().splitlines()
    assert any(" 201#" in ln for ln in lines) and any(" 181#" in ln for ln in lines)   # sent and received


def test_move_scenario_dry_run_reports_loop_and_tracking(tmp_path):
    r = _run("move", "--dry-run", "--home", "--scenario", "scenarios/lab-deck.toml", "--duration", "2.5",
             "--log-dir", str(tmp_path))
    assert r.exit_code == 0, r.output
    assert "loop: 250 periods" in r.output and "tracking" in r.output
    (run,) = list(tmp_path.iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["run"]["completed"] and summary["run"]["loop"]["periods"] == 250
    assert summary["messages"]["/rig/commanded"] == 251
    assert (run / "scenario.toml").is_file()
