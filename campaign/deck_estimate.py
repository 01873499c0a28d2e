"""A case's deck motion as the flight knows it: estimated from simulated mocap of the deck.

Pure: :func:`deck_samples` turns the case's true deck motion and its mocap model into the deck
poses the flight's estimator would be given (times on the plan's clock, t = 0 at the plan's
start), :func:`estimate_deck` fits them with gcs.motion_estimator as the flight's estimator
process does and makes the motion the flight's planner is asked with, :func:`prediction_error`
compares that motion with the truth at an instant.

The rules, and why (gcs.flight.Flight._submit_fit, _request; gcs.mocap.MocapClient.history):

- The window is the shortest the plan the flight flies first is made on (:func:`flight_window_s`):
  the flight fits the deck every 2 s (FlightSettings.estimate.every_s) and asks its first cold
  plan on the first estimate there is that spans 8 s or more (RequestPolicy.estimate_min_window_s;
  the estimator itself answers only once its slowest term spans 2 periods: 14 s of paper-fig6's
  1 rad/s heave, 8 s of lab-deck's); once that solve is timed, the pull-in asks for one starting
  at least 2 s later (pull_in_min_lead_s), which flies instead. So by that plan's start the
  history spans the first answer's span, the cold solve and at least 2 s (7.6-25 s of hover in
  lab-deck dry runs), at most the 20 s the estimator is given (FlightSettings.estimate.window_s).
- The last fit before the plan's start is given the poses up to :data:`ESTIMATE_AGE_S` before it:
  the waiting plan is refreshed with each new estimate (every 2 s) until 1.5 x the refresh's
  solve + 0.3 s (0.45 s at 0.1 s a refresh) before its start; 1.5 s is about the middle.
- Poses are stamped at their exposure (the client maps frame times jitter-free to the host
  clock), so the mocap's latency does not shift them: it only ages the newest pose there is.
- Frames come at the NatNet emulator's rate (120 Hz); each deck pose is untracked with the case's
  dropout probability (the history holds tracked poses only: they are left out), its position has
  white noise per axis (the case's mocap_position_noise_m, as on the vehicle) and its Euler angles
  white noise per angle (mocap_angle_noise_deg; the emulator turns the pose by a small random
  rotation, which for these tilts is the same to first order).
- The flight's estimator settings (negligible terms left out), and its request: the estimate on
  the plan's clock fitted to the planner's compiled structure (gcs.flight.MOTION_STRUCTURE).
- No plan without an estimate spanning estimate_min_window_s (the flight would keep hovering).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from planner.scenario import PlatformMotion

MOCAP_RATE_HZ = 120.0     # sim.natnet_server.EmulatorConfig's frames per second (the dry run's mocap)
ESTIMATE_AGE_S = 1.5      # the last fit's newest pose, this long before the plan's start (above)
DECK_MOCAP_STREAM = 1     # SeedSequence(flight_seed, spawn_key=(this,)): the deck's mocap noise


@dataclass(frozen=True)
class DeckMocap:
    """How the deck is seen: frames per second, noise (std), latency, the chance a pose is untracked."""

    rate_hz: float = MOCAP_RATE_HZ
    position_noise_m: float = 0.0
    angle_noise_rad: float = 0.0
    latency_s: float = 0.0
    dropout_probability: float = 0.0


@dataclass(frozen=True)
class DeckSamples:
    """Tracked deck poses, oldest first: t (n,) s on the plan's clock, p (n, 3) m world ENU,
    Z-Y-X Euler (n, 3) rad."""

    t_s: np.ndarray
    p_world_m: np.ndarray
    euler_rad: np.ndarray


@dataclass(frozen=True)
class DeckEstimate:
    """The estimator's answer for a case. ``motion``: what the planner is asked with (t from the
    plan's start, in the planner's structure), None when there is no estimate (``reason`` says why)."""

    fitted: bool
    reason: str                       # "" when fitted
    motion: PlatformMotion | None
    window_s: float                   # the tracked poses' span
    n_samples: int                    # tracked poses given to the estimator
    estimate_s: float                 # the fit's wall seconds (the one number that differs run to run)


@dataclass(frozen=True)
class PredictionError:
    """The estimated deck against the true one at an instant: the centre's distance (m) and the
    world-z velocity's difference, estimate - truth (m/s)."""

    position_m: float
    vertical_velocity_mps: float


def deck_rng(flight_seed: int) -> np.random.Generator:
    """The deck mocap's noise and dropouts: a stream of the case's flight seed of its own, so they
    draw nothing from the closed loop's noise or gusts."""
    return np.random.default_rng(np.random.SeedSequence(int(flight_seed), spawn_key=(DECK_MOCAP_STREAM,)))


def first_fit_spans_s(settings) -> list[float]:
    """The spans of deck history the flight fits on while it waits for its first estimate: from
    estimate_min_window_s up every estimate.every_s, to the estimator's window."""
    first, every, last = settings.requests.estimate_min_window_s, settings.estimate.every_s, settings.estimate.window_s
    n = int(math.floor((last - first) / every + 1e-9))
    return [first + k * every for k in range(n + 1)] + ([last] if first + n * every < last - 1e-9 else [])


def flight_window_s(first_answer_s: float, settings) -> float:
    """The deck history the flight's first flown plan is estimated on, at its shortest (above):
    the pull-in's lead after the span the estimator first answered on, at most its window."""
    return min(settings.estimate.window_s, first_answer_s + settings.requests.pull_in_min_lead_s)


def deck_samples(truth: PlatformMotion, mocap: DeckMocap, window_s: float, t_fit_s: float,
                 rng: np.random.Generator) -> DeckSamples:
    """The tracked deck poses a fit at ``t_fit_s`` (plan clock) is given: exposures every
    1 / rate_hz up to the newest one there is (t_fit_s - latency), ``window_s`` of them."""
    from planner.platform import platform_state
    dt = 1.0 / mocap.rate_hz
    t_last = t_fit_s - mocap.latency_s
    n = int(math.floor(window_s * mocap.rate_hz + 1e-9)) + 1
    t = t_last - dt * np.arange(n - 1, -1, -1)
    states = [platform_state(truth, float(x)) for x in t]
    p = np.array([s.position_m for s in states], float)
    e = np.array([s.euler_rad for s in states], float)
    # drawn whole, in a fixed order, whatever is kept: the same case sees the same noise
    p_noise = rng.normal(0.0, 1.0, p.shape) * mocap.position_noise_m
    e_noise = rng.normal(0.0, 1.0, e.shape) * mocap.angle_noise_rad
    tracked = rng.random(n) >= mocap.dropout_probability
    return DeckSamples(t[tracked], (p + p_noise)[tracked], (e + e_noise)[tracked])


def estimate_deck(samples: DeckSamples, settings) -> DeckEstimate:
    """The flight's fit of ``samples`` (gcs.flight_settings.FlightSettings ``settings``: its
    estimator settings and minimum window), as the motion its plan request carries."""
    from gcs.flight import fit_to_structure     # the flight's request: the planner's compiled structure
    from gcs.motion_estimator import EstimatorConfig, MotionEstimate, estimate_motion
    cfg = EstimatorConfig(negligible_position_m=settings.estimate.negligible_position_m,
                          negligible_angle_rad=settings.estimate.negligible_angle_rad)
    n = len(samples.t_s)
    span = float(samples.t_s[-1] - samples.t_s[0]) if n > 1 else 0.0
    if n < 10:    # the flight does not submit fewer (Flight._submit_fit)
        return DeckEstimate(False, f"{n} tracked deck poses in the {settings.estimate.window_s:g} s window",
                            None, span, n, 0.0)
    t0 = time.perf_counter()
    est = estimate_motion(samples.t_s, samples.p_world_m, samples.euler_rad, cfg)
    estimate_s = time.perf_counter() - t0
    if not isinstance(est, MotionEstimate):
        return DeckEstimate(False, est.reason, None, est.window_s, n, estimate_s)
    need = settings.requests.estimate_min_window_s
    if est.window_s < need:
        return DeckEstimate(False, f"the estimate spans {est.window_s:.2f} s, the flight plans on {need:g} s",
                            None, est.window_s, n, estimate_s)
    return DeckEstimate(True, "", fit_to_structure(est.motion_from(0.0)), est.window_s, n, estimate_s)


def prediction_error(estimated: PlatformMotion, truth: PlatformMotion, t_s: float) -> PredictionError:
    """The estimated deck against the truth at ``t_s`` (both on the plan's clock)."""
    from planner.platform import platform_state
    a, b = platform_state(estimated, t_s), platform_state(truth, t_s)
    return PredictionError(float(np.linalg.norm(np.asarray(a.position_m) - np.asarray(b.position_m))),
                           float(a.velocity_mps[2] - b.velocity_mps[2]))
