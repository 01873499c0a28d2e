"""Limit checks (which limit, by how much) and scenario profiles (pure)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.platform import platform_pose_series
from planner.scenario import load_scenario, scenarios_dir
from rig.kinematics import DeckPose
from rig.limits import RigLimitError, check_pose, check_profile
from rig.profile import fade_weights, level_tail, neutral_pose, scenario_profile


def test_pose_refusal_names_limit_and_excess(cfg):
    with pytest.raises(RigLimitError) as e:
        check_pose(cfg, DeckPose(0.13, math.radians(25.0), 0.0))
    msg = str(e.value)
    assert "deck.roll_max_rad" in msg
    assert f"by {math.radians(25.0) - 0.35:.4f} rad" in msg
    with pytest.raises(RigLimitError, match=r"below deck.heave_m min 0.01 m by 0.0200 m"):
        check_pose(cfg, DeckPose(-0.01, 0.0, 0.0))


def test_joint_travel_is_checked_behind_the_pose_limits(cfg):
    import dataclasses
    narrow = dataclasses.replace(cfg, roll=dataclasses.replace(cfg.roll, travel=(-0.3, 0.3)))
    check_pose(cfg, DeckPose(0.13, 0.3, 0.0))
    with pytest.raises(RigLimitError, match=r"roll joint .* above roll.travel max 0.3"):
        check_pose(narrow, DeckPose(0.13, 0.3, 0.0))


def test_lab_deck_profile_maps_heave_about_neutral(cfg):
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    prof = scenario_profile(cfg, sc.platform, 10.0, fade_s=1.0)
    assert prof.t_s[1] - prof.t_s[0] == pytest.approx(cfg.timing.control_period_s)
    P, E = platform_pose_series(sc.platform, prof.t_s)
    mid = (prof.t_s >= 1.0) & (prof.t_s <= 9.0)     # between the fades: the scenario itself
    np.testing.assert_allclose(prof.poses[mid, 0], cfg.neutral_heave_m + P[mid, 2] - 0.30, atol=1e-12)
    np.testing.assert_allclose(prof.poses[mid, 1:], E[mid, :2], atol=1e-12)
    # starts and ends at rest at the neutral pose
    np.testing.assert_allclose(prof.poses[0], [cfg.neutral_heave_m, 0, 0], atol=1e-12)
    np.testing.assert_allclose(prof.poses[-1], [cfg.neutral_heave_m, 0, 0], atol=1e-12)
    q = check_profile(cfg, prof.t_s, prof.poses)
    assert q.shape == prof.poses.shape


def test_fade_is_smooth():
    t = np.linspace(0, 4, 401)
    w = fade_weights(t, 4.0, 1.0)
    assert w[0] == 0 and w[-1] == pytest.approx(0) and np.all(w[100:301] == 1.0)
    assert np.max(np.abs(np.diff(w))) <= math.pi / 2 * 0.01 + 1e-12   # slope pi/2 per fade second


def test_profile_refusals_name_time_limit_and_excess(cfg):
    t = np.arange(0, 2.0, 0.01)
    fast = np.stack([cfg.neutral_heave_m + 0.05 * np.sin(2 * np.pi * 3.0 * t), 0 * t, 0 * t], -1)
    # peak speed 0.05 * 6 pi = 0.94 m/s > 0.4 m/s
    with pytest.raises(RigLimitError, match=r"heave speed beyond heave.velocity_max 0.4 m/s at t = .* by 0.5"):
        check_profile(cfg, t, fast)
    fig6 = load_scenario(scenarios_dir() / "paper-fig6.toml")
    with pytest.raises(RigLimitError, match="heave above deck.heave_m max"):
        check_profile(cfg, *_tp(scenario_profile(cfg, fig6.platform, 5.0)))


def _tp(p):
    return p.t_s, p.poses


def test_the_level_tail_leaves_the_motion_without_a_jump_and_ends_level_at_rest(cfg):
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    prof = scenario_profile(cfg, sc.platform, 20.0)
    T = prof.period_s
    k = int(round(7.3 / T))                      # mid-motion, the deck tilted and moving
    tail = level_tail(cfg, prof.poses, k, 1.0, T)
    assert len(tail) == int(round(1.0 / T)) + 1
    np.testing.assert_allclose(tail[0], prof.poses[k], atol=1e-12)          # no jump in pose
    np.testing.assert_allclose(tail[-1], neutral_pose(cfg), atol=1e-12)     # level, neutral heave
    # no jump in speed: the first step of the tail is the profile's own step (to the raised
    # cosine's O(dt^2)), and it ends at rest
    v_prof = (prof.poses[k + 1] - prof.poses[k]) / T
    v_tail = (tail[1] - tail[0]) / T
    np.testing.assert_allclose(v_tail, v_prof, atol=0.02 * np.abs(v_prof).max() + 1e-9)
    # the last step is the last weight, 0.5 (1 - cos(pi / m)), of the distance to neutral
    m = len(tail) - 1
    last_w = 0.5 * (1.0 - math.cos(math.pi / m))
    reach = np.abs(prof.poses[k:k + m + 1] - neutral_pose(cfg)).max(axis=0)
    assert np.all(np.abs(tail[-1] - tail[-2]) <= last_w * reach + 1e-15)
    # the whole blend, continued from the profile, is inside every limit of the rig
    seg = np.concatenate([prof.poses[k - 2:k], tail])
    check_profile(cfg, np.arange(len(seg)) * T, seg)
    assert math.degrees(np.abs(prof.poses[k, 1:]).max()) > 1.0       # it was tilted: the test means something
