"""The dry-run CAN transport (rig/udp_can.py): real CAN frames over unicast UDP on 127.0.0.1.

Every bus binds an ephemeral port; nothing multicasts. CANopen runs over it unchanged: SDO
transfers, the driver's PDO mapping, SYNC and heartbeats against the emulated CiA 402 drives.
"""

from __future__ import annotations

import socket
import time

import can
import canopen
import numpy as np
import pytest

from rig.app import _probe
from rig.bus import CanBus, RigBusError
from rig.config import BusSettings, RigConfigError, bus_settings, default_eds_path
from rig.kinematics import DeckPose, inverse_kinematics
from rig.rig import Rig
from rig.udp_can import UdpCanBus, UdpCanError, decode_datagram, encode_message
from sim.rig_emulator import SoftwareRig


def _recv(bus: can.BusABC, timeout_s: float = 2.0) -> can.Message | None:
    return bus.recv(timeout_s)


@pytest.fixture
def server():
    b = UdpCanBus("listen:127.0.0.1:0")
    yield b
    b.shutdown()


def _client(server: UdpCanBus) -> UdpCanBus:
    return UdpCanBus(f"127.0.0.1:{server.local_address[1]}")


@pytest.mark.parametrize("msg", [
    can.Message(arbitration_id=0x601, data=bytes([0x40, 0x41, 0x60, 0, 0, 0, 0, 0]), is_extended_id=False, timestamp=12.5),
    can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02", is_extended_id=True, timestamp=1.0),
    can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=6, is_extended_id=False),
    can.Message(arbitration_id=0x00000004, is_error_frame=True, is_extended_id=True, data=bytes(8)),
    can.Message(arbitration_id=0x123, is_fd=True, bitrate_switch=True, error_state_indicator=True, data=bytes(range(48)),
                is_extended_id=False),
    can.Message(arbitration_id=0x80, data=b"", is_extended_id=False),
])
def test_frames_round_trip_with_every_flag(msg):
    kind, back = decode_datagram(encode_message(msg))
    assert kind == 0
    assert back.equals(msg, timestamp_delta=0.0, check_direction=False, check_channel=False)
    assert back.dlc == msg.dlc and bytes(back.data) == bytes(msg.data)


@pytest.mark.parametrize("data", [b"", b"CU", b"XX\x01\x00" + bytes(14), b"CU\x02\x00" + bytes(14), b"CU\x01\x07",
                                  b"CU\x01\x00" + bytes(5),
                                  b"CU\x01\x00" + (0x800).to_bytes(4, "little") + bytes([0, 0]) + bytes(8),
                                  b"CU\x01\x00" + (0x100).to_bytes(4, "little") + bytes([0, 9]) + bytes(8) + bytes(9)])
def test_malformed_datagrams_raise_value_error(data):
    with pytest.raises(ValueError):
        decode_datagram(data)


def test_frames_flow_both_ways_and_a_server_relays_between_clients(server):
    a, b = _client(server), _client(server)
    try:
        deadline = time.monotonic() + 2.0
        while len(server.peers()) < 2 and time.monotonic() < deadline:   # the hellos arrive
            server.recv(0.05)
        assert set(server.peers()) == {a.local_address, b.local_address}
        a.send(can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False))
        t_sent = time.time()
        got = _recv(server)
        assert got.arbitration_id == 0x701 and bytes(got.data) == b"\x05" and got.is_rx
        assert abs(got.timestamp - t_sent) < 0.5                # stamped by the sender when sent
        relayed = _recv(b)                      # b is on the same "bus" and hears a's frame
        assert relayed.arbitration_id == 0x701
        server.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        assert _recv(a).arbitration_id == 0x80 and _recv(b).arbitration_id == 0x80
        assert a.recv(0.1) is None              # a never hears its own frame back
        b.shutdown()                            # goodbye: the server forgets b at once
        deadline = time.monotonic() + 2.0
        while b.local_address in server.peers() and time.monotonic() < deadline:
            server.recv(0.05)
        assert server.peers() == (a.local_address,)
    finally:
        a.shutdown()
        b.shutdown()


def test_garbage_and_strangers_are_counted_and_dropped(server):
    c = _client(server)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        stranger.bind(("127.0.0.1", 0))
        stranger.sendto(b"not a frame", server.local_address)
        stranger.sendto(encode_message(can.Message(arbitration_id=0x1, data=b"", is_extended_id=False)), c.local_address)
        c.send(can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False))
        assert _recv(server).arbitration_id == 0x181
        assert server.malformed == 1
        server.send(can.Message(arbitration_id=0x182, data=b"\x02", is_extended_id=False))
        assert _recv(c).arbitration_id == 0x182   # the stranger's frame was not delivered
        assert c.foreign == 1
    finally:
        stranger.close()
        c.shutdown()


def test_a_server_without_peers_drops_frames(server):
    server.send(can.Message(arbitration_id=0x700 + 1, data=b"\x7f", is_extended_id=False))
    assert server.dropped_tx == 1 and server.sent == 0


@pytest.mark.parametrize("channel, words", [
    ("localhost:4000", "IPv4 address"), ("239.255.42.99:4000", "unicast"), ("127.0.0.1", "HOST:PORT"),
    ("127.0.0.1:http", "port from 0 to 65535"), ("127.0.0.1:70000", "port from 0 to 65535"),
    ("127.0.0.1:0", "not 0"),
])
def test_bad_channels_are_one_line_errors(channel, words):
    with pytest.raises(UdpCanError, match=words) as e:
        UdpCanBus(channel)
    assert "\n" not in str(e.value)
    if channel != "127.0.0.1:0":
        with pytest.raises(RigConfigError, match=words):
            bus_settings("udp", channel, 500_000)
    with pytest.raises(RigBusError, match=r"^cannot open CAN bus udp:"):
        CanBus(BusSettings("udp", channel)).open()


def test_udp_is_a_bus_setting():
    assert bus_settings("udp", "127.0.0.1:47000", 500_000) == BusSettings("udp", "127.0.0.1:47000", 500_000)


def test_canopen_sdo_upload_and_download_between_two_processes_worth_of_buses(server):
    """A LocalNode behind the server, a RemoteNode through a CanBus client: expedited and
    segmented SDO transfers as real frames."""
    local_net = canopen.Network(server)
    local_net.connect()
    node = canopen.LocalNode(5, str(default_eds_path()))
    local_net.add_node(node)
    cb = CanBus(BusSettings("udp", f"127.0.0.1:{server.local_address[1]}")).open()
    try:
        remote = canopen.RemoteNode(5, str(default_eds_path()))
        cb.network.add_node(remote)
        remote.sdo.RESPONSE_TIMEOUT = 1.0
        assert remote.sdo[0x1000].raw == node.sdo[0x1000].raw          # upload (expedited)
        remote.sdo[0x6081].raw = 123456                                # download (expedited)
        assert node.sdo[0x6081].raw == 123456
        remote.sdo.download(0x6083, 0, (654321).to_bytes(4, "little"), force_segment=True)   # segmented
        assert node.sdo[0x6083].raw == 654321
        assert remote.sdo.upload(0x6083, 0) == (654321).to_bytes(4, "little")
    finally:
        cb.close()
        local_net.disconnect()


def test_probe_pdo_sync_and_motion_against_the_emulated_drives_over_udp(cfg):
    """`rig status`'s probe, then the driver (PDO mapping, SYNC, heartbeats, the watchdog)
    homing and moving the software rig, all through CanBus over UDP."""
    sr = SoftwareRig(cfg, bus=UdpCanBus("listen:127.0.0.1:0")).start()
    settings = BusSettings("udp", f"127.0.0.1:{sr.bus.local_address[1]}")
    try:
        cb = CanBus(settings).open()
        try:
            rows = _probe(cfg, cb)
        finally:
            cb.close()
        assert [r.node_id for r in rows] == [1, 2, 3]
        # booted, not configured: no heartbeat producer yet (0x1017 = 0), state over SDO only
        assert all(r.state == "SWITCH ON DISABLED" and r.position_counts is not None and not r.homed
                   for r in rows), rows
        with Rig(cfg, CanBus(settings).open()) as rig:
            rig.home()
            target = DeckPose(0.17, 0.1, -0.05)
            res = rig.move_to(target)
            q_true = np.array(sr.true_joints())
            q_target = inverse_kinematics(cfg, target)
            for i, ax in enumerate(cfg.axes):
                assert abs(q_true[i] - q_target[i]) <= ax.position_tolerance, ax.name
                assert abs(res.joint_error[i]) <= ax.position_tolerance, ax.name
            n0 = rig.bus.sync_count
            time.sleep(0.1)
            assert rig.bus.sync_count - n0 >= 5                        # background SYNC at 100 Hz
            assert rig.fault is None
    finally:
        sr.close()


def test_received_frames_log_to_candump_and_read_back(tmp_path):
    """Received frames carry the channel as given (one token), so a candump -L log reads back."""
    import can
    from rig.udp_can import UdpCanBus
    from flightlog.reader import read_candump
    srv = UdpCanBus("listen:127.0.0.1:0")
    cli = UdpCanBus(f"127.0.0.1:{srv.local_address[1]}")
    try:
        path = tmp_path / "can.log"
        w = can.CanutilsLogWriter(str(path))
        cli.send(can.Message(arbitration_id=0x601, data=b"\x40\x00\x10\x00", is_extended_id=False))
        msg = None
        for _ in range(200):
            msg = srv.recv(0.01)
            if msg is not None and msg.arbitration_id == 0x601:
                break
        assert msg is not None and " " not in str(msg.channel)
        w.on_message_received(msg)
        w.stop()
        frames = read_candump(path)
        assert len(frames) == 1 and frames[0].arbitration_id == 0x601 and bytes(frames[0].data) == b"\x40\x00\x10\x00"
    finally:
        cli.shutdown()
        srv.shutdown()


def test_a_participant_closing_the_bus_on_a_lockstep_clock_ends_its_receive_thread(tmp_path):
    """python-can's notifier thread waits for frames on the clock; the bus's close joins it. Joined
    while the closing thread held the clock, neither could move: the close hung until python-can's
    5 s join timeout, the thread was left alive, and a dry run's rig process was terminated before
    it had written its last CAN frames."""
    import threading

    import timebase
    from rig.udp_can import UdpCanBus
    from timebase.lockstep import MasterProcess
    master = MasterProcess(tmp_path / "clock", rate=0.0)
    old = timebase.install(master.clock)
    server = UdpCanBus("listen:127.0.0.1:0")
    out = {}
    try:
        def main():
            with timebase.participant("rig-main"):
                bus = CanBus(BusSettings("udp", f"127.0.0.1:{server.local_address[1]}", 500_000)).open()
                timebase.sleep(0.05)
                notifier = bus.network.notifier
                bus.close()
                out["rx_alive"] = [t.is_alive() for t in notifier._readers if isinstance(t, threading.Thread)]
        th = threading.Thread(target=main, name="rig-main")
        th.start()
        th.join(30.0)
        assert not th.is_alive(), "close never returned"
        assert out["rx_alive"] == [False], out
    finally:
        timebase.install(old)
        server.shutdown()
        master.stop()
