"""The deck's motion as a case knows it: estimated from simulated mocap as the flight does."""

from __future__ import annotations

import math

import numpy as np
import pytest

from campaign.case import FAILURES, HOVER_S, case_deck_samples, case_scenario, run_case, run_estimate
from campaign.deck_estimate import ESTIMATE_AGE_S, MOCAP_RATE_HZ, DeckMocap, deck_rng, deck_samples, prediction_error
from campaign.spec import campaign_from_dict, campaigns_dir, case_spec, load_campaign

# a typical plan's t_f on lab-deck (3-4 s): the prediction 1.5 s + 4 s past the newest pose
T_TOUCHDOWN_S = 4.0


def _case(index: int = 0, **vary):
    spec = campaign_from_dict({"name": "t", "scenarios": ["lab-deck"], "count": 1, "seed": 5,
                               "vary": {"deck_phase": {"uniform": [0.0, 1.0]}, **vary}})
    return case_spec(spec, index)


def test_the_samples_are_the_flights_window_at_the_mocap_rate_ending_at_the_fit_less_the_latency():
    c = _case(mocap_delay_s=0.05)
    s = case_deck_samples(c)
    # the flight's rules: a plan on 8 s of deck history, pulled in to start 2 s after its cold solve
    assert len(s.t_s) == 10 * MOCAP_RATE_HZ + 1
    assert s.t_s[-1] == pytest.approx(-ESTIMATE_AGE_S - 0.05, abs=1e-12)
    assert s.t_s[-1] - s.t_s[0] == pytest.approx(10.0, abs=1e-9)
    assert np.allclose(np.diff(s.t_s), 1.0 / MOCAP_RATE_HZ)


@pytest.mark.parametrize("delay_s", [0.0, 0.05])
def test_without_noise_the_estimate_predicts_the_true_deck_at_touchdown(delay_s):
    # noise-free poses of a sum of sines the model holds exactly: what is left is the LM fit's
    # convergence (parameters to ~1e-8 relative, ~1e-9 m over this horizon); the latency does not
    # shift the poses (they are stamped at their exposure), it only ages the newest one
    for index in range(3):
        c = _case(index, mocap_delay_s=delay_s)
        est = run_estimate(c)
        assert est.fitted and est.reason == "" and est.n_samples == 1201
        err = prediction_error(est.motion, case_scenario(c).platform, T_TOUCHDOWN_S)
        assert err.position_m < 1e-6 and abs(err.vertical_velocity_mps) < 1e-6


def test_with_the_specs_noise_the_error_is_finite_nonzero_and_what_the_noise_allows():
    # lab-deck.toml: 0.5 mm of noise per axis on 1201 poses over 10 s. The heave's offset and amplitude
    # are then known to ~0.5 mm / sqrt(1201) = 14 um, its frequency to ~sqrt(12) 0.5 mm / (0.1 m 10 s
    # sqrt(1201)) = 5e-5 rad/s, ~50 um at 10 s from the window's middle: ~55 um in all; 0.5 mm is 9 sigma
    spec = load_campaign(campaigns_dir() / "lab-deck.toml")
    errs = []
    for index in range(3):
        c = case_spec(spec, index)
        est = run_estimate(c)
        assert est.fitted
        e = prediction_error(est.motion, case_scenario(c).platform, T_TOUCHDOWN_S)
        errs.append((e.position_m, abs(e.vertical_velocity_mps)))
    p, v = np.array(errs).T
    assert np.all(np.isfinite(p)) and np.all(p > 1e-7) and np.all(p < 5e-4)
    assert np.all(v < 5e-3)   # the rate: the position's error x omega (pi rad/s), with the same margin


def test_the_samples_are_a_function_of_spec_seed_and_index():
    vary = {"mocap_position_noise_m": 0.001, "mocap_angle_noise_deg": 0.2, "mocap_dropout_probability": 0.3}
    a, b = case_deck_samples(_case(2, **vary)), case_deck_samples(_case(2, **vary))
    assert np.array_equal(a.t_s, b.t_s) and np.array_equal(a.p_world_m, b.p_world_m)
    assert np.array_equal(a.euler_rad, b.euler_rad)
    other = case_deck_samples(_case(3, **vary))
    assert not np.array_equal(a.p_world_m[:100], other.p_world_m[:100])
    # about 30 % dropped (binomial: 1201 x 0.3 +- 3 sigma = 360 +- 48)
    assert 1201 - 3 * 15.9 - 360 < len(a.t_s) < 1201 + 3 * 15.9 - 360


def test_the_noise_has_the_cases_std_on_position_and_angles():
    c = _case(0)
    truth = case_scenario(c).platform
    clean = deck_samples(truth, DeckMocap(), 20.0, -ESTIMATE_AGE_S, deck_rng(1))
    noisy = deck_samples(truth, DeckMocap(position_noise_m=0.002, angle_noise_rad=math.radians(0.5)), 20.0,
                         -ESTIMATE_AGE_S, deck_rng(1))
    # 7203 draws each: the sample std within 3 % of the true one (its relative std is 1/sqrt(2n) = 0.8 %)
    assert np.std(noisy.p_world_m - clean.p_world_m) == pytest.approx(0.002, rel=0.03)
    assert np.std(noisy.euler_rad - clean.euler_rad) == pytest.approx(math.radians(0.5), rel=0.03)


def test_half_the_poses_dropped_still_fits_and_all_dropped_is_no_deck_estimate_not_a_traceback():
    half = run_estimate(_case(0, mocap_dropout_probability=0.5))
    # the fit on 8 s spans a little less once its first or last poses are dropped: the flight waits
    # for its next fit, on 10 s, and the plan it flies is on 12 s, half of its 1441 poses tracked
    assert half.fitted and half.window_s == pytest.approx(12.0, abs=0.05) and 650 < half.n_samples < 790
    r = run_case(_case(0, mocap_dropout_probability=1.0))
    assert r.outcome == "no_deck_estimate" == FAILURES[0]
    assert r.estimate_fitted is False and r.estimate_samples == 0 and "0 tracked deck poses" in r.detail
    assert r.planned_t_f_s is None and r.touchdown_surface is None
    row = r.row()
    assert row["estimate_reason"] == r.detail and row["deck_prediction_error_m"] is None


def test_a_short_tracked_span_is_refused_as_the_flight_would_refuse_to_plan_on_it():
    from campaign.deck_estimate import DeckSamples, estimate_deck
    from gcs.flight import FlightSettings
    s = case_deck_samples(_case(0))
    # 7.5 s of poses: 2.25 periods of the slowest term (pitch, 0.3 Hz), so the estimator answers,
    # but the flight plans on 8 s or more
    keep = s.t_s >= s.t_s[-1] - 7.5
    est = estimate_deck(DeckSamples(s.t_s[keep], s.p_world_m[keep], s.euler_rad[keep]), FlightSettings())
    assert not est.fitted and est.motion is None and "plans on 8 s" in est.reason
    assert est.window_s == pytest.approx(7.5, abs=0.01)


def test_a_real_case_records_its_estimate_and_its_cost_split():
    spec = load_campaign(campaigns_dir() / "lab-deck.toml")
    r = run_case(case_spec(spec, 0))
    assert r.estimate_fitted and r.estimate_window_s == pytest.approx(10.0)
    assert r.planned_t_f_s is not None and math.isfinite(r.deck_prediction_error_m)
    assert 0.0 < r.deck_prediction_error_m < 5e-4 and abs(r.deck_prediction_vertical_velocity_error_mps) < 5e-3
    assert r.estimate_time_s > 0 and r.solve_wall_s > 0 and r.fly_time_s > 0
    assert r.fly_x_real_time == pytest.approx(r.simulated_s / r.fly_time_s)
    # the flight's replans while it lands (a ~3 s landing: one every 0.5-0.6 s from its start)
    assert r.replans >= 1 and r.replans_asked >= r.replans + r.replans_late and r.replan_time_s > 0
    # its flight, kept at 20 Hz from the hover's start to the touchdown: the last sample is the contact,
    # where the vehicle is the recorded position error from the (true) deck centre
    tr = r.trajectory
    assert tr.touched_down and tr.t_s[0] == pytest.approx(-HOVER_S) and tr.t_s[-1] == pytest.approx(r.time_to_land_s, abs=1e-3)
    assert np.allclose(np.diff(tr.t_s[:-1]), 0.05) and len(tr.t_s) == len(tr.vehicle_m) == len(tr.deck_m)
    gap = np.subtract(tr.vehicle_m[-1], tr.deck_m[-1])
    assert np.hypot(*gap[:2]) == pytest.approx(r.touchdown_position_error_m, abs=2e-3) and abs(gap[2]) < 0.03
    assert np.subtract(tr.vehicle_m[0], tr.deck_m[0])[2] > 0.5      # started well above the deck
    assert r.record()["trajectory"] == tr.as_dict() and "trajectory" not in r.row()


def test_the_window_waits_for_the_first_fit_the_estimator_answers_as_the_flight_does():
    from campaign.case import case_deck_window_s
    from campaign.deck_estimate import first_fit_spans_s
    from gcs.flight import FlightSettings
    assert first_fit_spans_s(FlightSettings()) == [8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0]
    # paper-fig6 heaves at 1 rad/s: two periods are 12.6 s, so the flight's fits on 8, 10 and 12 s
    # of history get no answer and the one on 14 s does; the plan it flies is pulled in 2 s later.
    # (A 10 s window for every scenario left all 200 paper-fig6 cases without an estimate.)
    c = case_spec(load_campaign(campaigns_dir() / "paper-fig6.toml"), 0)
    assert case_deck_window_s(c) == pytest.approx(16.0)
    s = case_deck_samples(c)
    assert s.t_s[-1] - s.t_s[0] == pytest.approx(16.0, abs=1e-9)
    est = run_estimate(c)
    assert est.fitted and est.window_s == pytest.approx(16.0)
    # lab-deck's slowest term, 0.3 Hz, spans two periods in 6.7 s: the first fit, on 8 s, answers
    assert case_deck_window_s(_case(0)) == pytest.approx(10.0)
