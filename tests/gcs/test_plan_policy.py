"""gcs.plan_policy: when the flight asks for plans, on plain values (no threads, no planner)."""

import math
from dataclasses import replace

import pytest

from flightlog.topics import PHASE_LANDING
from gcs.phase import Phase
from gcs.plan_policy import (HeldPlan, RequestKind, RequestPolicy, RequestState, first_plan_lead_s, next_request,
                             pull_in_lead_s)

P = RequestPolicy()
S = 1_000_000_000
NOW = 1000 * S


def state(**kw) -> RequestState:
    base = dict(phase=Phase.HOVER, now_ns=NOW, last_request_s=-math.inf, estimate_window_s=10.0,
                estimate_is_new=True, busy=False, taken_over=False, pending=None, flown=None)
    return RequestState(**{**base, **kw})


def test_phases_are_the_logs_strings():
    assert Phase.EXECUTE == "execute" == PHASE_LANDING
    assert f"{Phase.CLIMB_AWAY}" == "climb_away" and Phase("hover") is Phase.HOVER


def test_no_request_without_a_long_enough_estimate_or_while_the_planner_is_busy():
    assert next_request(P, state(estimate_window_s=None)) is None
    assert next_request(P, state(estimate_window_s=P.estimate_min_window_s - 0.1)) is None
    assert next_request(P, state(busy=True)) is None
    assert next_request(P, state(estimate_window_s=P.estimate_min_window_s)).kind == RequestKind.COLD


def test_the_first_plan_leaves_room_for_the_slowest_solve():
    ask = next_request(P, state())
    assert ask.kind == RequestKind.COLD and ask.t0_ns == NOW + 13 * S
    # once solves are timed: 1.5 x the slowest + 0.3 s, never under the first lead nor over the stuck limit
    assert first_plan_lead_s(P, (2.0,)) == 13.0
    assert first_plan_lead_s(P, (10.0, 4.0)) == pytest.approx(15.3)
    assert first_plan_lead_s(P, (20.0,)) == P.planner_stuck_s
    assert next_request(P, state(cold_solves_s=(10.0,))).t0_ns == NOW + int(15.3 * S)
    # no cold request while not hovering, nor while a plan waits
    assert next_request(P, state(phase=Phase.TAKEOFF)) is None


def test_a_waiting_plan_is_pulled_in_once_a_cold_solve_is_timed():
    waiting = HeldPlan(NOW + 11 * S, 3.0)
    ask = next_request(P, state(pending=waiting, cold_solves_s=(1.2, 1.7)))
    assert ask.kind == RequestKind.PULL_IN and ask.t0_ns == NOW + int(3.4 * S)
    # not within replan_every_s of the last request
    assert next_request(P, state(pending=waiting, cold_solves_s=(1.7,), last_request_s=NOW / S - 0.4)) is None
    # switched off: the waiting plan is refreshed instead (a newer estimate)
    ask = next_request(replace(P, pull_in=False), state(pending=waiting, cold_solves_s=(1.7,)))
    assert ask.kind == RequestKind.REFRESH and ask.t0_ns == waiting.t0_ns


def test_pull_in_lead():
    kw = dict(min_lead_s=2.0, factor=2.0, margin_s=1.0)
    # nothing timed yet: the first plan's own lead stands
    assert pull_in_lead_s(11.0, [], **kw) is None
    # twice the slowest timed cold solve ahead, at least the minimum
    assert pull_in_lead_s(11.0, [1.2, 1.7], **kw) == pytest.approx(3.4)
    assert pull_in_lead_s(11.0, [0.3], **kw) == pytest.approx(2.0)
    # only when the earlier start beats the waiting one by the margin
    assert pull_in_lead_s(4.3, [1.7], **kw) is None
    assert pull_in_lead_s(4.5, [1.7], **kw) == pytest.approx(3.4)
    # a slow solve leaves the waiting plan alone
    assert pull_in_lead_s(11.0, [5.5], **kw) is None


def test_the_waiting_plan_is_refreshed_from_a_newer_estimate_while_there_is_time():
    # 4 s to its start: too soon for a pull-in (2 x 1.7 + 1 > 4), room for a refresh (1.5 x 0.1 + 0.3)
    waiting = HeldPlan(NOW + 4 * S, 3.0)
    kw = dict(pending=waiting, cold_solves_s=(1.7,), refresh_solves_s=(0.1,))
    ask = next_request(P, state(**kw))
    assert ask.kind == RequestKind.REFRESH and ask.t0_ns == waiting.t0_ns
    assert next_request(P, state(**kw, estimate_is_new=False)) is None
    # untimed refreshes count as 1.5 s: 0.4 s to the start is too late
    assert next_request(P, state(pending=HeldPlan(NOW + int(0.4 * S), 3.0))) is None
    # the plan waits in the execute phase too (the hover held until its start)
    assert next_request(P, state(**kw, phase=Phase.EXECUTE)).kind == RequestKind.REFRESH
    # once it has taken over, the landing's replans follow it instead
    assert next_request(P, state(**kw, phase=Phase.EXECUTE, taken_over=True)) is None


def test_replans_in_flight_start_ahead_on_the_plan_they_will_replace():
    flown = HeldPlan(NOW - 1 * S, 3.0)       # 1 s into a 3 s plan
    ask = next_request(P, state(phase=Phase.EXECUTE, taken_over=True, flown=flown))
    # untimed: first_replan_lead_s ahead, 2 s into the plan
    assert ask.kind == RequestKind.REPLAN and not ask.on_pending
    assert ask.t0_ns == NOW + int(P.first_replan_lead_s * S) and ask.t_plan_s == pytest.approx(2.0)
    # timed: 1.2 x the slowest replan, at least the hand-over lead
    ask = next_request(P, state(phase=Phase.EXECUTE, taken_over=True, flown=flown, replan_solves_s=(0.3, 0.7)))
    assert ask.t0_ns == NOW + int(0.84 * S) and ask.t_plan_s == pytest.approx(1.84)
    ask = next_request(P, state(phase=Phase.EXECUTE, taken_over=True, flown=flown, replan_solves_s=(0.1,)))
    assert ask.t0_ns == NOW + int(P.handover_lead_s * S)
    # none this close to t_f: 3.0 - 2.3 < 0.8
    assert next_request(P, state(phase=Phase.EXECUTE, taken_over=True, flown=HeldPlan(NOW - int(1.3 * S), 3.0))) is None
    assert next_request(replace(P, replan_in_flight=False),
                        state(phase=Phase.EXECUTE, taken_over=True, flown=flown)) is None


def test_a_replan_starts_on_the_plan_that_will_be_flying_at_its_start():
    flown = HeldPlan(NOW - 1 * S, 3.0)
    # a plan waiting to take over 0.5 s from now flies at the replan's start (1 s): start on it
    ask = next_request(P, state(phase=Phase.EXECUTE, taken_over=True, flown=flown,
                                pending=HeldPlan(NOW + S // 2, 2.5)))
    assert ask.on_pending and ask.t_plan_s == pytest.approx(0.5)
    # one that takes over after it would be replaced unflown: wait for it
    assert next_request(P, state(phase=Phase.EXECUTE, taken_over=True, flown=flown,
                                 pending=HeldPlan(NOW + 2 * S, 2.5))) is None
