"""Software vehicle: the 6-DOF rigid body of the paper's eq. (1) with rotors, drag, wind and contact.

World frame ENU (z up, gravity along -z), body frame FLU (thrust along +z); quaternions
``q_world_body`` scalar-first (w, x, y, z). Everything here is pure: frozen parameter dataclasses
in, new states out, no clocks, sockets or printing.

What it models beyond eq. (1):

* four rotors in an X, each with a throttle-to-thrust curve ``f = f_max (k u^2 + (1 - k) u)`` and a
  first-order lag (time constant ``time_constant_s``) from commanded to produced thrust; yaw torque
  from the rotors' drag moment ``yaw_moment_per_thrust_m * f``;
* linear drag in body axes against the air velocity ``v - wind``;
* wind: a steady vector plus gusts (a sum of sines with seeded frequencies and phases, so the same
  seed gives the same wind and the wind is a pure function of time);
* contact with a flat ground (z = ``ground_z_m``) and with the moving deck (a square plate whose
  pose follows the scenario's platform motion): on touchdown the vehicle is held on the surface
  (kinematically, with the surface's motion) until its thrust lifts it off, and a
  :class:`ContactEvent` reports the position error, relative velocity and attitude error.

The true vehicle (mass, inertia, thrust curve) is configured apart from the planner's nominal one:
:func:`vehicle_params_from_scenario` takes scale factors for exactly that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

# The rotor layout and allocation are the planner's: one definition for planner, vehicle and mixer.
from planner.flatness import ROTOR_SPIN as _ROTOR_SPIN, ROTOR_XY as _ROTOR_XY, allocation_matrix  # noqa: F401
from frames import euler_to_matrix, matrix_to_euler, quat_to_matrix, matrix_to_quat, rotation_angle_between
from planner.scenario import PLATFORM_DOFS

G_MPS2 = 9.81
E3 = np.array([0.0, 0.0, 1.0])
# A vehicle resting on the deck lifts off when its thrust accelerates it away faster than the deck
# does, the deck's acceleration taken over this window (s): the landing gear's compliance filters
# vibration above ~50 Hz. Per 2 ms step, the emulated drives' velocity dither (+-18 m/s^2 at the
# SYNC rate, a fraction of a millimetre) threw an unpowered vehicle off a heaving deck 80 times in 2 s.
LIFT_OFF_ACCEL_WINDOW_S = 0.02
# The plate is touched from above: feet at most this far below its plane (m; a step moves them a
# few millimetres). Deeper is under the plate: a vehicle climbing from the floor 2.2 m below a
# tilted deck, its projection on the plate within the plate, was put onto the deck.
DECK_CONTACT_DEPTH_M = 0.05


# ---------------------------------------------------------------- parameters

@dataclass(frozen=True)
class RotorParams:
    """One rotor of four (all alike). ``thrust_max_n`` at throttle 1."""

    thrust_max_n: float
    curve_quadratic: float = 0.7          # k in f/f_max = k u^2 + (1 - k) u, u the throttle 0..1
    time_constant_s: float = 0.03         # first-order lag of thrust behind the command
    yaw_moment_per_thrust_m: float = 0.016  # drag moment / thrust (N m per N)

    def thrust_of_throttle(self, u):
        u = np.clip(u, 0.0, 1.0)
        return self.thrust_max_n * (self.curve_quadratic * u * u + (1.0 - self.curve_quadratic) * u)

    def thrust_of_throttle_list(self, u) -> list[float]:
        """:meth:`thrust_of_throttle` of the four throttles in plain floats (the physics' rate; the
        same operations in the same order, so the same bits)."""
        fm, k = self.thrust_max_n, self.curve_quadratic
        out = []
        for x in u:
            x = min(max(float(x), 0.0), 1.0)
            out.append(fm * (k * x * x + (1.0 - k) * x))
        return out


@dataclass(frozen=True)
class VehicleParams:
    """The true vehicle the simulator flies (may differ from the planner's nominal one)."""

    mass_kg: float
    inertia_kgm2: tuple[float, float, float]   # diagonal, body axes FLU
    rotor: RotorParams
    arm_length_m: float = 0.17                # centre to rotor axis, X configuration
    drag_nspm: tuple[float, float, float] = (0.12, 0.12, 0.06)  # linear drag, body axes, N per m/s
    g_mps2: float = G_MPS2

    @property
    def thrust_max_n(self) -> float:
        return 4.0 * self.rotor.thrust_max_n

    def allocation(self) -> np.ndarray:
        """4x4 matrix M: (T, tau_x, tau_y, tau_z) = M @ f for the rotor thrusts f (N)."""
        return allocation_matrix(self.arm_length_m, self.rotor.yaw_moment_per_thrust_m)


def vehicle_params_from_scenario(vehicle, *, mass_scale: float = 1.0, inertia_scale: float = 1.0,
                                 thrust_scale: float = 1.0, **kw) -> VehicleParams:
    """True vehicle from a scenario's nominal ``[vehicle]`` (planner.scenario.Vehicle).

    ``mass_scale = 1.2`` makes the true vehicle 20 % heavier than the planner thinks;
    ``thrust_scale`` scales every rotor's maximum thrust. Other keyword arguments go to
    :class:`VehicleParams` (``arm_length_m``, ``drag_nspm``) or, prefixed ``rotor_``, to
    :class:`RotorParams`.
    """
    rotor_kw = {k[len("rotor_"):]: v for k, v in kw.items() if k.startswith("rotor_")}
    other = {k: v for k, v in kw.items() if not k.startswith("rotor_")}
    rotor = RotorParams(thrust_max_n=vehicle.thrust_max_n / 4.0 * thrust_scale, **rotor_kw)
    inertia = tuple(float(i) * inertia_scale for i in vehicle.inertia_kgm2)
    return VehicleParams(vehicle.mass_kg * mass_scale, inertia, rotor, **other)


@dataclass(frozen=True)
class Wind:
    """Steady wind plus gusts, world frame ENU (m/s). Pure function of time: see :meth:`velocity`."""

    steady_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_mps: float = 0.0          # standard deviation of each horizontal gust component
    gust_band_hz: tuple[float, float] = (0.1, 2.0)
    seed: int = 0
    n_terms: int = 6

    def _terms(self):
        rng = np.random.default_rng(self.seed)
        f = rng.uniform(*self.gust_band_hz, size=(3, self.n_terms))
        ph = rng.uniform(0.0, 2.0 * np.pi, size=(3, self.n_terms))
        # each sine has variance a^2/2; n of them sum to gust_mps^2 horizontally, a third of it vertically
        a = np.full((3, self.n_terms), self.gust_mps * math.sqrt(2.0 / self.n_terms))
        a[2] *= 1.0 / math.sqrt(3.0)
        return 2.0 * np.pi * f, ph, a

    def velocity(self, t_s: float) -> np.ndarray:
        w = np.asarray(self.steady_mps, dtype=float).copy()
        if self.gust_mps > 0.0:
            om, ph, a = _wind_cache(self)
            w += np.add.reduce(a * np.sin(om * t_s + ph), axis=1)   # np.sum's reduction, without its wrapping
        return w

    def velocity_list(self, t_s: float) -> list[float]:
        """:meth:`velocity` as three floats, in plain floats at the physics rate: each sine as numpy's
        (libm's), each component's terms summed first to last as np.add.reduce sums six (checked
        over random times: no difference), then added to the steady part."""
        steady = [float(x) for x in self.steady_mps]
        if not self.gust_mps > 0.0:
            return steady
        terms = _wind_terms_list(self)
        out = []
        for w0, row in zip(steady, terms):
            g = None
            for om, ph, a in row:
                v = a * math.sin(om * t_s + ph)
                g = v if g is None else g + v
            out.append(w0 + g)
        return out


_WIND_CACHE: dict = {}
_WIND_LISTS: dict = {}


def _wind_terms_list(wind: Wind):
    """Per component, its (omega, phase, amplitude) terms as floats (of :func:`_wind_cache`)."""
    key = (wind.gust_mps, wind.gust_band_hz, wind.seed, wind.n_terms)
    hit = _WIND_LISTS.get(key)
    if hit is None:
        om, ph, a = _wind_cache(wind)
        hit = _WIND_LISTS[key] = [list(zip(*rows)) for rows in zip(om.tolist(), ph.tolist(), a.tolist())]
    return hit


def _wind_cache(wind: Wind):
    key = (wind.gust_mps, wind.gust_band_hz, wind.seed, wind.n_terms)
    if key not in _WIND_CACHE:
        _WIND_CACHE[key] = wind._terms()
    return _WIND_CACHE[key]


# ---------------------------------------------------------------- state

@dataclass(frozen=True)
class Contact:
    """Where the vehicle rests while landed: on ``surface`` ("ground" or "deck"), at ``p_surface_m``
    in the surface's frame, with yaw ``yaw_rad`` about the surface normal."""

    surface: str
    p_surface_m: tuple[float, float, float]
    yaw_rad: float


@dataclass(frozen=True)
class VehicleState:
    """Full state of the software vehicle at ``t_s``."""

    t_s: float
    p_world_m: np.ndarray          # (3,)
    v_world_mps: np.ndarray        # (3,)
    q_world_body: np.ndarray       # (4,) w, x, y, z
    omega_body_radps: np.ndarray   # (3,) p, q, r in FLU
    rotor_thrust_n: np.ndarray     # (4,) produced thrust of each rotor
    contact: Contact | None = None

    @property
    def R_world_body(self) -> np.ndarray:
        return quat_to_matrix(self.q_world_body)

    @property
    def euler_rad(self) -> np.ndarray:
        return matrix_to_euler(self.R_world_body)

    @property
    def landed(self) -> bool:
        return self.contact is not None


def hover_state(params: VehicleParams, p_world_m, euler_rad=(0.0, 0.0, 0.0), t_s: float = 0.0,
                v_world_mps=(0.0, 0.0, 0.0)) -> VehicleState:
    """Airborne state with each rotor producing a quarter of the weight."""
    f = np.full(4, params.mass_kg * params.g_mps2 / 4.0)
    return VehicleState(float(t_s), np.array(p_world_m, float), np.array(v_world_mps, float),
                        matrix_to_quat(euler_to_matrix(euler_rad)), np.zeros(3), f)


def landed_state(params: VehicleParams, p_world_m, ground_z_m: float = 0.0, yaw_rad: float = 0.0,
                 t_s: float = 0.0, gear_height_m: float = 0.0) -> VehicleState:
    """At rest on the ground (on its gear, the origin ``gear_height_m`` above it), rotors stopped."""
    p = np.array([p_world_m[0], p_world_m[1], ground_z_m + gear_height_m], float)
    return VehicleState(float(t_s), p, np.zeros(3), matrix_to_quat(euler_to_matrix((0.0, 0.0, yaw_rad))),
                        np.zeros(3), np.zeros(4), Contact("ground", (float(p[0]), float(p[1]), float(gear_height_m)),
                                                          yaw_rad))


# ---------------------------------------------------------------- dynamics (eq. 1 plus rotors, drag)

def _quat_to_R(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


class _Model:
    """Arrays precomputed from VehicleParams, so the RK4 stages do no dataclass work."""

    def __init__(self, P: VehicleParams):
        self.m = P.mass_kg
        self.I = np.array(P.inertia_kgm2, float)
        self.M = P.allocation()
        self.Ml = self.M.tolist()
        self.D = np.array(P.drag_nspm, float)
        self.tau_m = P.rotor.time_constant_s
        self.g = P.g_mps2
        self.Dl = tuple(float(d) for d in P.drag_nspm)
        self.Il = tuple(float(i) for i in P.inertia_kgm2)


_MODEL_CACHE: dict = {}


def _model(P: VehicleParams) -> _Model:
    # by identity first: hashing the frozen dataclass at every step cost more than the lookup
    hit = _MODEL_CACHE.get(id(P))
    if hit is not None and hit[0] is P:
        return hit[1]
    m = _MODEL_CACHE.get(P)
    if m is None:
        m = _MODEL_CACHE[P] = _Model(P)
    _MODEL_CACHE[id(P)] = (P, m)
    return m


def derivative(x: np.ndarray, f_cmd_n: np.ndarray, wind_mps: np.ndarray, mdl: _Model) -> np.ndarray:
    """d/dt of the packed state x = (p 3, v 3, q 4, omega 3, rotor thrust 4) (17,).

    Written out in scalars: this runs four times per physics step, and numpy's per-call overhead
    on 3-vectors (np.cross above all) cost more than the arithmetic.
    """
    vx, vy, vz, qw, qx, qy, qz, p_, q_, r_ = x[3:13].tolist()
    f = x[13:17]
    u = mdl.M @ f                                   # T, tau_x, tau_y, tau_z
    T, tx, ty, tz = u.tolist()
    r00 = 1 - 2 * (qy * qy + qz * qz); r01 = 2 * (qx * qy - qw * qz); r02 = 2 * (qx * qz + qw * qy)
    r10 = 2 * (qx * qy + qw * qz); r11 = 1 - 2 * (qx * qx + qz * qz); r12 = 2 * (qy * qz - qw * qx)
    r20 = 2 * (qx * qz - qw * qy); r21 = 2 * (qy * qz + qw * qx); r22 = 1 - 2 * (qx * qx + qy * qy)
    wx, wy, wz = wind_mps.tolist() if isinstance(wind_mps, np.ndarray) else wind_mps
    ax_, ay_, az_ = vx - wx, vy - wy, vz - wz
    dx, dy, dz = mdl.Dl
    # body-frame drag -D R^T v_air, then back to world, plus thrust along body z
    bx = -dx * (r00 * ax_ + r10 * ay_ + r20 * az_)
    by = -dy * (r01 * ax_ + r11 * ay_ + r21 * az_)
    bz = -dz * (r02 * ax_ + r12 * ay_ + r22 * az_) + T
    m = mdl.m
    acc_x = (r00 * bx + r01 * by + r02 * bz) / m
    acc_y = (r10 * bx + r11 * by + r12 * bz) / m
    acc_z = (r20 * bx + r21 * by + r22 * bz) / m - mdl.g
    Ix, Iy, Iz = mdl.Il
    out = np.empty(17)
    out[0:3] = (vx, vy, vz)
    out[3:6] = (acc_x, acc_y, acc_z)
    out[6:10] = (0.5 * (-qx * p_ - qy * q_ - qz * r_), 0.5 * (qw * p_ + qy * r_ - qz * q_),
                 0.5 * (qw * q_ - qx * r_ + qz * p_), 0.5 * (qw * r_ + qx * q_ - qy * p_))
    # Euler's equations, I w' = tau - w x I w
    out[10:13] = ((tx - (q_ * Iz * r_ - r_ * Iy * q_)) / Ix,
                  (ty - (r_ * Ix * p_ - p_ * Iz * r_)) / Iy,
                  (tz - (p_ * Iy * q_ - q_ * Ix * p_)) / Iz)
    out[13:17] = (f_cmd_n - f) / mdl.tau_m
    return out


def _allocate(M, f) -> tuple[float, float, float, float]:
    """M @ f for the 4x4 allocation in plain floats, each row summed (0 + 2) + (1 + 3): the order
    numpy's matmul (its BLAS's two-lane kernel) sums a 4-vector in, so the physics' numbers are the
    bits they were with ``M @ f`` (checked over random f: no difference), and no longer depend on
    which BLAS kernel a host picks."""
    f0, f1, f2, f3 = f
    return tuple((r[0] * f0 + r[2] * f2) + (r[1] * f1 + r[3] * f3) for r in M)


def _derivative_list(x, f_cmd, wind, mdl: _Model) -> list[float]:
    """:func:`derivative` on plain floats: the same operations in the same order (so the same bits),
    without numpy's per-call cost on 17-vectors (this runs four times per physics step)."""
    vx, vy, vz, qw, qx, qy, qz, p_, q_, r_, f0, f1, f2, f3 = x[3:17]
    T, tx, ty, tz = _allocate(mdl.Ml, (f0, f1, f2, f3))
    r00 = 1 - 2 * (qy * qy + qz * qz); r01 = 2 * (qx * qy - qw * qz); r02 = 2 * (qx * qz + qw * qy)
    r10 = 2 * (qx * qy + qw * qz); r11 = 1 - 2 * (qx * qx + qz * qz); r12 = 2 * (qy * qz - qw * qx)
    r20 = 2 * (qx * qz - qw * qy); r21 = 2 * (qy * qz + qw * qx); r22 = 1 - 2 * (qx * qx + qy * qy)
    wx, wy, wz = wind
    ax_, ay_, az_ = vx - wx, vy - wy, vz - wz
    dx, dy, dz = mdl.Dl
    bx = -dx * (r00 * ax_ + r10 * ay_ + r20 * az_)
    by = -dy * (r01 * ax_ + r11 * ay_ + r21 * az_)
    bz = -dz * (r02 * ax_ + r12 * ay_ + r22 * az_) + T
    m = mdl.m
    Ix, Iy, Iz = mdl.Il
    tau = mdl.tau_m
    return [vx, vy, vz,
            (r00 * bx + r01 * by + r02 * bz) / m, (r10 * bx + r11 * by + r12 * bz) / m,
            (r20 * bx + r21 * by + r22 * bz) / m - mdl.g,
            0.5 * (-qx * p_ - qy * q_ - qz * r_), 0.5 * (qw * p_ + qy * r_ - qz * q_),
            0.5 * (qw * q_ - qx * r_ + qz * p_), 0.5 * (qw * r_ + qx * q_ - qy * p_),
            (tx - (q_ * Iz * r_ - r_ * Iy * q_)) / Ix, (ty - (r_ * Ix * p_ - p_ * Iz * r_)) / Iy,
            (tz - (p_ * Iy * q_ - q_ * Ix * p_)) / Iz,
            (f_cmd[0] - f0) / tau, (f_cmd[1] - f1) / tau, (f_cmd[2] - f2) / tau, (f_cmd[3] - f3) / tau]


def rk4_step_list(x, f_cmd, wind, mdl: _Model, dt_s: float) -> list[float]:
    """:func:`rk4_step` on plain floats (17 of them; the rotor command and wind as 4 and 3 floats):
    each stage and the sum in :func:`rk4_step`'s order, so the same bits."""
    h = 0.5 * dt_s
    k1 = _derivative_list(x, f_cmd, wind, mdl)
    k2 = _derivative_list([a + h * b for a, b in zip(x, k1)], f_cmd, wind, mdl)
    k3 = _derivative_list([a + h * b for a, b in zip(x, k2)], f_cmd, wind, mdl)
    k4 = _derivative_list([a + dt_s * b for a, b in zip(x, k3)], f_cmd, wind, mdl)
    c = dt_s / 6.0
    xn = [a + c * (((b1 + 2.0 * b2) + 2.0 * b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
    qw, qx, qy, qz = xn[6:10]
    n = math.sqrt(((qw * qw + qx * qx) + qy * qy) + qz * qz)   # np.linalg.norm's order (a dot, then sqrt)
    xn[6:10] = (qw / n, qx / n, qy / n, qz / n)
    return xn


def pack(s: VehicleState) -> np.ndarray:
    return np.concatenate([s.p_world_m, s.v_world_mps, s.q_world_body, s.omega_body_radps, s.rotor_thrust_n])


def rk4_step(x: np.ndarray, f_cmd_n: np.ndarray, wind_mps: np.ndarray, mdl: _Model, dt_s: float) -> np.ndarray:
    """One classical Runge-Kutta step with the rotor command and wind held over the step."""
    k1 = derivative(x, f_cmd_n, wind_mps, mdl)
    k2 = derivative(x + 0.5 * dt_s * k1, f_cmd_n, wind_mps, mdl)
    k3 = derivative(x + 0.5 * dt_s * k2, f_cmd_n, wind_mps, mdl)
    k4 = derivative(x + dt_s * k3, f_cmd_n, wind_mps, mdl)
    xn = x + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    xn[6:10] /= np.linalg.norm(xn[6:10])
    return xn


# ---------------------------------------------------------------- contact

@dataclass(frozen=True)
class Surfaces:
    """What the vehicle can touch: a ground plane and, optionally, the moving deck.

    ``deck_motion`` is a planner.scenario.PlatformMotion (the deck centre follows it, in the
    scenario's clock: t = vehicle t_s - ``deck_t0_s``); the deck is a square plate of half side
    ``deck_half_size_m`` in its own x/y. ``gear_height_m`` is the distance from the centre of mass
    to the feet along body z: 0 matches the planner, whose terminal condition puts the vehicle's
    position on the deck point.

    ``deck_provider`` instead of ``deck_motion``: a callable ``t_s -> DeckPose | None`` (vehicle
    clock) giving the deck's pose live, e.g. from the emulated rig in the dry-run world
    (sim/world.py); ``deck_top_m`` bounds the highest z the plate can reach (None: the provider is
    asked at every step).
    """

    ground_z_m: float | None = 0.0
    deck_motion: object | None = None
    deck_t0_s: float = 0.0
    deck_half_size_m: float = 0.4
    gear_height_m: float = 0.0
    deck_provider: object | None = None
    deck_top_m: float | None = None

    @property
    def has_deck(self) -> bool:
        return self.deck_motion is not None or self.deck_provider is not None


@dataclass(frozen=True)
class DeckPose:
    p_world_m: np.ndarray
    v_world_mps: np.ndarray
    R_world_deck: np.ndarray
    omega_world_radps: np.ndarray


def deck_pose(surfaces: Surfaces, t_s: float) -> DeckPose | None:
    if surfaces.deck_provider is not None:
        return surfaces.deck_provider(t_s)
    if surfaces.deck_motion is None:
        return None
    from planner.platform import platform_state  # the deck's motion is the planner's model of it
    st = platform_state(surfaces.deck_motion, t_s - surfaces.deck_t0_s)
    R = euler_to_matrix(st.euler_rad)
    return DeckPose(st.position_m, st.velocity_mps, R, R @ st.body_rate_radps)


def _ground_pose(z: float) -> DeckPose:
    return DeckPose(np.array([0.0, 0.0, z]), np.zeros(3), np.eye(3), np.zeros(3))


@dataclass(frozen=True)
class ContactEvent:
    """What touchdown looked like, against the surface touched (world frame)."""

    t_s: float
    surface: str
    position_error_m: np.ndarray       # vehicle position - deck centre (world)
    position_error_plane_m: float      # the same, in the deck plane (norm)
    relative_velocity_mps: np.ndarray  # vehicle velocity - velocity of the deck point touched
    relative_normal_speed_mps: float   # along the deck normal (negative: approaching)
    attitude_error_rad: float          # angle of R_deck^T R_vehicle (full attitude, yaw included)
    tilt_error_rad: float              # angle between body z and the deck normal


def _inside(pose: DeckPose, p, half: float) -> bool:
    r = pose.R_world_deck.T @ (p - pose.p_world_m)
    return abs(r[0]) <= half and abs(r[1]) <= half


def _event(t_s, name, pose: DeckPose, p, v, R) -> ContactEvent:
    r = p - pose.p_world_m
    n = pose.R_world_deck[:, 2]
    v_point = pose.v_world_mps + np.cross(pose.omega_world_radps, r)
    v_rel = v - v_point
    r_plane = r - (r @ n) * n
    tilt = math.acos(float(np.clip(R[:, 2] @ n, -1.0, 1.0)))
    return ContactEvent(float(t_s), name, r, float(np.linalg.norm(r_plane)), v_rel, float(v_rel @ n),
                        rotation_angle_between(pose.R_world_deck, R), tilt)


# ---------------------------------------------------------------- one step

@dataclass(frozen=True)
class StepResult:
    state: VehicleState
    event: ContactEvent | None = None   # set on the step where touchdown happened
    lifted_off: bool = False


def _surface_pose(surfaces: Surfaces, name: str, t_s: float) -> DeckPose:
    return deck_pose(surfaces, t_s) if name == "deck" else _ground_pose(surfaces.ground_z_m)


def step(state: VehicleState, throttle: np.ndarray, params: VehicleParams, dt_s: float,
         wind: Wind = Wind(), surfaces: Surfaces = Surfaces()) -> StepResult:
    """Advance the vehicle by ``dt_s`` with the rotor throttles (4,) in 0..1 held over the step."""
    mdl = _model(params)
    t1 = state.t_s + dt_s
    if state.contact is not None:
        f_cmd = params.rotor.thrust_of_throttle(np.asarray(throttle, float))
        return _step_landed(state, f_cmd, params, mdl, dt_s, wind.velocity(state.t_s + 0.5 * dt_s), surfaces)

    # airborne (every physics step of a flight): in plain floats, the same numbers as in arrays
    f_cmd = params.rotor.thrust_of_throttle_list(throttle.tolist() if isinstance(throttle, np.ndarray) else throttle)
    x = rk4_step_list(state.p_world_m.tolist() + state.v_world_mps.tolist() + state.q_world_body.tolist()
                      + state.omega_body_radps.tolist() + state.rotor_thrust_n.tolist(),
                      f_cmd, wind.velocity_list(state.t_s + 0.5 * dt_s), mdl, dt_s)
    new = VehicleState(t1, np.array(x[0:3]), np.array(x[3:6]), np.array(x[6:10]), np.array(x[10:13]),
                       np.array(x[13:17]), None)
    ev = _touchdown(new, params, surfaces)
    if ev is None:
        return StepResult(new)
    pose = _surface_pose(surfaces, ev.surface, t1)
    return StepResult(_attach(new, pose, ev.surface, surfaces), ev)


def _unpack(x, t_s, contact):
    return VehicleState(t_s, x[0:3].copy(), x[3:6].copy(), x[6:10].copy(), x[10:13].copy(), x[13:17].copy(), contact)


_REACH_CACHE: dict = {}


def deck_top_bound_m(surfaces: Surfaces) -> float:
    """Highest z any point of the deck plate can reach (offset + heave amplitudes + tilt)."""
    if surfaces.deck_motion is None:
        return math.inf if surfaces.deck_top_m is None else surfaces.deck_top_m
    key = id(surfaces.deck_motion), surfaces.deck_half_size_m
    hit = _REACH_CACHE.get(key)
    if hit is not None and hit[0] is surfaces.deck_motion:
        return hit[1]
    mo = surfaces.deck_motion
    z = mo.position_m[2] + sum(abs(t.amplitude) for t in mo.heave)
    tilt = sum(abs(mo.euler_rad[i]) + sum(abs(t.amplitude) for t in mo.terms(d)) for i, d in ((0, "roll"), (1, "pitch")))
    z += surfaces.deck_half_size_m * math.sqrt(2.0) * math.sin(min(tilt, math.pi / 2))
    _REACH_CACHE[key] = (mo, z)
    return z


# A vehicle whose feet are this far above the deck's plane (by a quick estimate of the plane) is not
# touching it, and the exact pose is not computed (m; the estimate is good to ~1e-15 m).
DECK_CLEAR_MARGIN_M = 1e-3
_PLANE_CACHE: dict = {}


def _deck_plane_terms(motion):
    """The motion's offsets and sine terms per DOF as floats, cached per motion object."""
    hit = _PLANE_CACHE.get(id(motion))
    if hit is not None and hit[0] is motion:
        return hit[1]
    from planner.platform import motion_offsets, motion_terms
    terms = motion_terms(motion)
    out = [(float(off), [(float(a), float(w), float(ph)) for a, w, ph in terms[d]])
           for off, d in zip(motion_offsets(motion), PLATFORM_DOFS)]
    _PLANE_CACHE[id(motion)] = (motion, out)
    return out


def _above_deck_plane(surfaces: Surfaces, t_s: float, feet) -> bool:
    """True when ``feet`` (x, y, z floats) are surely above the plane of the deck (its motion, no
    provider) at ``t_s``: more than DECK_CLEAR_MARGIN_M along its normal. Deck contact needs the feet
    at or below the plane, so then there is none, and the exact pose (planner.platform, ~75 us a
    step: the costly part of the step near the deck) is skipped; its answer is not changed."""
    dof = [off + sum(a * math.sin(w * (t_s - surfaces.deck_t0_s) + ph) for a, w, ph in terms)
           for off, terms in _deck_plane_terms(surfaces.deck_motion)]
    x, y, z, roll, pitch, yaw = dof
    sr, cr, sp, cp, sy, cy = math.sin(roll), math.cos(roll), math.sin(pitch), math.cos(pitch), math.sin(yaw), math.cos(yaw)
    n = (cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr)      # R(roll, pitch, yaw) e3, Z-Y-X
    return (feet[0] - x) * n[0] + (feet[1] - y) * n[1] + (feet[2] - z) * n[2] > DECK_CLEAR_MARGIN_M


def surely_clear(surfaces: Surfaces, t_s: float, p_world_m: list[float]) -> bool:
    """True when a vehicle at ``p_world_m`` (floats; feet at the centre of mass, gear height 0) at
    ``t_s`` touches nothing: what :func:`_touchdown` finds before it needs the attitude."""
    near_deck = surfaces.has_deck and p_world_m[2] <= deck_top_bound_m(surfaces) + 1e-6
    above_ground = surfaces.ground_z_m is None or p_world_m[2] > surfaces.ground_z_m
    if not near_deck:
        return above_ground
    return surfaces.deck_provider is None and above_ground and _above_deck_plane(surfaces, t_s, p_world_m)


def airborne_steps(state: VehicleState, params: VehicleParams, dt_s: float, n: int, wind: Wind, surfaces: Surfaces):
    """Up to ``n`` airborne :func:`step` s of ``dt_s``, the packed state kept in plain floats between them
    (the same numbers as n calls of :func:`step`), for a caller that sets the throttles per step:
    a generator that yields the body rates (3 floats) before each step and is sent the four throttles;
    it returns (StopIteration.value) the StepResult of the last step made (the touchdown's, when one
    touched down). Needs ``state`` airborne and ``surfaces.gear_height_m`` 0 (:func:`step` otherwise)."""
    mdl = _model(params)
    x = (state.p_world_m.tolist() + state.v_world_mps.tolist() + state.q_world_body.tolist()
         + state.omega_body_radps.tolist() + state.rotor_thrust_n.tolist())
    t = state.t_s
    for _ in range(n):
        throttle = yield x[10:13]
        f_cmd = params.rotor.thrust_of_throttle_list(throttle)
        x = rk4_step_list(x, f_cmd, wind.velocity_list(t + 0.5 * dt_s), mdl, dt_s)
        t = t + dt_s
        if not surely_clear(surfaces, t, x[0:3]):
            new = VehicleState(t, np.array(x[0:3]), np.array(x[3:6]), np.array(x[6:10]), np.array(x[10:13]),
                               np.array(x[13:17]), None)
            ev = _touchdown(new, params, surfaces)
            if ev is not None:
                return StepResult(_attach(new, _surface_pose(surfaces, ev.surface, t), ev.surface, surfaces), ev)
    return StepResult(VehicleState(t, np.array(x[0:3]), np.array(x[3:6]), np.array(x[6:10]), np.array(x[10:13]),
                                   np.array(x[13:17]), None))


def _touchdown(s: VehicleState, params: VehicleParams, surfaces: Surfaces) -> ContactEvent | None:
    if surfaces.gear_height_m == 0.0:
        # the feet are the centre of mass (p - 0 * R e3 is p to the bit): the attitude only if it touches
        feet, R = s.p_world_m, None
    else:
        R = quat_to_matrix(s.q_world_body)
        feet = s.p_world_m - surfaces.gear_height_m * R[:, 2]
    near_deck = surfaces.has_deck and feet[2] <= deck_top_bound_m(surfaces) + 1e-6
    if not near_deck and (surfaces.ground_z_m is None or feet[2] > surfaces.ground_z_m):
        return None   # far above everything: skip the deck's pose (the costly part)
    if near_deck and surfaces.deck_provider is None and (surfaces.ground_z_m is None or feet[2] > surfaces.ground_z_m) \
            and _above_deck_plane(surfaces, s.t_s, feet.tolist()):
        return None   # above the deck's plane and the ground: no contact (the exact pose would say so too)
    if R is None:
        R = quat_to_matrix(s.q_world_body)
    pose = deck_pose(surfaces, s.t_s) if near_deck else None
    on_deck_footprint = pose is not None and _inside(pose, s.p_world_m, surfaces.deck_half_size_m)
    if on_deck_footprint:
        n = pose.R_world_deck[:, 2]
        if -DECK_CONTACT_DEPTH_M <= (feet - pose.p_world_m) @ n <= 0.0:
            return _event(s.t_s, "deck", pose, s.p_world_m, s.v_world_mps, R)
        return None
    if surfaces.ground_z_m is not None and feet[2] <= surfaces.ground_z_m:
        return _event(s.t_s, "ground", _ground_pose(surfaces.ground_z_m), s.p_world_m, s.v_world_mps, R)
    return None


def _attach(s: VehicleState, pose: DeckPose, name: str, surfaces: Surfaces) -> VehicleState:
    """Put the vehicle at rest on the surface, keeping its place and yaw relative to it."""
    R_rel = pose.R_world_deck.T @ quat_to_matrix(s.q_world_body)
    yaw = math.atan2(R_rel[1, 0], R_rel[0, 0])
    r = pose.R_world_deck.T @ (s.p_world_m - pose.p_world_m)
    c = Contact(name, (float(r[0]), float(r[1]), float(surfaces.gear_height_m)), yaw)
    return _held(s.t_s, s.rotor_thrust_n, c, pose)


def _held(t_s, rotor_thrust_n, c: Contact, pose: DeckPose) -> VehicleState:
    r = np.array(c.p_surface_m)
    R = pose.R_world_deck @ euler_to_matrix((0.0, 0.0, c.yaw_rad))
    p = pose.p_world_m + pose.R_world_deck @ r
    v = pose.v_world_mps + np.cross(pose.omega_world_radps, p - pose.p_world_m)
    omega_body = R.T @ pose.omega_world_radps
    return VehicleState(t_s, p, v, matrix_to_quat(R), omega_body, np.asarray(rotor_thrust_n, float).copy(), c)


def _step_landed(state, f_cmd, params, mdl, dt_s, wind_mps, surfaces) -> StepResult:
    t1 = state.t_s + dt_s
    # rotor lag continues while resting (exact solution of the first-order lag over the step)
    a = math.exp(-dt_s / mdl.tau_m)
    f = f_cmd + (state.rotor_thrust_n - f_cmd) * a
    pose = _surface_pose(surfaces, state.contact.surface, t1)
    held = _held(t1, f, state.contact, pose)
    # lift off when thrust and drag would accelerate the vehicle away from the surface faster than
    # the surface itself accelerates along its normal (the deck's own acceleration, by difference)
    R = quat_to_matrix(held.q_world_body)
    u = mdl.M @ f
    acc = (R @ (np.array([0.0, 0.0, u[0]]) - mdl.D * (R.T @ (held.v_world_mps - wind_mps)))) / mdl.m
    acc[2] -= mdl.g
    # ... averaged over LIFT_OFF_ACCEL_WINDOW_S: the gear's compliance filters the deck's vibration
    w_s = max(dt_s, LIFT_OFF_ACCEL_WINDOW_S)
    earlier = _held(t1 - w_s, f, state.contact, _surface_pose(surfaces, state.contact.surface, t1 - w_s))
    a_surface = (held.v_world_mps - earlier.v_world_mps) / w_s
    n = pose.R_world_deck[:, 2]
    if (acc - a_surface) @ n > 0.0:
        return StepResult(replace(held, contact=None), lifted_off=True)
    return StepResult(held)
