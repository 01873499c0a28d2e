"""Fuzz: random and mutated packets (seeded, bounded) into the decoder and into a running reader.

The decoder may only return a packet or raise MalformedPacket / UnknownMessage; the running
reader must count what it dropped, keep its thread alive and decode valid frames afterwards."""

import socket
import struct
import time

import numpy as np
import pytest

from gcs import natnet as nn
from gcs.mocap import MocapClient, MocapConfig
from planner.platform import platform_pose_series
from planner.scenario import load_scenario, scenarios_dir
from sim.natnet_server import EmulatedBody, EmulatorConfig, NatNetEmulator, motion_source

DECK = load_scenario(scenarios_dir() / "lab-deck.toml").platform
VERSIONS = [(3, 0), (4, 0), (4, 1)]


def _seeds(version):
    """Valid packets of every kind the reader handles, as mutation seeds."""
    emu = NatNetEmulator(motion_source(DECK), (EmulatedBody("deck", 1), EmulatedBody("vehicle", 2)),
                         EmulatorConfig(version=version, position_noise_m=1e-3))
    frames = [nn.encode_frame(emu.make_frame(0.01 * i), version) for i in range(3)]
    frames.append(nn.encode_frame(nn.FrameOfData(
        1, emu.make_frame(0.0).rigid_bodies, skeletons=((4, emu.make_frame(0.0).rigid_bodies),),
        labeled_markers=(nn.LabeledMarker(1, (0.0, 0.0, 0.0)),), unlabeled_markers_m=((1.0, 2.0, 3.0),)), version))
    return frames + [nn.encode_model_definitions(emu.model_definitions(), version),
                     nn.encode_server_info(nn.ServerInfo("Motive", (3, 1, 0, 0), (*version, 0, 0), 10**9, 1511, False,
                                                         "239.255.42.99"))]


def _mutate(rng: np.random.Generator, data: bytes, fix_header: bool) -> bytes:
    b = bytearray(data)
    op = rng.integers(0, 6)
    if op == 0:  # flip bytes
        for i in rng.integers(0, len(b), rng.integers(1, 9)):
            b[i] ^= int(rng.integers(1, 256))
    elif op == 1:  # truncate
        b = b[:int(rng.integers(0, len(b)))]
    elif op == 2:  # insert junk
        i = int(rng.integers(0, len(b) + 1))
        b[i:i] = rng.bytes(int(rng.integers(1, 16)))
    elif op == 3:  # delete a slice
        i = int(rng.integers(0, len(b)))
        del b[i:i + int(rng.integers(1, 16))]
    elif op == 4 and len(b) >= 8:  # an aligned int32 set to an extreme (counts, sizes, ids)
        i = 4 + 4 * int(rng.integers(0, (len(b) - 4) // 4))
        if i + 4 <= len(b):
            struct.pack_into("<i", b, i, int(rng.choice([-1, 0, 1, 2**31 - 1, -2**31, 65535, int(rng.integers(0, 2**31))])))
    else:  # splice two halves of the packet
        i, j = sorted(int(x) for x in rng.integers(0, len(b), 2))
        b = b[:i] + b[j:] + b[i:j]
    if fix_header and len(b) >= 4:  # a consistent header makes the payload parser do the work
        struct.pack_into("<H", b, 2, min(len(b) - 4, 0xFFFF))
    return bytes(b)


def _random_packet(rng: np.random.Generator) -> bytes:
    n = int(rng.integers(0, 400))
    body = rng.bytes(n)
    msg = int(rng.choice([nn.NAT_FRAMEOFDATA, nn.NAT_MODELDEF, nn.NAT_SERVERINFO, nn.NAT_RESPONSE,
                          nn.NAT_MESSAGESTRING, int(rng.integers(0, 65536))]))
    return struct.pack("<HH", msg, n if rng.random() < 0.8 else int(rng.integers(0, 65536))) + body


@pytest.mark.parametrize("version", VERSIONS)
def test_decoder_only_raises_its_own_errors(version):
    rng = np.random.default_rng(20240605 + version[0] * 10 + version[1])
    seeds = _seeds(version)
    outcomes = {"ok": 0, "malformed": 0, "unknown": 0}
    for i in range(4000):
        if i % 4 == 0:
            data = _random_packet(rng)
        else:
            data = _mutate(rng, seeds[int(rng.integers(0, len(seeds)))], fix_header=bool(rng.random() < 0.7))
        try:
            nn.decode_packet(data, version)
            outcomes["ok"] += 1
        except nn.MalformedPacket:
            outcomes["malformed"] += 1
        except nn.UnknownMessage:
            outcomes["unknown"] += 1
    # the fuzz must exercise every outcome, else it proves little
    assert all(v > 50 for v in outcomes.values()), outcomes


def test_running_reader_survives_fuzz_and_keeps_decoding():
    version = (4, 1)
    rng = np.random.default_rng(7)
    seeds = _seeds(version)
    packets = [_random_packet(rng) if i % 3 == 0 else _mutate(rng, seeds[int(rng.integers(0, len(seeds)))], True)
               for i in range(1500)]
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    emu = NatNetEmulator(motion_source(DECK), (EmulatedBody("deck", 1),), EmulatorConfig(version=version, rate_hz=100))
    client = MocapClient(MocapConfig(command_port=0))
    try:
        emu.start()
        client = MocapClient(MocapConfig(command_port=emu.command_port))
        client.start()
        end = time.monotonic() + 3.0
        while client.snapshot().counters.frames < 5 and time.monotonic() < end:
            time.sleep(0.01)
        before = client.snapshot().counters
        for k in range(0, len(packets), 50):  # in bursts, so the socket buffer is not the test
            for p in packets[k:k + 50]:
                sender.sendto(p, client.local_address)
            time.sleep(0.005)
        end = time.monotonic() + 3.0
        while client.snapshot().counters.datagrams < before.datagrams + len(packets) and time.monotonic() < end:
            time.sleep(0.01)
        mid = client.snapshot().counters
        end = time.monotonic() + 3.0
        while client.snapshot().counters.frames < mid.frames + 20 and time.monotonic() < end:
            time.sleep(0.01)
        after = client.snapshot()
        assert client._thread is not None and client._thread.is_alive()
    finally:
        client.close()
        emu.close()
        sender.close()
    c = after.counters
    assert c.internal_errors == 0 and c.callback_errors == 0
    assert c.datagrams >= before.datagrams + len(packets)
    assert c.malformed > before.malformed + 500 and c.unknown > before.unknown
    assert c.frames >= mid.frames + 20                     # still decoding the real stream
    deck = after.body("deck")
    assert deck.latest.tracking_valid and deck.latest.name == "deck"
    P, _ = platform_pose_series(DECK, np.array([deck.latest.server_time_s]))
    assert np.allclose(deck.latest.p_world_m, P[0], atol=2e-6)  # the latest pose is a real one
    # no ghost bodies from bit-flipped ids (before: ids 0 and 2 beside the deck's 1)
    assert set(after.bodies) == {1} and c.unknown_bodies > 0, (sorted(after.bodies), c.unknown_bodies)
