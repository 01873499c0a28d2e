"""A MAVLink client nobody on the team wrote: MAVSDK (the `mavsdk` 4.x native binding, which
carries MAVSDK's C++ core in-process: there is no separate mavsdk_server or gRPC port) discovers
the software vehicle, arms it, starts offboard with attitude setpoints and reads its telemetry,
over real UDP on 127.0.0.1 with ephemeral ports."""

from __future__ import annotations

import socket
import math
import threading
import time

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="package mavsdk (MAVSDK-Python >= 4) cannot be imported")

from mavsdk import ComponentType, Configuration, ConnectionResult, LogLevel, Mavsdk, log_subscribe, log_unsubscribe  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Attitude, Offboard  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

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


@pytest.fixture()
def mavsdk_log():
    """MAVSDK's own log, kept (not printed) so a test can show what MAVSDK disliked."""
    lines = []
    log_subscribe(lambda level, msg, file, line: lines.append((level, msg)) or True)
    try:
        yield lines
    finally:
        log_unsubscribe()


@pytest.fixture()
def mavsdk_and_vehicle(mavsdk_log):
    port = free_udp_port()
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    stop = threading.Event()
    box = {}
    th = None
    try:
        assert m.add_any_connection(f"udpin://127.0.0.1:{port}") == ConnectionResult.SUCCESS
        th = threading.Thread(target=run_sim_vehicle, daemon=True,
                              kwargs=dict(url=f"udpout:127.0.0.1:{port}", should_stop=stop.is_set,
                                          on_ready=lambda ep: box.setdefault("ep", ep),
                                          config=EndpointConfig(attitude_quaternion_hz=30.0, local_position_ned_hz=30.0)))
        th.start()
        system = m.first_autopilot(10.0)
        assert system is not None, "MAVSDK did not discover the software vehicle within 10 s"
        yield m, system, box["ep"]
    finally:
        stop.set()
        if th is not None:
            th.join(5.0)
        m.destroy()
    assert th is None or not th.is_alive()


def test_mavsdk_discovers_arms_flies_offboard_and_reads_telemetry(mavsdk_and_vehicle):
    m, system, ep = mavsdk_and_vehicle
    assert wait_for(system.is_connected, 5.0)
    telemetry = Telemetry(system)
    action = Action(system)
    offboard = Offboard(system)

    # telemetry in NED: on the ground under lab-deck's start (-0.8, 0, 1.5) ENU
    pv = wait_for(lambda: (lambda p: p if abs(p.position.east_m + 0.8) < 1e-3 else None)(telemetry.position_velocity_ned()), 5.0)
    assert pv is not None
    assert abs(pv.position.north_m) < 1e-3 and abs(pv.position.down_m) < 1e-3
    # the first ATTITUDE_QUATERNION may come after the first LOCAL_POSITION_NED (MAVSDK reports NaN
    # until then: seen under load in CI)
    q = wait_for(lambda: (lambda q: q if math.isfinite(q.w) else None)(telemetry.attitude_quaternion()), 5.0)
    assert q is not None
    assert abs(abs(q.w) - 0.70710678) < 1e-3     # level, yaw 0 ENU = heading 90 deg (east) in NED

    action.arm()
    assert wait_for(telemetry.armed, 3.0)
    assert ep.armed

    # PX4's rule, which MAVSDK does not know about: stream first (MAVSDK resends at 20 Hz), then start
    offboard.set_attitude(Attitude(0.0, 0.0, 90.0, 0.45))   # NED yaw 90 deg = facing east = ENU yaw 0
    time.sleep(1.4)
    offboard.start()
    assert wait_for(offboard.is_active, 3.0)
    assert wait_for(lambda: ep.mode_name() == "OFFBOARD", 2.0)
    # thrust 0.45 is above hover (0.35 for lab-deck): it climbs, seen through MAVSDK's telemetry
    assert wait_for(lambda: telemetry.position_velocity_ned().position.down_m < -0.3, 5.0), ep.state
    # MAVSDK decodes PX4's custom mode from the 1 Hz HEARTBEAT
    assert wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 2.5), telemetry.flight_mode()
    # pitch 10 deg nose down in FRD: the quaternion MAVSDK reports agrees with the simulated attitude
    offboard.set_attitude(Attitude(0.0, -10.0, 90.0, 0.36))
    def pitched():
        e = telemetry.attitude_euler()
        return abs(e.pitch_deg + 10.0) < 1.5 and abs(e.yaw_deg - 90.0) < 3.0
    assert wait_for(pitched, 3.0), telemetry.attitude_euler()
    offboard.set_attitude(Attitude(0.0, 0.0, 90.0, 0.2))
    offboard.stop()
    assert wait_for(lambda: not offboard.is_active(), 3.0)


def test_mavsdk_has_no_complaints_about_the_vehicle(mavsdk_and_vehicle, mavsdk_log):
    """Connected for a while, MAVSDK logs no warning or error about what the vehicle sends or answers."""
    m, system, ep = mavsdk_and_vehicle
    telemetry = Telemetry(system)
    Action(system)
    telemetry.position_velocity_ned()
    time.sleep(2.5)
    assert any("Discovered component" in msg for _, msg in mavsdk_log)   # the log is really captured
    bad = [msg for level, msg in mavsdk_log if level >= LogLevel.WARN]
    assert not bad, bad
