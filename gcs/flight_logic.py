"""The flight's decisions as pure functions: failsafes, touchdown, take-off reference, velocity from mocap.

No clocks, sockets or threads here: :mod:`gcs.flight` calls these each tick with what it measured.
World frame ENU (z up), body FLU, quaternions w first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from controller.tracking import Reference, TrajectorySampler
from frames import quat_multiply, quat_to_matrix, rotvec_to_quat
from planner.scenario import Approach, StartState

# What each failsafe does (docs/gcs.md "Failsafes"). "land": ask the autopilot for its LAND mode and stop
# streaming; "climb_away": abort the landing, fly to climb_away_m above where the vehicle is, and
# clear of the deck (climb_away_target), on mocap or, mocap stale, on the autopilot's own estimate,
# then LAND with a mocap fix or Hold without one (never LAND blind); "stop": stop streaming and leave the vehicle to its
# own offboard-loss failsafe (the link itself is gone); "release": the safety pilot took the vehicle
# (a mode the ground station did not ask for): stop streaming and ask for nothing, at once.
ACTIONS = {
    "pilot_takeover": "release",
    "mocap_stale": "climb_away",
    "heartbeat_lost": "stop",
    "planner_failed": "climb_away",
    "planner_late": "climb_away",
    "tracking_error": "climb_away",
    "rig_fault": "climb_away",
    "left_box": "climb_away",
    "interrupted": "land",
    "internal_error": "land",
}


@dataclass(frozen=True)
class FailsafeLimits:
    mocap_stale_s: float = 0.2          # vehicle or deck pose older than this (DESIGN: PX4 wants 30-50 Hz)
    heartbeat_timeout_s: float = 1.5    # 1 Hz heartbeats: one lost is normal, 1.5 s is not
    # nothing at all from the vehicle (attitude at 100 Hz, HEARTBEAT at 5 Hz): the link is gone, seen
    # inside PX4's own COM_OF_LOSS_T (the preflight wants 0.6-1 s) so the deck is stopped first
    link_timeout_s: float = 0.5
    tracking_error_max_m: float = 0.35  # |p* - p| while executing a plan
    first_plan_timeout_s: float = 30.0  # from asking for the first plan to having one in hand
    estimate_timeout_s: float = 60.0    # hovering without a deck-motion estimate (the deck still, or too slow)
    # the vehicle this far outside the scenario's [flight_box] (its references never are: they are
    # clamped to it); a margin for the tracking error of a reference held at the box's face
    box_margin_m: float = 0.1


@dataclass(frozen=True)
class Health:
    """What the loop knows this tick (ages in s; inf when never seen)."""

    vehicle_pose_age_s: float
    deck_pose_age_s: float
    heartbeat_age_s: float
    tracking_error_m: float | None     # None when no plan is being tracked
    waiting_for_plan_s: float | None   # None unless waiting for the first plan
    planner_failed: bool = False       # the planner process died or refused every start
    rig_fault: str | None = None
    interrupted: bool = False
    waiting_for_estimate_s: float | None = None   # None unless hovering without a deck estimate
    pilot_mode: str | None = None      # the mode the vehicle is in when someone else left OFFBOARD
    link_age_s: float = 0.0            # since the newest message of any kind from the vehicle
    outside_box_m: float = 0.0         # how far the vehicle is outside the flight box (0: inside, or no box)


def failsafe_cause(h: Health, lim: FailsafeLimits) -> tuple[str, str] | None:
    """(cause, one-line reason) of the first failsafe that applies, in order of severity. The
    pilot comes first: whatever else is wrong, the ground station must not fight them."""
    if h.pilot_mode is not None:
        return "pilot_takeover", f"the vehicle left OFFBOARD for {h.pilot_mode} without being asked: the pilot has it"
    if h.interrupted:
        return "interrupted", "operator interrupt (Ctrl-C)"
    if h.link_age_s > lim.link_timeout_s:
        return "heartbeat_lost", f"nothing from the vehicle for {h.link_age_s:.2f} s (limit {lim.link_timeout_s:g} s)"
    if h.heartbeat_age_s > lim.heartbeat_timeout_s:
        return "heartbeat_lost", f"no HEARTBEAT for {h.heartbeat_age_s:.2f} s (limit {lim.heartbeat_timeout_s:g} s)"
    worst = max(h.vehicle_pose_age_s, h.deck_pose_age_s)
    if worst > lim.mocap_stale_s:
        which = "vehicle" if h.vehicle_pose_age_s >= h.deck_pose_age_s else "deck"
        return "mocap_stale", f"{which} pose {worst:.3f} s old (limit {lim.mocap_stale_s:g} s)"
    if h.outside_box_m > lim.box_margin_m:
        return "left_box", (f"the vehicle is {h.outside_box_m:.2f} m outside the flight box "
                            f"(limit {lim.box_margin_m:g} m)")
    if h.rig_fault is not None:
        return "rig_fault", f"rig fault: {h.rig_fault}"
    if h.planner_failed:
        return "planner_failed", "the planner failed"
    if h.waiting_for_plan_s is not None and h.waiting_for_plan_s > lim.first_plan_timeout_s:
        return "planner_late", f"no plan after {h.waiting_for_plan_s:.1f} s (limit {lim.first_plan_timeout_s:g} s)"
    if h.waiting_for_estimate_s is not None and h.waiting_for_estimate_s > lim.estimate_timeout_s:
        return "planner_late", (f"no deck-motion estimate after {h.waiting_for_estimate_s:.1f} s of hover "
                                f"(limit {lim.estimate_timeout_s:g} s)")
    if h.tracking_error_m is not None and h.tracking_error_m > lim.tracking_error_max_m:
        return "tracking_error", f"tracking error {h.tracking_error_m:.3f} m (limit {lim.tracking_error_max_m:g} m)"
    return None


def clamp_reference(ref: Reference, box) -> Reference:
    """``ref`` with its position inside ``box`` (planner.scenario.FlightBox): on an axis where the
    position was clamped, the reference's velocity and acceleration along it are zero, so the
    controller brings the vehicle to rest at the box's face instead of pushing through it."""
    p = np.asarray(ref.position_m, float)
    q = np.asarray(box.clamp(p), float)
    held = q != p
    if not held.any():
        return ref
    v, a = np.array(ref.velocity_mps, float), np.array(ref.acceleration_mps2, float)
    v[held], a[held] = 0.0, 0.0
    return replace(ref, position_m=q, velocity_mps=v, acceleration_mps2=a)


def min_jerk_reference(t_s: float, p0_m, p1_m, duration_s: float, yaw_rad: float = 0.0) -> Reference:
    """Minimum-jerk move from p0 to p1 (world ENU) over duration_s, held at p1 afterwards."""
    p0, p1 = np.asarray(p0_m, float), np.asarray(p1_m, float)
    s = min(max(t_s / duration_s, 0.0), 1.0)
    pos = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    vel = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / duration_s
    acc = (60 * s - 180 * s ** 2 + 120 * s ** 3) / duration_s ** 2
    d = p1 - p0
    return Reference(p0 + pos * d, vel * d, acc * d, yaw_rad, np.zeros(3))


def climb_away_target(p_from_m, up_m: float, deck_p_m=None, clear_radius_m: float = 0.0, away_dir=None) -> np.ndarray:
    """Where a failsafe's climb-away goes (world ENU, m): ``up_m`` above ``p_from_m`` and, when the
    vehicle is within ``clear_radius_m`` of the deck centre ``deck_p_m`` horizontally, out to that
    radius, straight away from the centre (or along ``away_dir`` when right above it; none given:
    +x). The autopilot's LAND comes straight down from there: from above the deck it came down on
    the moving deck at 0.67 m/s (a tracking-error abort 0.8 s before t_f)."""
    top = np.asarray(p_from_m, float) + np.array([0.0, 0.0, float(up_m)])
    if deck_p_m is None or not clear_radius_m > 0.0:
        return top
    rel = top[:2] - np.asarray(deck_p_m, float)[:2]
    r = float(np.hypot(*rel))
    if r >= clear_radius_m:
        return top
    if r <= 1e-3:   # right above the centre: the direction given, else +x
        rel = np.array([1.0, 0.0]) if away_dir is None else np.asarray(away_dir, float)[:2]
        r = float(np.hypot(*rel))
        rel, r = (rel, r) if r > 1e-9 else (np.array([1.0, 0.0]), 1.0)
    u = rel / r
    top[:2] = np.asarray(deck_p_m, float)[:2] + clear_radius_m * u
    return top


def velocity_from_poses(t_s, p_world_m, window_s: float = 0.05) -> np.ndarray:
    """Velocity (m/s, world) as the least-squares slope of the positions in the last window_s."""
    t = np.asarray(t_s, float)
    p = np.asarray(p_world_m, float)
    if len(t) < 2:
        return np.zeros(3)
    keep = t >= t[-1] - window_s
    if keep.sum() < 2:
        keep[-2:] = True
    t, p = t[keep], p[keep]
    tc = t - t.mean()
    den = float(tc @ tc)
    return np.zeros(3) if den <= 0 else (tc @ (p - p.mean(axis=0))) / den


def body_rates_from_quats(t0_s: float, q0, t1_s: float, q1) -> np.ndarray:
    """Body rates (rad/s, FLU) that turn q0 into q1 in t1 - t0 (both world <- body)."""
    dt = t1_s - t0_s
    if dt <= 0:
        return np.zeros(3)
    a = np.asarray(q0, float)
    dq = quat_multiply(np.array([a[0], -a[1], -a[2], -a[3]]), np.asarray(q1, float))
    if dq[0] < 0:
        dq = -dq
    angle = 2.0 * math.atan2(float(np.linalg.norm(dq[1:])), float(dq[0]))
    n = float(np.linalg.norm(dq[1:]))
    return np.zeros(3) if n < 1e-12 else dq[1:] / n * angle / dt


@dataclass(frozen=True)
class DeckContact:
    """The vehicle against the deck, from the two mocap poses (world ENU)."""

    height_m: float             # vehicle origin above the deck plane, along the deck normal
    lateral_m: float            # distance from the deck centre in the deck plane
    normal_speed_mps: float     # relative velocity along the normal (negative: approaching)
    attitude_error_rad: float   # angle of R_deck^T R_vehicle


def deck_contact(p_vehicle_m, v_vehicle_mps, q_vehicle, p_deck_m, v_deck_mps, q_deck) -> DeckContact:
    R_d = quat_to_matrix(q_deck)
    n = R_d[:, 2]
    rel = np.asarray(p_vehicle_m, float) - np.asarray(p_deck_m, float)
    h = float(n @ rel)
    lat = float(np.linalg.norm(rel - h * n))
    vn = float(n @ (np.asarray(v_vehicle_mps, float) - np.asarray(v_deck_mps, float)))
    R_rel = R_d.T @ quat_to_matrix(q_vehicle)
    ang = math.acos(max(-1.0, min(1.0, (np.trace(R_rel) - 1.0) / 2.0)))
    return DeckContact(h, lat, vn, ang)


def deck_carried(p_deck_m, q_deck, v_deck_mps, omega_body_radps, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The deck's mocap pose carried ``dt_s`` (s) on (world ENU): position by its velocity, attitude
    by its body rates (deck axes). Pure. A deck compared with, or tracked by, a vehicle whose
    measurement is carried to when its setpoint acts must be carried to the same instant: on a
    fast deck a few milliseconds apart read as centimetres of height, beyond the touchdown band."""
    p = np.asarray(p_deck_m, float) + np.asarray(v_deck_mps, float) * dt_s
    q = quat_multiply(np.asarray(q_deck, float), rotvec_to_quat(np.asarray(omega_body_radps, float) * dt_s))
    return p, q / np.linalg.norm(q)


def frame_contact(p_vehicle_m, q_vehicle, t_vehicle_s: float, v_vehicle_mps, p_deck_m, q_deck, t_deck_s: float,
                  v_deck_mps) -> DeckContact:
    """The vehicle against the deck at the instant of the vehicle's mocap frame (``t_*_s``: the
    frames' times, server clock): the deck carried there when its pose is of another frame. The
    vehicle's pose is the frame's, not its measurement carried ahead to when the setpoint acts."""
    p_d, q_d = deck_carried(p_deck_m, q_deck, v_deck_mps, np.zeros(3), t_vehicle_s - t_deck_s)
    return deck_contact(p_vehicle_m, v_vehicle_mps, q_vehicle, p_d, v_deck_mps, q_d)


def settle_thrust_scale(t_s: float, ramp_s: float) -> float:
    """The share of the controller's thrust sent ``t_s`` (s) after the vehicle settled on the deck:
    a linear ramp from 1 to 0 over ``ramp_s``. Pure."""
    if ramp_s <= 0.0:
        return 0.0
    return min(1.0, max(0.0, 1.0 - t_s / ramp_s))


def height_rate_mps(t_s, height_m) -> float:
    """Least-squares slope (m/s) of height over time: a relative normal speed from positions,
    less noisy than differencing two poses."""
    t = np.asarray(t_s, float)
    h = np.asarray(height_m, float)
    tc = t - t.mean()
    den = float(tc @ tc)
    return 0.0 if den <= 0.0 else float(tc @ (h - h.mean())) / den


@dataclass(frozen=True)
class Touchdown:
    """A confirmed touchdown: the vehicle at rest on the deck, and how it arrived."""

    t_contact_s: float          # the first tick of the resting stretch (s, the caller's clock)
    contact: DeckContact        # the contact geometry at that tick
    approach_speed_mps: float   # relative normal speed over ``approach_s`` before contact (negative: down)


def resting_touchdown(t_s, contacts, *, gear_height_m: float, band_m: float, still_mps: float,
                      rest_s: float, approach_s: float, deck_half_size_m: float,
                      contact_m: float | None = None) -> Touchdown | None:
    """The touchdown, once the vehicle rests on the deck; None while it is still flying.

    ``t_s``/``contacts``: the recent ticks, oldest first. Resting means: every tick of the last
    ``rest_s`` has the origin within ``band_m`` of its height on the deck (``gear_height_m`` above
    the plane), over the deck, and the height's slope over that stretch is no faster than
    ``still_mps`` downwards. Proximity alone is not contact: cutting the thrust 2 cm above a deck
    drops the vehicle onto it at ~0.5 m/s. The contact reported is the first tick within the band
    (over the deck) among those given (the flight gives the last 0.6 s), bounces included; with
    ``contact_m``, the first such tick within ``contact_m`` of the resting height (the median over
    the last ``rest_s``), which is the contact itself and not the band's edge up to 60 ms before it.
    """
    t = np.asarray(t_s, float)
    if len(t) < 2 or t[-1] - t[0] < rest_s:
        return None
    h = np.array([c.height_m for c in contacts]) - gear_height_m
    ok = np.array([c.lateral_m <= deck_half_size_m for c in contacts]) & (h <= band_m)
    rest = t >= t[-1] - rest_s
    if not ok[rest].all() or height_rate_mps(t[rest], h[rest]) < -still_mps:
        return None
    # contact: the first tick within the band over the ticks given, not the start of this resting
    # stretch: after a bounce that start is the settling (+0.02 m/s once, for a -0.17 m/s impact)
    if contact_m is not None:
        ok &= h <= float(np.median(h[rest])) + contact_m
    i = int(np.argmax(ok))
    before = (t >= t[i] - approach_s) & (t <= t[i])
    return Touchdown(float(t[i]), contacts[i], height_rate_mps(t[before], h[before]) if before.sum() >= 2 else 0.0)


def start_on_plan(sampler: TrajectorySampler, t_s: float) -> StartState:
    """The plan's own state ``t_s`` into it (position, velocity, Z-Y-X Euler angles, body rates):
    where a time-consistent replan handed over at that instant starts."""
    r = sampler.row(t_s)
    return StartState(tuple(r[0:3]), tuple(r[3:6]), tuple(r[9:12]), tuple(r[12:15]))


def replan_approach_share(plan_t0_ns: int, plan_t_f_s: float, approach_t0_ns: int | None, handover_ns: int,
                          approach: Approach | None) -> float | None:
    """The share of a replan's samples its approach constraints must hold over, so that they start
    where the landing's did (``approach_t0_ns``) and not over the replan's own last ``share``: a
    replan from inside the approach, held to it over its last half only, skimmed the deck 20 cm
    off centre. The replan is taken to end when the plan it replaces ends (its t_f is not known
    until solved); None when there is no approach to keep."""
    if approach is None or approach_t0_ns is None:
        return None
    end_ns = plan_t0_ns + int(plan_t_f_s * 1e9)
    left_s = (end_ns - handover_ns) * 1e-9
    if left_s <= 0.0:
        return 1.0
    return min(1.0, max(approach.share, (end_ns - approach_t0_ns) * 1e-9 / left_s))


def outside_rig_disturbances(t_s, intervals_s, now_s: float, before_s: float = 0.05,
                             after_s: float = 0.3) -> np.ndarray:
    """Mask of the deck-pose times t_s (s, host monotonic) that lie outside every interval
    (since_s, until_s) in which the rig was off its schedule (a stall and its catch-up; until_s
    None: still catching up at now_s), widened by ``before_s`` and by ``after_s`` for the drives
    to settle. Pure. A catch-up transient is not the deck's motion: left in the estimator's window
    it pulls the fit off the sine."""
    t = np.asarray(t_s, float)
    keep = np.ones(t.shape, bool)
    for since_s, until_s in intervals_s:
        end = now_s if until_s is None else until_s
        keep &= ~((t >= since_s - before_s) & (t <= end + after_s))
    return keep
