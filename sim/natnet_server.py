"""A NatNet server emulator: streams rigid bodies from a pose source the way Motive does.

The emulator answers NAT_CONNECT on its command port with NAT_SERVERINFO and from then on
streams NAT_FRAMEOFDATA to that client's address (unicast, as Motive does: the frames arrive on
the socket the client connected from). It answers NAT_REQUEST_MODELDEF with the model
definitions (rigid body names and ids), NAT_REQUEST_FRAMEOFDATA with one frame, NAT_KEEPALIVE by
keeping the client, NAT_DISCONNECT by dropping it, NAT_REQUEST "Bitstream,X.Y" by switching the
layout, and anything it does not know with NAT_UNRECOGNIZED_REQUEST.

The pose source is a callable ``t_s -> {name: (p_world_m, q_world_body)}`` in the project's
world frame (ENU, quaternion w, x, y, z); ``t_s`` is seconds on the emulator's clock since
:attr:`NatNetEmulator.time_origin_s`. A body missing from the mapping is sent untracked. Poses
are converted into Motive's frame (y up by default) by :func:`gcs.natnet.world_to_motive`.

Noise, latency (the pose streamed at t is the source's pose at t - latency), whole-frame drops,
random and scheduled tracking losses and the NatNet version are configurable. Multicast exists
for use with real clients on a lab network; tests use unicast on 127.0.0.1 only.
"""

from __future__ import annotations

import collections
import math
import socket
import threading
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from frames import euler_to_matrix, euler_to_quat, matrix_to_quat, quat_to_matrix
from gcs import natnet as nn
from gcs.natnet import MotiveAxes, world_to_motive
import timebase
from timebase import faults

PoseSource = Callable[[float], Mapping[str, tuple]]

_SQUARE_MARKERS_M = ((0.05, 0.05, 0.0), (-0.05, 0.05, 0.0), (-0.05, -0.05, 0.0), (0.06, -0.04, 0.01))


@dataclass(frozen=True)
class EmulatedBody:
    """A rigid body as defined in Motive: name, streaming id, marker offsets (m, body frame)."""

    name: str
    id: int
    marker_offsets_m: tuple[tuple[float, float, float], ...] = _SQUARE_MARKERS_M


@dataclass(frozen=True)
class EmulatorConfig:
    """How the emulated Motive streams.

    version: NatNet layout (3, 0), (4, 0) or (4, 1). rate_hz: frames per second.
    position_noise_m / angle_noise_rad: standard deviation per axis (white, Gaussian).
    latency_s: age of the pose in each frame when it is sent. frame_drop_probability: frames
    not sent at all (their frame numbers are skipped, as on a lossy network).
    tracking_loss_probability: per body and frame, sent with tracking_valid = 0.
    dropouts: (body name, t_start_s, t_end_s) windows in which that body is untracked.
    client_timeout_s: a unicast client that sends nothing (not even a keep-alive) this long is dropped.
    """

    version: tuple[int, int] = (4, 1)
    rate_hz: float = 120.0
    position_noise_m: float = 0.0
    angle_noise_rad: float = 0.0
    latency_s: float = 0.0
    frame_drop_probability: float = 0.0
    tracking_loss_probability: float = 0.0
    dropouts: tuple[tuple[str, float, float], ...] = ()
    axes: MotiveAxes = field(default_factory=MotiveAxes)
    seed: int = 0
    client_timeout_s: float = 10.0
    app_name: str = "Motive"
    app_version: tuple[int, int, int, int] = (3, 1, 0, 0)

    def __post_init__(self):
        nn.layout(self.version)  # raises ValueError naming the version
        if not (1.0 <= self.rate_hz <= 2000.0):
            raise ValueError(f"rate_hz = {self.rate_hz}: expected 1 to 2000 frames per second")
        for name in ("position_noise_m", "angle_noise_rad", "latency_s", "client_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} = {v}: expected a finite number >= 0")
        for name in ("frame_drop_probability", "tracking_loss_probability"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"{name} = {v}: expected a probability from 0 to 1")
        self.axes.matrix()


def motion_source(motion, name: str = "deck", t_offset_s: float = 0.0) -> PoseSource:
    """A pose source for a deck moving as ``planner.scenario.PlatformMotion`` (t since t_offset_s)."""
    from planner.platform import platform_pose_series

    def source(t_s: float):
        P, E = platform_pose_series(motion, np.array([t_s - t_offset_s]))
        return {name: (P[0], euler_to_quat(E[0]))}

    return source


def merge_sources(*sources: PoseSource) -> PoseSource:
    """One pose source from several (later ones win on equal names)."""

    def source(t_s: float):
        out: dict = {}
        for s in sources:
            out.update(s(t_s))
        return out

    return source


class NatNetEmulator:
    """Streams NatNet frames of ``bodies`` from ``source`` to clients that connected.

    ``clock`` (s, monotonic) paces the frames and gives the pose time; the high-res stamps of
    every frame are ``timebase.monotonic_ns()`` (1 GHz ticks), so a client on this host can measure
    its latency. Use as a context manager or call :meth:`start` and :meth:`close`.
    """

    def __init__(self, source: PoseSource, bodies: tuple[EmulatedBody, ...], config: EmulatorConfig = EmulatorConfig(),
                 host: str = "127.0.0.1", command_port: int = 0, multicast_group: str | None = None,
                 multicast_data_port: int = 1511, clock: Callable[[], float] = timebase.monotonic):
        names = [b.name for b in bodies]
        if len(set(names)) != len(names) or len({b.id for b in bodies}) != len(bodies):
            raise ValueError(f"bodies {names}: expected unique names and ids")
        self.source = source
        self.bodies = tuple(bodies)
        self.config = config
        self.version = tuple(config.version)
        self.host = host
        self._requested_port = command_port
        self.multicast_group = multicast_group
        self.multicast_data_port = multicast_data_port
        self.clock = clock
        self.time_origin_s = clock()
        self._rng = np.random.default_rng(config.seed)
        self._frame_number = 0
        self._clients: dict[tuple[str, int], float] = {}
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.frames_built = 0
        self.frames_sent = 0       # datagrams of frames sent (one per client and frame)
        self.frames_dropped = 0
        self.dropped_frame_numbers: collections.deque[int] = collections.deque(maxlen=100_000)
        self.skipped_frame_numbers: collections.deque[int] = collections.deque(maxlen=100_000)   # ticks a busy host skipped
        self.late_ticks = 0
        self.malformed_requests = 0
        self.send_errors = 0

    # ------------------------------------------------------------ lifecycle

    @property
    def command_port(self) -> int:
        return self._cmd.getsockname()[1]

    @property
    def data_port(self) -> int:
        return self._data.getsockname()[1]

    @property
    def clients(self) -> tuple[tuple[str, int], ...]:
        return tuple(self._clients)

    def start(self) -> "NatNetEmulator":
        self._cmd = faults.wrap(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
        self._cmd.bind((self.host, self._requested_port))
        self._cmd.setblocking(False)
        self._data = faults.wrap(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
        self._data.bind((self.host, 0))
        if self.multicast_group:  # lab networks only, never in tests
            self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        self.time_origin_s = self.clock()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="natnet-emulator", daemon=True)
        timebase.start(self._thread)
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for s in (self._cmd, self._data):
            if s is not None:
                s.close()
        self._cmd = self._data = None

    def __enter__(self) -> "NatNetEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ frames (no sockets)

    def model_definitions(self) -> nn.ModelDefinitions:
        rbs = tuple(nn.RigidBodyDescription(b.name, b.id, -1, (0.0, 0.0, 0.0),
                                            tuple(tuple(float(x) for x in self._axes_T() @ np.asarray(m))
                                                  for m in b.marker_offsets_m))
                    for b in self.bodies)
        sets = tuple(nn.MarkerSetDescription(b.name, tuple(f"Marker{i + 1}" for i in range(len(b.marker_offsets_m))))
                     for b in self.bodies)
        return nn.ModelDefinitions(rbs, sets + (nn.MarkerSetDescription("all", ()),))

    def _axes_T(self) -> np.ndarray:
        return self.config.axes.matrix().T

    def _tracked(self, name: str, t_s: float) -> bool:
        for body, t0, t1 in self.config.dropouts:
            if body == name and t0 <= t_s < t1:
                return False
        p = self.config.tracking_loss_probability
        return not (p > 0.0 and self._rng.random() < p)

    def make_frame(self, t_s: float, late_s: float = 0.0) -> nn.FrameOfData:
        """The next frame, with the poses of the source at t_s - latency (s since time_origin_s);
        ``late_s``: how long after its instant t_s the frame is made (its camera stamps are of t_s)."""
        cfg = self.config
        t_pose = t_s - cfg.latency_s
        poses = self.source(t_pose)
        rbs, sets = [], []
        for b in self.bodies:
            pose = poses.get(b.name)
            tracked = pose is not None and self._tracked(b.name, t_pose)
            if tracked:
                p_w = np.asarray(pose[0], dtype=float)
                R_w = quat_to_matrix(pose[1])
                if cfg.position_noise_m > 0.0:
                    p_w = p_w + self._rng.normal(0.0, cfg.position_noise_m, 3)
                if cfg.angle_noise_rad > 0.0:
                    R_w = euler_to_matrix(self._rng.normal(0.0, cfg.angle_noise_rad, 3)) @ R_w
                p_m, q_m = world_to_motive(p_w, matrix_to_quat(R_w), cfg.axes)
                R_m = quat_to_matrix(q_m)
                offs = np.asarray(b.marker_offsets_m, dtype=float) @ self._axes_T().T
                markers = tuple(tuple(float(x) for x in p_m + R_m @ o) for o in offs)
                rbs.append(nn.RigidBodyData(b.id, tuple(float(x) for x in p_m), tuple(float(x) for x in q_m),
                                            cfg.position_noise_m, True))
            else:  # Motive keeps untracked bodies in the frame with the flag cleared
                markers = ()
                rbs.append(nn.RigidBodyData(b.id, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0.0, False))
            sets.append(nn.MarkerSetData(b.name, markers))
        sets.append(nn.MarkerSetData("all", tuple(m for s in sets for m in s.positions_m)))
        self._frame_number += 1
        self.frames_built += 1
        now_ns = timebase.monotonic_ns()
        exposure_ns = now_ns - int(round(late_s * 1e9)) - int(cfg.latency_s * 1e9)
        secs, frac = divmod(max(t_pose, 0.0), 1.0)
        return nn.FrameOfData(self._frame_number, tuple(rbs), tuple(sets), timestamp_s=t_pose,
                              stamp_camera_mid_exposure=exposure_ns, stamp_data_received=exposure_ns,
                              stamp_transmit=now_ns, precision_timestamp=(int(secs), int(frac * 2 ** 32)),
                              timecode=0, timecode_sub=0)

    def server_info(self) -> nn.ServerInfo:
        return nn.ServerInfo(self.config.app_name, self.config.app_version, (*self.version, 0, 0),
                             1_000_000_000, self.data_port if self._data else 0, bool(self.multicast_group),
                             self.multicast_group or "0.0.0.0")

    # ------------------------------------------------------------ thread

    def _send(self, data: bytes, addr) -> None:
        try:
            self._data.sendto(data, addr)
        except OSError:
            self.send_errors += 1

    def _reply(self, data: bytes, addr) -> None:
        try:
            self._cmd.sendto(data, addr)
        except OSError:
            self.send_errors += 1

    def _handle(self, data: bytes, addr, now: float) -> None:
        try:
            msg_id, payload = nn.decode_header(data)
        except nn.MalformedPacket:
            self.malformed_requests += 1
            return
        if msg_id == nn.NAT_CONNECT:
            self._clients[addr] = now  # frames follow on this thread only after the answer below
            self._reply(nn.encode_server_info(self.server_info()), addr)
        elif msg_id == nn.NAT_KEEPALIVE:
            if addr in self._clients:
                self._clients[addr] = now
        elif msg_id == nn.NAT_REQUEST_MODELDEF:
            self._reply(nn.encode_model_definitions(self.model_definitions(), self.version), addr)
        elif msg_id == nn.NAT_REQUEST_FRAMEOFDATA:
            self._reply(nn.encode_frame(self.make_frame(now - self.time_origin_s), self.version), addr)
        elif msg_id == nn.NAT_DISCONNECT:
            self._clients.pop(addr, None)
        elif msg_id == nn.NAT_REQUEST:
            text = bytes(payload).split(b"\x00", 1)[0].decode("utf-8", "replace")
            self._reply(nn.encode_response(self._command(text)), addr)
        else:
            self._reply(nn.encode_message(nn.NAT_UNRECOGNIZED_REQUEST), addr)

    def _command(self, text: str) -> int:
        """Motive's string commands: 0 done, -1 refused."""
        name, _, arg = text.partition(",")
        if name == "Bitstream":
            try:
                major, minor = (int(x) for x in arg.split(".")[:2])
                nn.layout((major, minor))
            except ValueError:
                return -1
            self.version = (major, minor)
            return 0
        if name in ("TimelinePlay", "TimelineStop", "SetPlaybackCurrentFrame", "UnitsToMillimeters"):
            return 0
        return -1

    def _run(self) -> None:
        period_ns = int(round(1e9 / self.config.rate_hz))
        with timebase.participant("natnet-emulator"):
            next_ns = (timebase.monotonic_ns() // period_ns + 1) * period_ns
            while not self._stop.is_set():
                wait = min(max(next_ns - timebase.monotonic_ns(), 0) * 1e-9, 0.05)
                ready = timebase.wait_readable([self._cmd], wait)
                now = self.clock()
                if ready:
                    for _ in range(64):  # bounded drain, frames must keep going out
                        try:
                            data, addr = self._cmd.recvfrom(65536)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:
                            break
                        self._handle(data, addr, now)
                now_ns = timebase.monotonic_ns()
                if now_ns < next_ns:
                    continue
                tick_ns = next_ns
                next_ns += period_ns
                if now_ns - next_ns > period_ns:  # fell behind (a busy machine): skip, do not burst
                    # as Motive's cameras: a frame is of its instant on the grid, and the frames not
                    # sent keep their numbers (a gap the reader counts), so stamps and numbers agree
                    self.late_ticks += 1
                    due_ns = (now_ns // period_ns) * period_ns
                    for _ in range((due_ns - tick_ns) // period_ns):
                        self._frame_number += 1
                        self.skipped_frame_numbers.append(self._frame_number)
                    tick_ns, next_ns = due_ns, due_ns + period_ns
                # the tick's instant, where the emulator's clock is the grid's (a test may give another)
                on_grid = self.clock is timebase.monotonic
                self._tick(now, (now_ns - tick_ns) * 1e-9, tick_ns * 1e-9 if on_grid else None)

    def _tick(self, now: float, late_s: float = 0.0, t_tick: float | None = None) -> None:
        cfg = self.config
        for addr, seen in list(self._clients.items()):
            if now - seen > cfg.client_timeout_s:
                del self._clients[addr]
        frame = self.make_frame((now if t_tick is None else t_tick) - self.time_origin_s, late_s)
        if cfg.frame_drop_probability > 0.0 and self._rng.random() < cfg.frame_drop_probability:
            self.frames_dropped += 1
            self.dropped_frame_numbers.append(frame.frame_number)
            return
        data = nn.encode_frame(frame, self.version)
        for addr in list(self._clients):
            self._send(data, addr)
            self.frames_sent += 1
        if self.multicast_group:
            self._send(data, (self.multicast_group, self.multicast_data_port))


# ---------------------------------------------------------------- scenario streaming (the CLI's `land sim-mocap`)

def scenario_emulator(scenario, config: EmulatorConfig = EmulatorConfig(), host: str = "127.0.0.1",
                      command_port: int = 1510) -> NatNetEmulator:
    """An emulator (not started) streaming a scenario's deck motion as "deck" (id 1) and a vehicle
    hovering at the scenario's start as "vehicle" (id 2); t = 0 of the motion is the start."""
    start = scenario.start
    hover = {"vehicle": (np.asarray(start.position_m, dtype=float), euler_to_quat(start.euler_rad))}
    source = merge_sources(motion_source(scenario.platform), lambda t_s: hover)
    return NatNetEmulator(source, (EmulatedBody("deck", 1), EmulatedBody("vehicle", 2)), config,
                          host=host, command_port=command_port)


def serve(emulator: NatNetEmulator, duration_s: float | None, status_every_s: float = 1.0,
          on_status: Callable[[NatNetEmulator], None] | None = None,
          clock: Callable[[], float] = timebase.monotonic, sleep: Callable[[float], None] = timebase.sleep) -> None:
    """Run a started emulator for duration_s (None: until KeyboardInterrupt), reporting every status_every_s."""
    t_end = None if duration_s is None else clock() + duration_s
    while t_end is None or clock() < t_end:
        left = status_every_s if t_end is None else min(status_every_s, t_end - clock())
        sleep(max(left, 0.0))
        if on_status is not None:
            on_status(emulator)
