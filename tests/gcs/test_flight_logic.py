"""gcs.flight_logic: failsafe causes and their order, touchdown geometry, references, velocity."""

import math

import numpy as np
import pytest

from controller.tracking import VehicleMeasurement, predict_measurement
from gcs.flight_logic import (ACTIONS, FailsafeLimits, Health, body_rates_from_quats, clamp_reference, climb_away_target, deck_carried,
                              deck_contact, DeckContact, failsafe_cause, frame_contact, height_rate_mps,
                              min_jerk_reference, resting_touchdown, outside_rig_disturbances, settle_thrust_scale,
                              velocity_from_poses)
from frames import euler_to_quat, quat_to_matrix, rotation_angle_between

LIM = FailsafeLimits()


def _h(**kw):
    base = dict(vehicle_pose_age_s=0.01, deck_pose_age_s=0.01, heartbeat_age_s=0.5, tracking_error_m=0.05,
                waiting_for_plan_s=None)
    base.update(kw)
    return Health(**base)


def test_healthy_is_no_failsafe():
    assert failsafe_cause(_h(), LIM) is None


@pytest.mark.parametrize("kw, cause, action", [
    (dict(vehicle_pose_age_s=0.25), "mocap_stale", "climb_away"),
    (dict(deck_pose_age_s=0.21), "mocap_stale", "climb_away"),
    (dict(heartbeat_age_s=1.6), "heartbeat_lost", "stop"),
    (dict(link_age_s=0.51), "heartbeat_lost", "stop"),
    (dict(planner_failed=True), "planner_failed", "climb_away"),
    (dict(waiting_for_plan_s=30.5), "planner_late", "climb_away"),
    (dict(waiting_for_estimate_s=60.5), "planner_late", "climb_away"),
    (dict(tracking_error_m=0.36), "tracking_error", "climb_away"),
    (dict(rig_fault="EMCY 0x8611 on heave"), "rig_fault", "climb_away"),
    (dict(interrupted=True), "interrupted", "land"),
    (dict(pilot_mode="POSCTL"), "pilot_takeover", "release"),
    (dict(outside_box_m=0.11), "left_box", "climb_away"),
])
def test_each_cause_and_its_action(kw, cause, action):
    c = failsafe_cause(_h(**kw), LIM)
    assert c is not None and c[0] == cause and ACTIONS[cause] == action


def test_limits_are_strict_and_order_is_by_severity():
    assert failsafe_cause(_h(vehicle_pose_age_s=0.2, tracking_error_m=0.35, heartbeat_age_s=1.5), LIM) is None
    # Ctrl-C first, then the link, then mocap (without which nothing fresh can be sent)
    assert failsafe_cause(_h(interrupted=True, heartbeat_age_s=9), LIM)[0] == "interrupted"
    assert failsafe_cause(_h(heartbeat_age_s=9, vehicle_pose_age_s=9), LIM)[0] == "heartbeat_lost"
    assert failsafe_cause(_h(link_age_s=0.5, heartbeat_age_s=0.5), LIM) is None
    # the pilot before everything: whatever else is wrong, the ground station must not fight them
    assert failsafe_cause(_h(pilot_mode="POSCTL", interrupted=True, link_age_s=9, vehicle_pose_age_s=9), LIM)[0] \
        == "pilot_takeover"
    assert failsafe_cause(_h(vehicle_pose_age_s=9, tracking_error_m=9), LIM)[0] == "mocap_stale"
    assert "0.250 s old" in failsafe_cause(_h(vehicle_pose_age_s=0.25), LIM)[1]


def test_leaving_the_flight_box_is_after_mocap_and_before_the_rest():
    assert failsafe_cause(_h(outside_box_m=0.1), LIM) is None            # the margin, strict
    assert failsafe_cause(_h(outside_box_m=0.5, vehicle_pose_age_s=9), LIM)[0] == "mocap_stale"
    assert failsafe_cause(_h(outside_box_m=0.5, rig_fault="x", tracking_error_m=9), LIM)[0] == "left_box"
    assert "0.50 m outside the flight box" in failsafe_cause(_h(outside_box_m=0.5), LIM)[1]


def test_a_reference_is_clamped_to_the_box_and_stops_at_its_face():
    from controller.tracking import Reference
    from planner.scenario import FlightBox
    box = FlightBox((-1.0, -1.0, 0.0), (1.0, 1.0, 2.0))
    inside = Reference(np.array([0.5, 0.0, 1.0]), np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0]), 0.3)
    assert clamp_reference(inside, box) is inside
    out = clamp_reference(Reference(np.array([1.5, -0.2, 2.5]), np.array([1.0, 2.0, 3.0]),
                                    np.array([4.0, 5.0, 6.0]), 0.3), box)
    np.testing.assert_array_equal(out.position_m, [1.0, -0.2, 2.0])
    np.testing.assert_array_equal(out.velocity_mps, [0.0, 2.0, 0.0])      # held on x and z only
    np.testing.assert_array_equal(out.acceleration_mps2, [0.0, 5.0, 0.0])
    assert out.yaw_rad == 0.3


def test_deck_contact_against_closed_form():
    # deck rolled 0.2 rad about x at the origin; vehicle 0.1 m along its normal and 0.05 m along its x
    qd = euler_to_quat((0.2, 0.0, 0.0))
    n = np.array([0.0, -math.sin(0.2), math.cos(0.2)])
    p = 0.1 * n + np.array([0.05, 0.0, 0.0])
    c = deck_contact(p, -0.3 * n, euler_to_quat((0.0, 0.0, 0.0)), np.zeros(3), np.zeros(3), qd)
    assert c.height_m == pytest.approx(0.1) and c.lateral_m == pytest.approx(0.05)
    assert c.normal_speed_mps == pytest.approx(-0.3) and c.attitude_error_rad == pytest.approx(0.2)
    c2 = deck_contact(0.01 * n + np.array([0.5, 0, 0]), np.zeros(3), qd, np.zeros(3), np.zeros(3), qd)
    assert c2.height_m == pytest.approx(0.01) and c2.lateral_m == pytest.approx(0.5)
    assert c2.attitude_error_rad == pytest.approx(0.0, abs=1e-7)


def test_deck_carried_is_the_deck_that_much_later():
    # a deck moving at constant velocity and turning at a constant body rate: closed form
    q0 = euler_to_quat((0.3, -0.2, 0.1))
    v, w, dt = np.array([0.2, -0.1, 1.0]), np.array([0.6, -0.6, 0.1]), 0.013
    p, q = deck_carried([1.0, 1.0, 0.5], q0, v, w, dt)
    assert np.allclose(p, [1.0 + 0.2 * dt, 1.0 - 0.1 * dt, 0.5 + dt], atol=1e-12)
    ang = np.linalg.norm(w) * dt
    axis = w / np.linalg.norm(w)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R_expected = quat_to_matrix(q0) @ (np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K)
    assert rotation_angle_between(quat_to_matrix(q), R_expected) < 1e-9
    # and back again
    p_back, q_back = deck_carried(p, q, v, w, -dt)
    assert np.allclose(p_back, [1.0, 1.0, 0.5], atol=1e-12)
    assert rotation_angle_between(quat_to_matrix(q_back), quat_to_matrix(q0)) < 1e-9


def _resting_on_a_heaving_deck(n_ticks=40, speed_mps=1.0, frame_hz=120.0, transit_s=0.001, ahead_s=0.005):
    """A vehicle resting on a deck rising at ``speed_mps`` (paper-fig6's heave at its middle), seen
    by mocap at ``frame_hz`` and by a 100 Hz loop that takes the newest frame ``transit_s`` after
    it and carries the vehicle's measurement to when its setpoint acts (age + ``ahead_s``), as
    gcs.flight does. Per tick: (t_s, frame time, vehicle frame pose, deck frame pose, measurement)."""
    out = []
    for k in range(n_ticks):
        t = 5.0 + 0.01 * k
        tf = math.floor((t - transit_s) * frame_hz) / frame_hz          # the newest frame's time
        p_frame = np.array([1.0, 1.0, speed_mps * tf])                   # deck centre = vehicle origin
        v = np.array([0.0, 0.0, speed_mps])
        meas = predict_measurement(VehicleMeasurement(p_frame, v, np.array([1.0, 0, 0, 0]), np.zeros(3)),
                                   9.81, (t - tf) + ahead_s)
        out.append((t, tf, p_frame, p_frame.copy(), v, meas))
    return out


def test_a_vehicle_resting_on_a_heaving_deck_is_at_its_height_in_the_vehicles_frame():
    ticks = _resting_on_a_heaving_deck()
    q = np.array([1.0, 0.0, 0.0, 0.0])
    at_frame = [frame_contact(pv, q, tf, v, pd, q, tf, v) for _, tf, pv, pd, v, _ in ticks]
    assert max(abs(c.height_m) for c in at_frame) < 1e-12
    t_s = [x[0] for x in ticks]
    t_conf, td = _first_confirmed(t_s, at_frame)
    assert td is not None and t_conf == pytest.approx(t_s[0] + TD["rest_s"], abs=0.011)
    # the deck of an older frame (one frame of 120 Hz behind the vehicle's) is carried to the vehicle's
    _, tf, pv, pd, v, _ = ticks[5]
    older = frame_contact(pv, q, tf, v, pd - v / 120.0, q, tf - 1.0 / 120.0, v)
    assert abs(older.height_m) < 1e-12
    # the measurement carried ahead against the deck of its frame reads 6-14 ms of the deck's
    # motion as height, above the 5 mm band at 1 m/s: the detector never confirms (the flight's
    # failure: "no touchdown 1.6 s after the plan's end" with the vehicle on the deck)
    ahead = [deck_contact(m.position_m, v, q, pd, v, q) for _, _, _, pd, v, m in ticks]
    hs = np.array([c.height_m for c in ahead])
    assert 0.005 < hs.min() and hs.max() < 0.015
    assert _first_confirmed(t_s, ahead)[1] is None


TD = dict(gear_height_m=0.0, band_m=0.005, still_mps=0.04, rest_s=0.08, approach_s=0.1, deck_half_size_m=0.4)


def _descent(heights, lateral_m=0.01):
    t = 0.01 * np.arange(len(heights))
    return t, [DeckContact(float(h), lateral_m, 0.0, 0.02) for h in heights]


def _first_confirmed(t, contacts, **kw):
    """The first tick at which the detector, fed the ticks so far (as the loop does), confirms."""
    for k in range(1, len(t) + 1):
        td = resting_touchdown(t[:k], contacts[:k], **{**TD, **kw})
        if td is not None:
            return t[k - 1], td
    return None, None


def test_height_rate_is_the_least_squares_slope():
    t = np.linspace(0.0, 0.09, 10)
    assert height_rate_mps(t, 0.3 - 0.13 * t) == pytest.approx(-0.13)
    assert height_rate_mps([1.0, 1.0], [0.0, 1.0]) == 0.0


def test_touchdown_waits_for_rest_not_proximity():
    # sinking at 0.13 m/s from 5 cm to contact at t = 0.38 s, then resting; 1.5 mm of seeded noise
    rng = np.random.default_rng(7)
    t = 0.01 * np.arange(80)
    h = np.maximum(0.05 - 0.13 * t, 0.0) + rng.normal(0.0, 0.0015, t.size)
    t_contact = 0.05 / 0.13
    t_conf, td = _first_confirmed(t, _descent(h)[1])
    assert td is not None
    # not before contact (2 cm above is proximity, not contact), and within 0.15 s of it
    assert t_contact <= t_conf <= t_contact + 0.15
    assert abs(td.t_contact_s - t_contact) <= 0.05
    assert td.approach_speed_mps == pytest.approx(-0.13, abs=0.04)


def test_touchdown_after_a_bounce_reports_the_first_impact():
    # down at 0.17 m/s to contact at t = 0.3 s, a 4 mm hop out of the band and back, then resting
    t = 0.01 * np.arange(80)
    h = np.maximum(0.051 - 0.17 * t, 0.0)
    hop = (t > 0.33) & (t < 0.41)
    h[hop] = 0.008 * np.sin(np.pi * (t[hop] - 0.33) / 0.08) + 0.006
    t_conf, td = _first_confirmed(t, _descent(h)[1])
    assert td is not None and t_conf >= 0.41 + TD["rest_s"]     # resting only after the hop
    assert td.t_contact_s == pytest.approx(0.051 / 0.17 - 0.005 / 0.17, abs=0.015)   # entering the 5 mm band
    assert td.approach_speed_mps == pytest.approx(-0.17, abs=0.02)


def test_the_contact_reported_is_where_the_vehicle_met_the_deck_not_the_bands_edge():
    """Down at 0.08 m/s to contact at t = 0.2 s (paper-fig6's approach), the attitude error closing
    by 10 deg/s (1.3 deg at the band's edge, 0.7 deg at contact), a hop out of the band, then resting. The
    band's edge is 62 ms before the contact; the flight's contact_m (FlightSettings) reports the
    tick at the contact, with its attitude, and the impact, not the settling after the hop."""
    from gcs.flight import FlightSettings
    contact_m = FlightSettings().touchdown.contact_m
    t = 0.01 * np.arange(80)
    h = np.maximum(0.016 - 0.08 * t, 0.0)
    hop = (t > 0.205) & (t < 0.285)
    h[hop] = 0.008 * np.sin(np.pi * (t[hop] - 0.205) / 0.08) + 0.006
    att_rad = np.radians(np.maximum(0.7 + 10.0 * (0.2 - t), 0.7))
    contacts = [DeckContact(float(x), 0.01, 0.0, float(a)) for x, a in zip(h, att_rad)]
    _, edge = _first_confirmed(t, contacts)
    t_conf, td = _first_confirmed(t, contacts, contact_m=contact_m)
    assert edge.t_contact_s == pytest.approx(0.2 - 0.005 / 0.08, abs=0.011)
    assert math.degrees(edge.contact.attitude_error_rad) == pytest.approx(1.3, abs=0.11)
    assert t_conf >= 0.285 + TD["rest_s"]
    # the first tick within 1.5 mm of resting: 0.2 - 0.0015 / 0.08 = 0.181 s, the tick at 0.19 s
    assert td.t_contact_s == pytest.approx(0.19, abs=1e-9)
    assert math.degrees(td.contact.attitude_error_rad) == pytest.approx(0.8, abs=1e-6)
    assert td.approach_speed_mps == pytest.approx(-0.08, abs=0.005)


@pytest.mark.parametrize("heights, why", [
    (np.full(40, 0.012), "hovering 12 mm above the deck is not resting on it"),
    (np.maximum(0.004 - 0.06 * 0.01 * np.arange(40), -0.02), "still sinking at 0.06 m/s within the band"),
])
def test_no_touchdown_while_flying(heights, why):
    t, cs = _descent(heights)
    assert _first_confirmed(t, cs)[1] is None, why


def test_no_touchdown_off_the_deck_or_too_soon():
    t, cs = _descent(np.zeros(40), lateral_m=0.45)
    assert _first_confirmed(t, cs)[1] is None
    t, cs = _descent(np.zeros(8))          # 70 ms of ticks: not yet rest_s
    assert _first_confirmed(t, cs)[1] is None
    t, cs = _descent(np.full(20, 0.02))    # resting on 2 cm of gear
    assert _first_confirmed(t, cs, gear_height_m=0.02)[1] is not None


def test_min_jerk_reference_ends_and_midpoint():
    r0 = min_jerk_reference(0.0, [0, 0, 0], [1, 2, 3], 4.0)
    r1 = min_jerk_reference(4.0, [0, 0, 0], [1, 2, 3], 4.0)
    rm = min_jerk_reference(2.0, [0, 0, 0], [1, 2, 3], 4.0)
    assert np.allclose(r0.position_m, 0) and np.allclose(r0.velocity_mps, 0) and np.allclose(r0.acceleration_mps2, 0)
    assert np.allclose(r1.position_m, [1, 2, 3]) and np.allclose(r1.velocity_mps, 0)
    assert np.allclose(rm.position_m, [0.5, 1, 1.5])
    assert np.allclose(rm.velocity_mps, np.array([1, 2, 3]) * 1.875 / 4.0)   # peak of 30 s^2 (1-s)^2 / T
    assert np.allclose(min_jerk_reference(9.0, [0, 0, 0], [1, 2, 3], 4.0).position_m, [1, 2, 3])


def test_climb_away_goes_up_and_clear_of_the_deck():
    deck = np.array([1.0, 2.0, 0.3])
    # far from the deck: straight up
    np.testing.assert_allclose(climb_away_target([3.0, 2.0, 1.0], 0.5, deck, 0.87), [3.0, 2.0, 1.5])
    # over the deck, 0.3 m east of its centre: out to 0.87 m, due east, 0.5 m up
    np.testing.assert_allclose(climb_away_target([1.3, 2.0, 0.6], 0.5, deck, 0.87), [1.87, 2.0, 1.1])
    # north-west of the centre: along that bearing
    top = climb_away_target([0.9, 2.1, 0.6], 0.5, deck, 0.87)
    np.testing.assert_allclose(top[:2] - deck[:2], 0.87 * np.array([-1.0, 1.0]) / math.sqrt(2.0), atol=1e-12)
    # right above the centre: along the direction given (back to the start), else +x
    np.testing.assert_allclose(climb_away_target([1.0, 2.0, 0.5], 0.5, deck, 0.87, away_dir=[0.0, -2.0, 1.0]),
                               [1.0, 2.0 - 0.87, 1.0])
    np.testing.assert_allclose(climb_away_target([1.0, 2.0, 0.5], 0.5, deck, 0.87), [1.87, 2.0, 1.0])
    # no deck pose: straight up
    np.testing.assert_allclose(climb_away_target([1.0, 2.0, 0.5], 0.5, None, 0.87), [1.0, 2.0, 1.0])


def test_velocity_and_rates_from_poses():
    t = np.arange(0, 0.2, 1 / 120)
    p = np.column_stack([0.3 * t, -0.1 * t, 1 + 0.0 * t])
    assert np.allclose(velocity_from_poses(t, p), [0.3, -0.1, 0.0])
    q0, q1 = euler_to_quat((0, 0, 0.0)), euler_to_quat((0, 0, 0.05))
    assert np.allclose(body_rates_from_quats(0.0, q0, 0.01, q1), [0, 0, 5.0])


def test_rig_stalls_and_catch_ups_are_left_out_of_the_deck_history():
    t = np.arange(0.0, 10.0, 0.01)
    keep = outside_rig_disturbances(t, [(2.0, 3.5), (8.0, None)], now_s=9.0, before_s=0.05, after_s=0.3)
    gone = t[~keep]
    # [1.95, 3.8] and, still catching up, [7.95, now + 0.3]
    assert gone.min() == pytest.approx(1.95) and np.all((gone <= 3.8 + 1e-9) | (gone >= 7.95 - 1e-9))
    assert np.sum((gone > 1.9) & (gone < 3.9)) == pytest.approx((3.8 - 1.95) / 0.01 + 1, abs=1)
    assert gone.max() == pytest.approx(9.3) and np.all(keep[(t > 3.81) & (t < 7.94)])
    assert np.all(outside_rig_disturbances(t, [], now_s=9.0))


def test_the_rig_process_tells_the_flight_its_latest_stall():
    """What the rig process writes (publish_disturbed, from rig.stream's on_disturbed) is what the
    flight reads (RigRunner.disturbed_ns), through the same shared memory; the process is not started."""
    from gcs.rig_runner import RigRunner, publish_disturbed
    from planner.scenario import load_scenario, scenarios_dir
    from rig.config import default_rig_path, load_rig
    cfg = load_rig(default_rig_path())
    rr = RigRunner(cfg, cfg.bus, load_scenario(scenarios_dir() / "lab-deck.toml"), 10.0)
    assert rr.disturbed_ns is None
    publish_disturbed(rr._disturbed, 123_000_000_000, None)
    assert rr.disturbed_ns == (123_000_000_000, None)          # still catching up
    publish_disturbed(rr._disturbed, 123_000_000_000, 124_500_000_000)
    assert rr.disturbed_ns == (123_000_000_000, 124_500_000_000)


def test_settle_ramps_the_thrust_to_zero():
    assert [settle_thrust_scale(t, 0.2) for t in (0.0, 0.05, 0.1, 0.2, 0.5)] == pytest.approx([1.0, 0.75, 0.5, 0.0, 0.0])
    assert settle_thrust_scale(0.0, 0.0) == 0.0


def test_settle_starts_once_the_vehicle_stopped_on_the_deck_not_while_it_comes_down():
    # the flight's settle test (FlightSettings.touchdown.settle_detect_s) is the rest test over 30 ms:
    # descending at 0.1 m/s through the 5 mm band it does not hold; stopped on the deck it does
    from gcs.flight import FlightSettings
    s = FlightSettings()
    kw = {**TD, "rest_s": s.touchdown.settle_detect_s}
    t = 0.01 * np.arange(30)
    h = np.maximum(0.02 - 0.1 * t, 0.0)           # contact at t = 0.2 s
    contacts = _descent(h)[1]
    t_on, on = _first_confirmed(t, contacts, **kw)
    assert on is not None and 0.2 <= t_on <= 0.2 + s.touchdown.settle_detect_s + 0.011
    # and while it comes down within the band (5 mm to contact at 0.1 m/s) it is not on the deck
    assert all(resting_touchdown(t[:k], contacts[:k], **kw) is None for k in range(1, 20))


def test_a_library_line_from_the_rig_process_is_a_rig_event_not_a_fault(tmp_path):
    """canopen's lines in the rig process come to the flight as ("log", line) (flightlog.liblog) and
    are recorded as rig events; only a stop reason is a rig fault."""
    import json

    from mcap.reader import make_reader

    from flightlog.recorder import Recorder
    from gcs.rig_runner import RigRunner
    from planner.scenario import load_scenario, scenarios_dir
    from rig.config import default_rig_path, load_rig
    cfg = load_rig(default_rig_path())
    rec = Recorder.create(tmp_path, "rig-log")
    rr = RigRunner(cfg, cfg.bus, load_scenario(scenarios_dir() / "lab-deck.toml"), 10.0, recorder=rec)
    line = "canopen: an SDO transfer was aborted by this side: 0x05040000 (SDO protocol timed out)"
    rr._events.put(("log", line))
    assert rr.fault is None
    rr._events.put(("fault", "heave (node 1): EMCY 0x8611"))
    assert rr.fault == "heave (node 1): EMCY 0x8611"
    run_dir = rec.close()
    with open(run_dir / "run.mcap", "rb") as f:
        texts = [json.loads(m.data)["text"] for _, _, m in make_reader(f).iter_messages(topics=["/events"])]
    assert f"rig process: {line}" in texts and "rig stopped: heave (node 1): EMCY 0x8611" in texts
