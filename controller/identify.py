"""The vehicle's thrust mapping from a flight: the normalised thrust it was sent against the
specific force mocap saw (``land identify``).

Model: the collective thrust along the body's z axis is ``T(s) = T_max (k s^2 + (1 - k) s)`` for the
normalised thrust ``s`` sent ``delay_s`` earlier (controller.model.ThrustModel), less a linear drag
along body z, and ``T = m (a + g e_z) . b_z`` with ``a`` the vehicle's acceleration (mocap, world ENU)
and ``b_z`` its body z axis. Motion alone gives ``T / m``: one of the mass and the thrust scale must
be given (a scale weighs the vehicle; a thrust stand gives ``T_max``), and the fit returns the other,
the curvature ``k`` and the hover thrust. Pure: arrays in, a frozen dataclass out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G_MPS2 = 9.81
DELAYS_S = tuple(0.005 * i for i in range(21))   # the delays tried (0-100 ms)
SMOOTH_S = 0.08          # the acceleration's local-polynomial window
MIN_SAMPLES = 50
# the curvature k is fitted only from a flight whose normalised thrust spans this much (5th-95th
# percentile): over a hover and a gentle landing (0.30-0.38) it came out -0.10, noise not curve
MIN_SPAN_FOR_CURVE = 0.25


class IdentifyError(ValueError):
    """Data that cannot identify the mapping (one line: what is missing and what is needed)."""


@dataclass(frozen=True)
class ThrustFit:
    mass_kg: float
    thrust_max_n: float
    quadratic: float            # k of the curve (0: normalised thrust linear in thrust)
    hover_thrust_norm: float    # s at which T = m g
    delay_s: float              # sent -> thrust
    drag_z_nspm: float          # linear drag along body z (N per m/s)
    residual_rms_n: float
    samples: int
    thrust_range_norm: tuple[float, float]   # the span of s the fit saw (5th-95th percentile)
    quadratic_fitted: bool = False           # False: k was given, or the span too small (k = 0 then)


def smoothed_acceleration(t_s, p_m, window_s: float = SMOOTH_S):
    """Acceleration (n, 3) from positions by a local quadratic fit over ``window_s`` (uniform or not)."""
    t = np.asarray(t_s, float)
    p = np.asarray(p_m, float)
    a = np.full_like(p, np.nan)
    h = 0.5 * window_s
    lo = np.searchsorted(t, t - h)
    hi = np.searchsorted(t, t + h, side="right")
    for i in range(len(t)):
        j0, j1 = lo[i], hi[i]
        if j1 - j0 < 5:
            continue
        dt = t[j0:j1] - t[i]
        A = np.column_stack([np.ones_like(dt), dt, 0.5 * dt * dt])
        coef, *_ = np.linalg.lstsq(A, p[j0:j1], rcond=None)
        a[i] = coef[2]
    return a


def _body_z(q):
    """Body z axes (n, 3), world frame, of quaternions (n, 4) w first."""
    w, x, y, z = np.asarray(q, float).T
    return np.column_stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def identify_thrust(t_sp_s, thrust_norm, t_pose_s, p_world_m, q_world_body=None, *, mass_kg: float | None = None,
                    thrust_max_n: float | None = None, quadratic: float | None = None, g_mps2: float = G_MPS2,
                    delays_s=DELAYS_S) -> ThrustFit:
    """Fit the mapping on the airborne samples given (the caller leaves out the ground and the
    deck). Exactly one of ``mass_kg`` and ``thrust_max_n`` must be given; ``quadratic`` fixes k
    (default: fitted with the mass, 0 with ``thrust_max_n``). Without attitudes the thrust is taken
    along the specific force."""
    if (mass_kg is None) == (thrust_max_n is None):
        raise IdentifyError("give exactly one of the mass (kg) and the maximum thrust (N): motion alone "
                            "measures thrust per mass")
    t_sp = np.asarray(t_sp_s, float)
    s_sp = np.asarray(thrust_norm, float)
    t = np.asarray(t_pose_s, float)
    p = np.asarray(p_world_m, float)
    if len(t) < MIN_SAMPLES or len(t_sp) < MIN_SAMPLES:
        raise IdentifyError(f"{min(len(t), len(t_sp))} airborne samples: need at least {MIN_SAMPLES}")
    a = smoothed_acceleration(t, p)
    v = np.gradient(p, t, axis=0)
    f = a + np.array([0.0, 0.0, g_mps2])
    bz = _body_z(q_world_body) if q_world_body is not None else f / np.linalg.norm(f, axis=1, keepdims=True)
    fz = np.einsum("ij,ij->i", f, bz)           # specific force along body z (m/s^2)
    vz = np.einsum("ij,ij->i", v, bz)
    ok = np.isfinite(fz) & np.isfinite(vz) & (t > t_sp[0] + max(delays_s)) & (t < t_sp[-1])
    if np.count_nonzero(ok) < MIN_SAMPLES:
        raise IdentifyError(f"{np.count_nonzero(ok)} samples with an acceleration: need at least {MIN_SAMPLES}")
    span = np.percentile(np.interp(t[ok], t_sp, s_sp), [5, 95])
    fitted = bool(quadratic is None and mass_kg is not None and span[1] - span[0] >= MIN_SPAN_FOR_CURVE)
    if quadratic is None and not fitted:
        quadratic = 0.0
    best = None
    for d in delays_s:
        s = np.interp(t[ok] - d, t_sp, s_sp)
        fit = _fit(s, fz[ok], vz[ok], mass_kg, thrust_max_n, quadratic)
        if best is None or fit[-1] < best[0][-1]:
            best = (fit, d, s)
    (m, tmax, k, drag, rms), d, s = best
    if not (m > 0 and tmax > 0 and math.isfinite(k)):
        raise IdentifyError(f"the fit found mass {m:.3g} kg and maximum thrust {tmax:.3g} N: "
                            "the flight needs thrust that varies (a climb, a descent, a manoeuvre)")
    hover = _normalized(m * g_mps2 / tmax, k)
    lo, hi = (float(x) for x in np.percentile(s, [5, 95]))
    return ThrustFit(float(m), float(tmax), float(k), hover, float(d), float(drag), float(rms), int(len(s)), (lo, hi),
                     fitted)


def _fit(s, fz, vz, mass_kg, thrust_max_n, quadratic):
    """(mass, T_max, k, drag, rms N) by linear least squares: m fz = c1 s + c2 s^2 - drag vz."""
    if mass_kg is not None:
        y = mass_kg * fz
        if quadratic is None:
            A = np.column_stack([s, s * s, -vz])
            (c1, c2, drag), *_ = np.linalg.lstsq(A, y, rcond=None)
        else:
            A = np.column_stack([(1 - quadratic) * s + quadratic * s * s, -vz])
            (tm, drag), *_ = np.linalg.lstsq(A, y, rcond=None)
            c1, c2 = tm * (1 - quadratic), tm * quadratic
        tmax = c1 + c2
        k = c2 / tmax if tmax != 0 else math.nan
        r = A @ np.linalg.lstsq(A, y, rcond=None)[0] - y
        return float(mass_kg), float(tmax), float(k), float(drag), float(np.sqrt(np.mean(r * r)))
    k = 0.0 if quadratic is None else quadratic
    thrust = thrust_max_n * (k * s * s + (1 - k) * s)
    # thrust = m fz + drag vz: unknowns m and drag
    A = np.column_stack([fz, vz])
    (m, drag), *_ = np.linalg.lstsq(A, thrust, rcond=None)
    r = A @ np.array([m, drag]) - thrust
    return float(m), float(thrust_max_n), float(k), float(drag), float(np.sqrt(np.mean(r * r)))


def _normalized(rel: float, k: float) -> float:
    """The s in [0, 1] with k s^2 + (1 - k) s = rel (nan if none: the vehicle cannot hover)."""
    if abs(k) < 1e-9:
        return float(rel) if 0.0 <= rel <= 1.0 else math.nan
    roots = [r.real for r in np.roots([k, 1.0 - k, -rel]) if abs(r.imag) < 1e-12 and -1e-12 <= r.real <= 1.0 + 1e-12]
    return float(min(roots)) if roots else math.nan
