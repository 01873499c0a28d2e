"""The streaming loop's catch-up after a stall (rig.stream): the pure rate rule and the limits."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from planner.scenario import load_scenario, scenarios_dir
from rig.kinematics import inverse_kinematics
from rig.profile import scenario_profile
from rig.stream import catch_up_rate, next_catch_up


@pytest.mark.parametrize("lag", [0.3, 1.0, 4.0, 5.0, 20.0, 37.5])
def test_the_rate_rule_uses_up_the_lag_exactly_within_its_ramp_and_maximum(lag):
    rate_max, ramp = 0.05, 0.001
    rates, left, r = [], lag, 0.0
    for _ in range(100_000):
        r = next_catch_up(r, left, rate_max, ramp)
        if r == 0.0:
            break
        rates.append(r)
        left = left - r if left - r > 1e-9 else 0.0
    rates = np.array(rates)
    assert left == 0.0 and np.sum(rates) == pytest.approx(lag, abs=1e-9)
    assert np.all(rates <= rate_max + 1e-15)
    steps = np.diff(np.r_[0.0, rates, 0.0])
    assert np.all(steps <= ramp + 1e-12)              # ramps in no faster than the ramp
    # and out: no cut from the maximum (a short lag's apex may turn by a little more than one ramp)
    assert np.all(steps >= -1.2 * ramp)
    if lag >= rate_max ** 2 / ramp + 1.0:             # long enough to reach the maximum and cruise
        assert rates.max() == pytest.approx(rate_max)
        assert np.all(steps >= -ramp - 1e-12)
        # closed form: the cruise, plus 50 periods in and 49 out (each playing half the maximum)
        assert abs(len(rates) - (lag / rate_max + rate_max / ramp - 1)) <= 1


def test_no_lag_no_catch_up():
    assert next_catch_up(0.0, 0.0, 0.05, 0.001) == 0.0
    assert next_catch_up(0.03, 0.0, 0.05, 0.001) == 0.0
    assert next_catch_up(0.0, 3.0, 0.0, 0.0) == 0.0


@pytest.fixture
def profile(cfg):
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    return scenario_profile(cfg, sc.platform, 6.0, fade_s=1.0, name="lab-deck")


def _peak_joint_speed(cfg, profile, i):
    q = inverse_kinematics(cfg, profile.poses)
    return float(np.max(np.abs(np.diff(q[:, i]))) / profile.period_s)


def test_catch_up_rate_is_what_the_axes_speed_limits_allow(cfg, profile):
    assert catch_up_rate(cfg, profile, 0.2) == 0.2         # lab-deck has room for the default
    assert catch_up_rate(cfg, profile, 0.4) == 0.2         # not for 40 % (its accelerations x 1.96)
    v = _peak_joint_speed(cfg, profile, 0)
    tight = replace(cfg, heave=replace(cfg.heave, velocity_max=1.03 * v))
    assert catch_up_rate(tight, profile, 0.05) == 0.025     # 5 % would exceed it, 2.5 % does not
    none = replace(cfg, heave=replace(cfg.heave, velocity_max=1.005 * v))
    assert catch_up_rate(none, profile, 0.05) == 0.0        # not even 1.25 %: it only slips
    assert catch_up_rate(cfg, profile, 0.0) == 0.0
