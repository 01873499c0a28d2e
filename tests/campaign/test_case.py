"""The pure parts of a case: the deck's vertical velocity at a touchdown time, and a row's keys."""

from __future__ import annotations

import math

import pytest

import json

import numpy as np

from campaign.case import CaseResult, CaseTrajectory, case_scenario, deck_vertical_velocity_mps, downsample_trajectory
from campaign.spec import campaign_from_dict, case_spec


def _case(phase: float):
    spec = campaign_from_dict({"name": "t", "scenarios": ["lab-deck"], "count": 1, "seed": 1,
                               "vary": {"deck_phase": phase}})
    return case_spec(spec, 0)


def _case_vary(phase: float, **vary):
    spec = campaign_from_dict({"name": "t", "scenarios": ["lab-deck"], "count": 1, "seed": 1,
                               "vary": {"deck_phase": phase, **vary}})
    return case_spec(spec, 0)


def test_deck_vertical_velocity_is_the_shifted_heave_rate():
    # lab-deck: heave 0.10 sin(pi t) m, the deck's period 10 s; phase 0.25 shifts the clock by 2.5 s,
    # so vz(t) = 0.10 pi cos(pi (t + 2.5))
    c = _case(0.25)
    assert c.inputs.deck_shift_s == pytest.approx(2.5, abs=1e-6)
    assert deck_vertical_velocity_mps(c, 0.5) == pytest.approx(-0.1 * math.pi, abs=1e-5)
    assert deck_vertical_velocity_mps(c, 0.0) == pytest.approx(0.0, abs=1e-5)
    assert deck_vertical_velocity_mps(_case(0.0), 0.0) == pytest.approx(0.1 * math.pi, abs=1e-5)
    assert deck_vertical_velocity_mps(_case(0.0), 1.0) == pytest.approx(-0.1 * math.pi, abs=1e-5)


def test_a_row_carries_the_deck_vertical_velocity_after_the_errors_and_before_the_inputs():
    c = _case(0.1)
    row = CaseResult(c.inputs, "landed", "", "", "deck", 0.01, -0.1, 1.0, 0.25, 3.0, 3.1, 0.5, 0.1, 1.0, 5.1, 0.02).row()
    keys = list(row)
    assert row["touchdown_deck_vertical_velocity_mps"] == 0.25 and row["case"] == 0
    assert keys.index("touchdown_attitude_error_deg") < keys.index("touchdown_deck_vertical_velocity_mps") \
        < keys.index("time_to_land_s") < keys.index("scenario")


def test_a_flight_is_kept_every_fifth_tick_and_its_last_state_with_the_deck_centre_at_each():
    c = _case(0.25)
    platform = case_scenario(c).platform
    t = np.arange(-20, 23) * 0.01                               # 43 ticks: 0, 5, .., 40 kept, then the end
    veh = np.column_stack([t, 2 * t, 1.0 + 0.123456789 * t])
    ref = veh + 0.01
    tr = downsample_trajectory(t, veh, ref, platform, 0.2234, (0.5, 0.6, 0.7), True)
    assert len(tr.t_s) == 10 and tr.t_s[:9] == tuple(round(x, 3) for x in t[::5]) and tr.t_s[-1] == 0.223
    assert tr.vehicle_m[1] == (-0.15, -0.3, round(1.0 - 0.15 * 0.123456789, 4)) and tr.vehicle_m[-1] == (0.5, 0.6, 0.7)
    assert tr.reference_m[-1] == tuple(round(x, 4) for x in ref[-1])     # the last tick's reference
    # lab-deck heaves 0.10 sin(pi t) about its centre; shifted by 2.5 s
    z0 = platform.position_m[2]
    assert tr.deck_m[0][2] == pytest.approx(z0 + 0.1 * math.sin(math.pi * (-0.2 + 2.5)), abs=1e-4)
    assert tr.touched_down
    # a record's trajectory survives JSON both ways, and is not a column of the row
    back = CaseTrajectory.from_dict(json.loads(json.dumps(tr.as_dict())))
    assert back == tr
    r = CaseResult(c.inputs, "landed", "", "", "deck", 0.01, -0.1, 1.0, 0.25, 3.0, 3.1, 0.5, 0.1, 1.0, 5.1, 0.02,
                   trajectory=tr)
    assert "trajectory" not in r.row() and r.record() == {**r.row(), "trajectory": tr.as_dict()}
    assert "trajectory" not in CaseResult(c.inputs, "plan_not_solved", "x", "y", None, None, None, None, None, None,
                                          None, 1.0, 0.0, 0.0, 0.0, None).record()


def test_the_first_plan_is_the_flights_for_the_cases_start_and_its_estimated_deck():
    from campaign.case import first_plan, predict_ahead_s, run_estimate
    from gcs.flight import FlightSettings
    case = _case(0.3)
    fp = first_plan(case)
    assert fp.estimate.fitted and fp.infeasible is None and fp.solved, fp.solution
    t = fp.trajectory
    assert np.allclose(t.position_m[0], case_scenario(case).start.position_m, atol=1e-6)
    assert 0.5 < t.t_f_s < 15.0 and fp.solve_cpu_s > 0.0 and fp.solve_wall_s > 0.0
    # asked with the estimate the case makes (a pure function of the case), on the flight's N
    assert fp.estimate.motion == run_estimate(case).motion
    assert fp.settings.segments == case.inputs.planner_segments == len(t.t_s)
    # the measurement is carried forward as the flight carries it: the latency in whole ticks + 5 ms
    s = FlightSettings()
    assert predict_ahead_s(0.012, s) == pytest.approx(0.01 + s.descent.actuation_delay_s)
    assert predict_ahead_s(0.5, s) == 0.1


def test_a_first_plan_without_a_deck_estimate_or_on_a_deck_beyond_the_vehicle_is_not_solved():
    from dataclasses import replace
    from campaign.case import first_plan
    from planner.scenario import PlatformMotion
    none = first_plan(_case_vary(0.3, mocap_dropout_probability=1.0))
    assert not none.estimate.fitted and none.replanner is None and not none.solved
    # a deck tilted 1.3 rad for good, past lab-deck's Euler limits: ruled out before any solve
    case = _case(0.3)
    tilted = replace(case, scenario=replace(case.scenario, platform=PlatformMotion(position_m=(0.0, 0.0, 0.3),
                                                                                   euler_rad=(1.3, 0.0, 0.0))))
    fp = first_plan(tilted)
    assert fp.estimate.fitted and fp.infeasible and fp.replanner is None and not fp.solved, fp.infeasible
