"""Campaigns on a two-worker LocalCluster (127.0.0.1, no dashboard): end to end through the CLI,
--resume, and a worker that dies mid-case. Cases are lab-deck at N = 40 and deck phases that
solve in about a second; each run is bounded by a subprocess timeout or the cases' CPU bounds."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from pathlib import Path

from campaign.engine import read_results, run_campaign
from campaign.spec import load_campaign

SPEC = """name = "tiny"
scenarios = ["lab-deck"]
count = 3
seed = 5
[vary]
deck_phase = {grid = [0.0, 0.3, 0.4, 0.1]}
mass_scale = {uniform = [0.95, 1.05]}
planner_segments = 40
"""


def _land(*args, timeout_s=400):
    land = Path(sys.executable).with_name("land")
    return subprocess.run([str(land), *args], capture_output=True, text=True, timeout=timeout_s)


def test_a_tiny_campaign_end_to_end_then_resume_runs_only_the_missing_cases(tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    r = _land("campaign", str(spec), "--workers", "2", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    s = json.loads(r.stdout)
    lines = (out / "results.jsonl").read_text().splitlines()
    rows = [json.loads(x) for x in lines]
    assert sorted(x["case"] for x in rows) == [0, 1, 2]
    assert s == json.loads((out / "summary.json").read_text())
    assert s["cases"] == 3 and s["ran"] == 3
    assert s["landed"] == sum(x["outcome"] == "landed" for x in rows)
    assert s["success_rate"] == s["landed"] / 3
    for x in rows:
        assert x["scenario"] == "lab-deck" and x["planner_segments"] == 40
        assert x["outcome"] in ("landed", "outside_aims", "plan_not_solved", "no_touchdown", "missed_deck")
        if x["touchdown_surface"] == "deck":
            assert 0 <= x["touchdown_position_error_m"] < 0.4 and x["time_to_land_s"] > 0
    # the same spec again without --resume: refused, nothing touched
    r = _land("campaign", str(spec), "--workers", "2", "--out", str(out))
    assert r.returncode == 2 and "--resume" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    # one more case: only case 3 runs
    r = _land("campaign", str(spec), "--count", "4", "--workers", "2", "--out", str(out), "--resume", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    rows = read_results(out / "results.jsonl")
    assert s["ran"] == 1 and s["cases"] == 4 and sorted(x["case"] for x in rows) == [0, 1, 2, 3]
    # the same case inputs as a fresh run would have drawn
    assert rows[3]["deck_phase"] == 0.1
    # nothing left: no cluster, ran 0
    r = _land("campaign", str(spec), "--count", "4", "--out", str(out), "--resume", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["ran"] == 0
    # another spec into the same folder: refused
    spec.write_text(SPEC.replace("seed = 5", "seed = 6"))
    r = _land("campaign", str(spec), "--out", str(out), "--resume")
    assert r.returncode == 2 and "another spec" in r.stderr


def _dies_once(case, marker: str):
    """Test-only task: the worker running case 1 exits hard the first time (a killed worker)."""
    from campaign.case import run_case
    if case.inputs.index == 1 and not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return run_case(case).row()


def test_a_worker_that_dies_has_its_case_retried_and_every_case_is_recorded_once(tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text(SPEC)
    marker = tmp_path / "died"
    run = run_campaign(load_campaign(spec), tmp_path / "out", workers=2,
                       task=functools.partial(_dies_once, marker=str(marker)))
    assert marker.exists()
    rows = read_results(tmp_path / "out" / "results.jsonl")
    assert sorted(x["case"] for x in rows) == [0, 1, 2]
    assert all(x["outcome"] != "error" for x in rows), rows
    assert run.ran == 3 and run.summary["cases"] == 3


def _table_rows(out: Path) -> tuple[list[dict], list[dict]]:
    import csv

    import pyarrow.parquet as pq
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        return pq.read_table(out / "results.parquet").to_pylist(), list(csv.DictReader(fh))


def test_a_resumed_run_rewrites_parquet_and_csv_with_every_case_exactly_once(tmp_path):
    from campaign.results import FIRST
    from campaign.spec import campaign_from_dict
    from tests.campaign.fake_cases import SPEC as FAKE, fake_task

    spec, out = campaign_from_dict(FAKE), tmp_path / "out"
    run = run_campaign(spec, out, count=5, workers=1, task=fake_task)
    pq_rows, csv_rows = _table_rows(out)
    assert run.ran == 5 and [r["case"] for r in pq_rows] == [0, 1, 2, 3, 4] and len(csv_rows) == 5
    # a case recorded twice (killed between its line and the next run's start): still once in the tables
    with open(out / "results.jsonl", "a", encoding="utf-8") as fh:
        fh.write((out / "results.jsonl").read_text().splitlines()[2] + "\n")
    run = run_campaign(spec, out, count=8, workers=1, task=fake_task, resume=True)
    assert run.ran == 3 and run.summary["cases"] == 8
    pq_rows, csv_rows = _table_rows(out)
    jsonl = {r["case"]: r for r in read_results(out / "results.jsonl")}
    assert len(read_results(out / "results.jsonl")) == 9 and sorted(jsonl) == list(range(8))
    assert [r["case"] for r in pq_rows] == list(range(8)) and [int(r["case"]) for r in csv_rows] == list(range(8))
    assert list(pq_rows[0])[:5] == list(FIRST) and list(csv_rows[0])[:5] == list(FIRST)
    for p, c in zip(pq_rows, csv_rows):
        # every key of the record a column but its trajectory (results.jsonl only)
        want = {k: v for k, v in jsonl[p["case"]].items() if k != "trajectory"}
        assert "trajectory" not in p and {k: p[k] for k in want} == want
        assert c["outcome"] == want["outcome"] and c["mass_scale"] == repr(want["mass_scale"])
    assert run.summary["landed"] == sum(r["outcome"] == "landed" for r in pq_rows)
    assert all((out / n).stat().st_size > 0 for n in ("report.html", "success_by_deck_phase.png", "touchdown_errors.png"))
    assert not [p.name for p in out.iterdir() if "tmp" in p.name]
