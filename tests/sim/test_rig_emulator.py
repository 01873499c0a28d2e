"""The software rig: three drives whose deck pose is the forward kinematics of the axes."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from frames import quat_to_matrix, rotation_angle_between
from rig.config import default_rig_path, load_rig
from rig.kinematics import DeckPose, inverse_kinematics
from sim.rig_emulator import SoftwareRig


@pytest.fixture
def sr():
    cfg = load_rig(default_rig_path())
    s = SoftwareRig(cfg, f"test-sr-{uuid.uuid4().hex}").start()
    yield s
    s.close()


def test_software_rig_pose_is_fk_of_its_axes(sr):
    cfg = sr.cfg
    target = DeckPose(0.16, 0.2, -0.1)
    q = inverse_kinematics(cfg, target)
    for ax, qi in zip(cfg.axes, q):
        d = sr.drives[ax.name]
        with d.lock:   # place the axes physically (as if moved there)
            d.model.x = (qi - ax.home_position) * ax.counts_per_unit if ax.homing_method == 17 else qi * ax.counts_per_unit
    pose = sr.deck_pose()
    assert pose.heave_m == pytest.approx(0.16, abs=1e-12)
    assert pose.roll_rad == pytest.approx(0.2, abs=1e-9) and pose.pitch_rad == pytest.approx(-0.1, abs=1e-9)
    p, qwd = sr.deck_world_pose()
    np.testing.assert_allclose(p, np.array(cfg.world_position_m) + [0, 0, 0.16 - cfg.neutral_heave_m], atol=1e-12)
    R = quat_to_matrix(qwd)
    from frames import euler_to_matrix
    assert rotation_angle_between(R, euler_to_matrix([0.2, -0.1, 0.0])) < 1e-9


def test_un_homed_drives_report_offset_positions(sr):
    positions = [d.model.position_actual for d in sr.drives.values()]
    assert len(set(positions)) == 3 and all(p != 0 for p in positions)
    assert sr.true_joints()[0] == pytest.approx(0.02)     # the stepper starts 20 mm above its switch
    assert [d.node.id for d in sr.drives.values()] == [1, 2, 3]


def test_true_state_is_one_instant_of_the_drives():
    """Drives advanced to different times read as one state: each carried by its rate to the
    latest (the deck's truth is stamped with that time, sim.world.deck_truth)."""
    cfg = load_rig(default_rig_path())
    s = SoftwareRig(cfg, f"test-sr-{uuid.uuid4().hex}")    # not started: no thread advances the drives
    try:
        heave = cfg.axes[0]
        assert heave.homing_method == 17 and all(ax.homing_method == 37 for ax in cfg.axes[1:])
        times = (10.000, 10.002, 10.0025)
        for ax, t in zip(cfg.axes, times):
            m = s.drives[ax.name].model
            m.x, m.v, m._now = 1000.0, 0.5 * ax.counts_per_unit, t     # 0.5 units/s on every axis
        joints, rates, t_s = s.true_state()
        assert t_s == 10.0025
        base = np.array([heave.home_position + 1000.0 / heave.counts_per_unit]
                        + [1000.0 / ax.counts_per_unit for ax in cfg.axes[1:]])
        expected = base + 0.5 * (10.0025 - np.array(times))
        np.testing.assert_allclose(joints, expected, atol=1e-12)
        np.testing.assert_allclose(rates, [0.5, 0.5, 0.5], atol=1e-12)
        assert s.true_joints() == joints and s.true_joint_rates() == rates
    finally:
        s.close()
