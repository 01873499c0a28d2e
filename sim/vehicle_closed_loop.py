"""Closed-loop flights of the software vehicle at 100 Hz, no sockets: plan -> controller -> autopilot -> physics.

Pure: a trajectory (planner.trajectory.Trajectory), a scenario, the true vehicle and a controller
go in; the flown samples and the touchdown report come out. The controller runs at ``rate_hz``
and sees the true state (a perfect mocap); the autopilot and the physics run at ``physics_hz``.

Also :func:`polynomial_landing_trajectory`: a flatness-consistent stand-in for the planner (a
7th-order polynomial per axis from the start to the deck's position, velocity and thrust direction
at t_f), to test the loop without the NLP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from controller.tracking import (ControllerState, HoverTrim, Reference, TrajectorySampler, VehicleMeasurement,
                                 deck_following_reference, hover_thrust_accel, hover_trim, predict_measurement,
                                 press_into_deck, step as controller_step, touchdown_tilt_feedback)
from frames import matrix_to_euler
from planner.platform import platform_state
from planner.trajectory import Trajectory
from sim.autopilot import (AttitudeCommand, AutopilotParams, AutopilotState, autopilot_params_for, autopilot_step,
                           rate_loop_list, rate_mode_setpoint_list)
from sim.vehicle import (ContactEvent, Surfaces, VehicleParams, VehicleState, Wind, airborne_steps, hover_state,
                         step as vehicle_step)

G = 9.81


# ---------------------------------------------------------------- a stand-in plan by flatness

def _poly7(p0, v0, a0, p1, v1, a1, T):
    """Coefficients c (8,) of p(t) = sum c_k t^k with p, v, a, jerk given at 0 (jerk 0) and T (jerk 0)."""
    def rows(t):
        r = np.zeros((4, 8))
        for k in range(8):
            r[0, k] = t ** k
            r[1, k] = k * t ** (k - 1) if k >= 1 else 0.0
            r[2, k] = k * (k - 1) * t ** (k - 2) if k >= 2 else 0.0
            r[3, k] = k * (k - 1) * (k - 2) * t ** (k - 3) if k >= 3 else 0.0
        return r
    M = np.vstack([rows(0.0), rows(T)])
    return np.linalg.solve(M, np.array([p0, v0, a0, 0.0, p1, v1, a1, 0.0]))


def trajectory_from_flat_outputs(t_s, p, v, a, j, mass_kg, inertia_kgm2, yaw_rad=0.0, g=G) -> Trajectory:
    """x*, u* from position derivatives (n, 3) by differential flatness (eq. 1), yaw constant."""
    from controller.tracking import attitude_from_thrust_direction
    n = len(t_s)
    F = mass_kg * (a + np.array([0.0, 0.0, g]))
    T = np.linalg.norm(F, axis=1)
    Rs = np.stack([attitude_from_thrust_direction(F[k] / T[k], yaw_rad) for k in range(n)])
    eul = matrix_to_euler(Rs)
    # body rates: h = m/T (j - (b3.j) b3), p = -h.b2, q = h.b1, r = 0 for constant yaw (to first order)
    om = np.zeros((n, 3))
    for k in range(n):
        b1, b2, b3 = Rs[k][:, 0], Rs[k][:, 1], Rs[k][:, 2]
        h = mass_kg / T[k] * (j[k] - (b3 @ j[k]) * b3)
        om[k] = [-h @ b2, h @ b1, 0.0]
    I = np.asarray(inertia_kgm2, float)
    om_dot = np.gradient(om, t_s, axis=0)
    tau = om_dot * I + np.cross(om, om * I)
    return Trajectory(np.asarray(t_s, float), p, v, a, eul, om, T, tau)


def polynomial_landing_trajectory(scenario, t_f_s: float, n: int = 200) -> Trajectory:
    """Smooth landing from the scenario's start onto its deck at t_f_s (a stand-in for the planner).

    Ends at the deck's position and velocity at t_f with the thrust along the deck normal and
    the deck's vertical acceleration, so the attitude matches the deck's tilt at touchdown.
    """
    st = platform_state(scenario.platform, t_f_s)
    from frames import euler_to_matrix
    nrm = euler_to_matrix(st.euler_rad)[:, 2]
    c = (G + st.acceleration_mps2[2]) / nrm[2]
    a_f = c * nrm - np.array([0.0, 0.0, G])
    p0 = np.array(scenario.start.position_m)
    v0 = np.array(scenario.start.velocity_mps)
    t = np.linspace(0.0, t_f_s, n)
    P = np.zeros((n, 3)); V = np.zeros((n, 3)); A = np.zeros((n, 3)); J = np.zeros((n, 3))
    for i in range(3):
        cf = _poly7(p0[i], v0[i], 0.0, st.position_m[i], st.velocity_mps[i], a_f[i], t_f_s)
        P[:, i] = np.polyval(cf[::-1], t)
        d1 = np.polyder(cf[::-1]); d2 = np.polyder(d1); d3 = np.polyder(d2)
        V[:, i] = np.polyval(d1, t); A[:, i] = np.polyval(d2, t); J[:, i] = np.polyval(d3, t)
    v = scenario.vehicle
    return trajectory_from_flat_outputs(t, P, V, A, J, v.mass_kg, v.inertia_kgm2, float(st.euler_rad[2]))


# ---------------------------------------------------------------- the closed loop

@dataclass(frozen=True)
class FlightResult:
    t_s: np.ndarray                 # (n,) controller ticks
    position_m: np.ndarray          # (n, 3) flown
    reference_m: np.ndarray         # (n, 3) x*(t)
    thrust_normalized: np.ndarray   # (n,)
    contact: ContactEvent | None
    rms_position_error_m: float     # over the plan's span (or until touchdown)
    max_position_error_m: float
    final_state: VehicleState
    controller: ControllerState

    @property
    def landed_on_deck(self) -> bool:
        return self.contact is not None and self.contact.surface == "deck"


def _deck_reference(scenario, t_s: float) -> Reference:
    from frames import euler_to_matrix
    st = platform_state(scenario.platform, t_s)
    return deck_following_reference(st.position_m, st.velocity_mps, st.acceleration_mps2,
                                    euler_to_matrix(st.euler_rad), st.body_rate_radps, float(st.euler_rad[2]))


@dataclass(frozen=True)
class LoopTiming:
    """The closed loop's clock: the controller's rate, the physics' substeps, how long before and after."""

    rate_hz: float = 100.0
    physics_hz: float = 500.0
    t_hover_s: float = 0.0          # the plan's first sample held this long first (the MRAC adapts)
    t_extra_s: float = 1.0          # flown this long past t_f without a touchdown
    # (start, duration) pairs (s, plan clock) in which the controller does not run and the
    # autopilot keeps the last setpoint (a stall of the ground station's loop)
    loop_gaps_s: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class Measurement:
    """What the controller sees of the true state: this many ticks old, with Gaussian noise (mocap)."""

    delay_ticks: int = 0
    position_noise_m: float = 0.0
    velocity_noise_mps: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class Tracking:
    """How the plan is tracked into the deck (the flight's FlightSettings.descent)."""

    setpoint_mode: str = "attitude+rates"   # what the autopilot does with SET_ATTITUDE_TARGET (below)
    lookahead_s: float = 0.0        # the plan's feed-forward taken this much later
    predict_s: float = 0.0
    rate_lead_s: float = 0.0        # ... and its body rates (TrajectorySampler.reference)
    press_depth_m: float = 0.03     # controller.tracking.press_into_deck over the plan's last 0.4 s
    press_align_deg: tuple[float, float] | None = None   # ... only as the attitude meets the deck's (None: always)
    tilt_align_s: float = 0.0       # controller.tracking.touchdown_tilt_feedback (0: never)


def fly_trajectory(traj: Trajectory, scenario, truth: VehicleParams, controller: ControllerState,
                   wind: Wind = Wind(), autopilot: AutopilotParams | None = None, *,
                   timing: LoopTiming = LoopTiming(), measurement: Measurement = Measurement(),
                   tracking: Tracking = Tracking(), deck_half_size_m: float = 0.4,
                   ground_z_m: float | None = None,
                   plans: Callable[[float], tuple[Trajectory, float]] | None = None) -> FlightResult:
    """Fly ``traj`` from a hover at its first sample; stop at touchdown or t_f + t_extra_s.

    The vehicle first holds the plan's first sample for ``timing.t_hover_s`` (as while the planner
    solves: the MRAC adapts to the true vehicle and wind there), then the plan's clock starts.
    The deck follows ``scenario.platform`` on the plan's clock. There is no ground unless
    ``ground_z_m`` is given (the paper's decks heave through z = 0). RMS and maximum position
    errors are over the plan's span [0, t_f]. Over the plan's last 0.4 s the reference is aimed
    ``tracking.press_depth_m`` into the deck at 0.05 m/s (controller.tracking.press_into_deck) so that contact comes
    near t_f instead of grazing late; with ``tracking.press_align_deg`` = (full, none) only as the plan's
    attitude meets the deck's (the flight's default is (2, 10); None here: regardless).

    ``tracking.lookahead_s`` and ``rate_lead_s``: the plan's feed-forward and its body rates taken that much
    later (TrajectorySampler.reference).

    The controller sees the true state ``measurement.delay_ticks`` controller ticks old, with
    Gaussian noise of ``position_noise_m`` and ``velocity_noise_mps`` (mocap latency and jitter).

    ``timing.loop_gaps_s``: (start, duration) pairs (s, plan clock) in which the controller does not run
    and the autopilot keeps the last setpoint (a stall of the ground station's loop); the next
    step is told the time since the previous one, as the flight does.

    ``tracking.tilt_align_s``: the feedback across the thrust axis faded out towards t_f and back in after
    it over this long (controller.tracking.touchdown_tilt_feedback; 0: never; the flight's
    FlightSettings.descent.tilt_align_s).

    ``tracking.setpoint_mode`` is what the autopilot does with SET_ATTITUDE_TARGET: "attitude+rates" (the
    issue's model: attitude with body-rate feed-forward), "attitude" (what PX4 really does when an
    attitude is given: roll/pitch rates dropped, yaw rate fed forward) or "rates" (attitude ignored:
    PX4's rate mode with the controller's ``body_rate_cmd_radps``, the attitude loop closed at 100 Hz).

    ``plans``: replans. Called at every tick from the plan's start (t >= 0, plan clock) with t, it
    returns the plan to fly then and its start on the plan clock (``traj`` and 0.0 until a replan
    takes over); the loop tracks that plan from then on, to its own t_f (+ ``t_extra_s``). Who
    asks for replans and when is the caller's (e.g. campaign.replans, with gcs.plan_policy).
    """
    rate_hz, physics_hz, t_hover_s, t_extra_s, loop_gaps_s = (timing.rate_hz, timing.physics_hz, timing.t_hover_s,
                                                              timing.t_extra_s, timing.loop_gaps_s)
    measurement_delay_ticks, position_noise_m, velocity_noise_mps, seed = (
        measurement.delay_ticks, measurement.position_noise_m, measurement.velocity_noise_mps, measurement.seed)
    setpoint_mode, lookahead_s, predict_s, rate_lead_s = (tracking.setpoint_mode, tracking.lookahead_s,
                                                         tracking.predict_s, tracking.rate_lead_s)
    press_depth_m, press_align_deg, tilt_align_s = tracking.press_depth_m, tracking.press_align_deg, tracking.tilt_align_s
    if setpoint_mode not in ("attitude+rates", "attitude", "rates"):
        raise ValueError(f"setpoint_mode {setpoint_mode!r}: expected attitude+rates, attitude or rates")
    # the autopilot's tilt limit (MPC_TILTMAX_AIR) set to what the controller may command
    ap = autopilot or autopilot_params_for(truth, tilt_max_rad=max(math.radians(45.0), controller.config.tilt_max_rad))
    if setpoint_mode == "attitude":
        from dataclasses import replace as _replace
        ap = _replace(ap, use_rate_feedforward=False)
    surfaces = Surfaces(ground_z_m=ground_z_m, deck_motion=scenario.platform, deck_half_size_m=deck_half_size_m)
    n_sub = max(1, int(round(physics_hz / rate_hz)))
    dt_c = 1.0 / rate_hz
    dt_p = dt_c / n_sub
    n_hover = int(round(t_hover_s * rate_hz))
    t_hover_s = n_hover * dt_c
    s = hover_state(truth, traj.position_m[0], (0.0, 0.0, float(traj.euler_rad[0, 2])), -t_hover_s,
                    traj.velocity_mps[0] if n_hover == 0 else (0.0, 0.0, 0.0))
    aps = AutopilotState()
    ctrl = controller
    t0_plan = 0.0     # the flown plan's start on the plan clock (a replan's hand-over)
    t_end = traj.t_f_s + t_extra_s
    ts, ps, rs, th = [], [], [], []
    contact = None
    sq, cnt, emax = 0.0, 0, 0.0
    k = -n_hover
    sampler = TrajectorySampler(traj)
    from frames import euler_to_matrix
    n_deck = euler_to_matrix(platform_state(scenario.platform, traj.t_f_s).euler_rad)[:, 2]
    history: list[VehicleState] = []
    rng = np.random.default_rng(seed)
    last_c = G
    hover_a = None     # the hover's thrust acceleration (controller.tracking.hover_thrust_accel)
    trim = HoverTrim()
    t_last_step = None
    cmd = None
    align_rad = None if press_align_deg is None else tuple(math.radians(a) for a in press_align_deg)
    while k * dt_c < t_end - 1e-9 and contact is None:
        t = k * dt_c     # plan clock; the vehicle's clock is the same (it starts at -t_hover_s)
        if plans is not None and t >= 0.0:
            flown, t0_flown = plans(t)
            if flown is not traj:
                traj, t0_plan, sampler = flown, float(t0_flown), TrajectorySampler(flown)
                n_deck = euler_to_matrix(platform_state(scenario.platform, t0_plan + traj.t_f_s).euler_rad)[:, 2]
                t_end = t0_plan + traj.t_f_s + t_extra_s
        tp = t - t0_plan  # into the flown plan
        if t < 0.0:
            ref = Reference.hold(traj.position_m[0], float(traj.euler_rad[0, 2]))
        elif tp <= traj.t_f_s:
            ref = sampler.reference(tp, lookahead_s, rate_lead_s)
            if press_depth_m > 0.0:
                ref = press_into_deck(ref, n_deck, traj.t_f_s - tp, press_depth_m, align_rad=align_rad)
        else:
            ref = _deck_reference(scenario, t)
        history.append(s)
        seen = history[max(0, len(history) - 1 - measurement_delay_ticks)]
        if len(history) > measurement_delay_ticks + 1:
            history.pop(0)
        p_meas = seen.p_world_m + (rng.normal(0.0, position_noise_m, 3) if position_noise_m > 0 else 0.0)
        v_meas = seen.v_world_mps + (rng.normal(0.0, velocity_noise_mps, 3) if velocity_noise_mps > 0 else 0.0)
        meas = VehicleMeasurement(p_meas, v_meas, seen.q_world_body, seen.omega_body_radps)
        if predict_s > 0.0:
            meas = predict_measurement(meas, last_c, predict_s, trim=trim)
        stalled = cmd is not None and bool(loop_gaps_s) and any(g0 - 1e-9 <= t < g0 + gd - 1e-9 for g0, gd in loop_gaps_s)
        if not stalled:
            ctrl, sp = controller_step(ctrl, ref, meas, dt_c if t_last_step is None else t - t_last_step,
                                       tilt_feedback=1.0 if t < 0.0 else touchdown_tilt_feedback(traj.t_f_s - tp, tilt_align_s))
            t_last_step = t
            last_c = sp.thrust_n / ctrl.config.mass_kg
            if t < 0.0:     # the hover before the plan: the flight's Phase.HOVER
                hover_a = hover_thrust_accel(hover_a, last_c, seen.q_world_body, dt_c)
                trim = hover_trim(hover_a)
            if setpoint_mode == "rates":
                cmd = AttitudeCommand(None, sp.body_rate_cmd_radps, sp.thrust_normalized)
            else:
                cmd = AttitudeCommand(sp.q_world_body, sp.body_rate_radps, sp.thrust_normalized)
        err = float(np.linalg.norm(ref.position_m - s.p_world_m))
        if 0.0 <= t and tp <= traj.t_f_s:
            sq += err * err; cnt += 1; emax = max(emax, err)
        ts.append(t); ps.append(s.p_world_m); rs.append(ref.position_m); th.append(cmd.thrust_normalized)
        if cmd.q_world_body is None and s.contact is None and surfaces.gear_height_m == 0.0:
            s, aps, contact = _rate_mode_substeps(s, aps, cmd, truth, ap, dt_p, n_sub, wind, surfaces)
        else:
            for _ in range(n_sub):
                aps, throttle = autopilot_step(aps, cmd, s.q_world_body, s.omega_body_radps, dt_p, ap)
                r = vehicle_step(s, throttle, truth, dt_p, wind, surfaces)
                s = r.state
                if r.event is not None:
                    contact = r.event
                    break
        k += 1
    return FlightResult(np.array(ts), np.array(ps), np.array(rs), np.array(th), contact,
                        math.sqrt(sq / cnt) if cnt else 0.0, emax, s, ctrl)


def _rate_mode_substeps(s: VehicleState, aps: AutopilotState, cmd: AttitudeCommand, truth: VehicleParams,
                        ap: AutopilotParams, dt_p: float, n_sub: int, wind: Wind, surfaces: Surfaces):
    """One controller tick's ``n_sub`` autopilot and physics steps in rate mode, airborne: what the loop
    of autopilot_step and vehicle_step does, the same numbers, with the states kept in plain floats
    between the steps (sim.vehicle.airborne_steps, sim.autopilot.rate_loop_list) instead of a
    VehicleState and an AutopilotState each step. Returns (state, autopilot state, contact or None)."""
    steps = airborne_steps(s, truth, dt_p, n_sub, wind, surfaces)
    rate_sp = rate_mode_setpoint_list(cmd, ap)
    thrust = float(cmd.thrust_normalized)
    integ = aps.rate_integral.tolist()
    last = None if aps.last_omega_radps is None else aps.last_omega_radps.tolist()
    w = next(steps)
    try:
        while True:
            integ, throttles = rate_loop_list(rate_sp, thrust, w, last, integ, dt_p, ap)
            last = w
            w = steps.send(throttles)
    except StopIteration as done:
        r = done.value
    return r.state, AutopilotState(np.array(integ), np.array(last)), r.event


# ---------------------------------------------------------------- tables for the issue note and RESULTS

def fastest_polynomial_plan(scenario, t_grid_s=None, margin: float = 1.0) -> Trajectory:
    """The quickest :func:`polynomial_landing_trajectory` within the scenario's thrust, tilt and
    body-rate limits (a stand-in for the time-optimal plan), its t_f stretched by ``margin``."""
    v = scenario.vehicle
    grid = np.arange(0.5, 8.0, 0.05) if t_grid_s is None else t_grid_s
    for tf in grid:
        tr = polynomial_landing_trajectory(scenario, float(tf), 120)
        ok = (tr.thrust_n.min() >= v.thrust_min_n and tr.thrust_n.max() <= v.thrust_max_n and
              np.all(np.abs(tr.euler_rad[:, :2]) <= np.array(v.euler_limit_rad[:2])))
        if v.body_rate_limit_radps is not None:
            ok = ok and np.all(np.abs(tr.body_rate_radps) <= np.array(v.body_rate_limit_radps))
        if ok:
            return polynomial_landing_trajectory(scenario, float(tf) * margin, 200)
    raise ValueError(f"{scenario.name}: no polynomial landing within the limits below t_f = {grid[-1]:.1f} s")


@dataclass(frozen=True)
class LandingRow:
    scenario: str
    plan: str                      # "planner" or "polynomial stand-in"
    controller: str                # "LQR" or "LQR+MRAC"
    model_error: str               # e.g. "nominal" or "mass x1.2, wind 2 m/s"
    t_f_s: float
    landed_on: str | None
    t_touchdown_s: float | None
    position_error_m: float | None
    relative_normal_speed_mps: float | None
    attitude_error_deg: float | None
    rms_position_error_m: float
    max_position_error_m: float


def lab_tuned_autopilot(truth: VehicleParams, nominal=None) -> AutopilotParams:
    """The inner loops as a lab would set them up for aggressive flight: attitude P 10 1/s instead
    of PX4's default 6.5 (the rate loop is unchanged) and, from the scenario's vehicle
    (``nominal``, planner.scenario.Vehicle), its tilt limit (at most 85 deg) and rate limits
    (1.2 x the plan's body-rate limit, or 12 rad/s roll/pitch and 6 rad/s yaw when it has none)."""
    tilt = math.radians(70.0)
    rates = (12.0, 12.0, 6.0)
    if nominal is not None:
        tilt = min(math.radians(85.0), nominal.euler_limit_rad[0], nominal.euler_limit_rad[1])
        if nominal.body_rate_limit_radps is not None:
            rates = tuple(1.2 * r for r in nominal.body_rate_limit_radps)
    return autopilot_params_for(truth, att_p=(10.0, 10.0, 2.8), tilt_max_rad=tilt, rate_max_radps=rates)


def landing_row(scenario, traj, plan_label: str, *, use_mrac: bool, mass_scale: float = 1.0,
                wind_mps=(0.0, 0.0, 0.0), t_hover_s: float = 2.0, tuned: bool = True,
                mocap_delay_ticks: int = 0, mocap_noise: tuple[float, float] = (0.0, 0.0),
                setpoint_mode: str = "attitude+rates", press_depth_m: float = 0.03) -> LandingRow:
    """Fly one case and summarise it (the true vehicle = nominal scaled by ``mass_scale``)."""
    from controller.tracking import make_controller
    from sim.vehicle import vehicle_params_from_scenario
    truth = vehicle_params_from_scenario(scenario.vehicle, mass_scale=mass_scale)
    r = fly_trajectory(traj, scenario, truth, make_controller(scenario.vehicle, use_mrac=use_mrac), Wind(tuple(wind_mps)),
                       autopilot=lab_tuned_autopilot(truth, scenario.vehicle) if tuned else None,
                       timing=LoopTiming(t_hover_s=t_hover_s),
                       measurement=Measurement(delay_ticks=mocap_delay_ticks, position_noise_m=mocap_noise[0],
                                               velocity_noise_mps=mocap_noise[1]),
                       tracking=Tracking(setpoint_mode=setpoint_mode, press_depth_m=press_depth_m))
    c = r.contact
    err = "nominal" if mass_scale == 1.0 and not any(wind_mps) else \
        f"mass x{mass_scale:g}, wind {np.linalg.norm(wind_mps):g} m/s"
    if mocap_delay_ticks or any(mocap_noise):
        err += f"; mocap {10 * mocap_delay_ticks} ms late, noise {1000 * mocap_noise[0]:g} mm / {100 * mocap_noise[1]:g} cm/s"
    name = ("LQR+MRAC" if use_mrac else "LQR") + ("" if tuned else ", PX4 default att. P")
    if setpoint_mode != "attitude+rates":
        name += {"attitude": ", attitude only (PX4 drops roll/pitch FF)", "rates": ", rate mode"}[setpoint_mode]
    return LandingRow(scenario.name, plan_label, name, err, traj.t_f_s,
                      c.surface if c else None, c.t_s if c else None, c.position_error_plane_m if c else None,
                      c.relative_normal_speed_mps if c else None, math.degrees(c.attitude_error_rad) if c else None,
                      r.rms_position_error_m, r.max_position_error_m)


def rows_markdown(rows) -> str:
    head = ("| scenario | plan | controller | model error | t_f (s) | touchdown on | t (s) | position error (m) "
            "| rel. normal speed (m/s) | attitude error (deg) | RMS track error (m) | max track error (m) |")
    lines = [head, "|" + "---|" * 12]
    f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
    for r in rows:
        lines.append(f"| {r.scenario} | {r.plan} | {r.controller} | {r.model_error} | {r.t_f_s:.3f} | "
                     f"{r.landed_on or 'none'} | {f(r.t_touchdown_s, '.3f')} | {f(r.position_error_m, '.3f')} | "
                     f"{f(r.relative_normal_speed_mps, '+.3f')} | {f(r.attitude_error_deg, '.1f')} | "
                     f"{r.rms_position_error_m:.3f} | {r.max_position_error_m:.3f} |")
    return "\n".join(lines)


def rotor_demand(traj: Trajectory, params: VehicleParams) -> dict:
    """What the plan's u* = (T, tau) asks of each rotor of ``params``: f = M^-1 (T, tau).

    The planner bounds thrust and torques separately (eq. 24), but they share the rotors: at
    T_min or T_max no torque is left. Returns the lowest and highest rotor thrust asked (N), the
    rotor limit and the share of samples that no rotor setting can produce.
    """
    Minv = np.linalg.inv(params.allocation())
    f = (Minv @ np.column_stack([traj.thrust_n, traj.torque_nm]).T).T
    fmax = params.rotor.thrust_max_n
    bad = np.any((f < -1e-9) | (f > fmax + 1e-9), axis=1)
    return {"f_min_n": float(f.min()), "f_max_n": float(f.max()), "rotor_limit_n": fmax,
            "infeasible_share": float(bad.mean())}
