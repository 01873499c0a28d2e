"""Streaming a profile to the rig: one target per drive and one SYNC per control period.

The loop takes a monotonic clock (ns) and a sleep function: it sleeps to ``spin_s`` (1 ms)
before each deadline, then spins on the clock, sends the period's targets and the SYNC, and
records when it did. It never touches the disk or the screen: it writes preallocated arrays and
a snapshot reference the live display reads.

When the loop finds itself more than a period late (the process stalled), the profile slips: it
goes on from the same sample one stall later, so the drives see neither a burst of SYNCs nor a
jump of the target; the slipped periods are counted, and every period's send time is recorded,
so the logs show when each pose was commanded. Then it catches up: the profile plays up to
``catch_up`` (20 %) faster, ramped in and out, until it is back on its schedule, so a deck whose
motion is predicted from mocap does not keep a phase step per stall (a slipped deck is predicted
off by the slip times its speed, bench/bench_catch_up.py).

Pipeline of cyclic synchronous position: the targets sent in period k take effect on SYNC k, the
drive interpolates towards them over the next period, and the position each drive reports on
SYNC k is therefore where it was told to be in period k - 1. :func:`tracking_errors` compares
with that one-period delay.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields

import numpy as np

from rig.drive import DriveError
from rig.kinematics import UnreachableError, counts_to_joints, forward_kinematics
from rig.limits import RigLimitError, check_profile
from rig.profile import Profile, level_tail
from rig.rig import Rig, RigError, RigSnapshot
import timebase


@dataclass(frozen=True)
class StreamResult:
    """Everything the loop recorded, one row per SYNC sent (s of them)."""

    t_sched_ns: np.ndarray          # (s,) deadline of the period each SYNC carried (monotonic ns)
    t_sent_ns: np.ndarray           # (s,) when that SYNC had been sent
    period_index: np.ndarray        # (s,) profile time it carried, in periods (fractional while catching up)
    commanded: np.ndarray           # (s, 3) poses (heave m, roll rad, pitch rad)
    commanded_counts: np.ndarray    # (s, 3)
    measured_counts: np.ndarray     # (s, 3) position reported on that SYNC (nan: none received)
    measured_t_ns: np.ndarray       # (s, 3) when that report arrived (monotonic ns)
    period_s: float
    completed: bool
    stop_reason: str | None
    slipped_periods: int = 0        # whole periods the profile was delayed by stalls of the loop
    lag_periods: float = 0.0        # how far behind its schedule it ended (0: caught up)
    catch_up: float = 0.0           # catching up it plays at most 1 + catch_up times as fast (0: only slips)
    leveled_s: float | None = None  # asked to level: the blend into the neutral pose took this long (s)


def save_result(path, result: StreamResult) -> None:
    """Write a StreamResult as an .npz file (arrays as they are, the rest as JSON): how the rig
    process hands its record to the flight without a pipe that could fill."""
    arrays = {f.name: getattr(result, f.name) for f in fields(result) if isinstance(getattr(result, f.name), np.ndarray)}
    rest = {f.name: getattr(result, f.name) for f in fields(result) if f.name not in arrays}
    with open(path, "wb") as fh:
        np.savez(fh, __rest__=np.array(json.dumps(rest)), **arrays)


def load_result(path) -> StreamResult:
    """The StreamResult :func:`save_result` wrote."""
    with np.load(path, allow_pickle=False) as z:
        rest = json.loads(str(z["__rest__"]))
        return StreamResult(**{k: z[k] for k in z.files if k != "__rest__"}, **rest)


def catch_up_rate(cfg, profile: Profile, wanted: float) -> float:
    """The largest of wanted, wanted/2, wanted/4 at which the profile played faster (speeds x (1 + r),
    accelerations x (1 + r)^2) stays inside the rig's limits; 0.0 if none (then it only slips)."""
    for r in (wanted, wanted / 2, wanted / 4):
        if r <= 0.0:
            break
        try:
            check_profile(cfg, profile.t_s / (1.0 + r), profile.poses)
        except RigLimitError:
            continue
        return float(r)
    return 0.0


def next_catch_up(rate: float, lag: float, rate_max: float, ramp: float) -> float:
    """The extra profile periods to play in the next period (pure): changed by at most ``ramp``
    per period, never more than ``rate_max``, and slow enough to ramp out as ``lag`` (periods
    behind) is used up: a ramp down from r in steps of ``ramp`` plays r (r + ramp) / (2 ramp)."""
    if lag <= 0.0 or rate_max <= 0.0:
        return 0.0
    brake = 0.5 * (math.sqrt(ramp * ramp + 8.0 * ramp * lag) - ramp)
    return max(0.0, min(rate_max, rate + ramp, brake, lag))


def loop_stats(t_ns: np.ndarray, period_s: float) -> dict:
    """Achieved rate and jitter of a loop from its event times (ns)."""
    t = np.asarray(t_ns, dtype=np.int64)
    if len(t) < 2:
        return {"periods": 0}
    d = np.diff(t) * 1e-9
    return {"periods": int(len(d)), "rate_hz": float(1.0 / np.mean(d)), "period_median_ms": float(np.median(d) * 1e3),
            "period_p99_ms": float(np.percentile(d, 99) * 1e3), "period_max_ms": float(np.max(d) * 1e3),
            "jitter_std_ms": float(np.std(d) * 1e3), "late_over_half_period": int(np.sum(d > 1.5 * period_s))}


def lateness_stats(t_sched_ns: np.ndarray, t_sent_ns: np.ndarray) -> dict:
    late = (np.asarray(t_sent_ns) - np.asarray(t_sched_ns)) * 1e-6
    if len(late) == 0:
        return {}
    return {"send_latency_median_ms": float(np.median(late)), "send_latency_p99_ms": float(np.percentile(late, 99)),
            "send_latency_max_ms": float(np.max(late))}


def _sleep_until(deadline_ns: int, clock_ns, sleep, spin_ns: int) -> int:
    if timebase.clock().lockstep:
        # a simulated clock wakes us on the instant, and stands still while we spin: never spin
        if sleep is timebase.sleep:
            timebase.sleep_until_ns(deadline_ns)
        else:
            left_ns = deadline_ns - clock_ns()
            if left_ns > 0:
                sleep(left_ns * 1e-9)
        return clock_ns()
    now = clock_ns()
    if deadline_ns - now > spin_ns:
        sleep((deadline_ns - now - spin_ns) * 1e-9)
    now = clock_ns()
    while now < deadline_ns:
        now = clock_ns()
    return now


def _to_counts(cfg, q: np.ndarray) -> np.ndarray:
    """Joint positions (n, 3) as each axis's drive counts (n, 3)."""
    return np.stack([ax.to_counts(q[:, i]) for i, ax in enumerate(cfg.axes)], axis=-1)


def stream_profile(rig: Rig, profile: Profile, *, clock_ns=None, sleep=timebase.sleep, spin_s: float = 0.001,  # noqa: C901
                   status_timeout_s: float | None = None, catch_up: float = 0.20,
                   on_disturbed=None, level_when=None, level_s: float = 1.0) -> StreamResult:
    """Play a profile from where the rig stands (its first pose must be the rig's current pose).

    The whole profile is checked first (limits, speeds, accelerations: RigLimitError, nothing
    sent). Any exception (Ctrl-C included) quick-stops the rig and propagates, carrying what was
    recorded as its ``stream_result`` attribute; a latched stop
    ends the loop within one period and is returned in ``stop_reason``, and so does a drive whose
    position report is older than ``status_timeout_s`` (default: the rig file's
    ``timing.status_timeout_s``) while the loop runs. After a stall the profile plays up to
    ``catch_up`` faster (as far as :func:`catch_up_rate` finds the limits allow; 0: never) until it
    is back on the schedule it started with. ``on_disturbed(since_ns, until_ns)`` (called from the
    loop, so it must be quick) hears when the deck left its schedule (the last SYNC on time before a
    stall) with ``until_ns`` None, then again with the last SYNC sent behind it. Once
    ``level_when()`` (polled every period) is true, the rest of the profile is replaced by a blend
    into the neutral, level pose over ``level_s`` (2x, 4x if that exceeds a limit); the stream then
    ends there, at rest, and the drives hold the pose (a flight's failsafe: a level deck under the
    vehicle, never one quick-stopped at a tilt).
    """
    clock_ns = clock_ns or rig.clock_ns
    cfg = rig.cfg
    q = check_profile(cfg, profile.t_s, profile.poses)
    rig.require_running()
    rig.require_homed()
    counts = _to_counts(cfg, q)
    poses = np.array(profile.poses, dtype=float)
    start_err = np.abs(np.array(rig.measured_counts(), dtype=float) - counts[0])
    for i, ax in enumerate(cfg.axes):
        window = ax.position_tolerance * ax.counts_per_unit
        if start_err[i] > window:
            raise RigError(f"the rig is not at the profile's start: {ax.name} is {start_err[i] / ax.counts_per_unit:.4g} "
                             f"away, more than {ax.name}.position_tolerance {ax.position_tolerance:g}; move there first")
    n = len(profile.t_s)
    T_ns = int(round(profile.period_s * 1e9))
    spin_ns = int(spin_s * 1e9)
    stale_ns = int((cfg.timing.status_timeout_s if status_timeout_s is None else status_timeout_s) * 1e9)
    drives = rig.drives
    m = len(drives)
    # one row per SYNC sent (j); k_of[j] is the profile time it carried (periods)
    # catching up, the targets lie between samples: no more SYNCs than samples are ever sent
    rate_max = catch_up_rate(cfg, profile, catch_up) if catch_up > 0.0 else 0.0
    ramp = rate_max / 50.0      # in and out over 50 periods: the extra acceleration is speed x ramp / T
    t_sched = np.zeros(n, dtype=np.int64)
    t_sent = np.zeros(n, dtype=np.int64)
    k_of = np.zeros(n, dtype=float)
    sent_counts = np.zeros((n, m), dtype=np.int64)
    sent_poses = np.zeros((n, 3))
    meas = np.full((n, m), np.nan)
    meas_t = np.zeros((n, m), dtype=np.int64)
    completed, reason, j, slipped, leveled_s, asked_level = False, None, 0, 0, None, False
    lag, rate = 0.0, 0.0

    def _result(done: bool, why: str | None) -> StreamResult:
        return StreamResult(t_sched[:j].copy(), t_sent[:j].copy(), k_of[:j].copy(), sent_poses[:j].copy(),
                            sent_counts[:j].copy(), meas[:j].copy(), meas_t[:j].copy(), profile.period_s, done, why,
                            slipped, lag, rate_max, leveled_s)

    def _level(tau: float) -> float | None:
        """Replace the profile after ``tau`` by its blend into neutral; the blend's length, or None
        where the profile ends sooner (its own fade levels the deck) or no blend fits the limits."""
        nonlocal n, counts, poses
        k = min(int(math.ceil(tau)), n - 1)
        for s_ in (level_s, 2.0 * level_s, 4.0 * level_s):
            tail = level_tail(cfg, poses, k, s_, profile.period_s)
            if k + len(tail) >= n:
                return None
            lead = max(0, k - 2)
            seg = np.concatenate([poses[lead:k], tail])
            try:
                qs = check_profile(cfg, np.arange(len(seg)) * profile.period_s, seg)
            except RigLimitError:
                continue
            qt = qs[k - lead:]
            counts = np.concatenate([counts[:k], _to_counts(cfg, qt).astype(counts.dtype)])
            poses = np.concatenate([poses[:k], tail])
            n = len(poses)
            return s_
        return None

    def _at(tau: float):
        k0 = min(int(tau), n - 1)
        f = tau - k0
        if f <= 1e-12 or k0 == n - 1:
            return counts[k0], poses[k0]
        return (np.rint(counts[k0] + f * (counts[k0 + 1] - counts[k0])).astype(np.int64),
                poses[k0] + f * (poses[k0 + 1] - poses[k0]))
    try:
        for d in drives:
            d.begin_stream()
        rig.bus.stop_background_sync()
        timebase.sleep(2.0 * profile.period_s)   # let the last background-SYNC replies arrive
        base = [d.latest_position()[2] for d in drives]

        def sink_for(i):
            def sink(pos, t_pos, upd):   # bus thread: the report on this stream's SYNC number upd - base - 1
                jj = upd - base[i] - 1
                if 0 <= jj < n:
                    meas[jj, i], meas_t[jj, i] = pos, t_pos
            return sink
        for i, d in enumerate(drives):
            d.set_position_sink(sink_for(i))
        t0 = clock_ns() + T_ns
        if sleep is timebase.sleep and timebase.clock().lockstep:
            t0 = (t0 // T_ns + 1) * T_ns    # on the instants the other loops of a lockstep clock share
        tau, recovering = 0.0, 0
        while j < n:
            deadline = t0 + j * T_ns
            now = _sleep_until(deadline, clock_ns, sleep, spin_ns)
            stalled = now - deadline >= T_ns
            if stalled:
                # more than a period late (the process stalled): the profile slips by the whole
                # periods lost and goes on from the same sample; neither a burst of SYNCs (drives
                # reject those) nor a jump of the target (beyond the axes' speed) reaches the drives
                lost = (now - deadline) // T_ns
                if lag == 0.0 and on_disturbed is not None:
                    since_ns = int(t_sent[j - 1]) if j else int(deadline)
                    on_disturbed(since_ns, None)
                slipped += lost
                lag += lost
                t0 += lost * T_ns
                deadline = t0 + j * T_ns
            rig.check_watchdog()
            if stalled:
                recovering = 2   # replies may still wait in the receive queue: judge them later
            if rig.fault is None and recovering == 0:
                late_ns = stale_ns + int(rig.receive_grace_s(now) * 1e9)   # our receive thread stalled: later
                for i, d in enumerate(drives):
                    answered = d.latest_position()[2] - base[i]    # SYNCs of this stream answered
                    if answered < j and now - t_sent[answered] > late_ns:
                        rig.latch(f"{d.name} (node {d.node_id}): no position report for "
                                  f"{(now - t_sent[answered]) * 1e-9:.3f} s after a SYNC "
                                  f"(limit timing.status_timeout_s {stale_ns * 1e-9:g} s)")
                        break
            if rig.fault is not None:
                reason = rig.fault
                break
            if level_when is not None and not asked_level and level_when():
                asked_level = True
                leveled_s = _level(tau)
            c, pose = _at(tau)
            for i, d in enumerate(drives):
                d.stream_target(int(c[i]))
            rig.bus.sync()
            recovering = max(0, recovering - 1)
            t_sched[j], t_sent[j], k_of[j] = deadline, clock_ns(), tau
            sent_counts[j], sent_poses[j] = c, pose
            rig.snapshot = RigSnapshot(t_sent[j] * 1e-9, tuple(pose),
                                       tuple(meas[j - 1]) if j else (None,) * m, (), rig.fault, int(tau), n, slipped)
            j += 1
            if tau >= n - 1:
                break
            rate = next_catch_up(rate, lag, rate_max, ramp)
            was_behind = lag > 0.0
            lag = lag - rate if lag - rate > 1e-9 else 0.0
            if was_behind and lag == 0.0 and on_disturbed is not None:
                on_disturbed(since_ns, int(t_sent[j - 1]))
            tau = min(tau + 1.0 + rate, float(n - 1))
        if tau >= n - 1 and rig.fault is None and reason is None:
            completed = True
            timebase.sleep(2.0 * profile.period_s)   # the last SYNC's reports
    except DriveError as exc:
        rig.stop(str(exc))
        reason = rig.fault
    except BaseException as exc:
        rig.stop("stopped on Ctrl-C" if isinstance(exc, KeyboardInterrupt) else f"stopped on {type(exc).__name__}: {exc}")
        exc.stream_result = _result(False, rig.fault)   # what was recorded, for the caller's log
        raise
    finally:
        for d in drives:
            d.set_position_sink(None)
        rig.bus.start_background_sync(cfg.timing.control_period_s)
    return _result(completed, reason)


def measured_poses(rig_cfg, measured_counts: np.ndarray) -> np.ndarray:
    """Forward kinematics of every measured row (nan where a report is missing)."""
    out = np.full((len(measured_counts), 3), np.nan)
    joints = counts_to_joints(rig_cfg, measured_counts)
    guess = None
    for k, jrow in enumerate(joints):
        if np.all(np.isfinite(jrow)):
            try:
                p = forward_kinematics(rig_cfg, jrow, guess=guess)
                out[k] = (p.heave_m, p.roll_rad, p.pitch_rad)
                guess = (p.roll_rad, p.pitch_rad)
            except UnreachableError:
                guess = None
    return out


def tracking_errors(rig_cfg, result: StreamResult) -> dict:
    """Measured pose on SYNC j against the pose commanded with SYNC j - 1 (the CSP pipeline).

    Only pairs of consecutive SYNCs that moved on by at most one period, or 1 + catch_up while
    catching up, count (``gaps`` counts the others; the loop itself never skips a sample).
    Returns the error arrays (s - 1, 3) and their max/RMS per axis (m, rad).
    """
    meas = measured_poses(rig_cfg, result.measured_counts)
    err = meas[1:] - result.commanded[:-1]
    step = np.diff(result.period_index)
    contiguous = (step > 0.0) & (step <= 1.0 + result.catch_up + 1e-9)
    ok = np.all(np.isfinite(err), axis=1) & contiguous
    e = err[ok]
    if len(e) == 0:
        return {"samples": 0, "errors": err}
    return {"samples": int(len(e)), "missing": int(np.sum(~np.all(np.isfinite(err), axis=1))),
            "gaps": int(np.sum(~contiguous)), "errors": err, "measured": meas,
            "max_abs": np.max(np.abs(e), axis=0), "rms": np.sqrt(np.mean(e ** 2, axis=0))}
