"""The rig's CAN bus: a canopen Network on python-can, with SYNC, error-frame reporting and taps
that see every frame sent and received (for the candump log).

Interfaces: socketcan, pcan, slcan (hardware), virtual (python-can's in-process bus, for
--dry-run inside one process and the tests) and udp (:mod:`rig.udp_can`, unicast UDP between
the processes of the dry-run world: channel ``HOST:PORT`` of the emulated rig). Opening hardware
that is not there is a :class:`RigBusError` with a one-line message, never a traceback.
"""

from __future__ import annotations

import threading
from typing import Callable

import can
import canopen

from rig.config import BusSettings
import timebase

FrameTap = Callable[[can.Message], None]

GCS_NODE_ID = 127   # the ground station's heartbeat goes out as node 127 (0x77F); drives consume it


class RigBusError(RuntimeError):
    """The CAN bus could not be opened or failed; ``str()`` is one line."""


class _TappedNetwork(canopen.Network):
    """canopen's Network, also handing every frame it sends to the taps (python-can does not
    echo our own frames: receive_own_messages is off)."""

    def __init__(self):
        super().__init__()
        self.tx_taps: list[FrameTap] = []
        self.channel: str | None = None

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        super().send_message(can_id, data, remote)
        if self.tx_taps:
            msg = can.Message(timestamp=timebase.time(), arbitration_id=can_id, data=bytes(data),
                              is_extended_id=can_id > 0x7FF, is_remote_frame=remote, is_rx=False,
                              channel=self.channel)
            for tap in self.tx_taps:
                tap(msg)


class _LagListener(can.Listener):
    """How late our receive thread handles frames: the time of day at handling less the frame's
    timestamp (when it reached the bus or, over UDP, when its sender sent it). First among the
    network's listeners, so a frame's lag is known before canopen acts on it."""

    # a timestamp further than this from our time of day is on another clock (some adapters stamp
    # from their own uptime): such a frame shows no lag (0), not the lag of the frame before it
    PLAUSIBLE_S = 10.0

    def __init__(self):
        self.lag_s = 0.0

    def on_message_received(self, msg: can.Message) -> None:
        lag = timebase.time() - msg.timestamp
        self.lag_s = max(lag, 0.0) if -self.PLAUSIBLE_S < lag < self.PLAUSIBLE_S else 0.0


class _RxListener(can.Listener):
    def __init__(self, owner: "CanBus"):
        self.owner = owner

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame and self.owner.on_error_frame is not None:
            self.owner.on_error_frame(msg)
        for tap in self.owner.rx_taps:
            tap(msg)


class CanBus:
    """One CAN bus for the rig's drives (canopen Network + SYNC producer + taps)."""

    def __init__(self, settings: BusSettings):
        self.settings = settings
        self.network = _TappedNetwork()
        self.rx_taps: list[FrameTap] = []
        self.on_error_frame: Callable[[can.Message], None] | None = None
        self._lag = _LagListener()
        self.network.listeners.insert(0, self._lag)
        self.network.listeners.append(_RxListener(self))
        self.network.channel = settings.channel
        self._sync_stop = threading.Event()
        self._sync_thread: threading.Thread | None = None
        self._hb_stop = threading.Event()
        self._hb_thread: threading.Thread | None = None
        self.sync_count = 0

    def open(self) -> "CanBus":
        s = self.settings
        kwargs = dict(interface=s.interface, channel=s.channel)
        if s.interface == "virtual":
            kwargs["receive_own_messages"] = False
        else:
            kwargs["bitrate"] = s.bitrate
        try:
            if s.interface == "udp":   # not a python-can interface name: open it ourselves
                from rig.udp_can import UdpCanBus
                self.network.bus = UdpCanBus(s.channel, bitrate=s.bitrate)
            self.network.connect(**kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise RigBusError(f"cannot open CAN bus {s.interface}:{s.channel} at {s.bitrate} bit/s ({text})") from None
        return self

    def receive_lag_s(self) -> float:
        """How late (s) the last frame received was handled after it reached the bus; 0 before any."""
        return self._lag.lag_s

    def add_tap(self, tap: FrameTap) -> None:
        """Call ``tap(msg)`` for every frame received and every frame sent through this bus."""
        self.rx_taps.append(tap)
        self.network.tx_taps.append(tap)

    def remove_tap(self, tap: FrameTap) -> None:
        if tap in self.rx_taps:
            self.rx_taps.remove(tap)
        if tap in self.network.tx_taps:
            self.network.tx_taps.remove(tap)

    def sync(self) -> None:
        """Send one SYNC now (synchronous PDOs are sampled and applied on it)."""
        self.network.sync.transmit()
        self.sync_count += 1

    def start_background_sync(self, period_s: float) -> None:
        """SYNC every period_s from a thread, so status PDOs flow while nothing streams."""
        self.stop_background_sync()
        self._sync_stop.clear()

        def run():
            ticker = timebase.Ticker(period_s)
            with timebase.participant("rig-sync"):
                while not self._sync_stop.is_set():
                    try:
                        self.sync()
                    except Exception:  # bus gone: the watchdog reports the consequences
                        return
                    ticker.wait()

        self._sync_thread = threading.Thread(target=run, name="rig-sync", daemon=True)
        timebase.start(self._sync_thread)

    def start_gcs_heartbeat(self, period_s: float) -> None:
        """Produce our own heartbeat (node GCS_NODE_ID, state operational) every period_s, for the
        drives' heartbeat consumers: if this process dies, the drives stop by themselves."""
        self.stop_gcs_heartbeat()
        self._hb_stop.clear()

        def run():
            ticker = timebase.Ticker(period_s)
            with timebase.participant("rig-gcs-heartbeat"):
                while not self._hb_stop.is_set():
                    try:
                        self.network.send_message(0x700 + GCS_NODE_ID, bytes([0x05]))
                    except Exception:  # bus gone
                        return
                    ticker.wait()

        self._hb_thread = threading.Thread(target=run, name="rig-gcs-heartbeat", daemon=True)
        timebase.start(self._hb_thread)

    def stop_gcs_heartbeat(self) -> None:
        if self._hb_thread is not None:
            self._hb_stop.set()
            timebase.join(self._hb_thread, 1.0)
            self._hb_thread = None

    def stop_background_sync(self) -> None:
        if self._sync_thread is not None:
            self._sync_stop.set()
            timebase.join(self._sync_thread, 1.0)
            self._sync_thread = None

    def close(self) -> None:
        self.stop_background_sync()
        self.stop_gcs_heartbeat()
        if self.network.bus is not None:
            # the notifier's receive thread waits on the clock: joining it while holding the clock
            # would stand the lockstep clock still until python-can's join timed out (5 s of wall)
            with timebase.released():
                self.network.disconnect()
