"""Fixtures: the example rig, a software rig (emulated drives) and the driver on one virtual bus.

Each test gets its own virtual channel (uuid), so tests never hear each other; every bus,
thread and notifier is closed in teardown.
"""

from __future__ import annotations

import threading
import uuid

import can
import pytest

from rig.bus import CanBus
from rig.config import BusSettings, default_rig_path, load_rig
from rig.rig import Rig
from sim.rig_emulator import SoftwareRig


@pytest.fixture(scope="session")
def cfg():
    return load_rig(default_rig_path())


@pytest.fixture
def channel():
    return f"test-rig-{uuid.uuid4().hex}"


class Monitor(can.Listener):
    """Every frame on the channel, with the sender's timestamp (time.time() on the virtual bus)."""

    def __init__(self, channel: str):
        self.frames: list[can.Message] = []
        self.lock = threading.Lock()
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg):
        with self.lock:
            self.frames.append(msg)

    def snapshot(self) -> list[can.Message]:
        with self.lock:
            return list(self.frames)

    def close(self):
        self.notifier.stop()
        self.bus.shutdown()


@pytest.fixture
def monitor(channel):
    m = Monitor(channel)
    yield m
    m.close()


@pytest.fixture
def software_rig(cfg, channel):
    sr = SoftwareRig(cfg, channel).start()
    yield sr
    sr.close()


@pytest.fixture
def rig(cfg, channel, software_rig):
    r = Rig(cfg, CanBus(BusSettings("virtual", channel)).open())
    r.connect()
    yield r
    r.close()
