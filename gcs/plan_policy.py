"""When the flight asks the planner for a plan: a pure function of plain values.

The supervisor (:meth:`gcs.flight.Flight.supervise`) calls :func:`next_request` every 50 ms with
what it holds (:class:`RequestState`) and turns the answer into a request: the start state, the
guess and the warm start are its business, what to ask and for when are this module's.

* **cold**: hovering with no plan in hand, a plan starting far enough ahead for the slowest solve;
* **pull_in**: a plan waits long for its start; once cold solves are timed, an earlier one;
* **refresh**: the waiting plan again, same start and instant, from a newer deck estimate;
* **replan**: while the landing flies, from the plan's own state at the hand-over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from gcs.phase import Phase


@dataclass(frozen=True)
class RequestPolicy:
    """The request rules' settings (FlightSettings.requests)."""

    estimate_min_window_s: float = 8.0  # no plan on a shorter deck history (a still deck fits "constant")
    replan_every_s: float = 0.5         # at most one request per this
    # Replans while the landing flies start on the flown plan (its state at the hand-over), guessed
    # from its rest and held to the landing's approach from where it began. While the vehicle holds
    # for the plan's start the plan is refreshed warm with each new deck estimate.
    replan_in_flight: bool = True
    handover_lead_s: float = 0.6        # a replan starts at least this far ahead of asking ...
    first_replan_lead_s: float = 1.0    # ... the landing's first one this far (no replan timed yet)
    first_plan_lead_s: float = 13.0     # a plan asked in the hover starts this far ahead (2 guesses x 6 s + 1 s)
    # once a cold solve is timed, a plan waiting longer than this lead plus the margin is replaced
    # by one asked pull_in_factor x the slowest cold solve ahead (pull_in_lead_s)
    pull_in: bool = True
    pull_in_factor: float = 2.0
    pull_in_min_lead_s: float = 2.0
    pull_in_margin_s: float = 1.0
    planner_stuck_s: float = 16.0       # a request unanswered this long: the planner is restarted (2 guesses x 6 s + slack)
    no_replan_last_s: float = 0.8       # no replans this close to t_f (a late jump near the deck helps nobody)


class RequestKind(StrEnum):
    COLD = "cold"
    PULL_IN = "pull_in"     # a cold request for an earlier start; the waiting plan stays in hand
    REFRESH = "refresh"
    REPLAN = "replan"


@dataclass(frozen=True)
class HeldPlan:
    """A plan the flight holds: its start on the monotonic clock and its length."""

    t0_ns: int
    t_f_s: float


@dataclass(frozen=True)
class RequestState:
    """What the policy reads."""

    phase: Phase
    now_ns: int
    last_request_s: float              # when the last request was asked (s; -inf before the first)
    estimate_window_s: float | None    # the deck estimate's history (None: no estimate yet)
    estimate_is_new: bool              # the estimate is not the one the last request used
    busy: bool                         # a request in flight, or answers not yet taken by the loop
    taken_over: bool                   # a plan has taken over from the hover (the loop flies it)
    pending: HeldPlan | None           # a solved plan waiting for its start
    flown: HeldPlan | None             # the plan the loop last flew a sample of
    cold_solves_s: tuple[float, ...] = ()      # times of the solves so far, by kind
    refresh_solves_s: tuple[float, ...] = ()
    replan_solves_s: tuple[float, ...] = ()


@dataclass(frozen=True)
class Ask:
    """A request to send: its kind and the plan's start. A replan starts ``t_plan_s`` into the
    pending plan (``on_pending``) or into the flown one."""

    kind: RequestKind
    t0_ns: int
    on_pending: bool = False
    t_plan_s: float = math.nan


def pull_in_lead_s(waiting_s: float, cold_solves_s, *, min_lead_s: float, factor: float,
                   margin_s: float) -> float | None:
    """A plan waits ``waiting_s`` for its start in the hover: the lead of an earlier cold plan worth
    asking for, or None. The first plan's lead covers the slowest solve a request may take; once
    cold solves have been timed, one asked ``factor`` x the slowest of them (at least ``min_lead_s``)
    ahead lands sooner. The waiting plan stays in hand meanwhile: if the earlier one fails or comes
    late, the waiting one flies at its own start (so the earlier start must beat it by ``margin_s``)."""
    if not cold_solves_s:
        return None
    lead_s = max(min_lead_s, factor * max(cold_solves_s))
    return lead_s if waiting_s > lead_s + margin_s else None


def first_plan_lead_s(p: RequestPolicy, cold_solves_s) -> float:
    """How far ahead a plan asked in the hover starts: room for the slowest cold solve (two
    guesses of up to 6 s each; a plan asked 8 s ahead once came 4.3 s after its start), at most
    the planner's stuck limit once solves are timed."""
    if not cold_solves_s:
        return p.first_plan_lead_s
    return max(p.first_plan_lead_s, min(1.5 * max(cold_solves_s) + 0.3, p.planner_stuck_s))


def next_request(p: RequestPolicy, st: RequestState) -> Ask | None:
    """The request to send now, or None."""
    if st.estimate_window_s is None or st.estimate_window_s < p.estimate_min_window_s or st.busy:
        return None
    now = st.now_ns
    due = now * 1e-9 - st.last_request_s >= p.replan_every_s
    waiting = st.phase in (Phase.HOVER, Phase.EXECUTE) and not st.taken_over and st.pending is not None
    if st.phase == Phase.HOVER and st.pending is None:
        return Ask(RequestKind.COLD, now + int(first_plan_lead_s(p, st.cold_solves_s) * 1e9))
    if p.pull_in and waiting and due:
        lead = pull_in_lead_s((st.pending.t0_ns - now) * 1e-9, st.cold_solves_s, min_lead_s=p.pull_in_min_lead_s,
                              factor=p.pull_in_factor, margin_s=p.pull_in_margin_s)
        if lead is not None:
            return Ask(RequestKind.PULL_IN, now + int(lead * 1e9))
    if (waiting and st.estimate_is_new and due
            and (st.pending.t0_ns - now) * 1e-9 > 1.5 * max(st.refresh_solves_s, default=1.5) + 0.3):
        # the cold plan predicted the deck ~13 s ahead; the landing's replans come too late to
        # correct it when one is dropped
        return Ask(RequestKind.REFRESH, st.pending.t0_ns)
    if st.phase == Phase.EXECUTE and p.replan_in_flight and due and st.flown is not None:
        # from a moving start a warm replan takes 0.5-0.9 s (a refresh in the hover, 0.05-0.1 s)
        lead = max(p.handover_lead_s, 1.2 * max(st.replan_solves_s)) if st.replan_solves_s else p.first_replan_lead_s
        t_h = now + int(lead * 1e9)
        plan, on_pending = st.flown, False
        if st.pending is not None:
            # a plan waiting for its start flies at t_h if it starts before: start on it (started on
            # the plan flying now, one asked in that wait began 4 cm off the vehicle); one that
            # starts later would be replaced unflown: wait for it
            if st.pending.t0_ns > t_h:
                return None
            plan, on_pending = st.pending, True
        t_plan = (t_h - plan.t0_ns) * 1e-9
        if plan.t_f_s - t_plan < p.no_replan_last_s:
            return None
        return Ask(RequestKind.REPLAN, t_h, on_pending, t_plan)
    return None
