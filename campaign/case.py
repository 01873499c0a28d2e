"""One case of a campaign: plan as the flight does, fly it in the socket-free closed loop, judge it.

Pure: :func:`run_case` takes a :class:`campaign.spec.CaseSpec` and returns a :class:`CaseResult`
(no files, no printing; the wall-clock timings are the only thing that differ run to run).

What a case models: the deck's motion estimated as the flight's last fit before its plan does it
(campaign.deck_estimate: the flight's first flown plan's span of the case's true deck poses at the mocap's 120 Hz, with the case's
mocap noise, latency and dropouts, fitted by gcs.motion_estimator with the flight's settings and
fitted to the planner's structure); the flight's planning problem (planner.flyable with the
flight's envelope and N) for the case's start and that estimate, solved by a fresh
planner.api.Replanner compiled for the flight's deck structure with the flight's solver bounds
(gcs.planner_worker.flight_solver_options, on its latency model), cold, from the default guesses,
as the flight's first plan; then the plan flown by sim.vehicle_closed_loop.fly_trajectory on the
true vehicle against the true deck (its motion shifted by the case's phase; mass scaled, wind with
gusts, mocap noise and latency on the controller's measurement), the controller and touchdown
settings of gcs.flight.FlightSettings (MRAC, rate mode, press into the deck, tilt alignment, rate
lead, the measurement carried forward by the mocap's latency and the actuation delay with the
hover's trim), after a 7.5 s hover in which the MRAC adapts and the trim is taken, with the flight's replans while it lands
(campaign.replans: gcs.plan_policy at the supervisor's 50 ms, warm on the case's Replanner, late
ones dropped on the latency model's time). What it does not: one estimate, made at a fixed 1.5 s
before the plan's start (the flight refreshes the waiting plan with newer ones at its own times),
no sockets, no descent and settle after the plan (the loop follows the deck from t_f), no
failsafes beyond "no deck estimate", "no plan" and "no touchdown on the deck"; the vehicle's own
mocap has no dropouts; the touchdown press aims along the true deck's normal at t_f (the flight's
along the estimate's: the same to the estimate's error).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, fields, replace

from campaign.deck_estimate import (ESTIMATE_AGE_S, DeckEstimate, DeckMocap, DeckSamples, deck_rng, deck_samples,
                                    estimate_deck, first_fit_spans_s, flight_window_s, prediction_error)
from campaign.replans import FlightReplans
from campaign.spec import CaseInputs, CaseSpec

# the aims the dry-run tests hold a landing to (tests/gcs/test_fly_dry_run.py)
AIM_POSITION_M = 0.03
AIM_SPEED_MPS = 0.15
AIM_ATTITUDE_DEG = 3.0
TRAJECTORY_KEY = "trajectory"   # a record's key for its CaseTrajectory (results.jsonl only)
# the hover before the plan's clock starts, in which the MRAC adapts: the flight's shortest (its deck
# estimate spans 8 s, then a cold solve and the pull-in's 2 s lead; 7.6-25 s in lab-deck dry runs)
HOVER_S = 7.5

# what went wrong, worst first: the reason a case is counted under
FAILURES = ("no_deck_estimate", "plan_not_solved", "no_touchdown", "missed_deck", "outside_aims")
# the flown trajectory a case keeps: every TRACE_EVERY-th controller tick (100 Hz: 20 Hz), and the last
# state; positions rounded to 0.1 mm, times to 1 ms (a few kB a case, the plots' resolution)
TRACE_EVERY = 5
TRACE_POSITION_DIGITS = 4
TRACE_TIME_DIGITS = 3


@dataclass(frozen=True)
class CaseTrajectory:
    """A case's flight, downsampled: on the plan's clock (t < 0: the hover before it starts), the
    vehicle's true position, the position the controller tracked (the plan and its replans, pressed
    into the deck at the end; the deck followed after t_f) and the deck centre's, world ENU (m)."""

    t_s: tuple[float, ...]
    vehicle_m: tuple[tuple[float, float, float], ...]
    reference_m: tuple[tuple[float, float, float], ...]
    deck_m: tuple[tuple[float, float, float], ...]
    touched_down: bool                 # the last sample is the touchdown (else the end of the flight)

    def as_dict(self) -> dict:
        return {"t_s": list(self.t_s), "vehicle_m": [list(p) for p in self.vehicle_m],
                "reference_m": [list(p) for p in self.reference_m], "deck_m": [list(p) for p in self.deck_m],
                "touched_down": self.touched_down}

    @staticmethod
    def from_dict(d: dict) -> "CaseTrajectory":
        """The inverse of :meth:`as_dict` (a record read back from results.jsonl)."""
        pts = lambda k: tuple(tuple(float(x) for x in p) for p in d[k])  # noqa: E731
        return CaseTrajectory(tuple(float(t) for t in d["t_s"]), pts("vehicle_m"), pts("reference_m"), pts("deck_m"),
                              bool(d["touched_down"]))


def downsample_trajectory(t_s, vehicle_m, reference_m, platform, final_t_s: float, final_vehicle_m,
                          touched_down: bool, every: int = TRACE_EVERY) -> CaseTrajectory:
    """Every ``every``-th sample of a flight's ticks (``t_s`` (n,), positions (n, 3)) from the first, and
    then its last state (``final_t_s``, ``final_vehicle_m``: the touchdown, or where it ended) with
    the last tick's reference; the deck centre from ``platform`` (planner.scenario.PlatformMotion,
    on the plan's clock) at each."""
    import numpy as np

    from planner.platform import platform_state
    idx = list(range(0, len(t_s), max(1, every)))
    ts = [float(t_s[k]) for k in idx] + [float(final_t_s)]
    veh = [np.asarray(vehicle_m[k], float) for k in idx] + [np.asarray(final_vehicle_m, float)]
    ref = [np.asarray(reference_m[k], float) for k in idx] + ([np.asarray(reference_m[-1], float)] if len(t_s) else [])
    if not len(t_s):       # no tick flown: the final state alone
        ref = [np.asarray(final_vehicle_m, float)]
    pt = lambda p: tuple(round(float(x), TRACE_POSITION_DIGITS) for x in p)  # noqa: E731
    return CaseTrajectory(tuple(round(t, TRACE_TIME_DIGITS) for t in ts), tuple(pt(p) for p in veh),
                          tuple(pt(p) for p in ref), tuple(pt(platform_state(platform, t).position_m) for t in ts),
                          bool(touched_down))


@dataclass(frozen=True)
class CaseResult:
    inputs: CaseInputs
    outcome: str                       # "landed" (on the deck within the aims) or one of FAILURES
    # the failure's kind, to group by ("attitude", "position+speed", an IPOPT status; "" when landed)
    reason: str
    detail: str                        # why, in a few words with the numbers ("" when landed)
    touchdown_surface: str | None      # "deck", another surface, or None (no contact)
    touchdown_position_error_m: float | None      # in the deck plane, from its centre
    touchdown_relative_velocity_mps: float | None  # along the deck normal, negative: approaching
    touchdown_attitude_error_deg: float | None
    # the deck centre's world-z velocity at the touchdown instant (positive: rising; None: no contact)
    touchdown_deck_vertical_velocity_mps: float | None
    time_to_land_s: float | None       # plan start to contact
    planned_t_f_s: float | None        # the first plan's (a replan's own t_f is not recorded)
    solve_time_s: float                # the first plan's solve (CPU seconds, without the build)
    build_time_s: float                # building the NLP (0 when the worker had it already)
    fly_time_s: float                  # the closed loop's wall time (the replans' solves apart)
    simulated_s: float                 # the closed loop's simulated time (hover included)
    rms_tracking_error_m: float | None
    # the deck's estimate (campaign.deck_estimate): fitted or not and why, its window and poses
    estimate_fitted: bool | None = None
    estimate_reason: str = ""
    estimate_window_s: float | None = None
    estimate_samples: int | None = None
    # the estimated deck against the true one at the planned touchdown (t_f): the centre's
    # distance, and the world-z velocity's estimate - truth
    deck_prediction_error_m: float | None = None
    deck_prediction_vertical_velocity_error_mps: float | None = None
    # the replans while the landing flies (campaign.replans): flown from their start, asked, solved
    # after their start (dropped), not solved; the wall seconds of their solves
    replans: int = 0
    replans_asked: int = 0
    replans_late: int = 0
    replans_failed: int = 0
    estimate_time_s: float = 0.0       # the fit's wall time
    replan_time_s: float = 0.0
    solve_wall_s: float = 0.0          # the plan's solve, wall time (solve_time_s is its CPU time)
    fly_x_real_time: float | None = None   # the closed loop's simulated seconds over its wall seconds
    trajectory: CaseTrajectory | None = None   # the flight, downsampled (None: not flown)

    @property
    def landed(self) -> bool:
        return self.outcome == "landed"

    def row(self) -> dict:
        """One flat JSON-able row: the case, its outcome and errors, timings, then its inputs (the
        trajectory is not in it: :meth:`record`)."""
        d = {"case": self.inputs.index}
        d.update({f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("inputs", "trajectory")})
        d.update({k: v for k, v in asdict(self.inputs).items() if k != "index"})
        return d

    def record(self) -> dict:
        """The case's line in results.jsonl: :meth:`row` and, when it flew, its ``trajectory``
        (CaseTrajectory.as_dict; not a column of the tables)."""
        d = self.row()
        if self.trajectory is not None:
            d[TRAJECTORY_KEY] = self.trajectory.as_dict()
        return d


def judge(surface: str | None, position_error_m: float | None, speed_mps: float | None,
          attitude_deg: float | None) -> tuple[str, str, str]:
    """(outcome, reason, detail) of a touchdown against the aims: within 3 cm of the centre, slower than
    0.15 m/s along the normal, within 3 deg of the deck's attitude."""
    if surface is None:
        return "no_touchdown", "no contact", "no contact by t_f + 1 s"
    if surface != "deck":
        return "missed_deck", surface, f"touched the {surface}"
    missed = []
    if position_error_m >= AIM_POSITION_M:
        missed.append(("position", f"position {100 * position_error_m:.1f} cm"))
    if abs(speed_mps) >= AIM_SPEED_MPS:
        missed.append(("speed", f"speed {speed_mps:+.3f} m/s"))
    if attitude_deg >= AIM_ATTITUDE_DEG:
        missed.append(("attitude", f"attitude {attitude_deg:.1f} deg"))
    if not missed:
        return "landed", "", ""
    return "outside_aims", "+".join(k for k, _ in missed), ", ".join(d for _, d in missed)


def case_scenario(case: CaseSpec):
    """The base scenario with the case's start offset and its deck phase."""
    sc, i = case.scenario, case.inputs
    p = sc.start.position_m
    start = replace(sc.start, position_m=(p[0] + i.start_offset_x_m, p[1] + i.start_offset_y_m, p[2] + i.start_offset_z_m))
    return replace(sc, start=start, platform=sc.platform.shifted(i.deck_shift_s))


def deck_vertical_velocity_mps(case: CaseSpec, t_s: float) -> float:
    """The deck centre's world-z velocity at ``t_s`` on the case's plan clock (its deck shifted by its
    phase, t = 0 at the plan's start, as the closed loop's contact time is)."""
    from planner.platform import platform_state
    return float(platform_state(case_scenario(case).platform, t_s).velocity_mps[2])


def deck_mocap(case: CaseSpec) -> DeckMocap:
    """The deck's mocap in the case: the case's noise, latency (the vehicle's mocap_delay_s: one
    mocap) and dropouts, at the emulator's rate."""
    i = case.inputs
    return DeckMocap(position_noise_m=i.mocap_position_noise_m, angle_noise_rad=math.radians(i.mocap_angle_noise_deg),
                     latency_s=i.mocap_delay_s, dropout_probability=i.mocap_dropout_probability)


def case_deck_window_s(case: CaseSpec, settings=None) -> float:
    """The deck history the case's estimate is made on: the flight's first fit that answers
    (campaign.deck_estimate.first_fit_spans_s, each on the case's own mocap), then the pull-in's
    lead (flight_window_s); the longest span tried when none answers (no plan then)."""
    if settings is None:
        from gcs.flight import FlightSettings
        settings = FlightSettings(segments=case.inputs.planner_segments)
    platform, mocap = case_scenario(case).platform, deck_mocap(case)
    spans = first_fit_spans_s(settings)
    for span in spans:
        got = estimate_deck(deck_samples(platform, mocap, span, -ESTIMATE_AGE_S, deck_rng(case.inputs.flight_seed)),
                            settings)
        if got.fitted:
            return flight_window_s(span, settings)
    return spans[-1]


def case_deck_samples(case: CaseSpec, settings=None) -> DeckSamples:
    """The deck poses the case's estimate is made from: a pure function of (spec, seed, index)."""
    if settings is None:
        from gcs.flight import FlightSettings
        settings = FlightSettings(segments=case.inputs.planner_segments)
    return deck_samples(case_scenario(case).platform, deck_mocap(case), case_deck_window_s(case, settings),
                        -ESTIMATE_AGE_S, deck_rng(case.inputs.flight_seed))


def run_estimate(case: CaseSpec, settings=None) -> DeckEstimate:
    """The case's deck estimate, as the flight's last fit before its plan makes it."""
    if settings is None:
        from gcs.flight import FlightSettings
        settings = FlightSettings(segments=case.inputs.planner_segments)
    return estimate_deck(case_deck_samples(case, settings), settings)


@dataclass(frozen=True)
class FirstPlan:
    """A case's first plan as the flight makes it (:func:`first_plan`)."""

    settings: object              # gcs.flight.FlightSettings for the case's N
    problem: object               # planner.flyable's problem for the case's scenario (start offset, deck phase)
    estimate: DeckEstimate
    infeasible: str | None = None  # planner.staged.infeasibility_reason's answer (None: not ruled out)
    replanner: object | None = None   # planner.api.Replanner for the flight's deck structure (None: not solved)
    solution: object | None = None    # the solve's answer (None: no estimate, or infeasible)
    trajectory: object | None = None  # the plan (when solved)
    solve_cpu_s: float = 0.0      # the solve's CPU seconds (the build apart)
    solve_wall_s: float = 0.0

    @property
    def solved(self) -> bool:
        return self.solution is not None and bool(self.solution.success)


def first_plan(case: CaseSpec, options=None) -> FirstPlan:
    """The case's first plan as the flight's: the problem the flight makes of its scenario (the
    approach chosen from its deck's heave), asked with the deck estimated as the flight's last fit
    before it (:func:`run_estimate`), solved cold from the default guesses by a fresh Replanner
    compiled for the flight's deck structure (gcs.flight.start_planner), on ``options`` (default:
    the flight's, gcs.planner_worker.flight_solver_options, on the dry run's latency model)."""
    from gcs.flight import FlightSettings, structure_template
    from gcs.planner_worker import flight_solver_options
    from planner.api import Replanner
    from planner.flyable import flyable
    from planner.staged import infeasibility_reason
    settings = FlightSettings(segments=case.inputs.planner_segments)
    prob = flyable(case_scenario(case), settings.envelope)
    est = run_estimate(case, settings)
    if not est.fitted:
        return FirstPlan(settings, prob, est)
    why = infeasibility_reason(prob.vehicle, prob.start, est.motion, 0.0, prob.obstacles)
    if why is not None:
        return FirstPlan(settings, prob, est, infeasible=why)
    # the flight's bounds (6 s a solve) on the dry run's latency model, not a clock: on a shared host
    # a wall-clock bound made the same case solve or not by the load of the others, and a CPU-time
    # bound still did by how fast the host is; the model makes a case the same on any host
    if options is None:
        options = flight_solver_options(modelled=True)
    rp = Replanner(prob.vehicle, case.inputs.planner_segments, structure_template(), len(prob.obstacles), options,
                   approach=prob.planner.approach)
    cpu0, wall0 = time.thread_time(), time.perf_counter()  # the record's solve time is its CPU (the model only bounds it)
    sol, traj, _, _ = rp.replan(prob.start, est.motion, 0.0, prob.obstacles, allow_warm=False)
    cpu_s, wall_s = time.thread_time() - cpu0, time.perf_counter() - wall0
    return FirstPlan(settings, prob, est, None, rp, sol, traj if sol.success else None, cpu_s, wall_s)


def predict_ahead_s(mocap_delay_s: float, settings) -> float:
    """How far the flight carries its measurement forward (gcs.flight.Flight._measure): the pose's
    age (here the mocap's latency, in whole controller ticks as the closed loop delays it) and the
    actuation delay, at most 0.1 s."""
    rate = settings.loop.rate_hz
    return min(round(mocap_delay_s * rate) / rate + settings.descent.actuation_delay_s, 0.1)


def run_case(case: CaseSpec) -> CaseResult:
    from controller.tracking import make_controller
    from sim.vehicle import Wind, vehicle_params_from_scenario
    from sim.vehicle_closed_loop import LoopTiming, Measurement, Tracking, fly_trajectory, lab_tuned_autopilot

    i = case.inputs
    sc = case_scenario(case)
    fp = first_plan(case)
    settings, prob, est = fp.settings, fp.problem, fp.estimate
    seen = dict(estimate_fitted=est.fitted, estimate_reason=est.reason, estimate_window_s=est.window_s,
                estimate_samples=est.n_samples, estimate_time_s=est.estimate_s)
    if not est.fitted:
        return CaseResult(i, "no_deck_estimate", "no estimate", est.reason, None, None, None, None, None, None, None,
                          0.0, 0.0, 0.0, 0.0, None, **seen)

    def unsolved(reason: str, detail: str, solve_s: float, build_s: float, wall_s: float) -> CaseResult:
        return CaseResult(i, "plan_not_solved", reason, detail, None, None, None, None, None, None, None,
                          solve_s, build_s, 0.0, 0.0, None, **seen, solve_wall_s=wall_s)

    if fp.infeasible is not None:
        return unsolved("infeasible", fp.infeasible, 0.0, 0.0, 0.0)
    rp, sol, traj, solve_s, solve_wall_s = fp.replanner, fp.solution, fp.trajectory, fp.solve_cpu_s, fp.solve_wall_s
    if not fp.solved:
        return unsolved(sol.status, f"IPOPT {sol.status} after {solve_s:.1f} s", solve_s, rp.build_time_s, solve_wall_s)
    err = prediction_error(est.motion, sc.platform, float(traj.t_f_s))
    seen.update(deck_prediction_error_m=err.position_m, deck_prediction_vertical_velocity_error_mps=err.vertical_velocity_mps,
                solve_wall_s=solve_wall_s)

    truth = vehicle_params_from_scenario(sc.vehicle, mass_scale=i.mass_scale)
    a = math.radians(i.wind_direction_deg)
    wind = Wind((i.wind_speed_mps * math.cos(a), i.wind_speed_mps * math.sin(a), 0.0), gust_mps=i.wind_gust_mps,
                seed=i.flight_seed % 2 ** 32)
    # the flight's replans while the landing flies (gcs.plan_policy), solved on this case's planner
    replans = FlightReplans(rp, traj, est.motion, prob.obstacles, prob.planner.approach, est.window_s, solve_s,
                            settings.requests)
    t0 = time.perf_counter()
    r = fly_trajectory(traj, sc, truth, make_controller(sc.vehicle, use_mrac=settings.use_mrac), wind,
                       autopilot=lab_tuned_autopilot(truth, sc.vehicle),
                       deck_half_size_m=settings.touchdown.deck_half_size_m,
                       timing=LoopTiming(rate_hz=settings.loop.rate_hz, t_hover_s=HOVER_S),
                       measurement=Measurement(delay_ticks=int(round(i.mocap_delay_s * settings.loop.rate_hz)),
                                               position_noise_m=i.mocap_position_noise_m,
                                               velocity_noise_mps=i.mocap_velocity_noise_mps, seed=i.flight_seed),
                       tracking=Tracking(predict_s=predict_ahead_s(i.mocap_delay_s, settings),
                                         press_depth_m=settings.descent.press_depth_m,
                                         press_align_deg=settings.descent.press_align_deg,
                                         tilt_align_s=settings.descent.tilt_align_s,
                                         rate_lead_s=settings.descent.rate_lead_s,
                                         setpoint_mode="rates" if settings.rate_mode else "attitude+rates"),
                       plans=replans)
    n = replans.counts
    fly_s = time.perf_counter() - t0 - n.solve_wall_s     # the loop's own time: the replans' solves apart
    seen.update(replans=n.taken_over, replans_asked=n.asked, replans_late=n.late, replans_failed=n.failed,
                replan_time_s=n.solve_wall_s)
    c = r.contact
    pos = c.position_error_plane_m if c else None
    spd = c.relative_normal_speed_mps if c else None
    att = math.degrees(c.attitude_error_rad) if c else None
    outcome, reason, detail = judge(c.surface if c else None, pos, spd, att)
    t_end = float(r.t_s[-1]) if len(r.t_s) else 0.0
    deck_vz = deck_vertical_velocity_mps(case, c.t_s) if c else None
    simulated_s = HOVER_S + t_end + 1.0 / settings.loop.rate_hz
    flown = downsample_trajectory(r.t_s, r.position_m, r.reference_m, sc.platform, r.final_state.t_s,
                                  r.final_state.p_world_m, c is not None)
    return CaseResult(i, outcome, reason, detail, c.surface if c else None, pos, spd, att, deck_vz, c.t_s if c else None,
                      float(traj.t_f_s), solve_s, rp.build_time_s, fly_s, simulated_s, r.rms_position_error_m, **seen,
                      fly_x_real_time=simulated_s / fly_s if fly_s > 0 else None, trajectory=flown)
