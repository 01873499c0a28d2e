"""The landing as the review shows it: its time window, the vehicle's height over the deck, and
labelled spans (flight phases, autopilot modes). Pure functions of :class:`FlightData` arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightlog import topics as T
from flightlog.series import FlightData


@dataclass(frozen=True)
class Span:
    t0_s: float
    t1_s: float
    label: str


def touchdown_t(data: FlightData) -> float | None:
    """The first touchdown event's time (s on the run's axis), or None."""
    return next((e.t_s for e in data.events if e.kind == T.EVENT_TOUCHDOWN), None)


def landing_window(data: FlightData, margin_s: float = 1.0) -> tuple[float, float] | None:
    """(t0, t1) s: from ``margin_s`` before the landing started (its last span of the landing
    phase before touchdown, topics.PHASE_LANDING; without phases, the start of the plan flown
    into touchdown) to ``margin_s`` after touchdown (without one, after that plan's end). None
    without a plan."""
    if not data.plans:
        return None
    td = touchdown_t(data)
    started = [p for p in data.plans if td is None or p.t0_s <= td]
    p = max(started or data.plans, key=lambda r: r.t0_s)
    start = p.t0_s
    c = data.controller
    if c is not None and c.phase is not None:
        landing = [s for s in spans(c.t_s, c.phase) if s.label == T.PHASE_LANDING and (td is None or s.t0_s <= td)]
        if landing:
            start = landing[-1].t0_s
    end = td if td is not None else p.t0_s + p.t_f_s
    return start - margin_s, end + margin_s


def height_over_deck(data: FlightData) -> tuple[np.ndarray, np.ndarray] | None:
    """(t_s, height m): the vehicle's z less the deck's z at the vehicle's pose times (the deck's
    interpolated), world ENU; None without both bodies. Vertical, not along the deck's normal."""
    v, d = data.vehicle, data.deck
    if v is None or d is None or d.t_s.size < 2:
        return None
    inside = (v.t_s >= d.t_s[0]) & (v.t_s <= d.t_s[-1])
    t = v.t_s[inside]
    return t, v.p_m[inside, 2] - np.interp(t, d.t_s, d.p_m[:, 2])


def spans(t_s, labels) -> tuple[Span, ...]:
    """Runs of equal labels as spans; each runs to the next label's first sample (the last to the
    last sample). Empty labels end a span and start none."""
    t = np.asarray(t_s, float)
    lab = [str(x) for x in labels]
    out: list[Span] = []
    i = 0
    while i < len(lab):
        j = i
        while j + 1 < len(lab) and lab[j + 1] == lab[i]:
            j += 1
        if lab[i]:
            out.append(Span(float(t[i]), float(t[j + 1] if j + 1 < len(lab) else t[j]), lab[i]))
        i = j + 1
    return tuple(out)
