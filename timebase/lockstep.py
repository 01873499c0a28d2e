"""The participant side of the lockstep clock (the master is :mod:`timebase.master`).

Every thread that joins (:meth:`LockstepClock.enroll`) gets its own connection to the master. A
participant holds the clock while it runs; ``sleep`` tells the master when it next has to run and
blocks until the master says GO, which it says only at that instant. ``wait_readable`` also hands
the master the sockets it waits on, so input sent at one instant is handled at that same instant:
causality holds without a polling step, and no datagram is skipped because the host was slow.
Threads that did not join are bystanders: they read the clock and wait on it, but never hold it.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import socket
import sys
import threading
import time as _time
from pathlib import Path

import timebase
from timebase.protocol import GO, HELLO, MSG, NEVER, RELEASE, SLEEP, SHM, Work, open_shm, read_info, read_now_ns

BYSTANDER_POLL_S = 0.002    # how often, at most, a bystander looks at the clock while it waits (wall)
JOIN_STEP_NS, JOIN_PHASE_NS = 10_000_000, 5_000_000   # join_for's look at the thread, in a participant
EVENT_STEP_S = 0.05         # a participant waiting on a threading.Event looks at it this often (simulated)


class LockstepError(RuntimeError):
    pass


def _ns(seconds: float) -> int:
    """A positive wait of any size is at least 1 ns: a wait rounded to 0 returns at once without the
    clock moving, and a caller looping until a float deadline would hold the clock for ever."""
    return 0 if not seconds > 0 else max(1, math.ceil(seconds * 1e9))


class _Conn:
    """One participant thread's connection; closed with the thread (thread-local storage)."""

    def __init__(self, address: str, name: str):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.sock.connect("\0" + address)
        self.name = name
        self.pending = False     # a GO is owed (a wait interrupted by a signal)
        self.released = False

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass

    def __del__(self):
        self.close()


class LockstepClock:
    """The dry run's simulated clock, read from the master's shared memory (ns, monotonic)."""

    kind = "lockstep"
    lockstep = True

    def __init__(self, directory: str | Path, timeout_s: float = 20.0):
        self.directory = Path(directory)
        end = _time.monotonic() + timeout_s
        while True:
            try:
                info = read_info(self.directory)
                break
            except (FileNotFoundError, ValueError):
                if _time.monotonic() > end:
                    raise LockstepError(f"no lockstep clock in {self.directory} (no clock.json)") from None
                _time.sleep(0.01)
        self.address = info["socket"]
        self.rate = float(info["rate"])
        self._mm = open_shm(info["shm"])
        _, _, self.sim0_ns, self.wall0_ns, _ = SHM.unpack_from(self._mm, 0)
        self._local = threading.local()
        self._joined = threading.Condition()
        self._joined_idents: set[int] = set()    # threads of this process that ever joined
        self._lost_at: tuple[int, int] | None = None     # (sim ns, host ns) when the master was lost

    # ------------------------------------------------------------ reading
    def monotonic_ns(self) -> int:
        if self._lost_at is not None:
            return self._lost_at[0] + (_time.monotonic_ns() - self._lost_at[1])
        return read_now_ns(self._mm)

    def monotonic(self) -> float:
        return self.monotonic_ns() * 1e-9

    def time_ns(self) -> int:
        return self.wall0_ns + (self.monotonic_ns() - self.sim0_ns)

    def time(self) -> float:
        return self.time_ns() * 1e-9

    def describe(self) -> dict:
        return {"kind": "lockstep", "rate": self.rate, "directory": str(self.directory)}

    # ------------------------------------------------------------ joining
    def _conn(self) -> _Conn | None:
        c = getattr(self._local, "conn", None)
        return None if c is None or self._lost_at is not None else c

    def enroll(self, name: str) -> bool:
        if getattr(self._local, "conn", None) is not None or self._lost_at is not None:
            return False
        try:
            c = _Conn(self.address, name)
        except OSError as exc:
            self._lose(f"cannot reach the master ({exc})")
            return False
        self._local.conn = c
        c.sock.send(MSG.pack(HELLO, 0, name.encode()[:48]))
        self._await_go(c)
        with self._joined:
            self._joined_idents.add(threading.get_ident())
            self._joined.notify_all()
        return True

    def leave(self) -> None:
        c = getattr(self._local, "conn", None)
        if c is not None:
            self._local.conn = None
            c.close()

    @contextlib.contextmanager
    def participant(self, name: str):
        joined = self.enroll(name)
        try:
            yield
        finally:
            if joined:
                self.leave()

    def start_thread(self, thread: threading.Thread, timeout_s: float) -> None:
        """Start ``thread``; a participant caller keeps the clock until it has joined (or ended)."""
        thread.start()
        if self._conn() is None:
            return
        with self._joined:
            self._joined.wait_for(lambda: thread.ident in self._joined_idents or not thread.is_alive(), timeout_s)

    def hold_until(self, predicate, timeout_s: float) -> bool:
        """Wait (wall time, the clock kept still when this thread holds it) until ``predicate()``."""
        end = _time.monotonic() + timeout_s
        while not predicate():
            if _time.monotonic() >= end:
                return bool(predicate())
            _time.sleep(0.001)
        return True

    def _lose(self, why: str) -> None:
        if self._lost_at is None:
            now = read_now_ns(self._mm)
            self._lost_at = (now, _time.monotonic_ns())
            print(f"lockstep clock: {why}; this process goes on in real time", file=sys.stderr, flush=True)

    def _await_go(self, c: _Conn) -> None:
        c.pending = True
        while True:
            try:
                data = c.sock.recv(MSG.size)
            except InterruptedError:
                continue
            except OSError as exc:
                self._lose(f"the master is gone ({exc})")
                return
            break
        c.pending = False
        if not data:
            self._lose("the master is gone")
            return
        if MSG.unpack(data)[0] != GO:
            raise LockstepError("the lockstep master sent something other than GO")

    def _sleep_until(self, c: _Conn, wake_ns: int, fds=(), then=None) -> None:
        """Ask to sleep until ``wake_ns`` (waking earlier on input on ``fds``); ``then()`` runs once
        the master holds the request and before the GO is awaited."""
        if c.pending:               # a GO owed from a wait a signal interrupted
            self._await_go(c)
        msg = MSG.pack(SLEEP, int(wake_ns), b"")
        try:
            if fds:
                socket.send_fds(c.sock, [msg], list(fds))
            else:
                c.sock.send(msg)
        except OSError as exc:
            self._lose(f"the master is gone ({exc})")
            return
        c.released = False
        if then is not None:
            then()
        self._await_go(c)

    # ------------------------------------------------------------ waiting
    def sleep_until_ns(self, t_ns: int) -> None:
        c = self._conn()
        if c is not None:
            self._sleep_until(c, t_ns)
            return
        while True:
            left_s = (t_ns - self.monotonic_ns()) * 1e-9
            if left_s <= 0:
                return
            _time.sleep(min(BYSTANDER_POLL_S, left_s) if self._lost_at is None else left_s)

    def sleep(self, seconds: float) -> None:
        self.sleep_until_ns(self.monotonic_ns() + _ns(seconds))

    def wait_event(self, event: threading.Event, timeout_s: float | None) -> bool:
        end = None if timeout_s is None else self.monotonic_ns() + _ns(timeout_s)
        c = self._conn()
        while not event.is_set():
            now = self.monotonic_ns()
            if end is not None and now >= end:
                return False
            if c is not None and self._lost_at is None:
                nxt = timebase.poll_instant(now, int(EVENT_STEP_S * 1e9))
                self._sleep_until(c, nxt if end is None else min(end, nxt))
            else:
                event.wait(BYSTANDER_POLL_S)
        return True

    def join_for(self, thread: threading.Thread, timeout_s: float) -> None:
        """Wait until ``thread`` ends or ``timeout_s`` of this clock passed."""
        end = self.monotonic_ns() + _ns(timeout_s)
        while thread.is_alive() and self.monotonic_ns() < end:
            c = self._conn()
            if c is not None:
                # a participant looks every 10 ms of the clock, 5 ms off the loops' 10 ms grid, so
                # what it does when it wakes (a dashboard, a test's fault) never races a loop's tick
                now = self.monotonic_ns()
                self._sleep_until(c, min(end, (now - JOIN_PHASE_NS) // JOIN_STEP_NS * JOIN_STEP_NS
                                         + JOIN_STEP_NS + JOIN_PHASE_NS))
            else:
                thread.join(BYSTANDER_POLL_S)

    def wait_readable(self, socks, timeout_s: float | None) -> list:
        socks = list(socks)
        try:
            ready = select.select(socks, [], [], 0)[0]
        except (OSError, ValueError):
            return []
        if ready or (timeout_s is not None and timeout_s <= 0):
            return ready
        end = NEVER if timeout_s is None else self.monotonic_ns() + _ns(timeout_s)
        c = self._conn()
        if c is not None:
            fds = [s if isinstance(s, int) else s.fileno() for s in socks]
            self._sleep_until(c, end, fds)
            try:
                return select.select(socks, [], [], 0)[0]
            except (OSError, ValueError):
                return []
        while True:
            try:
                ready = select.select(socks, [], [], BYSTANDER_POLL_S)[0]
            except (OSError, ValueError):
                return []
            if ready or self.monotonic_ns() >= end:
                return ready

    def _release(self, c: _Conn) -> None:
        if c.pending:
            self._await_go(c)
        try:
            c.sock.send(MSG.pack(RELEASE, 0, b""))
            c.released = True
        except OSError as exc:
            self._lose(f"the master is gone ({exc})")

    @contextlib.contextmanager
    def released(self):
        c = self._conn()
        if c is None:
            yield
            return
        self._release(c)
        try:
            yield
        finally:
            c = self._conn()
            if c is not None:
                self._sleep_until(c, 0)     # 0 is always due: the master answers at once, holding again

    @contextlib.contextmanager
    def computing(self, name: str = "compute", hold_s: float | None = None):
        """The body runs released; a helper participant holds the clock at the instant the body
        started plus the CPU time its thread has used so far, so the clock never runs ahead of the
        work. At the end this thread sleeps until start + CPU time: the result is as late as the
        work took on a core of its own.

        With ``hold_s`` the clock stays at the start until the work has used ``hold_s`` of CPU
        (then it follows the CPU time, so a stuck computation still lets time pass), and a
        ``work.charge_s`` set by the body is the simulated time the work takes: a stated model of
        its latency, the same in every run however busy the host."""
        work = Work()
        c = self._conn()
        if c is None:
            yield work
            return
        t0 = self.monotonic_ns()
        cpu_clock = _time.pthread_getcpuclockid(threading.get_ident())
        c0 = _time.clock_gettime_ns(cpu_clock)
        hold_ns = None if hold_s is None else int(hold_s * 1e9)
        done, joined = threading.Event(), threading.Event()

        def hold():
            with self.participant(f"{c.name}:{name}"):
                joined.set()
                while not done.is_set():
                    used = _time.clock_gettime_ns(cpu_clock) - c0
                    if hold_ns is not None and used < hold_ns:
                        done.wait(0.005)          # the clock stays at the start meanwhile
                        continue
                    # never waking later than the work's end: its CPU time only grows, and the
                    # worker sleeps until start + all of it
                    target = t0 + used
                    if target > self.monotonic_ns():
                        self.sleep_until_ns(target)
                    else:
                        _time.sleep(0.0002)   # the work is behind the clock: hold it here

        # the helper must get the GIL soon after each GO while the work holds it (Python parts of a
        # solve, a numpy fit): with the default 5 ms switch interval each of its turns cost 5 ms
        if sys.getswitchinterval() > 0.0005:
            sys.setswitchinterval(0.0005)
        holder = threading.Thread(target=hold, name=f"{c.name}-cpu", daemon=True)
        holder.start()
        joined.wait(5.0)
        self._release(c)
        try:
            yield work
        finally:
            wake = t0 + (_time.clock_gettime_ns(cpu_clock) - c0)
            if work.charge_s is not None and hold_ns is not None:
                charged = t0 + _ns(work.charge_s)
                if charged >= self.monotonic_ns():     # not when a stuck computation let the clock pass it
                    wake = charged
            # asleep until the wake instant before the holder lets go (its leaving and this request
            # reach the master in one batch), so the clock cannot pass that instant meanwhile
            self._sleep_until(c, wake, then=done.set)
            holder.join(1.0)

    def __repr__(self) -> str:
        return f"LockstepClock({str(self.directory)!r}, rate={self.rate:g})"


class MasterProcess:
    """``python -m timebase.master`` for one run: ``with MasterProcess(dir, rate) as m: m.clock``.

    ``env()`` is the environment entry that makes a child process join this clock."""

    def __init__(self, directory: str | Path, rate: float = 1.0, python: str = sys.executable):
        import subprocess
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        for f in ("clock.json", "clock-report.json"):
            (self.directory / f).unlink(missing_ok=True)
        self.rate = float(rate)
        self.log = open(self.directory / "clock.log", "w")
        root = Path(__file__).resolve().parent.parent
        env = {k: v for k, v in os.environ.items() if k != "LAND_CLOCK"}
        env["PYTHONPATH"] = os.pathsep.join([str(root), *filter(None, [env.get("PYTHONPATH")])])
        self.proc = subprocess.Popen([python, "-m", "timebase.master", str(self.directory), "--rate", repr(self.rate),
                                      "--parent-pid", str(os.getpid())], stdin=subprocess.DEVNULL, stdout=self.log,
                                     stderr=subprocess.STDOUT, start_new_session=True, env=env)
        try:
            end = _time.monotonic() + 20.0
            while not (self.directory / "clock.json").exists():
                if self.proc.poll() is not None:
                    raise LockstepError(f"the lockstep master exited with code {self.proc.returncode} "
                                        f"(log: {self.directory / 'clock.log'})")
                if _time.monotonic() > end:
                    raise LockstepError("the lockstep master was not ready within 20 s")
                _time.sleep(0.005)
            self.clock = LockstepClock(self.directory)
        except BaseException:
            self.stop()
            raise

    def env(self) -> dict[str, str]:
        return {"LAND_CLOCK": f"lockstep:{self.directory}"}

    final_report: dict | None = None

    def report(self) -> dict:
        import json
        if self.final_report is not None:
            return self.final_report
        try:
            return json.loads((self.directory / "clock-report.json").read_text())
        except (FileNotFoundError, ValueError):
            return {}

    def stop(self, timeout_s: float = 5.0) -> dict:
        """End the master (SIGTERM, then SIGKILL); returns its report."""
        import subprocess
        if self.log.closed:
            return self.report()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        self.log.close()
        return self.report()

    def __enter__(self) -> "MasterProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


@contextlib.contextmanager
def session(directory: str | Path | None = None, rate: float = 1.0, python: str = sys.executable):
    """A lockstep clock for one run: its master started, its clock installed in this process and
    named in the environment (so processes spawned meanwhile join it), all undone on the way out.
    Yields the :class:`MasterProcess`; its ``report()`` holds the figures once the block ended."""
    import tempfile

    import timebase
    tmp = None
    if directory is None:
        tmp = tempfile.TemporaryDirectory(prefix="land-clock-")
        directory = tmp.name
    master = MasterProcess(directory, rate, python=python)
    old_env = os.environ.get(timebase.ENV)
    old_clock = timebase.install(master.clock)
    os.environ.update(master.env())
    try:
        yield master
    finally:
        timebase.install(old_clock)
        if old_env is None:
            os.environ.pop(timebase.ENV, None)
        else:
            os.environ[timebase.ENV] = old_env
        master.stop()
        if tmp is not None:
            master.final_report = master.report()
            tmp.cleanup()
