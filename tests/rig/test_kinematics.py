"""Inverse and forward kinematics against each other and against closed forms."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from frames import euler_to_matrix, quat_to_matrix, rotation_angle_between
from rig.kinematics import (DeckPose, UnreachableError, deck_rotation, deck_world_pose, forward_kinematics,
                            inverse_kinematics, pose_to_counts, counts_to_pose)


def test_fk_inverts_ik_over_the_workspace(cfg):
    for h, r, p in itertools.product((0.02, 0.13, 0.24), np.linspace(-0.35, 0.35, 7), np.linspace(-0.35, 0.35, 7)):
        q = inverse_kinematics(cfg, DeckPose(h, r, p))
        back = forward_kinematics(cfg, q)
        assert back.heave_m == pytest.approx(h, abs=1e-12)
        assert rotation_angle_between(deck_rotation(r, p), deck_rotation(back.roll_rad, back.pitch_rad)) < 1e-9


def test_ik_inverts_fk_over_servo_angles(cfg):
    for qr, qp in itertools.product(np.linspace(-0.6, 0.6, 5), np.linspace(-0.6, 0.6, 5)):
        pose = forward_kinematics(cfg, (0.1, qr, qp))
        q = inverse_kinematics(cfg, pose)
        assert q[1] == pytest.approx(qr, abs=1e-9) and q[2] == pytest.approx(qp, abs=1e-9)


def test_pitch_servo_closed_form_in_its_plane(cfg):
    """At zero roll the pitch linkage is planar (x-z): the horn tip lies on two circles, one about
    the shaft (radius r) and one about the attachment point (radius L); solve that by hand."""
    link = cfg.pitch_linkage
    r, L = link.horn_radius_m, link.rod_length_m
    sx, sz = link.shaft_m[0], link.shaft_m[2]
    d = link.attachment_m[0]
    for pitch in (-0.3, -0.1, 0.0, 0.2, 0.35):
        ax, az = d * math.cos(pitch), -d * math.sin(pitch)   # Ry(pitch) (d, 0, 0)
        # circle-circle intersection, the branch below the deck
        dx, dz = ax - sx, az - sz
        D = math.hypot(dx, dz)
        a = (r * r - L * L + D * D) / (2 * D)
        hgt = math.sqrt(r * r - a * a)
        mx, mz = sx + a * dx / D, sz + a * dz / D
        tips = [(mx + hgt * dz / D, mz - hgt * dx / D), (mx - hgt * dz / D, mz + hgt * dx / D)]
        # servo angle a: tip = shaft + r (cos a x_hat + sin a (y x x = -z))
        angles = [math.atan2(-(tz - sz), tx - sx) for tx, tz in tips]
        expected = min(angles, key=abs)
        q = inverse_kinematics(cfg, DeckPose(0.1, 0.0, pitch))
        assert q[2] == pytest.approx(expected, abs=1e-12)
        assert q[1] == pytest.approx(0.0, abs=1e-12)   # roll servo: attachment on the pitch axis


def test_positive_servo_angles_give_positive_roll_and_pitch(cfg):
    assert forward_kinematics(cfg, (0.1, 0.2, 0.0)).roll_rad > 0.05
    assert forward_kinematics(cfg, (0.1, 0.0, 0.2)).pitch_rad > 0.05


def test_vectorised_ik_matches_scalar(cfg):
    poses = np.array([[0.1, 0.2, -0.1], [0.2, -0.3, 0.3], [0.13, 0.0, 0.0]])
    Q = inverse_kinematics(cfg, poses)
    for row, q in zip(poses, Q):
        np.testing.assert_allclose(inverse_kinematics(cfg, row), q, atol=1e-15)


def test_unreachable_pose_is_an_error(cfg):
    with pytest.raises(UnreachableError):
        inverse_kinematics(cfg, DeckPose(0.1, 1.2, 0.0))   # rod end 0.093 m up: beyond horn + rod


def test_counts_round_trip_to_a_count(cfg):
    pose = DeckPose(0.17, 0.12, -0.21)
    c = pose_to_counts(cfg, pose)
    back = counts_to_pose(cfg, c)
    assert abs(back.heave_m - pose.heave_m) <= 0.5 / cfg.heave.counts_per_unit
    # half a servo count is 1.9e-4 rad of servo; the deck moves less than the servo
    assert abs(back.roll_rad - pose.roll_rad) < 2e-4 and abs(back.pitch_rad - pose.pitch_rad) < 2e-4


def test_world_pose_uses_neutral_and_zyx_euler(cfg):
    p, q = deck_world_pose(cfg, DeckPose(cfg.neutral_heave_m + 0.05, 0.1, -0.2))
    np.testing.assert_allclose(p, np.array(cfg.world_position_m) + [0, 0, 0.05], atol=1e-15)
    assert rotation_angle_between(quat_to_matrix(q), euler_to_matrix([0.1, -0.2, 0.0])) < 1e-12
    assert rotation_angle_between(deck_rotation(0.1, -0.2), euler_to_matrix([0.1, -0.2, 0.0])) < 1e-12
