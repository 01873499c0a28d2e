"""The dry-run world: software vehicle, mocap emulator and emulated rig as three processes on 127.0.0.1.

``land fly --dry-run`` runs the ground station's real code against this world, so every protocol
crosses a process boundary as in a flight:

* **vehicle** -- :class:`sim.mavlink_vehicle.SimVehicleEndpoint` on MAVLink over UDP. It binds
  ``udpin:127.0.0.1:<ephemeral>`` and reports the port; the ground station connects with
  ``udpout:127.0.0.1:PORT`` and must speak first (its 1 Hz heartbeat does): the vehicle answers
  the address it heard. It starts disarmed on the ground below the scenario's start, as
  ``land sim-vehicle`` does. Its deck contact uses the deck's *true* pose from the rig process
  (:mod:`sim.truth_feed`), so touchdown follows what the rig actually does; it sends its own
  true state to the mocap process at 250 Hz and writes a JSON report (contact events, armed and
  mode history) on every change and at exit.
* **mocap** -- :class:`sim.natnet_server.NatNetEmulator` (NatNet unicast on 127.0.0.1, command
  port ephemeral) whose rigid bodies ``vehicle`` (id 1) and ``deck`` (id 2) are the latest true
  poses from the truth feed; a body whose truth is older than 0.5 s is sent untracked.
* **rig** -- the CiA 402 drive emulators of :class:`sim.rig_emulator.SoftwareRig` on CAN over
  unicast UDP (:mod:`rig.udp_can`, server side, port ephemeral); the ground station opens
  ``BusSettings("udp", "127.0.0.1:PORT")``. It sends the deck's true world pose (forward
  kinematics of the drives' physical positions, and its rates) at 250 Hz to the vehicle and
  the mocap process.

Processes, not threads: each owns its GIL and its timing, as the real vehicle, Motive and the
drives do, and a test can kill one. They are started as ``python -m sim.world <role> ...``
(``subprocess``, each in its own session so the operator's Ctrl-C reaches the ground station
only, which then still has a vehicle and a rig to command its failsafes to), so a role can also
be run by hand. Each writes ``<workdir>/<role>.ready.json`` with its ports when ready, logs to
``<workdir>/<role>.log``, stops on SIGTERM, and stops by itself when its parent process dies.
Ports are all ephemeral and reported, so there are no port races. Start order follows the truth
feed: mocap, then the vehicle (sends to mocap), then the rig (sends to both).

:class:`DryRunWorld` starts, watches and stops the three; :func:`dry_run_rig_config` picks the
rig: the lab's (rigs/lab-rig.toml) when it plays the scenario at the scenario's deck position,
else a rig of the same build sized to the scenario's motion.
"""

from __future__ import annotations

import argparse
import atexit
import dataclasses
import json
import math
import os
import pickle
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from frames import euler_rates_to_body_rates, euler_to_matrix, quat_to_matrix
from gcs.natnet import MotiveAxes
from rig.config import BusSettings, DeckLimits, RigConfig, ServoLinkage, default_rig_path, load_rig
from sim.natnet_server import EmulatedBody, EmulatorConfig
from sim.truth_feed import TruthReceiver, TruthSender, carried
import timebase
from timebase import faults
from timebase.lifetime import end_with_parent

ROLES = ("mocap", "vehicle", "rig")
BODIES = (("vehicle", 1), ("deck", 2))
VEHICLE_TRUTH_HZ = 250.0
DECK_TRUTH_HZ = 250.0
MOCAP_STALE_S = 0.5          # truth older than this: the body is sent untracked
LOOP_STALL_S = 0.05          # the vehicle's loop not run this long is reported (``loop_stalls``)
DECK_EXTRAPOLATE_S = 0.1     # the vehicle extrapolates the deck this far past its newest sample, then holds it
PROFILE_CHECK_S = 60.0       # how much of a scenario's motion the rig must play (s)
_ROOT = Path(__file__).resolve().parent.parent


class WorldError(RuntimeError):
    """The dry-run world could not start or was used wrongly; ``str()`` is one line."""


# ---------------------------------------------------------------- the rig for a scenario

def _plays(cfg: RigConfig, scenario, fade_s: float = 1.0) -> bool:
    from rig.app import plan_scenario
    from rig.limits import RigLimitError
    try:
        plan_scenario(cfg, scenario, PROFILE_CHECK_S, fade_s)
    except RigLimitError:
        return False
    return True


def _bounds(motion, dof: str) -> float:
    """Largest |offset + sum of sines| of one DOF (rad or m about the offset for heave)."""
    return sum(abs(t.amplitude) for t in motion.terms(dof))


def sized_rig_config(scenario, base: RigConfig | None = None) -> RigConfig:
    """A rig built like ``base`` (default the lab's) sized to play ``scenario``'s deck motion.

    Same stepper-and-gimbal structure and timing; the deck's world position is the scenario's
    platform offset; heave travel, tilt limits, joint travel, speeds and accelerations cover
    the motion (faded in over 0.5 s, twice as fast as rig.app's default fade) with margin: 25 %
    on the pose bounds, 50 % on the joints' sampled speeds and accelerations. The servos drive
    the deck through parallelogram linkages (horn radius = attachment radius = 0.1 m), so a
    servo angle is the deck angle about its axis and tilts up to ~1.3 rad are reachable.
    """
    from rig.kinematics import inverse_kinematics
    from rig.profile import scenario_profile
    base = base or load_rig(default_rig_path())
    mo = scenario.platform
    heave_amp = _bounds(mo, "heave")
    tilt = [abs(mo.euler_rad[0]) + _bounds(mo, "roll"), abs(mo.euler_rad[1]) + _bounds(mo, "pitch")]
    neutral = max(base.neutral_heave_m, 1.25 * heave_amp + 0.05)
    tilt_max = [min(math.pi / 2, 1.25 * t + 0.05) for t in tilt]
    if max(tilt) > 1.2:
        raise WorldError(f"scenario {scenario.name}: tilts of {max(tilt):.2f} rad are more than a dry-run rig plays (1.2 rad)")
    r = 0.1
    roll_link = ServoLinkage((0.0, 0.0, -0.15), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), r, 0.15, (0.0, r, 0.0))
    pitch_link = ServoLinkage((0.0, 0.0, -0.20), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0), r, 0.20, (r, 0.0, 0.0))
    wide = [replace(base.heave, travel=(0.0, 2.0 * neutral), velocity_max=1e3, acceleration_max=1e4),
            replace(base.roll, travel=(-math.pi, math.pi), velocity_max=1e3, acceleration_max=1e4),
            replace(base.pitch, travel=(-math.pi, math.pi), velocity_max=1e3, acceleration_max=1e4)]
    cfg = replace(base, name=f"sized-{scenario.name}", source="<memory>",
                  limits=DeckLimits((0.01, 2.0 * neutral - 0.01), tilt_max[0], tilt_max[1]), neutral_heave_m=neutral,
                  world_position_m=tuple(float(x) for x in mo.position_m), heave=wide[0], roll=wide[1], pitch=wide[2],
                  roll_linkage=roll_link, pitch_linkage=pitch_link)
    prof = scenario_profile(cfg, mo, PROFILE_CHECK_S, fade_s=0.5)
    q = inverse_kinematics(cfg, prof.poses)
    dt = prof.period_s
    axes = []
    for i, (ax, lab) in enumerate(zip(cfg.axes, base.axes)):
        v = float(np.max(np.abs(np.diff(q[:, i])))) / dt
        a = float(np.max(np.abs(np.diff(q[:, i], 2)))) / dt ** 2
        vmax = max(lab.velocity_max, 1.5 * v)
        amax = max(lab.acceleration_max, 1.5 * a)
        if i == 0:
            travel = ax.travel
        else:
            lo, hi = float(np.min(q[:, i])), float(np.max(q[:, i]))
            m = 0.25 * (hi - lo) + 0.1
            travel = (min(lo - m, -0.1), max(hi + m, 0.1))
        axes.append(replace(ax, travel=travel, velocity_max=vmax, acceleration_max=amax, quick_stop_deceleration=2.0 * amax,
                            following_error_max=lab.following_error_max * max(1.0, vmax / lab.velocity_max)))
    return replace(cfg, heave=axes[0], roll=axes[1], pitch=axes[2])


def dry_run_timing(cfg: RigConfig) -> RigConfig:
    """``cfg`` with watchdog margins for emulated drives (named ``<name>-dry-run``), for a
    free-running dry run only: in lockstep the rig file's own timing holds.

    The emulated drives are Python threads on the same, possibly loaded, machine as the ground
    station, not hardware: one drive's heartbeat left up to 100 ms late while the others' were on
    time (sender's timestamps in can.log, two busy loops on 2 CPUs; a CI run saw 91 ms), where a
    real drive's are punctual to the millisecond. So the emulated drives beat twice as often, and
    a lost heartbeat is still noticed within 1.9 of the rig file's periods (0.19 s for the lab rig):
    the time to notice is the same, a single late beat is not called a loss. Every other watchdog
    stays on: the status timeout at least 0.25 s, the drives' timeout on our heartbeat at least 0.6 s.
    """
    t = cfg.timing
    timing = replace(t, heartbeat_period_s=0.5 * t.heartbeat_period_s,
                     heartbeat_timeout_s=max(t.heartbeat_timeout_s, 1.9 * t.heartbeat_period_s),
                     status_timeout_s=max(t.status_timeout_s, 0.25),
                     gcs_heartbeat_timeout_s=max(t.gcs_heartbeat_timeout_s, 0.6))
    return replace(cfg, name=f"{cfg.name}-dry-run", timing=timing)


def dry_run_rig_config(scenario, *, lockstep: bool = True) -> RigConfig:
    """The rig of a dry run: rigs/lab-rig.toml if it plays the scenario's motion (rig.app's
    checks, 60 s, default fade) with its deck where the scenario has it, else
    :func:`sized_rig_config`. In lockstep with the rig file's own timing and watchdogs (a slow host
    only slows the clock); free-running with :func:`dry_run_timing`'s margins for a loaded host."""
    lab = load_rig(default_rig_path())
    if np.allclose(lab.world_position_m, scenario.platform.position_m, atol=1e-6) and _plays(lab, scenario):
        cfg = lab
    else:
        cfg = sized_rig_config(scenario, lab)
    return replace(cfg, name=f"{cfg.name}-dry-run") if lockstep else dry_run_timing(cfg)


def floor_z_m(scenario, half_size_m: float = 0.4, margin_m: float = 0.3) -> float:
    """The lab floor of the dry run (m, world z): z = 0, or lower when the scenario's deck reaches
    below it (an abstract case no lab floor allows, such as a deck heaving to z = -1 m), so that the
    vehicle can follow the deck down; the vehicle then takes off from there."""
    mo = scenario.platform
    tilt = sum(abs(mo.euler_rad[i]) + sum(abs(t.amplitude) for t in mo.terms(d)) for i, d in ((0, "roll"), (1, "pitch")))
    low = mo.position_m[2] - sum(abs(t.amplitude) for t in mo.heave) - half_size_m * math.sqrt(2.0) * math.sin(min(tilt, math.pi / 2))
    return 0.0 if low >= 0.0 else low - margin_m


def _deck_top_m(cfg: RigConfig, half_size_m: float) -> float:
    """Highest z any point of the deck can reach on this rig (heave at the top of its travel, any tilt)."""
    return cfg.world_position_m[2] + cfg.heave.travel[1] - cfg.neutral_heave_m + half_size_m * math.sqrt(2.0) + 0.05


# ---------------------------------------------------------------- process plumbing

def _write_json(path: Path, data: dict) -> None:
    """Atomically (a reader never sees half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def _load(path: str, kind: str):
    """A scenario or rig (``kind``) from its .toml file or a pickle written by :class:`DryRunWorld`."""
    p = Path(path)
    if p.suffix == ".pickle":
        with open(p, "rb") as f:
            return pickle.load(f)   # our own file, written by the parent a moment ago
    if p.suffix == ".toml":
        from planner.scenario import load_scenario
        if kind == "scenario":
            return load_scenario(p)
        return load_rig(p) if timebase.clock().lockstep else dry_run_timing(load_rig(p))
    raise WorldError(f"--{kind} {path}: expected a .toml file or a .pickle written by DryRunWorld")


class _Stopper:
    """Set by SIGTERM/SIGINT, or when the parent process is gone (no orphans)."""

    def __init__(self, parent_pid: int | None):
        self.event = threading.Event()
        self.parent_pid = parent_pid
        self._next_check = 0.0
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: self.event.set())
        if parent_pid is not None:
            # SIGKILL, not SIGTERM: a role blocked on a clock whose master died with the parent
            # would not get back to its loop to stop (the vehicle outlived a killed parent 10 s)
            end_with_parent(parent_pid, signal.SIGKILL)

    def __call__(self) -> bool:
        now = time.monotonic()
        if self.parent_pid is not None and now >= self._next_check:
            self._next_check = now + 0.2
            if os.getppid() != self.parent_pid:
                self.event.set()
        return self.event.is_set()


def _parse_hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


# ---------------------------------------------------------------- vehicle process

class LiveDeck:
    """``Surfaces.deck_provider`` from the truth feed: the deck's pose at a vehicle time ``t_s``.

    Vehicle time maps to the monotonic clock through the endpoint (``t0_s``, ``sim_t0``). The
    deck is looked up ``lag_s`` in the past, between received samples, so its velocity is
    interpolated and changes smoothly (the landed vehicle's lift-off test differentiates it);
    the ~8 ms lag is two samples of the rig's feed. The pose is then carried over the lag on
    that velocity and rate, to the instant asked: mocap reports the deck at its instant, and a
    vehicle sitting on the deck as it was 8 ms before meets a sinking deck millimetres early,
    while the plan still swings into the deck's attitude. Its velocity and rate stay the interpolated, 8 ms old ones
    (at 1 m/s^2, 8 mm/s). Before the first sample there is no deck; once seen, it never
    vanishes (a stopped rig leaves the deck where it stopped).
    """

    def __init__(self, receiver: TruthReceiver, name: str = "deck", lag_s: float = 2.0 / DECK_TRUTH_HZ):
        self.rx = receiver
        self.name = name
        self.lag_ns = int(lag_s * 1e9)
        self.endpoint = None

    def __call__(self, t_s: float):
        from sim.vehicle import DeckPose
        ep = self.endpoint
        if ep is None:
            return None
        t_ns = int((ep.t0_s + (t_s - ep.sim_t0)) * 1e9) - self.lag_ns
        s = self.rx.at(self.name, t_ns, DECK_EXTRAPOLATE_S)
        if s is None:
            return None
        p, q = carried(s, self.lag_ns * 1e-9)
        return DeckPose(p, s.v_world_mps, quat_to_matrix(q), s.omega_world_radps)


def _contact_json(ev, t_mono_ns: int) -> dict:
    return {"t_s": ev.t_s, "t_monotonic_ns": t_mono_ns, "surface": ev.surface,
            "position_error_m": [float(x) for x in ev.position_error_m],
            "position_error_plane_m": ev.position_error_plane_m,
            "relative_velocity_mps": [float(x) for x in ev.relative_velocity_mps],
            "relative_normal_speed_mps": ev.relative_normal_speed_mps,
            "attitude_error_rad": ev.attitude_error_rad, "tilt_error_rad": ev.tilt_error_rad}


def run_vehicle(scenario, rig_cfg: RigConfig, *, truth_to: tuple[str, int], report_path: Path, flavour: str = "px4",
                mass_scale: float = 1.0, wind_mps=(0.0, 0.0, 0.0), hover_at_m=None, on_ready=None,
                should_stop=lambda: False, clock=timebase.monotonic, period_s: float = 0.002,
                pilot=lambda: False) -> None:
    """The vehicle role (see the module doc) until ``should_stop()``; once ``pilot()`` is true the
    safety pilot takes over (SimVehicleEndpoint.pilot_takeover; SIGUSR1 to the vehicle process).

    ``hover_at_m`` (tests only): start there in the air, armed and holding position (PX4
    AUTO.LOITER), instead of disarmed on the ground.
    """
    from sim.autopilot import scenario_autopilot_params
    from sim.mavlink_vehicle import EndpointConfig, SimVehicleEndpoint, open_connection, px4_custom_mode, PX4_AUTO_SUB, PX4_MAIN
    from sim.vehicle import Surfaces, Wind, hover_state, landed_state, vehicle_params_from_scenario

    conn = open_connection("udpin:127.0.0.1:0")
    rx = TruthReceiver()
    tx = TruthSender([truth_to])
    try:
        deck = LiveDeck(rx)
        truth = vehicle_params_from_scenario(scenario.vehicle, mass_scale=mass_scale)
        yaw = float(scenario.start.euler_rad[2])
        floor = floor_z_m(scenario)
        if hover_at_m is None:
            start = landed_state(truth, scenario.start.position_m, floor, yaw, gear_height_m=scenario.vehicle.gear_height_m)
        else:
            start = hover_state(truth, hover_at_m, (0.0, 0.0, yaw))
        half = Surfaces().deck_half_size_m
        surfaces = Surfaces(ground_z_m=floor, deck_provider=deck, deck_top_m=_deck_top_m(rig_cfg, half),
                            gear_height_m=scenario.vehicle.gear_height_m)
        ap = scenario_autopilot_params(truth, scenario.vehicle.euler_limit_rad)
        ep = SimVehicleEndpoint(conn, truth, start, t0_s=clock(), config=EndpointConfig(flavour=flavour), autopilot=ap,
                                wind=Wind(tuple(float(x) for x in wind_mps)), surfaces=surfaces)
        deck.endpoint = ep
        if hover_at_m is not None:
            ep.armed, ep.armed_at_s, ep.flown_since_arming, ep.landed_since_s = True, clock(), True, None
            if ep.px4:
                ep.custom_mode = px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LOITER"])
        t0_ns = timebase.monotonic_ns()
        history: list[dict] = []
        contacts: list[dict] = []
        # [monotonic s, gap s] where this loop did not run for LOOP_STALL_S or more: the software
        # vehicle, and its truth to mocap, stood still (a real vehicle does not), so a flight's
        # mocap-stale there tells of this machine, not of the ground station (a free-running world; in lockstep there are none)
        loop_stalls: list[list[float]] = []

        def report(why: str) -> None:
            s = ep.state
            _write_json(report_path, {
                "written_on": why, "scenario": scenario.name, "flavour": flavour, "mass_scale": mass_scale,
                "t0_monotonic_ns": t0_ns, "armed": ep.armed, "mode": ep.mode_name(), "history": history,
                "contacts": contacts, "failsafe_count": ep.failsafe_count, "setpoints_received": ep.setpoints_received,
                "deck_truth_received": rx.received, "statustexts": ep.statustexts[-50:],
                "loop_stalls": loop_stalls[-50:],
                "pilot": None if ep.pilot_took_over_s is None else {
                    "t_monotonic_ns": int(ep.pilot_took_over_s * 1e9), "modes_asked_after": ep.modes_asked_after_pilot},
                "state": {"t_s": s.t_s, "p_world_m": [float(x) for x in s.p_world_m],
                          "v_world_mps": [float(x) for x in s.v_world_mps],
                          "q_world_body": [float(x) for x in s.q_world_body],
                          "landed_on": None if s.contact is None else s.contact.surface}})

        def note(now_s: float) -> bool:
            """Record mode/arming changes and new contacts; True if something changed."""
            changed = False
            if not history or (history[-1]["armed"], history[-1]["mode"]) != (ep.armed, ep.mode_name()):
                history.append({"t_s": ep.state.t_s, "t_monotonic_ns": int(now_s * 1e9), "armed": ep.armed,
                                "mode": ep.mode_name()})
                changed = True
            while len(contacts) < len(ep.contacts):
                ev = ep.contacts[len(contacts)]
                contacts.append(_contact_json(ev, int((ep.t0_s + ev.t_s - ep.sim_t0) * 1e9)))
                changed = True
            return changed

        note(clock())
        report("start")
        if on_ready is not None:
            on_ready({"mavlink_port": conn.port.getsockname()[1], "truth_port": rx.port})
        truth_period_ns = int(1e9 / VEHICLE_TRUTH_HZ)
        next_truth_ns = 0
        prev = None
        # 1 ms off the 10 ms grid of the ground station's setpoints and the rig's deck truth: the
        # physics reads what they sent at their instant, never racing them within one
        ticker = timebase.Ticker(period_s, phase_s=0.001)
        with timebase.participant("vehicle"):
            while not should_stop():
                rx.poll()
                now = clock()
                if prev is not None and now - prev >= LOOP_STALL_S:
                    loop_stalls.append([prev, now - prev])
                prev = now
                ep.poll(now)
                if ep.pilot_took_over_s is None and pilot():
                    ep.pilot_takeover(now)
                s = ep.state
                t_state_ns = int((ep.t0_s + (s.t_s - ep.sim_t0)) * 1e9)
                if t_state_ns >= next_truth_ns:
                    next_truth_ns = max(next_truth_ns + truth_period_ns, t_state_ns)
                    tx.send("vehicle", t_state_ns, s.p_world_m, s.q_world_body, s.v_world_mps,
                            s.R_world_body @ s.omega_body_radps)
                n_contacts = len(contacts)
                if note(now):
                    report("touchdown" if len(contacts) > n_contacts else "change")
                ticker.wait()
        note(clock())
        report("exit")
    finally:
        conn.close()
        rx.close()
        tx.close()


# ---------------------------------------------------------------- mocap process

def mocap_source(rx: TruthReceiver, names, time_origin_s, stale_s: float = MOCAP_STALE_S):
    """A NatNet PoseSource of the truth feed: ``t_s`` since ``time_origin_s()`` (monotonic s)."""
    stale_ns = int(stale_s * 1e9)

    def source(t_s: float):
        rx.poll()
        t_ns = int((time_origin_s() + t_s) * 1e9)
        out = {}
        for name in names:
            last = rx.latest(name)
            if last is None or t_ns - last.t_ns > stale_ns:
                continue   # nothing asserts where it is: untracked
            s = rx.at(name, t_ns, 0.05)
            out[name] = (s.p_world_m, s.q_world_body)
        return out

    return source


def run_mocap(config: EmulatorConfig, *, bodies=BODIES, on_ready=None, should_stop=lambda: False) -> None:
    """The mocap role until ``should_stop()``."""
    from sim.natnet_server import NatNetEmulator
    rx = TruthReceiver()
    holder: list = []
    src = mocap_source(rx, [n for n, _ in bodies], lambda: holder[0].time_origin_s)
    emu = NatNetEmulator(src, tuple(EmulatedBody(n, i) for n, i in bodies), config, host="127.0.0.1", command_port=0)
    holder.append(emu)
    emu.start()
    try:
        if on_ready is not None:
            on_ready({"truth_port": rx.port, "command_port": emu.command_port, "data_port": emu.data_port})
        while not should_stop():
            timebase.sleep(0.05)
    finally:
        emu.close()
        rx.close()


# ---------------------------------------------------------------- rig process

def deck_truth(sr, guess=None, h_s: float = 1e-3):
    """(pose, p_world_m, q_world_deck, v_world_mps, omega_world_radps, t_s) of a SoftwareRig's deck:
    its latest state, of the drives' time t_s (monotonic s, SoftwareRig.true_state).

    Rates by central differences of the forward kinematics along the drives' joint velocities.
    """
    from rig.kinematics import deck_world_pose, forward_kinematics
    cfg = sr.cfg
    joints, joint_rates, t_s = sr.true_state()
    q, qd = np.array(joints), np.array(joint_rates)
    pose = forward_kinematics(cfg, q, guess=guess)
    g = (pose.roll_rad, pose.pitch_rad)
    a = forward_kinematics(cfg, q + qd * h_s, guess=g).as_array()
    b = forward_kinematics(cfg, q - qd * h_s, guess=g).as_array()
    rate = (a - b) / (2.0 * h_s)                      # heave m/s, roll and pitch rad/s
    p, qwd = deck_world_pose(cfg, pose)
    euler = (pose.roll_rad, pose.pitch_rad, 0.0)
    omega_world = euler_to_matrix(euler) @ euler_rates_to_body_rates(euler, (rate[1], rate[2], 0.0))
    return pose, p, qwd, np.array([0.0, 0.0, rate[0]]), omega_world, t_s


def run_rig(cfg: RigConfig, *, truth_to, on_ready=None, should_stop=lambda: False,
            report_path: Path | None = None) -> None:
    """The rig role until ``should_stop()``. ``report_path``: a JSON report, rewritten every
    0.1 s of the clock: ``sync_stalls``, [monotonic s, s] where the emulated drives handled SYNCs
    that late (CiA402Emulator.sync_stalls, all drives; the rig's status watchdog sees them as a dead
    drive), and ``deck``, the true deck pose [s, heave m, roll rad, pitch rad] at 10 Hz."""
    from rig.kinematics import UnreachableError
    from rig.udp_can import UdpCanBus
    from sim.rig_emulator import SoftwareRig
    # the drives' heartbeat and PDO threads wait for the GIL behind the emulator and truth
    # threads: hand it over every 1 ms instead of 5 ms
    sys.setswitchinterval(0.001)
    bus = UdpCanBus("listen:127.0.0.1:0")
    port = bus.local_address[1]
    sr = SoftwareRig(cfg, bus=bus)
    tx = TruthSender(truth_to)
    deck: list[list[float]] = []
    state = {"guess": None}
    per_truth = max(1, round(1.0 / (DECK_TRUTH_HZ * sr.tick_s)))   # drive steps per deck-truth sample

    def report() -> None:
        stalls = sorted(tuple(x) for d in sr.drives.values() for x in list(d.sync_stalls))
        if report_path is not None:
            _write_json(report_path, {"sync_stalls": [list(x) for x in stalls], "deck": deck})

    def publish(k: int) -> None:
        # in the drives' thread, right after their step: the truth of settled drives, and no
        # instant of the clock of its own (a quarter of a dry run's instants were these)
        if k % per_truth:
            return
        n = k // per_truth
        try:
            pose, p, q, v, w, t_s = deck_truth(sr, state["guess"])
            state["guess"] = (pose.roll_rad, pose.pitch_rad)
            if n % 25 == 0:
                deck.append([t_s, pose.heave_m, pose.roll_rad, pose.pitch_rad])
            # stamped with the instant the state is of, not when it is sent (module doc of deck_truth)
            tx.send("deck", int(t_s * 1e9), p, q, v, w)
        except UnreachableError:
            state["guess"] = None
        if n % 25 == 0:
            report()

    sr.after_tick = publish
    sr.start()
    try:
        if on_ready is not None:
            on_ready({"can_port": port})
        report()
        # on the drives' instants (1 ms off the 2 ms grid): looking at the stop adds none of its own
        ticker = timebase.Ticker(0.05, phase_s=0.001)
        timebase.enroll("rig-world")
        while not should_stop():
            ticker.wait()
    finally:
        timebase.clock().leave()
        report()
        tx.close()
        sr.close()


# ---------------------------------------------------------------- the orchestrator's view

@dataclass(frozen=True)
class WorldEndpoints:
    """Where the ground station finds the world (all on 127.0.0.1)."""

    mavlink_url: str                       # for pymavlink, e.g. "udpout:127.0.0.1:40123"
    natnet_server: tuple[str, int]         # (host, command port) for gcs.mocap.MocapConfig
    natnet_bodies: Mapping[str, int]       # rigid body name -> streaming id
    rig_config: RigConfig                  # the rig the world emulates (its bus: rig_bus)
    rig_bus: BusSettings                   # BusSettings("udp", "127.0.0.1:PORT")
    vehicle_report_path: Path
    pids: Mapping[str, int]


def _config_json(cfg: EmulatorConfig) -> str:
    return json.dumps(dataclasses.asdict(cfg))


def _config_from_json(text: str) -> EmulatorConfig:
    d = json.loads(text)
    d["version"] = tuple(d["version"])
    d["app_version"] = tuple(d["app_version"])
    d["dropouts"] = tuple((str(n), float(a), float(b)) for n, a, b in d["dropouts"])
    d["axes"] = MotiveAxes(**d["axes"])
    return EmulatorConfig(**d)


class DryRunWorld:
    """The three world processes for one scenario; use as a context manager (stops on exit,
    Ctrl-C included) or call :meth:`start` and :meth:`stop`.

    ``scenario``: a planner.scenario.Scenario or a path to its TOML file. ``workdir``: where the
    logs, ready files and the vehicle report go. ``rig_config``: None for
    :func:`dry_run_rig_config`. ``vehicle_hover_at_m``: tests only (see :func:`run_vehicle`).

    ``clock_rate``: the world runs on one lockstep clock (:mod:`timebase`) paced at this many times
    real time at most (1: real time, 0: as fast as the CPU allows); its master starts first, every
    process of the world joins it, and so does this process (installed from :meth:`start` to
    :meth:`stop`, and inherited by the processes it spawns meanwhile). None: free-running, every
    process on the host's clock in real time.
    """

    def __init__(self, scenario, *, workdir: Path, flavour: str = "px4", mass_scale: float = 1.0,
                 wind_mps=(0.0, 0.0, 0.0), mocap: EmulatorConfig = EmulatorConfig(),
                 rig_config: RigConfig | None = None, vehicle_hover_at_m=None, python: str = sys.executable,
                 clock_rate: float | None = 1.0, join_clock: bool = False):
        if clock_rate is not None and not clock_rate >= 0.0:
            raise WorldError(f"clock rate {clock_rate!r}: expected >= 0 (0: as fast as possible) or None (free-running)")
        self.clock_rate = None if clock_rate is None else float(clock_rate)
        # lockstep: the thread that starts the world joins the clock first and holds it until it
        # waits on it (the ground station's preflight), so the run starts at one instant however
        # long the host took to start the processes; it leaves in stop()
        self.join_clock = bool(join_clock)
        self._joined = False
        self.master = None           # timebase.lockstep.MasterProcess while started (lockstep)
        self.clock_report: dict = {}
        self._session = None
        if isinstance(scenario, (str, Path)):
            from planner.scenario import load_scenario
            scenario = load_scenario(scenario)
        if flavour not in ("px4", "ardupilot"):
            raise WorldError(f"flavour {flavour!r}: expected px4 or ardupilot")
        self.scenario = scenario
        self.workdir = Path(workdir)
        self.flavour = flavour
        self.mass_scale = float(mass_scale)
        self.wind_mps = tuple(float(x) for x in wind_mps)
        self.mocap_config = mocap
        self.rig_config = rig_config or dry_run_rig_config(scenario, lockstep=self.clock_rate is not None)
        self.hover_at_m = None if vehicle_hover_at_m is None else tuple(float(x) for x in vehicle_hover_at_m)
        self.python = python
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, object] = {}
        self._endpoints: WorldEndpoints | None = None

    # ------------------------------------------------------------ lifecycle
    @property
    def endpoints(self) -> WorldEndpoints:
        if self._endpoints is None:
            raise WorldError("the dry-run world is not started: call start() first")
        return self._endpoints

    @property
    def vehicle_report_path(self) -> Path:
        return self.workdir / "vehicle-report.json"

    @property
    def rig_report_path(self) -> Path:
        return self.workdir / "rig-report.json"

    def log_path(self, role: str) -> Path:
        return self.workdir / f"{role}.log"

    def _spawn(self, role: str, args: list[str], deadline: float) -> dict:
        ready = self.workdir / f"{role}.ready.json"
        ready.unlink(missing_ok=True)
        log = open(self.log_path(role), "w")
        self._logs[role] = log
        cmd = [self.python, "-m", "sim.world", role, "--ready-file", str(ready), "--parent-pid", str(os.getpid()), *args]
        env = {k: v for k, v in os.environ.items() if k != timebase.ENV}
        if self.master is not None:
            env.update(self.master.env())
        self.procs[role] = p = subprocess.Popen(cmd, cwd=_ROOT, stdin=subprocess.DEVNULL, stdout=log,
                                                stderr=subprocess.STDOUT, start_new_session=True, env=env)
        while True:
            if ready.exists():
                return json.loads(ready.read_text())
            if p.poll() is not None:
                raise WorldError(f"the {role} process exited with code {p.returncode} before it was ready: "
                                 f"{self._last_line(role)} (log: {self.log_path(role)})")
            if time.monotonic() > deadline:
                raise WorldError(f"the {role} process was not ready in time (log: {self.log_path(role)})")
            time.sleep(0.02)

    def _last_line(self, role: str) -> str:
        try:
            lines = [ln for ln in self.log_path(role).read_text().splitlines() if ln.strip()]
        except OSError:
            return "no log"
        return lines[-1] if lines else "no output"

    def start(self, timeout_s: float = 20.0) -> WorldEndpoints:
        """Spawn mocap, vehicle and rig (in that order) and wait until each is ready (bounded)."""
        if self.procs:
            raise WorldError("the dry-run world is already started")
        self.workdir.mkdir(parents=True, exist_ok=True)
        deadline = time.monotonic() + timeout_s
        sc_path, rig_path = self.workdir / "scenario.pickle", self.workdir / "rig-config.pickle"
        sc_path.write_bytes(pickle.dumps(self.scenario))
        rig_path.write_bytes(pickle.dumps(self.rig_config))
        self.vehicle_report_path.unlink(missing_ok=True)
        self.rig_report_path.unlink(missing_ok=True)
        atexit.register(self.stop)
        try:
            if self.clock_rate is not None:
                from timebase.lockstep import LockstepError, session
                session_cm = session(self.workdir / "clock", self.clock_rate)
                try:
                    self.master = session_cm.__enter__()
                except LockstepError as exc:
                    raise WorldError(f"the dry run's clock did not start: {exc}") from None
                self._session = session_cm
                if self.join_clock:
                    self._joined = timebase.enroll("dry-run")
            m = self._spawn("mocap", ["--config", _config_json(self.mocap_config)], deadline)
            # vectors as --key=x,y,z: a value starting with "-" (a wind from the east) is an option to argparse
            hover = [] if self.hover_at_m is None else ["--hover-at=" + ",".join(repr(x) for x in self.hover_at_m)]
            v = self._spawn("vehicle", ["--scenario", str(sc_path), "--rig", str(rig_path),
                                        "--truth-to", f"127.0.0.1:{m['truth_port']}",
                                        "--report", str(self.vehicle_report_path), "--flavour", self.flavour,
                                        "--mass-scale", repr(self.mass_scale),
                                        "--wind=" + ",".join(repr(x) for x in self.wind_mps), *hover], deadline)
            r = self._spawn("rig", ["--rig", str(rig_path), "--truth-to", f"127.0.0.1:{m['truth_port']}",
                                    "--truth-to", f"127.0.0.1:{v['truth_port']}",
                                    "--report", str(self.rig_report_path)], deadline)
        except BaseException:
            self.stop()
            raise
        bus = BusSettings("udp", f"127.0.0.1:{r['can_port']}", self.rig_config.bus.bitrate)
        self._endpoints = WorldEndpoints(
            mavlink_url=f"udpout:127.0.0.1:{v['mavlink_port']}", natnet_server=("127.0.0.1", m["command_port"]),
            natnet_bodies=MappingProxyType(dict(BODIES)), rig_config=replace(self.rig_config, bus=bus), rig_bus=bus,
            vehicle_report_path=self.vehicle_report_path,
            pids=MappingProxyType({k: p.pid for k, p in self.procs.items()}))
        return self._endpoints

    @property
    def clock(self):
        """The world's lockstep clock (timebase.lockstep.LockstepClock), or None when free-running."""
        return None if self.master is None else self.master.clock

    def alive(self) -> dict[str, bool]:
        return {role: role in self.procs and self.procs[role].poll() is None for role in ROLES}

    def pilot_takeover(self) -> None:
        """The safety pilot takes the vehicle over (the offboard switch: Position mode / LOITER)."""
        self.procs["vehicle"].send_signal(signal.SIGUSR1)

    def kill(self, role: str) -> None:
        """Kill one process at once (SIGKILL: a crash, no exit report), for failsafe tests."""
        if role not in ROLES:
            raise WorldError(f"role {role!r}: expected one of {', '.join(ROLES)}")
        p = self.procs.get(role)
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(5.0)

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGTERM every process (rig, vehicle, mocap), SIGKILL what is left after ``timeout_s``; reaps all."""
        atexit.unregister(self.stop)
        if self._joined:     # first: the processes see their stop only while the clock moves
            timebase.leave()
            self._joined = False
        procs = [self.procs[r] for r in reversed(ROLES) if r in self.procs]
        for p in procs:
            if p.poll() is None:
                try:
                    p.terminate()
                except OSError:
                    pass
        deadline = time.monotonic() + timeout_s
        for p in procs:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5.0)
        for log in self._logs.values():
            log.close()
        self._logs.clear()
        if self._session is not None:
            self._session.__exit__(None, None, None)
            self.clock_report = self.master.report()
        self._session = self.master = None

    def read_rig_report(self) -> dict:
        """The rig's last JSON report (see :func:`run_rig`); {} if it wrote none (killed before)."""
        try:
            return json.loads(self.rig_report_path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return {}

    def read_vehicle_report(self) -> dict:
        """The vehicle's last JSON report (see :func:`run_vehicle`)."""
        try:
            return json.loads(self.vehicle_report_path.read_text())
        except FileNotFoundError:
            raise WorldError(f"no vehicle report at {self.vehicle_report_path} (was the vehicle started?)") from None

    def __enter__(self) -> "DryRunWorld":
        if not self.procs:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


# ---------------------------------------------------------------- python -m sim.world <role>

def _vec3(text: str) -> tuple[float, float, float]:
    v = tuple(float(x) for x in text.split(","))
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected x,y,z")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.world", description="One process of the dry-run world.")
    ap.add_argument("role", choices=ROLES)
    ap.add_argument("--ready-file", type=Path, required=True)
    ap.add_argument("--parent-pid", type=int, default=None, help="stop when this process is gone")
    ap.add_argument("--scenario")
    ap.add_argument("--rig")
    ap.add_argument("--truth-to", action="append", default=[], type=_parse_hostport)
    ap.add_argument("--report", type=Path)
    ap.add_argument("--flavour", default="px4")
    ap.add_argument("--mass-scale", type=float, default=1.0)
    ap.add_argument("--wind", type=_vec3, default=(0.0, 0.0, 0.0))
    ap.add_argument("--hover-at", type=_vec3, default=None)
    ap.add_argument("--config", default=None, help="EmulatorConfig as JSON (mocap)")
    a = ap.parse_args(argv)
    stop = _Stopper(a.parent_pid)
    faults.arm()     # a dry run started for fault injection (timebase.faults): its cut/corrupt signals
    # in lockstep the role's main thread holds the clock while it starts its threads and sockets
    # (each joins before the clock moves) and is a participant from then on
    timebase.enroll(a.role)

    def ready(info: dict) -> None:
        _write_json(a.ready_file, {"role": a.role, "pid": os.getpid(), **info})

    if a.role == "mocap":
        cfg = _config_from_json(a.config) if a.config else EmulatorConfig()
        run_mocap(cfg, on_ready=ready, should_stop=stop)
    elif a.role == "vehicle":
        pilot = threading.Event()
        signal.signal(signal.SIGUSR1, lambda *_: pilot.set())    # DryRunWorld.pilot_takeover
        run_vehicle(_load(a.scenario, "scenario"), _load(a.rig, "rig"), truth_to=a.truth_to[0], report_path=a.report,
                    flavour=a.flavour,
                    mass_scale=a.mass_scale, wind_mps=a.wind, hover_at_m=a.hover_at, on_ready=ready, should_stop=stop,
                    pilot=pilot.is_set)
    else:
        run_rig(_load(a.rig, "rig"), truth_to=a.truth_to, on_ready=ready, should_stop=stop, report_path=a.report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
