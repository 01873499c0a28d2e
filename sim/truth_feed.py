"""The truth feed: true poses of simulated bodies between the processes of the dry-run world.

The software vehicle sends its own true state, the emulated rig the deck's; the mocap emulator
streams what it receives as NatNet, and the vehicle lands on the deck it receives. This is the
simulation's ground truth, never seen by the ground station (which sees mocap and MAVLink only).

One UDP datagram (unicast, normally 127.0.0.1) per body and instant, little-endian::

    "<4sB"   magic b"TRU1", length n of the name (1-64)
    n bytes  body name, UTF-8 (e.g. "vehicle", "deck")
    "<q13d"  t_ns: time.monotonic_ns() of the instant the state is true at (CLOCK_MONOTONIC,
             shared by every process on the machine), then
             p_world_m (3, ENU), q_world_body (4, w x y z), v_world_mps (3, ENU),
             omega_world_radps (3, angular velocity in the world frame)

:class:`TruthSender` sends to a list of receivers; :class:`TruthReceiver` binds a port (0:
ephemeral), drains what has arrived without blocking (:meth:`TruthReceiver.poll`) and keeps a
short history per body, so :meth:`TruthReceiver.at` can give the state at any recent instant
(interpolated between samples, extrapolated a little past the newest).
"""

from __future__ import annotations

import collections
import socket
import struct
from dataclasses import dataclass

import numpy as np

from frames import quat_multiply, rotvec_to_quat

MAGIC = b"TRU1"
_HEAD = struct.Struct("<4sB")
_BODY = struct.Struct("<q13d")
MAX_NAME = 64


@dataclass(frozen=True)
class TruthSample:
    """One body's true state at ``t_ns`` (monotonic ns); world ENU, quaternion w first."""

    name: str
    t_ns: int
    p_world_m: np.ndarray          # (3,)
    q_world_body: np.ndarray       # (4,)
    v_world_mps: np.ndarray        # (3,)
    omega_world_radps: np.ndarray  # (3,)


def encode(s: TruthSample) -> bytes:
    name = s.name.encode()
    if not 1 <= len(name) <= MAX_NAME:
        raise ValueError(f"body name {s.name!r}: expected 1 to {MAX_NAME} bytes of UTF-8")
    vals = [float(x) for x in (*s.p_world_m, *s.q_world_body, *s.v_world_mps, *s.omega_world_radps)]
    if len(vals) != 13:
        raise ValueError("a truth sample needs p (3), q (4), v (3) and omega (3)")
    return _HEAD.pack(MAGIC, len(name)) + name + _BODY.pack(int(s.t_ns), *vals)


def decode(data: bytes) -> TruthSample:
    """One datagram; raises ValueError if it is not a well-formed truth sample."""
    if len(data) < _HEAD.size:
        raise ValueError("shorter than the header")
    magic, n = _HEAD.unpack_from(data)
    if magic != MAGIC or not 1 <= n <= MAX_NAME or len(data) != _HEAD.size + n + _BODY.size:
        raise ValueError("not a truth-feed datagram")
    name = data[_HEAD.size:_HEAD.size + n].decode("utf-8", "strict")
    t_ns, *v = _BODY.unpack_from(data, _HEAD.size + n)
    a = np.array(v)
    if not np.all(np.isfinite(a)):
        raise ValueError("non-finite values")
    return TruthSample(name, int(t_ns), a[0:3], a[3:7], a[7:10], a[10:13])


class TruthSender:
    """Sends truth samples from an ephemeral port of ``host`` to ``destinations`` [(host, port)]."""

    def __init__(self, destinations, host: str = "127.0.0.1"):
        self.destinations = [(str(h), int(p)) for h, p in destinations]
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, 0))
        self.sent = 0
        self.errors = 0

    def send(self, name: str, t_ns: int, p_world_m, q_world_body, v_world_mps=(0.0, 0.0, 0.0),
             omega_world_radps=(0.0, 0.0, 0.0)) -> None:
        data = encode(TruthSample(name, t_ns, p_world_m, q_world_body, v_world_mps, omega_world_radps))
        for d in self.destinations:
            try:
                self._sock.sendto(data, d)
                self.sent += 1
            except OSError:   # a receiver that is gone (or a full buffer): it misses this one
                self.errors += 1

    def close(self) -> None:
        self._sock.close()


def carried(s: TruthSample, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and attitude of ``s`` carried ``dt_s`` (s) on its velocity and world-frame rate."""
    q = quat_multiply(rotvec_to_quat(s.omega_world_radps * dt_s), s.q_world_body)   # world-frame rate: left
    return s.p_world_m + s.v_world_mps * dt_s, q / np.linalg.norm(q)


def state_at(history, t_ns: int, extrapolate_s: float) -> TruthSample | None:
    """The state at ``t_ns`` from samples oldest first: linear between the two around it (q by
    normalised lerp), from the newest with its velocities up to ``extrapolate_s`` past it, and
    beyond that held (position and attitude where the extrapolation ended, velocities zero)."""
    if not history:
        return None
    last = history[-1]
    if t_ns >= last.t_ns:
        dt = (t_ns - last.t_ns) * 1e-9
        held = dt > extrapolate_s
        dt = min(dt, extrapolate_s)
        p, q = carried(last, dt)
        z = np.zeros(3)
        return TruthSample(last.name, t_ns, p, q, z if held else last.v_world_mps, z if held else last.omega_world_radps)
    first = history[0]
    if t_ns <= first.t_ns:
        return first
    lo, hi = 0, len(history) - 1          # bisect: history[lo].t_ns <= t_ns < history[hi].t_ns
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if history[mid].t_ns <= t_ns:
            lo = mid
        else:
            hi = mid
    a, b = history[lo], history[hi]
    w = (t_ns - a.t_ns) / (b.t_ns - a.t_ns)
    qb = b.q_world_body if float(a.q_world_body @ b.q_world_body) >= 0.0 else -b.q_world_body
    q = (1.0 - w) * a.q_world_body + w * qb
    return TruthSample(a.name, t_ns, (1.0 - w) * a.p_world_m + w * b.p_world_m, q / np.linalg.norm(q),
                       (1.0 - w) * a.v_world_mps + w * b.v_world_mps,
                       (1.0 - w) * a.omega_world_radps + w * b.omega_world_radps)


class TruthReceiver:
    """Receives truth samples on ``host:port`` (0: ephemeral, see :attr:`port`); never blocks.

    Keeps the samples of the last ``history_s`` per body (older or repeated times are dropped:
    UDP may reorder). Use from one thread.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, history_s: float = 1.0, max_rate_hz: float = 1000.0):
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._sock.setblocking(False)
        self._maxlen = max(4, int(history_s * max_rate_hz))
        self._history: dict[str, collections.deque] = {}
        self.received = 0
        self.malformed = 0
        self.out_of_order = 0

    @property
    def port(self) -> int:
        return self._sock.getsockname()[1]

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def poll(self, max_datagrams: int = 1000) -> int:
        """Take in what has arrived (at most ``max_datagrams``); returns how many were kept."""
        n = 0
        for _ in range(max_datagrams):
            try:
                data = self._sock.recv(512)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            try:
                s = decode(data)
            except ValueError:
                self.malformed += 1
                continue
            h = self._history.get(s.name)
            if h is None:
                h = self._history[s.name] = collections.deque(maxlen=self._maxlen)
            if h and s.t_ns <= h[-1].t_ns:
                self.out_of_order += 1
                continue
            h.append(s)
            self.received += 1
            n += 1
        return n

    def names(self) -> tuple[str, ...]:
        return tuple(self._history)

    def latest(self, name: str) -> TruthSample | None:
        h = self._history.get(name)
        return h[-1] if h else None

    def at(self, name: str, t_ns: int, extrapolate_s: float = 0.05) -> TruthSample | None:
        """The body's state at ``t_ns`` (see :func:`state_at`); None before its first sample."""
        return state_at(self._history.get(name), int(t_ns), extrapolate_s)

    def close(self) -> None:
        self._sock.close()
