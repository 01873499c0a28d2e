"""gcs.preflight: the parameter rules (pure) and run_preflight against the software vehicle over UDP."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.preflight import (PreflightExpect, check_battery, check_estimator, check_link, check_vehicle_params, run_preflight,
                           stream_bytes_per_s)
from sim.mavlink_vehicle import EndpointConfig
from tests.gcs.test_link import FAST, running_vehicle


GOOD_PX4 = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 4, "EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3, "EKF2_EV_DELAY": 10.0,
            "GF_ACTION": 2, "GF_MAX_HOR_DIST": 8.0, "GF_MAX_VER_DIST": 4.0}
GOOD_APM = {"GUID_OPTIONS": 8, "EK3_SRC1_POSXY": 6, "EK3_SRC1_POSZ": 6, "EK3_SRC1_YAW": 6, "VISO_TYPE": 1,
            "VISO_DELAY_MS": 10.0, "FENCE_ENABLE": 1}
DROP = object()


def _with(base, **changes):
    d = dict(base)
    for k, v in changes.items():
        if v is DROP:
            d.pop(k)
        else:
            d[k] = v
    return d


def test_px4_good_params_pass():
    assert check_vehicle_params("px4", GOOD_PX4) == []
    assert check_vehicle_params("px4", _with(GOOD_PX4, COM_OF_LOSS_T=0.6, COM_OBL_RC_ACT=5.0, COM_OBL_ACT=1,
                                             EKF2_EV_CTRL=15, GF_ACTION=5, EKF2_EV_DELAY=50.0)) == []


@pytest.mark.parametrize("changes, name, found", [
    ({"COM_OF_LOSS_T": 5.0}, "COM_OF_LOSS_T", "found 5 s"),
    ({"COM_OF_LOSS_T": float("nan")}, "COM_OF_LOSS_T", "found nan"),
    ({"COM_OF_LOSS_T": 0.3}, "COM_OF_LOSS_T", "found 0.3 s"),    # before the ground station sees the link gone
    ({"COM_OF_LOSS_T": DROP}, "COM_OF_LOSS_T", "not read"),
    ({"COM_OBL_RC_ACT": 0}, "COM_OBL_RC_ACT", "found 0 (Position mode)"),
    ({"COM_OBL_RC_ACT": -1}, "COM_OBL_RC_ACT", "found -1 (Disabled)"),
    ({"COM_OBL_RC_ACT": 3}, "COM_OBL_RC_ACT", "found 3 (Return mode)"),
    ({"COM_OBL_RC_ACT": DROP}, "COM_OBL_RC_ACT", "not read"),
    ({"COM_OBL_ACT": -1}, "COM_OBL_ACT", "found -1 (Disabled)"),
    ({"EKF2_EV_CTRL": 0}, "EKF2_EV_CTRL", "found 0"),
    ({"EKF2_EV_CTRL": 3}, "EKF2_EV_CTRL", "found 3"),           # position without yaw
    ({"EKF2_EV_CTRL": 9}, "EKF2_EV_CTRL", "found 9"),           # no vertical position
    ({"EKF2_EV_CTRL": DROP}, "EKF2_EV_CTRL", "not read"),
    ({"EKF2_HGT_REF": 0}, "EKF2_HGT_REF", "found 0 (Barometric pressure)"),
    ({"EKF2_HGT_REF": 1}, "EKF2_HGT_REF", "found 1 (GPS)"),
    ({"EKF2_HGT_REF": DROP}, "EKF2_HGT_REF", "not read"),
    ({"EKF2_EV_DELAY": 0.0}, "EKF2_EV_DELAY", "found 0.0 ms"),   # PX4's default: every pose taken as fresh
    ({"EKF2_EV_DELAY": 175.0}, "EKF2_EV_DELAY", "found 175.0 ms"),
    ({"EKF2_EV_DELAY": DROP}, "EKF2_EV_DELAY", "not read"),
    ({"GF_ACTION": 0}, "GF_ACTION", "found 0 (None)"),
    ({"GF_ACTION": 1}, "GF_ACTION", "found 1 (Warning)"),
    ({"GF_ACTION": 4}, "GF_ACTION", "found 4 (Terminate)"),
    ({"GF_ACTION": DROP}, "GF_ACTION", "not read"),
    ({"GF_MAX_HOR_DIST": 0.0}, "GF_MAX_HOR_DIST", "found 0.0 m"),   # 0: no fence
    ({"GF_MAX_HOR_DIST": 50.0}, "GF_MAX_HOR_DIST", "found 50.0 m"),
    ({"GF_MAX_VER_DIST": -1.0}, "GF_MAX_VER_DIST", "found -1.0 m"),
    ({"GF_MAX_VER_DIST": DROP}, "GF_MAX_VER_DIST", "not read"),
])
def test_px4_bad_params_named_found_and_expected(changes, name, found):
    problems = check_vehicle_params("px4", _with(GOOD_PX4, **changes))
    assert len(problems) == 1, problems
    p = problems[0]
    assert p.startswith(name + ":") and found in p and "expected" in p and "\n" not in p


def test_the_expected_delay_and_fence_come_from_the_lab():
    lab = PreflightExpect(ev_delay_ms=(20.0, 30.0), fence_horizontal_max_m=5.0)
    (p,) = check_vehicle_params("px4", _with(GOOD_PX4, GF_MAX_HOR_DIST=4.0), lab)   # 10 ms: fine by default, not here
    assert p.startswith("EKF2_EV_DELAY: found 10.0 ms, expected 20 to 30 ms")
    (p,) = check_vehicle_params("px4", _with(GOOD_PX4, EKF2_EV_DELAY=25.0, GF_MAX_HOR_DIST=6.0), lab)
    assert p.startswith("GF_MAX_HOR_DIST: found 6.0 m") and "at most 5 m" in p
    for bad in (dict(ev_delay_ms=(30.0, 20.0)), dict(battery_floor_pct=120.0), dict(fence_vertical_max_m=0.0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            PreflightExpect(**bad)


@pytest.mark.parametrize("changes, name, found", [
    ({"GUID_OPTIONS": 0}, "GUID_OPTIONS", "found 0"),
    ({"EK3_SRC1_POSXY": 3}, "EK3_SRC1_POSXY", "found 3 (GPS)"),
    ({"EK3_SRC1_POSZ": 1}, "EK3_SRC1_POSZ", "found 1 (Baro)"),
    ({"EK3_SRC1_YAW": 1}, "EK3_SRC1_YAW", "found 1 (Baro)"),
    ({"EK3_SRC1_YAW": DROP}, "EK3_SRC1_YAW", "not read"),
    ({"VISO_TYPE": 0}, "VISO_TYPE", "found 0 (None)"),
    ({"VISO_DELAY_MS": 0.0}, "VISO_DELAY_MS", "found 0.0 ms"),
    ({"FENCE_ENABLE": 0}, "FENCE_ENABLE", "found 0"),
    ({"FENCE_ENABLE": DROP}, "FENCE_ENABLE", "not read"),
])
def test_ardupilot_bad_params_named_found_and_expected(changes, name, found):
    assert check_vehicle_params("ardupilot", GOOD_APM) == []
    problems = check_vehicle_params("ardupilot", _with(GOOD_APM, **changes))
    assert len(problems) == 1, problems
    assert problems[0].startswith(name + ":") and found in problems[0] and "expected" in problems[0]


def test_ardupilot_guid_options_thrust_bit_and_unknown_autopilot():
    assert check_vehicle_params("ardupilot", _with(GOOD_APM, GUID_OPTIONS=8 | 1 | 64)) == []
    for v in (7, 16):
        (p,) = check_vehicle_params("ardupilot", _with(GOOD_APM, GUID_OPTIONS=v))
        assert p.startswith("GUID_OPTIONS:") and f"found {v}" in p and "bit 3" in p
    (p,) = check_vehicle_params("ardupilot", _with(GOOD_APM, GUID_OPTIONS=DROP))
    assert "not read" in p
    (p,) = check_vehicle_params("betaflight", {})
    assert p.startswith("autopilot:")


def test_the_battery_floor():
    assert check_battery(80.0) == [] and check_battery(60.0) == []
    (p,) = check_battery(59.0)
    assert p == "battery: found 59 %, expected at least 60 %"
    (p,) = check_battery(None)
    assert p.startswith("battery: remaining charge not reported")
    assert check_battery(40.0, PreflightExpect(battery_floor_pct=30.0)) == []


def _pose(yaw_deg, p=(0.5, -0.2, 0.1)):
    """A level body at ``p`` (world ENU) headed ``yaw_deg`` (from world x towards y), as mocap and as
    the autopilot reports it (world NED, q_ned_frd)."""
    import frames
    q = frames.euler_to_quat([0.0, 0.0, math.radians(yaw_deg)])
    return np.array(p), q, frames.enu_to_ned(np.array(p)), frames.q_enu_flu_to_q_ned_frd(q)


def test_the_estimator_against_mocap():
    p, q, p_ned, q_ned = _pose(30.0)
    assert check_estimator(p_ned, q_ned, p, q) == []
    # 4 cm and 4 deg off: within 5 cm and 5 deg
    _, _, p2, q2 = _pose(34.0, p=(0.54, -0.2, 0.1))
    assert check_estimator(p2, q2, p, q) == []
    # the autopilot's heading 90 deg off (mocap's y axis taken for x): refused on the heading only
    _, _, _, q3 = _pose(120.0)
    (e,) = check_estimator(p_ned, q3, p, q)
    assert e.startswith("estimator: heading 90.0 deg from mocap's, expected within 5 deg")
    # the autopilot's position with the axes of mocap's NED taken for ENU: refused on the position
    (e,) = check_estimator(p, q_ned, p, q)
    assert e.startswith("estimator: position") and "expected within 0.05 m" in e
    (e,) = check_estimator(None, None, p, q)
    assert e.startswith("estimator: no LOCAL_POSITION_NED")
    # headings wrap: 179 against -179 deg is 2 deg apart
    _, _, _, q4 = _pose(179.0)
    p5, q5, _, _ = _pose(-179.0)
    assert check_estimator(p_ned, q4, p5, q5) == []


def test_preflight_passes_on_the_default_px4_vehicle():
    with running_vehicle(EndpointConfig(**FAST)) as (link, ep):
        r = run_preflight(link, timeout_s=6.0)
    assert r.ok, r.summary()
    assert r.autopilot == "px4" and r.system_id == 1 and r.mode == "AUTO.LOITER" and not r.armed
    assert r.params == {k: pytest.approx(v) for k, v in GOOD_PX4.items()}
    assert r.summary().startswith("preflight OK")


def test_preflight_refuses_a_px4_vehicle_configured_wrong():
    with running_vehicle(EndpointConfig(**FAST)) as (link, ep):
        link.wait_heartbeat(5.0)
        link.set_param("COM_OBL_RC_ACT", 0)          # Position mode: no RC in the lab, so no pilot
        link.set_param("COM_OF_LOSS_T", 3.0)
        r = run_preflight(link, timeout_s=6.0)
    assert not r.ok
    assert len(r.problems) == 2
    assert any(p.startswith("COM_OBL_RC_ACT: found 0 (Position mode)") for p in r.problems)
    assert any(p.startswith("COM_OF_LOSS_T: found 3 s") for p in r.problems)
    assert r.summary().startswith("preflight refused") and "\n" not in r.summary()


def test_preflight_refuses_the_estimator_and_fence_set_wrong_and_a_low_battery():
    with running_vehicle(EndpointConfig(battery_remaining_pct=40, **FAST)) as (link, ep):
        link.wait_heartbeat(5.0)
        link.set_param("EKF2_HGT_REF", 0)             # the baro: the height drifts off the deck's
        link.set_param("EKF2_EV_DELAY", 0)            # PX4's default
        link.set_param("GF_ACTION", 0)                # no geofence action
        r = run_preflight(link, timeout_s=6.0)
    assert not r.ok
    assert sorted(p.split(":")[0] for p in r.problems) == ["EKF2_EV_DELAY", "EKF2_HGT_REF", "GF_ACTION", "battery"]
    assert "battery: found 40 %, expected at least 60 %" in r.problems
    assert any(p.startswith("EKF2_HGT_REF: found 0 (Barometric pressure), expected 3 (Vision)") for p in r.problems)
    assert "\n" not in r.summary()


def test_preflight_ardupilot_default_passes_and_wrong_guid_options_is_refused():
    with running_vehicle(EndpointConfig(flavour="ardupilot", **FAST)) as (link, ep):
        r = run_preflight(link, timeout_s=6.0)
        assert r.ok and r.autopilot == "ardupilot" and r.params == {k: pytest.approx(v) for k, v in GOOD_APM.items()}, r.summary()
        link.set_param("GUID_OPTIONS", 0)
        r = run_preflight(link, timeout_s=6.0)
    assert not r.ok and len(r.problems) == 1 and r.problems[0].startswith("GUID_OPTIONS: found 0")


def test_preflight_without_a_vehicle_reports_instead_of_raising():
    from gcs.link import VehicleLink
    with VehicleLink("udpin:127.0.0.1:0") as link:
        r = run_preflight(link, timeout_s=0.5)
    assert not r.ok and r.autopilot is None and "no HEARTBEAT" in r.problems[0]


def test_the_stream_budget_is_the_frames_it_sends():
    # MAVLink 2 frames at full length: SET_ATTITUDE_TARGET 39 + 12 bytes, ODOMETRY 233 + 12 (+13 signed)
    assert stream_bytes_per_s(100.0, 50.0, False) == pytest.approx(100 * 51 + 50 * 245)
    assert stream_bytes_per_s(100.0, 50.0, True) == pytest.approx(100 * 64 + 50 * 258)


@pytest.mark.parametrize("baud, refused", [(57600, True), (115200, True), (460800, False), (921600, False)])
def test_a_serial_link_too_thin_for_the_stream_is_refused_naming_baud_and_need(baud, refused):
    problems = check_link("serial", baud, [0.004] * 10, 100.0, 50.0, False)
    assert bool(problems) == refused, problems
    if refused:
        (p,) = problems
        assert p.startswith(f"link: {baud} baud carries {baud // 10} B/s; the setpoint stream needs 17350 B/s")
        assert "347000 baud or more" in p and "\n" not in p


def test_udp_has_no_budget_but_latency_and_losses_are_checked():
    assert check_link("udp", None, [0.004] * 10, 100.0, 50.0, False) == []
    # half the median round trip: 30 ms one way, the bound 25 ms
    (p,) = check_link("udp", None, [0.06] * 6 + [0.001] * 4, 100.0, 50.0, False)
    assert p == "link: latency 30.0 ms (half the median TIMESYNC round trip), expected at most 25 ms"
    assert check_link("udp", None, [0.04] * 10, 100.0, 50.0, False) == []
    (p,) = check_link("udp", None, [0.004] * 7, 100.0, 50.0, False)
    assert p.startswith("link: 3 of 10 TIMESYNC requests unanswered, expected at most 2")
    assert check_link("udp", None, [0.004] * 8, 100.0, 50.0, False) == []
    assert len(check_link("udp", None, [], 100.0, 50.0, False)) == 1


def test_the_software_vehicle_answers_timesync_as_px4_does():
    with running_vehicle(EndpointConfig(**FAST)) as (link, ep):
        link.wait_heartbeat(5.0)
        rtt = link.measure_round_trip(samples=10, spacing_s=0.02, timeout_s=1.0)
    # every request answered, each round trip a positive time (how long is the host's business)
    assert len(rtt) == 10 and all(0.0 < x < 1.0 for x in rtt), rtt
