"""Fixtures: the example rig, a software rig (emulated drives) and the driver on one bus, all on
one lockstep clock (as the dry run's rig): the test thread, the drives and the driver move with
that clock, so a loaded host changes how long a test takes, never the instants it measures.

The bus is CAN over unicast UDP on 127.0.0.1 (rig.udp_can: a socket the clock can watch, where
python-can's virtual bus is a queue); its server relays every frame to every peer, so the monitor
hears the whole bus. Each test gets its own clock, server and port; every bus, thread and
notifier is closed in teardown.
"""

from __future__ import annotations

import threading

import can
import pytest

import timebase
from rig.bus import CanBus
from rig.config import BusSettings, default_rig_path, load_rig
from rig.rig import Rig
from rig.udp_can import UdpCanBus
from sim.rig_emulator import SoftwareRig
from tests.conftest import lockstep_clock


@pytest.fixture(scope="session")
def cfg():
    return load_rig(default_rig_path())


@pytest.fixture
def clock():
    """A lockstep clock at real-time pace, the test thread one of its participants."""
    with lockstep_clock(1.0) as c:
        yield c


@pytest.fixture
def server(clock):
    """The bus's server end, where the emulated drives sit."""
    return UdpCanBus("listen:127.0.0.1:0")


@pytest.fixture
def bus_settings(server):
    """What a client (the driver, a second driver, the monitor) opens."""
    return BusSettings("udp", f"127.0.0.1:{server.local_address[1]}")


class Monitor(can.Listener):
    """Every frame on the bus, with the sender's timestamp (the lockstep clock's time)."""

    def __init__(self, settings: BusSettings):
        self.frames: list[can.Message] = []
        self.lock = threading.Lock()
        self.bus = UdpCanBus(settings.channel)
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg):
        with self.lock:
            self.frames.append(msg)

    def snapshot(self) -> list[can.Message]:
        with self.lock:
            return list(self.frames)

    def close(self):
        with timebase.released():       # its receive thread waits on the clock
            self.notifier.stop()
        self.bus.shutdown()


@pytest.fixture
def monitor(bus_settings):
    m = Monitor(bus_settings)
    yield m
    m.close()


@pytest.fixture
def software_rig(cfg, server):
    sr = SoftwareRig(cfg, bus=server).start()
    yield sr
    sr.close()


@pytest.fixture
def rig(cfg, bus_settings, software_rig):
    r = Rig(cfg, CanBus(bus_settings).open())
    r.connect()
    yield r
    r.close()
