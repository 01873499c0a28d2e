"""`land identify` as a user runs it, on the synthetic landing (0.71 kg; its thrust is sent
normalised by 20 N): the installed entry point in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from planner.scenario import load_scenario

LAND = Path(sys.executable).with_name("land")
ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "planner" / "scenarios" / "lab-deck.toml"


def land(*args):
    return subprocess.run([str(LAND), "identify", *map(str, args)], capture_output=True, text=True, timeout=120, cwd=ROOT)


def test_given_the_thrust_the_mass_is_found_and_written_into_a_scenario(flight, tmp_path):
    run_dir, _ = flight
    out = tmp_path / "mine.toml"
    r = land(run_dir, "--thrust-max-n", 20, "--scenario", SCENARIO, "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    fit = json.loads(r.stdout)
    assert fit["mass_kg"] == pytest.approx(0.71, rel=0.03)
    assert fit["hover_thrust_norm"] == pytest.approx(0.71 * 9.81 / 20.0, rel=0.03)
    sc = load_scenario(out)
    assert sc.vehicle.mass_kg == pytest.approx(fit["mass_kg"], rel=1e-5) and sc.vehicle.thrust_max_n == 20.0
    # the rest of the file as it was
    a, b = tomllib.loads(SCENARIO.read_text()), tomllib.loads(out.read_text())
    assert {k: v for k, v in a.items() if k != "vehicle"} == {k: v for k, v in b.items() if k != "vehicle"}
    assert {k for k in a["vehicle"] if a["vehicle"][k] != b["vehicle"][k]} == {"mass_kg"}


def test_given_the_mass_the_thrust_is_found(flight):
    r = land(flight[0], "--mass-kg", 0.71)
    assert r.returncode == 0, r.stderr
    assert "maximum thrust 19.9" in r.stdout or "maximum thrust 20" in r.stdout, r.stdout


@pytest.mark.parametrize("args, words", [
    ((), "give exactly one of --mass-kg"),
    (("--mass-kg", 1, "--thrust-max-n", 20), "give exactly one of --mass-kg"),
    (("--mass-kg", -1), "--mass-kg -1: expected a positive number"),
    (("--mass-kg", 1, "--out", "x.toml"), "--out writes a scenario"),
])
def test_bad_input_is_one_line_and_exit_2(flight, args, words):
    r = land(flight[0], *args)
    assert r.returncode == 2 and r.stdout == "" and words in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_a_folder_that_is_not_a_run_is_one_line(tmp_path):
    r = land(tmp_path, "--mass-kg", 1)
    assert r.returncode == 2 and "not a run folder" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_vehicle_the_scenario_cannot_take_writes_nothing(flight, tmp_path):
    """0.02 kg given: about 0.6 N at full thrust, below the scenario's 1 N minimum: the scenario
    check refuses it and no file is left."""
    out = tmp_path / "mine.toml"
    r = land(flight[0], "--mass-kg", 0.02, "--scenario", SCENARIO, "--out", out)
    assert r.returncode == 1 and "does not make a scenario" in r.stderr, r.stderr
    assert not out.exists() and not list(tmp_path.iterdir())
