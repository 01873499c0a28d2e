"""Platform-motion estimator: deck poses in, the planner's sine model and predictions out (pure).

Per DOF (surge, sway, heave, roll, pitch, yaw) the deck is modelled as an offset plus sine terms
``A sin(omega t + phase)``, as ``planner.scenario.PlatformMotion`` has it. Frequencies are not
known in advance. For each DOF, starting from the offset alone:

1. the least-squares periodogram of the residual on a grid from half a period per window up to
   ``max_frequency_hz`` gives the strongest frequency (a coarse pass, on thinned samples for long
   windows, then the fine grid around its peak);
2. nonlinear least squares (scipy, analytic Jacobian) refines offset, all amplitudes, phases and
   frequencies of the DOF together;
3. the term is kept if the drop in the residual is significant: an F test (3 new parameters) at
   ``false_alarm_probability`` divided by the number of independent frequencies searched
   (Bonferroni), so noise alone adds a term with about that probability.

An estimate is only returned when the window spans ``min_periods`` (2) periods of every fitted
term; before that the answer is :class:`NotEnoughData` with the reason. Uncertainty is the
parameter covariance of the fit (sigma^2 (J^T J)^-1) propagated to each prediction (delta
method): it grows with the horizon through the frequency uncertainty. It is the uncertainty of
the *model*, not of one measurement.

Times are seconds on any one clock (e.g. host monotonic from :meth:`gcs.mocap.MocapClient.history`);
the returned motion's t is measured from :attr:`MotionEstimate.t0_s`, the last sample's time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares
from scipy.special import fdtri   # the F distribution's quantile, without scipy.stats's import (0.7 s)

from planner.platform import platform_state, platform_state_generic
from planner.scenario import PLATFORM_DOFS, PlatformMotion, SineTerm

_ANGLE_DOFS = ("roll", "pitch", "yaw")


@dataclass(frozen=True)
class EstimatorConfig:
    """min_periods: periods of the slowest fitted term the window must span before an answer.
    max_frequency_hz: highest frequency searched (deck drives are slow; mocap noise is white).
    oversample: frequency grid spacing is 1 / (oversample * window). false_alarm_probability:
    per DOF and added term, the chance that noise alone adds a term. outlier_sigmas: samples
    whose residual exceeds this many robust (MAD) sigmas are left out and the DOF refitted
    (Gaussian noise gets past 6 sigma once in 5e8 samples; a marker swap does not).
    """

    min_periods: float = 2.0
    min_samples: int = 50
    max_terms_per_dof: int = 3
    max_frequency_hz: float = 5.0
    oversample: int = 10
    false_alarm_probability: float = 1e-3
    outlier_sigmas: float = 6.0
    # Terms smaller than these are left out of the returned motion and of the periods rule: a
    # gimbal's Z-Y-X yaw has a small term at the difference of the roll and pitch frequencies, slow
    # enough to hold the answer back for many seconds, and it matters nothing for a landing.
    negligible_position_m: float = 0.0
    negligible_angle_rad: float = 0.0

    def __post_init__(self):
        if not (self.min_periods > 0 and self.min_samples >= 10 and self.max_terms_per_dof >= 0
                and self.max_frequency_hz > 0 and self.oversample >= 1 and 0 < self.false_alarm_probability < 1
                and self.outlier_sigmas > 2):
            raise ValueError(f"{self}: expected min_periods > 0, min_samples >= 10, max_terms_per_dof >= 0, "
                             "max_frequency_hz > 0, oversample >= 1, 0 < false_alarm_probability < 1, "
                             "outlier_sigmas > 2")


@dataclass(frozen=True)
class DofFit:
    """The fit of one DOF. ``theta`` = (offset, then per term: sin and cos coefficients, omega)
    with time measured from ``t_ref_s`` (the window's middle, for conditioning); ``cov`` its covariance."""

    dof: str
    offset: float
    terms: tuple[SineTerm, ...]   # phases relative to MotionEstimate.t0_s
    residual_rms: float
    t_ref_s: float
    theta: np.ndarray = field(compare=False, repr=False)
    cov: np.ndarray = field(compare=False, repr=False)
    n_outliers: int = 0          # samples left out of the final fit (beyond outlier_sigmas)


@dataclass(frozen=True)
class MotionEstimate:
    """The estimated deck motion; ``motion`` has t in seconds since ``t0_s`` (the last sample)."""

    motion: PlatformMotion
    t0_s: float
    window_s: float
    n_samples: int
    fits: tuple[DofFit, ...]

    def motion_from(self, t_origin_s: float) -> PlatformMotion:
        """The same motion with t measured from t_origin_s (e.g. when the plan starts)."""
        return self.motion.shifted(t_origin_s - self.t0_s)

    def fit(self, dof: str) -> DofFit:
        return self.fits[PLATFORM_DOFS.index(dof)]


@dataclass(frozen=True)
class NotEnoughData:
    """No estimate yet, and why; ``needed_s`` is the window that would do, if known."""

    reason: str
    window_s: float
    needed_s: float | None = None


@dataclass(frozen=True)
class DeckPrediction:
    """Predicted deck state at t_s (arrays (3,) for one time, (m, 3) for m times), world ENU,
    Euler Z-Y-X, with one-sigma uncertainties of the model. sigma_body_rate ignores the
    (small) attitude uncertainty in the Euler-rate map."""

    t_s: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    euler_rad: np.ndarray
    euler_rate_radps: np.ndarray
    body_rate_radps: np.ndarray
    sigma_position_m: np.ndarray
    sigma_velocity_mps: np.ndarray
    sigma_euler_rad: np.ndarray
    sigma_euler_rate_radps: np.ndarray
    sigma_body_rate_radps: np.ndarray


# ---------------------------------------------------------------- the model of one DOF

def _model(theta: np.ndarray, tau: np.ndarray) -> np.ndarray:
    y = np.full_like(tau, theta[0])
    for k in range(1, len(theta), 3):
        s, c, w = theta[k:k + 3]
        y += s * np.sin(w * tau) + c * np.cos(w * tau)
    return y


def _jacobian(theta: np.ndarray, tau: np.ndarray) -> np.ndarray:
    J = np.empty((len(tau), len(theta)))
    J[:, 0] = 1.0
    for k in range(1, len(theta), 3):
        s, c, w = theta[k:k + 3]
        sn, cs = np.sin(w * tau), np.cos(w * tau)
        J[:, k], J[:, k + 1], J[:, k + 2] = sn, cs, tau * (s * cs - c * sn)
    return J


def _rate_jacobian(theta: np.ndarray, tau: np.ndarray):
    """d/dt of the model and its gradient with respect to theta."""
    d = np.zeros_like(tau)
    G = np.zeros((len(tau), len(theta)))
    for k in range(1, len(theta), 3):
        s, c, w = theta[k:k + 3]
        sn, cs = np.sin(w * tau), np.cos(w * tau)
        d += w * (s * cs - c * sn)
        G[:, k], G[:, k + 1] = w * cs, -w * sn
        G[:, k + 2] = (s * cs - c * sn) - w * tau * (s * sn + c * cs)
    return d, G


def _periodogram_peak(tau: np.ndarray, r: np.ndarray, omegas: np.ndarray) -> tuple[float, float, float]:
    """Grid frequency whose sine/cosine pair explains most of r, with their coefficients."""
    best = (-1.0, 0.0, 0.0, 0.0)
    for chunk in np.array_split(omegas, max(1, len(omegas) * len(tau) // 2_000_000 + 1)):
        arg = np.outer(tau, chunk)
        S, C = np.sin(arg), np.cos(arg)
        ss, cc, sc = (S * S).sum(0), (C * C).sum(0), (S * C).sum(0)
        rs, rc = r @ S, r @ C
        det = ss * cc - sc * sc
        det = np.where(det > 1e-12 * (ss * cc), det, np.inf)
        a = (rs * cc - rc * sc) / det   # 2x2 normal equations per frequency
        b = (rc * ss - rs * sc) / det
        power = a * rs + b * rc          # RSS reduction
        i = int(np.argmax(power))
        if power[i] > best[0]:
            best = (float(power[i]), float(chunk[i]), float(a[i]), float(b[i]))
    return best[1], best[2], best[3]


def _refine(theta0: np.ndarray, tau: np.ndarray, y: np.ndarray):
    res = least_squares(lambda th: _model(th, tau) - y, theta0, jac=lambda th: _jacobian(th, tau), method="lm",
                        x_scale="jac", max_nfev=200 * len(theta0))
    return res.x, float(np.sum(res.fun ** 2))


def _strongest_frequency(tau: np.ndarray, r: np.ndarray, omegas: np.ndarray, stride: int, fine: int):
    """Coarse grid (every ``fine``-th frequency) on every ``stride``-th sample, then the full
    grid around the coarse peak on all samples: the same peak for a fraction of the work."""
    w_c, _, _ = _periodogram_peak(tau[::stride], r[::stride], omegas[::fine])
    dw = omegas[1] - omegas[0] if len(omegas) > 1 else 0.0
    local = omegas[np.abs(omegas - w_c) <= fine * dw]
    return _periodogram_peak(tau, r, local if len(local) else omegas)


def _fit_dof(tau: np.ndarray, y: np.ndarray, omegas: np.ndarray, n_independent: float, cfg: EstimatorConfig,
             stride: int = 1):
    """(theta, cov, residual rms, outliers): fit, then once more without the samples beyond
    cfg.outlier_sigmas robust sigmas (MAD) of the first fit's residual (mocap glitches: a swapped marker)."""
    theta, cov, rms = _select_and_fit(tau, y, omegas, n_independent, cfg, stride)
    r = y - _model(theta, tau)
    sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    bad = np.abs(r) > cfg.outlier_sigmas * sigma
    n_bad = int(np.sum(bad))
    if 0 < n_bad <= 0.2 * len(y):
        keep = ~bad
        stride = max(1, min(stride, int(np.sum(keep)) // 1000))
        theta, cov, rms = _select_and_fit(tau[keep], y[keep], omegas, n_independent, cfg, stride)
    return theta, cov, rms, n_bad if n_bad <= 0.2 * len(y) else 0


def _select_and_fit(tau: np.ndarray, y: np.ndarray, omegas: np.ndarray, n_independent: float, cfg: EstimatorConfig,
                    stride: int = 1):
    n = len(y)
    theta = np.array([float(np.mean(y))])
    rss = float(np.sum((y - theta[0]) ** 2))
    for _ in range(cfg.max_terms_per_dof):
        r = y - _model(theta, tau)
        w0, a0, b0 = _strongest_frequency(tau, r, omegas, stride, fine=max(1, cfg.oversample // 3))
        cand, rss_new = _refine(np.concatenate([theta, [a0, b0, w0]]), tau, y)
        if not _resolvable(cand, tau, y):
            break
        p = len(cand)
        if n - p <= 0 or rss_new <= 0.0:
            break
        F = ((rss - rss_new) / 3.0) / (rss_new / (n - p))
        if F <= fdtri(3, n - p, 1.0 - cfg.false_alarm_probability / max(n_independent, 1.0)):
            break
        theta, rss = cand, rss_new
    p = len(theta)
    sigma2 = rss / max(n - p, 1)
    J = _jacobian(theta, tau)
    cov = sigma2 * np.linalg.pinv(J.T @ J)
    return theta, cov, math.sqrt(rss / n)


def _resolvable(theta: np.ndarray, tau: np.ndarray, y: np.ndarray) -> bool:
    """A fit the window can tell apart: terms at least one Rayleigh resolution (2 pi / window)
    apart in frequency, and none larger than twice the data's range. Two unresolved terms fit
    timing jitter with huge amplitudes that cancel inside the window and not outside it
    (seen: two 4.9 rad roll terms 0.004 rad/s apart on a 9 s window of a 0.17 rad roll)."""
    w = np.abs(theta[3::3])
    amp = np.hypot(theta[1::3], theta[2::3])
    span = float(tau[-1] - tau[0]) if len(tau) > 1 else 0.0
    if span <= 0.0:
        return False
    if len(w) > 1 and np.min(np.diff(np.sort(w))) < 2.0 * math.pi / span:
        return False
    return bool(np.all(amp <= 2.0 * (float(np.max(y) - np.min(y)) + 1e-9)))


def _terms(theta: np.ndarray, t_ref: float, t0: float) -> tuple[SineTerm, ...]:
    out = []
    for k in range(1, len(theta), 3):
        s, c, w = theta[k:k + 3]
        if w < 0:  # sin(-w t) terms: same curve with a positive rate
            s, w = -s, -w
        phase = math.atan2(c, s) + w * (t0 - t_ref)
        out.append(SineTerm(float(math.hypot(s, c)), float(w), float(math.remainder(phase, 2 * math.pi))))
    return tuple(sorted(out, key=lambda term: -term.amplitude))


# ---------------------------------------------------------------- public API

def estimate_motion(t_s, p_world_m, euler_rad, config: EstimatorConfig = EstimatorConfig()) -> MotionEstimate | NotEnoughData:
    """Fit the deck motion to a window of poses: t_s (n,) s increasing, p_world_m (n, 3) m ENU,
    euler_rad (n, 3) roll/pitch/yaw Z-Y-X. Rows with a non-finite value (untracked) are dropped."""
    t = np.asarray(t_s, dtype=float).reshape(-1)
    P = np.asarray(p_world_m, dtype=float)
    E = np.asarray(euler_rad, dtype=float)
    if P.shape != (len(t), 3) or E.shape != (len(t), 3):
        raise ValueError(f"shapes t {t.shape}, p {P.shape}, euler {E.shape}: expected (n,), (n, 3), (n, 3)")
    keep = np.isfinite(t) & np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(E), axis=1)
    t, P, E = t[keep], P[keep], E[keep]
    if len(t) < config.min_samples:
        return NotEnoughData(f"{len(t)} tracked samples, need at least {config.min_samples}",
                             float(t[-1] - t[0]) if len(t) > 1 else 0.0)
    if np.any(np.diff(t) <= 0):
        raise ValueError("t_s: expected strictly increasing times")
    window = float(t[-1] - t[0])
    t_ref, t0 = 0.5 * (t[0] + t[-1]), float(t[-1])
    tau = t - t_ref
    E = E.copy()
    E[:, 2] = np.unwrap(E[:, 2])
    Y = np.hstack([P, E])
    dt = window / (len(t) - 1)
    w_hi = 2 * math.pi * min(config.max_frequency_hz, 0.5 / dt)  # below the Nyquist rate of the mean spacing
    w_lo = 2 * math.pi * 0.5 / window
    dw = 2 * math.pi / (config.oversample * window)
    omegas = np.arange(w_lo, w_hi + 0.5 * dw, dw)
    n_independent = (w_hi - w_lo) * window / (2 * math.pi)
    # the coarse search may thin long windows to ~1000 samples, keeping 4 samples per period of max_frequency_hz
    stride = max(1, min(len(t) // 1000, int(1.0 / (4.0 * config.max_frequency_hz * dt))))
    fits = []
    for i, dof in enumerate(PLATFORM_DOFS):
        theta, cov, rms, n_out = _fit_dof(tau, Y[:, i], omegas, n_independent, config, stride)
        fits.append(DofFit(dof, float(theta[0]), _terms(theta, t_ref, t0), rms, float(t_ref), theta, cov, n_out))
    if config.negligible_position_m > 0.0 or config.negligible_angle_rad > 0.0:
        def keep(dof, term):
            lim = config.negligible_angle_rad if dof in _ANGLE_DOFS else config.negligible_position_m
            return term.amplitude >= lim
        fits = [replace(f, terms=tuple(x for x in f.terms if keep(f.dof, x))) for f in fits]
    slowest = min(((term.omega_radps, f.dof) for f in fits for term in f.terms), default=None)
    if slowest is not None:
        needed = config.min_periods * 2 * math.pi / slowest[0]
        if window < needed:
            return NotEnoughData(f"the {slowest[1]} term at {slowest[0] / (2 * math.pi):.3f} Hz spans "
                                 f"{window * slowest[0] / (2 * math.pi):.2f} periods of the {window:.2f} s window, "
                                 f"need {config.min_periods:g}", window, needed)
    motion = PlatformMotion(position_m=tuple(f.offset for f in fits[:3]), euler_rad=tuple(f.offset for f in fits[3:]),
                            **{f.dof: f.terms for f in fits})
    return MotionEstimate(motion, t0, window, len(t), tuple(fits))


def predict(estimate: MotionEstimate, t_s) -> DeckPrediction:
    """Deck state and its one-sigma model uncertainty at t_s (same clock as the estimate's input)."""
    t = np.asarray(t_s, dtype=float)
    scalar = t.ndim == 0
    t = np.atleast_1d(t)
    m = estimate.motion
    offsets = [m.offset(d) for d in PLATFORM_DOFS]
    terms = {d: [(x.amplitude, x.omega_radps, x.phase_rad) for x in m.terms(d)] for d in PLATFORM_DOFS}
    pos, vel, _, eul, eul_rate, body = platform_state_generic(offsets, terms, t - estimate.t0_s, np)
    col = lambda v: np.stack([np.broadcast_to(np.asarray(x, dtype=float), t.shape) for x in v], axis=-1)  # noqa: E731
    sig_val, sig_rate = [], []
    for f in estimate.fits:
        tau = t - f.t_ref_s
        g = _jacobian(f.theta, tau)
        _, gd = _rate_jacobian(f.theta, tau)
        sig_val.append(np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", g, f.cov, g), 0.0)))
        sig_rate.append(np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", gd, f.cov, gd), 0.0)))
    sv, sr = np.stack(sig_val, axis=-1), np.stack(sig_rate, axis=-1)
    E = col(eul)
    sa, ca, sb, cb = np.sin(E[:, 0]), np.cos(E[:, 0]), np.sin(E[:, 1]), np.cos(E[:, 1])
    W2 = np.stack([np.stack([np.ones_like(sa), np.zeros_like(sa), sb * sb], -1),
                   np.stack([np.zeros_like(sa), ca * ca, (cb * sa) ** 2], -1),
                   np.stack([np.zeros_like(sa), sa * sa, (ca * cb) ** 2], -1)], axis=1)
    sig_body = np.sqrt(np.einsum("nij,nj->ni", W2, sr[:, 3:] ** 2))
    out = [t, col(pos), col(vel), E, col(eul_rate), col(body), sv[:, :3], sr[:, :3], sv[:, 3:], sr[:, 3:], sig_body]
    if scalar:
        out = [out[0][0]] + [a[0] for a in out[1:]]
    return DeckPrediction(*out)


def with_structure(motion: PlatformMotion, structure: tuple[int, ...]) -> PlatformMotion:
    """The same motion with exactly ``structure[i]`` terms for PLATFORM_DOFS[i], padded with
    zero-amplitude terms (omega 1 rad/s, phase 0: the same curve), so a planner compiled for that
    structure takes a new estimate without a rebuild. ValueError if a DOF has more terms."""
    if len(structure) != len(PLATFORM_DOFS) or any(int(k) < 0 for k in structure):
        raise ValueError(f"structure {structure}: expected {len(PLATFORM_DOFS)} counts >= 0 ({', '.join(PLATFORM_DOFS)})")
    kw = {}
    for dof, k in zip(PLATFORM_DOFS, structure):
        terms = motion.terms(dof)
        if len(terms) > k:
            raise ValueError(f"{dof} has {len(terms)} sine terms, the structure allows {k}")
        kw[dof] = tuple(terms) + (SineTerm(0.0, 1.0, 0.0),) * (int(k) - len(terms))
    return replace(motion, **kw)


def with_offsets_at(motion: PlatformMotion, t_s, p_world_m, euler_rad) -> PlatformMotion:
    """``motion`` with its constant offsets moved by the mean residual of the poses given (deck
    poses at ``t_s``, s on the motion's clock; p (n, 3) m world ENU, Z-Y-X Euler (n, 3) rad): the
    prediction made to agree with where the deck is now. Pure.

    A fit of a long window can predict a fast deck centimetres off over a whole landing, and the
    vehicle then meets it early and off its attitude. Only the offsets move: the residual of a few
    tenths of a second says nothing about amplitudes or phases."""
    t = np.asarray(t_s, float)
    if t.size == 0:
        return motion
    pred_p = np.array([platform_state(motion, float(x)).position_m for x in t])
    pred_e = np.array([platform_state(motion, float(x)).euler_rad for x in t])
    dp = (np.asarray(p_world_m, float) - pred_p).mean(axis=0)
    de = np.angle(np.exp(1j * (np.asarray(euler_rad, float) - pred_e))).mean(axis=0)   # wrapped to +-pi
    return replace(motion, position_m=tuple(float(x) for x in np.asarray(motion.position_m) + dp),
                   euler_rad=tuple(float(x) for x in np.asarray(motion.euler_rad) + de))
