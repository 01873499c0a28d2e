"""`land plan` and `land sweep` through Typer's runner: contracts, exit codes, one-line errors."""

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli import land_app
from planner.trajectory import CSV_HEADER

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
runner = CliRunner()


def run(*args):
    return runner.invoke(land_app, list(args))


def one_line_error(res, *needles):
    assert res.exit_code == 2, res.output
    lines = [l for l in res.output.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), res.output
    for n in needles:
        assert n in lines[0], lines[0]
    assert "Traceback" not in res.output


def test_plan_json_and_csv_contract(tmp_path):
    csv_path = tmp_path / "lab.csv"
    res = run("plan", "--scenario", str(SCENARIOS / "lab-deck.toml"), "--json", "--out", str(csv_path))
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output)
    for key in ("status", "t_f_s", "solve_time_s", "iterations", "segments", "max_violation", "min_obstacle_clearance_m"):
        assert key in summary
    assert summary["status"] == "solved" and summary["segments"] == 185
    assert summary["min_obstacle_clearance_m"] is None and summary["max_violation"] < 1e-5
    rows = csv_path.read_text().splitlines()
    assert rows[0].split(",") == CSV_HEADER and len(rows) == 186
    assert float(rows[-1].split(",")[0]) == pytest.approx(summary["t_f_s"])


def test_plan_table_with_obstacle(tmp_path):
    res = run("plan", "--scenario", str(SCENARIOS / "paper-fig7.toml"), "--segments", "60")
    assert res.exit_code == 0, res.output
    assert "t_f" in res.output and "min obstacle clearance" in res.output


@pytest.mark.parametrize("text, key", [
    ("[vehicle\n", "not valid TOML"),
    ('name = "x"\n', "vehicle"),
])
def test_plan_bad_scenario_files(tmp_path, text, key):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    one_line_error(run("plan", "--scenario", str(p)), str(p), key)


@pytest.mark.parametrize("old, new, key", [
    ("mass_kg = 0.71", "mass_kg = -1.0", "vehicle.mass_kg"),
    ("mass_kg = 0.71", "masskg = 0.71", "vehicle.masskg"),
    ("thrust_n = [1.0, 20.0]", "thrust_n = [1.0, 5.0]", "vehicle.thrust_n"),
    ("amplitude_m = 0.10", "amplitude_m = nan", "platform.heave[0].amplitude_m"),
    ("amplitude_m = 0.10", 'amplitude_m = "big"', "platform.heave[0].amplitude_m"),
])
def test_plan_bad_values_name_file_and_key(tmp_path, old, new, key):
    text = (SCENARIOS / "lab-deck.toml").read_text()
    assert old in text
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(old, new))
    one_line_error(run("plan", "--scenario", str(p)), str(p), key)


def test_plan_bad_options(tmp_path):
    one_line_error(run("plan", "--scenario", str(tmp_path / "none.toml")), "cannot read")
    one_line_error(run("plan", "--segments", "3"), "--segments")
    one_line_error(run("plan", "--starts", "4"), "--seed")
    one_line_error(run("plan", "--out", str(tmp_path)), "--out")
    (tmp_path / "f").write_text("")
    one_line_error(run("plan", "--plot", str(tmp_path / "f")), "--plot")
    one_line_error(run("sweep", "--segments", "20:10:5"), "--segments")
    one_line_error(run("sweep", "--segments", "abc"), "--segments")


def test_plan_infeasible_is_exit_1(tmp_path):
    # the deck is rolled 0.9 rad for good while the vehicle may roll 0.6 rad: no landing attitude exists
    text = (SCENARIOS / "lab-deck.toml").read_text().replace("euler_rad = [0.0, 0.0, 0.0]\n\n[[platform.heave]]",
                                                            "euler_rad = [0.9, 0.0, 0.0]\n\n[[platform.heave]]")
    assert "[0.9, 0.0, 0.0]" in text
    p = tmp_path / "fast.toml"
    p.write_text(text)
    res = run("plan", "--scenario", str(p), "--segments", "30")
    assert res.exit_code == 1, res.output
    # refused before any solve, in one line naming what is wrong and by how much
    assert len(res.output.strip().splitlines()) == 1, res.output
    assert "infeasible: the deck's attitude is beyond the vehicle's Euler limits" in res.output
    assert "roll 0.726 rad against a limit of 0.600" in res.output


def test_sweep_writes_csv_and_table(tmp_path):
    res = run("sweep", "--scenario", str(SCENARIOS / "lab-deck.toml"), "--segments", "20:40:20",
              "--out", str(tmp_path / "s.csv"), "--plot", str(tmp_path / "plots"))
    assert res.exit_code == 0, res.output
    lines = (tmp_path / "s.csv").read_text().splitlines()
    assert lines[0].startswith("segments,t_f_s") and [l.split(",")[0] for l in lines[1:]] == ["20", "40"]
    assert (tmp_path / "plots" / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sweep_plot_is_a_folder_as_in_plan_and_review(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    one_line_error(run("sweep", "--segments", "20:40:20", "--plot", str(tmp_path / "s.png")), "expected a folder")
    one_line_error(run("sweep", "--segments", "20:40:20", "--plot", str(f)), "--plot")
    assert not (tmp_path / "s.png").exists()


def test_plan_flyable_is_what_land_fly_plans(tmp_path):
    plain = run("plan", "--scenario", str(SCENARIOS / "lab-deck.toml"), "--segments", "60", "--json")
    fly = run("plan", "--scenario", str(SCENARIOS / "lab-deck.toml"), "--segments", "60", "--json", "--flyable")
    assert plain.exit_code == 0 and fly.exit_code == 0, fly.output
    a, b = json.loads(plain.output), json.loads(fly.output)
    assert a["status"] == b["status"] == "solved"
    assert b["t_f_s"] > a["t_f_s"] + 0.5        # flyability costs time (bench/RESULTS.md: 0.74 -> 1.8 s)
    assert b["max_violation"] < 1e-4            # re-checked against the flyable limits


def test_fly_bad_input_is_one_line(tmp_path):
    one_line_error(run("fly", "--scenario", str(tmp_path / "nope.toml"), "--dry-run", "--no-dashboard"), "nope.toml")
    f = tmp_path / "file"
    f.write_text("x")
    one_line_error(run("fly", "--dry-run", "--log-dir", str(f), "--no-dashboard"), "--log-dir")
    one_line_error(run("fly", "--no-dashboard"), "--mavlink")
    one_line_error(run("fly", "--dry-run", "--mavlink", "udpin:0.0.0.0:14550", "--no-dashboard"), "--dry-run")


def test_a_real_flights_endpoints_are_checked_before_anything_starts(tmp_path):
    base = ("fly", "--mavlink", "udpin:0.0.0.0:14550", "--no-dashboard")
    one_line_error(run(*base, "--natnet", "10.0.0.2:abc"), "--natnet 10.0.0.2:abc")
    key = tmp_path / "key"
    key.write_text("not a key")
    one_line_error(run(*base, "--natnet", "10.0.0.2", "--signing-key", str(key)), str(key))
    one_line_error(run(*base, "--natnet", "10.0.0.2", "--rig", str(tmp_path / "none.toml")), "none.toml")


def test_fly_prints_the_outcome_the_touchdown_and_the_loop():
    from types import SimpleNamespace

    from cli_render import fly_result_lines
    rep = SimpleNamespace(outcome="landed", touchdown={"position_error_m": 0.0017, "relative_velocity_mps": -0.0846,
                                                       "attitude_error_deg": 1.05},
                          loop={"period_ms_p50": 10.0, "period_ms_p99": 10.004, "period_ms_max": 12.5, "misses": 0})
    assert fly_result_lines(rep, None) == [
        "outcome: landed",
        "touchdown (mocap): 0.2 cm from the deck centre, -0.085 m/s along the normal, attitude 1.1 deg",
        "setpoint loop: period p50 10.00 ms, p99 10.00 ms, max 12.50 ms, deadline misses 0"]
    failed = SimpleNamespace(outcome="failsafe: mocap_stale", touchdown=None, loop={})
    assert fly_result_lines(failed, {"contacts": []}) == ["outcome: failsafe: mocap_stale"]


def test_fly_dry_run_prints_the_truths_contact_in_words():
    """The dry run's closing lines give the software vehicle's first contact as the mocap line gives
    the detector's (it printed the report's raw dict)."""
    import math

    from cli_render import truth_contact_line as _truth_contact_line
    c = {"t_s": 31.6, "surface": "deck", "position_error_plane_m": 0.0011, "relative_normal_speed_mps": -0.0669,
         "attitude_error_rad": math.radians(0.3), "tilt_error_rad": math.radians(0.28), "position_error_m": [0.0, 0.0, 0.0]}
    assert _truth_contact_line(c) == ("on the deck, 0.1 cm from its centre, -0.067 m/s along the normal, "
                                      "attitude 0.3 deg (tilt 0.3 deg)")


def test_fly_dashboard_renders_a_status():
    from rich.console import Console

    from cli_render import dashboard as _dashboard
    from gcs.flight import FlightStatus
    st = FlightStatus(t_s=12.5, phase="execute", mode="OFFBOARD", armed=True, p_world_m=(0.1, -0.2, 0.9),
                      deck_height_m=0.61, tracking_error_m=0.012, plans=3, next_event="touchdown in 0.84 s",
                      failsafe="mocap_stale: vehicle pose 0.250 s old (limit 0.2 s)")
    con = Console(record=True, width=120)
    con.print(_dashboard(st))
    text = con.export_text()
    for needle in ("land fly: execute", "OFFBOARD, armed", "+0.100 -0.200 +0.900 m", "0.610 m", "0.012 m",
                   "3 accepted", "touchdown in 0.84 s", "FAILSAFE", "mocap_stale"):
        assert needle in text, (needle, text)


def test_version_and_short_help_on_both_commands():
    from cli import rig_app
    for app in (land_app, rig_app):
        r = runner.invoke(app, ["--version"])
        assert r.exit_code == 0 and r.stdout.strip() == "landing-gcs 0.1.0", r.stdout
        r = runner.invoke(app, ["-h"])
        assert r.exit_code == 0 and "Usage" in r.stdout and "--version" in r.stdout, r.stdout
    r = runner.invoke(land_app, ["plan", "-h"])
    assert r.exit_code == 0 and "--scenario" in r.stdout
    assert "--install-completion" in runner.invoke(land_app, ["--help"]).stdout
