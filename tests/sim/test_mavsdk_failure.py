"""Faults injected into `land sim-vehicle` with MAVSDK's Failure plugin, as PX4 SITL takes them
(MAV_CMD_INJECT_FAILURE, SYS_FAILURE_EN): a motor that stops, external vision (mocap) lost, the
MAVLink signal lost. Every wait is bounded; times are read on the vehicle's own clock."""

from __future__ import annotations

import math
import threading
import time

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="package mavsdk (MAVSDK-Python >= 4) cannot be imported")

# MAVSDK's server keeps its own (host) time: these run in `make test`'s realtime pass, away from the dry runs
pytestmark = pytest.mark.realtime

from mavsdk.plugins.failure import Failure, FailureError, FailureResult, FailureType, FailureUnit  # noqa: E402
from mavsdk.plugins.mocap import AngleBody, Covariance, Mocap, PositionBody, VisionPositionEstimate  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

from sim.mavlink_vehicle import EndpointConfig  # noqa: E402
from tests.sim.mavsdk_support import FAST_TELEMETRY, mavsdk_with_vehicle, wait_for  # noqa: E402
from tests.sim.test_mavsdk_flows import TICK_MAX_S, down_m, take_off  # noqa: E402


def test_injection_is_refused_while_sys_failure_en_is_0(mavsdk_log):
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        with pytest.raises(FailureError) as err:
            Failure(system).inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
        assert err.value.result in (FailureResult.DENIED, FailureResult.DISABLED), err.value.result
        assert not ep.failed_motors


def test_a_motor_stopped_in_the_hover_brings_the_vehicle_down(mavsdk_log):
    with mavsdk_with_vehicle(EndpointConfig(failure_injection=True, **FAST_TELEMETRY)) as (system, ep, _):
        telemetry, action = take_off(system, ep, 1.5)
        Failure(system).inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
        assert ep.failed_motors == {0}
        t0 = ep.state.t_s
        assert any(t == "Failure injected: motor 1 off" for t in ep.statustexts)
        # three rotors of a quadrotor cannot hold it: it loses height and attitude
        assert wait_for(lambda: down_m(telemetry) > -1.0 or ep.state.landed, 4.0), ep.state
        assert ep.state.t_s - t0 < 2.0


def test_external_vision_injected_off_loses_the_position_after_ekf2_noaid_tout(mavsdk_log):
    cfg = EndpointConfig(failure_injection=True, ev_noaid_timeout_s=1.0, **FAST_TELEMETRY)
    with mavsdk_with_vehicle(cfg) as (system, ep, _):
        telemetry, mocap = Telemetry(system), Mocap(system)
        stop = threading.Event()

        def stream():                         # mocap as a companion script sends it, 30 Hz
            for _ in range(30 * 30):
                if stop.is_set():
                    return
                mocap.set_vision_position_estimate(VisionPositionEstimate(
                    int(time.monotonic() * 1e6), PositionBody(0.0, -0.8, 0.0), AngleBody(0.0, 0.0, 1.5708),
                    Covariance([math.nan]), 0))
                time.sleep(1 / 30)
        th = threading.Thread(target=stream, daemon=True)
        th.start()
        try:
            assert wait_for(lambda: ep.external_vision.count > 10, 3.0)
            assert wait_for(lambda: telemetry.health().is_local_position_ok, 3.0)
            Failure(system).inject(FailureUnit.SENSOR_VIO, FailureType.OFF, 0)
            n = ep.external_vision.count
            t_off = ep.external_vision.last_t_s
            assert wait_for(lambda: not ep.position_valid(ep.previous_tick_s), 3.0)
            # no vision taken after the injection, and the position went EKF2_NOAID_TOUT after the last one
            assert ep.external_vision.count == n and ep.external_vision.last_t_s == t_off
            assert 1.0 < ep.previous_tick_s - t_off < 1.0 + TICK_MAX_S
            assert wait_for(lambda: not telemetry.health().is_local_position_ok, 3.0)
            Failure(system).inject(FailureUnit.SENSOR_VIO, FailureType.OK, 0)
            assert wait_for(lambda: telemetry.health().is_local_position_ok, 3.0)
        finally:
            stop.set()
            th.join(2.0)


def test_the_mavlink_signal_injected_off_goes_silent_and_nav_dll_act_lands(mavsdk_log):
    cfg = EndpointConfig(failure_injection=True, **FAST_TELEMETRY)
    with mavsdk_with_vehicle(cfg) as (system, ep, _):
        param = Param(system)
        param.set_param_int("NAV_DLL_ACT", 3)
        param.set_param_int("COM_DL_LOSS_T", 2)
        telemetry, action = take_off(system, ep, 1.0)
        Failure(system).inject(FailureUnit.SYSTEM_MAVLINK_SIGNAL, FailureType.OFF, 0)
        assert wait_for(lambda: ep.link_gate.cut, 1.0)     # set by the vehicle's thread just after its ACK
        # MAVSDK hears nothing more and says so; the vehicle hears nothing either and lands
        assert wait_for(lambda: not system.is_connected(), 8.0)
        assert wait_for(lambda: ep.gcs_losses, 5.0), ep.mode_name()
        (t_s, last_heartbeat_s, taken), = ep.gcs_losses
        assert taken == "land" and ep.mode_name() == "AUTO.LAND"
        assert 2.0 < t_s - last_heartbeat_s < 2.0 + TICK_MAX_S
        Failure(system).inject(FailureUnit.SYSTEM_MAVLINK_SIGNAL, FailureType.OK, 0)  # gets through: clears it
        assert wait_for(system.is_connected, 5.0)
        assert wait_for(lambda: not ep.link_gate.cut, 1.0)
