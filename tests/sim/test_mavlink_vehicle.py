"""The software vehicle's MAVLink endpoint over real UDP on 127.0.0.1 (pymavlink on both sides)."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

import frames
import timebase
from tests.conftest import vehicle_thread
from sim.mavlink_vehicle import (EndpointConfig, PX4_MAIN, SimVehicleError, mavlink2, open_connection, px4_mode_name)

mavutil = mavlink2()
M = mavutil.mavlink


class Client:
    """A ground-station side: a pymavlink socket bound to an ephemeral port, helpers with bounded
    waits. Every wait is on the run's clock (timebase): on a lockstep clock it tells the clock which
    socket it waits on, so a message is read at the instant it was sent, however busy the host."""

    def __init__(self):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        self.port = self.conn.port.getsockname()[1]
        self.texts: list[str] = []
        self.last_sent_t = float("nan")     # the clock's s of the last attitude setpoint sent

    def _recv(self, until_s: float):
        """One message, waiting on the socket until the clock reaches ``until_s`` at most."""
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is not None:
                if m.get_type() == "STATUSTEXT":
                    self.texts.append(m.text)
                return m
            left = until_s - timebase.monotonic()
            if left <= 0:
                return None
            timebase.wait_readable([self.conn.port], left)

    def wait(self, type_, timeout_s=3.0, cond=lambda m: True):
        end = timebase.monotonic() + timeout_s
        while timebase.monotonic() < end:
            m = self._recv(end)
            if m is not None and m.get_type() == type_ and cond(m):
                return m
        return None

    def drain(self):
        """Drop what is queued (old telemetry), keeping the STATUSTEXTs."""
        for _ in range(10000):
            m = self.conn.recv_match(blocking=False)
            if m is None:
                return
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)

    def fresh(self, type_, timeout_s=1.0, cond=lambda m: True):
        self.drain()
        return self.wait(type_, timeout_s, cond)

    def command(self, cmd, *params, timeout_s=3.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.drain()
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", timeout_s, lambda m: m.command == cmd)

    def attitude(self, euler_enu=(0.0, 0.0, 0.0), thrust=0.5):
        q = frames.q_enu_flu_to_q_ned_frd(frames.euler_to_quat(euler_enu))
        self.conn.mav.set_attitude_target_send(0, 1, 1, 0b00000111, [float(x) for x in q], 0.0, 0.0, 0.0, thrust)
        self.last_sent_t = timebase.monotonic()

    def stream(self, seconds, thrust=0.3, rate_hz=20.0):
        """Send attitude setpoints at rate_hz for ``seconds`` while reading; returns what came in."""
        got = []
        t0 = timebase.monotonic()
        end, k = t0 + seconds, 0
        while timebase.monotonic() < end:
            # the same float expression as the wait below: a due time compared as a difference
            # rounded the other way, and the loop never sent nor waited (a clock that never moved)
            if timebase.monotonic() >= t0 + k / rate_hz:
                self.attitude(thrust=thrust)
                k += 1
            m = self._recv(min(t0 + k / rate_hz, end))
            if m is not None:
                got.append(m)
        return got

    def wait_until(self, t_monotonic_s, timeout_s=3.0):
        """Read (and keep the STATUSTEXTs) until the clock passes ``t_monotonic_s``."""
        end = min(t_monotonic_s, timebase.monotonic() + timeout_s)
        while timebase.monotonic() < end:
            self._recv(end)

    def close(self):
        self.conn.close()


@contextlib.contextmanager
def running_vehicle(client: Client, config: EndpointConfig):
    """The software vehicle speaking to ``client`` in a participant thread; yields its endpoint once
    the client has heard it (a udpin socket answers whoever spoke last)."""
    try:
        with vehicle_thread(client.port, config) as ep:
            assert client.wait("HEARTBEAT", 3.0) is not None
            yield ep
    finally:
        client.close()


@pytest.fixture()
def vehicle(lockstep):
    client = Client()
    with running_vehicle(client, EndpointConfig(attitude_quaternion_hz=20.0, local_position_ned_hz=20.0)) as ep:
        yield client, ep


def mode_of(hb) -> str:
    return px4_mode_name(hb.custom_mode)


def test_heartbeat_identifies_px4_quadrotor_and_telemetry_is_ned(vehicle):
    client, ep = vehicle
    hb = client.wait("HEARTBEAT", 3.0)
    assert hb is not None
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert mode_of(hb) == "AUTO.LOITER"
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.get_msgbuf()[0] == 0xFD          # MAVLink 2 framing on the wire
    lp = client.wait("LOCAL_POSITION_NED", 2.0)
    # lab-deck start (-0.8, 0, 1.5) ENU: on the ground below it, so NED north 0, east -0.8, down 0
    assert lp.x == pytest.approx(0.0, abs=1e-6) and lp.y == pytest.approx(-0.8, abs=1e-6) and lp.z == pytest.approx(0.0, abs=1e-6)
    es = client.wait("EXTENDED_SYS_STATE", 2.0)
    assert es.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert client.wait("SYS_STATUS", 2.0) is not None
    aq = client.wait("ATTITUDE_QUATERNION", 2.0)
    R = frames.quat_to_matrix([aq.q1, aq.q2, aq.q3, aq.q4])
    assert frames.rotation_angle_between(R, frames.R_enu_flu_to_R_ned_frd(np.eye(3))) < 1e-6


def test_message_interval_changes_rate(vehicle):
    client, ep = vehicle
    ack = client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 20000.0)  # 50 Hz
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    client.wait("EXTENDED_SYS_STATE", 1.0)
    t0, n = timebase.monotonic(), 0
    while timebase.monotonic() - t0 < 1.0:
        if client.wait("EXTENDED_SYS_STATE", 0.2) is not None:
            n += 1
    assert 30 <= n <= 60, n
    ack = client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, -1.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    timebase.sleep(0.1)
    client.drain()
    assert client.wait("EXTENDED_SYS_STATE", 0.6) is None


def test_arm_disarm_and_force(vehicle):
    client, ep = vehicle
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED
    assert client.wait("HEARTBEAT", 2.5, lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) is not None
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0).result == M.MAV_RESULT_ACCEPTED
    assert client.wait("HEARTBEAT", 2.5, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) is not None
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 21196.0).result == M.MAV_RESULT_ACCEPTED
    assert "Armed (forced)" in ep.statustexts
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0).result == M.MAV_RESULT_ACCEPTED


def test_offboard_entry_needs_a_fresh_setpoint_then_loss_falls_back_to_land(vehicle):
    client, ep = vehicle
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED
    offboard = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN["OFFBOARD"], 0)
    # no setpoints yet: rejected
    ack = client.command(M.MAV_CMD_DO_SET_MODE, *offboard)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    # one setpoint, older than COM_OF_LOSS_T (1 s) when asked: rejected
    client.attitude(thrust=0.3)
    client.wait_until(client.last_sent_t + 1.1)
    assert client.command(M.MAV_CMD_DO_SET_MODE, *offboard).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("Offboard denied: no setpoint in COM_OF_LOSS_T" in t for t in ep.statustexts)
    # one setpoint and the mode asked for at once, as MAVSDK's offboard.start() does: accepted
    client.attitude(thrust=0.3)
    assert client.command(M.MAV_CMD_DO_SET_MODE, *offboard).result == M.MAV_RESULT_ACCEPTED
    # climb on a thrust above hover (lab-deck: hover at 0.71*9.81/20 = 0.35), then slow down
    got = client.stream(0.8, thrust=0.45) + client.stream(0.7, thrust=0.30)
    modes = {mode_of(m) for m in got if m.get_type() == "HEARTBEAT"}
    assert modes == {"OFFBOARD"}, modes
    lp = [m for m in got if m.get_type() == "LOCAL_POSITION_NED"][-1]
    assert lp.z < -0.5, (lp.z, ep.state)            # up is negative down
    es = [m for m in got if m.get_type() == "EXTENDED_SYS_STATE"][-1]
    assert es.landed_state == M.MAV_LANDED_STATE_IN_AIR
    # stop streaming: after COM_OF_LOSS_T = 1 s it must switch to AUTO.LAND, not before 0.9 s.
    # The loss is timed from the last setpoint sent: the stream's loop ends up to one send period
    # (50 ms) plus one read timeout after it.
    t_stop = client.last_sent_t
    hb = client.wait("HEARTBEAT", 3.5, lambda m: mode_of(m) == "AUTO.LAND")
    assert hb is not None
    t_switch = timebase.monotonic() - t_stop
    assert t_switch > 0.9, t_switch
    assert any("offboard signal lost" in t for t in ep.statustexts)
    # on the vehicle's clock: the first tick at which the last setpoint was COM_OF_LOSS_T old
    (loss,) = ep.offboard_losses
    assert loss.mode == "AUTO.LAND"
    assert loss.previous_tick_t_s - loss.last_setpoint_t_s < 1.0 <= loss.t_s - loss.last_setpoint_t_s, loss
    es = client.fresh("EXTENDED_SYS_STATE", 1.0)
    assert es.landed_state in (M.MAV_LANDED_STATE_LANDING, M.MAV_LANDED_STATE_ON_GROUND)
    # the land failsafe completes: on the ground, then disarmed after COM_DISARM_LAND (2 s)
    hb = client.wait("HEARTBEAT", 6.0, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None, ep.state
    assert ep.state.landed and ep.contacts and ep.contacts[-1].surface == "ground"
    assert ep.contacts[-1].relative_normal_speed_mps > -1.0      # landed at about MPC_LAND_SPEED, not dropped
    assert "Landing detected: disarmed" in ep.statustexts


def test_offboard_loss_with_hold_failsafe_holds_position(lockstep):
    """COM_OBL_RC_ACT-like option: the failsafe holds position instead of landing."""
    client = Client()
    with running_vehicle(client, EndpointConfig(offboard_failsafe="hold", local_position_ned_hz=20.0)) as ep:
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED
        client.stream(1.3, thrust=0.0)
        ack = client.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN["OFFBOARD"], 0)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        client.conn.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.5, M.MAV_PARAM_TYPE_REAL32)
        client.stream(0.8, thrust=0.45)       # climb
        client.stream(0.7, thrust=0.30)
        t_stop = client.last_sent_t           # the loss counts from the last setpoint, not the loop's end
        while ep.failsafe_count == 0 and timebase.monotonic() - t_stop < 2.0:
            timebase.sleep(0.01)
        assert 0.45 < timebase.monotonic() - t_stop < 0.9       # COM_OF_LOSS_T set to 0.5 s over PARAM_SET
        hb = client.wait("HEARTBEAT", 3.5, lambda m: mode_of(m) == "AUTO.LOITER")
        assert hb is not None
        timebase.sleep(2.0)                       # it brakes and settles
        z_hold = -client.fresh("LOCAL_POSITION_NED", 1.0).z
        timebase.sleep(1.0)
        lp = client.fresh("LOCAL_POSITION_NED", 1.0)
        assert z_hold > 0.3 and abs(-lp.z - z_hold) < 0.05 and not ep.state.landed
        assert abs(lp.vz) < 0.1
        assert any("offboard signal lost, holding" in t for t in ep.statustexts)


def test_offboard_entry_follows_com_of_loss_t_after_stream_stops(vehicle):
    client, ep = vehicle
    offboard = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN["OFFBOARD"], 0)
    loiter = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN["AUTO"], 3)
    client.stream(0.3, thrust=0.0)
    client.wait_until(client.last_sent_t + 0.6)     # 0.6 s: inside COM_OF_LOSS_T (1 s), no rate asked for
    assert client.command(M.MAV_CMD_DO_SET_MODE, *offboard).result == M.MAV_RESULT_ACCEPTED
    assert client.command(M.MAV_CMD_DO_SET_MODE, *loiter).result == M.MAV_RESULT_ACCEPTED
    client.wait_until(client.last_sent_t + 1.1)     # past it: rejected
    assert client.command(M.MAV_CMD_DO_SET_MODE, *offboard).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    # COM_OF_LOSS_T set to 0.5 s: the same 0.6 s gap is now too old
    client.conn.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.5, M.MAV_PARAM_TYPE_REAL32)
    assert client.wait("PARAM_VALUE", 2.0) is not None
    client.stream(0.3, thrust=0.0)
    client.wait_until(client.last_sent_t + 0.6)
    assert client.command(M.MAV_CMD_DO_SET_MODE, *offboard).result == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_mode_asked_under_the_loss_action_ends_the_offboard_intention(vehicle):
    """Setpoints back after the loss: OFFBOARD again, unless a mode was asked for in between."""
    client, ep = vehicle
    offboard = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN["OFFBOARD"], 0)
    land = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN["AUTO"], 6)
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED
    client.attitude(thrust=0.45)
    assert client.command(M.MAV_CMD_DO_SET_MODE, *offboard).result == M.MAV_RESULT_ACCEPTED
    client.stream(0.8, thrust=0.45)
    client.stream(0.3, thrust=0.35)
    assert client.wait("HEARTBEAT", 2.5, lambda m: mode_of(m) == "AUTO.LAND") is not None
    client.stream(0.3, thrust=0.35)                 # back: the intended OFFBOARD again
    assert ep.mode_name() == "OFFBOARD" and any(t.startswith("Offboard signal regained") for t in ep.statustexts)
    assert client.wait("HEARTBEAT", 2.5, lambda m: mode_of(m) == "AUTO.LAND") is not None
    assert client.command(M.MAV_CMD_DO_SET_MODE, *land).result == M.MAV_RESULT_ACCEPTED
    client.stream(0.3, thrust=0.35)                 # the land asked for stays
    assert ep.mode_name() == "AUTO.LAND" and len(ep.offboard_losses) == 2


def test_armed_on_the_ground_disarms_after_preflight_timeout(lockstep):
    client = Client()
    with running_vehicle(client, EndpointConfig(disarm_preflight_s=1.0)) as ep:
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED
        t0 = timebase.monotonic()
        hb = client.wait("HEARTBEAT", 4.0, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None and timebase.monotonic() - t0 > 0.9
        assert any("no takeoff" in t for t in ep.statustexts)


def test_external_vision_is_accepted(vehicle):
    client, ep = vehicle
    for i in range(5):
        client.conn.mav.vision_position_estimate_send(int(i * 1e4), 1.0, 2.0, -0.5, 0.0, 0.0, 0.1)
        timebase.sleep(0.02)
    client.wait("HEARTBEAT", 1.5)
    assert ep.external_vision.count == 5
    assert ep.external_vision.last_position_ned_m == pytest.approx((1.0, 2.0, -0.5))
    q = [1.0, 0.0, 0.0, 0.0]
    client.conn.mav.odometry_send(123456, M.MAV_FRAME_LOCAL_FRD, M.MAV_FRAME_BODY_FRD, 0.5, -0.25, -1.0, q,
                                  0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [float("nan")] * 21, [float("nan")] * 21)
    client.wait("HEARTBEAT", 1.5)
    assert ep.external_vision.count == 6 and ep.external_vision.last_msg == "ODOMETRY"
    assert ep.external_vision.last_position_ned_m == pytest.approx((0.5, -0.25, -1.0))
    assert any("external vision" in t for t in ep.statustexts)


def test_bad_urls_are_one_line_errors():
    for url in ("nonsense", "serial:/dev/ttyS0:57600", "udpout:127.0.0.1:notaport", "udpout:127.0.0.1:70000"):
        with pytest.raises(SimVehicleError) as ei:
            open_connection(url)
        assert "\n" not in str(ei.value) and "--mavlink" in str(ei.value)


def test_a_param_set_of_an_mpc_gain_reaches_the_position_controller(vehicle):
    """The position controller's gains are the parameter table's, built once per PARAM_SET: a new
    MPC_XY_P over the wire changes the velocity setpoint a 1 m position error asks (MPC_XY_P x 1 m)."""
    from sim.position_control import PositionControlParams, PositionTarget
    client, ep = vehicle
    p = np.asarray(ep.state.p_world_m, float)
    target = PositionTarget(p_world_m=tuple(p + np.array([1.0, 0.0, 0.0])))

    def v_sp_x():
        ep._position_command(target, timebase.monotonic())
        return ep.mpc_output.v_sp_world_mps[0]
    assert v_sp_x() == pytest.approx(PositionControlParams().xy_p, abs=1e-6)
    client.conn.mav.param_set_send(1, 1, b"MPC_XY_P", 0.4, M.MAV_PARAM_TYPE_REAL32)
    assert client.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "MPC_XY_P") is not None
    assert v_sp_x() == pytest.approx(0.4, abs=1e-6)
