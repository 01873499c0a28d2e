"""NatNet codec: round trips per version, byte layouts against the PyPI `natnet` decoder and a
hand-packed frame, and rejection of truncated / inconsistent packets."""

import struct

import pytest
from natnet.data_descriptions import DataDescriptions
from natnet.data_frame import DataFrame
from natnet.packet_buffer import PacketBuffer
from natnet.server_info import ServerInfo as RefServerInfo
from natnet.version import Version

from gcs import natnet as nn

VERSIONS = [(3, 0), (4, 0), (4, 1)]

# values exactly representable in float32, so a round trip compares equal
FRAME = nn.FrameOfData(
    frame_number=4242,
    rigid_bodies=(nn.RigidBodyData(1, (0.125, -0.25, 1.5), (0.5, 0.5, -0.5, 0.5), 0.0009765625, True),
                  nn.RigidBodyData(7, (2.0, 0.75, -3.0), (1.0, 0.0, 0.0, 0.0), 0.0, False)),
    marker_sets=(nn.MarkerSetData("deck", ((1.0, 2.0, 3.0), (4.0, 5.0, 6.0))), nn.MarkerSetData("all", ())),
    unlabeled_markers_m=((7.0, 8.0, 9.0),),
    skeletons=((5, (nn.RigidBodyData(3, (0.5, 0.5, 0.5), (0.0, 1.0, 0.0, 0.0), 0.0, True),)),),
    labeled_markers=(nn.LabeledMarker(65537, (1.0, 1.0, 1.0), 0.015625, 4, 0.0001220703125),),
    timecode=11, timecode_sub=3, timestamp_s=12.345678, stamp_camera_mid_exposure=10**12,
    stamp_data_received=10**12 + 5, stamp_transmit=10**12 + 99, precision_timestamp=(12, 2**31), params=0x02)

DEFS = nn.ModelDefinitions(
    rigid_bodies=(nn.RigidBodyDescription("deck", 1, -1, (0.0, 0.0, 0.0), ((0.5, 0.0, 0.0), (0.0, 0.25, 0.0)),
                                          (1, 2), ("Marker1", "Marker2")),
                  nn.RigidBodyDescription("vehicle", 2, -1, (0.0, 0.125, 0.0), ((0.0, 0.0, 0.5),), (1,), ("M1",))),
    marker_sets=(nn.MarkerSetDescription("deck", ("Marker1", "Marker2")),))


def _expected(frame, version):
    """What a version can carry: 3.0/4.0 have no precision timestamp."""
    return frame if version == (4, 1) else nn.FrameOfData(**{**frame.__dict__, "precision_timestamp": (0, 0)})


@pytest.mark.parametrize("version", VERSIONS)
def test_frame_round_trip(version):
    pkt = nn.decode_packet(nn.encode_frame(FRAME, version), version)
    assert pkt.message_id == nn.NAT_FRAMEOFDATA
    assert pkt.body == _expected(FRAME, version)
    assert pkt.body.tracked_models_changed and not pkt.body.is_recording


@pytest.mark.parametrize("version", VERSIONS)
def test_model_definitions_round_trip(version):
    got = nn.decode_packet(nn.encode_model_definitions(DEFS, version), version).body
    assert got.names_by_id() == {1: "deck", 2: "vehicle"}
    assert got.marker_sets == DEFS.marker_sets
    if version == (3, 0):  # marker names arrived with NatNet 4.0
        assert all(rb.marker_names == () for rb in got.rigid_bodies)
        assert [rb.marker_offsets_m for rb in got.rigid_bodies] == [rb.marker_offsets_m for rb in DEFS.rigid_bodies]
    else:
        assert got.rigid_bodies == DEFS.rigid_bodies


@pytest.mark.parametrize("version", VERSIONS)
def test_frame_bytes_decode_with_the_pypi_natnet_decoder(version):
    """An independent decoder (PyPI natnet 0.3.0) reads our bytes to the same values."""
    data = nn.encode_frame(FRAME, version)
    buf = PacketBuffer(data)
    assert buf.read_uint16() == nn.NAT_FRAMEOFDATA and buf.read_uint16() == len(data) - 4
    ref = DataFrame.read_from_buffer(buf, Version(*version))
    assert ref.prefix.frame_number == FRAME.frame_number
    for mine, theirs in zip(FRAME.rigid_bodies, ref.rigid_bodies, strict=True):
        w, x, y, z = mine.q_motive
        assert (theirs.id_num, theirs.pos, theirs.rot) == (mine.id, mine.p_motive_m, (x, y, z, w))
        assert theirs.tracking_valid == mine.tracking_valid and theirs.marker_error == mine.marker_error_m
    assert [(m.model_name, m.marker_pos_list) for m in ref.marker_sets] == [(m.name, m.positions_m) for m in FRAME.marker_sets]
    assert ref.unlabeled_marker_pos == FRAME.unlabeled_markers_m
    assert ref.skeletons[0].id_num == 5 and ref.skeletons[0].rigid_bodies[0].pos == (0.5, 0.5, 0.5)
    assert ref.labeled_markers[0].id_num == 65537 and ref.labeled_markers[0].residual == 0.0001220703125
    assert ref.suffix.timestamp == FRAME.timestamp_s
    assert ref.suffix.stamp_transmit == FRAME.stamp_transmit
    if version != (4, 1):  # natnet 0.3.0 does not read 4.1's precision timestamp, so its params are off there
        assert ref.suffix.tracked_models_changed
    # natnet stops at the params; what is left is our 4-byte end tag (+ 8 precision bytes in 4.1)
    assert len(data) - buf.pointer == (12 if version == (4, 1) else 4)


@pytest.mark.parametrize("version", VERSIONS)
def test_model_definitions_decode_with_the_pypi_natnet_decoder(version):
    data = nn.encode_model_definitions(DEFS, version)
    buf = PacketBuffer(data)
    buf.read_uint16(), buf.read_uint16()
    ref = DataDescriptions.read_from_buffer(buf, Version(*version))
    assert buf.pointer == len(data)
    assert [(rb.name, rb.id_num) for rb in ref.rigid_bodies] == [("deck", 1), ("vehicle", 2)]
    assert [m.pos for m in ref.rigid_bodies[0].markers] == [(0.5, 0.0, 0.0), (0.0, 0.25, 0.0)]
    assert ref.marker_sets[0].marker_names == ("Marker1", "Marker2")


def test_server_info_round_trip_and_reference_decoder():
    info = nn.ServerInfo("Motive", (3, 1, 2, 0), (4, 1, 0, 0), 10**9, 1511, False, "239.255.42.99")
    data = nn.encode_server_info(info)
    assert nn.decode_packet(data).body == info
    buf = PacketBuffer(data)
    buf.read_uint16(), buf.read_uint16()
    ref = RefServerInfo.read_from_buffer(buf, None)
    assert ref.application_name == "Motive" and ref.nat_net_protocol_version == Version(4, 1, 0, 0)


def test_hand_packed_3_0_frame_decodes():
    """A frame packed field by field from the NatNet 3.0 layout, independently of the encoder."""
    body = struct.pack("<i", 9)                                    # frame number
    body += struct.pack("<i", 0)                                   # marker sets
    body += struct.pack("<i", 0)                                   # unlabeled markers
    body += struct.pack("<i", 1) + struct.pack("<i3f4ffh", 3, 1.0, 2.0, 3.0, 0.0, 0.0, 0.6, 0.8, 0.5e-3, 1)
    body += struct.pack("<i", 0) + struct.pack("<i", 0)            # skeletons, labeled markers
    body += struct.pack("<i", 1) + struct.pack("<ii", 4, 1) + struct.pack("<i2f", 2, 1.5, 2.5)  # one force plate
    body += struct.pack("<i", 0)                                   # devices
    body += struct.pack("<IIdQQQh", 0, 0, 1.25, 1, 2, 3, 0) + b"\0\0\0\0"
    frame = nn.decode_packet(struct.pack("<HH", 7, len(body)) + body, (3, 0)).body
    rb = frame.rigid_bodies[0]
    assert frame.frame_number == 9 and frame.n_force_plates == 1 and frame.timestamp_s == 1.25
    assert rb.id == 3 and rb.p_motive_m == (1.0, 2.0, 3.0) and rb.tracking_valid
    assert rb.q_motive == pytest.approx((0.8, 0.0, 0.0, 0.6))      # wire (x, y, z, w) -> (w, x, y, z)


@pytest.mark.parametrize("version", VERSIONS)
def test_every_truncation_is_rejected(version):
    data = nn.encode_frame(FRAME, version)
    for n in range(len(data)):
        with pytest.raises(nn.MalformedPacket):
            nn.decode_packet(data[:n], version)


@pytest.mark.parametrize("version", VERSIONS)
def test_every_truncated_payload_with_a_consistent_header_is_rejected(version):
    """Truncations that also fix the header's size field must fail inside the payload (not the
    last 4 bytes: the end tag is optional)."""
    data = nn.encode_frame(FRAME, version)
    payload = data[4:]
    for n in range(len(payload) - 4):
        with pytest.raises(nn.MalformedPacket):
            nn.decode_packet(struct.pack("<HH", 7, n) + payload[:n], version)


def test_header_size_mismatch_and_unknown_id():
    data = nn.encode_frame(FRAME, (4, 1))
    with pytest.raises(nn.MalformedPacket, match="payload bytes"):
        nn.decode_packet(data + b"\0", (4, 1))
    with pytest.raises(nn.UnknownMessage):
        nn.decode_packet(nn.encode_message(77, b"abc"))


def test_impossible_count_fails_fast():
    """A count of 2^31-1 rigid bodies must be refused before any loop."""
    body = struct.pack("<iii", 1, 0, 0) + struct.pack("<i", 2**31 - 1) + b"\0" * 64
    with pytest.raises(nn.MalformedPacket, match="does not fit"):
        nn.decode_frame(body, (3, 0))


def test_4_1_byte_count_must_match_its_items():
    data = bytearray(nn.encode_frame(FRAME, (4, 1)))
    # the marker-set byte count sits after frame number (4) and marker-set count (4), past the header
    struct.pack_into("<I", data, 4 + 8, struct.unpack_from("<I", data, 4 + 8)[0] - 1)
    with pytest.raises(nn.MalformedPacket, match="byte count"):
        nn.decode_packet(bytes(data), (4, 1))


def test_unsupported_version_is_named():
    with pytest.raises(ValueError, match="2.9"):
        nn.layout((2, 9))
    with pytest.raises(ValueError, match="4.2"):
        nn.encode_frame(FRAME, (4, 2))
