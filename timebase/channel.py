"""A one-way message channel between processes that keeps the lockstep clock's causality.

``multiprocessing.Queue`` hands each message to a feeder thread that writes it later, on the host's
time: in lockstep the clock could move on between the ``put`` and the bytes reaching the pipe, so
a message sent at t was read at t or at the reader's next step, as the host happened to schedule
it. A :class:`Channel`'s ``put`` writes the message into the pipe before it returns, in the
sender's own step, and ``get`` waits on the pipe through :mod:`timebase` (in lockstep the master
wakes the reader at the instant the bytes arrive). Picklable to a 'spawn' child as a Process
argument; one reader, any number of writers.
"""

from __future__ import annotations

import fcntl
import multiprocessing as mp
import queue

import timebase

PIPE_BYTES = 1 << 20   # the pipe's capacity: a message up to this size is written without waiting for the reader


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
        with self._lock:
            self._w.send(obj)

    def get_nowait(self):
        """The next message; queue.Empty if none has arrived."""
        if not self._r.poll(0):
            raise queue.Empty
        return self._r.recv()

    def get(self, timeout_s: float | None = None):
        """The next message, waiting up to ``timeout_s`` on the clock (None: for ever); queue.Empty
        on a timeout, EOFError when every writer is closed."""
        if not self._r.poll(0) and not timebase.wait_readable([self._r.fileno()], timeout_s):
            raise queue.Empty
        return self._r.recv()

    def close(self) -> None:
        for c in (self._r, self._w):
            try:
                c.close()
            except OSError:
                pass
