"""The flight's phases (gcs.flight), as the log and the dashboard name them.

A StrEnum: each member is its own name as a string, so the log (/controller's phase, the phase
events) and code that reads it back (flightlog) see plain strings.
"""

from __future__ import annotations

from enum import StrEnum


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
