"""The ArduPilot flavour over real UDP: GUIDED_NOGPS, thrust as climb rate or (GUID_OPTIONS bit 3) as thrust."""

from __future__ import annotations

import math

import pytest

import timebase

from sim.mavlink_vehicle import APM_MODES, EndpointConfig
from tests.sim.test_mavlink_vehicle import Client, M, running_vehicle


@pytest.fixture()
def apm(lockstep):
    client = Client()
    with running_vehicle(client, EndpointConfig(flavour="ardupilot", local_position_ned_hz=20.0)) as ep:
        yield client, ep


def set_param(client, name, value):
    client.drain()
    client.conn.mav.param_set_send(1, 1, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
    return client.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == name)


def vz_after(client, thrust, seconds):
    got = client.stream(seconds, thrust=thrust)
    return [m for m in got if m.get_type() == "LOCAL_POSITION_NED"][-1].vz


def test_guided_nogps_climb_rate_then_thrust(apm):
    client, ep = apm
    hb = client.wait("HEARTBEAT", 2.0)
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == APM_MODES["STABILIZE"]
    assert client.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                          APM_MODES["GUIDED_NOGPS"]).result == M.MAV_RESULT_ACCEPTED
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED
    assert client.wait("HEARTBEAT", 2.5, lambda m: m.custom_mode == APM_MODES["GUIDED_NOGPS"]) is not None
    pv = set_param(client, "GUID_OPTIONS", 0)
    assert pv is not None and pv.param_value == 0.0
    # climb-rate reading: 0.75 -> half of PILOT_SPEED_UP (2.5 m/s) = 1.25 m/s up (NED vz negative)
    vz = vz_after(client, 0.75, 2.0)
    assert vz == pytest.approx(-1.25, abs=0.15)
    # 0.5 -> hold height
    vz = vz_after(client, 0.5, 1.5)
    assert vz == pytest.approx(0.0, abs=0.15)
    # thrust reading (bit 3): 0.2 of 20 N is below the weight (6.97 N): it accelerates down at ~4 m/s^2
    assert set_param(client, "GUID_OPTIONS", 8).param_value == 8.0
    vz0 = vz_after(client, 0.5, 0.3)
    vz1 = vz_after(client, 0.2, 0.5)
    assert vz1 - vz0 > 1.2


# ---- GUIDED as ArduPilot's "Copter Commands in Guided Mode" page drives it with pymavlink

GUIDED = APM_MODES["GUIDED"]
POSITION_ONLY = 0b110111111000     # the docs' type_mask: x, y, z used; velocity, acceleration, yaw ignored
VELOCITY_ONLY = 0b110111000111


def position_ned(client, timeout_s=1.0):
    m = client.fresh("LOCAL_POSITION_NED", timeout_s)
    return None if m is None else (m.x, m.y, m.z, m.vx, m.vy, m.vz)


def wait_position(client, cond, timeout_s):
    end = timebase.monotonic() + timeout_s
    while timebase.monotonic() < end:
        p = position_ned(client)
        if p is not None and cond(p):
            return p
    return None


def guided_takeoff(client, alt_m):
    assert client.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED).result == M.MAV_RESULT_ACCEPTED
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED
    ack = client.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    p = wait_position(client, lambda p: abs(p[2] + alt_m) < 0.05 and abs(p[5]) < 0.05, 8.0)
    assert p is not None, "no hover at the takeoff altitude within 8 s"
    return p


def test_guided_takeoff_then_a_position_target_is_flown_and_held(apm):
    client, ep = apm
    p = guided_takeoff(client, 1.0)
    assert abs(p[0]) < 0.05 and abs(p[1] + 0.8) < 0.05                 # straight up from home
    client.conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
                                                       0.5, -0.5, -1.5, 0, 0, 0, 0, 0, 0, 0, 0)
    there = wait_position(client, lambda p: math.dist(p[:3], (0.5, -0.5, -1.5)) < 0.03, 10.0)
    assert there is not None, ep.state
    # a position target does not time out: still there after GUID_TIMEOUT (3 s) with no new message
    client.wait_until(timebase.monotonic() + 4.0)
    p = position_ned(client)
    assert math.dist(p[:3], (0.5, -0.5, -1.5)) < 0.03 and not ep.guided_stopped


def test_takeoff_is_refused_outside_guided_and_disarmed(apm):
    client, ep = apm
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED   # in STABILIZE
    assert client.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0).result == M.MAV_RESULT_FAILED
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0).result == M.MAV_RESULT_ACCEPTED
    assert client.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED).result == M.MAV_RESULT_ACCEPTED
    assert client.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0).result == M.MAV_RESULT_FAILED   # disarmed
    assert ep.state.landed and ep.takeoff_target_p_world_m is None


def test_a_velocity_target_not_renewed_within_guid_timeout_stops_the_vehicle(apm):
    client, ep = apm
    guided_takeoff(client, 1.0)
    client.conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
                                                       0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0)
    t_sent = timebase.monotonic()
    p = wait_position(client, lambda p: abs(p[3] - 0.5) < 0.03, 2.5)
    assert p is not None, ep.state                                    # flying north at 0.5 m/s
    client.wait_until(t_sent + 2.8)
    assert not ep.guided_stopped and abs(position_ned(client)[3] - 0.5) < 0.03
    stop = client.wait("STATUSTEXT", 1.0, lambda m: m.text.startswith("Guided: target timed out"))
    assert stop is not None and 3.0 <= timebase.monotonic() - t_sent < 3.0 + 0.05    # GUID_TIMEOUT, within a tick
    p = wait_position(client, lambda p: math.hypot(p[3], p[4]) < 0.02, 4.0)
    assert p is not None, ep.state


def test_guided_nogps_attitude_targets_time_out_after_guid_timeout(apm):
    """GUID_TIMEOUT set to 1.5 s: a climb asked (GUID_OPTIONS 0, thrust 0.75) goes on that long after
    the last target, then Copter levels and holds its height."""
    client, ep = apm
    assert set_param(client, "GUID_TIMEOUT", 1.5).param_value == 1.5
    assert set_param(client, "GUID_OPTIONS", 0).param_value == 0.0
    assert client.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                          APM_MODES["GUIDED_NOGPS"]).result == M.MAV_RESULT_ACCEPTED
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED
    client.stream(1.5, thrust=0.75)
    t_last = client.last_sent_t
    client.wait_until(t_last + 1.3)
    assert position_ned(client)[5] == pytest.approx(-1.25, abs=0.15)     # still climbing on the last target
    client.wait_until(t_last + 1.5 + 1.5)
    assert position_ned(client)[5] == pytest.approx(0.0, abs=0.1)        # levelled, holding its height
