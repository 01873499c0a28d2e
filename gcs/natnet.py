"""NatNet packets (OptiTrack Motive's streaming protocol): encode and decode, pure (no sockets).

Every packet is ``uint16 message id, uint16 payload bytes, payload``, little-endian. The frame
layouts written and read here are NatNet 3.0, 4.0 and 4.1:

* 3.0 and 4.0 frames are identical; 4.0 model definitions add marker names to rigid bodies.
* 4.1 adds a ``uint32`` byte count after every list count of a frame and after every dataset
  type of the model definitions, the asset list (after skeletons), and a precision timestamp
  (``uint32`` seconds, ``uint32`` fraction) in the frame suffix.

Positions are in Motive's frame (metres, y up by default; see :mod:`frames` for the world
frame, and :class:`MotiveAxes` at the end of this module for the per-lab mapping into it). On the
wire a quaternion is ``(qx, qy, qz, qw)``; every quaternion in this module's dataclasses is
scalar-first ``(w, x, y, z)`` as everywhere in the project.

Anything that does not parse raises :class:`MalformedPacket` (truncated, inconsistent sizes,
impossible counts, bad strings); an unknown message id raises :class:`UnknownMessage`. Counts
are checked against the bytes left before any loop, so a corrupted count cannot make the
decoder spin.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from frames import matrix_to_quat, quat_to_matrix

# message ids (NatNet SDK names)
NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

KNOWN_MESSAGES = frozenset({NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST, NAT_RESPONSE, NAT_REQUEST_MODELDEF,
                            NAT_MODELDEF, NAT_REQUEST_FRAMEOFDATA, NAT_FRAMEOFDATA, NAT_MESSAGESTRING,
                            NAT_DISCONNECT, NAT_KEEPALIVE, NAT_UNRECOGNIZED_REQUEST})

SUPPORTED_VERSIONS = ((3, 0), (4, 0), (4, 1))
MAX_PAYLOAD_BYTES = 0xFFFF

# dataset types of the model definitions
DESC_MARKERSET = 0
DESC_RIGIDBODY = 1
DESC_SKELETON = 2
DESC_FORCEPLATE = 3
DESC_DEVICE = 4
DESC_CAMERA = 5
DESC_ASSET = 6

_HDR = struct.Struct("<HH")
_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_F32 = struct.Struct("<f")
_V3 = struct.Struct("<3f")
_RB = struct.Struct("<i3f4ffh")          # id, x y z, qx qy qz qw, mean error, params: 38 bytes
_LM = struct.Struct("<i3ffhf")           # id, x y z, size, params, residual: 26 bytes
_SUFFIX_HEAD = struct.Struct("<IIdQQQ")  # timecode, subframe, timestamp, 3 high-res stamps
_PRECISION = struct.Struct("<II")
_H = struct.Struct("<h")
_EOD = b"\x00\x00\x00\x00"               # Motive ends a frame with a zero end-of-data tag

Vec3 = tuple[float, float, float]


class MalformedPacket(ValueError):
    """A packet that cannot be decoded (truncated, inconsistent, impossible counts)."""


class UnknownMessage(ValueError):
    """A well-formed header with a message id this module does not know."""


def layout(version) -> tuple[int, int]:
    """The frame layout (3, 0), (4, 0) or (4, 1) used for a NatNet version (any 3.x is 3.0)."""
    major, minor = int(version[0]), int(version[1])
    if major == 3:
        return (3, 0)
    if (major, minor) in ((4, 0), (4, 1)):
        return (major, minor)
    raise ValueError(f"NatNet version {major}.{minor}: expected one of 3.x, 4.0, 4.1")


# ---------------------------------------------------------------- data


@dataclass(frozen=True)
class RigidBodyData:
    """One rigid body of a frame, in Motive's frame: position (m), quaternion (w, x, y, z)."""

    id: int
    p_motive_m: Vec3
    q_motive: tuple[float, float, float, float]
    marker_error_m: float = 0.0
    tracking_valid: bool = True


@dataclass(frozen=True)
class MarkerSetData:
    name: str
    positions_m: tuple[Vec3, ...] = ()


@dataclass(frozen=True)
class LabeledMarker:
    id: int
    p_motive_m: Vec3
    size_m: float = 0.014
    params: int = 0
    residual_m: float = 0.0


@dataclass(frozen=True)
class FrameOfData:
    """A NAT_FRAMEOFDATA packet. Stamps are server high-res clock ticks (see ServerInfo)."""

    frame_number: int
    rigid_bodies: tuple[RigidBodyData, ...] = ()
    marker_sets: tuple[MarkerSetData, ...] = ()
    unlabeled_markers_m: tuple[Vec3, ...] = ()
    skeletons: tuple[tuple[int, tuple[RigidBodyData, ...]], ...] = ()
    labeled_markers: tuple[LabeledMarker, ...] = ()
    n_assets: int = 0          # decoded and skipped: the ground station does not use them
    n_force_plates: int = 0
    n_devices: int = 0
    timecode: int = 0
    timecode_sub: int = 0
    timestamp_s: float = 0.0   # seconds on the server's clock
    stamp_camera_mid_exposure: int = 0
    stamp_data_received: int = 0
    stamp_transmit: int = 0
    precision_timestamp: tuple[int, int] = (0, 0)  # 4.1 only: seconds, fraction of 2^32
    params: int = 0

    @property
    def is_recording(self) -> bool:
        return bool(self.params & 0x01)

    @property
    def tracked_models_changed(self) -> bool:
        return bool(self.params & 0x02)


@dataclass(frozen=True)
class ServerInfo:
    """The NAT_SERVERINFO answer to NAT_CONNECT."""

    app_name: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    high_res_clock_hz: int | None = None   # the rest is optional on the wire (newer servers)
    data_port: int | None = None
    is_multicast: bool | None = None
    multicast_group: str | None = None


@dataclass(frozen=True)
class RigidBodyDescription:
    name: str
    id: int
    parent_id: int = -1
    offset_m: Vec3 = (0.0, 0.0, 0.0)
    marker_offsets_m: tuple[Vec3, ...] = ()
    marker_active_labels: tuple[int, ...] = ()
    marker_names: tuple[str, ...] = ()  # 4.0 and later


@dataclass(frozen=True)
class MarkerSetDescription:
    name: str
    marker_names: tuple[str, ...] = ()


@dataclass(frozen=True)
class ModelDefinitions:
    """A NAT_MODELDEF packet: rigid bodies (name <-> id) and marker sets; others counted only."""

    rigid_bodies: tuple[RigidBodyDescription, ...] = ()
    marker_sets: tuple[MarkerSetDescription, ...] = ()
    n_other: int = 0

    def names_by_id(self) -> dict[int, str]:
        return {rb.id: rb.name for rb in self.rigid_bodies}


@dataclass(frozen=True)
class Packet:
    """A decoded packet: the message id and what it carries (a dataclass, str, int or bytes)."""

    message_id: int
    body: object = field(default=None)


# ---------------------------------------------------------------- reading


class _Reader:
    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: memoryview, pos: int = 0, end: int | None = None):
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end

    def left(self) -> int:
        return self.end - self.pos

    def need(self, n: int, what: str) -> None:
        if n < 0 or self.pos + n > self.end:
            raise MalformedPacket(f"truncated: {what} needs {n} bytes at offset {self.pos}, {self.left()} left")

    def unpack(self, st: struct.Struct, what: str):
        self.need(st.size, what)
        v = st.unpack_from(self.buf, self.pos)
        self.pos += st.size
        return v

    def u32(self, what: str) -> int:
        return self.unpack(_U32, what)[0]

    def i32(self, what: str) -> int:
        return self.unpack(_I32, what)[0]

    def count(self, what: str, min_item_bytes: int) -> int:
        n = self.i32(what)
        if n < 0 or n * min_item_bytes > self.left():
            raise MalformedPacket(f"{what} = {n} does not fit in the {self.left()} bytes left")
        return n

    def string(self, what: str) -> str:
        i = bytes(self.buf[self.pos:self.end]).find(b"\x00")
        if i < 0:
            raise MalformedPacket(f"truncated: {what} has no terminating NUL")
        raw = bytes(self.buf[self.pos:self.pos + i])
        self.pos += i + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise MalformedPacket(f"{what} is not UTF-8") from None

    def fixed_string(self, n: int, what: str) -> str:
        self.need(n, what)
        raw = bytes(self.buf[self.pos:self.pos + n]).split(b"\x00", 1)[0]
        self.pos += n
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise MalformedPacket(f"{what} is not UTF-8") from None

    def vec3s(self, n: int, what: str) -> tuple[Vec3, ...]:
        self.need(12 * n, what)
        vals = struct.unpack_from(f"<{3 * n}f", self.buf, self.pos)
        self.pos += 12 * n
        return tuple(vals[i:i + 3] for i in range(0, 3 * n, 3))


def _rigid_body(vals) -> RigidBodyData:
    rb_id, x, y, z, qx, qy, qz, qw, err, params = vals
    return RigidBodyData(rb_id, (x, y, z), (qw, qx, qy, qz), err, bool(params & 0x01))


def _section(r: _Reader, v41: bool, what: str, min_item_bytes: int):
    """Read a list count (and its 4.1 byte count); returns (count, end offset or None)."""
    n = r.count(f"{what} count", min_item_bytes)
    if not v41:
        return n, None
    size = r.u32(f"{what} byte count")
    if size > r.left() or size < n * min_item_bytes:
        raise MalformedPacket(f"{what} byte count {size} is impossible for {n} items and {r.left()} bytes left")
    return n, r.pos + size


def _end_section(r: _Reader, end: int | None, what: str) -> None:
    if end is not None and r.pos != end:
        raise MalformedPacket(f"{what}: byte count says it ends at {end}, its items end at {r.pos}")


def _skip_channels(r: _Reader, what: str) -> None:
    r.i32(f"{what} id")
    n_ch = r.count(f"{what} channel count", 4)
    for _ in range(n_ch):
        n_frames = r.count(f"{what} channel frame count", 4)
        r.need(4 * n_frames, f"{what} channel data")
        r.pos += 4 * n_frames


def decode_frame(payload, version) -> FrameOfData:
    """The payload of a NAT_FRAMEOFDATA packet (without the 4-byte header)."""
    lay = layout(version)
    v41 = lay == (4, 1)
    r = _Reader(memoryview(payload))
    frame_number = r.i32("frame number")

    n, end = _section(r, v41, "marker sets", 5)
    marker_sets = []
    for _ in range(n):
        name = r.string("marker set name")
        m = r.count("marker set marker count", 12)
        marker_sets.append(MarkerSetData(name, r.vec3s(m, "marker set markers")))
    _end_section(r, end, "marker sets")

    n, end = _section(r, v41, "unlabeled markers", 12)
    unlabeled = r.vec3s(n, "unlabeled markers")
    _end_section(r, end, "unlabeled markers")

    n, end = _section(r, v41, "rigid bodies", _RB.size)
    bodies = tuple(_rigid_body(r.unpack(_RB, "rigid body")) for _ in range(n))
    _end_section(r, end, "rigid bodies")

    n, end = _section(r, v41, "skeletons", 8)
    skeletons = []
    for _ in range(n):
        sk_id = r.i32("skeleton id")
        m = r.count("skeleton rigid body count", _RB.size)
        skeletons.append((sk_id, tuple(_rigid_body(r.unpack(_RB, "skeleton rigid body")) for _ in range(m))))
    _end_section(r, end, "skeletons")

    n_assets = 0
    if v41:
        n_assets, end = _section(r, v41, "assets", 12)
        for _ in range(n_assets):
            r.i32("asset id")
            m = r.count("asset rigid body count", _RB.size)
            r.need(m * _RB.size, "asset rigid bodies")
            r.pos += m * _RB.size
            m = r.count("asset marker count", _LM.size)
            r.need(m * _LM.size, "asset markers")
            r.pos += m * _LM.size
        _end_section(r, end, "assets")

    n, end = _section(r, v41, "labeled markers", _LM.size)
    labeled = []
    for _ in range(n):
        lm_id, x, y, z, size, params, residual = r.unpack(_LM, "labeled marker")
        labeled.append(LabeledMarker(lm_id, (x, y, z), size, params, residual))
    _end_section(r, end, "labeled markers")

    n_plates, end = _section(r, v41, "force plates", 8)
    for _ in range(n_plates):
        _skip_channels(r, "force plate")
    _end_section(r, end, "force plates")

    n_devices, end = _section(r, v41, "devices", 8)
    for _ in range(n_devices):
        _skip_channels(r, "device")
    _end_section(r, end, "devices")

    timecode, sub, timestamp, s_mid, s_rx, s_tx = r.unpack(_SUFFIX_HEAD, "frame suffix")
    precision = r.unpack(_PRECISION, "precision timestamp") if v41 else (0, 0)
    params = r.unpack(_H, "frame params")[0] & 0xFFFF
    if r.left() not in (0, 4):
        raise MalformedPacket(f"{r.left()} bytes after the frame suffix, expected 0 or the 4-byte end tag")
    return FrameOfData(frame_number, bodies, tuple(marker_sets), unlabeled, tuple(skeletons), tuple(labeled),
                       n_assets, n_plates, n_devices, timecode, sub, timestamp, s_mid, s_rx, s_tx,
                       tuple(precision), params)


def decode_server_info(payload) -> ServerInfo:
    """The payload of NAT_SERVERINFO: 256-byte name, app and NatNet versions, then optional extras."""
    r = _Reader(memoryview(payload))
    name = r.fixed_string(256, "server name")
    app = r.unpack(struct.Struct("<4B"), "server version")
    nat = r.unpack(struct.Struct("<4B"), "NatNet version")
    if r.left() >= 15:
        clock_hz, port, mcast = r.unpack(struct.Struct("<QH?"), "connection info")
        group = ".".join(str(b) for b in r.unpack(struct.Struct("<4B"), "multicast group"))
        return ServerInfo(name, app, nat, clock_hz, port, mcast, group)
    return ServerInfo(name, app, nat)


def _rb_description(r: _Reader, lay) -> RigidBodyDescription:
    name = r.string("rigid body name")
    rb_id = r.i32("rigid body id")
    parent = r.i32("rigid body parent id")
    offset = r.unpack(_V3, "rigid body offset")
    m = r.count("rigid body marker count", 16)
    positions = r.vec3s(m, "rigid body marker offsets")
    r.need(4 * m, "rigid body marker labels")
    labels = struct.unpack_from(f"<{m}i", r.buf, r.pos)
    r.pos += 4 * m
    names = tuple(r.string("rigid body marker name") for _ in range(m)) if lay >= (4, 0) else ()
    return RigidBodyDescription(name, rb_id, parent, offset, positions, tuple(labels), names)


def _skip_description(r: _Reader, dtype: int, lay) -> None:
    """Parse and drop a dataset without a 4.1 byte count (3.0/4.0) so the next one can be read."""
    if dtype == DESC_SKELETON:
        r.string("skeleton name")
        r.i32("skeleton id")
        for _ in range(r.count("skeleton rigid body count", 33)):
            _rb_description(r, lay)
    elif dtype == DESC_CAMERA:
        r.string("camera name")
        r.need(28, "camera pose")
        r.pos += 28
    elif dtype == DESC_FORCEPLATE:
        r.i32("force plate id")
        r.string("force plate serial")
        r.need(4 * (2 + 3 + 144 + 12) + 8, "force plate geometry")
        r.pos += 4 * (2 + 3 + 144 + 12) + 8
        for _ in range(r.count("force plate channel count", 1)):
            r.string("force plate channel name")
    elif dtype == DESC_DEVICE:
        r.i32("device id")
        r.string("device name")
        r.string("device serial")
        r.need(8, "device types")
        r.pos += 8
        for _ in range(r.count("device channel count", 1)):
            r.string("device channel name")
    else:
        raise MalformedPacket(f"dataset type {dtype} cannot be skipped without a 4.1 byte count")


def decode_model_definitions(payload, version) -> ModelDefinitions:
    """The payload of NAT_MODELDEF (the answer to NAT_REQUEST_MODELDEF)."""
    lay = layout(version)
    r = _Reader(memoryview(payload))
    n = r.count("dataset count", 8 if lay == (4, 1) else 4)
    bodies, sets, other = [], [], 0
    for _ in range(n):
        dtype = r.i32("dataset type")
        end = None
        if lay == (4, 1):
            size = r.u32("dataset byte count")
            if size > r.left():
                raise MalformedPacket(f"dataset byte count {size} exceeds the {r.left()} bytes left")
            end = r.pos + size
        if dtype == DESC_RIGIDBODY:
            bodies.append(_rb_description(r, lay))
        elif dtype == DESC_MARKERSET:
            name = r.string("marker set name")
            m = r.count("marker set name count", 1)
            sets.append(MarkerSetDescription(name, tuple(r.string("marker name") for _ in range(m))))
        elif end is not None:
            r.pos = end
            other += 1
        else:
            _skip_description(r, dtype, lay)
            other += 1
        _end_section(r, end, f"dataset of type {dtype}")
    if r.left() != 0:
        raise MalformedPacket(f"{r.left()} bytes after the last dataset")
    return ModelDefinitions(tuple(bodies), tuple(sets), other)


def decode_header(data) -> tuple[int, memoryview]:
    """(message id, payload) of a datagram; the declared size must match the datagram's."""
    buf = memoryview(data)
    if len(buf) < 4:
        raise MalformedPacket(f"truncated: {len(buf)} bytes, a NatNet header has 4")
    msg_id, size = _HDR.unpack_from(buf, 0)
    if size != len(buf) - 4:
        raise MalformedPacket(f"header says {size} payload bytes, the datagram has {len(buf) - 4}")
    return msg_id, buf[4:]


def decode_packet(data, version=(4, 1)) -> Packet:
    """Decode one datagram; ``version`` is the server's (from ServerInfo) for frames and models."""
    msg_id, payload = decode_header(data)
    if msg_id == NAT_FRAMEOFDATA:
        return Packet(msg_id, decode_frame(payload, version))
    if msg_id == NAT_MODELDEF:
        return Packet(msg_id, decode_model_definitions(payload, version))
    if msg_id == NAT_SERVERINFO:
        return Packet(msg_id, decode_server_info(payload))
    if msg_id == NAT_RESPONSE:
        if len(payload) == 4:
            return Packet(msg_id, _I32.unpack_from(payload, 0)[0])
        return Packet(msg_id, _Reader(payload).string("response"))
    if msg_id in (NAT_MESSAGESTRING, NAT_REQUEST):
        return Packet(msg_id, _Reader(payload).string("message"))
    if msg_id in KNOWN_MESSAGES:
        return Packet(msg_id, bytes(payload))
    raise UnknownMessage(f"unknown NatNet message id {msg_id}")


# ---------------------------------------------------------------- writing


def encode_message(message_id: int, payload: bytes = b"") -> bytes:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"NatNet payload of {len(payload)} bytes: expected at most {MAX_PAYLOAD_BYTES}")
    return _HDR.pack(message_id, len(payload)) + payload


def encode_request(message_id: int, text: str = "") -> bytes:
    """A client request (NUL-terminated string payload), e.g. NAT_REQUEST_MODELDEF or NAT_KEEPALIVE."""
    return encode_message(message_id, text.encode("utf-8") + b"\x00")


def encode_connect(version=(4, 1)) -> bytes:
    """NAT_CONNECT as the SDK 4.x client sends it: "Ping", padded to 270 bytes, the wanted version."""
    payload = bytearray(270)
    payload[0:4] = b"Ping"
    payload[265:269] = bytes((int(version[0]), int(version[1]), 0, 0))
    return encode_message(NAT_CONNECT, bytes(payload))


def _pack_rb(rb: RigidBodyData) -> bytes:
    w, x, y, z = rb.q_motive
    return _RB.pack(rb.id, *rb.p_motive_m, x, y, z, w, rb.marker_error_m, 1 if rb.tracking_valid else 0)


def _list(items: list[bytes], count: int, v41: bool) -> bytes:
    body = b"".join(items)
    return _I32.pack(count) + (_U32.pack(len(body)) if v41 else b"") + body


def encode_frame(frame: FrameOfData, version) -> bytes:
    """A complete NAT_FRAMEOFDATA datagram (assets, force plates and devices are sent empty)."""
    v41 = layout(version) == (4, 1)
    parts = [_I32.pack(frame.frame_number)]
    parts.append(_list([ms.name.encode() + b"\x00" + _I32.pack(len(ms.positions_m))
                        + b"".join(_V3.pack(*p) for p in ms.positions_m) for ms in frame.marker_sets],
                       len(frame.marker_sets), v41))
    parts.append(_list([_V3.pack(*p) for p in frame.unlabeled_markers_m], len(frame.unlabeled_markers_m), v41))
    parts.append(_list([_pack_rb(rb) for rb in frame.rigid_bodies], len(frame.rigid_bodies), v41))
    parts.append(_list([_I32.pack(sk_id) + _I32.pack(len(rbs)) + b"".join(_pack_rb(rb) for rb in rbs)
                        for sk_id, rbs in frame.skeletons], len(frame.skeletons), v41))
    if v41:
        parts.append(_list([], 0, v41))
    parts.append(_list([_LM.pack(m.id, *m.p_motive_m, m.size_m, m.params, m.residual_m)
                        for m in frame.labeled_markers], len(frame.labeled_markers), v41))
    parts.append(_list([], 0, v41))  # force plates
    parts.append(_list([], 0, v41))  # devices
    parts.append(_SUFFIX_HEAD.pack(frame.timecode, frame.timecode_sub, frame.timestamp_s,
                                   frame.stamp_camera_mid_exposure, frame.stamp_data_received, frame.stamp_transmit))
    if v41:
        parts.append(_PRECISION.pack(*frame.precision_timestamp))
    parts.append(_H.pack(frame.params if frame.params < 0x8000 else frame.params - 0x10000))
    parts.append(_EOD)
    return encode_message(NAT_FRAMEOFDATA, b"".join(parts))


def encode_server_info(info: ServerInfo) -> bytes:
    name = info.app_name.encode("utf-8")[:255]
    payload = name + b"\x00" * (256 - len(name)) + bytes(info.app_version) + bytes(info.natnet_version)
    if info.high_res_clock_hz is not None:
        group = bytes(int(x) for x in (info.multicast_group or "0.0.0.0").split("."))
        payload += struct.pack("<QH?", info.high_res_clock_hz, info.data_port or 0, bool(info.is_multicast)) + group
    return encode_message(NAT_SERVERINFO, payload)


def _desc_rb(rb: RigidBodyDescription, lay) -> bytes:
    m = len(rb.marker_offsets_m)
    labels = rb.marker_active_labels or tuple(range(1, m + 1))
    out = (rb.name.encode() + b"\x00" + struct.pack("<ii3f", rb.id, rb.parent_id, *rb.offset_m) + _I32.pack(m)
           + b"".join(_V3.pack(*p) for p in rb.marker_offsets_m) + struct.pack(f"<{m}i", *labels))
    if lay >= (4, 0):
        names = rb.marker_names or tuple(f"Marker{i + 1}" for i in range(m))
        out += b"".join(n.encode() + b"\x00" for n in names)
    return out


def encode_model_definitions(defs: ModelDefinitions, version) -> bytes:
    """A complete NAT_MODELDEF datagram with the marker sets and rigid bodies of ``defs``."""
    lay = layout(version)
    items = [(DESC_MARKERSET, ms.name.encode() + b"\x00" + _I32.pack(len(ms.marker_names))
              + b"".join(n.encode() + b"\x00" for n in ms.marker_names)) for ms in defs.marker_sets]
    items += [(DESC_RIGIDBODY, _desc_rb(rb, lay)) for rb in defs.rigid_bodies]
    parts = [_I32.pack(len(items))]
    for dtype, body in items:
        parts.append(_I32.pack(dtype) + (_U32.pack(len(body)) if lay == (4, 1) else b"") + body)
    return encode_message(NAT_MODELDEF, b"".join(parts))


def encode_response(value: int | str) -> bytes:
    """NAT_RESPONSE to a NAT_REQUEST command: an int32 result code or a string."""
    if isinstance(value, int):
        return encode_message(NAT_RESPONSE, _I32.pack(value))
    return encode_message(NAT_RESPONSE, value.encode("utf-8") + b"\x00")


# ---------------------------------------------------------------- Motive -> world

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class MotiveAxes:
    """Which Motive axis each world axis is, e.g. ``("x", "-z", "y")`` for Motive's default y-up.

    Motive streams a right-handed frame with y up by default; with "Up axis: Z" in its streaming
    settings it is already z up: ``("x", "y", "z")``.
    """

    world_x: str = "x"
    world_y: str = "-z"
    world_z: str = "y"

    def matrix(self) -> np.ndarray:
        """M such that v_world = M @ v_motive; raises ValueError if not a proper rotation."""
        M = np.zeros((3, 3))
        for row, spec in enumerate((self.world_x, self.world_y, self.world_z)):
            spec = spec.strip().lower()
            sign = -1.0 if spec.startswith("-") else 1.0
            axis = spec.lstrip("+-")
            if axis not in _AXES:
                raise ValueError(f"motive axis {spec!r}: expected one of x, y, z with an optional sign")
            M[row, _AXES[axis]] = sign
        if not np.isclose(np.linalg.det(M), 1.0):
            raise ValueError(f"motive axes {self}: expected a right-handed mapping (det +1)")
        return M


def motive_to_world(p_motive_m, q_motive, axes: MotiveAxes = MotiveAxes()):
    """Position (m) and quaternion (w, x, y, z) of a rigid body from Motive into world ENU.

    The rigid body's own frame is assumed to have been created in Motive with the same axis
    convention, so the body frame is mapped by the same matrix (R_world = M R_motive M^T).
    """
    M = axes.matrix()
    p_world = M @ np.asarray(p_motive_m, dtype=float)
    R_world = M @ quat_to_matrix(q_motive) @ M.T
    return p_world, matrix_to_quat(R_world)


def motive_to_world_fast(M: np.ndarray, p_motive_m, q_motive):
    """:func:`motive_to_world` with ``M = MotiveAxes.matrix()`` computed once (the mocap reader's
    hot path). Conjugating by a proper rotation M turns the rotation axis by M, so the
    quaternion is (w, M @ (x, y, z)); returned unit-norm with w >= 0 like :func:`matrix_to_quat`."""
    q = np.asarray(q_motive, dtype=float)
    q = np.concatenate(([q[0]], M @ q[1:])) / np.linalg.norm(q)
    return M @ np.asarray(p_motive_m, dtype=float), (-q if q[0] < 0.0 else q)


def world_to_motive(p_world_m, q_world_body, axes: MotiveAxes = MotiveAxes()):
    """Inverse of :func:`motive_to_world`: a world ENU pose as Motive would stream it (the emulator)."""
    M = axes.matrix()
    p_motive = M.T @ np.asarray(p_world_m, dtype=float)
    R_motive = M.T @ quat_to_matrix(q_world_body) @ M
    return p_motive, matrix_to_quat(R_motive)
