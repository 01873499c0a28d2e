import math

import pytest

from planner.platform import platform_state
from planner.scenario import ScenarioError, load_scenario, scenario_from_dict

from .conftest import SCENARIOS

BASE = """
name = "t"
[vehicle]
mass_kg = 0.5
inertia_kgm2 = [2.3e-3, 2.3e-3, 4.0e-3]
thrust_n = [1.0, 30.0]
torque_nm = [8.0, 8.0, 8.0]
euler_limit_rad = [1.5, 1.5, 1.5]
[start]
position_m = [0.0, 0.0, 2.0]
[platform]
position_m = [1.0, 1.0, 0.0]
[[platform.heave]]
amplitude_m = 1.0
omega_radps = 1.0
phase_rad = 0.0
"""


def write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("name", ["paper-fig6", "paper-fig7", "paper-experiment", "lab-deck"])
def test_shipped_scenarios_load(name):
    s = load_scenario(SCENARIOS / f"{name}.toml")
    assert s.name == name and s.planner.segments == 185


def test_fig6_deck_matches_paper_eq25(scenario):
    s = scenario("paper-fig6")
    for t in (0.0, 0.3, 0.75, 2.0):
        st = platform_state(s.platform, t)
        assert st.position_m == pytest.approx([1.0, 1.0, math.sin(t)])
        assert st.velocity_mps == pytest.approx([0.0, 0.0, math.cos(t)])
        assert st.euler_rad == pytest.approx([-0.6 * math.sin(t), 0.6 * math.sin(t), 0.0])


def test_shifted_motion_is_the_same_motion_later(scenario):
    m = scenario("lab-deck").platform
    a, b = platform_state(m.shifted(0.37), 1.0), platform_state(m, 1.37)
    assert a.position_m == pytest.approx(b.position_m) and a.euler_rad == pytest.approx(b.euler_rad)


@pytest.mark.parametrize("edit, key, expected", [
    (lambda t: t.replace("mass_kg = 0.5", "mass_kg = -0.5"), "vehicle.mass_kg", "> 0"),
    (lambda t: t.replace("mass_kg = 0.5", "mas_kg = 0.5"), "vehicle.mas_kg", "did you mean mass_kg"),
    (lambda t: t.replace("thrust_n = [1.0, 30.0]", "thrust_n = [1.0, 4.0]"), "vehicle.thrust_n", "m*g = 4.905 N"),
    (lambda t: t.replace("amplitude_m = 1.0", "amplitude_m = nan"), "platform.heave[0].amplitude_m", "finite"),
    (lambda t: t.replace("omega_radps = 1.0", "omega_radps = inf"), "platform.heave[0].omega_radps", "finite"),
    (lambda t: t.replace("position_m = [0.0, 0.0, 2.0]", "position_m = [0.0, 2.0]"), "start.position_m", "3 numbers"),
    (lambda t: t.replace('inertia_kgm2 = [2.3e-3, 2.3e-3, 4.0e-3]', 'inertia_kgm2 = "big"'), "vehicle.inertia_kgm2", "3 numbers"),
    (lambda t: t.replace("[start]\nposition_m = [0.0, 0.0, 2.0]\n", ""), "start", "a table"),
    (lambda t: t + "\n[flight_box]\nmin_m = [0.0, 0.0, 0.0]\nmax_m = [3.0, 0.0, 3.0]\n",
     "flight_box.max_m[1]", "> flight_box.min_m[1]"),
    (lambda t: t + "\n[flight_box]\nmin_m = [0.0, 0.0, 0.0]\nmax_m = [3.0, 3.0, 1.5]\n", "start.position_m", "inside [flight_box]"),
    (lambda t: t + "\n[flight_box]\nmin_m = [-1.0, -1.0, 0.5]\nmax_m = [3.0, 3.0, 3.0]\n",
     "platform.position_m", "inside [flight_box]"),
    (lambda t: t + "\n[flight_box]\nmin_m = [0.0, 0.0]\nmax_m = [3.0, 3.0, 3.0]\n", "flight_box.min_m", "3 numbers"),
    (lambda t: t + "\n[flight_box]\nmin = [0.0, 0.0, 0.0]\nmax_m = [3.0, 3.0, 3.0]\n", "flight_box.min", "did you mean min_m"),
    # BASE's deck heaves 1 m about z = 0: its centre goes down to -1 m
    (lambda t: t + "\n[flight_box]\nmin_m = [-3.0, -3.0, -0.5]\nmax_m = [3.0, 3.0, 3.0]\n",
     "platform.heave", "inside [flight_box] -0.5 .. 3 m on z"),
])
def test_bad_files_name_file_key_and_expectation(tmp_path, edit, key, expected):
    p = write(tmp_path, edit(BASE))
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    assert msg.startswith(str(p)) and key in msg and expected in msg and "\n" not in msg


def test_unreadable_and_invalid_toml(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, "[vehicle\nmass_kg = 1"))


def test_defaults_for_optional_keys():
    import tomllib
    s = scenario_from_dict(tomllib.loads(BASE), "x.toml")
    assert s.start.velocity_mps == (0.0, 0.0, 0.0) and s.vehicle.body_rate_limit_radps is None
    assert s.platform.structure() == (0, 0, 1, 0, 0, 0) and s.obstacles == ()


BOX = "\n[flight_box]\nmin_m = [-3.0, -3.0, -1.5]\nmax_m = [3.0, 3.0, 3.0]\n"


def test_a_flight_box_is_read_and_its_distance_and_clamp_are_the_closed_forms(tmp_path):
    sc = load_scenario(write(tmp_path, BASE + BOX))
    box = sc.flight_box
    assert (box.min_m, box.max_m) == ((-3.0, -3.0, -1.5), (3.0, 3.0, 3.0))
    assert box.outside_m((0.0, 0.0, 2.0)) == 0.0
    assert box.outside_m((4.0, 0.0, 4.0)) == pytest.approx(math.sqrt(2.0))
    assert box.clamp((4.0, -5.0, 1.0)) == (3.0, -3.0, 1.0)
    assert load_scenario(write(tmp_path, BASE)).flight_box is None


def test_the_gear_height_is_read_and_ends_the_flyable_plan_that_far_above_the_deck(tmp_path):
    from planner.flyable import flyable
    sc = load_scenario(write(tmp_path, BASE.replace("euler_limit_rad = [1.5, 1.5, 1.5]",
                                                    "euler_limit_rad = [1.5, 1.5, 1.5]\ngear_height_m = 0.07")))
    assert sc.vehicle.gear_height_m == 0.07
    assert flyable(sc).planner.approach.terminal_height_m == 0.07
    assert load_scenario(write(tmp_path, BASE)).vehicle.gear_height_m == 0.0
    with pytest.raises(ScenarioError, match=r"vehicle\.gear_height_m: found -0\.1, expected a number >= 0"):
        load_scenario(write(tmp_path, BASE.replace("euler_limit_rad = [1.5, 1.5, 1.5]",
                                                   "euler_limit_rad = [1.5, 1.5, 1.5]\ngear_height_m = -0.1")))


def test_the_software_vehicle_stands_on_its_gear():
    from sim.vehicle import landed_state, vehicle_params_from_scenario
    sc = load_scenario(SCENARIOS / "lab-deck.toml")
    st = landed_state(vehicle_params_from_scenario(sc.vehicle), sc.start.position_m, 0.0, 0.0, gear_height_m=0.05)
    assert st.p_world_m[2] == pytest.approx(0.05) and st.contact.p_surface_m[2] == pytest.approx(0.05)
