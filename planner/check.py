"""An independent check of an exported plan: every constraint re-evaluated on the samples, with numpy.

Nothing here uses the NLP's expressions: thrust, torques and attitude come from the exported CSV
columns, the terminal state from :mod:`planner.platform`, and the open-loop drift from integrating
the paper's dynamics (eq. 1) with RK4 under the feedforward u* of eq. (19).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from frames import euler_to_matrix, rotation_angle_between
from planner.nlp import APPROACH_ROUNDING_M, approach_first_sample
from planner.platform import platform_state
from planner.scenario import G_MPS2, Scenario
from planner.trajectory import Trajectory

_E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class PlanCheck:
    """Largest violations (in the constraint's own unit) and what the check found."""

    max_violation: float                 # largest of the bound violations and terminal/initial errors below
    violations: dict                     # name -> largest violation (N, N m, rad, rad/s, m/s^3, m)
    terminal_position_error_m: float
    terminal_velocity_error_mps: float
    terminal_attitude_error_rad: float
    terminal_body_rate_error_radps: float
    min_obstacle_clearance_m: float | None   # distance to the sphere surface (centre distance - clearance), dense
    open_loop_position_drift_m: float        # |p_sim(t_f) - p_plan(t_f)| under u* alone
    open_loop_attitude_drift_rad: float


def _cubic_dense(traj: Trajectory, per_interval: int = 10) -> np.ndarray:
    """Positions between samples from the cubic Hermite through (p, v) at each end of an interval."""
    t, p, v = traj.t_s, traj.position_m, traj.velocity_mps
    s = np.linspace(0.0, 1.0, per_interval + 1)[:-1]
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    out = []
    for k in range(len(t) - 1):
        h = t[k + 1] - t[k]
        out.append(np.outer(h00, p[k]) + np.outer(h10 * h, v[k]) + np.outer(h01, p[k + 1]) + np.outer(h11 * h, v[k + 1]))
    out.append(p[-1:])
    return np.vstack(out)


def _dynamics(x, thrust_n, torque_nm, mass, inertia):
    """Eq. (1): x = (p, v, R flattened, Omega); world ENU, body FLU."""
    v = x[3:6]
    R = x[6:15].reshape(3, 3)
    om = x[15:18]
    acc = R @ _E3 * thrust_n / mass - G_MPS2 * _E3
    W = np.array([[0.0, -om[2], om[1]], [om[2], 0.0, -om[0]], [-om[1], om[0], 0.0]])
    dR = R @ W
    dom = (torque_nm - np.cross(om, inertia * om)) / inertia
    return np.concatenate([v, acc, dR.ravel(), dom])


def simulate_open_loop(traj: Trajectory, mass_kg: float, inertia_kgm2, substeps: int = 4):
    """Integrate eq. (1) from the plan's first sample under u*(t).

    Thrust is linear between samples (the plan's acceleration is); torque is held over each
    interval, as the transcription's forward difference of Omega (eq. 12) means.

    Returns (position (N, 3), rotation matrices (N, 3, 3)) at the sample times.
    """
    inertia = np.asarray(inertia_kgm2, float)
    R0 = euler_to_matrix(traj.euler_rad[0])
    x = np.concatenate([traj.position_m[0], traj.velocity_mps[0], R0.ravel(), traj.body_rate_radps[0]])
    pos, rots = [x[0:3].copy()], [R0]
    for k in range(traj.n - 1):
        t0, t1 = traj.t_s[k], traj.t_s[k + 1]
        dt = (t1 - t0) / substeps
        for i in range(substeps):
            def u(t):
                a = (t - t0) / (t1 - t0)
                return ((1 - a) * traj.thrust_n[k] + a * traj.thrust_n[k + 1], traj.torque_nm[k])
            ta = t0 + i * dt
            f = lambda t, y: _dynamics(y, *u(t), mass_kg, inertia)  # noqa: E731
            k1 = f(ta, x)
            k2 = f(ta + dt / 2, x + dt / 2 * k1)
            k3 = f(ta + dt / 2, x + dt / 2 * k2)
            k4 = f(ta + dt, x + dt * k3)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            # keep R orthonormal against RK4's drift
            U, _, Vt = np.linalg.svd(x[6:15].reshape(3, 3))
            x[6:15] = (U @ Vt).ravel()
        pos.append(x[0:3].copy())
        rots.append(x[6:15].reshape(3, 3).copy())
    return np.array(pos), np.array(rots)


def check_plan(traj: Trajectory, scenario: Scenario, t0_s: float = 0.0, start=None) -> PlanCheck:
    """Re-check a plan against the scenario's bounds, start state and the deck at t0_s + t_f."""
    veh = scenario.vehicle
    start = scenario.start if start is None else start
    viol: dict[str, float] = {}

    def worst(name, excess):
        viol[name] = float(max(np.max(excess, initial=0.0), 0.0))

    thrust = traj.thrust_n
    worst("thrust_max_n", thrust - veh.thrust_max_n)
    worst("thrust_min_n", veh.thrust_min_n - thrust)
    worst("torque_nm", np.abs(traj.torque_nm) - np.asarray(veh.torque_max_nm))
    Rs = euler_to_matrix(traj.euler_rad)
    # Z-Y-X angles re-derived from the rotation, not taken from the CSV's own Euler columns.
    roll = np.arctan2(Rs[:, 2, 1], Rs[:, 2, 2])
    pitch = -np.arcsin(np.clip(Rs[:, 2, 0], -1, 1))
    yaw = np.arctan2(Rs[:, 1, 0], Rs[:, 0, 0])
    lim = np.asarray(veh.euler_limit_rad)
    upright = lim[:2] >= 0.5 * np.pi - 1e-4
    worst("roll_rad", np.abs(roll) - (0.5 * np.pi if upright[0] else lim[0]))
    worst("pitch_rad", np.abs(pitch) - (0.5 * np.pi if upright[1] else lim[1]))
    worst("upright", -Rs[:, 2, 2])
    worst("yaw_rad", np.abs(yaw) - lim[2])
    if veh.body_rate_limit_radps is not None:
        worst("body_rate_radps", np.abs(traj.body_rate_radps) - np.asarray(veh.body_rate_limit_radps))
    if veh.jerk_limit_mps3 is not None:
        jerk = np.diff(traj.acceleration_mps2, axis=0) / np.diff(traj.t_s)[:, None]
        worst("jerk_mps3", np.abs(jerk) - np.asarray(veh.jerk_limit_mps3))
    # Thrust along body z (eq. 8's zero rows): a + g e3 = (T/m) z_b.
    f = traj.acceleration_mps2 + G_MPS2 * _E3
    worst("thrust_direction_mps2", np.linalg.norm(f - (thrust / veh.mass_kg)[:, None] * Rs[:, :, 2], axis=1))
    # Integration consistency (eq. 12 with linear acceleration).
    h = np.diff(traj.t_s)[:, None]
    p, v, a = traj.position_m, traj.velocity_mps, traj.acceleration_mps2
    worst("integration_v_mps", np.linalg.norm(v[1:] - v[:-1] - h * (a[:-1] + a[1:]) / 2, axis=1))
    worst("integration_p_m", np.linalg.norm(p[1:] - p[:-1] - h * v[:-1] - h**2 * (2 * a[:-1] + a[1:]) / 6, axis=1))

    # Initial state.
    worst("start_position_m", np.linalg.norm(p[0] - np.asarray(start.position_m)))
    worst("start_velocity_mps", np.linalg.norm(v[0] - np.asarray(start.velocity_mps)))
    worst("start_attitude_rad", rotation_angle_between(Rs[0], euler_to_matrix(start.euler_rad)))
    worst("start_body_rate_radps", np.linalg.norm(traj.body_rate_radps[0] - np.asarray(start.body_rate_radps)))

    # Terminal state against the deck at the plan's final time.
    ds = platform_state(scenario.platform, t0_s + traj.t_f_s)
    ap = scenario.planner.approach
    target = ds.position_m + (ap.terminal_height_m * euler_to_matrix(ds.euler_rad)[:, 2] if ap is not None else 0.0)
    e_p = float(np.linalg.norm(p[-1] - target))
    e_v = float(np.linalg.norm(v[-1] - ds.velocity_mps))
    e_R = rotation_angle_between(Rs[-1], euler_to_matrix(ds.euler_rad))
    e_w = float(np.linalg.norm(traj.body_rate_radps[-1] - ds.body_rate_radps))
    viol.update({"terminal_position_m": e_p, "terminal_velocity_mps": e_v,
                 "terminal_attitude_rad": e_R, "terminal_body_rate_radps": e_w})

    if ap is not None and ap.clearance_radius_m is not None:
        # the vehicle's extent over the deck (planner.scenario.Approach): h >= r sin(tilt), with the
        # NLP's rounding of the zero (under r x APPROACH_ROUNDING_M)
        margin = []
        for k in range(approach_first_sample(traj.n, ap), traj.n - 1):
            st = platform_state(scenario.platform, t0_s + traj.t_s[k])
            nrm = euler_to_matrix(st.euler_rad)[:, 2]
            h_m = float(nrm @ (p[k] - st.position_m))
            s_tilt = float(np.linalg.norm(np.cross(Rs[k][:, 2], nrm)))
            margin.append(h_m - ap.clearance_radius_m * (math.hypot(s_tilt, APPROACH_ROUNDING_M) - APPROACH_ROUNDING_M))
        worst("deck_clearance_m", -np.asarray(margin))

    clearance = None
    if scenario.obstacles:
        dense = _cubic_dense(traj)
        margins = [np.linalg.norm(dense - np.asarray(ob.center_m), axis=1) - ob.clearance_m for ob in scenario.obstacles]
        clearance = float(np.min(np.concatenate(margins)))
        viol["obstacle_m"] = max(0.0, -clearance)

    pos_sim, R_sim = simulate_open_loop(traj, veh.mass_kg, veh.inertia_kgm2)
    drift_p = float(np.linalg.norm(pos_sim[-1] - p[-1]))
    drift_R = rotation_angle_between(R_sim[-1], Rs[-1])
    return PlanCheck(max(viol.values()), viol, e_p, e_v, e_R, e_w, clearance, drift_p, drift_R)
