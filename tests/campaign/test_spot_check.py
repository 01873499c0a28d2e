"""land campaign --spot-check: the first K cases flown again as full lockstep dry runs (sockets, the
flight's processes), their outcome and touchdown recorded beside the closed loop's."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

import cli
from campaign.case import judge
from campaign.engine import read_results
from campaign.spec import campaigns_dir
from campaign.spot_check import SPOT_CHECKS, dry_run_mocap, read_spot_checks, spot_check_table

LAB = str(campaigns_dir() / "lab-deck.toml")


@pytest.mark.parametrize("args, words", [
    (["--count", "2", "--spot-check", "3"], "--spot-check 3: expected a whole number of cases from 0 to 2"),
    (["--count", "2", "--spot-check", "-1"], "--spot-check -1: expected"),
])
def test_a_bad_spot_check_count_is_one_line_and_exit_2(tmp_path, args, words):
    r = CliRunner().invoke(cli.land_app, ["campaign", LAB, "--out", str(tmp_path / "out"), *args])
    assert r.exit_code == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()          # refused before anything ran


def test_the_dry_runs_mocap_is_the_cases():
    from campaign.spec import campaign_from_dict, case_spec
    spec = campaign_from_dict({"name": "t", "scenarios": ["lab-deck"], "count": 1, "seed": 4,
                               "vary": {"mocap_position_noise_m": 0.002, "mocap_angle_noise_deg": 0.5,
                                        "mocap_delay_s": 0.02}})
    c = case_spec(spec, 0)
    m = dry_run_mocap(c)
    assert (m.position_noise_m, m.latency_s) == (0.002, 0.02) and m.angle_noise_rad == pytest.approx(math.radians(0.5))
    assert m.seed == c.inputs.flight_seed % 2 ** 32


def test_the_spot_check_table_puts_the_closed_loops_figures_beside_the_last_dry_run():
    rows = [{"case": 0, "outcome": "landed", "touchdown_position_error_m": 0.01}, {"case": 1, "outcome": "no_touchdown"}]
    spot = [{"case": 1, "dry_run_outcome": "error"}, {"case": 0, "dry_run_outcome": "outside_aims"},
            {"case": 1, "dry_run_outcome": "landed"}]
    t = spot_check_table(spot, rows)
    assert [x["case"] for x in t] == [0, 1] and t[1]["dry_run_outcome"] == "landed"
    assert t[0]["closed_loop_outcome"] == "landed" and t[0]["closed_loop_touchdown_position_error_m"] == 0.01
    assert t[1]["closed_loop_touchdown_position_error_m"] is None


def test_one_case_spot_checked_as_a_full_dry_run(tmp_path):
    # one real case (plan, closed loop) on one worker, then the same case as `land fly --dry-run`
    out = tmp_path / "out"
    r = CliRunner().invoke(cli.land_app, ["campaign", LAB, "--count", "1", "--workers", "1", "--out", str(out),
                                          "--spot-check", "1", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    row = read_results(out / "results.jsonl")[0]
    (spot,) = read_spot_checks(out / SPOT_CHECKS)
    assert s["spot_checks_ran"] == 1 and len(s["spot_checks"]) == 1
    got = s["spot_checks"][0]
    assert got == {**{f"closed_loop_{k}": row.get(k) for k in ("outcome", "reason", "touchdown_position_error_m",
                                                                "touchdown_relative_velocity_mps",
                                                                "touchdown_attitude_error_deg", "time_to_land_s")},
                   **spot}
    # the dry run flew: its own log folder (the flight's recorder), a plan, a touchdown judged on the
    # software vehicle's truth as the closed loop's is
    assert spot["case"] == 0 and spot["dry_run_plans"] >= 1 and Path(spot["dry_run_run_dir"]).is_dir()
    assert Path(spot["dry_run_run_dir"]).parent == out / "spot-checks"
    assert spot["dry_run_touchdown_surface"] == "deck", spot
    judged = judge("deck", spot["dry_run_touchdown_position_error_m"], spot["dry_run_touchdown_relative_velocity_mps"],
                   spot["dry_run_touchdown_attitude_error_deg"])
    assert (spot["dry_run_outcome"], spot["dry_run_reason"]) == judged[:2]
    assert 0.0 <= spot["dry_run_touchdown_position_error_m"] < 0.2 and spot["dry_run_touchdown_relative_velocity_mps"] < 0.0
    doc = (out / "report.html").read_text(encoding="utf-8")
    assert "Spot checks: full dry runs" in doc and spot["dry_run_run_dir"] in doc
    # resumed: nothing left, neither a case nor a spot check; the table is still there
    r = CliRunner().invoke(cli.land_app, ["campaign", LAB, "--count", "1", "--out", str(out), "--resume",
                                          "--spot-check", "1", "--json"])
    assert r.exit_code == 0, r.output
    s2 = json.loads(r.stdout)
    assert s2["ran"] == 0 and s2["spot_checks_ran"] == 0 and s2["spot_checks"] == s["spot_checks"]
    assert len(read_spot_checks(out / SPOT_CHECKS)) == 1
