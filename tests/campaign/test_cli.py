"""land campaign through the CLI in-process with the engine's task= hook (fake rows, no planning):
--json prints the summary alone on stdout, a terminal gets a progress bar, a pipe one line a case."""

from __future__ import annotations

import functools
import io
import json

import pytest
from rich.console import Console
from typer.testing import CliRunner

import cli
import cli_render
from campaign import engine
from tests.campaign.fake_cases import SPEC as FAKE, fake_task

SPEC = f"""name = "fake"
scenarios = ["lab-deck"]
count = 5
seed = {FAKE["seed"]}
[vary]
deck_phase = {{uniform = [0.0, 1.0]}}
mass_scale = {{uniform = [0.9, 1.1]}}
"""


@pytest.fixture
def fake_engine(monkeypatch):
    monkeypatch.setattr(engine, "run_campaign", functools.partial(engine.run_campaign, task=fake_task))


def _run(tmp_path, *args):
    spec = tmp_path / "fake.toml"
    spec.write_text(SPEC)
    return CliRunner().invoke(cli.land_app, ["campaign", str(spec), "--workers", "1", "--out", str(tmp_path / "out"), *args])


def test_json_prints_one_object_with_the_counts(tmp_path, fake_engine):
    r = _run(tmp_path, "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)            # stdout is the JSON object alone
    rows = engine.read_results(tmp_path / "out" / "results.jsonl")
    assert s["cases"] == 5 and s["ran"] == 5 and s["landed"] == sum(x["outcome"] == "landed" for x in rows)
    assert s["success_rate"] == s["landed"] / 5 and s["failures"]["plan_not_solved"] == 1
    assert s == json.loads((tmp_path / "out" / "summary.json").read_text())
    assert "case " not in r.stderr      # no progress with --json
    r = _run(tmp_path, "--count", "7", "--resume", "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["ran"] == 2 and json.loads(r.stdout)["cases"] == 7


def test_a_pipe_gets_one_line_a_case_and_the_table_names_the_report(tmp_path, fake_engine):
    r = _run(tmp_path)
    assert r.exit_code == 0, r.output
    lines = [x for x in r.stderr.splitlines() if x.startswith("case ")]
    assert len(lines) == 5 and "[5/5, " in r.stderr and "cases/min" in lines[-1] and "0:00 left" in lines[-1]
    assert "case 4: plan_not_solved (IPOPT after 1.0 s)" in r.stderr
    assert f"report: {tmp_path / 'out' / 'report.html'}" in r.stdout.replace("\n", "")
    assert "median / p95 / max" in r.stdout


def test_a_terminal_gets_a_progress_bar_and_the_cases_outside_the_aims(tmp_path, fake_engine, monkeypatch):
    buf = io.StringIO()
    monkeypatch.setattr(cli, "err", Console(file=buf, force_terminal=True, width=150, emoji=False))
    r = _run(tmp_path)
    assert r.exit_code == 0, r.output
    text = buf.getvalue()
    assert "5/5" in text and "cases/min" in text and "0:00 left" in text and "━" in text
    assert "case 4: plan_not_solved" in text
    rows = engine.read_results(tmp_path / "out" / "results.jsonl")
    for x in rows:
        assert (f"case {x['case']}: " in text) == (x["outcome"] != "landed")


def test_duration_and_the_progress_columns():
    assert [cli_render.duration(x) for x in (0, 59.6, 61, 3600, 3725, -3)] == ["0:00", "1:00", "1:01", "1:00:00",
                                                                               "1:02:05", "0:00"]
    buf = io.StringIO()
    bar = cli_render.campaign_progress(Console(file=buf, force_terminal=True, width=150))
    with bar:
        t = bar.add_task("cases", total=8, rate="", left="")
        bar.update(t, completed=3, rate="2.0 cases/min", left="2:30 left")
    assert "3/8" in buf.getvalue() and "2.0 cases/min" in buf.getvalue() and "2:30 left" in buf.getvalue()


def test_review_opens_one_case_of_a_campaign_folder(tmp_path, fake_engine):
    assert _run(tmp_path, "--json").exit_code == 0
    out = tmp_path / "out"
    rows = engine.read_results(out / "results.jsonl")
    r = CliRunner().invoke(cli.land_app, ["review", str(out), "--case", "2", "--json"])
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    assert got == next(x for x in rows if x["case"] == 2) and len(got["trajectory"]["t_s"]) > 10
    r = CliRunner().invoke(cli.land_app, ["review", str(out), "--case", "2", "--plot", str(tmp_path / "p")])
    assert r.exit_code == 0, r.output
    assert "campaign case 2" in r.stdout and (tmp_path / "p" / "case-2.png").read_bytes().startswith(b"\x89PNG")
    # case 4 has no plan: its record, no plot
    r = CliRunner().invoke(cli.land_app, ["review", str(out), "--case", "4", "--plot", str(tmp_path / "p")])
    assert r.exit_code == 0 and "plan_not_solved" in r.stdout and "no trajectory" in r.stdout
    assert not (tmp_path / "p" / "case-4.png").exists()


@pytest.mark.parametrize("args, words", [
    (["--case", "7"], "--case 7: not in"),
    (["--case", "-1"], "--case -1: expected a case number"),
    ([], "is a campaign's folder (results.jsonl); expected --case N"),
])
def test_review_of_a_campaign_case_that_is_not_there_is_one_line_and_exit_2(tmp_path, fake_engine, args, words):
    assert _run(tmp_path, "--json").exit_code == 0
    r = CliRunner().invoke(cli.land_app, ["review", str(tmp_path / "out"), *args])
    assert r.exit_code == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.output


def test_review_case_of_a_folder_without_results_is_one_line_and_exit_2(tmp_path):
    r = CliRunner().invoke(cli.land_app, ["review", str(tmp_path), "--case", "0"])
    assert r.exit_code == 2 and "has no results.jsonl" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_spot_check_line_puts_the_closed_loops_touchdown_beside_the_dry_runs():
    line = cli_render.spot_check_line({
        "case": 3, "closed_loop_outcome": "landed", "closed_loop_touchdown_position_error_m": 0.012,
        "closed_loop_touchdown_relative_velocity_mps": -0.1, "closed_loop_touchdown_attitude_error_deg": 1.25,
        "dry_run_outcome": "no_touchdown", "dry_run_flight_outcome": "failsafe_mocap_lost"})
    assert line == ("spot check case 3: closed loop landed (1.2 cm, -0.100 m/s, 1.2 deg); "
                    "dry run no_touchdown (no touchdown; the flight: failsafe_mocap_lost)")
