"""Campaign specs: checked like the scenario files (one line naming file, key, found, expected),
and each case a pure function of (spec, seed, index)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from campaign.spec import (CampaignError, Fixed, Grid, Uniform, campaign_from_dict, campaigns_dir, case_spec,
                           deck_period_s, load_campaign)
from planner.scenario import load_scenario, scenarios_dir

GOOD = 'name = "t"\nscenarios = ["lab-deck"]\ncount = 4\nseed = 7\n'


def test_shipped_specs_load_and_vary_phase_mass_and_wind():
    for name in ("lab-deck", "paper-fig6"):
        spec = load_campaign(campaigns_dir() / f"{name}.toml")
        assert spec.count == 200 and spec.scenarios[0].name == name
        assert spec.distribution("deck_phase") == Uniform(0.0, 1.0)
        assert spec.distribution("mass_scale") == Uniform(0.8, 1.2)
        assert spec.distribution("wind_speed_mps") == Uniform(0.0, 3.0)


# (the file's text after the good header, or a whole replacement, and the key the error must name)
BAD = [
    (GOOD + "colour = 1\n", "colour"),
    (GOOD + "[vary]\nmass = 1.1\n", "vary.mass"),
    (GOOD + "[vary]\nmass_scale = {uniform = [1.2, 0.8]}\n", "vary.mass_scale.uniform"),
    (GOOD + "[vary]\nmass_scale = {uniform = [0.8]}\n", "vary.mass_scale.uniform"),
    (GOOD + "[vary]\nmass_scale = {normal = [1.0, -0.1]}\n", "vary.mass_scale.normal"),
    (GOOD + "[vary]\nmass_scale = {gauss = [1.0, 0.1]}\n", "vary.mass_scale.gauss"),
    (GOOD + "[vary]\nmass_scale = {grid = []}\n", "vary.mass_scale.grid"),
    (GOOD + "[vary]\nmass_scale = \"heavy\"\n", "vary.mass_scale"),
    (GOOD + "[vary]\nmass_scale = -1.0\n", "vary.mass_scale"),
    (GOOD + "[vary]\ndeck_phase = {uniform = [0.0, 2.0]}\n", "vary.deck_phase.uniform"),
    (GOOD + "[vary]\nplanner_segments = {grid = [40, 50.5]}\n", "vary.planner_segments.grid"),
    (GOOD + "[vary]\nmass_scale = {uniform = [0.8, 1.2], grid = [1.0]}\n", "vary.mass_scale"),
    (GOOD + "[vary]\nmocap_dropout_probability = 1.5\n", "vary.mocap_dropout_probability"),
    (GOOD + "[vary]\nmocap_angle_noise_deg = {uniform = [-1.0, 1.0]}\n", "vary.mocap_angle_noise_deg.uniform"),
    (GOOD + "vary = 3\n", "vary"),
    ('scenarios = ["lab-deck"]\ncount = 0\nseed = 1\n', "count"),
    ('scenarios = ["lab-deck"]\ncount = 2.5\nseed = 1\n', "count"),
    ('scenarios = ["lab-deck"]\ncount = 2\n', "seed"),
    ('scenarios = ["lab-deck"]\ncount = 2\nseed = -3\n', "seed"),
    ('count = 2\nseed = 1\n', "scenarios"),
    ('scenarios = []\ncount = 2\nseed = 1\n', "scenarios"),
    ('scenarios = ["no-such-deck"]\ncount = 2\nseed = 1\n', "scenarios[0]"),
    ('scenarios = ["lab-deck", "missing/x.toml"]\ncount = 2\nseed = 1\n', "scenarios[1]"),
    ('scenarios = [3]\ncount = 2\nseed = 1\n', "scenarios[0]"),
]


@pytest.mark.parametrize("text,key", BAD)
def test_a_bad_spec_is_one_line_naming_file_key_found_expected(tmp_path, text, key):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(CampaignError) as e:
        load_campaign(p)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: {key}: found "), msg
    assert "expected" in msg


def test_a_bad_scenario_inside_is_named_with_the_spec(tmp_path):
    (tmp_path / "s.toml").write_text('name = "x"\n[vehicle]\nmass_kg = -1\n')
    p = tmp_path / "c.toml"
    p.write_text('scenarios = ["s.toml"]\ncount = 1\nseed = 1\n')
    with pytest.raises(CampaignError) as e:
        load_campaign(p)
    assert str(e.value).startswith(f"{p}: scenarios[0]: {tmp_path / 's.toml'}: ") and "\n" not in str(e.value)


def test_not_toml_and_missing_files_are_one_line(tmp_path):
    (tmp_path / "x.toml").write_text("count = [")
    for p, part in ((tmp_path / "x.toml", "not valid TOML"), (tmp_path / "none.toml", "no such file"), (tmp_path, "is a folder")):
        with pytest.raises(CampaignError) as e:
            load_campaign(p)
        assert part in str(e.value) and "\n" not in str(e.value)


def test_cli_refuses_a_bad_spec_with_one_line_and_exit_2(tmp_path):
    from cli import land_app
    p = tmp_path / "bad.toml"
    p.write_text(GOOD + "[vary]\nmas_scale = 1.0\n")
    r = CliRunner().invoke(land_app, ["campaign", str(p)])
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "vary.mas_scale" in lines[0] and "did you mean mass_scale" in lines[0], r.output
    assert "Traceback" not in r.output
    for args in (["--count", "0"], ["--workers", "0"], ["--scheduler", "nowhere"]):
        r = CliRunner().invoke(land_app, ["campaign", str(campaigns_dir() / "lab-deck.toml"), *args])
        assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output


def _spec(vary: dict, scenarios=("lab-deck",), seed=11):
    return campaign_from_dict({"scenarios": list(scenarios), "count": 10, "seed": seed, "vary": vary})


def test_same_spec_seed_and_index_give_the_same_case_and_other_indices_differ():
    vary = {"deck_phase": {"uniform": [0.0, 1.0]}, "mass_scale": {"normal": [1.0, 0.1]},
            "wind_speed_mps": {"uniform": [0.0, 3.0]}}
    a, b = _spec(vary), _spec(vary)
    cases = [case_spec(a, i).inputs for i in range(6)]
    assert cases == [case_spec(b, i).inputs for i in range(6)]
    assert len({(c.deck_phase, c.mass_scale, c.wind_speed_mps, c.flight_seed) for c in cases}) == 6
    assert case_spec(_spec(vary, seed=12), 0).inputs != cases[0]
    # the rule in the module doc: stream k of case i is SeedSequence(seed).spawn(..)[i].spawn(..)[k]
    child = np.random.SeedSequence(11).spawn(4)[3].spawn(2)[1]
    assert cases[3].deck_phase == np.random.default_rng(child).uniform(0.0, 1.0)
    # a key's draws do not depend on which other keys vary
    only_phase = _spec({"deck_phase": {"uniform": [0.0, 1.0]}})
    assert [case_spec(only_phase, i).inputs.deck_phase for i in range(6)] == [c.deck_phase for c in cases]
    # normal draws are clipped into the key's range
    wide = _spec({"mass_scale": {"normal": [1.0, 100.0]}})
    assert all(0.2 <= case_spec(wide, i).inputs.mass_scale <= 5.0 for i in range(20))


def test_grids_are_walked_scenarios_first():
    spec = _spec({"mass_scale": {"grid": [0.8, 1.2]}, "planner_segments": {"grid": [40, 60]}},
                 scenarios=("lab-deck", "paper-fig6"))
    got = [(c.scenario, c.mass_scale, c.planner_segments) for c in (case_spec(spec, i).inputs for i in range(9))]
    assert got[:4] == [("lab-deck", 0.8, 40), ("paper-fig6", 0.8, 40), ("lab-deck", 1.2, 40), ("paper-fig6", 1.2, 40)]
    assert got[4] == ("lab-deck", 0.8, 60) and got[8] == got[0]
    assert isinstance(spec.distribution("mass_scale"), Grid) and spec.distribution("wind_speed_mps") == Fixed(0.0)


def test_deck_period_is_the_common_period_of_the_terms():
    lab = load_scenario(scenarios_dir() / "lab-deck.toml")
    assert deck_period_s(lab) == pytest.approx(10.0, abs=1e-6)      # 0.5, 0.4 and 0.3 Hz
    fig6 = load_scenario(scenarios_dir() / "paper-fig6.toml")
    assert deck_period_s(fig6) == pytest.approx(2 * np.pi)
    assert deck_period_s(load_scenario(scenarios_dir() / "paper-experiment.toml")) == 0.0
    spec = _spec({"deck_phase": 0.25})
    assert case_spec(spec, 0).inputs.deck_shift_s == pytest.approx(2.5, abs=1e-6)
    # incommensurate terms: the longest term's period
    h = lab.platform.heave[0]
    odd = replace(lab, platform=replace(lab.platform, heave=(replace(h, omega_radps=np.sqrt(2.0)),)))
    assert deck_period_s(odd) == pytest.approx(2 * np.pi / min(np.sqrt(2.0), 1.8849556))
