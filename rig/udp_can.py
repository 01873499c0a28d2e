"""CAN frames over unicast UDP: the dry-run transport between processes on one machine.

python-can's ``virtual`` bus is in-process only, and its ``udp_multicast`` bus sends multicast,
which this project never does. This bus carries real CAN frames (CANopen on top, unchanged)
between two or more processes over UDP *unicast*, normally on 127.0.0.1. It is for
``land fly --dry-run`` and tests; real flights use socketcan, pcan or slcan.

Open it as ``UdpCanBus(channel)`` (or through :class:`rig.bus.CanBus` with
``BusSettings(interface="udp", channel="127.0.0.1:PORT")``); it is deliberately not registered
in python-can's interface table, which would mean patching python-can's module globals.
Channels:

* ``"HOST:PORT"`` -- a *client*: binds ``local`` (default ``127.0.0.1:0``, an ephemeral port)
  and exchanges frames with the server at HOST:PORT only (datagrams from anyone else are
  dropped). It says hello when it opens and every ``keepalive_s`` so the server knows it before
  it sends any frame, and goodbye on shutdown.
* ``"listen:HOST:PORT"`` -- a *server* (the emulated rig): binds HOST:PORT (PORT 0: ephemeral,
  read :attr:`UdpCanBus.local_address`) and learns its peers from their datagrams. A frame it
  sends goes to every peer heard within ``peer_timeout_s``; a frame from one peer is delivered
  here and relayed to the other peers, so every node sees every frame, as on a CAN bus. Frames
  sent while no peer is known are dropped (a bus with nobody listening).

Wire format, one datagram per message, little-endian::

    header  "<2sBB"   magic b"CU", version 1, kind (0 frame, 1 hello, 2 goodbye)
    frame   "<IBBd"   arbitration id, flags, dlc, timestamp (s, the sender's timebase.time() at send)
            data      the remaining bytes (0-8, CAN FD 0-64)

flags: bit 0 extended id, 1 remote (RTR), 2 error frame, 3 FD, 4 bit-rate switch, 5 error state
indicator. The received message keeps the sender's timestamp, as python-can's virtual bus does
(one machine, one clock). Malformed datagrams are counted (:attr:`UdpCanBus.malformed`) and dropped.
"""

from __future__ import annotations

import ipaddress
import socket
import struct
import threading

import can
from can.broadcastmanager import (LimitedDurationCyclicSendTaskABC, ModifiableCyclicTaskABC,
                                  RestartableCyclicTaskABC)
import timebase
from timebase import faults

MAGIC = b"CU"
VERSION = 1
KIND_FRAME, KIND_HELLO, KIND_BYE = 0, 1, 2
_HEADER = struct.Struct("<2sBB")
_FRAME = struct.Struct("<IBBd")
F_EXTENDED, F_REMOTE, F_ERROR, F_FD, F_BRS, F_ESI = 0x01, 0x02, 0x04, 0x08, 0x10, 0x20
LISTEN_PREFIX = "listen:"


class UdpCanError(can.CanInitializationError):
    """A channel that cannot be used or a socket that cannot be bound; ``str()`` is one line."""


def parse_address(text: str, what: str = "channel") -> tuple[str, int]:
    """``"HOST:PORT"`` (an IPv4 unicast literal, port 0-65535) into (host, port)."""
    if not isinstance(text, str) or ":" not in text:
        raise UdpCanError(f"udp {what} {text!r}: expected HOST:PORT, e.g. 127.0.0.1:47000")
    host, _, port = text.rpartition(":")
    try:
        ip = ipaddress.IPv4Address(host)
    except ValueError:
        raise UdpCanError(f"udp {what} {text!r}: expected an IPv4 address such as 127.0.0.1 before the port") from None
    if ip.is_multicast or ip == ipaddress.IPv4Address("255.255.255.255"):
        raise UdpCanError(f"udp {what} {text!r}: expected a unicast address (this bus never multicasts)")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UdpCanError(f"udp {what} {text!r}: expected a port from 0 to 65535 after the host")
    return str(ip), int(port)


def encode_message(msg: can.Message, timestamp: float | None = None) -> bytes:
    """One CAN frame as a datagram (see the module doc); ``timestamp`` (s) instead of the message's."""
    flags = ((F_EXTENDED if msg.is_extended_id else 0) | (F_REMOTE if msg.is_remote_frame else 0)
             | (F_ERROR if msg.is_error_frame else 0) | (F_FD if msg.is_fd else 0)
             | (F_BRS if msg.bitrate_switch else 0) | (F_ESI if msg.error_state_indicator else 0))
    data = bytes(msg.data or b"")
    return (_HEADER.pack(MAGIC, VERSION, KIND_FRAME)
            + _FRAME.pack(msg.arbitration_id, flags, msg.dlc, float(msg.timestamp if timestamp is None else timestamp))
            + data)


def decode_datagram(data: bytes, channel=None) -> tuple[int, can.Message | None]:
    """(kind, message or None); raises ValueError on a malformed datagram."""
    if len(data) < _HEADER.size:
        raise ValueError("shorter than the header")
    magic, version, kind = _HEADER.unpack_from(data)
    if magic != MAGIC or version != VERSION:
        raise ValueError(f"not a version-{VERSION} udp CAN datagram")
    if kind in (KIND_HELLO, KIND_BYE):
        return kind, None
    if kind != KIND_FRAME or len(data) < _HEADER.size + _FRAME.size:
        raise ValueError(f"unknown kind {kind} or truncated frame")
    can_id, flags, dlc, ts = _FRAME.unpack_from(data, _HEADER.size)
    payload = data[_HEADER.size + _FRAME.size:]
    ext, fd = bool(flags & F_EXTENDED), bool(flags & F_FD)
    if can_id > (0x1FFFFFFF if ext else 0x7FF):
        raise ValueError(f"id 0x{can_id:X} too large")
    if len(payload) > (64 if fd else 8) or (not flags & F_REMOTE and dlc != len(payload)):
        raise ValueError(f"dlc {dlc} does not fit {len(payload)} data bytes")
    msg = can.Message(timestamp=ts, arbitration_id=can_id, is_extended_id=ext, is_remote_frame=bool(flags & F_REMOTE),
                      is_error_frame=bool(flags & F_ERROR), is_fd=fd, bitrate_switch=bool(flags & F_BRS),
                      error_state_indicator=bool(flags & F_ESI), dlc=dlc, data=payload, channel=channel,
                      is_rx=True, check=False)
    return kind, msg


class UdpCanBus(can.BusABC):
    """A python-can bus over unicast UDP (see the module doc for channels and the wire format).

    ``bitrate`` is accepted and ignored (there is no bit timing on a datagram);
    ``receive_own_messages`` is accepted and must be false.
    """

    def __init__(self, channel: str, can_filters=None, *, local: str = "127.0.0.1:0", keepalive_s: float = 1.0,
                 peer_timeout_s: float = 3.0, receive_own_messages: bool = False, bitrate: int | None = None,
                 **kwargs):
        if receive_own_messages:
            raise UdpCanError("udp bus: receive_own_messages is not supported")
        if not isinstance(channel, str):
            raise UdpCanError(f"udp channel {channel!r}: expected HOST:PORT or listen:HOST:PORT")
        self.listening = channel.startswith(LISTEN_PREFIX)
        if self.listening:
            bind = parse_address(channel[len(LISTEN_PREFIX):])
            self.peer: tuple[str, int] | None = None
        else:
            bind = parse_address(local, "local address")
            self.peer = parse_address(channel)
            if self.peer[1] == 0:
                raise UdpCanError(f"udp channel {channel!r}: expected the server's port, not 0")
        self.channel = channel
        self.channel_info = f"udp {'server on' if self.listening else 'client of'} {channel}"
        self.keepalive_s = float(keepalive_s)
        self.peer_timeout_s = float(peer_timeout_s)
        self.bitrate = bitrate
        self._peers: dict[tuple[str, int], float] = {}   # server: address -> last heard (monotonic s)
        self._lock = threading.Lock()
        self.malformed = 0
        self.foreign = 0        # datagrams from an address that is not our server (client)
        self.dropped_tx = 0     # frames sent while no peer was known, or refused by the socket
        self.sent = 0
        self.received = 0
        # a dry run's fault injection (timebase.faults): a corrupted CAN frame fails the receivers'
        # CRC check on the wire and is never delivered, so corrupting this bus loses the sender's frames
        self._sock = faults.wrap(socket.socket(socket.AF_INET, socket.SOCK_DGRAM), crc_on_wire=True)
        try:
            self._sock.bind(bind)
        except OSError as exc:
            self._sock.close()
            raise UdpCanError(f"udp bus: cannot bind {bind[0]}:{bind[1]} ({exc.strerror or exc})") from None
        self._local = self._sock.getsockname()
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._sock.setblocking(False)
        self._next_hello = 0.0
        super().__init__(channel, can_filters=can_filters, **kwargs)
        if not self.listening:
            self._hello()

    # ------------------------------------------------------------ addresses
    @property
    def local_address(self) -> tuple[str, int]:
        """Where this bus receives (host, port); a server's port is what clients connect to."""
        return self._local

    def peers(self) -> tuple[tuple[str, int], ...]:
        """The addresses frames go to now (a client: its server; a server: peers heard lately)."""
        if not self.listening:
            return (self.peer,)
        now = timebase.monotonic()
        with self._lock:
            for a in [a for a, t in self._peers.items() if now - t > self.peer_timeout_s]:
                del self._peers[a]
            return tuple(self._peers)

    # ------------------------------------------------------------ python-can
    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        # stamped when sent, as python-can's virtual bus does (canopen leaves timestamps at 0)
        self._sendto(encode_message(msg, timebase.time()), self.peers(), count=True)

    def _sendto(self, data: bytes, addresses, *, count: bool = False) -> None:
        if count and not addresses:
            self.dropped_tx += 1
        for a in addresses:
            try:
                self._sock.sendto(data, a)
                if count:
                    self.sent += 1
            except OSError:   # a full buffer or a vanished peer: a lost frame, as on a bus with errors
                if count:
                    self.dropped_tx += 1

    def _hello(self) -> None:
        self._sendto(_HEADER.pack(MAGIC, VERSION, KIND_HELLO), (self.peer,))
        self._next_hello = timebase.monotonic() + self.keepalive_s

    def _recv_internal(self, timeout: float | None):
        # the receiving thread (canopen's notifier) holds a lockstep clock while it handles a frame
        timebase.enroll(f"can-rx {self.channel}")
        deadline = None if timeout is None else timebase.monotonic() + max(timeout, 0.0)
        while True:
            now = timebase.monotonic()
            if not self.listening and now >= self._next_hello:
                self._hello()
            wait = None if self.listening else max(0.0, self._next_hello - now)
            if deadline is not None:
                left = max(0.0, deadline - now)
                wait = left if wait is None else min(wait, left)
            if self._sock.fileno() < 0:     # closed under us by shutdown()
                return None, False
            ready = timebase.wait_readable([self._sock], wait)
            if self._sock.fileno() < 0:
                return None, False
            if ready:
                try:
                    data, addr = self._sock.recvfrom(256)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    return None, False
                msg = self._accept(data, addr)
                if msg is not None:
                    return msg, False
            elif deadline is not None and timebase.monotonic() >= deadline:
                return None, False

    def _accept(self, data: bytes, addr) -> can.Message | None:
        if not self.listening and addr != self.peer:
            self.foreign += 1
            return None
        try:
            # the channel as given (no spaces): candump logs put it in one column
            kind, msg = decode_datagram(data, self.channel)
        except ValueError:
            self.malformed += 1
            return None
        if self.listening:
            with self._lock:
                if kind == KIND_BYE:
                    self._peers.pop(addr, None)
                else:
                    self._peers[addr] = timebase.monotonic()
            if msg is not None:
                others = tuple(a for a in self.peers() if a != addr)
                if others:
                    self._sendto(data, others)   # the other nodes on the "bus" see it too
        if msg is not None:
            self.received += 1
        return msg

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        if not self.listening:
            self._sendto(_HEADER.pack(MAGIC, VERSION, KIND_BYE), (self.peer,))
        super().shutdown()
        self._sock.close()

    @staticmethod
    def _detect_available_configs():
        return []

    def _send_periodic_internal(self, msgs, period: float, duration: float | None = None, autostart: bool = True,
                                modifier_callback=None):
        # on a lockstep clock the heartbeats and event-timer PDOs keep the simulated time, not the host's
        if not timebase.clock().lockstep:
            return super()._send_periodic_internal(msgs, period, duration, autostart, modifier_callback)
        return ClockCyclicSendTask(self, msgs, period, duration, autostart, modifier_callback)


class ClockCyclicSendTask(LimitedDurationCyclicSendTaskABC, ModifiableCyclicTaskABC, RestartableCyclicTaskABC):
    """python-can's cyclic send task on :mod:`timebase`'s clock: each message is sent on the
    instants ``k * period`` of the clock by a participant thread."""

    def __init__(self, bus, messages, period: float, duration: float | None = None, autostart: bool = True,
                 modifier_callback=None):
        super().__init__(messages, period, duration)
        self.bus = bus
        self.modifier_callback = modifier_callback
        self.stopped = True
        self.thread: threading.Thread | None = None
        if autostart:
            self.start()

    def stop(self) -> None:
        self.stopped = True

    def start(self) -> None:
        self.stopped = False
        if self.thread is None or not self.thread.is_alive():
            self.thread = threading.Thread(target=self._run, daemon=True,
                                           name=f"cyclic 0x{self.messages[0].arbitration_id:X}")
            timebase.start(self.thread)

    def _run(self) -> None:
        end_ns = None if not self.duration else timebase.monotonic_ns() + int(self.duration * 1e9)
        ticker = timebase.Ticker(self.period)
        index = 0
        with timebase.participant(f"cyclic 0x{self.messages[0].arbitration_id:X}"):
            while not self.stopped:
                t = ticker.wait()
                if self.stopped or (end_ns is not None and t >= end_ns):
                    break
                msg = self.messages[index]
                if self.modifier_callback is not None:
                    self.modifier_callback(msg)
                try:
                    self.bus.send(msg)
                except Exception:   # noqa: BLE001 - a bus shut down under the task ends it
                    break
                index = (index + 1) % len(self.messages)
        self.stopped = True

