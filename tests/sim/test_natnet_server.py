"""The NatNet emulator: frames from its pose source (noise, latency, dropouts, Motive axes) and
its command port over UDP on 127.0.0.1 (model definitions, one-frame request, Bitstream,
unknown requests)."""

import math
import socket

import numpy as np
import pytest

from frames import euler_to_quat, quat_to_matrix, rotation_angle_between
from gcs import natnet as nn
from gcs.natnet import MotiveAxes, motive_to_world
from sim.natnet_server import EmulatedBody, EmulatorConfig, NatNetEmulator


def source(t_s):
    return {"deck": (np.array([0.1 * t_s, 0.2, 0.3 + 0.1 * math.sin(math.pi * t_s)]),
                     euler_to_quat([0.17 * math.sin(2.5 * t_s), 0.1, 0.0]))}


def _emu(**kw):
    return NatNetEmulator(source, (EmulatedBody("deck", 4),), EmulatorConfig(**kw))


def test_frame_carries_the_source_pose_in_motive_y_up():
    emu = _emu()
    frame = emu.make_frame(1.25)
    rb = frame.rigid_bodies[0]
    p_true, q_true = source(1.25)["deck"]
    # Motive y up: (x_m, y_m, z_m) = (x_w, z_w, -y_w), written out, not via the same function
    assert np.allclose(rb.p_motive_m, (p_true[0], p_true[2], -p_true[1]), atol=1e-12)
    p_w, q_w = motive_to_world(rb.p_motive_m, rb.q_motive)
    assert rotation_angle_between(quat_to_matrix(q_w), quat_to_matrix(q_true)) < 1e-9
    assert frame.timestamp_s == 1.25 and rb.tracking_valid
    # the body's marker set: its markers where the body's offsets put them
    ms = frame.marker_sets[0]
    assert ms.name == "deck" and len(ms.positions_m) == 4
    R_w = quat_to_matrix(q_true)
    M = MotiveAxes().matrix()
    for off, mk in zip(EmulatedBody("deck", 4).marker_offsets_m, ms.positions_m):
        assert np.allclose(M @ np.asarray(mk), p_true + R_w @ np.asarray(off), atol=1e-12)


def test_latency_streams_an_older_pose():
    frame = _emu(latency_s=0.02).make_frame(1.0)
    p_w, _ = motive_to_world(frame.rigid_bodies[0].p_motive_m, frame.rigid_bodies[0].q_motive)
    assert np.allclose(p_w, source(0.98)["deck"][0], atol=1e-12) and frame.timestamp_s == pytest.approx(0.98)
    assert frame.stamp_transmit - frame.stamp_camera_mid_exposure == 20_000_000


def test_noise_has_the_configured_spread():
    emu = _emu(position_noise_m=1e-3, angle_noise_rad=math.radians(0.2), seed=5)
    errs, angs = [], []
    for i in range(800):
        rb = emu.make_frame(0.5).rigid_bodies[0]
        p_w, q_w = motive_to_world(rb.p_motive_m, rb.q_motive)
        p_t, q_t = source(0.5)["deck"]
        errs.append(p_w - p_t)
        angs.append(rotation_angle_between(quat_to_matrix(q_w), quat_to_matrix(q_t)))
    std = np.std(errs, axis=0)
    assert np.all(np.abs(std - 1e-3) < 0.1e-3)
    # angle of a 3-axis Gaussian rotation: Maxwell distributed, rms = sqrt(3) sigma
    assert math.sqrt(np.mean(np.square(angs))) == pytest.approx(math.sqrt(3) * math.radians(0.2), rel=0.1)


def test_scheduled_and_random_tracking_loss():
    emu = _emu(dropouts=(("deck", 1.0, 2.0),))
    assert emu.make_frame(0.99).rigid_bodies[0].tracking_valid
    assert not emu.make_frame(1.0).rigid_bodies[0].tracking_valid
    assert emu.make_frame(2.0).rigid_bodies[0].tracking_valid
    emu = _emu(tracking_loss_probability=0.25, seed=1)
    lost = sum(not emu.make_frame(0.0).rigid_bodies[0].tracking_valid for _ in range(2000))
    assert abs(lost / 2000 - 0.25) < 0.03


def test_missing_body_is_sent_untracked():
    emu = NatNetEmulator(source, (EmulatedBody("deck", 4), EmulatedBody("vehicle", 5)))
    rbs = emu.make_frame(0.0).rigid_bodies
    assert [(rb.id, rb.tracking_valid) for rb in rbs] == [(4, True), (5, False)]


@pytest.mark.parametrize("kw, word", [({"version": (2, 9)}, "2.9"), ({"rate_hz": 0.0}, "rate_hz"),
                                      ({"position_noise_m": -1.0}, "position_noise_m"),
                                      ({"frame_drop_probability": 1.5}, "frame_drop_probability"),
                                      ({"axes": MotiveAxes("x", "x", "z")}, "motive axes")])
def test_config_errors_name_the_setting(kw, word):
    with pytest.raises(ValueError, match=word):
        EmulatorConfig(**kw)


def test_duplicate_bodies_are_refused():
    with pytest.raises(ValueError, match="unique"):
        NatNetEmulator(source, (EmulatedBody("deck", 1), EmulatedBody("deck", 2)))


@pytest.fixture
def emu_and_socket():
    emu = NatNetEmulator(source, (EmulatedBody("deck", 4),), EmulatorConfig(version=(4, 0), rate_hz=100)).start()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    try:
        yield emu, sock
    finally:
        sock.close()
        emu.close()


def _ask(emu, sock, data, want_id, version):
    """Send a request and return the first answer with want_id (bounded)."""
    sock.sendto(data, ("127.0.0.1", emu.command_port))
    for _ in range(50):
        reply, _ = sock.recvfrom(65536)
        pkt = nn.decode_packet(reply, version)
        if pkt.message_id == want_id:
            return pkt
    raise AssertionError(f"no answer with message id {want_id}")


def test_command_port_over_udp(emu_and_socket):
    emu, sock = emu_and_socket
    # nothing is streamed to a socket that did not connect; requests are still answered
    defs = _ask(emu, sock, nn.encode_request(nn.NAT_REQUEST_MODELDEF), nn.NAT_MODELDEF, (4, 0)).body
    assert defs.names_by_id() == {4: "deck"} and defs.rigid_bodies[0].marker_names[0] == "Marker1"
    frame = _ask(emu, sock, nn.encode_request(nn.NAT_REQUEST_FRAMEOFDATA), nn.NAT_FRAMEOFDATA, (4, 0)).body
    assert frame.rigid_bodies[0].id == 4
    assert _ask(emu, sock, nn.encode_message(42, b"?"), nn.NAT_UNRECOGNIZED_REQUEST, (4, 0)).message_id == 100
    info = _ask(emu, sock, nn.encode_connect((4, 0)), nn.NAT_SERVERINFO, (4, 0)).body
    assert info.natnet_version[:2] == (4, 0) and info.high_res_clock_hz == 10**9
    assert sock.getsockname() in emu.clients
    # Motive's Bitstream command switches the layout of what follows
    assert _ask(emu, sock, nn.encode_request(nn.NAT_REQUEST, "Bitstream,3.0"), nn.NAT_RESPONSE, (4, 0)).body == 0
    assert emu.version == (3, 0)
    assert _ask(emu, sock, nn.encode_request(nn.NAT_REQUEST, "Bitstream,9.9"), nn.NAT_RESPONSE, (3, 0)).body == -1
    frame = _ask(emu, sock, nn.encode_request(nn.NAT_KEEPALIVE), nn.NAT_FRAMEOFDATA, (3, 0)).body  # streamed frames
    assert frame.rigid_bodies[0].tracking_valid
    sock.sendto(b"\x07", ("127.0.0.1", emu.command_port))  # malformed: counted, the emulator goes on
    assert _ask(emu, sock, nn.encode_request(nn.NAT_REQUEST, "TimelinePlay"), nn.NAT_RESPONSE, (3, 0)).body == 0
    assert emu.malformed_requests == 1
