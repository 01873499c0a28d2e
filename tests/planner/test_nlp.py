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
