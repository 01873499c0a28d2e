"""Link faults injected on purpose into one process of a dry run: its sockets cut, or its output corrupted.

The fault matrix (bench.fault_matrix) starts a dry run with ``LAND_FAULT_INJECTION=1`` in the
environment of every process; then, and only then, each process's links are wrapped at the point
where bytes leave and arrive (a UDP socket's ``sendto``/``recvfrom``, a timebase.channel pipe's
``put``/``get``), and a signal from the harness starts a fault in that one process, as SIGKILL and
SIGSTOP do:

* ``cut`` (SIGRTMIN+1): from then on nothing the process sends leaves it and nothing sent to it is
  read (a cable pulled, a switch port dead).
* ``corrupt`` (SIGRTMIN+2): from then on every datagram or message it sends has one byte inverted
  (XOR 0xFF; the byte's place pseudo-random per message, the same in every run), what it receives
  is untouched. A link whose wire carries a CRC (CAN: the controller checks it in hardware) is
  wrapped with ``crc_on_wire``: a corrupted frame never reaches any receiver, so there the fault is
  the sender's frames lost.

Without the environment variable nothing is wrapped: a flight's sockets are the plain ones.
"""

from __future__ import annotations

import os
import signal
import socket

ENV = "LAND_FAULT_INJECTION"
CUT, CORRUPT = "cut", "corrupt"
FAULTS = (CUT, CORRUPT)

_state: dict = {"fault": None, "sent": 0}


def enabled() -> bool:
    """Whether this process was started for fault injection (the environment variable)."""
    return os.environ.get(ENV) == "1"


def signal_for(fault: str) -> int:
    """The signal that starts ``fault`` in a process that :func:`arm` ed."""
    return {CUT: signal.SIGRTMIN + 1, CORRUPT: signal.SIGRTMIN + 2}[fault]


def arm() -> bool:
    """In a process started for fault injection: take the faults' signals (call from the main
    thread at the process's entry). True if armed. The handler only sets a flag: it may run inside
    any thread's Python code."""
    if not enabled():
        return False
    for fault in FAULTS:
        signal.signal(signal_for(fault), lambda sig, _frame: start(CUT if sig == signal_for(CUT) else CORRUPT))
    return True


def start(fault: str | None) -> None:
    """Start ``fault`` in this process now (None: end it)."""
    if fault is not None and fault not in FAULTS:
        raise ValueError(f"fault {fault!r}: expected one of {', '.join(FAULTS)}")
    _state["fault"] = fault


def active() -> str | None:
    return _state["fault"]


def corrupted(data: bytes, k: int) -> bytes:
    """``data`` with one byte inverted, at a place picked from the message's number ``k``."""
    if not data:
        return data
    i = (k * 2654435761 + 12345) % len(data)
    return data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:]


def outgoing(data: bytes, *, crc_on_wire: bool = False) -> bytes | None:
    """What leaves for ``data`` under the fault now: the bytes, altered bytes, or None (nothing)."""
    fault = _state["fault"]
    if fault is None:
        return data
    if fault == CUT or crc_on_wire:
        return None
    _state["sent"] += 1
    return corrupted(bytes(data), _state["sent"])


def incoming_cut() -> bool:
    """Whether what arrives now is to be dropped unread."""
    return _state["fault"] == CUT


class FaultySocket:
    """A UDP socket whose datagrams go through :func:`outgoing` and, while cut, whose arrivals are
    drained and dropped (the receive then says "nothing there", BlockingIOError, as a non-blocking
    socket does). Everything else is the socket's own."""

    def __init__(self, sock: socket.socket, crc_on_wire: bool = False):
        self._sock = sock
        self._crc_on_wire = crc_on_wire

    def __getattr__(self, name):
        return getattr(self._sock, name)

    def sendto(self, data, *args):
        out = outgoing(data, crc_on_wire=self._crc_on_wire)
        return len(data) if out is None else self._sock.sendto(out, *args)

    def send(self, data, *args):
        out = outgoing(data, crc_on_wire=self._crc_on_wire)
        return len(data) if out is None else self._sock.send(out, *args)

    def _drained(self) -> None:
        for _ in range(10_000):     # bounded: a sender faster than this drain is still cut next call
            try:
                self._sock.recvfrom(65536, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
        raise BlockingIOError(11, "the fault injection cut this socket")

    def recvfrom(self, *args):
        got = self._sock.recvfrom(*args)
        if incoming_cut():
            self._drained()
        return got

    def recv(self, *args):
        got = self._sock.recv(*args)
        if incoming_cut():
            self._drained()
        return got


def wrap(sock, *, crc_on_wire: bool = False):
    """``sock`` wrapped for fault injection in a process started for it; else ``sock`` itself."""
    return FaultySocket(sock, crc_on_wire) if enabled() else sock
