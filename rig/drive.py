"""The per-axis drive interface the rig talks to; CiA 402 (rig/cia402.py) is the first backend.

A backend turns these calls into its bus protocol. Positions are drive counts (the rig converts
joints to counts with the axis' ``counts_per_unit``); times come from the monotonic clock the
drive was given (ns). Another backend (e.g. ODrive CANSimple) implements the same class and
:func:`rig.rig.Rig` does not change.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable


class DriveError(RuntimeError):
    """A drive did not do what it was asked (timeout, fault, refused transition); one-line ``str()``."""


@dataclass(frozen=True)
class DriveStatus:
    """One drive as last heard on the bus."""

    name: str
    node_id: int
    state: str                      # the drive's state machine state, e.g. "OPERATION ENABLED"
    nmt_state: str                  # from its heartbeat, e.g. "OPERATIONAL"; "-" if none heard
    position_counts: int | None     # None until a position was received
    homed: bool
    fault: str                      # "" or the latched fault (EMCY code and text)
    heartbeat_age_s: float | None   # since the last heartbeat; None if none heard
    t_mono_ns: int | None           # when the position was received


FaultCallback = Callable[[str, str], None]   # (drive name, one-line reason)


class Drive(ABC):
    """One axis drive. Calls block for at most their ``timeout_s``; callbacks run on bus threads."""

    name: str
    node_id: int

    @abstractmethod
    def configure(self) -> None:
        """Write limits, heartbeat and process-data mapping, then start the drive's bus node."""

    @abstractmethod
    def enable(self, timeout_s: float) -> None:
        """Bring the drive to an enabled state (resetting a fault first), holding its position."""

    @abstractmethod
    def home(self, timeout_s: float) -> None:
        """Run the configured homing method; afterwards :attr:`homed` is True."""

    @abstractmethod
    def start_move(self, target_counts: int) -> None:
        """Start a point-to-point move with the drive's own profile (velocity/acceleration limits)."""

    @abstractmethod
    def move_done(self, target_counts: int) -> bool:
        """True when the drive reports the target reached within its window."""

    @abstractmethod
    def begin_stream(self) -> None:
        """Switch to streamed targets (one per control period, applied on the bus' sync)."""

    @abstractmethod
    def stream_target(self, target_counts: int) -> None:
        """Send this period's target; it takes effect on the next :meth:`rig.bus.CanBus.sync`."""

    @abstractmethod
    def quick_stop(self) -> None:
        """Stop now with the drive's quick-stop deceleration (safe from any thread, never raises)."""

    @abstractmethod
    def disable(self) -> None:
        """Remove power from the motor (the drive stays on the bus)."""

    @abstractmethod
    def status(self) -> DriveStatus:
        """The drive as last heard (no bus traffic)."""

    @abstractmethod
    def latest_position(self) -> tuple[int | None, int | None, int]:
        """(counts, t_mono_ns, update counter) of the last received position."""

    @abstractmethod
    def set_position_sink(self, sink: Callable[[int, int, int], None] | None) -> None:
        """Call ``sink(counts, t_mono_ns, update counter)`` on every position report (bus thread;
        keep it to a few array writes), or stop with None."""

    @abstractmethod
    def heartbeat_age_s(self, now_ns: int) -> float | None:
        """Seconds since the last heartbeat (None: none heard yet)."""

    @abstractmethod
    def nmt_state(self) -> int | None:
        """The bus-level state from the last heartbeat (CANopen NMT: 5 = operational), None if none."""

    @property
    @abstractmethod
    def homed(self) -> bool: ...

    @abstractmethod
    def add_fault_callback(self, cb: FaultCallback) -> None:
        """Call ``cb(name, reason)`` when the drive reports a fault (EMCY, fault state)."""

    @abstractmethod
    def close(self) -> None:
        """Stop background activity of this drive (no motion command)."""
