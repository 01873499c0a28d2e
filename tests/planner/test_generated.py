"""The planner on scenarios it was not tuned on (planner.generate), the hand-typed case
(planner.generate.hand_case) and a deck no vehicle can land on: solved and checker-clean, at the
optimum, or refused with a reason."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from cli import land_app
from planner.api import CHECK_TOLERANCE, compiled_nlp, plan
from planner.generate import generate, hand_case, infeasible_case, scenario_to_toml
from planner.scenario import G_MPS2, load_scenario

TEST_SEED = 15          # not the benchmark's seed (planner.generate.BENCH_SEED)
TWELVE = generate(TEST_SEED, 12)


def test_the_generator_is_seeded_and_keeps_its_ranges():
    a, b = generate(7, 60), generate(7, 60)
    assert a == b and generate(8, 60) != a
    for s in a:
        v, m = s.vehicle, s.vehicle.mass_kg
        assert 0.3 <= m <= 2.0
        assert 2.5 * m * G_MPS2 <= v.thrust_max_n <= 5.0 * m * G_MPS2
        assert v.thrust_min_n < m * G_MPS2 < v.thrust_max_n
        assert 0.6 <= v.euler_limit_rad[0] <= math.pi / 2 and v.euler_limit_rad[0] == v.euler_limit_rad[1]
        # inertia and torque from one arm length in 0.08..0.25 m: tau_xy = L/sqrt2 (T_max - T_min)/2
        arm = v.torque_max_nm[0] * 2 * math.sqrt(2) / (v.thrust_max_n - v.thrust_min_n)
        assert 0.08 <= arm <= 0.25
        assert 0.2 * m * arm ** 2 <= v.inertia_kgm2[0] <= 0.35 * m * arm ** 2
        d = s.platform
        assert abs(d.heave[0].amplitude) <= 0.4 and 0.5 <= d.heave[0].omega_radps <= 2.5
        assert abs(d.roll[0].amplitude) <= 0.25 and abs(d.pitch[0].amplitude) <= 0.25
        p = np.asarray(s.start.position_m)
        assert 0.5 <= np.hypot(p[0], p[1]) <= 3.0 and 0.6 <= p[2] <= 2.5
        assert 40 <= s.planner.segments <= 185
        for ob in s.obstacles:   # between, and clear of both ends
            assert np.linalg.norm(p - ob.center_m) > ob.clearance_m and np.linalg.norm(ob.center_m) > ob.clearance_m
    # the distribution has what the issue asks: upright vehicles, surging decks, spheres
    assert any(s.vehicle.euler_limit_rad[0] == math.pi / 2 for s in a)
    assert any(s.platform.surge or s.platform.sway for s in a)
    assert any(s.obstacles for s in a)


def test_a_generated_scenario_reads_back_from_its_file(tmp_path):
    for s in generate(3, 10):
        path = tmp_path / f"{s.name}.toml"
        path.write_text(scenario_to_toml(s))
        back = load_scenario(path)
        assert (back.vehicle, back.start, back.platform, back.obstacles, back.planner) == \
               (s.vehicle, s.start, s.platform, s.obstacles, s.planner)


@pytest.mark.parametrize("index", range(12))
def test_a_dozen_generated_scenarios_solve_and_pass_the_check(index):
    s = TWELVE[index]
    r = plan(s)
    assert r.solved, (s.name, r.status, r.stages)
    assert r.check.max_violation <= CHECK_TOLERANCE, r.check.violations
    assert r.check.terminal_attitude_error_rad < 1e-5
    assert r.iterations < 600, r.stages    # the old solve ran out of 400 on one stage alone


@pytest.fixture(scope="module")
def hand():
    return plan(hand_case())


def test_the_issue_hand_case_solves(hand):
    """Before: 400 iterations, 'Maximum_Iterations_Exceeded', t_f 26.6 s, attitude off by 3.1 rad."""
    assert hand.solved, hand.status
    assert hand.check.max_violation <= CHECK_TOLERANCE
    assert hand.check.terminal_attitude_error_rad < 1e-5
    # the paper's forward-Euler transcription from a coarse start found 0.711 s; this
    # transcription integrates the piecewise-linear acceleration exactly
    assert 0.70 < hand.t_f_s < 0.74
    assert not hand.polished and hand.polish_delta_t_f_s == 0.0     # the polish is asked for (plan(polish=True))
    assert hand.iterations < 300


def test_the_hand_case_is_at_the_best_of_random_starts(hand):
    best = plan(hand_case(), seed=0, starts=4)
    assert best.starts == 4 and best.starts_converged >= 3
    assert hand.t_f_s <= best.t_f_s * 1.003


def test_polish_turns_the_regularisers_down_and_never_ends_later():
    s = TWELVE[0]
    a, b = plan(s), plan(s, polish=True)
    assert a.solved and b.solved and b.polished and not a.polished
    assert b.t_f_s == pytest.approx(a.t_f_s - b.polish_delta_t_f_s, abs=1e-12)
    assert -1e-6 <= b.polish_delta_t_f_s < 0.01 * a.t_f_s
    assert b.stages[-1].startswith("polish") and not any(x.startswith("polish") for x in a.stages)
    # capped: a polish that wanders is stopped, and its answer is not kept
    from planner.nlp import POLISH_MAX_ITER
    assert b.iterations - a.iterations <= POLISH_MAX_ITER


def test_an_always_tilted_deck_is_refused_before_any_solve():
    r = plan(infeasible_case())
    assert not r.solved and r.status.startswith("infeasible:") and "\n" not in r.status
    assert "roll" in r.status and r.iterations == 0 and r.trajectory is None
    # one sample inside the limits is enough for a solve to be tried
    s = infeasible_case()
    s = replace(s, vehicle=replace(s.vehicle, euler_limit_rad=(0.75, 0.6, math.pi)))
    from planner.staged import infeasibility_reason
    assert infeasibility_reason(s.vehicle, s.start, s.platform, 0.0, ()) is None


def test_land_plan_exits_1_with_one_line_on_an_infeasible_deck(tmp_path):
    path = tmp_path / "tilted.toml"
    path.write_text(scenario_to_toml(infeasible_case()))
    res = CliRunner().invoke(land_app, ["plan", "--scenario", str(path)])
    assert res.exit_code == 1, res.output
    lines = [line for line in res.output.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "infeasible" in lines[0], res.output
    assert "Traceback" not in res.output
    res = CliRunner().invoke(land_app, ["plan", "--scenario", str(path), "--json"])
    assert res.exit_code == 1
    assert json.loads(res.output[res.output.index("{"):res.output.rindex("}") + 1])["status"].startswith("infeasible:")


def test_land_plan_json_says_how_far_polish_moved_t_f(tmp_path):
    path = tmp_path / "hand.toml"
    path.write_text(scenario_to_toml(hand_case()))
    res = CliRunner().invoke(land_app, ["plan", "--scenario", str(path), "--json", "--polish"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    # here the polish converges (8 iterations) 9 us later than the plan: it ran and was not kept
    assert out["status"] == "solved" and out["polish_ran"] is True and out["polished"] is False
    assert out["stages"][0].startswith("N=25") and out["stages"][-1].startswith("polish")
    assert out["polish_delta_t_f_s"] == 0.0
    assert out["t_f_before_polish_s"] == pytest.approx(out["t_f_s"] + out["polish_delta_t_f_s"], abs=1e-12)
    # without --polish: none ran, and the JSON says so
    res = CliRunner().invoke(land_app, ["plan", "--scenario", str(path), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["polish_ran"] is False and out["polished"] is False and out["t_f_before_polish_s"] == out["t_f_s"]
    assert not any(x.startswith("polish") for x in out["stages"])


def test_transfer_onto_the_same_n_is_the_identity():
    s = TWELVE[1]
    r = plan(s, 40)
    nlp, _ = compiled_nlp(s.vehicle, 40, s.platform, len(s.obstacles))
    w, lx, lg = nlp.transfer(nlp, r.solution)
    # equal but for the quaternions renormalised (IPOPT keeps |q| = 1 to its tolerance)
    assert np.allclose(w, r.solution.w, rtol=0, atol=1e-6) and np.allclose(lx, r.solution.lam_x) and np.allclose(lg, r.solution.lam_g)


def test_a_sphere_is_tried_on_both_sides():
    """generated-2026-35 (the benchmark's seed): round the near side of its sphere the plan ended at
    0.9054 s, 1.8 % above the best of 8 random starts (0.8891 s), which go round the other side."""
    from planner.generate import BENCH_SEED
    s = generate(BENCH_SEED, 36)[35]
    assert s.obstacles
    r = plan(s)
    assert r.solved and r.check.max_violation <= CHECK_TOLERANCE
    assert any("alternative" in x for x in r.stages), r.stages
    assert r.t_f_s < 0.8891 * 1.003
    # no sphere, no alternative
    r0 = plan(TWELVE[0])
    assert not TWELVE[0].obstacles and not any("alternative" in x for x in r0.stages)


def test_polish_with_a_touchdown_approach_is_refused_in_one_line():
    res = CliRunner().invoke(land_app, ["plan", "--flyable", "--polish"])
    assert res.exit_code == 2, res.output
    lines = [line for line in res.output.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: --polish:") and "approach" in lines[0], res.output
    assert "Traceback" not in res.output


def test_a_replan_solves_the_problem_of_the_plan_it_starts_from():
    from planner.api import Replanner
    from planner.staged import REGULARISATION_SCALE
    s = TWELVE[0]
    rp = Replanner(s.vehicle, s.planner.segments, s.platform, len(s.obstacles))
    o = rp.nlp.options
    tenth = REGULARISATION_SCALE * np.array([o.yaw_spin_regularisation, o.spin_regularisation, o.rate_regularisation,
                                             o.thrust_regularisation, o.effort_regularisation])
    a = plan(s)
    assert np.allclose(a.solution.params[-5:], tenth)
    rp.last = a.solution
    sol, _, _, warm = rp.replan(s.start, s.platform, 0.02, s.obstacles)
    assert warm and sol.success and np.array_equal(sol.params[-5:], a.solution.params[-5:])
    # a polished plan has none: its replans take the staged solve's (without, the problem is degenerate)
    b = plan(s, polish=True)
    assert b.polished and not np.any(b.solution.params[-5:])
    rp.last = b.solution
    sol, _, _, warm = rp.replan(s.start, s.platform, 0.02, s.obstacles)
    assert warm and sol.success and np.allclose(sol.params[-5:], tenth)


def test_the_nlp_counts_every_iteration_of_every_stage():
    """LandingNlp.iterations_total: a dry run's latency model charges it (gcs/planner_worker.py)."""
    s = TWELVE[2]
    nlp, _ = compiled_nlp(s.vehicle, s.planner.segments, s.platform, len(s.obstacles), solvers=())
    coarse, _ = compiled_nlp(s.vehicle, 25, s.platform, len(s.obstacles),
                             replace(nlp.options, tol=1e-3), solvers=())
    before = nlp.iterations_total + coarse.iterations_total
    r = plan(s, polish=True)
    assert r.solved and nlp.iterations_total + coarse.iterations_total - before == r.iterations
