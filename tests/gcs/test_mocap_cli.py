"""The mocap CLI commands: sim-mocap, mocap-echo and mocap-estimate against a real emulator on
127.0.0.1, and one-line errors (exit 2) for bad options."""

import json
import time

import pytest
from typer.testing import CliRunner

from cli import land_app
from planner.scenario import load_scenario, scenarios_dir
from sim.natnet_server import EmulatorConfig, scenario_emulator

LAB = scenarios_dir() / "lab-deck.toml"
runner = CliRunner()


@pytest.fixture
def lab_emulator():
    """The lab deck streamed 4x fast, so an 7 s window takes under 2 s."""
    emu = scenario_emulator(load_scenario(LAB), EmulatorConfig(rate_hz=100, position_noise_m=1e-3), command_port=0)
    emu.clock = lambda: 4.0 * time.monotonic()
    emu.start()
    try:
        yield emu
    finally:
        emu.close()


def test_mocap_echo_prints_the_rigid_bodies(lab_emulator):
    res = runner.invoke(land_app, ["mocap-echo", "--port", str(lab_emulator.command_port), "--duration", "0.3",
                                   "--every", "0.25"])
    assert res.exit_code == 0, res.output
    assert "deck (1)" in res.output and "vehicle (2)" in res.output and "malformed 0" in res.output


def test_mocap_estimate_json(lab_emulator):
    res = runner.invoke(land_app, ["mocap-estimate", "--port", str(lab_emulator.command_port), "--window", "7", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["status"] == "estimated"
    (heave,) = doc["dofs"]["heave"]["terms"]
    assert heave["frequency_hz"] == pytest.approx(0.5, rel=0.01) and heave["amplitude"] == pytest.approx(0.10, rel=0.02)
    assert doc["dofs"]["surge"]["terms"] == []


def test_mocap_estimate_says_not_enough_data(lab_emulator):
    res = runner.invoke(land_app, ["mocap-estimate", "--port", str(lab_emulator.command_port), "--window", "2", "--json"])
    assert res.exit_code == 1
    assert json.loads(res.output)["status"] == "not enough data"


def test_sim_mocap_runs_for_a_duration():
    res = runner.invoke(land_app, ["sim-mocap", "--scenario", str(LAB), "--port", "0", "--duration", "0.2"])
    assert res.exit_code == 0, res.output
    assert "NatNet 4.1 emulator on 127.0.0.1:" in res.output


@pytest.mark.parametrize("args, words", [
    (["sim-mocap", "--scenario", "missing.toml"], "missing.toml"),
    (["sim-mocap", "--scenario", str(LAB), "--natnet-version", "2.9"], "--natnet-version"),
    (["sim-mocap", "--scenario", str(LAB), "--frame-rate", "0"], "--frame-rate"),
    (["mocap-echo", "--port", "70000"], "mocap.command_port"),
    (["mocap-echo", "--server", "motive.local"], "mocap.server_ip"),
    (["mocap-estimate", "--window", "-1"], "--window"),
])
def test_bad_options_are_one_line_errors(args, words):
    res = runner.invoke(land_app, args)
    assert res.exit_code == 2
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and words in lines[0]
