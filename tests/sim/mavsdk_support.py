"""What the MAVSDK tests share: MAVSDK (the `mavsdk` 4.x native binding) on an ephemeral port on
127.0.0.1 with the software vehicle sending to it, directly or through a relay whose uplink a test
cuts; MAVSDK's own log kept; bounded waits on the host's clock."""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="package mavsdk (MAVSDK-Python >= 4) cannot be imported")

from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk  # noqa: E402

from sim.mavlink_vehicle import EndpointConfig, run_sim_vehicle  # noqa: E402


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
    finally:
        s.close()


def wait_for(pred, timeout_s: float, step_s: float = 0.05):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step_s)
    return pred()


class UdpRelay:
    """The link between MAVSDK and the vehicle, through one socket on 127.0.0.1, whose uplink (MAVSDK
    to vehicle) a test can cut and restore: a companion script's link dropping, while MAVSDK keeps
    streaming its setpoint and the vehicle keeps sending telemetry."""

    LIFETIME_S = 120.0     # the relay's loop ends by then whatever happens

    def __init__(self, mavsdk_port: int):
        self.mavsdk_addr = ("127.0.0.1", mavsdk_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.uplink = threading.Event()
        self.uplink.set()
        self.stop = threading.Event()
        self.vehicle_addr = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        end = time.monotonic() + self.LIFETIME_S
        while not self.stop.is_set() and time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            if addr == self.mavsdk_addr:
                if self.uplink.is_set() and self.vehicle_addr is not None:
                    self.sock.sendto(data, self.vehicle_addr)
            else:
                self.vehicle_addr = addr
                self.sock.sendto(data, self.mavsdk_addr)

    def close(self):
        self.stop.set()
        self.thread.join(2.0)
        self.sock.close()


@contextlib.contextmanager
def mavsdk_with_vehicle(config: EndpointConfig, relay: bool = False):
    """MAVSDK listening on an ephemeral port, the software vehicle sending to it (directly or through a
    :class:`UdpRelay`); yields (system, endpoint, relay or None) once MAVSDK has discovered it."""
    port = free_udp_port()
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    stop = threading.Event()
    box = {}
    th = None
    r = None
    try:
        assert m.add_any_connection(f"udpin://127.0.0.1:{port}") == ConnectionResult.SUCCESS
        if relay:
            r = UdpRelay(port)
        th = threading.Thread(target=run_sim_vehicle, daemon=True,
                              kwargs=dict(url=f"udpout:127.0.0.1:{r.port if r else port}", should_stop=stop.is_set,
                                          on_ready=lambda ep: box.setdefault("ep", ep), config=config))
        th.start()
        system = m.first_autopilot(10.0)
        assert system is not None, "MAVSDK did not discover the software vehicle within 10 s"
        yield system, box["ep"], r
    finally:
        stop.set()
        if th is not None:
            th.join(5.0)
        if r is not None:
            r.close()
        m.destroy()
    assert th is None or not th.is_alive()


FAST_TELEMETRY = dict(attitude_quaternion_hz=30.0, local_position_ned_hz=30.0)
