"""``land identify``'s reading of a recorded flight: the airborne part of its setpoints and mocap
poses handed to :func:`controller.identify.identify_thrust`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.identify import IdentifyError, ThrustFit, identify_thrust
from flightlog.reader import read_run
from flightlog.series import FlightData, extract

LIFTED_M = 0.1          # airborne: this far above where the vehicle stood when the log began ...
BEFORE_CONTACT_S = 0.2  # ... and until this long before the deck contact (its force is not thrust)
END_KINDS = ("settle", "touchdown", "failsafe")   # the first of these ends the samples


@dataclass(frozen=True)
class RunFit:
    fit: ThrustFit
    t_from_s: float     # the span used, s on the review's time axis
    t_to_s: float


def airborne_span(data: FlightData) -> tuple[float, float]:
    """(from, to) s of the flight's airborne part with setpoints streamed; IdentifyError if none."""
    veh, sp = data.vehicle, data.setpoints
    if veh is None or len(veh.t_s) == 0 or sp is None or len(sp.t_sent_s) == 0:
        raise IdentifyError("the log has no /vehicle/pose or no /setpoint: identify needs a flight of land fly")
    takeoff = [e.t_s for e in data.events if e.kind == "phase" and e.fields.get("phase") == "takeoff"]
    if takeoff:     # from the ground: once it has lifted off
        k0 = int(np.searchsorted(veh.t_s, takeoff[0]))
        lifted = np.flatnonzero(veh.p_m[k0:, 2] > veh.p_m[min(k0, len(veh.t_s) - 1), 2] + LIFTED_M)
        if lifted.size == 0:
            raise IdentifyError(f"the vehicle never rose {LIFTED_M:g} m after its take-off: no airborne samples")
        t0 = float(veh.t_s[k0 + lifted[0]])
    else:           # the log began in the air
        t0 = max(float(veh.t_s[0]), float(sp.t_sent_s[0]))
    ends = [e.t_s - BEFORE_CONTACT_S for e in data.events if e.kind in END_KINDS and e.t_s > t0]
    t1 = min([float(sp.t_sent_s[-1]), *ends])
    if not t1 > t0:
        raise IdentifyError("no airborne samples before the first settle, touchdown or failsafe")
    return t0, t1


def identify_run(run_dir: str | Path, *, mass_kg: float | None = None, thrust_max_n: float | None = None,
                 quadratic: float | None = None) -> RunFit:
    data = extract(read_run(run_dir).mcap.messages)
    t0, t1 = airborne_span(data)
    veh, sp = data.vehicle, data.setpoints
    pv = (veh.t_s >= t0) & (veh.t_s <= t1)
    ps = (sp.t_sent_s >= t0 - 0.2) & (sp.t_sent_s <= t1)
    fit = identify_thrust(sp.t_sent_s[ps], sp.thrust_norm[ps], veh.t_s[pv], veh.p_m[pv], veh.q_wxyz[pv],
                          mass_kg=mass_kg, thrust_max_n=thrust_max_n, quadratic=quadratic)
    return RunFit(fit, t0, t1)
