"""The flight's phases (gcs.flight), as the log and the dashboard name them.

A StrEnum: each member is its own name as a string, so the log (/controller's phase, the phase
events) and code that reads it back (flightlog) see plain strings.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from controller.tracking import Reference
from gcs.flight_logic import Health, min_jerk_reference


class Phase(StrEnum):
    ARMING = "arming"            # streaming "stay on the ground"; OFFBOARD, then arm
    TAKEOFF = "takeoff"          # the climb to the scenario's start
    HOVER = "hover"              # at the start, waiting for the deck estimate and a plan
    EXECUTE = "execute"          # flying the landing's plan (flightlog.topics.PHASE_LANDING)
    FOLLOW = "follow"            # the plan ended above the deck: descending with it
    TOUCHDOWN = "touchdown"      # on the deck: thrust cut, then disarm
    DONE = "done"                # disarmed, or the vehicle handed to the pilot or the autopilot
    CLIMB_AWAY = "climb_away"    # a failsafe: away from the deck, then LAND (or Hold without a fix)
    LAND_MODE = "land_mode"      # the autopilot's LAND mode asked; streaming stopped
    HOLD_MODE = "hold_mode"      # the autopilot's Hold asked (no position fix to land on)


FLYING = (Phase.TAKEOFF, Phase.HOVER, Phase.EXECUTE, Phase.FOLLOW)   # airborne on our setpoints
LANDING = (Phase.EXECUTE, Phase.FOLLOW)                              # on the landing's plan or after it

# What the failsafes judge in each phase. Poses: not while arming (nothing flies yet), nor on the deck
# and after (the thrust cut, only the disarm left, or done): a mocap, planner, rig or flight-box
# failsafe there would lift the vehicle off the deck with a climb-away (found by bench.fault_matrix:
# mocap killed between touchdown and disarm). The planner while a plan may still be asked; the rig
# while the vehicle flies towards or over its deck. The link, the operator and the pilot always.
ON_DECK = frozenset({Phase.TOUCHDOWN, Phase.DONE})
POSES_JUDGED = frozenset(Phase) - {Phase.ARMING} - ON_DECK
PLANNER_JUDGED = frozenset({Phase.ARMING, Phase.TAKEOFF, Phase.HOVER, Phase.EXECUTE})
RIG_JUDGED = frozenset(FLYING)


def judged_health(phase: Phase, h: Health) -> Health:
    """``h`` with what ``phase`` does not judge cleared (failsafe_cause then reads it)."""
    deck_pose = h.deck_pose_age_s if phase in POSES_JUDGED else 0.0
    on_deck = phase in ON_DECK
    return replace(h, vehicle_pose_age_s=h.vehicle_pose_age_s if phase in POSES_JUDGED else 0.0,
                   deck_pose_age_s=deck_pose, planner_failed=h.planner_failed and phase in PLANNER_JUDGED,
                   rig_fault=h.rig_fault if phase in RIG_JUDGED else None,
                   outside_box_m=0.0 if on_deck else h.outside_box_m,
                   tracking_error_m=None if on_deck else h.tracking_error_m)


# ------------------------------------------------------------------ the phases before and after the landing
# Each is a function of plain values returning a PhaseStep: what to track, the phase to enter and the
# commands to ask for. The flight (gcs.flight) applies the step: it sends the commands (once, then
# again while not done), enters the phase, and keeps the positions a phase starts from.


@dataclass(frozen=True)
class PhaseTimes:
    """The phases' durations (FlightSettings holds them)."""

    offboard_after_s: float = 1.2   # stream this long before asking for OFFBOARD (PX4 wants > 1 s at > 2 Hz)
    climb_s: float = 4.0            # take-off: ground to the scenario's start
    hover_min_s: float = 1.0        # at the start before executing (the MRAC adapts)
    cut_thrust_s: float = 0.3       # zero thrust on the deck, then disarm


@dataclass(frozen=True)
class DescentSettings:
    """Tracking the plan into the deck, and the descent after it (controller.tracking)."""

    actuation_delay_s: float = 0.005    # setpoint sent -> acting on the rotors (link + autopilot), predicted over
    # the plan's body rates fed forward this much early: the autopilot's rate loop and the rotors
    # reach a rate ~50 ms after it is asked (TrajectorySampler.reference)
    rate_lead_s: float = 0.05
    descent_mps: float = 0.1            # after the plan (which ends above the deck): sink speed relative to it
    # ... with the thrust along the deck normal (its attitude) this long after the plan's end, then
    # level-ish (a tilted thrust held long pushes the vehicle off a steep deck)
    follow_match_s: float = 0.3
    descent_below_m: float = 0.05       # the descent aims down to this far below the deck surface
    press_depth_m: float = 0.01         # controller.tracking.press_into_deck over the plan's last 0.4 s ...
    # ... as the plan's attitude meets the deck's: full within 2 deg, none beyond 10 (None: always)
    press_align_deg: tuple[float, float] | None = (2.0, 10.0)
    # the feedback across the thrust axis faded out towards the plan's t_f and back in after it
    # over this long (s; 0: never): at t_f the plan's attitude is the deck's
    # (controller.tracking.touchdown_tilt_feedback)
    tilt_align_s: float = 0.2


@dataclass(frozen=True)
class ClimbAway:
    """The climb-away failsafe (gcs.flight_logic.climb_away_target)."""

    up_m: float = 0.5
    duration_s: float = 2.0
    # ... and out beyond the deck plate's corners by this much horizontally (its half diagonal
    # deck_half_size_m x sqrt 2 + this), so that the autopilot's LAND comes down beside the deck
    deck_clear_m: float = 0.3


@dataclass(frozen=True)
class PhaseInputs:
    """What the phases before and after the landing read, each tick."""

    t_phase_s: float               # since the phase began
    p_m: np.ndarray                # the vehicle's position (world ENU, m)
    yaw_rad: float                 # the yaw the flight holds
    offboard: bool                 # the autopilot is in OFFBOARD
    armed: bool
    ground_m: np.ndarray | None = None      # arming: where the vehicle stood when the flight began
    climb_from_m: np.ndarray | None = None  # take-off: where the climb began
    start_m: np.ndarray | None = None       # the scenario's start (the hover point)
    plan_waiting: bool = False     # hover: a solved plan waits for its start
    plan_taken_over: bool = False  # hover: a plan took over while the vehicle still hovered


@dataclass(frozen=True)
class PhaseStep:
    reference: Reference | None    # None: send nothing
    next_phase: Phase | None = None
    text: str = ""                 # the phase event's text
    asks: tuple[str, ...] = ()     # commands: "offboard", "arm", "disarm", "disarm_force", "land", "hold"
    drop_plan: bool = False        # hover: forget the plan that took over too early (the supervisor asks again)
    landed: bool = False           # touchdown: disarmed on the deck
    released: str | None = None    # a failsafe: the mode the pilot took the vehicle into (no mode asked)


def arming_step(i: PhaseInputs, t: PhaseTimes) -> PhaseStep:
    """Stream "stay on the ground" (zero thrust) so that OFFBOARD may be entered; then arm; armed in
    OFFBOARD, climb."""
    ref = Reference.hold(i.ground_m, i.yaw_rad)
    if i.offboard and i.armed:
        return PhaseStep(ref, Phase.TAKEOFF, f"armed in OFFBOARD: climbing to the start {np.round(i.start_m, 3).tolist()} m")
    asks = (("offboard",) if i.t_phase_s >= t.offboard_after_s and not i.offboard else ()) + \
        (("arm",) if i.offboard and not i.armed else ())
    return PhaseStep(ref, asks=asks)


def takeoff_step(i: PhaseInputs, t: PhaseTimes) -> PhaseStep:
    """A minimum-jerk climb to the start over climb_s; then hover."""
    ref = min_jerk_reference(i.t_phase_s, i.climb_from_m, i.start_m, t.climb_s, i.yaw_rad)
    if i.t_phase_s >= t.climb_s:
        return PhaseStep(ref, Phase.HOVER, "hovering at the start; waiting for the deck estimate and a plan")
    return PhaseStep(ref)


def hover_step(i: PhaseInputs, t: PhaseTimes) -> PhaseStep:
    """Hold the start at least hover_min_s; a plan waiting for its start then holds the hover until
    it (the execute phase begins at the plan's start: its events are written at the hand-over, an
    earlier plan may replace it before). A plan that took over while still hovering would start
    from the wrong place: it is dropped and the supervisor asks again."""
    ref = Reference.hold(i.start_m, i.yaw_rad)
    if i.t_phase_s >= t.hover_min_s and i.plan_waiting:
        return PhaseStep(ref, Phase.EXECUTE, drop_plan=True)
    if i.t_phase_s >= t.hover_min_s and i.plan_taken_over:
        return PhaseStep(ref, drop_plan=True)
    return PhaseStep(ref)


DISARM_FORCE_AFTER_S = 3.0     # touchdown: a disarm not done this long after it was first asked is forced


def touchdown_step(i: PhaseInputs, t: PhaseTimes) -> PhaseStep:
    """Zero thrust on the deck for cut_thrust_s, then disarm (forced if not done 3 s later)."""
    if i.t_phase_s < t.cut_thrust_s:
        return PhaseStep(Reference.hold(i.p_m, i.yaw_rad))
    if not i.armed:
        return PhaseStep(None, Phase.DONE, "disarmed on the deck", landed=True)
    force = ("disarm_force",) if i.t_phase_s > t.cut_thrust_s + DISARM_FORCE_AFTER_S else ()
    return PhaseStep(Reference.hold(i.p_m, i.yaw_rad), asks=("disarm",) + force)


STEPS = {Phase.ARMING: arming_step, Phase.TAKEOFF: takeoff_step, Phase.HOVER: hover_step,
         Phase.TOUCHDOWN: touchdown_step}


# ------------------------------------------------------------------ the landing: execute and follow
class Track(StrEnum):
    """What the landing tracks this tick (the flight builds the reference: it holds the plan and the
    deck estimate)."""

    HERE = "here"          # hold where the vehicle is (touchdown: the thrust is cut next)
    START = "start"        # hold the scenario's start (no plan has taken over yet)
    PLAN = "plan"          # the active plan at its time
    FOLLOW = "follow"      # descend with the deck to LandingStep.follow_height_m
    NOTHING = "nothing"    # send nothing (a failsafe is taken)


@dataclass(frozen=True)
class LandingInputs:
    """What the execute and follow phases read, each tick."""

    phase: Phase                   # EXECUTE or FOLLOW
    t_plan_s: float | None         # since the active plan's start (None: no plan has taken over)
    t_f_s: float                   # the active plan's t_f (s)
    height_m: float | None         # the vehicle above the deck in this frame (None: no deck pose)
    gear_height_m: float           # that height at rest on the deck
    follow_h0_m: float             # follow: the height the descent began from
    settling: bool                 # on the deck, the thrust ramping to zero
    touched_down: bool             # resting on the deck (gcs.flight_logic.resting_touchdown)


@dataclass(frozen=True)
class LandingStep:
    track: Track
    next_phase: Phase | None = None
    text: str = ""                 # the phase event's text
    press: bool = False            # PLAN: pressed into the deck (controller.tracking.press_into_deck)
    follow_h0_m: float = 0.0       # the descent's start height, from here on
    follow_height_m: float = 0.0   # FOLLOW: the height above the deck to track
    match_attitude: bool = False   # FOLLOW: the thrust along the deck normal
    failsafe: tuple[str, str] | None = None   # (cause, reason) to take after next_phase


def landing_step(i: LandingInputs, d: DescentSettings) -> LandingStep:
    """Resting on the deck: touchdown. Else the plan until its t_f (pressed into the deck when a deck
    pose is seen and the vehicle has no landing gear); then the descent with the deck, from where
    the vehicle is (no catch-up dive), aiming below the surface; a planner failure when that
    descent has had a second more than it needs."""
    if i.touched_down:
        return LandingStep(Track.HERE, Phase.TOUCHDOWN, "touchdown: thrust cut", follow_h0_m=i.follow_h0_m)
    if i.t_plan_s is None:
        return LandingStep(Track.START, follow_h0_m=i.follow_h0_m)
    if i.t_plan_s <= i.t_f_s:
        return LandingStep(Track.PLAN, press=d.press_depth_m > 0 and i.height_m is not None and i.gear_height_m == 0.0,
                           follow_h0_m=i.follow_h0_m)
    nxt, text, h0 = None, "", i.follow_h0_m
    if i.phase == Phase.EXECUTE:
        h = i.gear_height_m if i.height_m is None else i.height_m
        h0 = min(max(h, 0.0), i.gear_height_m + 0.05)
        nxt, text = Phase.FOLLOW, f"plan ended {h0 * 100:.1f} cm above the deck: descending at {d.descent_mps:g} m/s"
    t_after = i.t_plan_s - i.t_f_s
    if t_after > (h0 + d.descent_below_m) / d.descent_mps + 1.0:
        return LandingStep(Track.NOTHING, nxt, text, follow_h0_m=h0,
                           failsafe=("planner_failed", f"no touchdown {t_after:.1f} s after the plan's end"))
    return LandingStep(Track.FOLLOW, nxt, text, follow_h0_m=h0,
                       follow_height_m=max(-d.descent_below_m, h0 - d.descent_mps * t_after),
                       match_attitude=t_after <= d.follow_match_s or i.settling)


# ------------------------------------------------------------------ the failsafes' phases
HANDED_ASK_S = 5.0     # LAND or Hold asked: given up on the autopilot showing it after this long


@dataclass(frozen=True)
class FailsafeInputs:
    """What the failsafe phases (climb-away, LAND and Hold asked) read, each tick."""

    phase: Phase
    t_phase_s: float
    has_fix: bool                  # a fresh position (mocap, or the autopilot's estimate in the climb)
    mocap_fix: bool                # mocap itself is fresh
    in_mode: bool                  # LAND_MODE / HOLD_MODE: the autopilot shows that mode
    armed: bool
    pilot_mode: str | None = None  # the mode the pilot took the vehicle into (None: not taken)
    climb_from_m: np.ndarray | None = None   # climb-away: where the climb began
    climb_to_m: np.ndarray | None = None     # ... and where it ends
    yaw_rad: float = 0.0


def hand_to_autopilot(mocap_fix: bool, why_not: str) -> PhaseStep:
    """LAND on a mocap fix; without one Hold (never LAND blind: the pilot or the operator lands it)."""
    if mocap_fix:
        return PhaseStep(None, Phase.LAND_MODE, "failsafe: LAND requested, streaming stopped", asks=("land",))
    return PhaseStep(None, Phase.HOLD_MODE, f"failsafe: Hold requested ({why_not}), streaming stopped: land it by hand",
                     asks=("hold",))


FAILSAFE_PHASES = (Phase.CLIMB_AWAY, Phase.LAND_MODE, Phase.HOLD_MODE)
# the phases that hand the vehicle to an autopilot mode: (the mode asked, its name in the messages)
HANDED_MODES = {Phase.HOLD_MODE: ("hold", "Hold"), Phase.LAND_MODE: ("land", "LAND")}


def failsafe_step(i: FailsafeInputs, c: ClimbAway) -> PhaseStep:
    """The pilot's take-over ends it (no mode asked). Climb-away: a minimum-jerk climb while a fix
    lasts, for the climb's duration and half a second, then LAND (Hold without mocap); never a
    setpoint without a fix. LAND or Hold asked: asked again until the autopilot shows it, for
    HANDED_ASK_S at most, or until disarmed."""
    if i.pilot_mode is not None and i.phase in FAILSAFE_PHASES:
        return PhaseStep(None, Phase.DONE, f"the pilot has the vehicle ({i.pilot_mode}): streaming stopped, no mode asked",
                         released=i.pilot_mode)
    if i.phase == Phase.CLIMB_AWAY:
        if not i.has_fix:
            return hand_to_autopilot(i.mocap_fix, "no fresh position fix")
        if i.t_phase_s >= c.duration_s + 0.5:
            return hand_to_autopilot(i.mocap_fix, "mocap still stale after the climb")
        return PhaseStep(min_jerk_reference(i.t_phase_s, i.climb_from_m, i.climb_to_m, c.duration_s, i.yaw_rad))
    handed = HANDED_MODES.get(i.phase)
    if handed is None:
        return PhaseStep(None)
    mode, shown = handed
    if i.in_mode or i.t_phase_s > HANDED_ASK_S or not i.armed:
        return PhaseStep(None, Phase.DONE, f"failsafe handed to the autopilot's {shown}" if i.armed else "disarmed")
    return PhaseStep(None, asks=(mode,))
