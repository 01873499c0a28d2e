"""How `land fly` flies: FlightSettings and its groups (units in the names; defaults as measured,
bench/RESULTS.md). Plain frozen data: gcs.flight reads it, the CLI and the tests make it."""

from __future__ import annotations

from dataclasses import dataclass

from gcs.flight_logic import FailsafeLimits
from gcs.phase import ClimbAway, DescentSettings, PhaseTimes
from gcs.plan_policy import RequestPolicy
from gcs.planner_worker import SOLVE_HOLD_S
from gcs.preflight import PreflightExpect
from planner.flyable import FlightEnvelope


@dataclass(frozen=True)
class LoopSettings:
    """The setpoint loop."""

    rate_hz: float = 100.0
    odometry_every: int = 2             # ODOMETRY every 2nd tick: 50 Hz
    # the loop thread's SCHED_FIFO priority (None: normal); refused without CAP_SYS_NICE or an
    # rtprio limit, and then the loop runs at normal priority (the run's /events say which). Off by
    # default: on a 2-core host it made the tick quicker but stopped the other processes for 0.2 s.
    rt_priority: int | None = None


@dataclass(frozen=True)
class EstimateSettings:
    """The deck-motion estimate the plans are made on (gcs.motion_estimator)."""

    window_s: float = 20.0              # deck history given to the estimator
    every_s: float = 2.0
    negligible_position_m: float = 0.005    # deck-motion terms smaller than these are left out
    negligible_angle_rad: float = 0.02
    rig_fade_s: float = 1.5             # the rig's fade-in (1 s) and a margin, left out of the estimate
    # replans from the estimate with its offsets moved to the mean residual of this much of the
    # latest deck poses (0: not moved; gcs.motion_estimator.with_offsets_at)
    replan_offset_s: float = 0.0


@dataclass(frozen=True)
class TouchdownRules:
    """When the vehicle is on the deck (gcs.flight_logic.resting_touchdown) and how it settles."""

    band_m: float = 0.005               # resting: the origin this close to its height on the deck (gear height) ...
    still_mps: float = 0.04             # ... and sinking no faster than this relative to the deck ...
    rest_s: float = 0.08                # ... for this long; then the thrust is cut
    approach_s: float = 0.1             # the approach speed reported: over this long before contact
    # the contact reported (its attitude, place and time) is the first tick this close to the
    # resting height: the band's edge comes tens of ms before the contact
    contact_m: float = 0.0015
    # on the deck and no longer sinking into it (within the band, for settle_detect_s): the thrust
    # ramps to zero over settle_s, so the vehicle stays down until its rest is confirmed (at hover
    # thrust it hops on a deck that decelerates under it); undone when it is seen settle_lost_m
    # above the band or off the plate
    settle_detect_s: float = 0.03
    settle_s: float = 0.2
    settle_lost_m: float = 0.02
    deck_half_size_m: float = 0.4


@dataclass(frozen=True)
class FlightSettings:
    """How `land fly` flies."""

    segments: int = 100                 # N of the flight's NLP (replans must be quick)
    envelope: FlightEnvelope = FlightEnvelope()
    rate_mode: bool = True              # PX4 rate mode with the controller's rate command
    use_mrac: bool = True
    loop: LoopSettings = LoopSettings()
    estimate: EstimateSettings = EstimateSettings()
    phases: PhaseTimes = PhaseTimes()   # arming, take-off, hover and touchdown (gcs.phase)
    requests: RequestPolicy = RequestPolicy()   # when plans are asked (gcs.plan_policy)
    # lockstep only: CPU seconds a solve holds the clock still (the longest legitimate request), after
    # which a stuck one lets time move with its CPU time (planner_worker.SOLVE_HOLD_S)
    planner_solve_hold_s: float = SOLVE_HOLD_S
    limits: FailsafeLimits = FailsafeLimits()
    preflight: PreflightExpect = PreflightExpect()   # what the vehicle's set-up must match
    touchdown: TouchdownRules = TouchdownRules()
    descent: DescentSettings = DescentSettings()
    climb_away: ClimbAway = ClimbAway()
    autopilot_velocity_max_age_s: float = 0.05   # LOCAL_POSITION_NED velocity used when this fresh
    max_flight_s: float = 120.0         # from arming; beyond it: climb away and land
    vehicle_body: str = "vehicle"
    deck_body: str = "deck"
