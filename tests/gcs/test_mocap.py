"""The mocap reader: over UDP on 127.0.0.1 against the emulator for each NatNet version, and
frame by frame through handle_datagram with a simulated clock (staleness, dropouts, axes)."""

import math
import socket
import time

import numpy as np
import pytest

from frames import euler_to_quat, quat_to_matrix, rotation_angle_between
from gcs import natnet as nn
from gcs.natnet import MotiveAxes, motive_to_world, motive_to_world_fast
from gcs.mocap import (MocapClient, MocapConfig, MocapConfigError, MocapError, MocapSnapshot, load_mocap_config,
                      mocap_config_from_dict)
from planner.platform import platform_pose_series
from planner.scenario import load_scenario, scenarios_dir
from sim.natnet_server import EmulatedBody, EmulatorConfig, NatNetEmulator, merge_sources, motion_source

VERSIONS = [(3, 0), (4, 0), (4, 1)]
DECK = load_scenario(scenarios_dir() / "lab-deck.toml").platform


def vehicle_source(t_s):
    """A vehicle circling 1 m above the origin while yawing: every axis and rotation moves."""
    p = np.array([0.5 * math.cos(t_s), 0.5 * math.sin(t_s), 1.0 + 0.1 * t_s])
    return {"vehicle": (p, euler_to_quat([0.1, -0.2, 0.3 * t_s]))}


def wait_until(pred, timeout_s=3.0):
    """Poll a condition, bounded in time; returns whether it came true."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


@pytest.fixture
def stream(request):
    """An emulator (deck + vehicle) and a started client, closed in teardown."""
    version, cfg_kw = request.param if isinstance(request.param, tuple) and len(request.param) == 2 and \
        isinstance(request.param[1], dict) else (request.param, {})
    emu = NatNetEmulator(merge_sources(motion_source(DECK), vehicle_source),
                         (EmulatedBody("deck", 3), EmulatedBody("vehicle", 11)),
                         EmulatorConfig(version=version, rate_hz=120, **cfg_kw)).start()
    frames = []
    client = MocapClient(MocapConfig(command_port=emu.command_port, connect_timeout_s=2.0),
                         on_frame=lambda f, s: frames.append((f, s)))
    try:
        client.start()
        yield emu, client, frames
    finally:
        client.close()
        emu.close()


@pytest.mark.parametrize("stream", VERSIONS, indirect=True)
def test_reader_decodes_the_emulator_for_each_version(stream):
    emu, client, frames = stream
    assert wait_until(lambda: len(frames) >= 30 and client.snapshot().ids_by_name)
    snap = client.snapshot()
    assert snap.server_info.natnet_version[:2] == emu.version
    assert dict(snap.ids_by_name) == {"deck": 3, "vehicle": 11}
    assert snap.counters.malformed == 0 and snap.counters.internal_errors == 0
    # every decoded pose equals the source at the frame's server time (float32 on the wire)
    n_checked = 0
    for frame, s in frames[5:30]:
        for key, truth in (("deck", None), ("vehicle", vehicle_source)):
            st = s.body(key)
            if st is None or st.latest.frame_number != frame.frame_number:
                continue
            pose = st.latest
            t = pose.server_time_s
            if truth is None:
                P, E = platform_pose_series(DECK, np.array([t]))
                p_true, q_true = P[0], euler_to_quat(E[0])
            else:
                p_true, q_true = truth(t)[key]
            assert pose.tracking_valid and pose.name == (key if s.ids_by_name else None)
            assert np.allclose(pose.p_world_m, p_true, atol=2e-6)
            assert rotation_angle_between(quat_to_matrix(pose.q_world_body), quat_to_matrix(q_true)) < 2e-6
            assert pose.rx_monotonic_ns <= time.monotonic_ns() and pose.server_latency_s == pytest.approx(0.0, abs=0.05)
            n_checked += 1
    assert n_checked >= 30
    assert snap.body("deck") is snap.body(3)
    assert not snap.is_stale("vehicle", snap.last_rx_ns)


@pytest.mark.parametrize("stream", [((4, 1), {"frame_drop_probability": 0.2, "seed": 3})], indirect=True)
def test_frame_gaps_are_counted_exactly(stream):
    emu, client, frames = stream
    assert wait_until(lambda: len(frames) >= 60)
    emu.close()  # stop the stream so the counts are final
    first, last = frames[0][0].frame_number, frames[-1][0].frame_number
    dropped = [n for n in emu.dropped_frame_numbers if first < n < last]
    skipped = [n for n in emu.skipped_frame_numbers if first < n < last]      # a busy host's, not sent either
    c = client.snapshot().counters
    assert len(dropped) > 0
    assert c.frames_missed == len(dropped) + len(skipped)
    assert c.frames == last - first + 1 - len(dropped) - len(skipped)
    assert c.frames_untimely == 0


@pytest.mark.parametrize("stream", [((3, 0), {"dropouts": (("deck", 0.0, 0.4),)})], indirect=True)
def test_scheduled_dropout_is_seen_over_udp(stream):
    """The deck is untracked for the first 0.4 s of the emulator's clock, then tracked."""
    emu, client, frames = stream
    assert wait_until(lambda: (st := client.snapshot().body(3)) is not None and st.health.frames_tracked >= 10)
    st = client.snapshot().body("deck")
    assert st.health.frames_untracked > 0          # seen untracked first
    assert st.last_tracked.server_time_s >= 0.4    # no pose from inside the window was used
    assert client.snapshot().body("vehicle").health.frames_untracked == 0


def test_disconnect_removes_the_client_and_keepalive_keeps_it():
    with NatNetEmulator(vehicle_source, (EmulatedBody("vehicle", 1),), EmulatorConfig(rate_hz=100)) as emu:
        client = MocapClient(MocapConfig(command_port=emu.command_port, keepalive_period_s=0.05))
        try:
            client.start()
            assert wait_until(lambda: len(emu.clients) == 1)
        finally:
            client.close()
        assert wait_until(lambda: len(emu.clients) == 0)


def test_connect_timeout_names_the_server():
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    client = MocapClient(MocapConfig(command_port=silent.getsockname()[1], connect_timeout_s=0.3))
    try:
        with pytest.raises(MocapError, match=f"127.0.0.1:{silent.getsockname()[1]}"):
            client.connect()
    finally:
        client.close()
        silent.close()


def test_unsupported_server_version_is_reported():
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(2.0)
    client = MocapClient(MocapConfig(command_port=server.getsockname()[1], connect_timeout_s=2.0))
    try:
        client.open()
        client.send_connect()  # what connect() sends first
        data, addr = server.recvfrom(1024)
        assert nn.decode_header(data)[0] == nn.NAT_CONNECT
        server.sendto(nn.encode_server_info(nn.ServerInfo("Old Motive", (1, 9, 0, 0), (2, 9, 0, 0))), addr)
        with pytest.raises(MocapError, match="NatNet 2.9"):
            client.connect()
    finally:
        client.close()
        server.close()


# ---------------------------------------------------------------- frame by frame, simulated clock


def _client_with_server(version=(4, 1), axes=MotiveAxes(), stale_after_s=0.1):
    """A client without sockets that has had its handshake, driven datagram by datagram."""
    client = MocapClient(MocapConfig(axes=axes, stale_after_s=stale_after_s))
    client.send_connect()  # no socket: only arms the client for the server info below
    client.handle_datagram(nn.encode_server_info(nn.ServerInfo("Motive", (3, 1, 0, 0), (*version, 0, 0))), 0)
    client.request_model_definitions()
    client.handle_datagram(nn.encode_model_definitions(nn.ModelDefinitions(
        (nn.RigidBodyDescription("deck", 1), nn.RigidBodyDescription("vehicle", 2))), version), 0)
    return client


def _frame(n, bodies, version=(4, 1), t_s=0.0):
    return nn.encode_frame(nn.FrameOfData(n, tuple(bodies), timestamp_s=t_s), version)


def test_motive_y_up_maps_to_world_z_up():
    """Motive's default y-up frame: world = (x_m, -z_m, y_m); a 90 deg turn about Motive's y
    (its vertical) is a 90 deg yaw in the world."""
    client = _client_with_server()
    s2 = math.sqrt(0.5)
    client.handle_datagram(_frame(1, [nn.RigidBodyData(1, (1.0, 2.0, 3.0), (s2, 0.0, s2, 0.0))]), 10)
    pose = client.snapshot().body("deck").latest
    assert np.allclose(pose.p_world_m, (1.0, -3.0, 2.0), atol=1e-6)
    assert rotation_angle_between(quat_to_matrix(pose.q_world_body), quat_to_matrix(euler_to_quat([0, 0, math.pi / 2]))) < 1e-6


@pytest.mark.parametrize("axes", [MotiveAxes(), MotiveAxes("x", "y", "z"), MotiveAxes("-z", "-x", "y"), MotiveAxes("y", "-x", "z")])
def test_fast_conversion_equals_the_matrix_one(axes):
    """The reader's quaternion shortcut gives the same pose as natnet.motive_to_world."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        p, q = rng.normal(size=3), rng.normal(size=4)
        q /= np.linalg.norm(q)
        p1, q1 = motive_to_world(p, q, axes)
        p2, q2 = motive_to_world_fast(axes.matrix(), p, q)
        assert np.allclose(p1, p2, atol=1e-12) and np.allclose(q1, q2, atol=1e-12)


def test_motive_z_up_lab_is_identity():
    client = _client_with_server(axes=MotiveAxes("x", "y", "z"))
    client.handle_datagram(_frame(1, [nn.RigidBodyData(1, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))]), 10)
    assert np.allclose(client.snapshot().body("deck").latest.p_world_m, (1.0, 2.0, 3.0), atol=1e-6)


def test_staleness_and_dropouts_with_a_simulated_clock():
    client = _client_with_server(stale_after_s=0.1)
    ms = 1_000_000
    good = nn.RigidBodyData(1, (0.0, 0.3, 0.0), (1.0, 0.0, 0.0, 0.0))
    veh = nn.RigidBodyData(2, (0.0, 1.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    lost = nn.RigidBodyData(1, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0.0, False)
    client.handle_datagram(_frame(1, [good, veh]), 10 * ms)
    client.handle_datagram(_frame(2, [good, veh]), 20 * ms)
    snap = client.snapshot()
    assert not snap.is_stale("deck", 20 * ms + 99 * ms) and snap.is_stale("deck", 20 * ms + 101 * ms)
    # deck untracked (flag cleared) for 3 frames, then missing from 2 frames, then back
    for n in range(3, 6):
        client.handle_datagram(_frame(n, [lost, veh]), n * 10 * ms)
    for n in range(6, 8):
        client.handle_datagram(_frame(n, [veh]), n * 10 * ms)
    snap = client.snapshot()
    deck = snap.body("deck")
    assert deck.health.frames_untracked == 3 and deck.health.frames_missing == 2 and deck.health.dropouts == 1
    assert not deck.latest.tracking_valid and deck.last_tracked.frame_number == 2
    assert deck.age_s(70 * ms) == pytest.approx(0.05)
    assert snap.is_stale("deck", 130 * ms) and not snap.is_stale("vehicle", 130 * ms)
    client.handle_datagram(_frame(8, [good, veh]), 80 * ms)
    deck = client.snapshot().body("deck")
    assert deck.latest.tracking_valid and deck.health.frames_tracked == 3 and deck.health.dropouts == 1
    assert client.history("deck").p_world_m.shape == (3, 3)  # untracked frames never enter the history


def test_non_finite_or_zero_quaternion_counts_as_untracked():
    client = _client_with_server()
    client.handle_datagram(_frame(1, [nn.RigidBodyData(1, (math.nan, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))]), 1)
    client.handle_datagram(_frame(2, [nn.RigidBodyData(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))]), 2)
    deck = client.snapshot().body("deck")
    assert deck.health.frames_untracked == 2 and deck.last_tracked is None


def test_frames_before_server_info_and_out_of_order_are_dropped():
    client = MocapClient(MocapConfig())
    client.handle_datagram(_frame(1, []), 1)
    assert client.snapshot().counters.before_server_info == 1
    client = _client_with_server()
    client.handle_datagram(_frame(5, []), 1)
    client.handle_datagram(_frame(4, []), 2)
    client.handle_datagram(_frame(5, []), 3)
    client.handle_datagram(_frame(5 + 5000, []), 4)  # a restarted numbering is followed, not dropped
    client.handle_datagram(_frame(3, []), 5)
    c = client.snapshot().counters
    assert c.frames == 3 and c.frames_out_of_order == 2 and c.frame_resyncs == 2 and c.frames_missed == 0


def test_a_stray_high_frame_number_does_not_blind_the_reader():
    client = _client_with_server()
    for n in (10, 11, 250, 12, 13, 14, 15):  # 250: a stray datagram; 12.. the real stream going on
        client.handle_datagram(_frame(n, []), n)
    c = client.snapshot().counters
    assert c.frames_out_of_order == 2 and c.frame_resyncs == 1 and c.frames == 5
    assert client.snapshot().last_frame_number == 15


def test_unasked_server_info_and_model_definitions_are_ignored():
    """A stray SERVERINFO must not change the layout mid-stream, nor stray MODELDEF the names."""
    client = _client_with_server(version=(4, 1))
    client.handle_datagram(nn.encode_server_info(nn.ServerInfo("X", (1, 0, 0, 0), (3, 0, 0, 0))), 1)
    client.handle_datagram(nn.encode_model_definitions(nn.ModelDefinitions((nn.RigidBodyDescription("evil", 1),)),
                                                       (4, 1)), 2)
    client.handle_datagram(_frame(1, [nn.RigidBodyData(1, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))]), 3)
    snap = client.snapshot()
    assert snap.counters.unexpected == 2 and snap.counters.malformed == 0
    assert snap.server_info.natnet_version[:2] == (4, 1) and snap.body("deck").latest.name == "deck"


def test_snapshot_is_immutable():
    client = _client_with_server()
    client.handle_datagram(_frame(1, [nn.RigidBodyData(1, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))]), 1)
    snap = client.snapshot()
    with pytest.raises(TypeError):
        snap.bodies[99] = None
    client.handle_datagram(_frame(2, []), 2)
    assert snap.body("deck").health.frames_missing == 0  # an old snapshot does not change


def test_history_maps_server_time_to_the_host_clock():
    """t = server time + the smallest (receive - server latency - server time) seen: jitter-free."""
    client = _client_with_server()
    for n, (t_srv, rx_s) in enumerate([(0.00, 100.004), (0.01, 100.012), (0.02, 100.030)], start=1):
        client.handle_datagram(_frame(n, [nn.RigidBodyData(1, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))], t_s=t_srv),
                               int(rx_s * 1e9))
    h = client.history("deck")
    assert np.allclose(h.t_s, [100.002, 100.012, 100.022], atol=1e-9)
    # a snapshot's pose is exposed at the same instant the history gives it (what the flight logs)
    snap = client.snapshot()
    assert snap.exposure_ns(snap.body("deck").last_tracked) == pytest.approx(100.022e9, abs=1)
    assert MocapSnapshot().exposure_ns(snap.body("deck").last_tracked) is None   # no frame yet: no mapping


# ---------------------------------------------------------------- configuration


def test_mocap_config_from_toml(tmp_path):
    f = tmp_path / "lab.toml"
    f.write_text('[mocap]\nserver_ip = "192.168.1.10"\ncommand_port = 1510\naxes = ["x", "y", "z"]\nstale_after_s = 0.05\n')
    cfg = load_mocap_config(f)
    assert cfg.server_ip == "192.168.1.10" and cfg.axes == MotiveAxes("x", "y", "z") and cfg.stale_after_s == 0.05


@pytest.mark.parametrize("table, key", [({"command_port": 0}, "mocap.command_port"),
                                        ({"axes": ["x", "x", "z"]}, "mocap.axes"),
                                        ({"server_ip": "motive"}, "mocap.server_ip"),
                                        ({"stale_after_s": -1}, "mocap.stale_after_s"),
                                        ({"rate": 100}, "mocap.rate")])
def test_mocap_config_errors_name_file_and_key(table, key):
    with pytest.raises(MocapConfigError) as exc:
        mocap_config_from_dict(table, "lab.toml")
    msg = str(exc.value)
    assert msg.startswith(f"lab.toml: {key}: found ") and "expected" in msg and "\n" not in msg


def test_ids_the_model_definitions_do_not_name_are_ignored():
    """A bit-flipped rigid-body id is not a ghost body: once the definitions are known, only their
    ids are read."""
    client = _client_with_server()
    q = (1.0, 0.0, 0.0, 0.0)
    client.handle_datagram(_frame(1, [nn.RigidBodyData(1, (0.0, 0.3, 0.0), q),
                                      nn.RigidBodyData(1 ^ 0x40, (5.0, 5.0, 5.0), q)]), 1)
    snap = client.snapshot()
    assert set(snap.bodies) == {1} and snap.counters.unknown_bodies == 1


def _deck_at(n, y_motive_m, q=(1.0, 0.0, 0.0, 0.0)):
    # Motive y up: (x, y, z) in Motive is (x, -z, y) in the world, so the deck's height is y
    return _frame(n, [nn.RigidBodyData(1, (0.0, y_motive_m, 0.0), q)], t_s=n / 120.0)


def test_a_pose_further_than_the_body_can_move_is_dropped_and_counted():
    client = _client_with_server()
    ms = 1_000_000
    for n in range(1, 4):     # 120 Hz, rising 1 mm a frame (0.12 m/s)
        client.handle_datagram(_deck_at(n, 0.3 + 0.001 * n), n * 8 * ms)
    # one corrupted pose 2 m off (10 m/s for 1/120 s allows 8.3 cm + 5 cm slack), then the stream goes on
    client.handle_datagram(_deck_at(4, 2.3), 32 * ms)
    client.handle_datagram(_deck_at(5, 0.305), 40 * ms)
    deck = client.snapshot().body("deck")
    assert deck.health.frames_jumped == 1 and deck.health.dropouts == 0 and deck.health.frames_missing == 0
    assert deck.last_tracked.frame_number == 5 and deck.last_tracked.p_world_m[2] == pytest.approx(0.305)
    assert 2.3 not in np.round(client.history("deck").p_world_m[:, 2], 6)
    # a flipped orientation (180 deg about x) in one frame: dropped as well
    client.handle_datagram(_deck_at(6, 0.306, (0.0, 1.0, 0.0, 0.0)), 48 * ms)
    assert client.snapshot().body("deck").health.frames_jumped == 2
    # within the bound: 6 cm in one frame (7.2 m/s) is motion, not a jump
    client.handle_datagram(_deck_at(7, 0.366), 56 * ms)
    assert client.snapshot().body("deck").last_tracked.frame_number == 7


def test_a_body_that_really_moved_is_followed_after_three_agreeing_poses():
    """Moved by hand while untracked for a frame: three poses in a row that agree with each other
    and not with the old one are the body, not a fault."""
    client = _client_with_server()
    ms = 1_000_000
    client.handle_datagram(_deck_at(1, 0.3), 8 * ms)
    for n in range(2, 5):
        client.handle_datagram(_deck_at(n, 1.5 + 0.001 * n), n * 8 * ms)
    deck = client.snapshot().body("deck")
    assert deck.health.frames_jumped == 2 and deck.health.jump_resyncs == 1
    assert deck.last_tracked.frame_number == 4 and deck.last_tracked.p_world_m[2] == pytest.approx(1.504)


def test_replies_count_only_from_the_servers_command_port_and_frames_from_its_address():
    """A model definition asked for but sent by another program (another port on the server's
    host) must not rename the bodies; a frame from another host is not the server's."""
    client = _client_with_server()
    server, other_port, other_host = ("127.0.0.1", 1510), ("127.0.0.1", 40000), ("10.0.0.9", 1511)
    client.request_model_definitions()
    ghost = nn.encode_model_definitions(nn.ModelDefinitions((nn.RigidBodyDescription("ghost", 7),)), (4, 1))
    client.handle_datagram(ghost, 5, other_port)
    c = client.snapshot().counters
    assert c.foreign == 1 and c.model_definitions == 1
    client.handle_datagram(_frame(1, [nn.RigidBodyData(7, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))]), 10, server)
    assert 7 not in client.snapshot().bodies and client.snapshot().counters.unknown_bodies == 1
    client.handle_datagram(_frame(2, [nn.RigidBodyData(1, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))]), 20, other_host)
    assert 1 not in client.snapshot().bodies and client.snapshot().counters.foreign == 2
    # the same from the server: the frame from its data port, the answer from its command port
    client.handle_datagram(_frame(3, [nn.RigidBodyData(1, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))]), 30, ("127.0.0.1", 1511))
    assert client.snapshot().body("deck").latest.tracking_valid
    client.handle_datagram(ghost, 40, server)
    assert client.snapshot().counters.model_definitions == 2 and client.snapshot().counters.foreign == 2


def test_garbled_frames_never_move_the_clock_mapping_or_the_times_of_the_history():
    """NatNet has no checksum: with one byte inverted in every other frame (timebase.faults's
    corruption, at every place of the frame in turn) the history's times stay those of the clean
    stream (within the offset's step, gcs.mocap.OFFSET_STEP_S) and keep increasing. Before the times
    were checked, one garbled timestamp moved the running-minimum offset by 1.8e13 s."""
    from gcs.mocap import OFFSET_STEP_S
    from timebase.faults import corrupted

    def client():
        c = MocapClient(MocapConfig(stale_after_s=0.2))
        c.send_connect()
        c.handle_datagram(nn.encode_server_info(nn.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0), 1_000_000_000)), 0)
        c.request_model_definitions()
        c.handle_datagram(nn.encode_model_definitions(nn.ModelDefinitions((nn.RigidBodyDescription("deck", 1),)),
                                                      (4, 1)), 0)
        return c

    def frame(n):
        t = n / 120.0
        exp_ns = int((100.0 + t) * 1e9)
        rb = nn.RigidBodyData(1, (0.3 * math.sin(t), 0.2, 1.0), tuple(euler_to_quat([0.1 * math.sin(t), 0.05, 0.3])))
        return nn.encode_frame(nn.FrameOfData(n, (rb,), timestamp_s=t, stamp_camera_mid_exposure=exp_ns,
                                              stamp_data_received=exp_ns, stamp_transmit=exp_ns + 3_000_000), (4, 1))

    clean, garbled = client(), client()
    n_bytes = len(frame(1))
    for n in range(1, 121 + 2 * 2 * n_bytes):
        rx_ns = int((100.0 + n / 120.0 + 0.004) * 1e9)
        clean.handle_datagram(frame(n), rx_ns)
        garbled.handle_datagram(corrupted(frame(n), n // 2) if n > 120 and n % 2 else frame(n), rx_ns)
    h0, h = clean.history("deck"), garbled.history("deck")
    assert h0.t_s[-1] == pytest.approx(100.0 + (120 + 4 * n_bytes) / 120.0 + 0.001, abs=1e-6)
    assert np.all(np.diff(h.t_s) > 0)
    assert abs(garbled._clock_offset_s - clean._clock_offset_s) <= OFFSET_STEP_S
    assert h.t_s[-1] == pytest.approx(h0.t_s[-1], abs=OFFSET_STEP_S)
    assert garbled.snapshot().counters.frames_untimely > 0
    # the clean stream loses nothing to the checks
    assert clean.snapshot().counters.frames_untimely == 0 and clean.snapshot().counters.frames == 120 + 4 * n_bytes
