"""planner.flyable and the touchdown approach (planner.scenario.Approach) of the NLP."""

from dataclasses import replace

import numpy as np
import pytest

from frames import euler_to_matrix
from planner.api import plan
from planner.flatness import allocation_matrix
from planner.flyable import FlightEnvelope, flyable
from planner.platform import platform_state
from planner.scenario import Approach, ScenarioError, load_scenario, scenarios_dir


def _approach_margins(traj, motion, ap: Approach, t0_s: float = 0.0):
    """Per sample of the approach window: cone margin and sink bound - sink (both >= 0 when kept)."""
    from planner.nlp import approach_first_sample
    cone, sink = [], []
    for k in range(approach_first_sample(len(traj.t_s), ap), len(traj.t_s) - 1):
        st = platform_state(motion, t0_s + traj.t_s[k])
        n = euler_to_matrix(st.euler_rad)[:, 2]
        rel = traj.position_m[k] - st.position_m
        h = float(n @ rel)
        r = float(np.linalg.norm(rel - h * n))
        cone.append(h - ap.cone_slope * (np.hypot(r, 0.01) - 0.01))   # the NLP's cone, tip rounded over 1 cm
        sink.append(float(n @ (traj.velocity_mps[k] - st.velocity_mps)) + ap.speed_mps + h / ap.time_constant_s)
    return np.array(cone), np.array(sink)


@pytest.fixture(scope="module")
def lab():
    return load_scenario(scenarios_dir() / "lab-deck.toml")


@pytest.fixture(scope="module")
def lab_plans(lab):
    return plan(lab, 100), plan(flyable(lab), 100)


def test_flyable_tightens_and_keeps_the_scenario(lab):
    env = FlightEnvelope()
    f = flyable(lab, env)
    v = f.vehicle
    assert v.thrust_max_n == pytest.approx(env.max_fraction * lab.vehicle.thrust_max_n)
    assert v.thrust_min_n == pytest.approx(env.hover_fraction_min * lab.vehicle.mass_kg * 9.81, rel=1e-3)
    assert v.body_rate_limit_radps == env.body_rate_limit_radps and v.jerk_limit_mps3 == env.jerk_limit_mps3
    assert v.arm_length_m == env.arm_length_m
    assert f.planner.approach == replace(env.approach, clearance_radius_m=env.arm_length_m)
    assert flyable(lab, FlightEnvelope(deck_clearance=False)).planner.approach == env.approach
    assert f.platform == lab.platform and f.start == lab.start and v.mass_kg == lab.vehicle.mass_kg
    # a scenario's own tighter limit wins
    exp = load_scenario(scenarios_dir() / "paper-experiment.toml")
    g = flyable(exp, FlightEnvelope(body_rate_limit_radps=(5.0, 5.0, 5.0)))
    assert g.vehicle.body_rate_limit_radps == (3.0, 3.0, 3.0)


def test_flyable_plan_keeps_the_approach_and_the_rotors(lab, lab_plans):
    plain, fly = lab_plans
    assert fly.solved, fly.status
    ap = flyable(lab).planner.approach
    cone, sink = _approach_margins(fly.trajectory, lab.platform, ap)
    assert cone.min() >= -1e-4 and sink.min() >= -1e-4
    # the paper's plan brakes onto the deck at the last instant: it breaks the sink bound. (Before the
    # staged solve this plan did not solve here, 400 iterations at t_f 1.62 s, and that point also cut
    # through the cone; the solved plan, t_f 0.739 s, grazes the cone's tip, margin +0.5 mm.)
    assert plain.solved, plain.status
    _, sink0 = _approach_margins(plain.trajectory, lab.platform, ap)
    assert sink0.min() < -0.3
    # every rotor within the envelope's share of its range (quad X, arm 0.17 m)
    tr = fly.trajectory
    f = np.linalg.solve(allocation_matrix(0.17, 0.016), np.column_stack([tr.thrust_n, tr.torque_nm]).T).T
    fmax = lab.vehicle.thrust_max_n / 4
    assert f.min() >= 0.85 * lab.vehicle.mass_kg * 9.81 / 4 - 1e-3 and f.max() <= 0.8 * fmax + 1e-3
    assert np.abs(tr.body_rate_radps).max() <= 3.0 + 1e-3
    assert fly.t_f_s > plain.t_f_s     # what flyability costs
    # angular acceleration within the envelope's (15 rad/s^2 roll/pitch): the torque bound I * alpha
    dw = np.diff(tr.body_rate_radps, axis=0) / np.diff(tr.t_s)[:, None]
    assert np.abs(dw[:, :2]).max() <= 15.0 * 1.05
    assert np.abs(plain.trajectory.body_rate_radps).max() > 10.0


def _final_tilt_deg(traj, motion, share=0.1):
    n = len(traj.t_s)
    out = []
    for k in range(int((n - 1) * (1.0 - share)), n):
        nd = euler_to_matrix(platform_state(motion, traj.t_s[k]).euler_rad)[:, 2]
        zb = euler_to_matrix(traj.euler_rad[k])[:, 2]
        out.append(np.degrees(np.arccos(np.clip(zb @ nd, -1, 1))))
    return np.array(out)


def test_final_tilt_window_when_asked(lab, lab_plans):
    # not in the default envelope (it left IPOPT stalled for some deck phases), but available
    env = FlightEnvelope(approach=Approach(0.05, 0.5, final_tilt_rad=np.radians(3.0)))
    r = plan(flyable(lab, env), 100)
    assert r.solved, r.status
    assert _final_tilt_deg(r.trajectory, lab.platform).max() <= 3.0 + 0.05
    assert _final_tilt_deg(lab_plans[0].trajectory, lab.platform).max() > 10.0   # the paper's plan


def _tilt_before_t_f_deg(traj, motion, tau_s: float) -> float:
    """Angle (deg) between the plan's thrust axis and the deck normal tau_s before t_f."""
    t = traj.t_f_s - tau_s
    zb = euler_to_matrix(traj.sample(t)["euler_rad"])[:, 2]
    n = euler_to_matrix(platform_state(motion, t).euler_rad)[:, 2]
    return float(np.degrees(np.arccos(np.clip(zb @ n, -1.0, 1.0))))


@pytest.fixture(scope="module")
def fig6_aligned():
    """paper-fig6's flyable plan 1.5 s into the deck's motion, with the default align cost and without it."""
    fig6 = load_scenario(scenarios_dir() / "paper-fig6.toml")
    f = flyable(fig6)
    f = replace(f, platform=f.platform.shifted(1.5))
    f0 = replace(f, planner=replace(f.planner, approach=replace(f.planner.approach, final_align_cost_s=0.0)))
    return f, plan(f, 100), f0, plan(f0, 100)


def test_the_align_cost_is_its_closed_form(fig6_aligned):
    """The objective with the cost minus the objective without it, at one plan, is the cost written
    out here: c * sum_k max(0, 1 - tau_k / tau_w) |z_b,k x n_k|^2 * (t_f / (N - 1)) / (tau_w / 2)."""
    from planner.api import compiled_nlp
    from planner.flyable import FlightEnvelope
    f, r, f0, _ = fig6_aligned
    ap = f.planner.approach
    assert ap.final_align_cost_s == FlightEnvelope().align_cost_s > 0.0
    assert ap.final_align_window_s == FlightEnvelope().align_window_s
    nlp, _ = compiled_nlp(f.vehicle, 100, f.platform, 0, approach=ap)
    nlp0, _ = compiled_nlp(f.vehicle, 100, f.platform, 0, approach=f0.planner.approach)
    w, p = r.solution.w, r.solution.params
    tr = r.trajectory
    total = 0.0
    for k in range(1, 99):
        tau = tr.t_f_s - tr.t_s[k]
        zb = euler_to_matrix(tr.euler_rad[k])[:, 2]
        n = euler_to_matrix(platform_state(f.platform, tr.t_s[k]).euler_rad)[:, 2]
        total += max(0.0, 1.0 - tau / ap.final_align_window_s) * float(np.sum(np.cross(zb, n) ** 2))
    expected = ap.final_align_cost_s * total * (tr.t_f_s / 99) / (0.5 * ap.final_align_window_s)
    assert expected > 1e-4
    assert nlp.objective(w, p) - nlp0.objective(w, p) == pytest.approx(expected, rel=1e-6)


def test_the_align_cost_is_for_decks_heaving_fast(lab):
    """paper-fig6's deck heaves at 1 m/s (peak), lab-deck's at 0.31: the flyable problem adds the
    cost to the first only; the threshold is the envelope's; a scenario's own approach is its own."""
    fig6 = load_scenario(scenarios_dir() / "paper-fig6.toml")
    env = FlightEnvelope()
    assert flyable(fig6).planner.approach.final_align_cost_s == env.align_cost_s
    assert flyable(lab).planner.approach.final_align_cost_s == 0.0
    assert flyable(lab, replace(env, align_from_heave_mps=0.3)).planner.approach.final_align_cost_s == env.align_cost_s
    assert flyable(fig6, replace(env, align_from_heave_mps=1.1)).planner.approach.final_align_cost_s == 0.0
    own = replace(fig6, planner=replace(fig6.planner, approach=Approach(0.05, 0.5)))
    assert flyable(own).planner.approach.final_align_cost_s == 0.0


def test_the_align_cost_brings_the_plan_to_the_decks_attitude_before_t_f(fig6_aligned):
    """A vehicle lagging its plan by a few millimetres along the deck normal touches 0.1-0.17 s
    before t_f (dry runs). Without the cost the plan there is still swinging into the deck's
    attitude; with it, it is nearer the deck's attitude, for a t_f a few hundredths longer, and
    it keeps the approach's cone, sink rate and rotor clearance."""
    f, r, f0, r0 = fig6_aligned
    assert r.solved and r0.solved and r.deck_clearance and r0.deck_clearance
    ap = f.planner.approach
    for tau in (0.1, 0.15, 0.2):
        a, a0 = _tilt_before_t_f_deg(r.trajectory, f.platform, tau), _tilt_before_t_f_deg(r0.trajectory, f.platform, tau)
        assert a < 0.5 * a0, (tau, a, a0)
    assert _tilt_before_t_f_deg(r.trajectory, f.platform, 0.15) < 1.5
    assert _tilt_before_t_f_deg(r0.trajectory, f.platform, 0.15) > 2.0
    assert 0.0 < r.t_f_s - r0.t_f_s < 0.1, (r.t_f_s, r0.t_f_s)
    cone, sink = _approach_margins(r.trajectory, f.platform, ap)
    assert cone.min() >= -1e-4 and sink.min() >= -1e-4
    assert _clearance_margins_m(r.trajectory, f.platform, ap.clearance_radius_m, ap).min() >= -ap.clearance_radius_m * 0.01 - 1e-5


def test_flyable_plan_solves_at_every_deck_phase(lab):
    # the polynomial guess alone left IPOPT stalled (wall time) or "infeasible" at some phases;
    # the deck-riding guess takes over then (planner.guess.default_guesses)
    from dataclasses import replace

    from gcs.planner_worker import flight_solver_options
    f = flyable(lab)
    # the flight's 6 s on the latency model (a dry run's bound): on wall time a loaded host left
    # phase 2.0's diverging first guess no time for the deck-riding one (CI, e212a8c)
    opts = replace(flight_solver_options(modelled=True), max_iter=400)
    results = [plan(f, 100, t0_s=float(t0), options=opts) for t0 in np.arange(0.0, 4.0, 0.5)]
    assert all(r.solved for r in results), [(t0, r.status) for t0, r in zip(np.arange(0.0, 4.0, 0.5), results)]
    for t0, r in zip(np.arange(0.0, 4.0, 0.5), results):
        cone, sink = _approach_margins(r.trajectory, lab.platform, f.planner.approach, float(t0))
        assert cone.min() >= -1e-4 and sink.min() >= -1e-4 and r.t_f_s < 8.0, (t0, cone.min(), sink.min(), r.t_f_s)


def test_approach_keys_in_the_scenario_file(tmp_path, lab):
    text = (scenarios_dir() / "lab-deck.toml").read_text()
    p = tmp_path / "a.toml"
    p.write_text(text.replace("segments = 185", "segments = 185\napproach_speed_mps = 0.2\napproach_time_constant_s = 0.3"))
    sc = load_scenario(p)
    assert sc.planner.approach == Approach(0.2, 0.3)
    p.write_text(text.replace("segments = 185", "segments = 185\napproach_speed_mps = 0.2\napproach_time_constant_s = 0.3"
                              "\napproach_clearance_radius_m = 0.2"))
    assert load_scenario(p).planner.approach == Approach(0.2, 0.3, clearance_radius_m=0.2)
    p.write_text(text.replace("segments = 185", "segments = 185\napproach_speed_mps = 0.2\napproach_time_constant_s = 0.3"
                              "\napproach_align_cost_s = 30\napproach_align_window_s = 0.4"))
    assert load_scenario(p).planner.approach == Approach(0.2, 0.3, final_align_cost_s=30.0, final_align_window_s=0.4)
    for bad in ("approach_align_cost_s = -1", "approach_align_window_s = 0", "approach_align_cost_s = \"a\""):
        p.write_text(text.replace("segments = 185",
                                  "segments = 185\napproach_speed_mps = 0.2\napproach_time_constant_s = 0.3\n" + bad))
        with pytest.raises(ScenarioError, match=bad.split(" ")[0]):
            load_scenario(p)
    p.write_text(text.replace("segments = 185", "segments = 185\napproach_align_cost_s = 30"))
    with pytest.raises(ScenarioError, match="approach_speed_mps"):
        load_scenario(p)
    for bad, what in (("approach_clearance_radius_m = 0", "approach_clearance_radius_m"),
                      ("approach_clearance_radius_m = 2.5", "approach_clearance_radius_m"),
                      ("approach_clearance_radius_m = 0.2\napproach_speed_mps_x = 1", "approach_speed_mps_x")):
        p.write_text(text.replace("segments = 185",
                                  "segments = 185\napproach_speed_mps = 0.2\napproach_time_constant_s = 0.3\n" + bad))
        with pytest.raises(ScenarioError, match=what):
            load_scenario(p)
    p.write_text(text.replace("segments = 185", "segments = 185\napproach_clearance_radius_m = 0.2"))
    with pytest.raises(ScenarioError, match="approach_speed_mps"):
        load_scenario(p)
    p.write_text(text.replace("segments = 185", "segments = 185\napproach_speed_mps = 0.2"))
    with pytest.raises(ScenarioError, match="approach_time_constant_s"):
        load_scenario(p)
    p.write_text(text.replace("segments = 185", "segments = 185\napproach_speed_mps = -1\napproach_time_constant_s = 0.3"))
    with pytest.raises(ScenarioError, match="approach_speed_mps"):
        load_scenario(p)


def _clearance_margins_m(traj, motion, radius_m: float, ap: Approach):
    """Per approach sample: height along the deck normal minus radius x sin(tilt from the deck
    normal), exact (no rounding): the lowest point of a disc of that radius about the centre."""
    from planner.nlp import approach_first_sample
    out = []
    for k in range(approach_first_sample(len(traj.t_s), ap), len(traj.t_s) - 1):
        st = platform_state(motion, traj.t_s[k])
        n = euler_to_matrix(st.euler_rad)[:, 2]
        zb = euler_to_matrix(traj.euler_rad[k])[:, 2]
        out.append(float(n @ (traj.position_m[k] - st.position_m)) - radius_m * np.linalg.norm(np.cross(zb, n)))
    return np.array(out)


def test_the_approach_keeps_the_rotors_clear_of_the_deck():
    """paper-fig6 with the deck 3 s on: without the clearance the plan swings into the deck's
    attitude so close to it that a rotor (0.17 m out) would be 4.7 cm inside the deck (7 cm
    without the envelope's align cost, which brings that swing earlier), and below 1 cm it is up
    to 15 deg off the deck's attitude; with it, every rotor stays above the deck (within the NLP's
    rounding of the zero, 0.17 m x 0.01) for ~0.2 s more."""
    from planner.check import check_plan
    fig6 = load_scenario(scenarios_dir() / "paper-fig6.toml")
    f = flyable(fig6)
    f = replace(f, platform=f.platform.shifted(3.0))
    plain = replace(f, planner=replace(f.planner, approach=replace(f.planner.approach, clearance_radius_m=None)))
    r, r0 = plan(f, 100), plan(plain, 100)
    assert r.solved and r0.solved and r.deck_clearance and not r0.deck_clearance
    ap = f.planner.approach
    assert ap.clearance_radius_m == 0.17
    m, m0 = _clearance_margins_m(r.trajectory, f.platform, 0.17, ap), _clearance_margins_m(r0.trajectory, f.platform, 0.17, ap)
    assert m.min() >= -0.17 * 0.01 - 1e-5, m.min()
    assert m0.min() < -0.04, m0.min()
    cone, sink = _approach_margins(r.trajectory, f.platform, ap)
    assert cone.min() >= -1e-4 and sink.min() >= -1e-4
    assert 0.0 < r.t_f_s - r0.t_f_s < 0.5, (r.t_f_s, r0.t_f_s)
    # the independent check sees both: clean for the plan, 4+ cm for the plan without
    assert r.check.violations["deck_clearance_m"] < 1e-4 and r.summary()["deck_clearance"] is True
    assert check_plan(r0.trajectory, f).violations["deck_clearance_m"] > 0.04
    assert "deck_clearance_m" not in r0.check.violations


def test_where_the_clearance_does_not_solve_the_plan_is_made_without_it(lab):
    """A clearance radius of 1 m over a deck rolling and pitching 10 deg leaves no plan (the
    vehicle would have to be level with the deck 1 m x sin(tilt) above it all the way down): the
    plan is the one without it, said so, and checked as such."""
    f = flyable(lab, FlightEnvelope(approach=replace(FlightEnvelope().approach, clearance_radius_m=1.0)))
    r = plan(f, 100)
    r0 = plan(flyable(lab, FlightEnvelope(deck_clearance=False)), 100)
    assert r.solved and not r.deck_clearance and not r.solution.clearance
    assert r.t_f_s == pytest.approx(r0.t_f_s, abs=1e-6)
    assert "deck_clearance_m" not in r.check.violations and r.check.max_violation < 1e-4
    assert r.summary()["deck_clearance"] is False


def test_terminal_height_ends_above_the_deck(lab):
    f = flyable(lab, FlightEnvelope(approach=Approach(terminal_height_m=0.05)))
    r = plan(f, 60)
    assert r.solved, r.status
    st = platform_state(lab.platform, r.t_f_s)
    n = euler_to_matrix(st.euler_rad)[:, 2]
    rel = r.trajectory.position_m[-1] - st.position_m
    assert float(n @ rel) == pytest.approx(0.05, abs=1e-4)
    assert np.linalg.norm(rel - (n @ rel) * n) < 1e-4
    assert r.check.terminal_position_error_m < 1e-4      # the check knows the offset
