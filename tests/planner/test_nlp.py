"""The compiled NLP (planner.nlp.LandingNlp): its IPOPT instances share one set of derivatives."""

import casadi as ca
import numpy as np

from planner.api import Replanner
from planner.flyable import flyable
from planner.nlp import SolverOptions
from planner.scenario import load_scenario, scenarios_dir


def test_a_warm_solve_on_the_shared_derivatives_is_the_solve_on_its_own():
    """The warm instance is built on the cold one's gradient, Jacobian and Hessian functions; a
    warm re-solve on it takes the same iterations to the same plan as one on an instance that
    generated its own."""
    sc = flyable(load_scenario(scenarios_dir() / "lab-deck.toml"))
    rp = Replanner(sc.vehicle, 40, sc.platform, 0, SolverOptions(max_iter=1000, max_wall_time_s=60.0),
                   approach=sc.planner.approach)
    first, _, _, _ = rp.replan(sc.start, sc.platform, 1.0, allow_warm=False)
    assert first.success, first.status
    nlp = rp.nlp
    shared = nlp.solver("warm")
    own = ca.nlpsol("own_warm", "ipopt", nlp._nlp_dict, nlp._solver_opts["warm"])
    assert shared.get_function("nlp_hess_l").__hash__() == nlp.solver("cold").get_function("nlp_hess_l").__hash__()
    assert own.get_function("nlp_hess_l").__hash__() != shared.get_function("nlp_hess_l").__hash__()

    # the next replan: the deck 50 ms on, the same start, from the last solution and multipliers
    params = nlp.pack_params(sc.start, sc.platform, 1.05, ())
    params[-5:] = first.params[-5:]
    args = {"x0": first.w, "p": params, "lbx": nlp.lbx, "ubx": nlp.ubx,
            "lbg": nlp.approach_bounds(None, first.clearance), "ubg": nlp.ubg,
            "lam_x0": first.lam_x, "lam_g0": first.lam_g}
    a, b = shared(**args), own(**args)
    assert shared.stats()["success"] and own.stats()["success"]
    assert shared.stats()["iter_count"] == own.stats()["iter_count"] > 0
    np.testing.assert_array_equal(np.asarray(a["x"]), np.asarray(b["x"]))
    assert float(a["x"][0]) != float(first.w[0])    # a new plan, not the start handed back


def _lab_deck_replanner(options):
    sc = flyable(load_scenario(scenarios_dir() / "lab-deck.toml"))
    return sc, Replanner(sc.vehicle, 40, sc.platform, 0, options, approach=sc.planner.approach)


def _first_guess(sc, nlp):
    from planner.guess import default_guesses
    g = next(iter(default_guesses(sc.vehicle, sc.start, sc.platform, 1.0, (), nlp.n, sc.planner.approach)))
    return nlp.pack_w(g.t_f_s, g.position_m, g.velocity_mps, g.acceleration_mps2, g.yaw_rad)


def test_under_a_time_model_the_solve_stops_at_the_iteration_the_model_allows():
    """A 6 s bound at a model figure that allows 5.5 iterations of this NLP: IPOPT stops after 5,
    on any host; its own CPU bound is only a guard, 3 x further."""
    from planner.nlp import MODEL_GUARD_FACTOR, NX, model_max_iter
    n_w = 1 + NX * 40
    opts = SolverOptions(max_iter=1000, max_wall_time_s=6.0, model_s_per_iteration_variable=6.0 / (5.5 * n_w))
    sc, rp = _lab_deck_replanner(opts)
    assert rp.nlp.n_w == n_w and model_max_iter(opts, n_w) == 5
    assert model_max_iter(SolverOptions(max_iter=7), n_w) == 7      # no model: max_iter alone
    ipopt_opts = rp.nlp._solver_opts["cold"]
    assert ipopt_opts["ipopt.max_iter"] == 5
    assert ipopt_opts["ipopt.max_cpu_time"] == 6.0 * MODEL_GUARD_FACTOR and "ipopt.max_wall_time" not in ipopt_opts
    sol = rp.nlp.solve(rp.nlp.pack_params(sc.start, sc.platform, 1.0, ()), _first_guess(sc, rp.nlp), clearance=False)
    assert not sol.success and sol.iterations == 5, (sol.status, sol.iterations)
    assert sol.status == "Maximum_Iterations_Exceeded"


def test_the_staged_solve_budget_is_read_on_the_model_clock():
    """solve_clock under a model is iterations x variables x its figure, and the cold solve's second
    stage (the rotor clearance) is tried or skipped by that clock: with a budget the first stage's
    modelled time exceeds it is skipped, with one it does not it is tried."""
    from planner.api import solve_clock, solve_cold
    k = 5.0e-6
    sc, rp = _lab_deck_replanner(SolverOptions(max_iter=1000, max_wall_time_s=60.0, model_s_per_iteration_variable=k))
    nlp = rp.nlp
    clock = solve_clock(nlp)
    params = nlp.pack_params(sc.start, sc.platform, 1.0, ())
    w0 = _first_guess(sc, nlp)
    it0 = nlp.iterations_total
    assert clock() == it0 * nlp.n_w * k
    first = nlp.solve(params, w0, clearance=False)
    assert first.success and first.iterations > 0
    first_model_s = first.iterations * nlp.n_w * k
    skipped = solve_cold(nlp, params, w0, stage_until=clock() + 0.5 * first_model_s)
    assert skipped.success and not skipped.clearance and skipped.clearance_skipped
    tried = solve_cold(nlp, params, w0, stage_until=clock() + 10.0 * first_model_s + 1.0)
    assert tried.success and not tried.clearance_skipped
