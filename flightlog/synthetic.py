"""Synthetic but physically consistent runs, written through the real :class:`Recorder`.

For tests, the benchmark and a demo of `land review` without hardware. Every number the review
should find has a closed form, returned beside the run folder:

* flight: the plan is a quintic (per axis) from hover to the deck's pose at t_f, arriving with the
  deck's velocity plus ``dv_touch_mps``; the vehicle flies the plan plus a circular tracking error
  e(t) = A (sin wt, cos wt, 0), so |e| = A at every sample (RMS = peak = A) and the touchdown
  position error is A; its attitude is the plan's (thrust along a + g, yaw 0). The deck heaves,
  rolls and pitches as sine terms (:mod:`planner.platform`). Setpoints at 100 Hz with seeded
  jitter, a known number of late and skipped ones; replans, a mocap gap, a deck tracking loss and
  a failsafe at known times; MAVLink heartbeats of both directions and SET_ATTITUDE_TARGET.
* rig move: the measured deck pose is the commanded one delayed by ``delay_s``; with sine
  commands over whole periods the RMS error per DOF is sqrt(2) A sin(w delay / 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from flightlog import topics as T
from flightlog.recorder import Recorder, RecorderSettings
from frames import euler_to_quat, matrix_to_quat, q_enu_flu_to_q_ned_frd
from planner.platform import platform_state
from planner.scenario import PlatformMotion, SineTerm
from planner.trajectory import Trajectory

G = 9.81


class SimClock:
    """A monotonic clock (ns) the generator sets by hand."""

    def __init__(self, t_ns: int):
        self.t_ns = int(t_ns)

    def __call__(self) -> int:
        return self.t_ns


def quintic(p0, v0, a0, pf, vf, af, t_f: float):
    """Coefficients c (6, 3) of p(t) = sum c_k t^k meeting position/velocity/acceleration at 0 and t_f."""
    T_ = t_f
    A = np.array([
        [1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
        [1, T_, T_**2, T_**3, T_**4, T_**5], [0, 1, 2 * T_, 3 * T_**2, 4 * T_**3, 5 * T_**4],
        [0, 0, 2, 6 * T_, 12 * T_**2, 20 * T_**3]], dtype=float)
    b = np.array([p0, v0, a0, pf, vf, af], dtype=float)
    return np.linalg.solve(A, b)


def poly_eval(c, t, d: int = 0):
    """d-th derivative of the polynomial with coefficients c (6, 3) at times t (n,) -> (n, 3)."""
    t = np.atleast_1d(np.asarray(t, float))
    out = np.zeros((t.size, c.shape[1]))
    for k in range(d, c.shape[0]):
        f = math.factorial(k) / math.factorial(k - d)
        out += f * np.outer(t ** (k - d), c[k])
    return out


def attitude_from_acceleration(a_mps2) -> np.ndarray:
    """q (w, x, y, z) world ENU <- body FLU with thrust (body z) along a + g e_z and yaw 0."""
    zb = np.asarray(a_mps2, float) + np.array([0.0, 0.0, G])
    zb /= np.linalg.norm(zb)
    yb = np.cross(zb, [1.0, 0.0, 0.0])
    yb /= np.linalg.norm(yb)
    xb = np.cross(yb, zb)
    return matrix_to_quat(np.column_stack([xb, yb, zb]))


LAB_DECK = PlatformMotion(position_m=(0.0, 0.0, 0.30), heave=(SineTerm(0.10, math.pi, 0.0),),
                          roll=(SineTerm(0.1745, 2.5132741, 0.7),), pitch=(SineTerm(0.1745, 1.8849556, 1.9),))


@dataclass(frozen=True)
class FlightTruth:
    """Closed-form values of a synthetic flight (run clock: s since the first plan's start)."""

    t_f_s: float
    tracking_error_m: float               # A: |e| at every sample, so RMS = peak = A
    touchdown_position_error_m: float     # A
    touchdown_relative_velocity_mps: float
    touchdown_attitude_error_deg: float
    setpoints: int
    setpoint_period_s: float
    late_setpoints: int
    skipped_setpoints: int
    replans: int
    replan_solve_times_s: tuple[float, ...]
    mocap_dropouts: int
    failsafe_events: int
    gcs_heartbeats: int
    vehicle_heartbeats: int
    attitude_targets: int
    plan: Trajectory
    t0_mono_ns: int


def _deck_pose(motion: PlatformMotion, t_s: float):
    st = platform_state(motion, t_s)
    return st.position_m, euler_to_quat(st.euler_rad), st.velocity_mps, st.acceleration_mps2


@dataclass(frozen=True)
class SyntheticFlight:
    """What a synthetic landing does (write_synthetic_flight): the plan, the tracking error, the
    touchdown, mocap's rate and its faults (late and skipped ticks, a vehicle gap, an invalid deck),
    the replans."""

    seed: int = 0
    name: str = "synthetic-flight"
    t_f_s: float = 3.0
    tracking_amplitude_m: float = 0.04      # a circle of this radius around the plan ...
    tracking_omega_radps: float = 5.0       # ... at this rate
    dv_touch_mps: tuple = (0.05, -0.02, -0.30)   # the touchdown velocity relative to the deck's
    motion: PlatformMotion = LAB_DECK
    start_m: tuple = (-0.8, 0.0, 1.5)
    mocap_hz: float = 120.0
    late_at: tuple = (40, 120, 250)         # loop ticks that came late ...
    skipped_at: tuple = (180,)              # ... and skipped
    replans_at_s: tuple = (1.0, 2.0)
    replan_solve_s: tuple = (0.15, 0.21)
    vehicle_gap_s: tuple = (1.5, 1.7)       # no vehicle pose over this span
    deck_invalid_s: tuple = (2.2, 2.3)      # the deck's tracking invalid over this span
    post_touch_s: float = 0.5
    pre_roll_s: float = 0.2
    touchdown_fields: bool = False
    # each replan's answer as the flight records it (a solved ``replan`` event with its solve_time_s
    # and measured_s), one per replan; () records none
    replan_measured_s: tuple = ()
    clock: dict | None = None               # the run's clock in summary.json's run (None: none given)


def write_synthetic_flight(log_dir: str | Path, spec: SyntheticFlight = SyntheticFlight(), *,
                           settings: RecorderSettings | None = None, files: dict | None = None,
                           close: bool = True):
    """Write a synthetic landing through a Recorder; returns (run_dir, FlightTruth[, recorder if not close])."""
    seed, name, t_f_s, motion, start_m, mocap_hz = (spec.seed, spec.name, spec.t_f_s, spec.motion, spec.start_m,
                                                    spec.mocap_hz)
    tracking_amplitude_m, tracking_omega_radps, dv_touch_mps = (spec.tracking_amplitude_m, spec.tracking_omega_radps,
                                                                spec.dv_touch_mps)
    late_at, skipped_at, replans_at_s, replan_solve_s = spec.late_at, spec.skipped_at, spec.replans_at_s, spec.replan_solve_s
    vehicle_gap_s, deck_invalid_s, post_touch_s, pre_roll_s = (spec.vehicle_gap_s, spec.deck_invalid_s, spec.post_touch_s,
                                                               spec.pre_roll_s)
    touchdown_fields = spec.touchdown_fields
    rng = np.random.default_rng(seed)
    t0_ns = 5_000_000_000
    clock = SimClock(t0_ns - int(pre_roll_s * 1e9))
    rec = Recorder.create(log_dir, name, clock_ns=clock, settings=settings,
                          files=files if files is not None else {"scenario.toml": _SCENARIO_TOML})
    ns = lambda t_s: t0_ns + int(round(t_s * 1e9))  # noqa: E731 - run time (s) -> monotonic ns

    # ---- plan: quintic to the deck at t_f, arriving with the deck's velocity + dv
    pd, qd, vd, ad = _deck_pose(motion, t_f_s)
    dv = np.asarray(dv_touch_mps, float)
    c = quintic(start_m, (0, 0, 0), (0, 0, 0), pd, vd + dv, ad, t_f_s)
    N = 185
    ts = np.linspace(0.0, t_f_s, N)
    P, V, Acc = poly_eval(c, ts), poly_eval(c, ts, 1), poly_eval(c, ts, 2)
    from frames import quat_to_euler
    eul = np.array([quat_to_euler(attitude_from_acceleration(a)) for a in Acc])
    mass = 0.71
    thrust = mass * np.linalg.norm(Acc + [0, 0, G], axis=1)
    plan = Trajectory(ts, P, V, Acc, eul, np.zeros((N, 3)), thrust, np.zeros((N, 3)))
    bounds = {"thrust_n": [1.0, 20.0], "body_rate_limit_radps": None, "euler_limit_rad": [0.6, 0.6, 3.1415926]}
    rec.log(T.PLAN, T.plan_record(plan, t0_ns, solve_time_s=0.8, bounds=bounds), t_mono_ns=ns(-0.1))
    rec.event(T.EVENT_START, "flying the plan", t_mono_ns=ns(0.0))
    for t_r, solve in zip(replans_at_s, replan_solve_s):
        k = ts >= t_r
        tau = np.concatenate([[0.0], ts[k] - t_r])
        tr = Trajectory(tau, poly_eval(c, t_r + tau), poly_eval(c, t_r + tau, 1), poly_eval(c, t_r + tau, 2),
                        np.vstack([eul[k][:1], eul[k]]), np.zeros((tau.size, 3)),
                        np.concatenate([thrust[k][:1], thrust[k]]), np.zeros((tau.size, 3)))
        rec.event(T.EVENT_REPLAN, "replan requested", t_mono_ns=ns(t_r - solve))
        rec.log(T.PLAN, T.plan_record(tr, ns(t_r), solve_time_s=solve, bounds=bounds), t_mono_ns=ns(t_r))
    for i, (t_r, solve, measured) in enumerate(zip(replans_at_s, replan_solve_s, spec.replan_measured_s)):
        rec.event(T.EVENT_REPLAN, f"plan {i + 2}: solved in {solve:.3f} s", t_mono_ns=ns(t_r), solve_time_s=solve,
                  status="solved", plan=i + 2, measured_s=measured)

    A, w = tracking_amplitude_m, tracking_omega_radps
    err = lambda t: np.array([A * math.sin(w * t), A * math.cos(w * t), 0.0])  # noqa: E731
    derr = lambda t: np.array([A * w * math.cos(w * t), -A * w * math.sin(w * t), 0.0])  # noqa: E731

    # ---- mocap: vehicle and deck poses, quality
    n_mocap = int(math.floor((pre_roll_s + t_f_s + post_touch_s) * mocap_hz))
    for k in range(n_mocap + 1):
        t_ns = (t0_ns - int(pre_roll_s * 1e9)) + int(round(k * 1e9 / mocap_hz))
        t = (t_ns - t0_ns) / 1e9
        p_d, q_d, _, _ = _deck_pose(motion, t)
        if t < 0:
            p_v, q_v = np.asarray(start_m, float) + err(0.0), attitude_from_acceleration([0, 0, 0])
        elif t <= t_f_s:
            p_v = poly_eval(c, t)[0] + err(t)
            q_v = attitude_from_acceleration(poly_eval(c, t, 2)[0])
        else:  # sitting on the deck, carried with it
            p_v, q_v = p_d + err(t_f_s), q_d
        if not (vehicle_gap_s[0] <= t < vehicle_gap_s[1]):
            rec.log_pose(T.VEHICLE_POSE, p_v, q_v, t_mono_ns=t_ns)
            rec.log(T.MOCAP_QUALITY, {"body": "vehicle", "tracking_valid": True, "mean_error_m": 2e-4,
                                      "frame_number": k, "latency_ms": 4.0}, t_mono_ns=t_ns)
        deck_ok = not (deck_invalid_s[0] <= t < deck_invalid_s[1])
        rec.log_pose(T.DECK_POSE, p_d, q_d, t_mono_ns=t_ns)
        rec.log(T.MOCAP_QUALITY, {"body": "deck", "tracking_valid": deck_ok, "mean_error_m": 3e-4,
                                  "frame_number": k, "latency_ms": 4.0}, t_mono_ns=t_ns)
    rec.event(T.EVENT_FAILSAFE, "vehicle mocap stale 0.2 s: holding attitude, plan resumed",
              t_mono_ns=ns(vehicle_gap_s[0] + 0.1), action="hold", cause="mocap stale")

    # ---- touchdown and outcome
    q_v_td = attitude_from_acceleration(poly_eval(c, t_f_s, 2)[0])
    ang = 2.0 * math.acos(min(1.0, abs(float(np.dot(q_v_td, qd)))))
    rel_v = float(np.linalg.norm(dv + derr(t_f_s)))
    fields = ({"position_error_m": A, "relative_velocity_mps": rel_v, "attitude_error_deg": math.degrees(ang)}
              if touchdown_fields else {})
    rec.event(T.EVENT_TOUCHDOWN, "touchdown detected", t_mono_ns=ns(t_f_s), **fields)
    rec.event(T.EVENT_OUTCOME, "landed", t_mono_ns=ns(t_f_s + post_touch_s))

    # ---- setpoints at 100 Hz with jitter, a few late, some skipped; MAVLink both directions
    period = 0.01
    mav = _mav_encoder(255, 190)
    vmav = _mav_encoder(1, 1)
    n_sp = int(round(t_f_s / period))
    sent = 0
    for k in range(n_sp + 1):
        if k in skipped_at:
            continue
        t_sched = k * period
        lag = abs(rng.normal(0.2e-3, 0.1e-3))
        if k in late_at:
            lag = 0.7 * period  # beyond half a period: a deadline miss
        t_sent = t_sched + lag
        a = poly_eval(c, t_sched, 2)[0]
        q = attitude_from_acceleration(a)
        th = mass * float(np.linalg.norm(a + [0, 0, G]))
        rate = np.array([0.1 * math.sin(t_sched), 0.1 * math.cos(t_sched), 0.0])
        clock.t_ns = ns(t_sent)
        rec.log(T.SETPOINT, {"q_enu_flu": q, "body_rate_radps": rate, "thrust_norm": th / 20.0, "thrust_n": th,
                             "t_sched_ns": ns(t_sched), "t_sent_ns": ns(t_sent)})
        rec.log(T.CONTROLLER, {"position_error_m": -err(t_sched), "velocity_error_mps": -derr(t_sched),
                               "adaptive_accel_mps2": [0.0, 0.0, 0.02 * t_sched], "model_error_m": None,
                               "phase": "execute"})
        q_ned = q_enu_flu_to_q_ned_frd(q)
        msg = mav.set_attitude_target_encode(int(t_sent * 1e3), 1, 1, 0, [float(x) for x in q_ned],
                                             float(rate[0]), float(-rate[1]), float(-rate[2]), th / 20.0)
        rec.mavlink("out", msg.pack(mav), t_wall_s=rec._wall_ns(ns(t_sent)) / 1e9)
        sent += 1
    hb = 0
    for k in range(int(pre_roll_s + t_f_s + post_touch_s) + 1):
        t = -pre_roll_s + k
        rec.mavlink("out", mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav), t_wall_s=rec._wall_ns(ns(t)) / 1e9)
        rec.mavlink("in", vmav.heartbeat_encode(2, 12, 209, 6, 4).pack(vmav), t_wall_s=rec._wall_ns(ns(t + 0.003)) / 1e9)
        hb += 1
    clock.t_ns = ns(t_f_s + post_touch_s)
    truth = FlightTruth(
        t_f_s=t_f_s, tracking_error_m=A, touchdown_position_error_m=A, touchdown_relative_velocity_mps=rel_v,
        touchdown_attitude_error_deg=math.degrees(ang), setpoints=sent, setpoint_period_s=period,
        late_setpoints=len(late_at), skipped_setpoints=len(skipped_at), replans=len(replans_at_s),
        replan_solve_times_s=tuple(replan_solve_s), mocap_dropouts=2, failsafe_events=1,
        gcs_heartbeats=hb, vehicle_heartbeats=hb, attitude_targets=sent, plan=plan, t0_mono_ns=t0_ns)
    if not close:
        return rec.run_dir, truth, rec
    run_dir = rec.close({"mode": "synthetic", "outcome": "landed", **({"clock": spec.clock} if spec.clock else {})})
    return run_dir, truth


def _mav_encoder(sysid: int, compid: int):
    from pymavlink.dialects.v20 import common as mavlink2

    m = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.robust_parsing = True
    return m


@dataclass(frozen=True)
class RigTruth:
    delay_s: float
    heave_rms_error_m: float
    roll_rms_error_deg: float
    pitch_rms_error_deg: float
    drive_faults: int
    can_frames: int


def write_synthetic_rig_move(log_dir: str | Path, *, name: str = "synthetic-rig-move", duration_s: float = 10.0,
                             rate_hz: float = 100.0, delay_s: float = 0.02, motion: PlatformMotion = LAB_DECK,
                             fault_node: int = 2, fault_s=(4.0, 4.5), settings: RecorderSettings | None = None):
    """Write a rig-move-style log (commanded/measured deck pose, drive states, CANopen frames)."""
    t0_ns = 2_000_000_000
    clock = SimClock(t0_ns)
    rec = Recorder.create(log_dir, name, clock_ns=clock, settings=settings,
                          files={"rig.toml": "# synthetic rig\n[drives]\nnodes = [1, 2, 3]\n"})
    rec.event(T.EVENT_START, "rig move", t_mono_ns=t0_ns)
    listener = rec.can_listener()
    n = int(round(duration_s * rate_hz))
    frames = 0

    def pose(t):
        return (motion.position_m[2] + sum(s.amplitude * math.sin(s.omega_radps * t + s.phase_rad) for s in motion.heave),
                sum(s.amplitude * math.sin(s.omega_radps * t + s.phase_rad) for s in motion.roll),
                sum(s.amplitude * math.sin(s.omega_radps * t + s.phase_rad) for s in motion.pitch))

    for k in range(n):
        t = k / rate_hz
        t_ns = t0_ns + int(round(t * 1e9))
        clock.t_ns = t_ns
        h, r, p = pose(t)
        hm, rm, pm = pose(t - delay_s)
        rec.log(T.RIG_COMMANDED, {"heave_m": h, "roll_rad": r, "pitch_rad": p}, t_mono_ns=t_ns)
        rec.log(T.RIG_MEASURED, {"heave_m": hm, "roll_rad": rm, "pitch_rad": pm}, t_mono_ns=t_ns)
        # one RPDO (target position) per node per tick, as a CiA 402 rig would send
        for node in (1, 2, 3):
            target = int((h, r, p)[node - 1] * 1e5) & 0xFFFFFFFF
            listener.on_message_received(can.Message(timestamp=rec._wall_ns(t_ns) / 1e9, arbitration_id=0x200 + node,
                                                     data=target.to_bytes(4, "little"), is_extended_id=False,
                                                     is_rx=False, channel="vcan0"))
            frames += 1
        if k % 10 == 0:
            for node in (1, 2, 3):
                faulted = node == fault_node and fault_s[0] <= t < fault_s[1]
                rec.log(T.RIG_DRIVE, {"node_id": node, "state": "FAULT" if faulted else "OPERATION_ENABLED",
                                      "position": (h, r, p)[node - 1], "fault": "EMCY 0x8611" if faulted else None},
                        t_mono_ns=t_ns)
    rec.event(T.EVENT_OUTCOME, "completed", t_mono_ns=t0_ns + int(duration_s * 1e9))
    amp = lambda terms: terms[0].amplitude  # noqa: E731
    om = lambda terms: terms[0].omega_radps  # noqa: E731
    rms = lambda terms: math.sqrt(2.0) * abs(amp(terms)) * abs(math.sin(om(terms) * delay_s / 2.0))  # noqa: E731
    truth = RigTruth(delay_s, rms(motion.heave), math.degrees(rms(motion.roll)), math.degrees(rms(motion.pitch)),
                     1, frames)
    return rec.close({"mode": "rig move"}), truth


_SCENARIO_TOML = """\
name = "lab-deck"

[vehicle]
mass_kg = 0.71
inertia_kgm2 = [8.1e-3, 8.1e-3, 14.2e-3]
thrust_n = [1.0, 20.0]
torque_nm = [1.0, 1.0, 0.3]
euler_limit_rad = [0.6, 0.6, 3.1415926]

[start]
position_m = [-0.8, 0.0, 1.5]

[platform]
position_m = [0.0, 0.0, 0.30]

[[platform.heave]]
amplitude_m = 0.10
omega_radps = 3.1415927

[[platform.roll]]
amplitude_rad = 0.1745
omega_radps = 2.5132741
phase_rad = 0.7

[[platform.pitch]]
amplitude_rad = 0.1745
omega_radps = 1.8849556
phase_rad = 1.9
"""
