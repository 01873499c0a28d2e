"""A case's replans: the flight's policy asked at its cadence, answers on the latency model's time,
late ones dropped; and the closed loop flying the plan handed over."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from campaign.replans import FlightReplans
from gcs.planner_worker import solve_charge_s
from planner.scenario import load_scenario, scenarios_dir
from sim.vehicle_closed_loop import polynomial_landing_trajectory

SC = load_scenario(scenarios_dir() / "lab-deck.toml")
VARIABLES = 2000


@dataclass
class _Sol:
    success: bool


class _Nlp:
    def __init__(self):
        self.iterations_total = 0
        self.lbx = np.zeros(VARIABLES)


class FakeReplanner:
    """Answers every replan with a stand-in plan as long as what is left of the plan replanned
    (the guess's t_f), after ``iterations`` iterations."""

    def __init__(self, iterations: int, success: bool = True):
        self.nlp, self.iterations, self.success, self.calls = _Nlp(), iterations, success, []

    def replan(self, start, motion, t0_s, obstacles, allow_warm, approach_share, guess):
        self.calls.append((start, allow_warm, approach_share))
        self.nlp.iterations_total += self.iterations
        return _Sol(self.success), polynomial_landing_trajectory(SC, guess.t_f_s, 60), 0.0, allow_warm


def _run(rp, t_f_s=3.0, until_s=3.0):
    first = polynomial_landing_trajectory(SC, t_f_s, 60)
    h = FlightReplans(rp, first, SC.platform, (), None, 20.0, 1.0)
    flown = [(k * 0.01, *h(k * 0.01)) for k in range(int(round(until_s / 0.01)))]   # the loop's ticks
    return first, h, flown


def test_replans_are_asked_from_the_plans_start_and_the_latest_on_time_takes_over_at_its_start():
    rp = FakeReplanner(iterations=10)      # 0.07 s on the model: well within the leads
    first, h, flown = _run(rp)
    by_t = {k: (traj, t0) for k, (_, traj, t0) in enumerate(flown)}
    # asked at 0 for 1.0 s ahead, on the plan's own state there, warm from the plan it replans
    start, warm, _ = rp.calls[0]
    from controller.tracking import TrajectorySampler
    assert np.allclose(start.position_m, TrajectorySampler(first).row(1.0)[0:3], atol=1e-12) and warm
    assert not np.allclose(start.position_m, first.position_m[0], atol=0.05)
    # asked again at 0.5 for 1.1 (0.6 s ahead) on the plan waiting for 1.0: its answer (at 0.57)
    # replaces the waiting one, as Flight._accept does, so the first plan flies to 1.1
    assert all(by_t[k][0] is first for k in range(110))
    assert by_t[110][0] is not first and by_t[110][1] == pytest.approx(1.1)


def test_replans_come_at_most_every_half_second_and_none_in_the_last_0_8_s():
    rp = FakeReplanner(iterations=10)
    _, h, flown = _run(rp, until_s=6.0)
    c = h.counts
    assert c.asked == len(rp.calls) and c.late == 0 and c.failed == 0
    # the landing ends at 3 s: asked at 0, 0.5, 1.0, 1.5 (each for 1 s ahead, then 0.6 s) and no more once
    # less than 0.8 s of plan would be left at the hand-over
    # (the first is replaced before its start by the second, asked on it)
    assert c.asked == 4 and c.taken_over == 3
    assert flown[-1][1].t_f_s + flown[-1][2] == pytest.approx(3.0, abs=0.02)


def test_a_replan_slower_than_its_lead_is_late_and_the_flown_plan_stays():
    rp = FakeReplanner(iterations=120)   # > 1 s on the model (the first lead), so every one comes late
    assert solve_charge_s(120, VARIABLES) > 1.2
    first, h, flown = _run(rp)
    assert h.counts.asked >= 1 and h.counts.late == h.counts.asked and h.counts.taken_over == 0
    assert all(traj is first for _, traj, _ in flown)


def test_a_failed_replan_is_counted_and_the_flown_plan_stays():
    rp = FakeReplanner(iterations=10, success=False)
    first, h, flown = _run(rp)
    assert h.counts.failed == h.counts.asked >= 1 and all(traj is first for _, traj, _ in flown)


def test_a_short_plan_is_not_replanned():
    rp = FakeReplanner(iterations=10)
    _, h, _ = _run(rp, t_f_s=1.7)      # asked at 0 for 1.0 s in: 0.7 s left, under the 0.8 s rule
    assert h.counts.asked == 0


def test_the_closed_loop_flies_the_plan_handed_over_from_its_start():
    from controller.tracking import TrajectorySampler, make_controller
    from sim.vehicle import vehicle_params_from_scenario
    from sim.vehicle_closed_loop import LoopTiming, fly_trajectory
    a = polynomial_landing_trajectory(SC, 3.0)
    b = polynomial_landing_trajectory(SC, 3.2)
    truth = vehicle_params_from_scenario(SC.vehicle)
    fly = lambda plans: fly_trajectory(a, SC, truth, make_controller(SC.vehicle, use_mrac=False),  # noqa: E731
                                       timing=LoopTiming(t_hover_s=0.5), plans=plans)
    plain, same = fly(None), fly(lambda t: (a, 0.0))
    # a hook that never replans changes nothing
    assert np.array_equal(plain.position_m, same.position_m) and plain.rms_position_error_m == same.rms_position_error_m
    switched = fly(lambda t: (a, 0.0) if t < 0.5 else (b, 0.5))
    k = int(np.argmin(np.abs(switched.t_s - 1.0)))
    assert switched.reference_m[k] == pytest.approx(TrajectorySampler(b).reference(0.5).position_m, abs=1e-9)
    k0 = int(np.argmin(np.abs(switched.t_s - 0.4)))
    assert np.array_equal(switched.reference_m[k0], plain.reference_m[k0])
