"""The flight's phases (gcs.flight), as the log and the dashboard name them.

A StrEnum: each member is its own name as a string, so the log (/controller's phase, the phase
events) and code that reads it back (flightlog) see plain strings.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from controller.tracking import Reference
from gcs.flight_logic import min_jerk_reference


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
    asks: tuple[str, ...] = ()     # commands: "offboard", "arm", "disarm", "disarm_force"
    drop_plan: bool = False        # hover: forget the plan that took over too early (the supervisor asks again)
    landed: bool = False           # touchdown: disarmed on the deck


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
