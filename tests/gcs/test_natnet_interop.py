"""Proof that the emulator speaks real NatNet: the PyPI `natnet` client (0.3.0, written by someone
else) and our reader both connect to one emulator over UDP on 127.0.0.1 and decode the same
frames to the same poses, for each NatNet version natnet 0.3.0 decodes (3.0, 4.0, 4.1)."""

import math
import time

import numpy as np
import pytest
from natnet import NatNetClient
from natnet.version import Version

from frames import euler_to_quat, quat_to_matrix, rotation_angle_between
from gcs.natnet import motive_to_world
from gcs.mocap import MocapClient, MocapConfig
from planner.platform import platform_pose_series
from planner.scenario import load_scenario, scenarios_dir
from sim.natnet_server import EmulatedBody, EmulatorConfig, NatNetEmulator, merge_sources, motion_source

DECK = load_scenario(scenarios_dir() / "lab-deck.toml").platform


def vehicle(t_s):
    return {"vehicle": (np.array([math.sin(t_s), -0.3, 1.2 + 0.2 * math.cos(2 * t_s)]),
                        euler_to_quat([0.2 * math.sin(t_s), 0.1, 0.5 * t_s]))}


@pytest.mark.parametrize("version", [(3, 0), (4, 0), (4, 1)])
def test_pypi_natnet_and_our_reader_decode_the_same_poses(version):
    emu = NatNetEmulator(merge_sources(motion_source(DECK), vehicle), (EmulatedBody("deck", 1), EmulatedBody("vehicle", 2)),
                         EmulatorConfig(version=version, rate_hz=100, position_noise_m=1e-3, angle_noise_rad=3e-3))
    theirs: dict[int, object] = {}
    ours: dict[int, dict] = {}
    descriptions = []
    ref = mine = None
    try:
        emu.start()
        ref = NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1", use_multicast=False,
                           command_port=emu.command_port)
        ref.on_data_frame_received_event.handlers.append(lambda f: theirs.setdefault(f.prefix.frame_number, f))
        ref.on_data_description_received_event.handlers.append(descriptions.append)
        mine = MocapClient(MocapConfig(command_port=emu.command_port),
                           on_frame=lambda f, s: ours.setdefault(f.frame_number, {i: st.latest for i, st in s.bodies.items()}))
        ref.connect(timeout=3.0)
        assert ref.server_info.nat_net_protocol_version.truncate(2) == Version(*version)
        ref.request_modeldef()
        mine.start()
        end = time.monotonic() + 5.0
        while time.monotonic() < end and len(set(theirs) & set(ours)) < 40:
            ref.update_sync()
            time.sleep(0.01)
    finally:
        if ref is not None:
            ref.shutdown()
        if mine is not None:
            mine.close()
        emu.close()

    common = sorted(set(theirs) & set(ours))
    assert len(common) >= 40
    assert descriptions and {(rb.name, rb.id_num) for rb in descriptions[0].rigid_bodies} == {("deck", 1), ("vehicle", 2)}
    for n in common:
        frame = theirs[n]
        assert len(frame.rigid_bodies) == 2
        for rb in frame.rigid_bodies:
            x, y, z, w = rb.rot
            p_ref, q_ref = motive_to_world(rb.pos, (w, x, y, z))
            pose = ours[n][rb.id_num]
            assert rb.tracking_valid and pose.tracking_valid
            assert np.allclose(pose.p_world_m, p_ref, atol=1e-9)
            assert rotation_angle_between(quat_to_matrix(pose.q_world_body), quat_to_matrix(q_ref)) < 1e-6
            assert frame.suffix.timestamp == pose.server_time_s
    # and both are the source's poses plus the configured noise (1 mm, 3 mrad), not something else
    errs = []
    for n in common:
        pose = ours[n][1]
        P, _ = platform_pose_series(DECK, np.array([pose.server_time_s]))
        errs.append(np.asarray(pose.p_world_m) - P[0])
    rms = float(np.sqrt(np.mean(np.square(errs))))
    assert 0.5e-3 < rms < 1.6e-3
