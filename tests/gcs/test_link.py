"""gcs.link.VehicleLink against the software vehicle over real UDP on 127.0.0.1 (ephemeral ports)."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

import frames
import timebase
from tests.conftest import vehicle_thread
from gcs.link import (LinkError, M, VehicleLink, decode_param_value, encode_param_value, load_signing_key,
                      parse_link_url, px4_mode_name)
from sim.mavlink_vehicle import APM_MODES, EndpointConfig

KEY = bytes(range(32))


# every test on a lockstep clock: the vehicle thread and the test's waits move with it, so the
# timing the tests assert (a stream 1.3 s long, a mode switch within 4 s) holds on a busy host
pytestmark = pytest.mark.usefixtures("lockstep")

@contextlib.contextmanager
def running_vehicle(config: EndpointConfig = EndpointConfig(), *, signing_key=None, patch=None, on_message=None):
    """A VehicleLink on udpin:127.0.0.1:0 and the software vehicle (a thread) sending to it.

    ``patch(ep)`` runs in the vehicle's thread before its loop starts (to make it misbehave)."""
    link = VehicleLink("udpin:127.0.0.1:0", signing_key=signing_key, on_message=on_message)
    try:
        with vehicle_thread(link.local_port, config, patch) as ep:
            yield link, ep
    finally:
        link.close()


FAST = dict(attitude_quaternion_hz=20.0, local_position_ned_hz=20.0)


@pytest.fixture()
def px4():
    with running_vehicle(EndpointConfig(**FAST)) as (link, ep):
        link.wait_heartbeat(5.0)
        yield link, ep


@pytest.fixture()
def apm():
    with running_vehicle(EndpointConfig(flavour="ardupilot", **FAST)) as (link, ep):
        link.wait_heartbeat(5.0)
        yield link, ep


def pump(link, seconds, every=None, period_s=0.01):
    """Poll (and call ``every()``) for ``seconds``, bounded in iterations."""
    end = timebase.monotonic() + seconds
    for _ in range(int(seconds / period_s) * 3 + 10):
        if timebase.monotonic() >= end:
            break
        link.poll()
        if every is not None:
            every()
        timebase.sleep(period_s)


def level_setpoint(link, thrust=0.3):
    q = frames.q_enu_flu_to_q_ned_frd(frames.euler_to_quat((0.0, 0.0, 0.0)))
    link.send_attitude_target(q, np.zeros(3), thrust, rate_mode=False, time_boot_ms=0)


# ---------------------------------------------------------------- without a vehicle

@pytest.mark.parametrize("url", ["", "udp:127.0.0.1:14550", "udpin:127.0.0.1", "udpout:127.0.0.1:0",
                                 "tcp::5760", "udpin:127.0.0.1:70000", "serial:/dev/ttyACM0", "14550", None])
def test_bad_url_is_a_one_line_link_error(url):
    with pytest.raises(LinkError) as e:
        VehicleLink(url)
    msg = str(e.value)
    assert "\n" not in msg and repr(url) in msg and "expected" in msg


def test_url_forms():
    assert parse_link_url("udpin:0.0.0.0:14550") == ("udpin", "udpin:0.0.0.0:14550")
    assert parse_link_url("udpout:192.168.1.5:14555")[0] == "udpout"
    assert parse_link_url("tcp:127.0.0.1:5760")[0] == "tcp"
    assert parse_link_url("/dev/ttyACM0") == ("serial", "/dev/ttyACM0")
    assert parse_link_url("COM3")[0] == "serial"
    with pytest.raises(LinkError, match="baud"):
        VehicleLink("/dev/ttyACM0", baud=0)


def test_serial_device_that_does_not_exist_is_a_link_error():
    with pytest.raises(LinkError) as e:
        VehicleLink("/dev/ttyDOESNOTEXIST0", baud=921600)
    assert "/dev/ttyDOESNOTEXIST0" in str(e.value) and "\n" not in str(e.value)


def test_load_signing_key(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    assert load_signing_key(raw) == KEY
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex().upper() + "\n")
    assert load_signing_key(hexf) == KEY
    for name, data in [("short", b"abc"), ("badhex", b"zz" * 32), ("long", b"0" * 65)]:
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(LinkError) as e:
            load_signing_key(p)
        assert "32 raw bytes or 64 hex" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(LinkError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")
    with pytest.raises(LinkError, match="32 bytes"):
        VehicleLink("udpin:127.0.0.1:0", signing_key=b"short")


def test_px4_integer_params_are_bytewise():
    # PX4 sends INT32 4 as the float whose bytes are 04 00 00 00; ArduPilot casts
    wire = encode_param_value("px4", 4, M.MAV_PARAM_TYPE_INT32)
    assert 0.0 < wire < 1e-40
    assert decode_param_value("px4", wire, M.MAV_PARAM_TYPE_INT32) == 4.0
    assert decode_param_value("px4", encode_param_value("px4", -1, M.MAV_PARAM_TYPE_INT32),
                              M.MAV_PARAM_TYPE_INT32) == -1.0
    assert decode_param_value("px4", 0.5, M.MAV_PARAM_TYPE_REAL32) == 0.5
    assert decode_param_value("ardupilot", 8.0, M.MAV_PARAM_TYPE_INT16) == 8.0


def test_px4_mode_names():
    assert px4_mode_name(6 << 16) == "OFFBOARD"
    assert px4_mode_name((4 << 16) | (6 << 24)) == "AUTO.LAND"
    assert px4_mode_name((4 << 16) | (3 << 24)) == "AUTO.LOITER"


def test_nan_setpoint_is_refused_and_nothing_is_sent():
    with VehicleLink("udpin:127.0.0.1:0") as link:
        q = [1.0, 0.0, 0.0, 0.0]
        for args in [(q, [0.0, np.nan, 0.0], 0.5), (q, [0.0, 0.0, 0.0], np.nan), ([np.nan, 0, 0, 0], [0, 0, 0], 0.5),
                     ([0.0, 0.0, 0.0, 0.0], [0, 0, 0], 0.5), (q, [0.0, np.inf, 0.0], 0.5)]:
            with pytest.raises(ValueError):
                link.send_attitude_target(*args, rate_mode=False, time_boot_ms=0)
        with pytest.raises(ValueError):
            link.send_attitude_target(None, [np.nan, 0, 0], 0.5, rate_mode=True, time_boot_ms=0)
        with pytest.raises(ValueError):
            link.send_odometry(0, [np.nan, 0, 0], q)
        assert link.telemetry.tx_counts.get("SET_ATTITUDE_TARGET", 0) == 0
        assert link.telemetry.tx_counts.get("ODOMETRY", 0) == 0
        assert link.telemetry.autopilot is None and link.telemetry.heartbeat_age_s == float("inf")


def test_mode_commands_need_a_heartbeat_first():
    with VehicleLink("udpin:127.0.0.1:0") as link:
        with pytest.raises(LinkError, match="autopilot unknown"):
            link.request_mode("offboard")
        with pytest.raises(LinkError, match="no HEARTBEAT"):
            link.wait_heartbeat(0.2)


# ---------------------------------------------------------------- against the software vehicle

def test_px4_detected_and_telemetry_in_ned(px4):
    link, ep = px4
    pump(link, 0.6)
    t = link.telemetry
    assert t.autopilot == "px4" and t.system_id == 1 and t.component_id == 1
    assert t.mode == "AUTO.LOITER" and not t.armed
    assert t.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert t.heartbeat_age_s < 1.5 and t.heartbeats >= 1
    assert t.landed_state == "on_ground"
    # lab-deck start (-0.8, 0, 1.5) ENU: on the ground below it, so NED (0, -0.8, 0)
    assert t.p_ned_m == pytest.approx((0.0, -0.8, 0.0), abs=1e-5)
    assert t.v_ned_mps == pytest.approx((0.0, 0.0, 0.0), abs=1e-5)
    R = frames.quat_to_matrix(t.q_ned_frd)
    assert frames.rotation_angle_between(R, frames.R_enu_flu_to_R_ned_frd(np.eye(3))) < 1e-5
    assert t.battery_voltage_v == pytest.approx(16.0)
    assert t.rx_counts["HEARTBEAT"] >= 1 and t.rx_counts["LOCAL_POSITION_NED"] >= 5
    assert t.tx_counts["HEARTBEAT"] >= 1
    assert t.rx_bad == 0
    with pytest.raises(Exception):
        t.armed = True                  # a frozen snapshot


def test_ardupilot_detected(apm):
    link, ep = apm
    t = link.telemetry
    assert t.autopilot == "ardupilot" and t.mode == "STABILIZE"
    link.set_mode("offboard", 4.0)
    assert link.telemetry.mode == "GUIDED_NOGPS" and ep.custom_mode == APM_MODES["GUIDED_NOGPS"]
    link.set_mode("hold", 4.0)
    assert link.telemetry.mode == "LOITER"
    link.set_mode("land", 4.0)
    assert link.telemetry.mode == "LAND" and link.in_mode("land")


def test_arm_and_disarm_confirmed_from_heartbeat(px4):
    link, ep = px4
    t = link.arm(5.0)
    assert t.armed and ep.armed
    assert t.acks[400][0] == M.MAV_RESULT_ACCEPTED
    t = link.disarm(timeout_s=5.0)
    assert not t.armed and not ep.armed
    t = link.arm(5.0, force=True)
    assert t.armed and "Armed (forced)" in ep.statustexts
    link.disarm(force=True, timeout_s=5.0)
    assert any(s.text == "Disarmed (forced)" for s in link.telemetry.statustexts)


def test_mode_switch_confirmed_from_heartbeat(px4):
    link, ep = px4
    link.set_mode("land", 4.0)
    assert link.telemetry.mode == "AUTO.LAND" and ep.mode_name() == "AUTO.LAND"
    link.set_mode("hold", 4.0)
    assert link.telemetry.mode == "AUTO.LOITER"


def test_ack_without_switching_is_not_taken_for_a_switch():
    """A vehicle that ACKs DO_SET_MODE ACCEPTED but stays in its mode: set_mode must not believe the ACK."""
    def ack_but_stay(ep):
        def _set_mode(custom, now_s, command):
            if command is not None:
                ep._ack(command, M.MAV_RESULT_ACCEPTED)
        ep._set_mode = _set_mode

    with running_vehicle(EndpointConfig(**FAST), patch=ack_but_stay) as (link, ep):
        link.wait_heartbeat(5.0)
        with pytest.raises(LinkError) as e:
            link.set_mode("land", 2.5)
        msg = str(e.value)
        assert "DO_SET_MODE AUTO.LAND" in msg and "ACCEPTED" in msg and "AUTO.LOITER" in msg and "\n" not in msg
        assert link.telemetry.acks[176][0] == M.MAV_RESULT_ACCEPTED
        assert ep.mode_name() == "AUTO.LOITER"


def test_offboard_rejected_without_stream_then_entered_after_streaming(px4):
    link, ep = px4
    link.arm(5.0)
    with pytest.raises(LinkError) as e:
        link.set_mode("offboard", 3.0)
    assert "TEMPORARILY_REJECTED" in str(e.value) and "OFFBOARD" in str(e.value)
    # stream setpoints at ~50 Hz (thrust below hover: it stays on the ground) for 1.3 s, then switch
    pump(link, 1.3, every=lambda: level_setpoint(link), period_s=0.02)
    assert ep.stream_ok(timebase.monotonic())
    t = link.set_mode("offboard", 4.0, while_waiting=lambda: level_setpoint(link))
    assert t.mode == "OFFBOARD" and link.in_mode("offboard") and ep.in_offboard()
    # non-blocking variants as the loop uses them
    link.request_mode("land")
    pump(link, 2.5, every=lambda: None)
    assert link.in_mode("land")
    link.request_disarm(force=True)
    pump(link, 1.5)
    assert not link.telemetry.armed


def test_attitude_target_masks_and_thrust_clip(px4):
    link, ep = px4
    q = frames.q_enu_flu_to_q_ned_frd(frames.euler_to_quat((0.1, -0.05, 0.3)))
    link.send_attitude_target(q, [0.1, 0.2, 0.3], 1.7, rate_mode=False, time_boot_ms=1234)
    pump(link, 0.2)
    sp = ep.setpoint
    assert sp is not None and sp.q_world_body is not None
    assert frames.rotation_angle_between(frames.quat_to_matrix(sp.q_world_body),
                                         frames.euler_to_matrix((0.1, -0.05, 0.3))) < 1e-5
    assert sp.body_rate_radps == pytest.approx(frames.frd_to_flu([0.1, 0.2, 0.3]), abs=1e-6)
    assert ep.setpoint_raw_thrust == 1.0
    link.send_attitude_target(None, [0.5, 0.0, -0.2], -0.3, rate_mode=True, time_boot_ms=1244)
    pump(link, 0.2)
    assert ep.setpoint.q_world_body is None                        # attitude ignored: rate mode
    assert ep.setpoint.body_rate_radps == pytest.approx([0.5, 0.0, 0.2], abs=1e-6)   # FRD -> FLU
    assert ep.setpoint_raw_thrust == 0.0


def test_odometry_reaches_the_vehicle(px4):
    link, ep = px4
    q = frames.q_enu_flu_to_q_ned_frd(frames.euler_to_quat((0.0, 0.0, 0.5)))
    for k in range(5):
        link.send_odometry(1_000_000 + 20_000 * k, [0.1, -0.8, -0.02], q, v_ned_mps=[0.0, 0.1, 0.0])
    link.send_odometry(2_000_000, [0.2, -0.7, -0.03], q)
    pump(link, 0.3)
    ev = ep.external_vision
    assert ev.count == 6 and ev.last_msg == "ODOMETRY"
    assert ev.last_position_ned_m == pytest.approx((0.2, -0.7, -0.03), abs=1e-6)


def test_read_and_set_params(px4):
    link, ep = px4
    got = link.read_params(["COM_OF_LOSS_T", "COM_OBL_RC_ACT", "NO_SUCH_PARAM"], timeout_s=1.5)
    assert got == {"COM_OF_LOSS_T": pytest.approx(1.0), "COM_OBL_RC_ACT": 4.0}
    assert link.set_param("COM_OF_LOSS_T", 0.5) == pytest.approx(0.5)
    assert ep.param_table["COM_OF_LOSS_T"] == pytest.approx(0.5)
    with pytest.raises(LinkError, match="NO_SUCH_PARAM"):
        link.set_param("NO_SUCH_PARAM", 1.0, timeout_s=1.0)


def test_message_intervals(px4):
    link, ep = px4
    link.request_message_intervals({"EXTENDED_SYS_STATE": 50.0, "ATTITUDE": 0})
    assert ep.streams["EXTENDED_SYS_STATE"].period_s == pytest.approx(0.02)
    assert ep.streams["ATTITUDE"].period_s == float("inf")
    with pytest.raises(LinkError, match="unknown message"):
        link.request_message_intervals({"NOT_A_MESSAGE": 10})


def test_tlog_callback_sees_rx_and_tx():
    seen = []
    with running_vehicle(EndpointConfig(**FAST), on_message=lambda d, m, t: seen.append((d, m.get_type(), t))) \
            as (link, ep):
        link.wait_heartbeat(5.0)
        level_setpoint(link)
        pump(link, 0.3)
    rx = [s for s in seen if s[0] == "rx"]
    tx = [s for s in seen if s[0] == "tx"]
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"} <= {s[1] for s in rx}
    assert {"HEARTBEAT", "SET_ATTITUDE_TARGET"} <= {s[1] for s in tx}
    assert all(isinstance(s[2], int) for s in seen)
    assert [s[2] for s in rx] == sorted(s[2] for s in rx)          # stamped on the monotonic clock
    assert len(rx) == link.telemetry.rx_total and len(tx) == link.telemetry.tx_total


def test_signed_link_flows_both_ways():
    with running_vehicle(EndpointConfig(signing_key=KEY, **FAST), signing_key=KEY) as (link, ep):
        link.wait_heartbeat(5.0)
        link.arm(5.0)
        assert ep.armed
        link.disarm(timeout_s=5.0)
        assert link.telemetry.rx_bad == 0
        assert ep.conn.mav.signing.goodsig_count > 0 and ep.conn.mav.signing.reject_count == 0


def test_unsigned_gcs_is_ignored_by_a_signing_vehicle():
    with running_vehicle(EndpointConfig(signing_key=KEY, **FAST)) as (link, ep):
        link.wait_heartbeat(5.0)       # signed telemetry is readable without the key ...
        with pytest.raises(LinkError, match="no COMMAND_ACK"):
            link.arm(2.5)               # ... but commands without a signature are refused
        assert not ep.armed
        assert ep.conn.mav.total_receive_errors > 0   # its messages came out as BAD_DATA ("Invalid signature")


def test_wrong_key_both_ways_is_refused():
    with running_vehicle(EndpointConfig(signing_key=KEY, **FAST), signing_key=bytes(32)) as (link, ep):
        with pytest.raises(LinkError, match="no HEARTBEAT"):
            link.wait_heartbeat(1.5)
        assert link.telemetry.rx_rejected_signature > 0
        assert not ep.armed
