"""The MAVSDK flows a PX4 user runs, each written as MAVSDK's own examples write it (takeoff_and_land,
offboard_position_ned, offboard_velocity_ned, offboard_attitude_rate, params, telemetry), against
`land sim-vehicle`'s endpoint over UDP on 127.0.0.1: no pre-streaming, no sleep that hides timing;
every wait is bounded. PX4's rules (MIS_TAKEOFF_ALT, MPC_TKO_SPEED, NAV_MC_ALT_RAD, COM_DISARM_LAND,
NAV_DLL_ACT with COM_DL_LOSS_T) are timed on the vehicle's own clock."""

from __future__ import annotations

import math

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="package mavsdk (MAVSDK-Python >= 4) cannot be imported")

# MAVSDK's server keeps its own (host) time: these run in `make test`'s realtime pass, away from the dry runs
pytestmark = pytest.mark.realtime

from mavsdk.plugins.action import Action, ActionError, ActionResult  # noqa: E402
from mavsdk.plugins.offboard import AttitudeRate, Offboard, PositionNedYaw, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.param import Param, ParamError, ParamResult  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402

from sim.mavlink_vehicle import EndpointConfig  # noqa: E402
from tests.sim.mavsdk_support import FAST_TELEMETRY, mavsdk_with_vehicle, wait_for  # noqa: E402

HOME_EAST_M = -0.8          # lab-deck's start on the ground, NED (0, -0.8, 0)
TICK_MAX_S = 0.1            # a tick of the vehicle's loop (2 ms nominal) on a loaded machine


def down_m(telemetry) -> float:
    return telemetry.position_velocity_ned().position.down_m


def take_off(system, ep, height_m: float):
    """MAVSDK's takeoff_and_land example: set the takeoff altitude, arm, takeoff; wait until MAVSDK
    reports Hold at that height (the vehicle starts in Hold: the mode alone says nothing)."""
    telemetry, action = Telemetry(system), Action(system)
    action.set_takeoff_altitude(height_m)
    action.arm()
    action.takeoff()
    assert ep.mode_name() == "AUTO.TAKEOFF"
    assert wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD and abs(down_m(telemetry) + height_m) < 0.05,
                    10.0), (telemetry.flight_mode(), ep.state)
    return telemetry, action


def test_takeoff_climbs_to_mis_takeoff_alt_holds_there_and_land_disarms_on_the_ground(mavsdk_log):
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        telemetry, action = Telemetry(system), Action(system)
        assert action.get_takeoff_altitude() == pytest.approx(2.5)          # PX4's MIS_TAKEOFF_ALT default
        action.set_takeoff_altitude(1.2)
        assert action.get_takeoff_altitude() == pytest.approx(1.2) and ep.param_table["MIS_TAKEOFF_ALT"] == pytest.approx(1.2)
        assert not telemetry.in_air() and telemetry.landed_state() == LandedState.ON_GROUND
        modes, heights = [], []
        telemetry.subscribe_flight_mode(lambda m, *_: modes.append(m))
        action.arm()
        action.takeoff()
        # AUTO.TAKEOFF hands over to Hold within min(NAV_MC_ALT_RAD, height / 2) of the altitude
        assert wait_for(lambda: "Takeoff done: AUTO.LOITER" in ep.statustexts, 8.0), ep.state
        heights.append(ep.state.p_world_m[2])
        assert 1.2 - 0.6 <= heights[0] < 1.2 + 0.05
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD and abs(down_m(telemetry) + 1.2) < 0.05,
                        8.0), ep.state
        assert telemetry.in_air() and telemetry.landed_state() == LandedState.IN_AIR
        assert FlightMode.TAKEOFF in modes, modes
        pv = telemetry.position_velocity_ned()
        assert abs(pv.position.north_m) < 0.05 and abs(pv.position.east_m - HOME_EAST_M) < 0.05   # straight up

        action.land()
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.LAND, 2.5), telemetry.flight_mode()
        assert wait_for(lambda: telemetry.landed_state() == LandedState.ON_GROUND, 8.0), ep.state
        assert ep.armed                                              # COM_DISARM_LAND: 2 s on the ground first
        assert wait_for(lambda: not telemetry.armed(), 5.0)
        assert any(t == "Landing detected: disarmed" for t in ep.statustexts)


def test_the_takeoff_climbs_at_mpc_tko_speed_and_says_it_is_taking_off(mavsdk_log):
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        telemetry, action = Telemetry(system), Action(system)
        Param(system).set_param_float("MPC_TKO_SPEED", 0.6)
        action.arm()
        climbs, states, v_sp = [], [], []
        telemetry.subscribe_position_velocity_ned(lambda pv, *_: climbs.append((-pv.position.down_m, -pv.velocity.down_m_s)))
        telemetry.subscribe_position_velocity_ned(
            lambda pv, *_: ep.mpc_output is not None and v_sp.append((ep.state.p_world_m[2], ep.mpc_output.v_sp_world_mps[2])))
        telemetry.subscribe_landed_state(lambda s, *_: states.append(s))
        action.takeoff()
        assert wait_for(lambda: "Takeoff done: AUTO.LOITER" in ep.statustexts, 10.0), ep.state
        # MIS_TAKEOFF_ALT 2.5 m: the climb speed ramps to MPC_TKO_SPEED over MPC_TKO_RAMP_T (3 s,
        # 0.9 m), climbs at it, and hands over at 2.5 - NAV_MC_ALT_RAD = 1.7 m
        assert ep.state.p_world_m[2] == pytest.approx(1.7, abs=0.05)
        asked = [v for h, v in v_sp if 1.0 < h < 1.6]
        assert len(asked) > 10 and all(v == pytest.approx(0.6, abs=1e-6) for v in asked)
        assert max(v for h, v in v_sp if h < 0.3) < 0.4                       # still on the ramp
        # flown: within 5 % (PX4's PI velocity loop overshoots a ramp's end by about 4 %, then settles)
        mid = [v for h, v in climbs if 1.1 < h < 1.6]
        assert len(mid) > 10 and max(abs(v - 0.6) for v in mid) < 0.03
        # EXTENDED_SYS_STATE at the 1 Hz MAVSDK asks for: the 4 s of AUTO.TAKEOFF in the air are seen
        assert LandedState.TAKING_OFF in states, states


def test_kill_in_the_air_stops_the_motors_at_once(mavsdk_log):
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        telemetry, action = take_off(system, ep, 1.0)
        action.kill()                       # MAV_CMD_COMPONENT_ARM_DISARM with PX4's force code
        assert not ep.armed                 # on the command's ACK, before any telemetry
        assert wait_for(lambda: not telemetry.armed(), 2.5)
        assert wait_for(lambda: ep.contacts, 3.0), ep.state
        assert ep.contacts[-1].relative_normal_speed_mps < -3.5      # it fell 1 m: -sqrt(2 g h) = -4.4 m/s
        assert wait_for(lambda: telemetry.landed_state() == LandedState.ON_GROUND, 2.5), ep.state


def test_disarm_is_refused_in_the_air_and_hold_holds_where_it_is(mavsdk_log):
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        telemetry, action = take_off(system, ep, 1.0)
        with pytest.raises(ActionError) as err:
            action.disarm()                                   # PX4: "Disarming denied: not landed"
        assert err.value.result == ActionResult.COMMAND_DENIED and ep.armed
        action.hold()
        assert ep.mode_name() == "AUTO.LOITER"
        p0 = telemetry.position_velocity_ned().position
        hold_t0 = ep.state.t_s
        assert wait_for(lambda: ep.state.t_s - hold_t0 > 2.0, 5.0)
        p1 = telemetry.position_velocity_ned().position
        assert math.dist((p0.north_m, p0.east_m, p0.down_m), (p1.north_m, p1.east_m, p1.down_m)) < 0.03
        action.land()
        assert wait_for(lambda: telemetry.landed_state() == LandedState.ON_GROUND, 8.0), ep.state
        action.disarm()                                       # on the ground: at once, before COM_DISARM_LAND
        assert not ep.armed


def test_takeoff_without_a_position_is_refused_as_px4_refuses_it(mavsdk_log):
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        action = Action(system)
        action.arm()
        ep.external_vision.last_t_s = -1e9            # external vision came once, long ago: no position
        with pytest.raises(ActionError) as err:
            action.takeoff()
        assert err.value.result == ActionResult.COMMAND_DENIED     # MAVSDK's name for TEMPORARILY_REJECTED too
        assert ep.mode_name() != "AUTO.TAKEOFF" and ep.state.landed


def test_offboard_position_ned_flies_to_the_setpoint_as_the_example_does(mavsdk_log):
    """offboard_position_ned.py: arm, the initial setpoint, start at once, then targets."""
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
        action.arm()
        offboard.set_position_ned(PositionNedYaw(0.0, HOME_EAST_M, 0.0, 90.0))
        offboard.start()
        assert offboard.is_active() and ep.mode_name() == "OFFBOARD"
        offboard.set_position_ned(PositionNedYaw(0.5, HOME_EAST_M - 0.3, -1.0, 90.0))

        def there():
            p = telemetry.position_velocity_ned().position
            return math.dist((p.north_m, p.east_m, p.down_m), (0.5, HOME_EAST_M - 0.3, -1.0)) < 0.03
        assert wait_for(there, 12.0), ep.state
        e = telemetry.attitude_euler()
        assert abs(e.yaw_deg - 90.0) < 2.0
        offboard.stop()
        assert ep.mode_name() == "AUTO.LOITER" and not ep.offboard_losses


def test_offboard_velocity_ned_holds_the_velocity_set(mavsdk_log):
    """offboard_velocity_ned.py: start on a zero velocity, then climb, then fly north."""
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
        action.arm()
        offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
        offboard.start()
        offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -0.6, 90.0))
        assert wait_for(lambda: abs(telemetry.position_velocity_ned().velocity.down_m_s + 0.6) < 0.03
                        and down_m(telemetry) < -0.5, 6.0), ep.state
        offboard.set_velocity_ned(VelocityNedYaw(0.5, 0.0, 0.0, 90.0))

        def north_at_half():
            v = telemetry.position_velocity_ned().velocity
            return abs(v.north_m_s - 0.5) < 0.03 and abs(v.east_m_s) < 0.03 and abs(v.down_m_s) < 0.03
        assert wait_for(north_at_half, 6.0), ep.state
        offboard.stop()


def test_offboard_attitude_rate_turns_at_the_rate_set(mavsdk_log):
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        telemetry, action = take_off(system, ep, 1.0)
        offboard = Offboard(system)
        hover = ep.params.mass_kg * ep.params.g_mps2 / ep.ap.nominal_thrust_max_n
        offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, hover))
        offboard.start()
        assert ep.mode_name() == "OFFBOARD" and ep.setpoint_kind == "attitude"
        # yaw rate in FRD, read back from ATTITUDE_QUATERNION's body rates: the rate loop's yaw rate
        # swings a few deg/s about the setpoint, so the mean of a second of MAVSDK's reports
        assert wait_for(lambda: abs(math.degrees(ep.state.omega_body_radps[2]) + 30.0) < 1.5, 3.0), ep.state
        rates = []
        telemetry.subscribe_attitude_angular_velocity_body(lambda r, *_: rates.append(math.degrees(r.yaw_rad_s)))
        t0 = ep.state.t_s
        assert wait_for(lambda: ep.state.t_s - t0 > 1.0 and len(rates) >= 10, 5.0), len(rates)
        assert sum(rates) / len(rates) == pytest.approx(30.0, abs=1.5), rates
        offboard.stop()


def test_params_are_read_and_set_with_px4s_types(mavsdk_log):
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        param = Param(system)
        assert param.get_param_int("COM_OBL_RC_ACT") == 4                     # INT32 in PX4
        assert param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)   # FLOAT in PX4
        with pytest.raises(ParamError) as err:
            param.get_param_float("COM_OBL_RC_ACT")
        assert err.value.result == ParamResult.WRONG_TYPE
        param.set_param_int("COM_OBL_RC_ACT", 5)
        assert ep.param_table["COM_OBL_RC_ACT"] == 5.0 and param.get_param_int("COM_OBL_RC_ACT") == 5
        everything = param.get_all_params()
        ints = {p.name: p.value for p in everything.int_params}
        floats = {p.name: p.value for p in everything.float_params}
        assert set(ints) | set(floats) == set(ep.param_table)
        assert {"COM_OBL_RC_ACT", "NAV_DLL_ACT", "COM_DL_LOSS_T", "EKF2_EV_CTRL"} <= set(ints)
        assert ints["COM_OBL_RC_ACT"] == 5 and floats["MIS_TAKEOFF_ALT"] == pytest.approx(2.5)


def test_health_home_and_landed_state_are_reported_from_the_first_reports(mavsdk_log):
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        telemetry = Telemetry(system)
        assert wait_for(lambda: telemetry.health().is_armable and telemetry.health().is_local_position_ok, 3.0)
        assert wait_for(lambda: telemetry.health().is_home_position_ok, 5.0)
        assert telemetry.landed_state() == LandedState.ON_GROUND and not telemetry.in_air()
        ep.external_vision.last_t_s = -1e9           # external vision lost: no position, not armable
        assert wait_for(lambda: not telemetry.health().is_local_position_ok, 3.0)
        assert not telemetry.health().is_armable


def test_gcs_link_loss_lands_after_com_dl_loss_t_when_nav_dll_act_says_land(mavsdk_log):
    """NAV_DLL_ACT 3 (Land) and COM_DL_LOSS_T 2 s set with the Param plugin; the script's link drops
    while the vehicle holds: LAND on the first tick COM_DL_LOSS_T after the last GCS HEARTBEAT."""
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY), relay=True) as (system, ep, relay):
        param = Param(system)
        param.set_param_int("NAV_DLL_ACT", 3)
        param.set_param_int("COM_DL_LOSS_T", 2)
        telemetry, action = take_off(system, ep, 1.0)
        relay.uplink.clear()
        assert wait_for(lambda: ep.gcs_losses, 5.0), ep.mode_name()
        (t_s, last_heartbeat_s, action_taken), = ep.gcs_losses
        assert action_taken == "land" and ep.mode_name() == "AUTO.LAND"
        assert 2.0 < t_s - last_heartbeat_s < 2.0 + TICK_MAX_S
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.LAND, 2.5), telemetry.flight_mode()


def test_gcs_link_loss_is_ignored_with_px4s_default_nav_dll_act(mavsdk_log):
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY), relay=True) as (system, ep, relay):
        Param(system).set_param_int("COM_DL_LOSS_T", 1)
        telemetry, action = take_off(system, ep, 1.0)
        relay.uplink.clear()
        assert wait_for(lambda: ep.gcs_link_lost, 3.0)
        assert ep.mode_name() == "AUTO.LOITER" and not ep.gcs_losses and ep.armed
