"""One writer for a candump log (``can.log``): frames from any thread, written whole by one thread.

python-can's CanutilsLogWriter is not thread-safe: two threads writing at once tear lines and
interleave records. Every tap (the bus's receive thread, the SYNC stream, SDO calls) hands its
frame to :meth:`CanLog.on_message_received`, which only appends to a bounded in-memory queue and
never waits on the disk; one writer thread formats and writes, and flushes every
``flush_interval_s``. A full queue drops the frame and counts it (``dropped``).
"""

from __future__ import annotations

import collections
import threading
import time

import can


class CanLog(can.Listener):
    """A thread-safe, non-blocking candump writer; ``frames`` written, ``dropped`` on overflow."""

    def __init__(self, path, *, mode: str = "a", max_queue: int = 200_000, flush_interval_s: float = 0.5):
        self._f = open(path, mode)
        self._writer = can.CanutilsLogWriter(self._f)
        self._q: collections.deque = collections.deque()
        self._max = int(max_queue)
        self._flush_s = float(flush_interval_s)
        self._closing = threading.Event()
        self.frames = 0
        self.dropped = 0
        # host time on purpose: this thread never holds a lockstep clock and only moves bytes
        self._thread = threading.Thread(target=self._run, name="can-log", daemon=True)
        self._thread.start()

    def on_message_received(self, msg: can.Message) -> None:
        if len(self._q) >= self._max:
            self.dropped += 1
            return
        self._q.append(msg)        # deque.append is atomic: no lock, no wait

    def _drain(self) -> None:
        q = self._q
        while q:
            self._writer.on_message_received(q.popleft())
            self.frames += 1

    def _run(self) -> None:
        last = time.monotonic()
        while not self._closing.wait(0.01):
            self._drain()
            if time.monotonic() - last >= self._flush_s:
                self._f.flush()
                last = time.monotonic()
        self._drain()

    def stop(self) -> None:
        """Write what is queued, flush and close (idempotent)."""
        if self._closing.is_set():
            return
        self._closing.set()
        self._thread.join(10.0)
        self._writer.stop()
