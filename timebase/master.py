"""The lockstep clock's master: ``python -m timebase.master DIR [--rate R] [--parent-pid PID]``.

It owns the simulated clock of one dry run. Every participant thread (of any process) tells it the
instant it next has to run at (SLEEP) and, optionally, sockets whose input should wake it earlier.
The master moves the clock to the earliest such instant only when every participant is asleep and
none of the watched sockets holds input, then wakes the participants due (GO). While one works, or
is stopped (SIGSTOP, a host stall), the clock stands still for all: what a slow host changes is the
wall time of the run, never its events. ``--rate R`` paces the clock at R times real time at most
(1: real time; 0: as fast as the CPU allows); with nothing due it follows real time at that pace.
The clock starts at a whole second and stands there until the first participant joins.

It writes ``DIR/clock.json`` when ready and ``DIR/clock-report.json`` when it ends (SIGTERM, or its
parent process gone).
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import socket
import sys
import time
import uuid
from pathlib import Path

from timebase.lifetime import end_with_parent
from timebase.protocol import (GO, HELLO, INFO_FILE, MAX_FDS, MSG, NEVER, RELEASE, REPORT_FILE, SHM_FILE,
                               SLEEP, open_shm, write_shm)

HOLD_WARN_S = 10.0     # a participant that holds the clock this long (wall) is named in the log
BEHIND_NS = 2_000_000  # further behind the pace than this: the pace restarts from now (no catch-up burst)


class _Participant:
    __slots__ = ("sock", "fd", "name", "wake", "fds", "wakes")

    def __init__(self, sock):
        self.sock = sock
        self.fd = sock.fileno()
        self.name = "?"
        self.wake: int | None = NEVER   # None: awake (holds the clock); NEVER: waits on inputs only
        self.fds: list[int] = []        # watched sockets (our duplicates), while asleep
        self.wakes = 0


SIM0_NS = 1_000_000_000_000     # the simulated clock's start: 1000 s


class Master:
    """The clock and its participants; :meth:`step` is one turn of its loop (epoll, incremental
    state: a turn costs what its messages cost, not the number of participants)."""

    def __init__(self, directory: Path, rate: float = 1.0):
        if not rate >= 0.0:
            raise ValueError(f"rate {rate!r}: expected >= 0 (0: as fast as possible)")
        self.dir = Path(directory)
        self.rate = float(rate)
        self.address = f"\0land-clock-{os.getpid()}-{uuid.uuid4().hex[:12]}"
        self.lsock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.lsock.bind(self.address)
        self.lsock.listen(256)
        self.lsock.setblocking(False)
        self.ep = select.epoll()
        self.ep.register(self.lsock.fileno(), select.EPOLLIN)
        self.mm = open_shm(self.dir / SHM_FILE, create=True)
        # one fixed instant: every loop's grid (Ticker) and every floating-point sum of time fall the
        # same way in every run, so the same inputs give the same record
        self.sim0 = self.now = SIM0_NS
        self.wall0 = time.time_ns()
        self.seq = write_shm(self.mm, 0, self.now, self.sim0, self.wall0, self.rate)
        self.parts: dict[int, _Participant] = {}     # connection fd -> participant
        self.watch: dict[int, _Participant] = {}     # watched fd (a duplicate) -> its participant
        self.awake = 0                                # participants holding the clock
        self.wall_a, self.sim_a = time.monotonic_ns(), self.now
        self.t_start_wall = time.monotonic_ns()
        self.t_last_advance_wall, self.sim_last_advance = self.t_start_wall, self.now
        self.advances = 0
        self.names_seen: set[str] = set()
        self.hold_since: int | None = None
        self._hold_names = ""
        self.longest_hold = (0.0, "")
        self.warned = False
        # the clock stands at sim0 until the first participant joins: the run's start is an instant,
        # not the wall time its processes took to come up
        self.started = False

    # ------------------------------------------------------------ participants
    def _unwatch(self, p: _Participant) -> None:
        for fd in p.fds:
            self.watch.pop(fd, None)
            try:
                self.ep.unregister(fd)     # before closing: epoll keeps a registration of a dup'd fd
            except (OSError, ValueError):
                pass
            try:
                os.close(fd)
            except OSError:
                pass
        p.fds = []

    def _go(self, p: _Participant) -> None:
        if p.wake is not None:
            self.awake += 1
        p.wake = None
        self._unwatch(p)
        p.wakes += 1
        try:
            p.sock.send(MSG.pack(GO, self.now, b""))
        except OSError:
            self._drop(p)

    def _drop(self, p: _Participant) -> None:
        if self.parts.pop(p.fd, None) is None:
            return
        if p.wake is None:
            self.awake -= 1
        self._unwatch(p)
        try:
            self.ep.unregister(p.fd)
        except (OSError, ValueError):
            pass
        try:
            p.sock.close()
        except OSError:
            pass

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.lsock.accept()
            except (BlockingIOError, InterruptedError):
                return
            conn.setblocking(False)
            p = _Participant(conn)
            self.parts[p.fd] = p
            self.ep.register(p.fd, select.EPOLLIN)

    def _read(self, p: _Participant) -> None:
        while p.fd in self.parts:
            try:
                data, fds, _, _ = socket.recv_fds(p.sock, MSG.size, MAX_FDS)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._drop(p)
                return
            if not data:
                for fd in fds:
                    os.close(fd)
                self._drop(p)
                return
            op, value, name = MSG.unpack(data)
            if op == HELLO:
                p.name = name.rstrip(b"\0").decode(errors="replace") or "?"
                self.names_seen.add(p.name)
                if not self.started:
                    self.started = True
                    self.t_start_wall = self.t_last_advance_wall = time.monotonic_ns()
                self._go(p)
            elif op == SLEEP:
                if value <= self.now:
                    for fd in fds:
                        os.close(fd)
                    self._go(p)
                    continue
                if p.wake is None:
                    self.awake -= 1
                self._unwatch(p)
                p.wake, p.fds = value, list(fds)
                for fd in p.fds:
                    self.watch[fd] = p
                    try:
                        self.ep.register(fd, select.EPOLLIN)
                    except OSError:
                        pass
            elif op == RELEASE:
                for fd in fds:
                    os.close(fd)
                if p.wake is None:
                    self.awake -= 1
                self._unwatch(p)
                p.wake = NEVER

    # ------------------------------------------------------------ the clock
    def _publish(self) -> None:
        self.seq = write_shm(self.mm, self.seq, self.now, self.sim0, self.wall0, self.rate)

    def _note_hold(self) -> None:
        if self.awake == 0:
            if self.hold_since is not None:
                held = (time.monotonic_ns() - self.hold_since) * 1e-9
                if held > self.longest_hold[0]:
                    self.longest_hold = (held, self._hold_names)
            self.hold_since, self.warned = None, False
            return
        t = time.monotonic_ns()
        if self.hold_since is None:
            self.hold_since = t
            self._hold_names = ""
        if (t - self.hold_since) * 1e-9 > 0.05 or not self._hold_names:
            self._hold_names = ", ".join(sorted({p.name for p in self.parts.values() if p.wake is None}))
        if not self.warned and (t - self.hold_since) * 1e-9 > HOLD_WARN_S:
            self.warned = True
            print(f"lockstep clock: held {HOLD_WARN_S:g} s (wall) by {self._hold_names}", file=sys.stderr, flush=True)

    def _handle(self, events) -> None:
        lfd = self.lsock.fileno()
        for fd, _ in events:
            if fd == lfd:
                self._accept()
                continue
            p = self.parts.get(fd)
            if p is not None:
                self._read(p)
                continue
            p = self.watch.get(fd)
            if p is not None and p.wake is not None:
                self._go(p)

    def step(self, max_wait_s: float = 0.2) -> None:
        """One turn: wait for messages (or the pace), then move the clock if nobody holds it."""
        self._note_hold()
        timeout = max_wait_s
        if not self.started:
            self.wall_a = time.monotonic_ns()
        elif self.awake == 0:
            target = min((p.wake for p in self.parts.values() if p.wake is not None and p.wake < NEVER),
                         default=None)
            if target is not None:
                due = self.wall_a + (target - self.sim_a) / self.rate if self.rate > 0 else 0
                wall = time.monotonic_ns()
                if wall >= due:
                    pending = self.ep.poll(0)      # input or a message first: then the clock may not move
                    if pending:
                        self._handle(pending)
                        return
                    if self.rate > 0 and wall - due > BEHIND_NS:
                        self.wall_a, self.sim_a = wall, target
                    self.now = target
                    self.advances += 1
                    self.t_last_advance_wall, self.sim_last_advance = wall, target
                    self._publish()
                    for p in list(self.parts.values()):
                        if p.wake is not None and p.wake <= target:
                            self._go(p)
                    return
                timeout = min(max_wait_s, (due - wall) * 1e-9)
            else:   # nothing due: the clock follows real time at the pace asked (1 when as fast as possible)
                r = self.rate if self.rate > 0 else 1.0
                paced = self.sim_a + int((time.monotonic_ns() - self.wall_a) * r)
                if paced > self.now:
                    self.now = paced
                    self._publish()
                else:
                    self.wall_a, self.sim_a = time.monotonic_ns(), self.now
                timeout = 0.001
        try:
            events = self.ep.poll(max(timeout, 0.0))
        except InterruptedError:
            return
        self._handle(events)

    def report(self) -> dict:
        # from the first participant's join to the last instant a participant asked for: neither the
        # processes' start-up nor the clock idling at the pace after the last one left
        wall_s = (self.t_last_advance_wall - self.t_start_wall) * 1e-9
        sim_s = (self.sim_last_advance - self.sim0) * 1e-9
        return {"kind": "lockstep", "rate": self.rate, "sim_s": sim_s, "wall_s": wall_s,
                "speed": sim_s / wall_s if wall_s > 0 else None, "advances": self.advances,
                "participants": sorted(self.names_seen),
                "longest_hold_s": self.longest_hold[0], "longest_hold_by": self.longest_hold[1]}

    def close(self) -> None:
        for p in list(self.parts.values()):
            self._drop(p)
        self.ep.close()
        self.lsock.close()
        self.mm.close()


def serve(directory: Path, rate: float, parent_pid: int | None) -> int:
    m = Master(directory, rate)
    stop = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.append(1))
    if parent_pid is not None:
        end_with_parent(parent_pid, signal.SIGTERM)     # at once, and the report still written
    info = {"socket": m.address[1:], "shm": str(Path(directory) / SHM_FILE), "rate": rate, "pid": os.getpid()}
    tmp = Path(directory) / (INFO_FILE + ".tmp")
    tmp.write_text(json.dumps(info))
    os.replace(tmp, Path(directory) / INFO_FILE)
    next_check = 0.0
    try:
        while not stop:
            m.step()
            t = time.monotonic()
            if parent_pid is not None and t >= next_check:
                next_check = t + 0.2
                if os.getppid() != parent_pid:
                    break
    finally:
        rep = m.report()
        m.close()
        out = Path(directory) / REPORT_FILE
        out.with_suffix(".tmp").write_text(json.dumps(rep, indent=1))
        os.replace(out.with_suffix(".tmp"), out)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m timebase.master", description=__doc__.splitlines()[0])
    ap.add_argument("directory", type=Path)
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--parent-pid", type=int, default=None)
    a = ap.parse_args(argv)
    if not a.rate >= 0.0:
        ap.error(f"--rate {a.rate}: expected >= 0 (0: as fast as possible)")
    a.directory.mkdir(parents=True, exist_ok=True)
    return serve(a.directory, a.rate, a.parent_pid)


if __name__ == "__main__":
    sys.exit(main())
