"""The rig in its own process during a flight (:class:`RigRunner`), and that process's main.

This module imports only the rig's side and the clock: a spawned process imports the module of its
target, and the flight's modules (the controller, python-control, scipy) cost seconds of CPU there.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading

import timebase
from timebase.channel import Channel, ChannelError
from timebase.lifetime import end_with_parent, on_signals

STREAM_FILE = "rig-stream.npz"   # the rig process's stream record, in the run folder until logged


def _rig_main(cfg, bus, scenario, duration_s: float, can_log: str | None, events, stop, moving, moving_since,
              disturbed, joined, level, stream_file: str | None = None, parent_pid: int | None = None) -> None:
    """The rig process: home, go to the profile's start, stream the scenario's motion until the
    profile ends or ``stop`` is set; stop reasons and errors go to ``events`` as (kind, text).
    ``disturbed`` (two shared int64, monotonic ns): the latest interval the deck was off its
    schedule (a stall and its catch-up), until = 0 while it lasts. ``joined`` is set once this
    process's main thread is on the clock (timebase.enroll; in lockstep the homing then starts at
    the instant the flight asked for it). Once ``level`` is set the deck blends into its neutral,
    level pose (rig.stream's level_when) and holds it, drives enabled, until ``stop``."""
    from flightlog.canlog import CanLog
    from flightlog.liblog import route_library_logs

    # canopen's own lines (an SDO abort, a retry) go to the flight's record as rig events, in words,
    # not to the operator's terminal as the library prints them
    route_library_logs(lambda level, line: events.put(("log", line)))
    # the flight's process gone (killed, crashed; the kernel tells at once, timebase.lifetime): the
    # drives are told to stop as at the flight's end, and the process ends within RIG_ORPHAN_EXIT_S
    # whether or not the bus answers (in a dry run the emulated drives die with the flight)
    end_when_orphaned(stop)
    # the pid the parent passed: one already gone before this line is seen at once (os.getppid() here would be init's)
    end_with_parent(os.getppid() if parent_pid is None else parent_pid, signal.SIGTERM)
    timebase.enroll("rig-main")
    joined.set()

    from rig.app import open_rig, plan_scenario
    from rig.kinematics import DeckPose
    from rig.stream import save_result, stream_profile
    # the stream's thread spins the last 1 ms of each period for an exact SYNC: with Python's 5 ms
    # GIL interval the CAN receive thread waits behind it; hand the GIL over every 0.5 ms
    sys.setswitchinterval(0.0005)
    stopping = threading.Event()
    writer = None
    try:
        if can_log is not None:
            writer = CanLog(can_log)     # one writer thread: taps of several threads never tear a line
        prof = plan_scenario(cfg, scenario, duration_s, fade_s=1.0)
        taps = (writer.on_message_received,) if writer is not None else ()
        with open_rig(cfg, bus, False, taps=taps) as rig:
            rig.on_stop.append(lambda reason: None if stopping.is_set() else events.put(("fault", reason)))
            rig.home()
            rig.move_to(DeckPose.from_array(prof.poses[0]))
            moving_since.value = timebase.monotonic_ns()
            moving.set()
            events.put(("drives", rig.status()))
            box = {}
            def stream():
                with timebase.participant("rig-stream"):
                    try:
                        box["r"] = stream_profile(rig, prof, on_disturbed=lambda a, b: publish_disturbed(disturbed, a, b),
                                                  level_when=level.is_set)
                    except BaseException as exc:   # what was played up to the stop is still the record
                        box["r"] = getattr(exc, "stream_result", None)
                        raise
            th = threading.Thread(target=stream, name="rig-stream", daemon=True)
            timebase.start(th)
            while th.is_alive():
                if timebase.wait_event(stop, 0.05):
                    stopping.set()
                    rig.stop("flight finished")
                    break
            timebase.join(th, 3.0)
            r = box.get("r")
            if r is not None and stream_file is not None:
                # the deck as commanded and measured, for the flight's record (logged after the
                # flight, never in the setpoint loop's tick); a file, as a pipe could fill
                save_result(stream_file, r)
                events.put(("stream", stream_file))
            if r is not None and not r.completed and not stopping.is_set():
                events.put(("fault", r.stop_reason or "stream ended"))
            elif r is not None and level.is_set() and not stopping.is_set():
                pose = rig.measured_pose()
                shown = "" if pose is None else (f": heave {pose.heave_m:.3f} m, roll {math.degrees(pose.roll_rad):.2f} deg, "
                                                 f"pitch {math.degrees(pose.pitch_rad):.2f} deg")
                events.put(("leveled", f"deck level and holding{shown}"))
                while not timebase.wait_event(stop, 0.05):   # hold the level pose, drives enabled
                    if rig.fault is not None:
                        events.put(("fault", rig.fault))
                        break
                stopping.set()
                rig.stop("flight finished")
            events.put(("drives", rig.status()))
    except Exception as exc:   # noqa: BLE001 - any rig failure is a rig fault for the flight
        if not stopping.is_set():
            events.put(("error", str(exc).splitlines()[0] if str(exc) else type(exc).__name__))
    finally:
        if writer is not None:
            writer.stop()
            events.put(("can_log", f"{writer.frames} {writer.dropped}"))
        events.put(("done", ""))


RIG_ORPHAN_EXIT_S = 0.5


def end_when_orphaned(stop) -> None:
    """On SIGTERM (the parent's death, timebase.lifetime): ``stop`` is set, and the process ends
    RIG_ORPHAN_EXIT_S later whatever it is doing. Both from a thread of their own: the main thread
    polls ``stop`` (a multiprocessing Event, whose is_set takes its lock), and a handler setting it
    there deadlocked one rig process, which then outlived its killed ground station."""
    def orphaned():
        t = threading.Timer(RIG_ORPHAN_EXIT_S, os._exit, (0,))
        t.daemon = True
        t.start()
        stop.set()
    on_signals((signal.SIGTERM,), orphaned, name="rig-orphan")


def publish_disturbed(shared, since_ns: int, until_ns: int | None) -> None:
    """Write an off-schedule interval of the rig (rig.stream's on_disturbed) to the shared int64
    pair that :attr:`RigRunner.disturbed_ns` reads (0: none / still ongoing)."""
    with shared.get_lock():
        shared[0], shared[1] = int(since_ns), 0 if until_ns is None else int(until_ns)


class RigRunner:
    """The rig in its own process: home, go to the profile's start, stream the scenario's motion.

    Its own process, because in a thread of the flight's process its 100 Hz SYNC stream and the
    drives' heartbeat watchdog shared the GIL with the setpoint loop: under load both jittered, and
    the rig's watchdog tripped on late reports (a false rig fault). CAN frames are written to the
    run's ``can.log`` by that process. ``fault`` is the first stop reason that was not ours (EMCY,
    drive heartbeat lost, watchdog), read without blocking.
    """

    def __init__(self, cfg, bus, scenario, duration_s: float, recorder=None):
        import multiprocessing as mp
        ctx = mp.get_context("spawn")
        self.rec = recorder
        self.cfg = cfg
        self.stream_figures: dict | None = None     # the rig stream's loop and tracking (after stop())
        self._fault: str | None = None
        self.error: str | None = None
        self._events = Channel(ctx)
        self._stop = ctx.Event()
        self.moving = ctx.Event()
        self._joined = ctx.Event()
        self._level = ctx.Event()
        self.leveled: str | None = None
        self.can_frames: int | None = None     # frames the rig process wrote to can.log (known once it ended)
        self.can_dropped = 0
        self._records: list[tuple[str, object]] = []   # ("stream" | "drives", payload), logged by stop()
        self._moving_since = ctx.Value("q", 0)
        self._disturbed = ctx.Array("q", 2)     # (since, until) ns of the latest off-schedule interval
        self.done = threading.Event()
        can_log = str(recorder.run_dir / "can.log") if recorder is not None else None
        stream_file = str(recorder.run_dir / STREAM_FILE) if recorder is not None else None
        self._proc = ctx.Process(target=_rig_main, name="rig", daemon=True,
                                 args=(cfg, bus, scenario, duration_s, can_log, self._events, self._stop,
                                       self.moving, self._moving_since, self._disturbed, self._joined, self._level,
                                       stream_file, os.getpid()))

    def start(self) -> "RigRunner":
        self._proc.start()
        timebase.hold_until(lambda: self._joined.is_set() or not self._proc.is_alive(), 60.0)
        return self

    @property
    def disturbed_ns(self) -> tuple[int, int | None] | None:
        """The latest interval the deck was off its schedule (since, until; None: ongoing), or None."""
        with self._disturbed.get_lock():
            since, until = self._disturbed[0], self._disturbed[1]
        return (int(since), int(until) if until else None) if since else None

    @property
    def moving_since_ns(self) -> int | None:
        v = self._moving_since.value
        return int(v) if v else None

    def _drain(self) -> None:
        import queue
        while True:
            try:
                kind, text = self._events.get_nowait()
            except ChannelError as exc:     # what the rig process says can no longer be trusted
                self._fault = self._fault or f"rig process channel: {exc}"
                break
            except (queue.Empty, OSError, ValueError):
                break
            if kind == "done":
                self.done.set()
            elif kind in ("stream", "drives"):
                self._records.append((kind, text))
            elif kind == "can_log":
                self.can_frames, self.can_dropped = (int(x) for x in text.split())
            elif kind == "leveled":
                self.leveled = text
                if self.rec is not None:
                    self.rec.event("rig", text, kind_detail="leveled")
            elif kind == "log":
                if self.rec is not None:
                    self.rec.event("rig", f"rig process: {text}", kind_detail="library")
            elif kind == "error":
                self.error = text
                self._fault = self._fault or text
            elif self._fault is None:
                self._fault = text
                if self.rec is not None:
                    self.rec.event("rig", f"rig stopped: {text}", kind_detail="fault")
        if not self._proc.is_alive() and self._proc.exitcode not in (None, 0) and self._fault is None \
                and not self._stop.is_set():
            self._fault = f"the rig process died (exit code {self._proc.exitcode})"
            self.done.set()

    @property
    def fault(self) -> str | None:
        self._drain()
        return self._fault

    def level(self, why: str) -> None:
        """Blend the deck into its neutral, level pose within about a second and hold it there
        (a flight failsafe); refused by nothing, a no-op once the rig has stopped."""
        if not self._level.is_set():
            self._level.set()
            if self.rec is not None:
                self.rec.event("rig", f"leveling the deck ({why})", kind_detail="level")

    def stop(self, timeout_s: float = 5.0):
        self._stop.set()
        timebase.join(self._proc, timeout_s)
        if self._proc.is_alive():
            self._proc.terminate()
            timebase.join(self._proc, timeout_s)
        self._drain()
        self._events.close()
        self._log_records()

    def _log_records(self) -> None:
        """The rig topics (``/rig/commanded``, ``/rig/measured``, ``/rig/drive``) from what the rig
        process sent, with the rig's loop and tracking figures as :attr:`stream_figures`."""
        if self.rec is None:
            return
        from pathlib import Path

        from rig.app import log_drives, log_stream
        from rig.stream import load_result
        for kind, payload in self._records:
            if kind == "drives":
                log_drives(self.rec, payload)
                continue
            try:
                result = load_result(payload)
            except (OSError, ValueError, KeyError, TypeError) as exc:
                self.rec.event("rig", f"the rig's stream record {payload} is unreadable ({exc}): kept as it is",
                               kind_detail="record")
                continue
            loop, tracking = log_stream(self.rec, self.cfg, result)
            self.stream_figures = {"loop": loop, "tracking": tracking}
            Path(payload).unlink(missing_ok=True)    # its content is in run.mcap now
        self._records.clear()
