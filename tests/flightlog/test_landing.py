"""flightlog.landing and the autopilot's series from a .tlog, against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightlog import topics as T
from flightlog.landing import Span, height_over_deck, landing_window, spans
from flightlog.series import ControllerSeries, EventRecord, FlightData, PoseSeries, autopilot_from_tlog
from frames import euler_to_quat, quat_to_matrix, rotation_angle_between


def _data(plans=(), events=(), controller=None, vehicle=None, deck=None):
    return FlightData(0, "plan", vehicle, deck, tuple(plans), None, controller, tuple(events), None, None, None,
                      None, None)


class _Plan:
    def __init__(self, t0_s, t_f_s):
        self.t0_s, self.t_f_s = t0_s, t_f_s


def test_spans_are_runs_of_equal_labels():
    t = np.arange(8.0)
    got = spans(t, ["hover", "hover", "execute", "execute", "execute", "", "touchdown", "touchdown"])
    assert got == (Span(0.0, 2.0, "hover"), Span(2.0, 5.0, "execute"), Span(6.0, 7.0, "touchdown"))
    assert spans([], []) == ()


def test_the_landing_window_runs_from_the_landing_phase_to_touchdown():
    plans = [_Plan(-5.0, 9.0), _Plan(1.0, 3.0), _Plan(2.5, 1.2), _Plan(9.0, 2.0)]   # the last one after touchdown
    td = EventRecord(3.4, T.EVENT_TOUCHDOWN, "", {})
    # without phases: the plan flown into touchdown (the last to start before it)
    assert landing_window(_data(plans, [td])) == pytest.approx((1.5, 4.4))
    t = np.arange(0.0, 4.0, 0.5)
    c = ControllerSeries(t, np.zeros((t.size, 3)), np.array(["hover"] * 2 + [T.PHASE_LANDING] * 5 + ["touchdown"]))
    assert landing_window(_data(plans, [td], c), margin_s=0.5) == pytest.approx((0.5, 3.9))
    # no touchdown: to the end of the last plan
    assert landing_window(_data(plans[:3])) == pytest.approx((1.5, 4.7))
    assert landing_window(_data()) is None


def test_height_over_deck_is_the_vertical_difference_at_the_vehicles_times():
    tv = np.linspace(0.0, 2.0, 41)
    td = np.linspace(-0.5, 1.5, 9)          # the deck's poses end before the vehicle's
    veh = PoseSeries(tv, np.column_stack([tv, 0 * tv, 2.0 - tv]), np.tile([1.0, 0, 0, 0], (tv.size, 1)))
    deck = PoseSeries(td, np.column_stack([0 * td, 0 * td, 0.3 + 0.1 * td]), np.tile([1.0, 0, 0, 0], (td.size, 1)))
    t, h = height_over_deck(_data(vehicle=veh, deck=deck))
    assert t[0] == 0.0 and t[-1] == 1.5
    np.testing.assert_allclose(h, (2.0 - t) - (0.3 + 0.1 * t), atol=1e-12)
    assert height_over_deck(_data(vehicle=veh)) is None


def test_the_autopilots_attitude_and_modes_read_from_a_tlog():
    from pymavlink.dialects.v20 import common as mavlink2
    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    mono0, wall0, t0 = 5_000_000_000, 1_800_000_000_000_000_000, 6_000_000_000
    rng = np.random.default_rng(3)
    att = rng.uniform([-0.5, -0.5, -math.pi], [0.5, 0.5, math.pi], (6, 3))
    records, times = [], []
    px4_offboard = (6 << 16)                 # PX4 custom_mode: main mode 6 = OFFBOARD
    for k, (r, p, y) in enumerate(att):
        t_us = (wall0 + 1_000_000_000 + k * 100_000_000) // 1000       # 1 s after mono0 + k * 0.1 s
        times.append((mono0 + 1_000_000_000 + k * 100_000_000 - t0) / 1e9)
        records.append((t_us, veh.attitude_encode(0, r, p, y, 0, 0, 0).pack(veh)))
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if k >= 3 else 0)
        records.append((t_us, veh.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base,
                                                   px4_offboard, 4).pack(veh)))
        records.append((t_us, gcs.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(gcs)))
    records.insert(4, (records[4][0], b"\xfd\x09garbage"))              # a torn packet is skipped
    a = autopilot_from_tlog(records, t0, mono0, wall0)
    np.testing.assert_allclose(a.t_s, times, atol=1e-9)
    np.testing.assert_allclose(a.mode_t_s, times, atol=1e-9)          # the GCS's own heartbeats left out
    assert list(a.mode) == ["OFFBOARD"] * 3 + ["OFFBOARD+armed"] * 3
    # NED/FRD roll, pitch, yaw -> ENU/FLU: roll, -pitch, pi/2 - yaw (closed form), by the relative
    # rotation; ATTITUDE carries float32, and arccos near 1 resolves no better than ~2e-8 rad
    for (r, p, y), e in zip(att.astype(np.float32).astype(float), a.euler_enu_flu_rad):
        want = quat_to_matrix(euler_to_quat([r, -p, math.pi / 2 - y]))
        assert rotation_angle_between(quat_to_matrix(euler_to_quat(e)), want) < 1e-7
    assert autopilot_from_tlog([], t0, mono0, wall0) is None


def test_the_interactive_landing_opens_on_the_window_and_holds_the_whole_flight(flight):
    from flightlog.plots import landing_figure
    from flightlog.review import review_run
    run_dir, _ = flight
    data = review_run(run_dir).data
    fig = landing_figure(data)
    assert tuple(fig.layout.xaxis.range) == pytest.approx(landing_window(data))
    t, h = height_over_deck(data)
    hod = fig.data[0]
    np.testing.assert_array_equal(hod.x, t)
    np.testing.assert_array_equal(hod.y, h)
    names = [d.name for d in fig.data if d.showlegend is not False]
    assert len(names) == len(set(names))                # one legend entry per kind
