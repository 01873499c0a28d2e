"""The flight orchestrator: `land fly` from preflight to disarm, with its failsafes (docs/gcs.md).

Threads and processes (the 100 Hz loop waits on none of them):

* the **loop** thread (:meth:`Flight.tick` on :func:`gcs.loop.run_deadline_loop`) owns the MAVLink
  link: it reads mocap's latest snapshot, runs the phase machine and the controller, sends
  SET_ATTITUDE_TARGET every tick and ODOMETRY every other tick, and publishes a :class:`FlightStatus`;
* the **supervisor** thread estimates the deck's motion from mocap and asks the planner for plans
  (first plan, then replans at intervals); answers are handed to the loop through a lock-free slot;
* the **planner** process (gcs.planner_worker) solves; the **rig** thread streams the deck motion
  over CAN (rig.stream); mocap has its own receiving thread (gcs.mocap); the recorder its writer.

Plans are time-consistent: a replan asked at t starts at t + handover_lead_s from the current
plan's own state there, and takes over at that instant only if it arrived before it.
"""

from __future__ import annotations

import collections
import math
import threading
from dataclasses import dataclass, replace

import numpy as np

from controller.model import G_MPS2
from controller.tracking import (Reference, TrajectorySampler, VehicleMeasurement, descent_reference,
                                 HoverTrim, hover_thrust_accel, hover_trim, make_controller, model_error_m,
                                 predict_measurement, press_into_deck,
                                 step as controller_step, touchdown_tilt_feedback)
from flightlog.topics import plan_record
import frames
from gcs.flight_logic import (ACTIONS, DeckContact, Health, body_rates_from_quats, clamp_reference, climb_away_target,
                              deck_carried, failsafe_cause, frame_contact, outside_rig_disturbances,
                              replan_approach_share, resting_touchdown, settle_thrust_scale,
                              start_on_plan, velocity_from_poses)
from gcs.phase import (FLYING, HANDED_MODES, LANDING, STEPS, FailsafeInputs, LandingInputs, Phase, PhaseInputs, PhaseStep, Track,
                       failsafe_step, hand_to_autopilot, judged_health, landing_step)
from gcs.plan_policy import Ask, HeldPlan, RequestKind, RequestState, next_request
from gcs.motion_estimator import EstimatorConfig, MotionEstimate, NotEnoughData, with_offsets_at, with_structure
from gcs.planner_worker import EstimatorWorker, PlanAnswer, PlannerWorker, PlanRequest
from gcs.flight_settings import FlightSettings
from planner.flyable import flyable
from planner.guess import tail_guess
from planner.nlp import approach_first_sample
from planner.platform import platform_state
from planner.scenario import PLATFORM_DOFS, PlatformMotion, Scenario, SineTerm, StartState
import timebase

# Deck-motion structure the planner is compiled for (terms per surge, sway, heave, roll, pitch, yaw):
# an estimate with fewer terms is padded, one with more keeps its strongest terms.
MOTION_STRUCTURE = (1, 1, 2, 2, 2, 1)
COMMAND_RETRY_S = 1.0        # a mode, arm or disarm command not yet shown in the HEARTBEAT is sent again this often
SUPERVISOR_PERIOD_S, SUPERVISOR_PHASE_S = 0.05, 0.0025


# what the dashboard says comes next, by phase
NEXT_EVENT = {Phase.ARMING: "OFFBOARD and arm", Phase.TAKEOFF: "hover at the start", Phase.HOVER: "first plan",
              Phase.EXECUTE: "touchdown", Phase.FOLLOW: "touchdown", Phase.TOUCHDOWN: "disarm",
              Phase.CLIMB_AWAY: "LAND mode", Phase.LAND_MODE: "autopilot lands",
              Phase.HOLD_MODE: "autopilot holds: land by hand"}


@dataclass(frozen=True)
class FlightStatus:
    """What the dashboard shows; replaced whole by the loop each tick (safe to read from any thread)."""

    t_s: float = 0.0
    phase: str = "preflight"
    mode: str = ""
    armed: bool = False
    p_world_m: tuple = (math.nan,) * 3
    v_world_mps: tuple = (math.nan,) * 3
    deck_height_m: float = math.nan
    tracking_error_m: float = math.nan
    thrust_01: float = 0.0
    plans: int = 0
    replans_late: int = 0
    replans_failed: int = 0
    last_solve_s: float = math.nan
    estimate: str = "waiting"
    next_event: str = ""
    failsafe: str | None = None
    vehicle_pose_age_s: float = math.inf
    deck_pose_age_s: float = math.inf
    heartbeat_age_s: float = math.inf
    ticks: int = 0


@dataclass
class _Plan:
    traj: object
    t0_ns: int
    sampler: TrajectorySampler
    answer: PlanAnswer
    deck_normal_world: np.ndarray    # the estimated deck normal at the plan's t_f (for the touchdown press)
    approach_t0_ns: int | None = None   # the instant its approach constraints start to hold (monotonic)


def fit_to_structure(motion: PlatformMotion, structure=MOTION_STRUCTURE) -> PlatformMotion:
    """``motion`` cut to the planner's compiled structure: per degree of freedom its largest terms,
    as many as the structure has, padded with zero terms (what the flight asks the planner for)."""
    kw = {}
    for dof, k in zip(PLATFORM_DOFS, structure):
        terms = sorted(motion.terms(dof), key=lambda s: -abs(s.amplitude))[:k]
        kw[dof] = tuple(terms)
    return with_structure(replace(motion, **kw), structure)


def structure_template(structure=MOTION_STRUCTURE) -> PlatformMotion:
    """A motion with the planner's compiled structure (values do not matter)."""
    kw = {d: (SineTerm(0.0, 1.0, 0.0),) * k for d, k in zip(PLATFORM_DOFS, structure)}
    return PlatformMotion(position_m=(0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0), **kw)


@dataclass
class _Inputs:
    """One tick's reading. Mutable: in a climb-away on a stale mocap the autopilot's own estimate
    takes the measurement's place for the rest of the tick."""
    tel: object
    snap: object
    meas: VehicleMeasurement | None
    v_age: float
    deck: object
    d_age: float
    contact: DeckContact | None


class Flight:
    """One landing. Build it, call :meth:`run` (blocks until done, Ctrl-C included), read :attr:`outcome`.

    ``link`` (gcs.link.VehicleLink), ``mocap`` (gcs.mocap.MocapClient, started), ``planner``
    (gcs.planner_worker.PlannerWorker, started), ``rig`` (an object with ``fault``: str or None,
    or None for a fixed deck), ``recorder`` (flightlog.recorder.Recorder).
    """

    def __init__(self, scenario: Scenario, settings: FlightSettings, link, mocap, planner: PlannerWorker, recorder,
                 rig=None, clock_ns=timebase.monotonic_ns):
        self.sc = scenario
        self.s = settings
        self.link = link
        self.mocap = mocap
        self.planner = planner
        self.rec = recorder
        self.rig = rig
        self.box = scenario.flight_box     # planner.scenario.FlightBox or None
        self._asked: dict[str, tuple[int, int]] = {}   # command -> (last sent ns, retries); _ask
        # the commands a phase may ask for (gcs.phase.PhaseStep.asks), each sent with its retry count
        self._commands = {
            "offboard": lambda c: self.link.request_mode("offboard", confirmation=c),
            "arm": lambda c: self.link.request_arm(confirmation=c),
            "disarm": lambda c: self.link.request_disarm(force=False, confirmation=c),
            "disarm_force": lambda c: self.link.request_disarm(force=True, confirmation=c),
            "land": lambda c: self._request_mode("land", c),
            "hold": lambda c: self._request_mode("hold", c)}
        self.clock_ns = clock_ns
        self.ctrl = make_controller(scenario.vehicle, use_mrac=settings.use_mrac)
        self._last_step_ns: int | None = None     # when the controller last stepped (loop clock)
        self._press_align_rad = None if settings.descent.press_align_deg is None \
            else tuple(math.radians(a) for a in settings.descent.press_align_deg)
        self.phase = Phase.ARMING
        self.phase_t_ns = clock_ns()
        self.t_start_ns = clock_ns()
        self.stop_event = threading.Event()
        self.interrupted = False
        self.outcome: str | None = None
        self.failsafe: tuple[str, str] | None = None
        # what failed in a thread beside the loop (the supervisor, fly()'s), if anything: the loop lands on it
        self._thread_error: str | None = None
        self.failsafe_t_ns: int | None = None
        self.touchdown: dict | None = None
        self.status = FlightStatus()
        self._active: _Plan | None = None
        self._pending: _Plan | None = None
        self._requested_with = None        # the deck estimate the last request used
        self._incoming: list[PlanAnswer] = []     # supervisor -> loop (list append/pop are atomic)
        self._plan_state = None                    # loop -> supervisor: (t_ns, Reference or None)
        self._estimate: MotionEstimate | None = None
        self._estimate_text = "waiting for deck poses"
        self._waiting_since_ns: int | None = None   # the first plan request
        self._hover_since_ns: int | None = None
        self._rig_disturbed: dict[float, float | None] = {}   # since -> until (monotonic s) of the rig's stalls
        self._ground_p = None
        self._offboard_seen = False      # OFFBOARD entered once: from then on, leaving it unasked is the pilot
        self._on_autopilot_fix = False   # a climb-away flown on the autopilot's estimate (mocap stale)
        self._climb_from = None
        self._climb_to = None
        self._req_id = 0
        self.plans_accepted = 0
        self.replans_late = 0
        self.replans_failed = 0
        self.last_solve_s = math.nan
        self.loop_record = None
        self._yaw = float(scenario.start.euler_rad[2])
        prob = planning_problem(scenario, settings)
        self._plan_vehicle = prob.vehicle
        self._h_td = prob.planner.approach.terminal_height_m if prob.planner.approach is not None else 0.0
        self._follow_h0 = self._h_td
        self._thrust_accel_mps2 = G_MPS2   # the last thrust command / mass; g on the ground (nothing moves)
        self._hover_thrust_accel_mps2 = None   # controller.tracking.hover_thrust_accel over HOVER (world, (3,))
        self._trim = HoverTrim()               # ... and what it shows of the model's error (hover_trim)
        self._vring: collections.deque = collections.deque(maxlen=64)
        self._dring: collections.deque = collections.deque(maxlen=64)
        # recent solve times, cold and warm apart: one slow cold solve (a guess that stalled, then
        # the next) must not push the warm replans' hand-over beyond the plan's end
        self._solve_times = {k: collections.deque(maxlen=5) for k in ("cold", "refresh", "replan")}
        self._pull_ids: set[int] = set()     # requests asked to start before the waiting plan
        self._last_solved_id: int | None = None
        self.sent_ns: list[tuple[int, int]] = []   # (deadline, sent) of each setpoint logged
        self._start_logged = True          # the landing's phase and start events are written (at its hand-over)
        # request id -> (kind: "cold", "refresh" (same start, newer deck estimate) or "replan",
        #                its approach share, None: Approach.share)
        self._req_meta: dict[int, tuple[str, float | None]] = {}
        self._approach = prob.planner.approach
        self._contacts: collections.deque = collections.deque(maxlen=60)   # (t_s, DeckContact)
        # the vehicle's last mocap pose, and how far its measurement is carried ahead of it (s)
        self._vpose, self._meas_ahead_s = None, 0.0
        self._logged_frame_s: dict[str, float] = {}   # topic -> server time of the last frame logged
        self._settle_ns: int | None = None   # when the thrust's ramp to zero on the deck began (settle_*)

    # ------------------------------------------------------------ helpers
    def _t(self, t_ns: int) -> float:
        return (t_ns - self.t_start_ns) * 1e-9

    def _enter(self, phase: Phase, t_ns: int, text: str | None = None):
        self.phase, self.phase_t_ns = phase, t_ns
        self.rec.event("phase", text or phase, t_mono_ns=t_ns, phase=phase)

    def _measure(self, snap, now_ns):
        """Vehicle measurement from mocap (position, velocity by regression, attitude) and the
        autopilot's body rates; None if the vehicle has never been seen."""
        st = snap.body(self.s.vehicle_body)
        if st is None or st.last_tracked is None:
            return None, math.inf
        pose = st.last_tracked
        v = self._velocity(self._vring, pose)
        tel = self.link.telemetry
        if tel.v_ned_mps is not None and tel.local_position_t_ns is not None \
                and now_ns - tel.local_position_t_ns < self.s.autopilot_velocity_max_age_s * 1e9:
            # the autopilot's estimate fuses the forwarded mocap with its IMU: no differencing lag
            v = frames.ned_to_enu(tel.v_ned_mps)
        om = np.zeros(3)
        if tel.body_rate_frd_radps is not None:
            om = frames.frd_to_flu(tel.body_rate_frd_radps)
        elif len(self._vring) >= 2:
            (t0, _, q0), (t1, _, q1) = self._vring[-2], self._vring[-1]
            om = body_rates_from_quats(t0, q0, t1, q1)
        # the pose is as old as the frame's transit and the server's own latency, and the setpoint
        # acts a little later still: carry the state forward to then (controller.tracking.predict_measurement)
        age_s = max(0.0, (now_ns - pose.rx_monotonic_ns) * 1e-9 + (pose.server_latency_s or 0.0))
        self._vpose, self._meas_ahead_s = pose, min(age_s + self.s.descent.actuation_delay_s, 0.1)
        m = VehicleMeasurement(np.asarray(pose.p_world_m, float), np.asarray(v, float),
                               np.asarray(pose.q_world_body, float), np.asarray(om, float))
        m = predict_measurement(m, self._thrust_accel_mps2, self._meas_ahead_s, trim=self._trim)
        return m, st.age_s(now_ns)

    def _autopilot_measurement(self, tel, now_ns) -> VehicleMeasurement | None:
        """The autopilot's own estimate (LOCAL_POSITION_NED, ATTITUDE_QUATERNION) as a measurement,
        if both are fresher than the mocap stale limit: the fix a failsafe flies on once mocap is
        stale (the estimator dead-reckons on its IMU for a while); None without one."""
        lim_ns = self.s.limits.mocap_stale_s * 1e9
        if tel.p_ned_m is None or tel.v_ned_mps is None or tel.q_ned_frd is None or tel.local_position_t_ns is None \
                or tel.attitude_t_ns is None or now_ns - tel.local_position_t_ns > lim_ns or now_ns - tel.attitude_t_ns > lim_ns:
            return None
        om = np.zeros(3) if tel.body_rate_frd_radps is None else frames.frd_to_flu(tel.body_rate_frd_radps)
        return VehicleMeasurement(frames.ned_to_enu(tel.p_ned_m), frames.ned_to_enu(tel.v_ned_mps),
                                  frames.q_ned_frd_to_q_enu_flu(tel.q_ned_frd), np.asarray(om, float))

    def _deck(self, snap, now_ns):
        st = snap.body(self.s.deck_body)
        if st is None or st.last_tracked is None:
            return None, math.inf
        return st.last_tracked, st.age_s(now_ns)

    def _velocity(self, ring, pose) -> np.ndarray:
        """Velocity from the last 30 ms of this body's poses, on the server's frame clock (no
        network jitter). The ring holds (server time, position, quaternion); O(1) per tick."""
        if not ring or pose.server_time_s > ring[-1][0]:
            ring.append((pose.server_time_s, np.asarray(pose.p_world_m, float), np.asarray(pose.q_world_body, float)))
            while len(ring) > 2 and ring[0][0] < pose.server_time_s - 0.03:
                ring.popleft()
        if len(ring) < 2:
            return np.zeros(3)
        return velocity_from_poses([r[0] for r in ring], [r[1] for r in ring])

    def _deck_velocity(self, deck):
        return self._velocity(self._dring, deck)

    def _frame_contact(self, meas, deck) -> DeckContact:
        v = self._vpose
        return frame_contact(v.p_world_m, v.q_world_body, v.server_time_s, meas.velocity_mps, deck.p_world_m,
                             deck.q_world_body, deck.server_time_s, self._deck_velocity(deck))

    # ------------------------------------------------------------ the 100 Hz tick
    def tick(self, k: int, t_deadline_ns: int, t_start_ns: int) -> bool:
        """One period: read the inputs, take the plans that arrived, decide the reference (or the
        failsafe's), command it, log. False when the flight is over."""
        try:
            self.link.poll(t_start_ns)
        except Exception as exc:   # the link itself failed: nothing more can be sent
            self._failsafe(("heartbeat_lost", f"link failed: {exc}"), t_start_ns)
            return False
        now, inp = self._read_inputs(t_start_ns)
        self._take_plans(now)
        if self.failsafe is None:
            ref, err = self._decide(now, inp)
        else:
            ref, err = self._decide_in_failsafe(now, inp), None
        if self.phase == Phase.DONE:
            self._publish(now, inp.tel, inp.meas, inp.contact, err, None, inp.v_age, inp.d_age)
            return False
        if ref is not None and self.box is not None:
            ref = clamp_reference(ref, self.box)     # whatever made it: plan, hover, climb-away
        sp = self._command(now, t_deadline_ns, ref, inp) if ref is not None and inp.meas is not None else None
        self._send_odometry(k, now, inp)
        # each body's mocap pose as its frame gave it, stamped when it was exposed, once per frame:
        # stamped with the tick, a 120 Hz frame read by a 100 Hz tick was up to 8 ms off its
        # instant (8 mm on a deck heaving at 1 m/s), and the vehicle's was the measurement carried
        # ahead to when its setpoint acts
        if inp.meas is not None and inp.v_age < self.s.limits.mocap_stale_s:
            self._log_frame_pose("/vehicle/pose", inp.snap, self._vpose)
        if inp.deck is not None and inp.d_age < self.s.limits.mocap_stale_s:
            self._log_frame_pose("/deck/pose", inp.snap, inp.deck)
        self._publish(now, inp.tel, inp.meas, inp.contact, err, sp, inp.v_age, inp.d_age)
        return not self.stop_event.is_set()

    def _read_inputs(self, t_start_ns: int) -> "tuple[int, _Inputs]":
        """(the tick's time, its inputs): telemetry, the mocap snapshot, the vehicle's and the deck's
        measurement with their ages, the contact seen in the frame."""
        tel = self.link.telemetry
        snap = self.mocap.snapshot()
        # the tick's time from here on is after its inputs were read: a tick held up reading them
        # (a GIL or host stall) computes its reference for when it computes, not for when it began
        # (80 ms held up in the landing, the first setpoint after was 5 cm off the vehicle)
        now = max(t_start_ns, self.clock_ns())
        meas, v_age = self._measure(snap, now)
        deck, d_age = self._deck(snap, now)
        contact = self._frame_contact(meas, deck) if meas is not None and deck is not None else None
        return now, _Inputs(tel, snap, meas, v_age, deck, d_age, contact)

    def _take_plans(self, now: int) -> None:
        """Accept the answers that arrived; hand over to the pending plan once its start has come."""
        while self._incoming:
            # accept before removing: the supervisor sees an answer as outstanding until it is handled
            self._accept(*self._incoming[0], now)
            self._incoming.pop(0)
        if self._pending is not None and now >= self._pending.t0_ns:
            self._active, self._pending = self._pending, None
            a = self._active
            if self.phase == Phase.EXECUTE and not self._start_logged:
                self._start_logged = True
                self._enter(Phase.EXECUTE, a.t0_ns, f"executing plan {a.answer.id} (t_f {a.traj.t_f_s:.3f} s)")
                self.rec.event("start", "landing plan starts", t_mono_ns=a.t0_ns)
            self.rec.event("handover", f"plan {a.answer.id} takes over", t_mono_ns=now, plan=a.answer.id)

    def _decide(self, now: int, inp: "_Inputs") -> "tuple[Reference | None, float | None]":
        """Outside a failsafe: (the reference, the tracking error in execute), or a failsafe taken
        (then no reference)."""
        meas = inp.meas
        ref = self._reference(now, meas, inp.deck, inp.tel, inp.contact)
        err = None
        if self._active is not None and self.phase == Phase.EXECUTE and meas is not None and ref is not None:
            err = float(np.linalg.norm(ref.position_m - meas.position_m))
        fs = failsafe_cause(self._health(now, inp, err), self.s.limits)
        if fs is not None:
            self._failsafe(fs, now)
            return None, err
        if meas is None and self.phase != Phase.ARMING:
            self._failsafe(("mocap_stale", "vehicle never seen by mocap"), now)
            return None, err
        return ref, err

    def _health(self, now: int, inp: "_Inputs", err: float | None) -> Health:
        """What the failsafes judge, as this phase sees it."""
        waiting = None    # only until the first plan is in hand (replans in hover keep it fresh)
        if self.phase == Phase.HOVER and self._waiting_since_ns is not None and self.plans_accepted == 0:
            waiting = (now - self._waiting_since_ns) * 1e-9
        waiting_est = None
        if self.phase == Phase.HOVER and self._estimate is None and self._hover_since_ns is not None:
            waiting_est = (now - self._hover_since_ns) * 1e-9
        # what this phase does not judge is cleared by gcs.phase.judged_health
        return judged_health(self.phase, Health(
            inp.v_age, inp.d_age, inp.tel.heartbeat_age_s, err, waiting,
            self.planner.error is not None or not self.planner.alive, getattr(self.rig, "fault", None),
            self.interrupted, waiting_est, self._pilot_mode(inp.tel), link_age_s=inp.tel.link_age_s,
            outside_box_m=self._outside_box_m(inp.meas)))

    def _decide_in_failsafe(self, now: int, inp: "_Inputs") -> "Reference | None":
        """In a failsafe: its phase's step (gcs.phase.failsafe_step); the climb-away flies on the
        autopilot's own estimate once mocap is stale (``inp`` then holds it)."""
        s, tel = self.s, inp.tel
        pilot = self._pilot_mode(tel)
        if self.phase == Phase.CLIMB_AWAY and pilot is None and (inp.meas is None or inp.v_age > s.limits.mocap_stale_s):
            inp.meas = self._autopilot_measurement(tel, now)
            if inp.meas is not None and not self._on_autopilot_fix:
                self._on_autopilot_fix = True
                self.rec.event("failsafe", "mocap stale: climbing away on the autopilot's estimate",
                               t_mono_ns=now)
            inp.v_age = 0.0 if inp.meas is not None else math.inf
        handed = HANDED_MODES.get(self.phase, (None,))[0]
        step = failsafe_step(FailsafeInputs(self.phase, (now - self.phase_t_ns) * 1e-9,
                                            inp.meas is not None and inp.v_age <= s.limits.mocap_stale_s,
                                            self._mocap_fresh(now), handed is not None and self.link.in_mode(handed),
                                            tel.armed, pilot, self._climb_from, self._climb_to, self._yaw),
                             s.climb_away)
        return self._apply(step, now, inp.meas)

    def _command(self, now: int, t_deadline_ns: int, ref: Reference, inp: "_Inputs"):
        """The controller's step toward ``ref``, sent as the attitude target and logged; the
        setpoint, or None when it could not be sent (then a failsafe is taken)."""
        s, link, tel, meas = self.s, self.link, inp.tel, inp.meas
        # the time since the last step, not the nominal period: after a stall of this loop the
        # controller's reference model must be carried over the whole gap (controller.tracking._adapt)
        dt_s = 1.0 / s.loop.rate_hz if self._last_step_ns is None else (now - self._last_step_ns) * 1e-9
        self._last_step_ns = now
        self.ctrl, sp = controller_step(self.ctrl, ref, meas, dt_s,
                                        adapt=self.phase in (Phase.HOVER, Phase.EXECUTE, Phase.FOLLOW) and tel.armed
                                        and self._settle_ns is None,   # held down: not the model's error
                                        tilt_feedback=self._tilt_feedback(now))
        scale = 1.0
        if self._settle_ns is not None and self.phase in LANDING:
            scale = settle_thrust_scale((now - self._settle_ns) * 1e-9, s.touchdown.settle_s)
        thrust = sp.thrust_normalized * scale
        if self.phase == Phase.TOUCHDOWN or (self.phase == Phase.ARMING and not self._offboard_ok(tel)) \
                or (self.phase in (Phase.ARMING, Phase.TAKEOFF) and not tel.armed):
            thrust = 0.0 if self.phase == Phase.TOUCHDOWN else min(thrust, 0.0)
        q_ned, w_frd, _ = sp.to_ned_frd()
        rates = frames.flu_to_frd(sp.body_rate_cmd_radps) if s.rate_mode else w_frd
        if self.phase == Phase.TOUCHDOWN:
            rates = np.zeros(3)
        try:
            link.send_attitude_target(None if s.rate_mode else q_ned, rates, thrust, rate_mode=s.rate_mode,
                                      time_boot_ms=int((now - self.t_start_ns) * 1e-6))
        except ValueError as exc:   # never send NaN: fail safe instead
            self._failsafe(("tracking_error", f"controller output not finite ({exc})"), now)
            return None
        flying = self.phase in (Phase.TAKEOFF, Phase.HOVER, Phase.EXECUTE, Phase.FOLLOW, Phase.CLIMB_AWAY) and thrust > 0.0
        # the thrust sent (a settle scales it down), as the measurement's prediction's acceleration
        self._thrust_accel_mps2 = sp.thrust_n * scale / self.ctrl.config.mass_kg if flying else G_MPS2
        if flying and self.phase == Phase.HOVER and self._vpose is not None:
            # what a steady hover's thrust is beyond g e3 is the model's mass or thrust error and a
            # steady push: the prediction's trim (a heavier vehicle does not climb on the thrust it
            # needs, nor one in a wind drift on the tilt that holds it)
            self._hover_thrust_accel_mps2 = hover_thrust_accel(self._hover_thrust_accel_mps2, self._thrust_accel_mps2,
                                                               self._vpose.q_world_body, dt_s)
            self._trim = hover_trim(self._hover_thrust_accel_mps2)
        t_sent_ns = int(self.clock_ns())
        self.sent_ns.append((int(t_deadline_ns), t_sent_ns))
        self.rec.log("/setpoint", {"q_enu_flu": list(map(float, sp.q_world_body)),
                                   "body_rate_radps": list(map(float, sp.body_rate_cmd_radps if s.rate_mode
                                                               else sp.body_rate_radps)),
                                   "thrust_norm": float(thrust), "thrust_n": float(sp.thrust_n),
                                   "t_sched_ns": int(t_deadline_ns), "t_sent_ns": t_sent_ns,
                                   "failsafe": self.failsafe is not None}, t_mono_ns=now)
        self.rec.log("/controller", {"position_error_m": list(map(float, ref.position_m - meas.position_m)),
                                     "velocity_error_mps": list(map(float, ref.velocity_mps - meas.velocity_mps)),
                                     "adaptive_accel_mps2": list(map(float, sp.accel_adaptive_mps2)),
                                     # the MRAC adapts on this: its reference model's position less the vehicle's
                                     "model_error_m": model_error_m(self.ctrl),
                                     "phase": self.phase}, t_mono_ns=now)
        return sp

    def _send_odometry(self, k: int, now: int, inp: "_Inputs") -> None:
        """Every ``odometry_every`` ticks, the mocap measurement to the autopilot's estimator."""
        meas = inp.meas
        if meas is not None and k % self.s.loop.odometry_every == 0 and inp.v_age < self.s.limits.mocap_stale_s:
            try:
                # time_usec: us of the monotonic clock, as the preflight's
                self.link.send_odometry(int(now // 1000), frames.enu_to_ned(meas.position_m),
                                        frames.q_enu_flu_to_q_ned_frd(meas.q_world_body),
                                        frames.enu_to_ned(meas.velocity_mps))
            except ValueError:
                pass

    def _log_frame_pose(self, topic: str, snap, pose) -> None:
        """``pose`` on ``topic`` at its exposure instant, unless its frame is logged already."""
        if pose is None or pose.server_time_s <= self._logged_frame_s.get(topic, -math.inf):
            return
        t_ns = snap.exposure_ns(pose)
        if t_ns is None:
            return
        self._logged_frame_s[topic] = pose.server_time_s
        self.rec.log_pose(topic, pose.p_world_m, pose.q_world_body, t_mono_ns=t_ns)

    def _offboard_ok(self, tel) -> bool:
        ok = self.link.in_mode("offboard")
        if ok:
            self._offboard_seen = True
        return ok

    def _outside_box_m(self, meas) -> float:
        """How far the vehicle is outside the flight box while it flies (0 on the ground, or no box)."""
        if self.box is None or meas is None or self.phase not in FLYING:
            return 0.0
        return self.box.outside_m(meas.position_m)

    def _mocap_fresh(self, now_ns) -> bool:
        st = self.mocap.snapshot().body(self.s.vehicle_body)
        return st is not None and st.age_s(now_ns) <= self.s.limits.mocap_stale_s

    def _pilot_mode(self, tel) -> str | None:
        """The vehicle's mode if it left OFFBOARD without the ground station asking (the safety
        pilot's switch, RC override, the autopilot's own failsafe): None while it is ours."""
        if not self._offboard_seen or self.phase in (Phase.TOUCHDOWN, Phase.DONE):
            return None
        if self.link.in_mode("offboard"):
            return None
        if (self.phase == Phase.LAND_MODE and self.link.in_mode("land")) or \
                (self.phase == Phase.HOLD_MODE and self.link.in_mode("hold")):
            return None
        return tel.mode or "an unknown mode"

    def _reference(self, now, meas, deck, tel, contact: DeckContact | None) -> Reference | None:
        """The phase machine: what to track this tick (None: send nothing). ``contact``: the
        vehicle against the deck this tick (frame_contact), None without both poses."""
        s = self.s
        t_phase = (now - self.phase_t_ns) * 1e-9
        if meas is None:
            return None
        step = STEPS.get(self.phase)
        if step is not None:
            return self._apply(step(self._phase_inputs(t_phase, meas, tel), s.phases), now, meas)
        if self.phase in LANDING:
            return self._landing(now, meas, deck, contact)
        return None

    def _landing(self, now: int, meas, deck, contact: DeckContact | None) -> Reference | None:
        """The execute and follow phases: the contacts and the settle kept here, the decision in
        gcs.phase.landing_step, the reference built from the plan or the deck's estimate."""
        s = self.s
        td = None
        if deck is not None:
            self._contacts.append((now * 1e-9, contact))
            td = self._resting(s.touchdown.rest_s)
            self._settle_check(now, contact)
        plan = self._active
        t_plan = None if plan is None else (now - plan.t0_ns) * 1e-9
        step = landing_step(LandingInputs(self.phase, t_plan, 0.0 if plan is None else plan.traj.t_f_s,
                                          None if deck is None else contact.height_m, self._h_td, self._follow_h0,
                                          self._settle_ns is not None, td is not None), s.descent)
        self._follow_h0 = step.follow_h0_m
        if step.next_phase == Phase.TOUCHDOWN:
            self._record_touchdown(td, now)
        if step.next_phase is not None:
            self._enter(step.next_phase, now, step.text)
        if step.failsafe is not None:
            self._failsafe(step.failsafe, now)
        if step.track == Track.HERE:
            return Reference.hold(meas.position_m, self._yaw)
        if step.track == Track.START:
            return Reference.hold(np.asarray(self.sc.start.position_m, float), self._yaw)
        if step.track == Track.PLAN:
            ref = plan.sampler.reference(t_plan, rate_lead_s=s.descent.rate_lead_s)
            if step.press:
                ref = press_into_deck(ref, plan.deck_normal_world, plan.traj.t_f_s - t_plan, s.descent.press_depth_m,
                                      align_rad=self._press_align_rad)
            self._plan_state = (now, plan)
            return ref
        if step.track == Track.FOLLOW:
            return self._deck_follow(now, step.follow_height_m, match_attitude=step.match_attitude, deck=deck)
        return None

    def _record_touchdown(self, td, now: int) -> None:
        c, vn = td.contact, td.approach_speed_mps
        self.touchdown = {"t_s": self._t(int(td.t_contact_s * 1e9)), "position_error_m": c.lateral_m,
                          "relative_velocity_mps": vn,
                          "attitude_error_deg": math.degrees(c.attitude_error_rad), "height_m": c.height_m}
        self.rec.event("touchdown", f"touchdown {c.lateral_m * 100:.1f} cm from the centre at "
                       f"{vn:+.2f} m/s, attitude {math.degrees(c.attitude_error_rad):.1f} deg",
                       t_mono_ns=now, **{k: v for k, v in self.touchdown.items() if k != "t_s"})

    def _phase_inputs(self, t_phase: float, meas, tel) -> PhaseInputs:
        if self._ground_p is None:
            self._ground_p = meas.position_m.copy()
        return PhaseInputs(t_phase, meas.position_m, self._yaw, self._offboard_ok(tel), tel.armed,
                           ground_m=self._ground_p, climb_from_m=self._climb_from,
                           start_m=np.asarray(self.sc.start.position_m, float),
                           plan_waiting=self._pending is not None, plan_taken_over=self._active is not None)

    def _request_mode(self, mode: str, confirmation: int) -> None:
        try:
            self.link.request_mode(mode, confirmation=confirmation)
        except Exception:  # noqa: BLE001 - in a failsafe the link may be the thing that failed
            pass

    def _apply(self, step: PhaseStep, now: int, meas) -> Reference | None:
        """Carry out a phase's step (gcs.phase): its commands, its phase, the positions kept."""
        for what in step.asks:
            self._ask(what, now, self._commands[what])
        if step.drop_plan:
            self._active = None
        if step.landed:
            self.outcome = "landed"
        if step.released is not None:
            self.rec.event("failsafe", f"pilot_takeover: the vehicle left for {step.released} in "
                                       f"{self.phase}: the pilot has it", t_mono_ns=now, cause="pilot_takeover",
                           action="release")
        nxt = step.next_phase
        if nxt == Phase.EXECUTE:
            # from the hover: the phase begins at the plan's start, its events at the hand-over
            self.phase, self.phase_t_ns = Phase.EXECUTE, self._pending.t0_ns
            self._start_logged = False
        elif nxt is not None:
            if nxt == Phase.TAKEOFF:
                self._climb_from = meas.position_m.copy()
            self._enter(nxt, now, step.text)
            if nxt == Phase.HOVER:
                self._hover_since_ns = now
        return step.reference

    def _tilt_feedback(self, now: int) -> float:
        """The share of the feedback that may tilt the thrust off the plan's attitude: none at the
        plan's t_f, where that attitude is the deck's (controller.tracking.touchdown_tilt_feedback)."""
        plan = self._active
        if self.phase not in LANDING or plan is None:
            return 1.0
        return touchdown_tilt_feedback(plan.traj.t_f_s - (now - plan.t0_ns) * 1e-9, self.s.descent.tilt_align_s)

    def _predicted_deck_normal(self, t_ns: int) -> np.ndarray:
        est = self._estimate
        if est is None:
            return np.array([0.0, 0.0, 1.0])
        st = platform_state(est.motion, t_ns * 1e-9 - est.t0_s)
        return frames.euler_to_matrix(st.euler_rad)[:, 2]

    def _resting(self, rest_s: float):
        """resting_touchdown over the recent contacts, at rest for ``rest_s``."""
        s = self.s
        return resting_touchdown([x[0] for x in self._contacts], [x[1] for x in self._contacts],
                                 gear_height_m=self._h_td, band_m=s.touchdown.band_m, still_mps=s.touchdown.still_mps,
                                 rest_s=rest_s, approach_s=s.touchdown.approach_s, deck_half_size_m=s.touchdown.deck_half_size_m,
                                 contact_m=s.touchdown.contact_m)

    def _settle_check(self, now: int, c: DeckContact) -> None:
        """Start the thrust's ramp to zero once the vehicle is on the deck (settle_*), undo it when
        the vehicle is seen off it again."""
        s = self.s
        if self._settle_ns is None:
            if self._resting(s.touchdown.settle_detect_s) is not None:
                self._settle_ns = now
                self.rec.event("settle", f"on the deck ({(c.height_m - self._h_td) * 1000:.1f} mm, "
                               f"{c.lateral_m * 100:.1f} cm from the centre): thrust to zero over {s.touchdown.settle_s:g} s",
                               t_mono_ns=now)
        elif c.height_m - self._h_td > s.touchdown.band_m + s.touchdown.settle_lost_m or c.lateral_m > s.touchdown.deck_half_size_m:
            self._settle_ns = None
            self.rec.event("settle", f"off the deck again ({(c.height_m - self._h_td) * 100:.1f} cm above, "
                           f"{c.lateral_m * 100:.1f} cm from the centre): thrust back", t_mono_ns=now)

    def _deck_follow(self, now, height_m: float, match_attitude: bool = False, deck=None) -> Reference:
        """The descent onto the deck: its pose from mocap when given (the estimate's heave can be
        millimetres off, enough to hold the vehicle above the deck), its velocity, acceleration and
        rates from the estimate."""
        est = self._estimate
        st = platform_state(est.motion, now * 1e-9 - est.t0_s)
        p, R = st.position_m, frames.euler_to_matrix(st.euler_rad)
        if deck is not None:
            # the deck of the vehicle's frame, carried to the instant its measurement is carried to
            p, q = deck_carried(deck.p_world_m, deck.q_world_body, self._deck_velocity(deck), st.body_rate_radps,
                                self._vpose.server_time_s - deck.server_time_s + self._meas_ahead_s)
            R = frames.quat_to_matrix(q)
        return descent_reference(p, st.velocity_mps, st.acceleration_mps2, R, st.body_rate_radps, self._yaw,
                                 height_m, self.s.descent.descent_mps, match_attitude=match_attitude)

    # ------------------------------------------------------------ failsafes
    def _failsafe(self, fs: tuple[str, str], now: int):
        if self.failsafe is not None:
            return
        cause, reason = fs
        action = ACTIONS[cause]
        self.failsafe, self.failsafe_t_ns = (cause, reason), now
        self.rec.event("failsafe", f"{cause}: {reason} -> {action}", t_mono_ns=now, cause=cause, action=action)
        self.outcome = f"aborted: {cause} ({reason})"
        if self.rig is not None and cause != "rig_fault":     # a faulted rig has quick-stopped already
            self.rig.level(f"failsafe {cause}")
        frame = self.mocap.snapshot()
        snap = frame.body(self.s.vehicle_body)
        p = np.asarray(snap.last_tracked.p_world_m, float) if snap is not None and snap.last_tracked else None
        if cause == "mocap_stale":      # mocap's last pose is stale: start from the autopilot's estimate
            est = self._autopilot_measurement(self.link.telemetry, now)
            p = None if est is None else est.position_m
        if action == "climb_away" and p is not None and self.link.telemetry.armed:
            self._climb_from = p
            deck, _ = self._deck(frame, now)
            deck_p = None if deck is None else deck.p_world_m
            # right above the deck centre: back towards the start
            self._climb_to = climb_away_target(
                p, self.s.climb_away.up_m, deck_p, self.s.touchdown.deck_half_size_m * math.sqrt(2.0) + self.s.climb_away.deck_clear_m,
                away_dir=np.asarray(self.sc.start.position_m, float) - p)
            if self.box is not None:     # up and away, but never out of the lab's volume
                self._climb_to = np.asarray(self.box.clamp(self._climb_to), float)
            self._enter(Phase.CLIMB_AWAY, now, f"failsafe: climbing {self.s.climb_away.up_m:g} m away, then LAND")
        elif action == "climb_away" and cause == "mocap_stale":
            self._apply(hand_to_autopilot(False, "mocap stale and no fresh estimate from the autopilot"), now, None)
        elif action in ("land", "climb_away"):
            self._apply(hand_to_autopilot(True, ""), now, None)
        elif action == "release":
            self._enter(Phase.DONE, now, f"the pilot has the vehicle ({self.link.telemetry.mode}): streaming stopped, "
                                     "no mode asked")
        else:
            self._enter(Phase.DONE, now, "failsafe: streaming stopped, the autopilot's own failsafe takes over")

    def _ask(self, what: str, now: int, send) -> None:
        """``send(confirmation)`` now if ``what`` was never asked or last asked COMMAND_RETRY_S ago:
        a command goes once, and again while the autopilot does not show it done (MAVLink's
        confirmation counts the retries)."""
        last, n = self._asked.get(what, (None, -1))
        if last is None or now - last >= int(COMMAND_RETRY_S * 1e9):
            self._asked[what] = (now, n + 1)
            send(n + 1)

    # ------------------------------------------------------------ plans
    def _accept(self, ans: PlanAnswer, record: dict | None, now: int):
        self.last_solve_s = ans.solve_time_s
        kind, share = self._req_meta.pop(ans.id, ("replan", None))
        if ans.solved:
            self._solve_times[kind].append(ans.solve_time_s)
            self._last_solved_id = ans.id     # the planner warm-starts from this one's solution
        without = ans.solved and not ans.deck_clearance and self._approach is not None \
            and self._approach.clearance_radius_m is not None
        self.rec.event("replan", f"plan {ans.id}: {ans.status} in {ans.solve_time_s:.3f} s"
                       + (" (warm)" if ans.warm else "") + (" without the rotor clearance" if without else ""),
                       t_mono_ns=now, solve_time_s=ans.solve_time_s, status=ans.status, plan=ans.id,
                       deck_clearance=ans.deck_clearance, iterations=ans.iterations, measured_s=ans.measured_s)
        if not ans.solved:
            self.replans_failed += 1
            return
        if ans.t0_mono_ns <= now:
            self.replans_late += 1
            self.rec.event("replan", f"plan {ans.id} arrived {(now - ans.t0_mono_ns) * 1e-3:.0f} us after its start: dropped",
                           t_mono_ns=now, status="late", plan=ans.id)
            return
        if self.phase not in (Phase.HOVER, Phase.EXECUTE):
            return
        pulled = ans.id in self._pull_ids
        self._pull_ids.discard(ans.id)
        if pulled and self._pending is not None and self._pending.answer.deck_clearance and not ans.deck_clearance:
            # an earlier start is worth less than the rotors' clearance the waiting plan keeps
            self.rec.event("replan", f"plan {ans.id} is without the rotor clearance plan {self._pending.answer.id} "
                           "keeps: the waiting plan stays", t_mono_ns=now, status="kept_waiting", plan=ans.id)
            return
        approach_t0 = None
        if self._approach is not None:
            n = len(ans.trajectory.t_s)
            k0 = approach_first_sample(n, self._approach if share is None else replace(self._approach, share=share))
            approach_t0 = ans.t0_mono_ns + int(float(ans.trajectory.t_s[min(k0, n - 1)]) * 1e9)
        plan = _Plan(ans.trajectory, ans.t0_mono_ns, TrajectorySampler(ans.trajectory), ans,
                     self._predicted_deck_normal(ans.t0_mono_ns + int(ans.trajectory.t_f_s * 1e9)), approach_t0)
        self._pending = plan
        self.plans_accepted += 1
        if record is not None:
            self.rec.log("/plan", record, t_mono_ns=now)

    def supervise(self):
        """Supervisor thread: deck estimate and plan requests, until the flight stops."""
        s = self.s
        with timebase.participant("flight-supervisor"):   # first: the estimator process starts at this instant
            estimator = EstimatorWorker(EstimatorConfig(negligible_position_m=s.estimate.negligible_position_m,
                                                        negligible_angle_rad=s.estimate.negligible_angle_rad)).start()
            try:
                self._supervise(estimator)
            except Exception as exc:   # noqa: BLE001 - without plans or estimates the loop must fail safe
                import traceback
                self.rec.event("error", "flight supervisor: " + "".join(traceback.format_exception_only(exc)).strip(),
                               detail=traceback.format_exc())
                self._thread_error = self._thread_error or f"flight supervisor: {type(exc).__name__}: {exc}"
            finally:
                estimator.close()

    def _supervise(self, estimator):
        s = self.s
        last_est = last_req = -math.inf
        # every 50 ms, 2.5 ms off the loop's 10 ms grid: what it hands the loop (plans) is there at
        # the loop's next tick, never raced within one instant (timebase.Ticker)
        ticker = timebase.Ticker(SUPERVISOR_PERIOD_S, phase_s=SUPERVISOR_PHASE_S)
        while not self.stop_event.is_set():
            ticker.wait()
            if self.stop_event.is_set():
                break
            now = self.clock_ns()
            ts = now * 1e-9
            self._take_answers()
            if not self._estimator_alive(estimator, now):
                continue
            self._take_estimate(estimator.poll(), now)
            # before the landing only (and while the hover holds for the plan's start): during the
            # landing the CPU belongs to the loop, the replans and (in a dry run) the emulators
            waiting = self.phase == Phase.EXECUTE and self._active is None
            if (ts - last_est >= s.estimate.every_s and not estimator.busy
                    and (self.phase in (Phase.ARMING, Phase.TAKEOFF, Phase.HOVER) or waiting)):
                last_est = ts
                self._submit_fit(estimator, ts)
            if self._planner_stuck(now):
                continue
            ask = next_request(s.requests, self._request_state(now, last_req))
            if ask is not None:
                self._send_ask(ask)
                last_req = ts

    def _take_answers(self) -> None:
        """The planner's answers, with their plan records, handed to the loop."""
        for ans in self.planner.poll():
            record = None
            if ans.solved:   # built here, not in the loop (lists of N x 3 numbers)
                v = self._plan_vehicle
                record = plan_record(ans.trajectory, ans.t0_mono_ns, solve_time_s=ans.solve_time_s,
                                     plan_id=ans.id,
                                     bounds={"thrust_n": [v.thrust_min_n, v.thrust_max_n],
                                             "body_rate_limit_radps": list(v.body_rate_limit_radps or ()) or None,
                                             "euler_limit_rad": list(v.euler_limit_rad)})
            self._incoming.append((ans, record))

    def _estimator_alive(self, estimator, now: int) -> bool:
        """False after restarting a dead estimator process (it would leave the hover without an
        estimate until its timeout)."""
        if estimator.alive:
            return True
        self.rec.event("estimator_restart", "the deck-motion estimator process died: restarted", t_mono_ns=now)
        estimator.restart()
        return False

    def _take_estimate(self, got, now: int) -> None:
        """The estimator's answer (a MotionEstimate, a NotEnoughData or an error; None: nothing new)."""
        if got is None:
            return
        if isinstance(got, MotionEstimate):
            first = self._estimate is None
            self._estimate = got
            self._estimate_text = f"{got.window_s:.1f} s window, {got.n_samples} poses"
            if first:
                self.rec.event("estimate", "deck motion estimated: " + self._estimate_text, t_mono_ns=now,
                               motion=_motion_dict(got.motion))
        elif self._estimate is None:
            self._estimate_text = got.reason if isinstance(got, NotEnoughData) else f"estimator: {got}"

    def _submit_fit(self, estimator, ts: float) -> None:
        """The deck's recent mocap poses to the estimator: the window after the rig's fade-in, without
        the rig's stalls and catch-ups (they are not the motion that follows)."""
        s = self.s
        window = s.estimate.window_s
        since = getattr(self.rig, "moving_since_ns", None)
        if since is not None:
            window = min(window, max(0.0, ts - since * 1e-9 - s.estimate.rig_fade_s))
        h = self.mocap.history(s.deck_body, window_s=window)
        dist = getattr(self.rig, "disturbed_ns", None)
        if dist is not None:
            self._rig_disturbed[dist[0] * 1e-9] = None if dist[1] is None else dist[1] * 1e-9
        if self._rig_disturbed and len(h.t_s):
            keep = outside_rig_disturbances(h.t_s, self._rig_disturbed.items(), ts)
            h = replace(h, t_s=h.t_s[keep], p_world_m=h.p_world_m[keep], q_world_body=h.q_world_body[keep])
        if len(h.t_s) >= 10:
            estimator.submit(h.t_s, h.p_world_m, h.q_world_body)

    def _planner_stuck(self, now: int) -> bool:
        """Restart a planner stuck inside one IPOPT iteration, where its time bound is not looked at."""
        busy = self.planner.busy_s()
        if busy <= self.s.requests.planner_stuck_s:
            return False
        self.rec.event("planner_restart", f"a solve has run {busy:.1f} s (limit {self.s.requests.planner_stuck_s:g} s): "
                       "planner process restarted", t_mono_ns=now)
        self.replans_failed += 1
        self.planner.restart()
        return True

    def _request_state(self, now: int, last_req: float) -> RequestState:
        """What the plan-request policy reads (gcs.plan_policy), from the flight's state."""
        def held(plan):
            return None if plan is None else HeldPlan(plan.t0_ns, plan.traj.t_f_s)
        est = self._estimate
        return RequestState(Phase(self.phase), now, last_req, None if est is None else est.window_s,
                            est is not self._requested_with, self.planner.in_flight > 0 or bool(self._incoming),
                            self._active is not None, held(self._pending),
                            held(None if self._plan_state is None else self._plan_state[1]),
                            *(tuple(self._solve_times[k]) for k in ("cold", "refresh", "replan")))

    def _send_ask(self, ask: Ask) -> None:
        """The request the policy asked for: from the hover's start, or a replan from the plan's state."""
        hover = StartState(tuple(self.sc.start.position_m), (0.0, 0.0, 0.0), (0.0, 0.0, self._yaw))
        if ask.kind == RequestKind.COLD:
            # cold: a plan for another deck phase is a worse start than the guess (a warm start
            # from it can run into the time bound where a cold solve takes a fraction of it)
            self._request(hover, ask.t0_ns, warm=False, kind="cold")
        elif ask.kind == RequestKind.PULL_IN:
            # the waiting plan stays in hand: this one replaces it only if solved before its start
            self._pull_ids.add(self._req_id + 1)
            self._request(hover, ask.t0_ns, warm=False, kind="cold")
        elif ask.kind == RequestKind.REFRESH:
            # warm only from the waiting plan's own solution (not an earlier-start one dropped since)
            self._request(hover, ask.t0_ns, warm=self._last_solved_id == self._pending.answer.id, kind="refresh")
        else:
            plan = self._pending if ask.on_pending else self._plan_state[1]
            tr = plan.traj
            self._request(start_on_plan(plan.sampler, ask.t_plan_s), ask.t0_ns,
                          warm=self._last_solved_id == plan.answer.id,   # its multipliers match the guess
                          approach_share=replan_approach_share(plan.t0_ns, tr.t_f_s, plan.approach_t0_ns,
                                                               ask.t0_ns, self._approach),
                          guess=tail_guess(tr.position_m, tr.velocity_mps, tr.acceleration_mps2,
                                           tr.euler_rad[:, 2], tr.t_s, ask.t_plan_s, len(tr.t_s)))

    def _request(self, start: StartState, t0_ns: int, warm: bool = True, kind: str = "replan",
                 approach_share: float | None = None, guess=None):
        est = self._estimate
        self._requested_with = est
        self._req_meta[self._req_id + 1] = (kind, approach_share)
        motion = fit_to_structure(est.motion_from(t0_ns * 1e-9))
        if kind == "replan" and self.s.estimate.replan_offset_s > 0.0:
            # while the landing flies: the prediction moved to where mocap sees the deck now
            h = self.mocap.history(self.s.deck_body, window_s=self.s.estimate.replan_offset_s)
            if len(h.t_s):
                eul = np.array([frames.quat_to_euler(q) for q in h.q_world_body])
                motion = with_offsets_at(motion, np.asarray(h.t_s) - t0_ns * 1e-9, h.p_world_m, eul)
        self._req_id += 1
        req = PlanRequest(self._req_id, start, motion, int(t0_ns), warm=warm, approach_share=approach_share,
                          guess=guess)
        now = self.clock_ns()
        if self._waiting_since_ns is None:
            self._waiting_since_ns = now
        self.rec.event("plan_request", f"plan {req.id} asked, to start in {(t0_ns - now) * 1e-9:.2f} s",
                       t_mono_ns=now, plan=req.id, t0_mono_ns=int(t0_ns))
        self.planner.submit(req)

    # ------------------------------------------------------------ status
    def _publish(self, now, tel, meas, contact, err, sp, v_age, d_age):
        h = contact.height_m if contact is not None else math.nan
        nxt = NEXT_EVENT.get(self.phase, "")
        if self.phase == Phase.EXECUTE and self._active is not None:
            left = self._active.traj.t_f_s - (now - self._active.t0_ns) * 1e-9
            nxt = f"touchdown in {max(left, 0.0):.2f} s"
        self.status = FlightStatus(
            self._t(now), self.phase, tel.mode, tel.armed,
            tuple(meas.position_m) if meas is not None else (math.nan,) * 3,
            tuple(meas.velocity_mps) if meas is not None else (math.nan,) * 3,
            h, err if err is not None else math.nan, sp.thrust_normalized if sp is not None else 0.0,
            self.plans_accepted, self.replans_late, self.replans_failed, self.last_solve_s, self._estimate_text, nxt,
            None if self.failsafe is None else f"{self.failsafe[0]}: {self.failsafe[1]}",
            v_age, d_age, tel.heartbeat_age_s,
            self.status.ticks + 1)

    # ------------------------------------------------------------ running
    def run(self) -> "Flight":
        """Run the loop and the supervisor until done (blocks). Ctrl-C: :meth:`interrupt` from the caller."""
        from gcs.loop import realtime_priority, run_deadline_loop
        # in lockstep: on the clock before the supervisor starts, so that it starts at this instant
        timebase.enroll("flight-loop")
        self.t_start_ns = self.clock_ns()
        self.phase_t_ns = self.t_start_ns
        self.rec.event("phase", "streaming setpoints; OFFBOARD, arming", phase=Phase.ARMING)
        sup = threading.Thread(target=self.supervise, name="flight-supervisor", daemon=True)
        timebase.start(sup)
        lockstep = timebase.clock().lockstep and self.clock_ns is timebase.monotonic_ns
        # after the supervisor has started: a thread (and the estimator process it starts) made
        # from a SCHED_FIFO thread would inherit it, and an estimator fit at real-time priority
        # stopped every other process on its core for 0.2-0.27 s
        _, how = realtime_priority(self.s.loop.rt_priority)
        self.rec.event("loop", f"setpoint loop thread: {how}")
        deadline = self.t_start_ns + int(self.s.max_flight_s * 1e9)

        def tick(k, t_deadline_ns, t_start_ns):
            if t_start_ns > deadline and self.failsafe is None and self.phase not in (Phase.DONE, Phase.TOUCHDOWN):
                self._failsafe(("planner_late", f"flight longer than {self.s.max_flight_s:g} s"), t_start_ns)
            if self._thread_error is not None and self.failsafe is None and self.phase != Phase.DONE:
                # the supervisor died (no more plans, replans or deck estimates), or fly()'s thread
                # failed (it will close what the loop flies with): land
                self._failsafe(("internal_error", self._thread_error), t_start_ns)
            try:
                return self.tick(k, t_deadline_ns, t_start_ns)
            except Exception as exc:   # noqa: BLE001 - a bug must not leave the vehicle on a dead stream
                import traceback
                self.rec.event("error", "flight loop: " + "".join(traceback.format_exception_only(exc)).strip(),
                               detail=traceback.format_exc())
                if self.failsafe is None:
                    self._failsafe(("internal_error", f"{type(exc).__name__}: {exc}"), t_start_ns)
                    return True
                return False
        try:
            with timebase.participant("flight-loop"):
                self.loop_record = run_deadline_loop(
                    tick, 1.0 / self.s.loop.rate_hz, clock_ns=self.clock_ns, should_stop=self.stop_event.is_set,
                    max_ticks=int((self.s.max_flight_s + 30.0) * self.s.loop.rate_hz),
                    sleep_until_ns=timebase.sleep_until_ns if lockstep else None)
        finally:
            # stamped when the loop ended: joining the supervisor takes wall time, which a lockstep
            # clock no participant holds turns into any simulated time
            t_end_ns = self.clock_ns()
            self.stop_event.set()
            timebase.join(sup, 2.0)
        if self.outcome is None:
            self.outcome = "aborted: stopped"
        self.rec.event("outcome", self.outcome, t_mono_ns=t_end_ns)
        return self

    def interrupt(self):
        """Ctrl-C: the next tick takes the interrupt failsafe (LAND); the loop then ends."""
        self.interrupted = True

    def caller_failed(self, exc: BaseException) -> None:
        """The caller's thread raised ``exc``: the next tick takes the internal_error failsafe (LAND)."""
        self._thread_error = self._thread_error or f"ground station: {type(exc).__name__}: {exc}"


def _motion_dict(m: PlatformMotion) -> dict:
    return {"position_m": list(m.position_m), "euler_rad": list(m.euler_rad),
            **{d: [[t.amplitude, t.omega_radps, t.phase_rad] for t in m.terms(d)] for d in PLATFORM_DOFS}}


def planning_problem(scenario: Scenario, settings: FlightSettings) -> Scenario:
    """The problem the flight's planner solves: the scenario made flyable (planner.flyable)."""
    return flyable(scenario, settings.envelope)


def start_planner(scenario: Scenario, settings: FlightSettings, timeout_s: float = 120.0) -> PlannerWorker:
    prob = planning_problem(scenario, settings)
    w = PlannerWorker(prob.vehicle, settings.segments, structure_template(), len(prob.obstacles),
                      prob.planner.approach, solve_hold_s=settings.planner_solve_hold_s).start()
    return w
