"""The ArduPilot flavour over real UDP: GUIDED_NOGPS, thrust as climb rate or (GUID_OPTIONS bit 3) as thrust."""

from __future__ import annotations

import pytest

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
