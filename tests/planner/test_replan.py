"""Replans from inside a landing (planner.api.Replanner with a tail guess and the landing's approach).

A replan asked while a plan is flown starts on that plan (its state at the hand-over instant) and
must land at about the same instant: the time-optimal rest of a time-optimal plan is its tail.
"""

from dataclasses import replace

import numpy as np
import pytest

from controller.tracking import TrajectorySampler
from gcs.flight_logic import replan_approach_share, start_on_plan
from planner.api import Replanner
from planner.flyable import FlightEnvelope, flyable
from planner.guess import tail_guess
from planner.nlp import SolverOptions, approach_first_sample
from planner.scenario import load_scenario, scenarios_dir
from tests.planner.test_flyable import _approach_margins

N = 100
T0_DECK_S = 3.5     # a deck phase at which warm-starting from the last solution found a 1.6 x longer "rest"
HANDOVER_S = 1.0


def _landing(envelope: FlightEnvelope = FlightEnvelope()):
    sc = flyable(load_scenario(scenarios_dir() / "lab-deck.toml"), envelope)
    rp = Replanner(sc.vehicle, N, sc.platform, 0, SolverOptions(max_iter=1000, max_wall_time_s=20.0),
                   approach=sc.planner.approach)
    sol, traj, _, _ = rp.replan(sc.start, sc.platform, T0_DECK_S, allow_warm=False)
    assert sol.success, sol.status
    return sc, rp, sol, traj


@pytest.fixture(scope="module")
def landing():
    return _landing()


@pytest.fixture(scope="module")
def landing_without_clearance():
    """The problem before the approach kept the rotors clear of the deck (planner.flyable)."""
    return _landing(FlightEnvelope(deck_clearance=False))


def test_tail_guess_is_the_rest_of_the_plan():
    t = np.linspace(0.0, 2.0, 41)
    p = np.column_stack([t ** 2, np.sin(t), 0.5 * t])
    v = np.column_stack([2 * t, np.cos(t), np.full_like(t, 0.5)])
    a = np.column_stack([np.full_like(t, 2.0), -np.sin(t), np.zeros_like(t)])
    yaw = np.unwrap(np.linspace(3.0, 3.4, 41) % (2 * np.pi) - np.pi)   # crosses +-pi
    g = tail_guess(p, v, a, yaw, t, 0.5, 31)
    assert g.t_f_s == pytest.approx(1.5)
    tn = 0.5 + np.linspace(0.0, 1.5, 31)
    # linear interpolation of smooth curves sampled every 50 ms: within its closed-form error
    assert np.max(np.abs(g.position_m[:, 0] - tn ** 2)) <= 0.05 ** 2 / 4 + 1e-12
    assert np.max(np.abs(g.velocity_mps[:, 1] - np.cos(tn))) < 1e-3
    assert g.acceleration_mps2[:, 0] == pytest.approx(np.full(31, 2.0))
    assert g.position_m[0] == pytest.approx([0.25, np.sin(0.5), 0.25], abs=1e-3)
    assert np.all(np.abs(np.diff(g.yaw_rad)) < 0.02)      # unwrapped: no 2 pi jump
    with pytest.raises(ValueError, match="after the plan's end"):
        tail_guess(p, v, a, yaw, t, 2.0, 31)


def test_replan_approach_share_keeps_the_landing_approach():
    ap = flyable(load_scenario(scenarios_dir() / "lab-deck.toml")).planner.approach   # share 0.5
    s = 1_000_000_000
    # a 2 s plan whose approach starts at 1 s: a replan from 0.5 s has 1.5 s left, 1 s of it approach
    assert replan_approach_share(0, 2.0, 1 * s, s // 2, ap) == pytest.approx(2.0 / 3.0)
    # from inside the approach: all of it
    assert replan_approach_share(0, 2.0, 1 * s, int(1.2 * s), ap) == 1.0
    # never less than the approach's own share, and nothing to keep without an approach
    assert replan_approach_share(0, 2.0, int(1.9 * s), 0, ap) == ap.share
    assert replan_approach_share(0, 2.0, None, 0, ap) is None
    assert replan_approach_share(0, 2.0, s, 0, None) is None


def test_approach_bounds_select_the_samples(landing):
    sc, rp, _, _ = landing
    nlp = rp.nlp
    k0 = approach_first_sample(N, sc.planner.approach)
    row0, per, kinds = nlp._approach_rows
    default, everywhere = nlp.approach_bounds(None), nlp.approach_bounds(1)
    for lbg in (default, everywhere):
        assert np.array_equal(np.delete(lbg, np.r_[row0:row0 + kinds * per]), np.delete(nlp.lbg, np.r_[row0:row0 + kinds * per]))
    # rows are samples 1..N-2: the default frees those before k0, approach_from=1 frees none
    for r in range(row0, row0 + kinds * per, per):
        assert np.all(np.isinf(default[r:r + k0 - 1])) and np.all(default[r + k0 - 1:r + per] == 0.0)
        assert np.all(everywhere[r:r + per] == 0.0)


def test_replan_from_inside_the_landing_lands_when_the_plan_does(landing):
    sc, rp, sol, traj = landing
    ap = sc.planner.approach
    t_f = traj.t_f_s
    left = t_f - HANDOVER_S
    start = start_on_plan(TrajectorySampler(traj), HANDOVER_S)
    k0 = approach_first_sample(N, ap)
    share = replan_approach_share(0, t_f, int(traj.t_s[k0] * 1e9), int(HANDOVER_S * 1e9), ap)
    assert share > ap.share
    guess = tail_guess(traj.position_m, traj.velocity_mps, traj.acceleration_mps2, traj.euler_rad[:, 2], traj.t_s,
                       HANDOVER_S, N)
    rp.last = sol
    new, new_traj, _, _ = rp.replan(start, sc.platform, T0_DECK_S + HANDOVER_S, approach_share=share, guess=guess)
    assert new.success, new.status
    # time-consistent: it lands when the plan it replaces does (what is left of a time-optimal plan
    # is time-optimal from there on), within 1 % of the time left
    assert new_traj.t_f_s == pytest.approx(left, rel=0.01)
    # and keeps the landing's approach from where it started, not only over its own last half
    cone, sink = _approach_margins(new_traj, sc.platform, replace(ap, share=share), T0_DECK_S + HANDOVER_S)
    assert len(cone) > N * (1 - ap.share) and cone.min() >= -1e-4 and sink.min() >= -1e-4


def test_without_the_tail_guess_that_replan_lands_far_later(landing_without_clearance):
    """The defect the tail guess removes: warm from the last solution, whose samples start at the
    landing's start, the same replan converges to a much longer plan. Shown on the problem it was
    found on: with the rotor clearance, this deck phase converges to the rest of the plan either
    way (1.0 x the time left)."""
    sc, rp, sol, traj = landing_without_clearance
    ap = sc.planner.approach
    left = traj.t_f_s - HANDOVER_S
    k0 = approach_first_sample(N, ap)
    share = replan_approach_share(0, traj.t_f_s, int(traj.t_s[k0] * 1e9), int(HANDOVER_S * 1e9), ap)
    rp.last = sol
    start = start_on_plan(TrajectorySampler(traj), HANDOVER_S)
    new, new_traj, _, warm = rp.replan(start, sc.platform, T0_DECK_S + HANDOVER_S, approach_share=share)
    assert new.success and warm
    assert new_traj.t_f_s > 1.3 * left


def test_a_refresh_owed_the_clearance_makes_the_plan_with_it():
    """A first plan without the rotor clearance because its cold solve had no time left for the
    second stage (planner.api.solve_cold; here no time at all: ``clearance_stage_s=0``) is given
    it by the next refresh (warm, same start), once: on a loaded host paper-fig6's first plan took
    10 s and every plan of that landing was without it. A plan without it for another reason (the
    stage found it infeasible) is not tried again."""
    from gcs.planner_worker import flight_solver_options
    f = flyable(load_scenario(scenarios_dir() / "paper-fig6.toml"))
    rp = Replanner(f.vehicle, N, f.platform, 0, flight_solver_options(modelled=True), approach=f.planner.approach,
                   clearance_stage_s=0.0)
    first, _, _, _ = rp.replan(f.start, f.platform, 3.0, allow_warm=False)
    assert first.success and not first.clearance and rp.clearance_owed
    new, new_traj, _, warm = rp.replan(f.start, f.platform, 3.0)
    assert new.success and warm and new.clearance and not rp.clearance_owed
    # the same plan as a cold solve with time for the stage
    rp.clearance_stage_s = flight_solver_options(modelled=True).max_wall_time_s
    cleared, cleared_traj, _, _ = rp.replan(f.start, f.platform, 3.0, allow_warm=False)
    assert cleared.success and cleared.clearance and not rp.clearance_owed
    assert new_traj.t_f_s == pytest.approx(cleared_traj.t_f_s, abs=0.01)
    # not owed: a refresh keeps a plan without the clearance as it is
    rp.last = rp.nlp.solve(rp.nlp.pack_params(f.start, f.platform, 3.0, ()), cleared.w, clearance=False)
    assert rp.last.success and not rp.last.clearance
    kept, _, _, warm = rp.replan(f.start, f.platform, 3.0)
    assert kept.success and warm and not kept.clearance


def test_a_replan_that_wanders_stops_within_its_iteration_cap_and_the_plan_is_kept():
    """From the rest of lab-deck's plan at deck phase 0, 1.4 s in (all of what is left is the
    approach), IPOPT does not bring the warm replan back (bench.bench_replan: on the flight's
    bounds it ran to IPOPT's CPU guard, 40 s of wall time). On the replan instance it stops within
    REPLAN_MAX_ITER iterations, and the replanner keeps the plan being flown."""
    from gcs.planner_worker import flight_solver_options
    from planner.nlp import REPLAN_MAX_ITER
    sc = flyable(load_scenario(scenarios_dir() / "lab-deck.toml"))
    ap = sc.planner.approach
    rp = Replanner(sc.vehicle, N, sc.platform, 0, flight_solver_options(modelled=True), approach=ap)
    first, traj, _, _ = rp.replan(sc.start, sc.platform, 0.0, allow_warm=False)
    assert first.success and first.clearance, first.status
    handover_s = 1.4
    k0 = approach_first_sample(N, ap)
    share = replan_approach_share(0, traj.t_f_s, int(traj.t_s[k0] * 1e9), int(handover_s * 1e9), ap)
    assert share == 1.0
    guess = tail_guess(traj.position_m, traj.velocity_mps, traj.acceleration_mps2, traj.euler_rad[:, 2], traj.t_s,
                       handover_s, N)
    new, _, _, warm = rp.replan(start_on_plan(TrajectorySampler(traj), handover_s), sc.platform, handover_s,
                                approach_share=share, guess=guess)
    assert new.iterations <= REPLAN_MAX_ITER, (new.status, new.iterations)
    if not new.success:
        assert rp.last is first and not warm
