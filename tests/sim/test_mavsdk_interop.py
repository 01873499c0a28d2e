"""A MAVLink client nobody on the team wrote: MAVSDK (the `mavsdk` 4.x native binding, which
carries MAVSDK's C++ core in-process: there is no separate mavsdk_server or gRPC port) discovers
the software vehicle, arms it, starts offboard with attitude setpoints and reads its telemetry,
over real UDP on 127.0.0.1 with ephemeral ports.

The offboard tests follow MAVSDK's own offboard examples: arm, one ``set_attitude`` (MAVSDK then
resends it at 20 Hz), ``offboard.start()`` at once. The PX4 rules they time (COM_OF_LOSS_T,
COM_OBL_RC_ACT) are read on the vehicle's own clock, tick by tick."""

from __future__ import annotations

import math
import time

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="package mavsdk (MAVSDK-Python >= 4) cannot be imported")

# MAVSDK's server keeps its own (host) time: these run in `make test`'s realtime pass, away from the dry runs
pytestmark = pytest.mark.realtime

from mavsdk import LogLevel  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Attitude, Offboard  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

from sim.mavlink_vehicle import EndpointConfig  # noqa: E402
from tests.sim.mavsdk_support import FAST_TELEMETRY, mavsdk_with_vehicle, wait_for  # noqa: E402

# what the loss tests allow a tick of the vehicle's loop (2 ms nominal) on a loaded machine
TICK_MAX_S = 0.1
HOVER_THRUST = 0.36     # lab-deck hovers at 0.35


def arm_start_offboard_and_climb(system, ep, thrust: float = 0.45):
    """MAVSDK's offboard example flow: arm, the initial setpoint, start at once; then up to 0.3 m."""
    telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
    action.arm()
    assert wait_for(telemetry.armed, 3.0)
    offboard.set_attitude(Attitude(0.0, 0.0, 90.0, thrust))   # NED yaw 90 deg = facing east = ENU yaw 0
    offboard.start()
    assert offboard.is_active() and ep.mode_name() == "OFFBOARD"
    assert wait_for(lambda: telemetry.position_velocity_ned().position.down_m < -0.3, 5.0), ep.state
    return telemetry, action, offboard


def test_mavsdk_discovers_arms_flies_offboard_and_reads_telemetry(mavsdk_and_vehicle):
    system, ep = mavsdk_and_vehicle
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

    # as MAVSDK's offboard examples do it: the initial setpoint (MAVSDK resends it at 20 Hz), start at once
    offboard.set_attitude(Attitude(0.0, 0.0, 90.0, 0.45))   # NED yaw 90 deg = facing east = ENU yaw 0
    offboard.start()
    assert offboard.is_active()
    assert ep.mode_name() == "OFFBOARD"          # start() returned on the vehicle's ACCEPTED
    # thrust 0.45 is above hover (0.35 for lab-deck): it climbs, seen through MAVSDK's telemetry
    assert wait_for(lambda: telemetry.position_velocity_ned().position.down_m < -0.3, 5.0), ep.state
    # MAVSDK decodes PX4's custom mode from the 1 Hz HEARTBEAT
    assert wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 2.5), telemetry.flight_mode()
    # pitch 10 deg nose down in FRD: the quaternion MAVSDK reports agrees with the simulated attitude
    offboard.set_attitude(Attitude(0.0, -10.0, 90.0, HOVER_THRUST))
    def pitched():
        e = telemetry.attitude_euler()
        return abs(e.pitch_deg + 10.0) < 1.5 and abs(e.yaw_deg - 90.0) < 3.0
    assert wait_for(pitched, 3.0), telemetry.attitude_euler()
    offboard.set_attitude(Attitude(0.0, 0.0, 90.0, 0.2))
    offboard.stop()
    assert wait_for(lambda: not offboard.is_active(), 3.0)
    assert ep.mode_name() == "AUTO.LOITER" and not ep.offboard_losses    # MAVSDK's stop() asks for Hold


def test_position_velocity_ned_is_finite_from_the_first_report_after_discovery():
    """Subscribed at discovery, as MAVSDK's telemetry examples read it: every report is finite, the
    first one included, and the latest value read after it too."""
    with mavsdk_with_vehicle(EndpointConfig()) as (system, ep, _):     # `land sim-vehicle`'s rates
        telemetry = Telemetry(system)
        reports = []
        telemetry.subscribe_position_velocity_ned(lambda pv, *_: reports.append(pv))
        assert wait_for(lambda: len(reports) >= 10, 3.0), len(reports)
        got = list(reports[:10])
        latest = telemetry.position_velocity_ned()
    for pv in got + [latest]:
        values = (pv.position.north_m, pv.position.east_m, pv.position.down_m,
                  pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s)
        assert all(math.isfinite(v) for v in values), pv
    assert abs(got[0].position.east_m + 0.8) < 1e-3 and abs(got[0].position.down_m) < 1e-3


def assert_lost_on_the_tick(ep, loss_timeout_s: float, mode: str):
    """The loss was taken on the first tick at which the last setpoint was COM_OF_LOSS_T old."""
    assert len(ep.offboard_losses) == 1, ep.offboard_losses
    loss = ep.offboard_losses[0]
    assert loss.mode == mode, loss
    assert loss.t_s - loss.last_setpoint_t_s >= loss_timeout_s, loss                # not before COM_OF_LOSS_T
    assert loss.previous_tick_t_s - loss.last_setpoint_t_s < loss_timeout_s, loss   # not a tick later
    assert 0.0 < loss.t_s - loss.previous_tick_t_s < TICK_MAX_S, loss
    return loss


def test_offboard_loss_after_com_of_loss_t_lands_on_that_tick(mavsdk_log):
    """COM_OF_LOSS_T 1 s and COM_OBL_RC_ACT 4 (Land mode): the script's link drops while MAVSDK streams."""
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY), relay=True) as (system, ep, relay):
        telemetry, action, offboard = arm_start_offboard_and_climb(system, ep)
        offboard.set_attitude(Attitude(0.0, 0.0, 90.0, HOVER_THRUST))
        assert wait_for(lambda: ep.setpoint is not None and ep.setpoint_raw_thrust == pytest.approx(HOVER_THRUST), 1.0)
        relay.uplink.clear()
        assert wait_for(lambda: ep.offboard_losses, 3.0)
        assert_lost_on_the_tick(ep, 1.0, "AUTO.LAND")
        assert any("offboard signal lost, landing" in t for t in ep.statustexts)
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.LAND, 2.5), telemetry.flight_mode()


def test_offboard_loss_with_com_obl_rc_act_hold_and_com_of_loss_t_set_over_mavsdk(mavsdk_log):
    """COM_OBL_RC_ACT 5 (Hold mode); COM_OF_LOSS_T set to 0.5 s with MAVSDK's Param plugin."""
    cfg = EndpointConfig(offboard_failsafe="hold", **FAST_TELEMETRY)
    with mavsdk_with_vehicle(cfg, relay=True) as (system, ep, relay):
        Param(system).set_param_float("COM_OF_LOSS_T", 0.5)
        assert ep.param_table["COM_OF_LOSS_T"] == pytest.approx(0.5) and ep.param_table["COM_OBL_RC_ACT"] == 5.0
        telemetry, action, offboard = arm_start_offboard_and_climb(system, ep)
        offboard.set_attitude(Attitude(0.0, 0.0, 90.0, HOVER_THRUST))
        relay.uplink.clear()
        assert wait_for(lambda: ep.offboard_losses, 3.0)
        assert_lost_on_the_tick(ep, 0.5, "AUTO.LOITER")
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, 2.5), telemetry.flight_mode()
        assert not ep.state.landed and any("offboard signal lost, holding" in t for t in ep.statustexts)


def test_offboard_signal_regained_flies_offboard_again(mavsdk_log):
    """The intended mode stays OFFBOARD under the loss action: the next setpoint takes it back."""
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY), relay=True) as (system, ep, relay):
        telemetry, action, offboard = arm_start_offboard_and_climb(system, ep)
        offboard.set_attitude(Attitude(0.0, 0.0, 90.0, HOVER_THRUST))
        relay.uplink.clear()
        assert wait_for(lambda: ep.mode_name() == "AUTO.LAND", 3.0), ep.mode_name()
        n_before = ep.setpoints_received
        relay.uplink.set()
        assert wait_for(lambda: ep.mode_name() == "OFFBOARD", 1.0), ep.mode_name()
        assert ep.setpoints_received > n_before and ep.armed
        assert any(t.startswith("Offboard signal regained") for t in ep.statustexts)
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 2.5), telemetry.flight_mode()


def test_mavsdk_has_no_complaints_about_the_vehicle(mavsdk_and_vehicle, mavsdk_log):
    """Connected for a while, MAVSDK logs no warning or error about what the vehicle sends or answers."""
    system, ep = mavsdk_and_vehicle
    telemetry = Telemetry(system)
    Action(system)
    telemetry.position_velocity_ned()
    time.sleep(2.5)
    assert any("Discovered component" in msg for _, msg in mavsdk_log)   # the log is really captured
    bad = [msg for level, msg in mavsdk_log if level >= LogLevel.WARN]
    assert not bad, bad
