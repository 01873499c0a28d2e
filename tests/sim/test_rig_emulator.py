"""The software rig: three drives whose deck pose is the forward kinematics of the axes."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from gcs.frames import quat_to_matrix, rotation_angle_between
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
    from gcs.frames import euler_to_matrix
    assert rotation_angle_between(R, euler_to_matrix([0.2, -0.1, 0.0])) < 1e-9


def test_un_homed_drives_report_offset_positions(sr):
    positions = [d.model.position_actual for d in sr.drives.values()]
    assert len(set(positions)) == 3 and all(p != 0 for p in positions)
    assert sr.true_joints()[0] == pytest.approx(0.02)     # the stepper starts 20 mm above its switch
    assert [d.node.id for d in sr.drives.values()] == [1, 2, 3]
