"""Platform-motion estimator against lab-deck's known motion (closed forms from the scenario),
with 1 mm / 0.2 deg noise, and end to end through the emulator and the reader over UDP."""

import math
import time

import numpy as np
import pytest

from frames import euler_rates_to_body_rates, quat_to_euler
from gcs.mocap import MocapClient, MocapConfig
from gcs.motion_estimator import EstimatorConfig, MotionEstimate, NotEnoughData, estimate_motion, predict, with_structure
from planner.platform import platform_pose_series, platform_state
from planner.scenario import PlatformMotion, SineTerm, load_scenario, scenarios_dir
from sim.natnet_server import EmulatedBody, EmulatorConfig, NatNetEmulator, motion_source

LAB = load_scenario(scenarios_dir() / "lab-deck.toml").platform
NOISE_M, NOISE_RAD = 1e-3, math.radians(0.2)
TWO_SLOWEST_PERIODS_S = 2 * 2 * math.pi / LAB.pitch[0].omega_radps  # 6.67 s


def samples(motion, duration_s, seed, rate_hz=100.0, t_start_s=3.0):
    rng = np.random.default_rng(seed)
    t = t_start_s + np.arange(0.0, duration_s, 1.0 / rate_hz)
    P, E = platform_pose_series(motion, t)
    return t, P + rng.normal(0, NOISE_M, P.shape), E + rng.normal(0, NOISE_RAD, E.shape)


def true_terms():
    return {"heave": LAB.heave[0], "roll": LAB.roll[0], "pitch": LAB.pitch[0]}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lab_deck_after_two_periods_of_the_slowest_term(seed):
    t, P, E = samples(LAB, 6.7, seed)
    est = estimate_motion(t, P, E)
    assert isinstance(est, MotionEstimate), est
    assert est.motion.structure() == (0, 0, 1, 1, 1, 0)  # one term where the deck moves, none elsewhere
    for dof, true in true_terms().items():
        (got,) = est.motion.terms(dof)
        assert got.omega_radps == pytest.approx(true.omega_radps, rel=0.01)
        assert got.amplitude == pytest.approx(true.amplitude, rel=0.02)
    assert est.motion.position_m[2] == pytest.approx(0.30, abs=1e-3)
    # the deck height 1 s after the last sample, against the scenario's closed form
    t_pred = t[-1] + 1.0
    pred = predict(est, t_pred)
    P_true, E_true = platform_pose_series(LAB, np.array([t_pred]))
    assert abs(pred.position_m[2] - P_true[0, 2]) < 5e-3
    assert np.all(np.abs(pred.euler_rad[:2] - E_true[0, :2]) < math.radians(0.5))
    assert 0 < pred.sigma_position_m[2] < 2e-3


def test_long_fast_window_uses_the_thinned_search_and_stays_accurate():
    """20 s at 240 Hz: the coarse frequency search runs on thinned samples; the result must not suffer."""
    t, P, E = samples(LAB, 20.0, seed=12, rate_hz=240.0)
    est = estimate_motion(t, P, E)
    assert est.motion.structure() == (0, 0, 1, 1, 1, 0)
    for dof, true in true_terms().items():
        (got,) = est.motion.terms(dof)
        assert got.omega_radps == pytest.approx(true.omega_radps, rel=1e-3)
        assert got.amplitude == pytest.approx(true.amplitude, rel=0.01)


@pytest.mark.parametrize("duration_s", [1.0, 3.0, 5.0, 6.0, 6.5])
def test_not_enough_data_before_two_periods(duration_s):
    t, P, E = samples(LAB, duration_s, seed=4)
    est = estimate_motion(t, P, E)
    assert isinstance(est, NotEnoughData)
    assert "pitch" in est.reason and "need 2" in est.reason
    assert est.needed_s > est.window_s
    if duration_s >= 3.0:  # from about one period on, the frequency (hence the wait) is already known
        assert est.needed_s == pytest.approx(TWO_SLOWEST_PERIODS_S, rel=0.02)


def test_too_few_samples():
    t, P, E = samples(LAB, 0.3, seed=0)
    est = estimate_motion(t, P, E)
    assert isinstance(est, NotEnoughData) and "samples" in est.reason


def test_still_deck_gets_no_terms():
    still = PlatformMotion(position_m=(0.1, -0.2, 0.3), euler_rad=(0.01, 0.0, 1.0))
    t, P, E = samples(still, 4.0, seed=3)
    est = estimate_motion(t, P, E)
    assert isinstance(est, MotionEstimate) and est.motion.structure() == (0,) * 6
    assert np.allclose(est.motion.position_m, (0.1, -0.2, 0.3), atol=3 * NOISE_M / math.sqrt(len(t)))


def test_two_terms_where_the_data_needs_them():
    motion = PlatformMotion(position_m=(0.0, 0.0, 0.3),
                            heave=(SineTerm(0.10, math.pi, 0.0), SineTerm(0.03, 2 * math.pi * 1.3, 0.4)),
                            roll=LAB.roll, pitch=LAB.pitch)
    t, P, E = samples(motion, 7.0, seed=6)
    est = estimate_motion(t, P, E)
    assert est.motion.structure() == (0, 0, 2, 1, 1, 0)
    big, small = est.motion.heave
    assert big.omega_radps == pytest.approx(math.pi, rel=0.01) and big.amplitude == pytest.approx(0.10, rel=0.02)
    assert small.omega_radps == pytest.approx(2 * math.pi * 1.3, rel=0.01) and small.amplitude == pytest.approx(0.03, rel=0.02)


def test_phases_and_time_origin_reproduce_the_motion():
    """The estimate's PlatformMotion, evaluated by planner.platform from t0, is the true motion."""
    t, P, E = samples(LAB, 8.0, seed=8)
    est = estimate_motion(t, P, E)
    tt = t[-1] + np.linspace(-5.0, 0.5, 40)
    P_hat, E_hat = platform_pose_series(est.motion, tt - est.t0_s)
    P_true, E_true = platform_pose_series(LAB, tt)
    assert np.max(np.abs(P_hat - P_true)) < 1e-3 and np.max(np.abs(E_hat - E_true)) < math.radians(0.1)
    # motion_from: the same curve on a clock that starts at t_plan
    t_plan = t[-1] + 0.25
    P_plan, _ = platform_pose_series(est.motion_from(t_plan), tt - t_plan)
    assert np.allclose(P_plan, P_hat, atol=1e-12)


def test_prediction_is_the_planner_platform_state_of_the_estimate():
    t, P, E = samples(LAB, 7.0, seed=9)
    est = estimate_motion(t, P, E)
    for t_pred in (t[-1], t[-1] + 0.7):
        pred, ref = predict(est, t_pred), platform_state(est.motion, t_pred - est.t0_s)
        for a, b in ((pred.position_m, ref.position_m), (pred.velocity_mps, ref.velocity_mps),
                     (pred.euler_rad, ref.euler_rad), (pred.euler_rate_radps, ref.euler_rate_radps),
                     (pred.body_rate_radps, ref.body_rate_radps)):
            assert np.allclose(a, b, atol=1e-12)
    many = predict(est, t[-1] + np.array([0.1, 0.2, 0.3]))
    assert many.position_m.shape == (3, 3) and many.sigma_body_rate_radps.shape == (3, 3)


def test_velocity_and_body_rates_against_closed_form():
    t, P, E = samples(LAB, 7.0, seed=10)
    est = estimate_motion(t, P, E)
    t_pred = t[-1] + 0.5
    pred = predict(est, t_pred)
    h, r, p = LAB.heave[0], LAB.roll[0], LAB.pitch[0]
    vz = h.amplitude * h.omega_radps * math.cos(h.omega_radps * t_pred + h.phase_rad)
    e = [r.amplitude * math.sin(r.omega_radps * t_pred + r.phase_rad),
         p.amplitude * math.sin(p.omega_radps * t_pred + p.phase_rad), 0.0]
    e_dot = [r.amplitude * r.omega_radps * math.cos(r.omega_radps * t_pred + r.phase_rad),
             p.amplitude * p.omega_radps * math.cos(p.omega_radps * t_pred + p.phase_rad), 0.0]
    body_true = euler_rates_to_body_rates(e, e_dot)
    assert abs(pred.velocity_mps[2] - vz) < max(4 * pred.sigma_velocity_mps[2], 1e-3)
    assert np.all(np.abs(pred.body_rate_radps - body_true) < np.maximum(4 * pred.sigma_body_rate_radps, 2e-3))
    assert np.all(np.abs(pred.velocity_mps[:2]) < 1e-3)


def test_uncertainty_is_calibrated():
    """Over seeds, the 1 s-ahead errors of heave and roll are about one sigma (not 0.1, not 10)."""
    z = []
    for seed in range(25):
        t, P, E = samples(LAB, 6.8, seed=100 + seed)
        est = estimate_motion(t, P, E)
        t_pred = t[-1] + 1.0
        pred = predict(est, t_pred)
        P_true, E_true = platform_pose_series(LAB, np.array([t_pred]))
        z.append((pred.position_m[2] - P_true[0, 2]) / pred.sigma_position_m[2])
        z.append((pred.euler_rad[0] - E_true[0, 0]) / pred.sigma_euler_rad[0])
    z = np.asarray(z)
    assert 0.6 < np.std(z) < 1.5
    assert np.mean(np.abs(z) < 2.0) > 0.85


def test_untracked_rows_and_a_gap_are_tolerated():
    t, P, E = samples(LAB, 7.5, seed=11)
    keep = (t < 5.0) | (t > 5.6)            # a 0.6 s dropout
    t, P, E = t[keep], P[keep].copy(), E[keep].copy()
    P[::37] = np.nan                         # untracked rows as the reader would give them
    est = estimate_motion(t, P, E)
    assert est.n_samples == np.sum(np.all(np.isfinite(P), axis=1))
    assert est.motion.heave[0].omega_radps == pytest.approx(math.pi, rel=0.01)


def test_mocap_glitches_are_left_out():
    """1.5 % of the samples jump 5 cm / 10 deg (a swapped marker): they are found and left out,
    and the fit and its uncertainty are those of clean data."""
    t, P, E = samples(LAB, 6.8, seed=13)
    clean = estimate_motion(t, P, E)
    rng = np.random.default_rng(14)
    idx = rng.choice(len(t), 10, replace=False)
    P, E = P.copy(), E.copy()
    P[idx, 2] += rng.choice([-1.0, 1.0], 10) * 0.05
    E[idx, 0] += rng.choice([-1.0, 1.0], 10) * math.radians(10.0)
    est = estimate_motion(t, P, E)
    assert est.motion.structure() == (0, 0, 1, 1, 1, 0)
    assert [f.n_outliers for f in est.fits] == [0, 0, 10, 10, 0, 0]
    assert [f.n_outliers for f in clean.fits] == [0] * 6
    for dof, true in true_terms().items():
        (got,) = est.motion.terms(dof)
        assert got.omega_radps == pytest.approx(true.omega_radps, rel=0.01)
        assert got.amplitude == pytest.approx(true.amplitude, rel=0.02)
    t_pred = t[-1] + 1.0
    s_glitch, s_clean = predict(est, t_pred).sigma_position_m[2], predict(clean, t_pred).sigma_position_m[2]
    assert s_glitch == pytest.approx(s_clean, rel=0.1)


def test_with_structure_pads_without_changing_the_curve():
    t, P, E = samples(LAB, 6.8, seed=15)
    est = estimate_motion(t, P, E)
    padded = with_structure(est.motion, (0, 0, 2, 1, 2, 1))
    assert padded.structure() == (0, 0, 2, 1, 2, 1)
    tt = np.linspace(-3.0, 2.0, 30)
    for a, b in zip(platform_pose_series(padded, tt), platform_pose_series(est.motion, tt)):
        assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="heave has 1 sine terms"):
        with_structure(est.motion, (0, 0, 0, 1, 1, 0))


def test_bad_input_is_refused():
    t, P, E = samples(LAB, 2.0, seed=0)
    with pytest.raises(ValueError, match="shapes"):
        estimate_motion(t, P[:, :2], E)
    with pytest.raises(ValueError, match="increasing"):
        estimate_motion(t[::-1], P, E)
    with pytest.raises(ValueError):
        EstimatorConfig(min_periods=0)


def test_end_to_end_through_the_emulator_and_reader():
    """Deck poses streamed over UDP (NatNet 4.1, 100 Hz on an emulator clock running 5x fast so
    6.8 s of motion take 1.4 s), read back, converted to Euler angles and estimated."""
    speed = 5.0
    emu = NatNetEmulator(motion_source(LAB), (EmulatedBody("deck", 1),),
                         EmulatorConfig(rate_hz=100.0, position_noise_m=NOISE_M, angle_noise_rad=NOISE_RAD, seed=2),
                         clock=lambda: speed * time.monotonic())
    client = MocapClient(MocapConfig(command_port=0))
    try:
        emu.start()
        client = MocapClient(MocapConfig(command_port=emu.command_port))
        client.start()
        end = time.monotonic() + 6.0
        while time.monotonic() < end:
            h = client.history("deck")
            if len(h.t_s) > 10 and h.t_s[-1] - h.t_s[0] > 6.9:
                break
            time.sleep(0.05)
    finally:
        client.close()
        emu.close()
    h = client.history("deck")
    euler = np.array([quat_to_euler(q) for q in h.q_world_body])
    est = estimate_motion(h.t_s, h.p_world_m, euler)
    assert isinstance(est, MotionEstimate), est
    assert est.motion.structure() == (0, 0, 1, 1, 1, 0)
    for dof, true in true_terms().items():
        assert est.motion.terms(dof)[0].omega_radps == pytest.approx(true.omega_radps, rel=0.01)
        assert est.motion.terms(dof)[0].amplitude == pytest.approx(true.amplitude, rel=0.02)


def test_timing_jitter_does_not_make_cancelling_terms():
    """Poses stamped up to 30 ms off their true time, a 9 s window of lab-deck: no pair of huge,
    unresolved terms (seen in a flight: two 4.9 rad roll terms 0.004 rad/s apart)."""
    from planner.platform import platform_pose_series
    from planner.scenario import load_scenario, scenarios_dir
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 9.0, 1 / 120)
    P, E = platform_pose_series(sc.platform, t + rng.uniform(0.0, 0.03, t.size))
    est = estimate_motion(t, P, E)
    roll = est.motion.terms("roll")
    assert max(x.amplitude for x in roll) <= 2 * 2 * 0.1745
    assert roll[0].amplitude == pytest.approx(0.1745, rel=0.05)
    assert roll[0].omega_radps == pytest.approx(2.5132741, rel=0.01)


def test_unresolvable_fits_are_refused():
    from gcs.motion_estimator import _resolvable
    tau = np.linspace(-4.5, 4.5, 1000)
    y = 0.17 * np.sin(2.5 * tau)
    # the fit seen in a flight: two 4.9 rad terms 0.004 rad/s apart, cancelling inside the window
    assert not _resolvable(np.array([0.0, 4.9, 0.0, 2.664, -4.74, 0.0, 2.668]), tau, y)
    assert not _resolvable(np.array([0.0, 0.1, 0.0, 2.5, 0.05, 0.0, 2.9]), tau, y)   # 0.4 < 2 pi / 9 s
    assert not _resolvable(np.array([0.0, 0.8, 0.0, 2.5]), tau, y)                   # larger than 2 x range
    assert _resolvable(np.array([0.0, 0.17, 0.0, 2.5, 0.02, 0.0, 4.0]), tau, y)


def test_negligible_terms_do_not_hold_the_estimate_back():
    """A 0.01 rad yaw term at 0.1 Hz (a gimbal's Z-Y-X coupling) needs a 20 s window to resolve;
    with negligible_angle_rad = 0.02 the 8 s window answers, without the term."""
    motion = PlatformMotion(position_m=(0.0, 0.0, 0.3), euler_rad=(0.0, 0.0, 0.0),
                            heave=(SineTerm(0.1, 3.1416, 0.0),), roll=(SineTerm(0.1745, 2.513, 0.7),),
                            yaw=(SineTerm(0.01, 0.628, 0.3),))
    t = np.arange(0.0, 8.0, 1 / 120)
    P, E = platform_pose_series(motion, t)
    rng = np.random.default_rng(0)
    P = P + rng.normal(0, 1e-4, P.shape)
    E = E + rng.normal(0, 2e-4, E.shape)
    assert isinstance(estimate_motion(t, P, E), NotEnoughData)
    est = estimate_motion(t, P, E, EstimatorConfig(negligible_position_m=0.005, negligible_angle_rad=0.02))
    assert isinstance(est, MotionEstimate)
    assert est.motion.terms("yaw") == ()
    assert est.motion.terms("roll")[0].amplitude == pytest.approx(0.1745, rel=0.02)


def test_offsets_moved_to_where_the_deck_is_now():
    from dataclasses import replace

    from gcs.motion_estimator import with_offsets_at
    from planner.platform import platform_state
    from planner.scenario import PlatformMotion, SineTerm
    truth = PlatformMotion((0.1, -0.2, 0.3), (0.02, -0.01, 0.0), heave=(SineTerm(1.0, 3.0, 0.4),),
                           roll=(SineTerm(0.6, 1.5, 0.1),))
    off = replace(truth, position_m=(0.1, -0.2, 0.281), euler_rad=(0.035, -0.01, 0.0))   # 1.9 cm low, 0.86 deg
    t = np.linspace(-0.1, 0.0, 13)
    p = np.array([platform_state(truth, x).position_m for x in t])
    e = np.array([platform_state(truth, x).euler_rad for x in t])
    fixed = with_offsets_at(off, t, p, e)
    assert np.allclose(fixed.position_m, truth.position_m, atol=1e-12)
    assert np.allclose(fixed.euler_rad, truth.euler_rad, atol=1e-12)
    assert fixed.heave == truth.heave and fixed.roll == truth.roll      # amplitudes and phases kept
    # 2 s later the corrected prediction is the truth's; the uncorrected one is 1.9 cm low
    assert platform_state(fixed, 2.0).position_m[2] == pytest.approx(platform_state(truth, 2.0).position_m[2])
    assert platform_state(off, 2.0).position_m[2] == pytest.approx(platform_state(truth, 2.0).position_m[2] - 0.019)
    assert with_offsets_at(off, np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))) is off
