"""A one-way message channel between processes that keeps the lockstep clock's causality.

``multiprocessing.Queue`` hands each message to a feeder thread that writes it later, on the host's
time: in lockstep the clock could move on between the ``put`` and the bytes reaching the pipe, so
a message sent at t was read at t or at the reader's next step, as the host happened to schedule
it. A :class:`Channel`'s ``put`` writes the message into the pipe before it returns, in the
sender's own step, and ``get`` waits on the pipe through :mod:`timebase` (in lockstep the master
wakes the reader at the instant the bytes arrive). Picklable to a 'spawn' child as a Process
argument; one reader, any number of writers.

Each message is its pickle behind a CRC-32 of it: a message whose bytes were altered on the way
raises :class:`ChannelError` and is never unpickled into an object (a pickle with one byte changed
may still load, as a plan with a wrong number in it). A dry run's fault injection
(:mod:`timebase.faults`) cuts or corrupts a process's channels here.
"""

from __future__ import annotations

import fcntl
import multiprocessing as mp
import pickle
import queue
import struct
import zlib

import timebase
from timebase import faults

PIPE_BYTES = 1 << 20   # the pipe's capacity: a message up to this size is written without waiting for the reader
_CRC = struct.Struct("<I")
_DROPPED = object()    # what a cut reader read: nothing


class ChannelError(OSError):
    """A message that failed its CRC: the channel carries altered bytes; ``str()`` is one line."""


class Channel:
    def __init__(self, ctx=None):
        ctx = ctx or mp.get_context("spawn")
        self._r, self._w = ctx.Pipe(duplex=False)
        try:
            fcntl.fcntl(self._w.fileno(), fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        except (AttributeError, OSError):   # a smaller pipe only makes large messages wait for the reader
            pass
        self._lock = ctx.Lock()

    def put(self, obj) -> None:
        """Write ``obj`` into the pipe now (blocks only if the pipe is full)."""
        data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
        out = faults.outgoing(_CRC.pack(zlib.crc32(data)) + data)
        if out is None:
            return
        with self._lock:
            self._w.send_bytes(out)

    def _read(self):
        data = self._r.recv_bytes()
        if faults.incoming_cut():
            return _DROPPED
        if len(data) < _CRC.size or _CRC.unpack_from(data)[0] != zlib.crc32(memoryview(data)[_CRC.size:]):
            raise ChannelError(f"a message of {len(data)} bytes failed its CRC-32: the channel altered it")
        return pickle.loads(memoryview(data)[_CRC.size:])

    def get_nowait(self):
        """The next message; queue.Empty if none has arrived, ChannelError if it arrived altered."""
        while self._r.poll(0):
            got = self._read()
            if got is not _DROPPED:
                return got
        raise queue.Empty

    def get(self, timeout_s: float | None = None):
        """The next message, waiting up to ``timeout_s`` on the clock (None: for ever); queue.Empty
        on a timeout, EOFError when every writer is closed, ChannelError if it arrived altered."""
        end = None if timeout_s is None else timebase.monotonic() + timeout_s
        while True:
            left = None if end is None else max(0.0, end - timebase.monotonic())
            if not self._r.poll(0) and not timebase.wait_readable([self._r.fileno()], left):
                raise queue.Empty
            got = self._read()
            if got is not _DROPPED:
                return got

    def close(self) -> None:
        for c in (self._r, self._w):
            try:
                c.close()
            except OSError:
                pass
