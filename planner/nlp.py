"""The time-optimal landing NLP (paper eqs. 7-16) in normalised time with a quaternion attitude.

Samples k = 0..N-1 at t_k = k T/(N-1) (eq. 10). The decision variables are the final time T and,
per sample, in normalised time tau = t/T (derivatives with respect to tau carry a factor T each):

    P = p (m),  V = T v,  q (unit quaternion world<-body, w first),  C = T^2 c,  W = T Omega

with c = thrust/m (m/s^2) and Omega the body rates (FLU). The acceleration follows from them,
A = T^2 a = C z_b(q) - g T^2 e3, which is eqs. (8)-(9): the thrust acts along body z and its
magnitude is bounded. Between samples the acceleration is linear and integrated exactly (the
exact counterpart of eq. 12's Euler step), the attitude follows dq/dtau = q (x) (0, W)/2 by the
implicit midpoint rule (which keeps |q| = 1 exactly), and the body angular acceleration is the
forward difference of Omega, as eq. (12) has it; torques are eq. (8)'s I dOmega + Omega x I Omega.

How this differs from the paper's 21 variables per sample (eq. 11), and why:
* Euler angles and Euler rates are not variables: with the paper's pi/2 Euler limits the
  time-optimal path flies with the thrust horizontal, exactly the gimbal lock of Z-Y-X angles
  (roll and yaw become one), where Euler-angle variables are degenerate. A quaternion has no
  such point. Euler angles are computed from q for the limits of eq. (15) and for export.
* Normalised time makes every integration constraint linear with constant coefficients; with
  h = T/(N-1) inside each step IPOPT crawled along a bilinear manifold for hundreds of iterations.
* Thrust magnitude and body rates are variables, so the input maps never divide by a small
  thrust (a flatness map from acceleration alone has Omega ~ jerk/|a + g e3|, ill-conditioned
  at T_min).

A solver is built once per :class:`NlpKey` and re-solved with new parameters (start state, deck
motion, the deck clock's offset, obstacles), cold or warm-started with the previous multipliers.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from frames import euler_to_quat, matrix_to_quat, quat_multiply
from planner.flatness import allocation_matrix, torque_from_rates
from planner.platform import platform_state_generic
from planner.scenario import (G_MPS2, PLATFORM_DOFS, Approach, Obstacle, PlatformMotion, StartState,
                              Vehicle)

NX = 14                 # per sample: P(3), V(3), q(4), C, W(3)
C_SCALE = 10.0          # C is stored as C / C_SCALE
T_BOUNDS_S = (0.05, 30.0)
ACCEPTABLE_VIOLATION = 1e-4   # an "acceptable" IPOPT point is solved only this feasible (IPOPT's own constr_viol_tol)
OBSTACLE_MARGIN_M = 1e-3    # covers the path's deviation between the constrained samples/midpoints
APPROACH_ROUNDING_M = 0.01  # the approach's cone tip and clearance zero are rounded over this (m)
HALF_PI = 0.5 * math.pi - 1e-4  # limits this close to pi/2 mean "upright" (files write 1.5707963)
POLISH_MAX_ITER = 30    # the polish solver's iteration cap (LandingNlp.solver("polish"))
# a replan from the rest of the plan in flight converges in tens of iterations where it converges
# (planner.api.Replanner.replan); past this it is wandering, and the flight keeps its plan
REPLAN_MAX_ITER = 150
_IP, _IV, _IQ, _IC, _IW = slice(0, 3), slice(3, 6), slice(6, 10), 10, slice(11, 14)


@dataclass(frozen=True)
class NlpKey:
    """What a compiled solver depends on; anything else is a parameter."""

    vehicle: Vehicle
    n: int
    motion_structure: tuple[int, ...]
    n_obstacles: int
    approach: Approach | None = None


@dataclass(frozen=True)
class SolverOptions:
    tol: float = 1e-7
    max_iter: int = 400
    max_wall_time_s: float = 60.0   # a degenerate start can make each iteration slow: bound the solve
    # the bound is on the solve's CPU time instead of its wall time: on a dry run's lockstep clock a
    # solve takes the simulated time of its CPU time, and a loaded host must not cut it short
    cpu_time_limit: bool = False
    # a stated model of a solve's time instead of a clock: the time bounds (max_wall_time_s, a staged
    # solve's budget) are read as iterations x decision variables x this many seconds, so the same
    # problem stops at the same iteration on any host (a dry run's and a campaign's solves are then
    # reproducible). IPOPT's CPU-time bound stays as a guard at MODEL_GUARD_FACTOR x the bound.
    model_s_per_iteration_variable: float | None = None
    rate_regularisation: float = 1e-6   # weight of sum |dOmega|^2: removes singular arcs and free spin
    thrust_regularisation: float = 1e-6  # weight of sum |dC|^2
    effort_regularisation: float = 1e-4  # weight of mean (c/c_max)^2: picks one path where only T matters
    spin_regularisation: float = 1e-4    # weight of mean |Omega|^2 (rad/s)^2: without it the attitude wanders where T does not care
    yaw_spin_regularisation: float = 0.0  # weight of mean Omega_z^2 (body yaw rate; planner.staged sets it)
    mu_strategy: str = "adaptive"
    # MUMPS on this small banded KKT: its scaling and permutation cost more than they bring, AMD
    # ordering beats the automatic choice, and the default 1000 % workspace is reallocated each time.
    ipopt: dict = field(default_factory=lambda: {"ipopt.mumps_permuting_scaling": 0, "ipopt.mumps_scaling": 0,
                                                 "ipopt.mumps_pivot_order": 0, "ipopt.mumps_mem_percent": 5})


MODEL_GUARD_FACTOR = 3.0     # IPOPT's CPU bound under a time model: a guard against a stuck iteration, not the bound


def model_max_iter(options: SolverOptions, n_variables: int) -> int:
    """IPOPT's iteration bound: ``max_iter``, and under a time model (SolverOptions.
    model_s_per_iteration_variable) also the iterations that fit in ``max_wall_time_s``."""
    k = options.model_s_per_iteration_variable
    if k is None:
        return options.max_iter
    return max(1, min(options.max_iter, int(options.max_wall_time_s / (k * max(1, n_variables)))))


def ipopt_options(options: SolverOptions, n_variables: int) -> dict[str, dict]:
    """IPOPT's options for each solver kind ("cold", "warm", "polish", "replan") of an NLP with ``n_variables``."""
    base = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": options.tol, "ipopt.acceptable_tol": 1e-5, "ipopt.acceptable_iter": 10,
            "ipopt.max_iter": model_max_iter(options, n_variables),
            **({"ipopt.max_cpu_time": options.max_wall_time_s * MODEL_GUARD_FACTOR}
               if options.model_s_per_iteration_variable is not None
               else {"ipopt.max_cpu_time": options.max_wall_time_s} if options.cpu_time_limit
               else {"ipopt.max_wall_time": options.max_wall_time_s}),
            "ipopt.linear_solver": "mumps",
            "ipopt.mu_strategy": options.mu_strategy}
    base.update(options.ipopt)
    warm = dict(base)
    # a replan starts near its answer: a small mu_init with the adaptive rule takes a fraction of
    # the iterations of a monotone rule or a cold start (bench/bench_replan.py)
    warm.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4,
                 "ipopt.warm_start_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6,
                 "ipopt.warm_start_slack_bound_push": 1e-6, "ipopt.mu_strategy": "adaptive"})
    # the polish (planner.staged): a warm solve with few iterations. With the regularisers off
    # the problem is degenerate where t_f does not care (free spin, singular arcs): IPOPT wanders
    # there for hundreds of iterations that barely move t_f.
    polish = {**warm, "ipopt.max_iter": min(options.max_iter, POLISH_MAX_ITER)}
    replan = {**warm, "ipopt.max_iter": min(warm["ipopt.max_iter"], REPLAN_MAX_ITER)}
    return {"cold": base, "warm": warm, "polish": polish, "replan": replan}


@dataclass(frozen=True)
class NlpSolution:
    """Raw solver output: primal and dual vectors (for warm starts) and IPOPT's statistics."""

    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    params: np.ndarray
    t_f_s: float
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    clearance: bool = False     # the approach's deck clearance held (LandingNlp.solve)
    clearance_skipped: bool = False   # solved without it: planner.api.solve_cold had no time left for its stage


def pack_motion(motion: PlatformMotion) -> list[float]:
    vals = [motion.offset(d) for d in PLATFORM_DOFS]
    for d in PLATFORM_DOFS:
        for term in motion.terms(d):
            vals += [term.amplitude, term.omega_radps, term.phase_rad]
    return vals


def _sym_platform(P_motion, structure, t):
    """Deck state at time t from the parameter slice laid out by :func:`pack_motion`."""
    offsets = [P_motion[i] for i in range(6)]
    terms, k = {}, 6
    for d, count in zip(PLATFORM_DOFS, structure):
        terms[d] = []
        for _ in range(count):
            terms[d].append((P_motion[k], P_motion[k + 1], P_motion[k + 2]))
            k += 3
    return platform_state_generic(offsets, terms, t, ca)


def approach_first_sample(n: int, approach: Approach) -> int:
    """First sample the approach constraints hold at: the plan's last ``approach.share`` (a start
    far and low beside the deck is outside any cone above it)."""
    return int(math.floor((n - 1) * (1.0 - approach.share)))


def _euler_axes(eul):
    """World x and y axes of a body with Z-Y-X Euler angles (columns 0 and 1 of R)."""
    a, b, c = eul
    ca_, sa, cb, sb, cc, sc = ca.cos(a), ca.sin(a), ca.cos(b), ca.sin(b), ca.cos(c), ca.sin(c)
    return (ca.vertcat(cb * cc, cb * sc, -sb),
            ca.vertcat(cc * sa * sb - ca_ * sc, ca_ * cc + sa * sb * sc, cb * sa))


def _quat_matrix(q):
    """Rotation matrix (casadi 3x3) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def _quat_times_vec(q, v):
    """q (x) (0, v) for a quaternion q and a vector v."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(-x * v[0] - y * v[1] - z * v[2],
                      w * v[0] + y * v[2] - z * v[1],
                      w * v[1] - x * v[2] + z * v[0],
                      w * v[2] + x * v[1] - y * v[0])


# IPOPT's derivative functions by nlpsol option -> the name a built solver holds them under
_SHARED_DERIVATIVES = {"grad_f": "nlp_grad_f", "jac_g": "nlp_jac_g", "hess_lag": "nlp_hess_l"}


@dataclass(frozen=True)
class _Symbols:
    """The NLP's symbols (casadi SX) and the expressions its parts share (LandingNlp._symbols):
    w = (T, X) with T = t_f and X the samples in normalised time; T2 = T^2; A = T^2 a, tau = T^2
    torque, dW the differenced rates; the deck's state at t_f (dpos, dvel, deul, dom)."""

    T: object
    X: object
    P: object
    w: object
    d: float
    T2: object
    pos: object
    V: object
    Q: object
    C: object
    W: object
    p0: object
    v0: object
    q0: object
    om0: object
    t0: object
    Pm: object
    Pobs: object
    w_yaw_spin: object
    w_spin: object
    w_rate: object
    w_thrust: object
    w_effort: object
    dpos: object
    dvel: object
    deul: object
    dom: object
    Rs: list
    zb: object
    A: object
    dW: object
    tau: object


class _Rows:
    """The constraint rows g as they are added, with their bounds and their layout."""

    def __init__(self):
        self.g, self.lbg, self.ubg = [], [], []
        self.layout: list[tuple[int, int, bool]] = []

    @property
    def count(self) -> int:
        return sum(x.shape[0] for x in self.g)

    def add(self, expr, lo, hi, per_sample: bool | None = None) -> None:
        """Constraint rows: a matrix whose columns are samples (or intervals), or a column of one
        row per sample with ``per_sample=True``."""
        r, c = expr.shape
        if per_sample:
            r, c = 1, r
        self.layout.append((r, c, c > 1 if per_sample is None else per_sample))
        expr = ca.vec(expr)
        self.g.append(expr)
        m = expr.shape[0]
        self.lbg.append(np.broadcast_to(np.asarray(lo, float), (m,)).copy())
        self.ubg.append(np.broadcast_to(np.asarray(hi, float), (m,)).copy())


class LandingNlp:
    """One compiled NLP; :meth:`solve` may be called many times with new parameters."""

    def __init__(self, key: NlpKey, options: SolverOptions = SolverOptions(),
                 solvers: tuple[str, ...] = ("cold", "warm")):
        """``solvers``: the IPOPT instances to build now (the others are built on first use, see
        :meth:`solver`)."""
        self.key = key
        self.options = options
        self.iterations_total = 0   # IPOPT iterations of every solve so far (a dry run's latency model)
        n = key.n
        self.n = n
        self.n_motion = 6 + 3 * sum(key.motion_structure)
        # p0 v0 q0 om0 | t0 | motion | obstacles | w_yaw_spin w_spin w_rate w_thrust w_effort (the
        # regularisers' weights are parameters so that the polish stage turns them off without a
        # second solver)
        self.n_params = 13 + 1 + self.n_motion + 4 * key.n_obstacles + 5

        sy = self._symbols()
        self._outputs = ca.Function("outputs", [sy.w, sy.P], [sy.A / sy.T2, sy.W / sy.T, sy.tau / sy.T2])
        self._approach_rows: tuple[int, int, int] | None = None
        self.has_clearance = False   # the approach's deck clearance rows (Approach.clearance_radius_m)
        rows = _Rows()
        self._dynamics(sy, rows.add)
        self._limits(sy, rows.add)
        align_cost = self._approach(sy, rows)
        # (rows per column, columns, per-sample) of each block of g, in order: how a solution's
        # multipliers are carried onto another N (:meth:`transfer`)
        self._layout: list[tuple[int, int, bool]] = rows.layout
        self._g = ca.vertcat(*rows.g)
        self.lbg = np.concatenate(rows.lbg)
        self.ubg = np.concatenate(rows.ubg)
        w, P = sy.w, sy.P
        self.n_w = w.shape[0]
        self._g_fun = ca.Function("g", [w, P], [self._g])

        lbx = np.full((NX, n), -np.inf)
        ubx = np.full((NX, n), np.inf)
        lbx[_IC, :] = 0.0
        self.lbx = np.r_[T_BOUNDS_S[0], lbx.ravel(order="F")]
        self.ubx = np.r_[T_BOUNDS_S[1], ubx.ravel(order="F")]

        self._f = self._objective(sy, align_cost)
        self._f_fun = ca.Function("f", [w, P], [self._f])
        nlp = {"x": w, "p": P, "f": self._f, "g": self._g}
        self._nlp_dict = nlp
        self._solver_opts = ipopt_options(options, self.n_w)
        self._solvers: dict[str, ca.Function] = {}
        self.build_time_s = 0.0   # of the solvers (nlpsol) built so far; not the expressions
        for kind in solvers:
            self.solver(kind)

    def _symbols(self) -> _Symbols:
        """The decision variables w = (T, X), the parameters P, and what every part is made of."""
        key, n = self.key, self.n
        veh = key.vehicle
        T = ca.SX.sym("T")
        X = ca.SX.sym("X", NX, n)
        P = ca.SX.sym("P", self.n_params)
        w = ca.vertcat(T, ca.vec(X))
        d = 1.0 / (n - 1)
        T2 = T * T

        pos, V, Q, C, W = X[_IP, :], X[_IV, :], X[_IQ, :], X[_IC, :] * C_SCALE, X[_IW, :]
        p0, v0, q0, om0 = P[0:3], P[3:6], P[6:10], P[10:13]
        t0 = P[13]
        Pm = P[14:14 + self.n_motion]
        Pobs = P[14 + self.n_motion:-5]
        w_yaw_spin, w_spin, w_rate, w_thrust, w_effort = P[-5], P[-4], P[-3], P[-2], P[-1]
        dpos, dvel, _, deul, _, dom = _sym_platform(Pm, key.motion_structure, t0 + T)

        Rs = [_quat_matrix(Q[:, k]) for k in range(n)]
        zb = ca.horzcat(*[R[:, 2] for R in Rs])
        A = zb * ca.repmat(C, 3, 1) - ca.repmat(ca.vertcat(0, 0, G_MPS2) * T2, 1, n)   # T^2 a
        dW = (W[:, 1:] - W[:, :-1]) / d
        dW_n = ca.horzcat(dW, dW[:, -1])
        tau = ca.horzcat(*[ca.vertcat(*torque_from_rates(veh.inertia_kgm2,
                                                         [W[0, k], W[1, k], W[2, k]],
                                                         [dW_n[0, k], dW_n[1, k], dW_n[2, k]], ca))
                           for k in range(n)])                                   # T^2 tau

        return _Symbols(T, X, P, w, d, T2, pos, V, Q, C, W, p0, v0, q0, om0, t0, Pm, Pobs, w_yaw_spin, w_spin, w_rate,
                        w_thrust, w_effort, dpos, dvel, deul, dom, Rs, zb, A, dW, tau)

    def _dynamics(self, sy: _Symbols, add) -> None:
        """Eqs. (12) and (14): the transcribed dynamics, the start and the touchdown state."""
        key, n = self.key, self.n
        T, d, pos, V, Q, W = sy.T, sy.d, sy.pos, sy.V, sy.Q, sy.W
        p0, v0, q0, om0, dpos, dvel = sy.p0, sy.v0, sy.q0, sy.om0, sy.dpos, sy.dvel
        deul, dom, Rs, A = sy.deul, sy.dom, sy.Rs, sy.A
        # (12) translation: exact integration of piecewise-linear acceleration (linear in P, V, A).
        A_k, A_k1 = A[:, :-1], A[:, 1:]
        add((V[:, 1:] - V[:, :-1]) / d - 0.5 * (A_k + A_k1), 0.0, 0.0)
        add((pos[:, 1:] - pos[:, :-1]) / d - V[:, :-1] - d * (2.0 * A_k + A_k1) / 6.0, 0.0, 0.0)
        # (12) rotation: implicit midpoint on dq/dtau = q (x) (0, W)/2.
        q_def = []
        for k in range(n - 1):
            q_mid = 0.5 * (Q[:, k] + Q[:, k + 1])
            w_mid = 0.5 * (W[:, k] + W[:, k + 1])
            q_def.append((Q[:, k + 1] - Q[:, k]) / d - 0.5 * _quat_times_vec(q_mid, w_mid))
        add(ca.horzcat(*q_def), 0.0, 0.0)

        # (14) initial state.
        add(pos[:, 0] - p0, 0.0, 0.0)
        add(V[:, 0] - T * v0, 0.0, 0.0)
        add(Q[:, 0] - q0, 0.0, 0.0)
        add(W[:, 0] - T * om0, 0.0, 0.0)

        # (14) terminal state: the deck's state at the free final time; attitude R_N = R_deck.
        xd, yd = _euler_axes(deul)
        RN = Rs[-1]
        h_td = 0.0 if key.approach is None else key.approach.terminal_height_m
        if h_td > 0.0:   # a point above the deck centre (its velocity's omega x h n term, < 3 cm/s here, is left out)
            add(pos[:, -1] - ca.vertcat(*dpos) - h_td * ca.cross(xd, yd), 0.0, 0.0)
        else:
            add(pos[:, -1] - ca.vertcat(*dpos), 0.0, 0.0)
        add(V[:, -1] - T * ca.vertcat(*dvel), 0.0, 0.0)
        add(ca.vertcat(ca.dot(RN[:, 2], xd), ca.dot(RN[:, 2], yd), ca.dot(RN[:, 0], yd)), 0.0, 0.0)
        add(W[:, -1] - T * ca.vertcat(*dom), 0.0, 0.0)


    def _limits(self, sy: _Symbols, add) -> None:
        """Eqs. (13), (15) and (27): thrust, attitude, torque, rotor, rate and jerk bounds; the spheres."""
        key, n = self.key, self.n
        veh = key.vehicle
        T, d, T2, pos, V, C = sy.T, sy.d, sy.T2, sy.pos, sy.V, sy.C
        W, Pobs, Rs, A, tau = sy.W, sy.Pobs, sy.Rs, sy.A, sy.tau
        # (13) thrust bounds T_min/m <= c <= T_max/m, in normalised units.
        fmax = veh.thrust_max_n / veh.mass_kg
        fmin = veh.thrust_min_n / veh.mass_kg
        add(ca.vertcat(fmax * T2 - C, C - fmin * T2) / fmax, 0.0, np.inf)

        # (15) Euler bounds: upright (R22 >= 0) always; tighter limits as cones on R's entries.
        R20 = ca.horzcat(*[R[2, 0] for R in Rs])
        R21 = ca.horzcat(*[R[2, 1] for R in Rs])
        R22 = ca.horzcat(*[R[2, 2] for R in Rs])
        add(R22, 0.0, np.inf)
        roll_lim, pitch_lim, yaw_lim = veh.euler_limit_rad
        if roll_lim < HALF_PI:      # |atan2(R21, R22)| <= roll_lim
            tr = math.tan(roll_lim)
            add(ca.vertcat(tr * R22 - R21, tr * R22 + R21), 0.0, np.inf)
        if pitch_lim < HALF_PI:     # |asin(R20)| <= pitch_lim
            add(R20, -math.sin(pitch_lim), math.sin(pitch_lim))
        if yaw_lim < math.pi - 1e-6:
            # |atan2(R10, R00)| <= yaw_lim as cones on R's entries, not atan2 itself: with the thrust
            # horizontal (pitch pi/2, where time-optimal plans fly) R00 = R10 = 0 and atan2's
            # derivatives are unbounded, which IPOPT meets with Hessian regularisation at every step.
            R00 = ca.horzcat(*[R[0, 0] for R in Rs])
            R10 = ca.horzcat(*[R[1, 0] for R in Rs])
            if yaw_lim < HALF_PI:
                ty = math.tan(yaw_lim)
                add(ca.vertcat(ty * R00 - R10, ty * R00 + R10), 0.0, np.inf)
            elif yaw_lim <= 0.5 * math.pi + 1e-4:
                add(R00, 0.0, np.inf)
            else:   # a cone wider than a half plane: cos(angle from x) >= cos(yaw_lim), rounded at the axis
                add(R00 - math.cos(yaw_lim) * ca.sqrt(R00 * R00 + R10 * R10 + 1e-6), 0.0, np.inf)

        # (13) torque bounds per axis.
        tmax = ca.DM(np.asarray(veh.torque_max_nm, float))
        add(ca.vertcat(ca.repmat(tmax * T2, 1, n) - tau, ca.repmat(tmax * T2, 1, n) + tau)
            / ca.repmat(ca.vertcat(tmax, tmax), 1, n), 0.0, np.inf)

        # Optional per-rotor bounds: the four rotors make thrust and torques together.
        if veh.arm_length_m is not None:
            Minv = ca.DM(np.linalg.inv(allocation_matrix(veh.arm_length_m, veh.yaw_moment_per_thrust_m)))
            u = ca.vertcat(C * veh.mass_kg, tau)                      # T^2 (T, tau)
            f = Minv @ u                                              # T^2 f, per rotor
            fr_min, fr_max = veh.thrust_min_n / 4.0, veh.thrust_max_n / 4.0
            add(ca.vertcat(f - fr_min * ca.repmat(T2, 4, n), fr_max * ca.repmat(T2, 4, n) - f) / fr_max, 0.0, np.inf)

        # Optional limits the paper's experiment needed.
        if veh.body_rate_limit_radps is not None:
            rmax = ca.DM(np.asarray(veh.body_rate_limit_radps, float))
            lim = ca.repmat(rmax * T, 1, n)
            add(ca.vertcat(lim - W, lim + W) / ca.repmat(ca.vertcat(rmax, rmax), 1, n), 0.0, np.inf)
        if veh.jerk_limit_mps3 is not None:
            jmax = ca.DM(np.asarray(veh.jerk_limit_mps3, float))
            dA = A[:, 1:] - A[:, :-1]          # = d T^3 jerk
            lim = ca.repmat(jmax * (d * T2 * T), 1, n - 1)
            add(ca.vertcat(lim - dA, lim + dA) / ca.repmat(ca.vertcat(jmax, jmax) * d, 1, n - 1), 0.0, np.inf)

        # (27) obstacle spheres at every sample and every interval midpoint (cubic Hermite midpoint).
        if key.n_obstacles:
            mid = 0.5 * (pos[:, :-1] + pos[:, 1:]) + d * (V[:, :-1] - V[:, 1:]) / 8.0
            for i in range(key.n_obstacles):
                c = Pobs[4 * i:4 * i + 3]
                r = Pobs[4 * i + 3] + OBSTACLE_MARGIN_M
                for pts in (pos, mid):
                    dd = pts - ca.repmat(c, 1, pts.shape[1])
                    add((ca.sum1(dd * dd) - r * r) / (r * r), 0.0, np.inf)


    def _approach(self, sy: _Symbols, rows: _Rows):
        """The touchdown approach's rows (planner.scenario.Approach); returns its align cost (0 without)."""
        key, n = self.key, self.n
        add = rows.add
        align_cost = 0.0
        T, d, pos, V, t0, Pm = sy.T, sy.d, sy.pos, sy.V, sy.t0, sy.Pm
        zb = sy.zb
        # Optional touchdown envelope (planner.scenario.Approach): inside a cone above the deck centre,
        # sink rate towards it at most v_td + h / tau_c, with the deck's pose at each sample's own time.
        if key.approach is None:
            return 0.0
        v_td, tau_c = key.approach.speed_mps, key.approach.time_constant_s
        slope, eps = key.approach.cone_slope, APPROACH_ROUNDING_M
        # Rows for every sample after the start; which ones hold is a bound chosen per solve
        # (:meth:`approach_bounds`): a replan from inside the approach keeps the landing's
        # approach, not the last ``share`` of its own samples (that replan skimmed the deck).
        r_c = key.approach.clearance_radius_m
        self.has_clearance = r_c is not None
        hs, sinks, clear, align = [], [], [], []
        tau_w = key.approach.final_align_window_s
        for k in range(1, n - 1):
            dp_k, dv_k, _, de_k, _, _ = _sym_platform(Pm, key.motion_structure, t0 + T * (k * d))
            xk, yk = _euler_axes(de_k)
            nk = ca.cross(xk, yk)
            rel = pos[:, k] - ca.vertcat(*dp_k)
            h = ca.dot(nk, rel)
            lat = rel - h * nk
            hs.append(h - slope * (ca.sqrt(ca.dot(lat, lat) + eps * eps) - eps))
            # n . (V - T v_deck) is T times the normal speed; >= -T (v_td + h / tau_c)
            sinks.append((ca.dot(nk, V[:, k] - T * ca.vertcat(*dv_k)) + T * (v_td + h / tau_c)) / (v_td + 1.0))
            # sin^2 of the tilt from the deck normal: |zb x n|^2 (not 1 - (zb.n)^2: >= 0 off |q| = 1)
            zn = ca.cross(zb[:, k], nk)
            s2 = ca.dot(zn, zn)
            if key.approach.final_align_cost_s > 0.0:   # weighted up to t_f
                align.append(ca.fmax(0.0, 1.0 - T * (1.0 - k * d) / tau_w) * s2)
            if r_c is not None:   # h >= r sin(tilt), its zero rounded over eps
                clear.append((h - r_c * (ca.sqrt(s2 + eps * eps) - eps)) / r_c)
        self._approach_rows = (rows.count, n - 2, 2 + (r_c is not None))   # first row, rows per kind, kinds
        add(ca.vertcat(*hs), 0.0, np.inf, per_sample=True)
        add(ca.vertcat(*sinks), 0.0, np.inf, per_sample=True)
        if clear:
            add(ca.vertcat(*clear), 0.0, np.inf, per_sample=True)
        if align:
            # a cost, not a bound: bounds on the tilt near t_f left 2-6 of 8 deck phases unsolved
            # (bench/RESULTS.md). The weight falls linearly from 1 at t_f to 0 a window before it,
            # in time (a replan late in the landing spans ~1 s); the sum is that weighted mean.
            align_cost = key.approach.final_align_cost_s * ca.sum1(ca.vertcat(*align)) * (T * d) / (0.5 * tau_w)
        if key.approach.final_tilt_rad is not None:
            k0 = int(math.floor((n - 1) * (1.0 - key.approach.final_share)))
            tilts = []
            for k in range(k0, n - 1):
                _, _, _, de_k, _, _ = _sym_platform(Pm, key.motion_structure, t0 + T * (k * d))
                xk, yk = _euler_axes(de_k)
                tilts.append(ca.dot(zb[:, k], ca.cross(xk, yk)) - math.cos(key.approach.final_tilt_rad))
            add(ca.vertcat(*tilts) * 100.0, 0.0, np.inf, per_sample=True)
        return align_cost

    def _objective(self, sy: _Symbols, align_cost):
        """t_f plus tiny regularisers that make the solution unique where t_f does not care."""
        veh, n = self.key.vehicle, self.n
        fmax = veh.thrust_max_n / veh.mass_kg
        T, d, T2, C, W, w_yaw_spin = sy.T, sy.d, sy.T2, sy.C, sy.W, sy.w_yaw_spin
        w_spin, w_rate, w_thrust, w_effort, dW = sy.w_spin, sy.w_rate, sy.w_thrust, sy.w_effort, sy.dW
        # Objective: t_f plus tiny regularisers that make the solution unique where t_f does not care.
        tref = float(np.max(np.asarray(veh.torque_max_nm)) / max(veh.inertia_kgm2))
        reg = w_rate * ca.sumsqr(dW / tref) * d
        reg = reg + w_thrust * ca.sumsqr((C[:, 1:] - C[:, :-1]) / fmax)
        reg = reg + w_effort * ca.sumsqr(C / (fmax * T2)) / n
        reg = reg + w_spin * ca.sumsqr(W / T) / n
        # the body yaw rate alone: the one direction t_f does not care about at all (roll and pitch
        # rates tilt the thrust, and a cost on them lengthens the plan)
        reg = reg + w_yaw_spin * ca.sumsqr(W[2, :] / T) / n
        return T + reg + align_cost

    def solver(self, kind: str) -> ca.Function:
        """The IPOPT instance for ``kind`` ("cold", "warm", "polish", "replan"), built on first use. The first
        one generates the derivatives (most of a build); the others are given the same functions,
        as they differ only in IPOPT's options."""
        s = self._solvers.get(kind)
        if s is None:
            t = time.perf_counter()
            opts = dict(self._solver_opts[kind])
            if self._solvers:
                first = next(iter(self._solvers.values()))
                have = set(first.get_function())
                opts.update({opt: first.get_function(fn) for opt, fn in _SHARED_DERIVATIVES.items() if fn in have})
            s = self._solvers[kind] = ca.nlpsol(f"landing_{kind}", "ipopt", self._nlp_dict, opts)
            self.build_time_s += time.perf_counter() - t
        return s

    # ------------------------------------------------------------------ parameters and vectors

    def pack_params(self, start: StartState, motion: PlatformMotion, t0_s: float,
                    obstacles: tuple[Obstacle, ...], spin_regularisation: float | None = None,
                    regularisation_scale: float = 1.0) -> np.ndarray:
        """The parameter vector; ``regularisation_scale`` multiplies every regulariser's weight
        (0: the plain time-optimal problem, what the polish stage solves)."""
        if motion.structure() != self.key.motion_structure:
            raise ValueError("deck motion structure differs from the compiled solver's")
        if len(obstacles) != self.key.n_obstacles:
            raise ValueError("obstacle count differs from the compiled solver's")
        vals = list(start.position_m) + list(start.velocity_mps) + list(euler_to_quat(start.euler_rad))
        vals += list(start.body_rate_radps) + [t0_s] + pack_motion(motion)
        for ob in obstacles:
            vals += list(ob.center_m) + [ob.clearance_m]
        o = self.options
        vals.append(o.yaw_spin_regularisation)
        vals.append(o.spin_regularisation if spin_regularisation is None else spin_regularisation)
        vals += [o.rate_regularisation, o.thrust_regularisation, o.effort_regularisation]
        vals[-5:] = [regularisation_scale * x for x in vals[-5:]]
        return np.asarray(vals, float)

    def with_regularisation(self, params: np.ndarray, scale: float, yaw_spin: float | None = None) -> np.ndarray:
        """``params`` with the regularisers' weights at ``scale`` times the options' (0: off), the
        body-yaw-rate one at ``yaw_spin`` (None: scaled too)."""
        o = self.options
        out = np.asarray(params, float).copy()
        out[-5:] = scale * np.array([o.yaw_spin_regularisation, o.spin_regularisation, o.rate_regularisation,
                                     o.thrust_regularisation, o.effort_regularisation])
        if yaw_spin is not None:
            out[-5] = yaw_spin
        return out

    def pack_w(self, t_f_s: float, p, v, a, psi, end_rates_radps=None) -> np.ndarray:
        """Decision vector from physical samples: p (m), v (m/s), a (m/s^2), heading psi (Z-Y-X yaw, rad).
        ``end_rates_radps``: (first, last) body rates to put at the ends instead of the
        differenced ones (the start's and the deck's, which the end constraints ask)."""
        T = float(t_f_s)
        p, v, a, psi = (np.asarray(x, float) for x in (p, v, a, psi))
        n = p.shape[0]
        f = a + np.array([0.0, 0.0, G_MPS2])
        c = np.linalg.norm(f, axis=1)
        qs = np.zeros((n, 4))
        for k in range(n):
            z_b = f[k] / max(c[k], 1e-9)
            y_c = np.array([-np.sin(psi[k]), np.cos(psi[k]), 0.0])
            x_b = np.cross(y_c, z_b)
            x_b /= np.linalg.norm(x_b)
            q = matrix_to_quat(np.column_stack([x_b, np.cross(z_b, x_b), z_b]))
            if k and np.dot(q, qs[k - 1]) < 0:
                q = -q
            qs[k] = q
        d = 1.0 / (n - 1)
        W = np.zeros((n, 3))
        for k in range(n - 1):   # W at the midpoints from the relative rotation, then to samples
            dq = quat_multiply(qs[k] * np.array([1, -1, -1, -1]), qs[k + 1])
            W[k] += dq[1:] * 2.0 / d
        W[1:-1] = 0.5 * (W[:-2] + W[1:-1])
        W[-1] = W[-2]
        if end_rates_radps is not None:
            W[0], W[-1] = T * np.asarray(end_rates_radps[0], float), T * np.asarray(end_rates_radps[1], float)
        X = np.zeros((NX, n))
        X[_IP] = p.T
        X[_IV] = T * v.T
        X[_IQ] = qs.T
        X[_IC] = T * T * c / C_SCALE
        X[_IW] = W.T
        return np.r_[T, X.ravel(order="F")]

    def unpack(self, w: np.ndarray, params: np.ndarray) -> dict:
        """Physical samples of a solution: t_f_s, p, v, a (N,3), q (N,4), body_rate (N,3), torque (N,3), thrust_n (N,)."""
        X = np.asarray(w[1:]).reshape((NX, self.n), order="F")
        T = float(w[0])
        a, om, tau = (np.asarray(x).T for x in self._outputs(w, params))
        c = X[_IC] * C_SCALE / (T * T)
        return {"t_f_s": T, "p": X[_IP].T.copy(), "v": X[_IV].T.copy() / T, "a": a, "q": X[_IQ].T.copy(),
                "body_rate": om, "torque": tau, "thrust_n": self.key.vehicle.mass_kg * c}

    # ------------------------------------------------------------------ solving

    def approach_bounds(self, first_sample: int | None = None, clearance: bool = True) -> np.ndarray:
        """Lower constraint bounds with the approach holding from ``first_sample`` on (None: the
        plan's last ``approach.share``, :func:`approach_first_sample`), its deck clearance only with
        ``clearance``; no approach: ``lbg``."""
        if self._approach_rows is None:
            return self.lbg
        k0 = approach_first_sample(self.n, self.key.approach) if first_sample is None else int(first_sample)
        off = max(0, min(k0, self.n - 1) - 1)     # rows start at sample 1
        row0, per, kinds = self._approach_rows
        lbg = self.lbg.copy()
        for r in range(row0, row0 + kinds * per, per):
            lbg[r:r + off] = -np.inf
        if kinds == 3 and not clearance:
            lbg[row0 + 2 * per:row0 + 3 * per] = -np.inf
        return lbg

    def transfer(self, coarse: "LandingNlp", sol: NlpSolution) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(w0, lam_x0, lam_g0) on this NLP's N from a solution of ``coarse`` (same structure,
        another N): samples interpolated linearly in normalised time (quaternions renormalised),
        and the multipliers of per-sample rows scaled by the ratio of the steps, as a
        discretisation's multipliers are (they approximate costates times the step)."""
        if len(coarse._layout) != len(self._layout):
            raise ValueError("transfer: the two NLPs differ in structure")
        nc, n = coarse.n, self.n
        ratio = (nc - 1) / (n - 1)
        tau_c, tau = np.linspace(0.0, 1.0, nc), np.linspace(0.0, 1.0, n)

        def resample(M, scale):   # rows x nc -> rows x n
            return np.vstack([np.interp(tau, tau_c, row) for row in M]) * scale

        Xc = np.asarray(sol.w[1:]).reshape((NX, nc), order="F")
        X = resample(Xc, 1.0)
        X[_IQ] /= np.linalg.norm(X[_IQ], axis=0, keepdims=True)
        w0 = np.r_[sol.w[0], X.ravel(order="F")]
        Lc = np.asarray(sol.lam_x[1:]).reshape((NX, nc), order="F")
        lam_x = np.r_[sol.lam_x[0], resample(Lc, ratio).ravel(order="F")]
        out, i = [], 0
        for (rc, cc, per_c), (r, c, per) in zip(coarse._layout, self._layout):
            block = np.asarray(sol.lam_g[i:i + rc * cc])
            i += rc * cc
            if per and per_c and rc == r:
                M = block.reshape((rc, cc), order="F")
                src = np.linspace(0.0, 1.0, cc)
                dst = np.linspace(0.0, 1.0, c)
                out.append((np.vstack([np.interp(dst, src, row) for row in M]) * ((cc - 1) / max(c - 1, 1))).ravel(order="F"))
            elif rc * cc == r * c:
                out.append(block.copy())
            else:
                out.append(np.zeros(r * c))
        return w0, lam_x, np.concatenate(out)

    def solve(self, params: np.ndarray, w0: np.ndarray, lam_x0: np.ndarray | None = None,
              lam_g0: np.ndarray | None = None, approach_from: int | None = None,
              clearance: bool = True, t_bounds_s: tuple[float, float] | None = None,
              polish: bool = False, replan: bool = False) -> NlpSolution:
        """Solve from the primal guess w0; with multipliers given, as a warm start (``polish``: on
        the polish instance, a warm start of at most POLISH_MAX_ITER iterations; ``replan``: on the
        replan instance, at most REPLAN_MAX_ITER).
        ``approach_from``: the first sample the approach holds at (None: the plan's last share).
        ``clearance``: whether the approach's deck clearance holds (if compiled; see
        planner.api.solve_cold for why a cold solve leaves it out first). ``t_bounds_s``: bounds
        on t_f for this solve (None: T_BOUNDS_S)."""
        warm = lam_x0 is not None and lam_g0 is not None
        if (polish or replan) and not warm:
            raise ValueError("solve: a polish or a replan starts from a solution's multipliers")
        solver = self.solver("polish" if polish else "replan" if replan else "warm" if warm else "cold")
        clearance = clearance and self.has_clearance
        lbg = self.approach_bounds(approach_from, clearance)
        lbx, ubx = self.lbx, self.ubx
        if t_bounds_s is not None:
            lbx, ubx = lbx.copy(), ubx.copy()
            lbx[0], ubx[0] = t_bounds_s
        args = {"x0": w0, "p": params, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": self.ubg}
        if warm:
            args["lam_x0"] = lam_x0
            args["lam_g0"] = lam_g0
        res = solver(**args)
        st = solver.stats()
        self.iterations_total += max(0, int(st.get("iter_count", 0)))
        status = st.get("return_status", "unknown")
        w = np.asarray(res["x"]).ravel()
        success = status == "Solve_Succeeded"
        if status == "Solved_To_Acceptable_Level":
            # IPOPT's "acceptable" admits constraint violations up to 1e-2: a plan only if it is feasible
            success = self.constraint_violation(w, params, approach_from, clearance) <= ACCEPTABLE_VIOLATION
        return NlpSolution(w, np.asarray(res["lam_x"]).ravel(), np.asarray(res["lam_g"]).ravel(), params,
                           float(w[0]), success, status, int(st.get("iter_count", -1)),
                           float(st.get("t_wall_total", float("nan"))), clearance)

    def objective(self, w: np.ndarray, params: np.ndarray) -> float:
        """The NLP's objective at w: t_f (s) plus its regularisers and the approach's align cost."""
        return float(self._f_fun(w, params))

    def constraint_violation(self, w: np.ndarray, params: np.ndarray, approach_from: int | None = None,
                             clearance: bool = True) -> float:
        gval = np.asarray(self._g_fun(w, params)).ravel()
        lbg = self.approach_bounds(approach_from, clearance)
        return float(max(np.max(lbg - gval, initial=0.0), np.max(gval - self.ubg, initial=0.0)))
