"""The motion-capture reader: a NatNet client (Motive or the emulator in ``sim/``) over UDP.

Handshake: NAT_CONNECT on the server's command port, NAT_SERVERINFO back (it names the NatNet
version, which fixes the frame layout), then NAT_REQUEST_MODELDEF for the rigid bodies' names.
Unicast (the default): frames arrive on the socket the client connected from, kept alive with
NAT_KEEPALIVE. Multicast (lab networks only): frames arrive on the data port of a group.

Every datagram goes through :meth:`MocapClient.handle_datagram`, which never raises: malformed,
truncated and unknown packets are counted and dropped. Poses are converted from Motive's frame
into the world frame (ENU) by :func:`gcs.natnet.motive_to_world` with the lab's
:class:`gcs.natnet.MotiveAxes`.

What others read (never blocks): :meth:`MocapClient.snapshot` returns the immutable
:class:`MocapSnapshot` published after each frame (an attribute swap, no lock): per rigid body
the latest pose, the latest *tracked* pose with its server timestamp and host monotonic receive
time, and per-body health (tracked / untracked / missing frames, dropouts, staleness).
:meth:`MocapClient.history` returns a window of tracked poses for the platform-motion estimator.
"""

from __future__ import annotations

import collections
import math
import socket
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np

from gcs import natnet as nn
from gcs.natnet import MotiveAxes, motive_to_world_fast
import timebase
from timebase import faults


RESYNC_FRAMES = 1000  # a frame-number jump larger than this restarts the numbering (Motive restart, take loop)
HISTORY_MAX_RATE_HZ = 400.0  # history deques hold history_s at up to this frame rate
RESYNC_AFTER_REJECTED = 3  # this many consecutive old-numbered frames in sequence: follow them
JUMP_RESYNC_FRAMES = 3     # this many consecutive jumped poses that agree with each other: the body is there
UNKNOWN_RATE_DT_S = 1.0 / 60.0   # per frame apart, where the server's timestamps do not tell (a slow stream)
# NatNet carries no checksum, and one garbled time would move the clock offset (a running minimum)
# and every later pose's time for the rest of the run: a frame whose times do not fit the stream is
# dropped. Motive's camera-to-transmit latency is milliseconds; a frame's timestamp keeps its
# number's cadence within TIME_SLACK of a period, or moves no more than its arrival did (a server
# whose sends were late or skipped); TIME_RESYNC_FRAMES dropped frames that keep a cadence among themselves
# are a restarted server clock, followed
MAX_LATENCY_S = 0.5
MAX_FRAME_PERIOD_S = 0.1
TIME_SLACK = 0.25
TIME_RESYNC_FRAMES = 3
# the clock offset moves down by more than OFFSET_STEP_S only when OFFSET_CONFIRM_FRAMES frames in a
# row say so (by the least of them): a garbled camera stamp (latency) lowers one frame's offset
OFFSET_STEP_S = 0.003
OFFSET_CONFIRM_FRAMES = 3


def pose_jump(p_from_m, q_from, p_to_m, q_to, dt_s: float, max_speed_mps: float, max_rate_radps: float,
              slack_m: float, slack_rad: float) -> bool:
    """Whether a pose is further from the previous one than the body can move in ``dt_s`` (at
    ``max_speed_mps`` and ``max_rate_radps``, plus the slack for noise): a flipped marker set or a
    corrupted datagram, not motion. Quaternions w first; q and -q are one rotation."""
    d_m = math.dist(p_from_m, p_to_m)
    dot = abs(sum(a * b for a, b in zip(q_from, q_to)))
    ang = 2.0 * math.acos(min(1.0, dot))
    return d_m > max_speed_mps * dt_s + slack_m or ang > max_rate_radps * dt_s + slack_rad


class MocapError(ConnectionError):
    """The server did not answer (one line for the user)."""


class MocapConfigError(ValueError):
    """A [mocap] table that cannot be used; ``str()`` names the file, key, found and expected."""


@dataclass(frozen=True)
class MocapConfig:
    """Where Motive is and how this lab streams.

    stale_after_s: a body whose last tracked pose is older than this is stale (PX4 wants vision
    at 30-50 Hz; at 100-240 Hz mocap 0.1 s is 10-24 lost frames). history_s: how much tracked
    pose history is kept per body for the estimator (at up to HISTORY_MAX_RATE_HZ).
    """

    server_ip: str = "127.0.0.1"
    local_ip: str = "127.0.0.1"
    command_port: int = 1510
    multicast: bool = False
    multicast_group: str = "239.255.42.99"
    data_port: int = 1511
    axes: MotiveAxes = field(default_factory=MotiveAxes)
    stale_after_s: float = 0.1
    keepalive_period_s: float = 1.0
    connect_timeout_s: float = 2.0
    history_s: float = 30.0
    requested_version: tuple[int, int] = (4, 1)
    # a tracked pose further from the body's last one than it can move is dropped (pose_jump)
    max_speed_mps: float = 10.0
    max_rate_radps: float = 30.0
    jump_slack_m: float = 0.05
    jump_slack_rad: float = 0.2


@dataclass(frozen=True)
class BodyPose:
    """One rigid body in one frame, in the world frame (ENU, quaternion w, x, y, z world <- body).

    server_time_s: the frame's timestamp on the server's clock. rx_monotonic_ns: host
    ``timebase.monotonic_ns()`` when the datagram was received. server_latency_s: the server's own
    exposure-to-transmit latency from the frame's high-res stamps (None if unknown).
    """

    id: int
    name: str | None
    p_world_m: tuple[float, float, float]
    q_world_body: tuple[float, float, float, float]
    tracking_valid: bool
    marker_error_m: float
    frame_number: int
    server_time_s: float
    rx_monotonic_ns: int
    server_latency_s: float | None = None


@dataclass(frozen=True)
class BodyHealth:
    frames_tracked: int = 0
    frames_untracked: int = 0   # present with tracking_valid = 0, or a non-finite / zero quaternion
    frames_missing: int = 0     # frames without this body after it had been seen
    dropouts: int = 0           # transitions tracked -> not tracked
    frames_jumped: int = 0      # tracked poses dropped as further than the body can move (pose_jump)
    jump_resyncs: int = 0       # jumped poses taken after JUMP_RESYNC_FRAMES agreed (the body is there)
    last_tracked_rx_ns: int | None = None


@dataclass(frozen=True)
class BodyState:
    latest: BodyPose               # the most recent frame's entry (may be untracked)
    last_tracked: BodyPose | None  # what ODOMETRY forwards, with its age
    health: BodyHealth

    def age_s(self, now_ns: int) -> float:
        """Seconds since the last tracked pose was received (inf if never)."""
        t = self.health.last_tracked_rx_ns
        return math.inf if t is None else (now_ns - t) * 1e-9


@dataclass(frozen=True)
class MocapCounters:
    datagrams: int = 0
    frames: int = 0
    malformed: int = 0
    unknown: int = 0
    unknown_bodies: int = 0       # rigid-body entries whose id the model definitions do not name (ignored)
    frames_missed: int = 0        # gaps in the frame numbers
    frames_out_of_order: int = 0  # slightly older or repeated frame numbers (dropped)
    frame_resyncs: int = 0        # jumps of more than RESYNC_FRAMES either way (server restart, take loop)
    frames_untimely: int = 0      # frames whose timestamp or latency does not fit the stream (dropped: garbled)
    unexpected: int = 0           # well-formed but unasked-for server info / model definitions (dropped)
    foreign: int = 0              # frames not from the server's address, replies not from its command port (dropped)
    model_definitions: int = 0
    before_server_info: int = 0   # frames that came before the version was known (dropped)
    internal_errors: int = 0      # bugs caught by the last-resort guard; expected 0
    callback_errors: int = 0      # exceptions raised by on_frame


@dataclass(frozen=True)
class MocapSnapshot:
    """Everything the reader knows after one frame; immutable, safe to hold across threads."""

    bodies: Mapping[int, BodyState] = field(default_factory=lambda: MappingProxyType({}))
    ids_by_name: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))
    counters: MocapCounters = MocapCounters()
    server_info: nn.ServerInfo | None = None
    last_frame_number: int | None = None
    last_rx_ns: int | None = None
    stale_after_s: float = 0.1
    clock_offset_s: float | None = None   # host exposure time - server time, running minimum (MocapClient.history)

    def exposure_ns(self, pose: BodyPose) -> int | None:
        """When ``pose`` was exposed, host monotonic ns: its server timestamp on the host clock
        by the same mapping as :meth:`MocapClient.history` (None before the first frame)."""
        if self.clock_offset_s is None:
            return None
        return int(round((pose.server_time_s + self.clock_offset_s) * 1e9))

    def body(self, key: int | str) -> BodyState | None:
        """A rigid body by streaming id or by name (names come from the model definitions)."""
        if isinstance(key, str):
            key = self.ids_by_name.get(key)
            if key is None:
                return None
        return self.bodies.get(key)

    def is_stale(self, key: int | str, now_ns: int) -> bool:
        st = self.body(key)
        return st is None or st.age_s(now_ns) > self.stale_after_s


@dataclass(frozen=True)
class PoseHistory:
    """Tracked poses of one body: t_s host monotonic seconds of the exposure (see MocapClient.history)."""

    t_s: np.ndarray        # (n,)
    p_world_m: np.ndarray  # (n, 3)
    q_world_body: np.ndarray  # (n, 4)


class MocapClient:
    """NatNet client. ``clock_ns`` is the host monotonic clock (injectable for tests).

    ``on_frame(frame, snapshot)``, if given, is called on the receiving thread after each
    decoded frame (e.g. to log it); it must be quick, and whatever it raises is counted, not propagated.
    """

    def __init__(self, config: MocapConfig = MocapConfig(), clock_ns: Callable[[], int] = timebase.monotonic_ns,
                 on_frame: Callable[[nn.FrameOfData, "MocapSnapshot"], None] | None = None):
        self.config = config
        self.clock_ns = clock_ns
        self.on_frame = on_frame
        self._M = config.axes.matrix()
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()  # guards the history deques only
        self._history: dict[int, collections.deque] = {}
        self._clock_offset_s: float | None = None  # host exposure time - server time, running minimum
        self._bodies: dict[int, BodyState] = {}
        self._names_by_id: dict[int, str] = {}
        self._jumped: dict[int, tuple] = {}   # body id -> (last jumped world pose, how many in a row)
        self._c = dict(vars(MocapCounters()))
        self._server_info: nn.ServerInfo | None = None
        self._version: tuple[int, int] | None = None
        self._last_frame: int | None = None
        self._rejected: tuple[int, int] | None = None  # last dropped old frame number, run length
        self._last_time: tuple[float, int] | None = None   # the last accepted frame's (server s, receive ns)
        self._period_s: float | None = None                 # the stream's frame period, learned
        self._untimely: tuple[float, int, int] | None = None   # last dropped frame's (server s, number), run length
        self._lower: tuple[float, int] | None = None   # offsets lower by more than OFFSET_STEP_S: the least, how many in a row
        self._last_keepalive_ns = 0
        self._awaiting_server_info = False
        self._modeldef_pending = 0
        self._snapshot = MocapSnapshot(stale_after_s=config.stale_after_s)

    # ------------------------------------------------------------ reading (never blocks)

    def snapshot(self) -> MocapSnapshot:
        return self._snapshot

    @property
    def server_info(self) -> nn.ServerInfo | None:
        return self._server_info

    @property
    def local_address(self) -> tuple[str, int] | None:
        """Where unicast frames arrive (the command socket's address), once open."""
        return None if self._cmd is None else self._cmd.getsockname()

    def history(self, key: int | str, window_s: float | None = None) -> PoseHistory:
        """Tracked poses of a body, oldest first, times on the host's monotonic clock (s).

        Times are the server's frame timestamps mapped to the host clock by the smallest
        observed (receive time - server latency - server time): jitter-free, at the exposure.
        """
        st = self._snapshot.body(key)
        if st is None:
            return PoseHistory(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)))
        with self._lock:
            rows = list(self._history.get(st.latest.id, ()))
            offset = self._clock_offset_s or 0.0
        if not rows:
            return PoseHistory(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)))
        a = np.asarray(rows, dtype=float)
        t = a[:, 0] + offset
        if window_s is not None:
            keep = t >= t[-1] - window_s
            a, t = a[keep], t[keep]
        return PoseHistory(t, a[:, 1:4], a[:, 4:8])

    # ------------------------------------------------------------ lifecycle

    def open(self) -> None:
        cfg = self.config
        self._cmd = faults.wrap(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
        self._cmd.bind((cfg.local_ip, 0))
        self._cmd.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        if cfg.multicast:  # lab networks only, never in tests
            self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._data.bind(("", cfg.data_port))
            mreq = socket.inet_aton(cfg.multicast_group) + socket.inet_aton(cfg.local_ip)
            self._data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)

    def _send(self, data: bytes) -> None:
        if self._cmd is None:
            return
        try:
            self._cmd.sendto(data, (self.config.server_ip, self.config.command_port))
        except OSError:
            pass  # a lost request is retried by the keep-alive / connect loop

    def connect(self) -> nn.ServerInfo:
        """Open the sockets, handshake (bounded by connect_timeout_s) and ask for the model definitions."""
        if self._cmd is None:
            self.open()
        deadline = self.clock_ns() + int(self.config.connect_timeout_s * 1e9)
        next_ping = 0
        while self._server_info is None or self._version is None:
            if self._server_info is not None:
                v = ".".join(str(x) for x in self._server_info.natnet_version[:2])
                raise MocapError(f"the server at {self.config.server_ip}:{self.config.command_port} speaks "
                                 f"NatNet {v}, expected 3.x, 4.0 or 4.1")
            now = self.clock_ns()
            if now >= deadline:
                raise MocapError(f"no NatNet server answered at {self.config.server_ip}:{self.config.command_port} "
                                 f"within {self.config.connect_timeout_s:g} s")
            if now >= next_ping:
                self.send_connect()
                next_ping = now + 250_000_000
            self.poll(min(0.05, (deadline - now) * 1e-9))
        self.request_model_definitions()
        self._last_keepalive_ns = self.clock_ns()
        return self._server_info

    def send_connect(self) -> None:
        """Send NAT_CONNECT; the next NAT_SERVERINFO is accepted as its answer (and only then)."""
        self._awaiting_server_info = True
        self._send(nn.encode_connect(self.config.requested_version))

    def request_model_definitions(self) -> None:
        self._modeldef_pending += 1
        self._send(nn.encode_request(nn.NAT_REQUEST_MODELDEF))

    def start(self) -> "MocapClient":
        """Connect (if not yet) and receive on a background thread."""
        if self._server_info is None:
            self.connect()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mocap-rx", daemon=True)
        timebase.start(self._thread)
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            timebase.join(self._thread, 2.0)
            self._thread = None
        if self._cmd is not None:
            if not self.config.multicast and self._server_info is not None:
                self._send(nn.encode_request(nn.NAT_DISCONNECT))
            self._cmd.close()
        if self._data is not None:
            self._data.close()
        self._cmd = self._data = None

    def __enter__(self) -> "MocapClient":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def poll(self, timeout_s: float = 0.0, max_datagrams: int = 256) -> int:
        """Receive and handle what has arrived (waiting up to timeout_s); returns datagrams handled."""
        socks = [s for s in (self._cmd, self._data) if s is not None]
        ready = timebase.wait_readable(socks, max(timeout_s, 0.0))
        n = 0
        for s in ready:
            while n < max_datagrams:
                try:
                    data, source = s.recvfrom(65536, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                self.handle_datagram(data, self.clock_ns(), source)
                n += 1
        return n

    def _run(self) -> None:
        timebase.enroll("mocap-rx")
        while not self._stop.is_set():
            self.poll(0.05)
            now = self.clock_ns()
            if not self.config.multicast and now - self._last_keepalive_ns > self.config.keepalive_period_s * 1e9:
                self._send(nn.encode_request(nn.NAT_KEEPALIVE))
                self._last_keepalive_ns = now

    # ------------------------------------------------------------ decoding

    def handle_datagram(self, data: bytes, rx_ns: int, source: tuple | None = None) -> None:
        """Decode one datagram and publish a new snapshot; never raises. ``source``: the sender's
        (address, port), if known: the answers to our requests count only from the server's command
        port, frames only from its address."""
        self._c["datagrams"] += 1
        frame = None
        try:
            frame = self._handle(data, rx_ns, source)
        except nn.MalformedPacket:
            self._c["malformed"] += 1
        except nn.UnknownMessage:
            self._c["unknown"] += 1
        except Exception:  # noqa: BLE001 - the reader must outlive a bug; counted, expected 0
            self._c["internal_errors"] += 1
        self._publish(rx_ns)
        if frame is not None and self.on_frame is not None:
            try:
                self.on_frame(frame, self._snapshot)
            except Exception:  # noqa: BLE001 - a consumer's bug must not stop the reader
                self._c["callback_errors"] += 1

    def _from_server(self, source: tuple | None, msg_id: int) -> bool:
        """Whether ``source`` may have sent ``msg_id``: a reply (server info, model definitions)
        comes from the server's command port, a frame from its address (any port). A datagram
        from elsewhere on the network (another program, a stray sender) is not the server's."""
        if source is None:
            return True
        cfg = self.config
        if msg_id == nn.NAT_FRAMEOFDATA:
            return source[0] == cfg.server_ip
        return (source[0], source[1]) == (cfg.server_ip, cfg.command_port)

    def _handle(self, data: bytes, rx_ns: int, source: tuple | None = None) -> nn.FrameOfData | None:
        """The decoded frame if the datagram was a new frame, else None."""
        msg_id, payload = nn.decode_header(data)
        if msg_id in (nn.NAT_FRAMEOFDATA, nn.NAT_SERVERINFO, nn.NAT_MODELDEF) and not self._from_server(source, msg_id):
            self._c["foreign"] += 1
            return None
        if msg_id == nn.NAT_FRAMEOFDATA:
            if self._version is None:
                self._c["before_server_info"] += 1
                return None
            frame = nn.decode_frame(payload, self._version)
            return frame if self._on_frame(frame, rx_ns) else None
        elif msg_id == nn.NAT_SERVERINFO:
            info = nn.decode_server_info(payload)
            if not self._awaiting_server_info:  # only as the answer to our NAT_CONNECT
                self._c["unexpected"] += 1
                return None
            self._awaiting_server_info = False
            self._server_info = info
            try:
                self._version = nn.layout(info.natnet_version[:2])
            except ValueError:
                self._version = None  # connect() reports it; frames are dropped meanwhile
        elif msg_id == nn.NAT_MODELDEF:
            if self._version is None:
                self._c["before_server_info"] += 1
                return
            defs = nn.decode_model_definitions(payload, self._version)
            if self._modeldef_pending <= 0:  # only as the answer to our request
                self._c["unexpected"] += 1
                return None
            self._modeldef_pending -= 1
            self._names_by_id = defs.names_by_id()
            self._c["model_definitions"] += 1
            named = lambda pose, i: None if pose is None else replace(pose, name=self._names_by_id.get(i))  # noqa: E731
            self._bodies = {i: replace(st, latest=named(st.latest, i), last_tracked=named(st.last_tracked, i))
                            for i, st in self._bodies.items()}
        elif msg_id not in nn.KNOWN_MESSAGES:
            raise nn.UnknownMessage(f"message id {msg_id}")
        return None

    def _to_world(self, rb: nn.RigidBodyData):
        vals = rb.p_motive_m + rb.q_motive
        if not all(math.isfinite(v) for v in vals):
            return None
        n = math.sqrt(sum(v * v for v in rb.q_motive))
        if not (0.5 < n < 1.5):  # a zero or wild quaternion is not a pose
            return None
        p_w, q_w = motive_to_world_fast(self._M, rb.p_motive_m, rb.q_motive)
        return tuple(p_w.tolist()), tuple(q_w.tolist())

    def _timely(self, frame: nn.FrameOfData, rx_ns: int, gap: int | None, latency: float | None) -> bool:
        """Whether the frame's times fit the stream (module constants); learns its period."""
        ts = frame.timestamp_s
        if not math.isfinite(ts) or (latency is not None and latency > MAX_LATENCY_S):
            return False
        last = self._last_time
        if last is not None and ts == last[0]:
            return True        # a server whose timestamps do not advance: no time in the frame to check
        if gap is not None and gap > 0 and last is not None:
            dt, dt_rx = ts - last[0], (rx_ns - last[1]) * 1e-9
            p = self._period_s
            if p is None:
                ok = 0.0 < dt <= gap * MAX_FRAME_PERIOD_S
            else:
                slack = TIME_SLACK * p
                ok = min(gap * p - slack, dt_rx - slack) <= dt <= max(gap * p + slack, dt_rx + slack)
            if not ok:
                run = self._untimely
                n = frame.frame_number
                follows = (run is not None and 0 < n - run[1] <= RESYNC_FRAMES
                           and 0.0 < ts - run[0] <= (n - run[1]) * MAX_FRAME_PERIOD_S)
                self._untimely = (ts, n, run[2] + 1 if follows else 1)
                if self._untimely[2] < TIME_RESYNC_FRAMES:
                    return False
                self._period_s = None          # the server's clock restarted: learn it again
            elif p is None or abs(dt / gap - p) <= TIME_SLACK * p:
                self._period_s = dt / gap if p is None else p + 0.05 * (dt / gap - p)
        else:
            self._period_s = None              # the first frame, or the numbering restarted
        self._untimely = None
        self._last_time = (ts, rx_ns)
        return True

    def _take_offset(self, offset: float) -> None:
        """The running minimum of the clock offset, stepped down only on confirmation (OFFSET_STEP_S)."""
        cur = self._clock_offset_s
        if cur is None or cur - OFFSET_STEP_S <= offset < cur:
            self._clock_offset_s = offset
            self._lower = None
        elif offset < cur:
            run = self._lower
            self._lower = (offset, 1) if run is None else (max(run[0], offset), run[1] + 1)
            if self._lower[1] >= OFFSET_CONFIRM_FRAMES:
                self._clock_offset_s, self._lower = self._lower[0], None
        else:
            self._lower = None

    def _latency_s(self, frame: nn.FrameOfData) -> float | None:
        info = self._server_info
        if info is not None and info.high_res_clock_hz and frame.stamp_transmit >= frame.stamp_camera_mid_exposure > 0:
            return (frame.stamp_transmit - frame.stamp_camera_mid_exposure) / info.high_res_clock_hz
        return None

    def _on_frame(self, frame: nn.FrameOfData, rx_ns: int) -> bool:
        gap = None
        if self._last_frame is not None:
            gap = frame.frame_number - self._last_frame
            if abs(gap) > RESYNC_FRAMES:  # not a lost or late datagram: the numbering restarted
                self._c["frame_resyncs"] += 1
                gap = None
            elif gap <= 0:
                # late or repeated: drop, unless older numbers keep coming in sequence (a stray
                # datagram with a higher number must not blind the reader until the stream catches up)
                run_on = self._rejected is not None and frame.frame_number == self._rejected[0] + 1
                self._rejected = (frame.frame_number, self._rejected[1] + 1 if run_on else 1)
                if self._rejected[1] < RESYNC_AFTER_REJECTED:
                    self._c["frames_out_of_order"] += 1
                    return False
                self._c["frame_resyncs"] += 1
                gap = None
        latency = self._latency_s(frame)
        if not self._timely(frame, rx_ns, gap, latency):
            self._c["frames_untimely"] += 1
            return False
        if gap is not None and gap > 0:
            self._c["frames_missed"] += gap - 1
        self._last_frame = frame.frame_number
        self._rejected = None
        self._c["frames"] += 1
        exposure_s = rx_ns * 1e-9 - (latency or 0.0)
        self._take_offset(exposure_s - frame.timestamp_s)
        bodies = dict(self._bodies)
        seen = set()
        for rb in frame.rigid_bodies:
            if self._names_by_id and rb.id not in self._names_by_id:
                # not in the model definitions: a bit-flipped id would otherwise be a ghost body
                self._c["unknown_bodies"] += 1
                continue
            seen.add(rb.id)
            world = self._to_world(rb) if rb.tracking_valid else None
            old = bodies.get(rb.id)
            h = old.health if old else BodyHealth()
            if world is not None and old is not None and old.last_tracked is not None:
                world, h = self._unjumped(rb.id, world, old.last_tracked, frame, h)
                if world is None:       # dropped, not lost: the body keeps its last pose and ages
                    bodies[rb.id] = replace(old, health=h)
                    continue
            tracked = world is not None
            p_w, q_w = world if tracked else ((math.nan,) * 3, (math.nan,) * 4)
            pose = BodyPose(rb.id, self._names_by_id.get(rb.id), p_w, q_w, tracked, rb.marker_error_m,
                            frame.frame_number, frame.timestamp_s, rx_ns, latency)
            was_tracked = old is not None and old.latest.tracking_valid
            if tracked:
                h = replace(h, frames_tracked=h.frames_tracked + 1, last_tracked_rx_ns=rx_ns)
                with self._lock:
                    dq = self._history.get(rb.id)
                    if dq is None:
                        dq = self._history[rb.id] = collections.deque(maxlen=int(self.config.history_s * HISTORY_MAX_RATE_HZ))
                    dq.append((frame.timestamp_s, *p_w, *q_w))
            else:
                h = replace(h, frames_untracked=h.frames_untracked + 1, dropouts=h.dropouts + (1 if was_tracked else 0))
            bodies[rb.id] = BodyState(pose, pose if tracked else (old.last_tracked if old else None), h)
        for i, st in bodies.items():
            if i not in seen:
                h = st.health
                bodies[i] = replace(st, latest=replace(st.latest, tracking_valid=False),
                                    health=replace(h, frames_missing=h.frames_missing + 1,
                                                   dropouts=h.dropouts + (1 if st.latest.tracking_valid else 0)))
        self._bodies = bodies
        if frame.tracked_models_changed:
            self.request_model_definitions()
        return True

    def _unjumped(self, body_id: int, world, last: BodyPose, frame: nn.FrameOfData, h: BodyHealth):
        """(world or None, health): a pose that jumped from the body's last tracked one is dropped,
        unless it is the JUMP_RESYNC_FRAMES-th in a row of jumped poses that agree with each other."""
        cfg = self.config
        frames_apart = max(1, frame.frame_number - last.frame_number)
        dt_s = frame.timestamp_s - last.server_time_s
        if not dt_s > 0.0:
            dt_s = frames_apart * UNKNOWN_RATE_DT_S
        lim = (cfg.max_speed_mps, cfg.max_rate_radps, cfg.jump_slack_m, cfg.jump_slack_rad)
        if not pose_jump(last.p_world_m, last.q_world_body, *world, dt_s, *lim):
            self._jumped.pop(body_id, None)
            return world, h
        run = self._jumped.get(body_id)
        if run is not None and not pose_jump(*run[0], *world, max(dt_s / frames_apart, UNKNOWN_RATE_DT_S), *lim):
            run = (world, run[1] + 1)
        else:
            run = (world, 1)
        if run[1] >= JUMP_RESYNC_FRAMES:
            self._jumped.pop(body_id, None)
            return world, replace(h, jump_resyncs=h.jump_resyncs + 1)
        self._jumped[body_id] = run
        return None, replace(h, frames_jumped=h.frames_jumped + 1)

    def _publish(self, rx_ns: int) -> None:
        ids = {name: i for i, name in self._names_by_id.items()}
        self._snapshot = MocapSnapshot(MappingProxyType(dict(self._bodies)), MappingProxyType(ids),
                                       MocapCounters(**self._c), self._server_info, self._last_frame, rx_ns,
                                       self.config.stale_after_s, self._clock_offset_s)


# ---------------------------------------------------------------- configuration ([mocap] table)

_KEYS = ("server_ip", "local_ip", "command_port", "multicast", "multicast_group", "data_port", "axes",
         "stale_after_s", "keepalive_period_s", "connect_timeout_s", "history_s", "max_speed_mps", "max_rate_radps",
         "jump_slack_m", "jump_slack_rad")


def mocap_config_from_dict(table: dict, source: str = "<memory>") -> MocapConfig:
    """A [mocap] table (TOML) into a MocapConfig; every problem is one MocapConfigError line.

    ``axes`` lists which Motive axis each world axis is, e.g. ``["x", "-z", "y"]`` (Motive's y up).
    """
    def fail(key, found, expected):
        raise MocapConfigError(f"{source}: mocap.{key}: found {found!r}, expected {expected}")

    for k in table:
        if k not in _KEYS:
            fail(k, "<an unknown key>", f"one of {', '.join(_KEYS)}")
    kw: dict = {}
    for k in ("server_ip", "local_ip", "multicast_group"):
        if k in table:
            v = table[k]
            try:
                socket.inet_aton(v)
            except (OSError, TypeError):
                fail(k, v, "an IPv4 address like 192.168.1.10")
            kw[k] = v
    for k in ("command_port", "data_port"):
        if k in table:
            v = table[k]
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 65535:
                fail(k, v, "a port number from 1 to 65535")
            kw[k] = v
    if "multicast" in table:
        if not isinstance(table["multicast"], bool):
            fail("multicast", table["multicast"], "true or false")
        kw["multicast"] = table["multicast"]
    for k in ("stale_after_s", "keepalive_period_s", "connect_timeout_s", "history_s", "max_speed_mps", "max_rate_radps",
              "jump_slack_m", "jump_slack_rad"):
        if k in table:
            v = table[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                fail(k, v, "a number > 0 (seconds)")
            kw[k] = float(v)
    if "axes" in table:
        v = table["axes"]
        if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, str) for x in v)):
            fail("axes", v, 'three axis names like ["x", "-z", "y"]')
        try:
            axes = MotiveAxes(*v)
            axes.matrix()
        except ValueError as exc:
            fail("axes", v, f"a right-handed mapping ({exc})")
        kw["axes"] = axes
    return MocapConfig(**kw)


def load_mocap_config(path: str | Path) -> MocapConfig:
    """The [mocap] table of a TOML file (a lab file or a scenario); defaults if it has none."""
    from planner.scenario import read_toml
    path = Path(path)
    data = read_toml(path, "TOML file", MocapConfigError)
    table = data.get("mocap", {})
    if not isinstance(table, dict):
        raise MocapConfigError(f"{path}: mocap: found {table!r}, expected a table [mocap]")
    return mocap_config_from_dict(table, str(path))


# ---------------------------------------------------------------- streaming helpers (the CLI's mocap commands)

def echo(config: MocapConfig, duration_s: float | None, every_s: float,
         on_snapshot: Callable[[MocapSnapshot, int], None], sleep: Callable[[float], None] = timebase.sleep) -> MocapSnapshot:
    """Connect, then hand a snapshot (and the host time, ns) to on_snapshot every every_s for
    duration_s (None: until KeyboardInterrupt). Raises MocapError if no server answers."""
    client = MocapClient(config)
    try:
        client.start()
        t_end = None if duration_s is None else timebase.monotonic() + duration_s
        while t_end is None or timebase.monotonic() < t_end:
            sleep(every_s if t_end is None else max(min(every_s, t_end - timebase.monotonic()), 0.0))
            on_snapshot(client.snapshot(), timebase.monotonic_ns())
        return client.snapshot()
    finally:
        client.close()


def collect_and_estimate(config: MocapConfig, body: str, window_s: float, timeout_s: float | None = None,
                         estimator_config=None):
    """Connect, record ``window_s`` of tracked poses of ``body`` and estimate its motion.

    Returns (MotionEstimate or NotEnoughData, PoseHistory). Raises MocapError if no server answers
    or ``body`` never shows up.
    """
    from frames import quat_to_euler
    from gcs.motion_estimator import EstimatorConfig, estimate_motion

    timeout_s = window_s + 5.0 if timeout_s is None else timeout_s
    client = MocapClient(replace(config, history_s=max(config.history_s, window_s + 1.0)))
    try:
        client.start()
        t_end = timebase.monotonic() + timeout_s
        while timebase.monotonic() < t_end:
            h = client.history(body)
            if len(h.t_s) > 1 and h.t_s[-1] - h.t_s[0] >= window_s:
                break
            timebase.sleep_poll(0.05)
        snap = client.snapshot()
    finally:
        client.close()
    if snap.body(body) is None:
        names = ", ".join(sorted(snap.ids_by_name)) or "none"
        raise MocapError(f"rigid body {body!r} is not streamed (streamed: {names})")
    h = client.history(body, window_s)
    euler = np.array([quat_to_euler(q) for q in h.q_world_body]).reshape(-1, 3)
    return estimate_motion(h.t_s, h.p_world_m, euler, estimator_config or EstimatorConfig()), h
