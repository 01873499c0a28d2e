"""The rig: three drives (heave, roll, pitch) on one bus, and the safety our code owns.

* Every target is checked against the rig file's limits before anything is sent
  (:mod:`rig.limits`); motion needs homed drives.
* A heartbeat watchdog per drive (a consumer canopen does not have): a thread and the streaming
  loop both check each drive's last heartbeat against ``timing.heartbeat_timeout_s``.
* EMCY frames, a drive entering FAULT, CAN error frames, a lost heartbeat, a drive leaving
  OPERATIONAL, Ctrl-C and any exception inside ``with Rig(...)`` latch a quick stop of every
  drive. A latched rig refuses motion until a new session.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Callable


from rig.bus import CanBus
from rig.cia402 import CiA402Drive
from rig.config import RigConfig
from rig.drive import Drive, DriveError, DriveStatus
from rig.kinematics import DeckPose, UnreachableError, counts_to_joints, forward_kinematics
from rig.limits import check_pose
import timebase


def _age_s(t_ns: int | None, now_ns: int) -> float | None:
    return None if t_ns is None else (now_ns - t_ns) * 1e-9


class RigError(RuntimeError):
    """The rig could not do what was asked (not homed, no heartbeat, a timeout); one line."""


class RigStopped(RigError):
    """The rig latched a quick stop; ``str()`` says why."""


@dataclass(frozen=True)
class MoveResult:
    target: DeckPose
    measured: DeckPose
    joint_error: tuple[float, float, float]   # measured - target (m, rad, rad)
    duration_s: float


@dataclass(frozen=True)
class RigSnapshot:
    """What the live display shows; written by whoever moves the rig, read by the display."""

    t_s: float
    commanded: tuple[float, float, float] | None   # heave m, roll rad, pitch rad
    counts: tuple[int | None, ...]
    states: tuple[str, ...]
    fault: str | None
    k: int = 0
    n: int = 0
    slipped_periods: int = 0


class Rig:
    """Use as ``with Rig(cfg, bus) as rig:`` (connects; any exception quick-stops the rig)."""

    def __init__(self, cfg: RigConfig, bus: CanBus, *, clock_ns=timebase.monotonic_ns,
                 drive_factory: Callable[..., Drive] = CiA402Drive):
        self.cfg = cfg
        self.bus = bus
        self.clock_ns = clock_ns
        self.drives: list[Drive] = [drive_factory(bus.network, ax, cfg.timing, clock_ns=clock_ns) for ax in cfg.axes]
        self.fault: str | None = None
        self.fault_t_ns: int | None = None
        self.on_stop: list[Callable[[str], None]] = []   # called once with the reason when a stop latches
        self.snapshot: RigSnapshot | None = None
        self.software_rig = None   # the emulated rig behind the bus in --dry-run (sim.rig_emulator)
        self._latch_lock = threading.Lock()
        self._wd_stop = threading.Event()
        self._wd_thread: threading.Thread | None = None
        self._connected = False
        # watchdog checks come every <= 10 ms (thread and streaming loop); a longer gap means this
        # process itself stalled, and frames may still wait in the receive queue: judge again after
        # a short grace instead of calling a drive dead for our own stall
        self._last_check_ns: int | None = None
        self._grace_until_ns = 0
        self.stall_ns, self.grace_ns = 30_000_000, 20_000_000
        self.stalls = 0
        for d in self.drives:
            d.add_fault_callback(lambda name, reason: self.latch(reason))
        bus.on_error_frame = lambda msg: self.latch(f"CAN error frame on {bus.settings.interface}:{bus.settings.channel} "
                                                    f"(id 0x{msg.arbitration_id:X}, data {bytes(msg.data).hex()})")

    # ------------------------------------------------------------ session
    def connect(self) -> "Rig":
        """Configure every drive, start SYNC and the watchdog, and wait for every drive's
        heartbeat and status; raises :class:`RigError` naming a silent drive."""
        self.bus.start_gcs_heartbeat(self.cfg.timing.heartbeat_period_s)
        for d in self.drives:
            try:
                d.configure()
            except DriveError as exc:
                raise RigError(str(exc)) from None
        self.bus.start_background_sync(self.cfg.timing.control_period_s)
        wait_s = 2.0 * self.cfg.timing.heartbeat_period_s + 0.2
        deadline = timebase.monotonic() + wait_s
        while True:
            now = self.clock_ns()
            silent = [d for d in self.drives if d.heartbeat_age_s(now) is None or d.nmt_state() != 5
                      or d.latest_position()[1] is None]
            if not silent:
                break
            if timebase.monotonic() > deadline:
                d = silent[0]
                raise RigError(f"{d.name} (node {d.node_id}): no operational heartbeat and status within {wait_s:.2f} s "
                               f"(NMT state {d.nmt_state()})")
            timebase.sleep_poll(0.01)
        self._connected = True
        self._wd_stop.clear()
        self._wd_thread = threading.Thread(target=self._watchdog, name="rig-watchdog", daemon=True)
        timebase.start(self._wd_thread)
        return self

    def close(self) -> None:
        """Stop the watchdog and SYNC and release the bus (drives hold what they do)."""
        self._wd_stop.set()
        if self._wd_thread is not None:
            timebase.join(self._wd_thread, 1.0)
        self.bus.stop_background_sync()
        for d in self.drives:
            d.close()
        self.bus.close()

    def __enter__(self) -> "Rig":
        try:
            return self.connect()
        except BaseException:
            self.close()
            raise

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            what = "Ctrl-C" if exc_type is KeyboardInterrupt else f"{exc_type.__name__}: {exc}"
            self.stop(f"stopped on {what}")
        self.close()

    # ------------------------------------------------------------ safety
    def latch(self, reason: str) -> None:
        """Quick-stop every drive and refuse motion from now on (first reason wins)."""
        with self._latch_lock:
            first = self.fault is None
            if first:
                self.fault = reason
                self.fault_t_ns = self.clock_ns()
        for d in self.drives:
            d.quick_stop()
        if first:
            for cb in list(self.on_stop):
                try:
                    cb(reason)
                except Exception:  # noqa: BLE001 - a logging hook must not block a stop
                    pass

    def stop(self, reason: str = "operator stop") -> None:
        self.latch(reason)

    def check_watchdog(self, now_ns: int | None = None) -> None:
        """Latch a stop if a drive's heartbeat is older than the timeout or it left OPERATIONAL."""
        now = self.clock_ns() if now_ns is None else now_ns
        last, self._last_check_ns = self._last_check_ns, now
        if last is not None and now - last > self.stall_ns:
            self._grace_until_ns = now + self.grace_ns
            self.stalls += 1
        if now < self._grace_until_ns:
            return
        limit = self.cfg.timing.heartbeat_timeout_s + self.receive_grace_s(now)
        for d in self.drives:
            age = d.heartbeat_age_s(now)
            if age is None or age > limit:
                shown = "none heard" if age is None else f"last one {age:.3f} s ago"
                self.latch(f"{d.name} (node {d.node_id}): heartbeat lost ({shown}, limit {limit:g} s)")
                return
            nmt = d.nmt_state()
            if nmt != 5:
                self.latch(f"{d.name} (node {d.node_id}): left OPERATIONAL (NMT state {nmt})")
                return

    def receive_grace_s(self, now_ns: int | None = None) -> float:
        """Extra time (s) before silence counts as a fault: one heartbeat period while our receive
        thread is behind, else 0.

        SYNC runs while connected, so every drive reports every control period. Our receive
        thread is behind when nothing at all has arrived from any drive for three control periods,
        or when the frame it handled last had reached the bus over three periods before (the
        backlog after a stall, drained in order: a loaded machine did this to the dry run's rig
        process, every frame sent on time and heard 0.19-0.26 s late). Or the whole bus is down,
        which is then noticed one period later. A drive that falls silent alone is judged
        without grace."""
        now = self.clock_ns() if now_ns is None else now_ns
        behind_s = 3.0 * self.cfg.timing.control_period_s
        if self.bus.receive_lag_s() > behind_s:
            return self.cfg.timing.heartbeat_period_s
        heard = [a for d in self.drives for a in (d.heartbeat_age_s(now), _age_s(d.latest_position()[1], now))
                 if a is not None]
        if heard and min(heard) > behind_s:
            return self.cfg.timing.heartbeat_period_s
        return 0.0

    def _watchdog(self) -> None:
        period = min(0.01, self.cfg.timing.heartbeat_period_s / 10.0)
        self._last_check_ns = None
        ticker = timebase.Ticker(period)
        with timebase.participant("rig-watchdog"):
            while not self._wd_stop.is_set():
                ticker.wait()
                if self.fault is None and not self._wd_stop.is_set():
                    self.check_watchdog()

    def require_running(self) -> None:
        if self.fault is not None:
            raise RigStopped(f"rig stopped: {self.fault}")

    def require_homed(self) -> None:
        for d in self.drives:
            if not d.homed:
                raise RigError(f"{d.name} (node {d.node_id}) is not homed: run `rig home` first (or pass --home)")

    # ------------------------------------------------------------ state
    def status(self) -> list[DriveStatus]:
        return [d.status() for d in self.drives]

    def measured_counts(self) -> tuple[int | None, ...]:
        return tuple(d.latest_position()[0] for d in self.drives)

    def measured_pose(self) -> DeckPose | None:
        c = self.measured_counts()
        if any(x is None for x in c):
            return None
        try:
            return forward_kinematics(self.cfg, counts_to_joints(self.cfg, c))
        except UnreachableError:
            return None

    def _snap(self, commanded=None, **kw) -> None:
        self.snapshot = RigSnapshot(self.clock_ns() * 1e-9, commanded, self.measured_counts(),
                                    tuple(d.status().state for d in self.drives), self.fault, **kw)

    # ------------------------------------------------------------ motion
    def home(self, timeout_s: float | None = None) -> None:
        """Home every drive (heave first, then the servos) with its configured method."""
        timeout = self.cfg.timing.move_timeout_s if timeout_s is None else timeout_s
        for d in self.drives:
            self.require_running()
            try:
                d.home(timeout)
            except DriveError as exc:
                self.stop(f"homing failed: {exc}")
                raise RigError(f"homing failed: {exc}") from None
            self._snap()
        self.require_running()

    def move_to(self, pose: DeckPose, timeout_s: float | None = None,
                on_progress: Callable[[], None] | None = None) -> MoveResult:
        """Point-to-point move (profile position mode of each drive) to an allowed pose.

        The pose is checked first (:class:`rig.limits.RigLimitError`, nothing sent); the rig
        must be homed and running. Returns when every drive reports the target reached.
        """
        q = check_pose(self.cfg, pose)
        self.require_running()
        self.require_homed()
        targets = [int(ax.to_counts(q[i])) for i, ax in enumerate(self.cfg.axes)]
        timeout = self.cfg.timing.move_timeout_s if timeout_s is None else timeout_s
        t0 = timebase.monotonic()
        try:
            for d, c in zip(self.drives, targets):
                d.start_move(c)
            while not all(d.move_done(c) for d, c in zip(self.drives, targets)):
                self.require_running()
                if timebase.monotonic() - t0 > timeout:
                    self.stop(f"move not finished within {timeout:g} s")
                    self.require_running()
                self._snap(commanded=(pose.heave_m, pose.roll_rad, pose.pitch_rad))
                if on_progress is not None:
                    on_progress()
                timebase.sleep_poll(self.cfg.timing.control_period_s)
        except DriveError as exc:
            self.stop(str(exc))
            raise RigStopped(f"rig stopped: {self.fault}") from None
        self.require_running()
        counts = self.measured_counts()
        joints = counts_to_joints(self.cfg, counts)
        measured = forward_kinematics(self.cfg, joints)
        self._snap(commanded=(pose.heave_m, pose.roll_rad, pose.pitch_rad))
        return MoveResult(pose, measured, tuple(float(x) for x in joints - q), timebase.monotonic() - t0)
