"""Seeded scenarios for the planner's test bed: vehicles and decks a lab may have.

``generate(seed, count)`` draws ``count`` scenarios from one ``numpy.random.default_rng(seed)``;
``generate(seed, count)[i]`` is the same scenario on every machine. The distribution (uniform
U(a, b) unless said otherwise; every draw in this order, per scenario):

Vehicle
    mass m ~ U(0.3, 2) kg; arm length L ~ U(0.08, 0.25) m (quad X, centre to rotor axis);
    thrust T_max = r m g with r ~ U(2.5, 5), T_min = U(0.05, 0.2) m g;
    inertia I_xx = I_yy = k m L^2 with k ~ U(0.2, 0.35), I_zz = I_xx U(1.6, 2.0) (the rotor
    masses at L carry most of it); torque limits from the rotors: roll and pitch
    (L / sqrt 2) (T_max - T_min) / 2 (two rotors at T_max/4, two at T_min/4), yaw
    kappa (T_max - T_min) / 2 with kappa ~ U(0.01, 0.02) m (drag moment per thrust);
    roll and pitch limits e ~ U(0.6, pi/2) rad (a quarter of the vehicles exactly pi/2:
    upright only), yaw unlimited (pi).
Deck
    centre at the origin, height 0; heave A ~ U(0, 0.4) m at w ~ U(0.5, 2.5) rad/s;
    roll and pitch U(0, 0.25) rad each at their own w ~ U(0.5, 2.5) rad/s; surge and sway each
    with probability 0.3, U(0.05, 0.3) m at w ~ U(0.3, 1.5) rad/s; every phase ~ U(0, 2 pi).
Start
    at rest, level, yaw 0; horizontal distance ~ U(0.5, 3) m in a direction ~ U(0, 2 pi),
    height above the deck centre ~ U(0.6, 2.5) m.
Obstacle
    with probability 0.3 one sphere between: centre at a point ~ U(0.35, 0.65) of the way from
    the start to the deck centre, lowered by U(0, 0.3) m, clearance ~ U(0.1, 0.3) m, moved away
    along the start-deck line if it comes within clearance + 0.15 m of either end.
Segments
    N ~ integers 40..185 (both included).

:func:`hand_case` is a hand-typed vehicle and deck the planner once failed on, and :func:`infeasible_case` a deck
always tilted beyond its vehicle's Euler limits (it must fail, early, with a reason).
"""

from __future__ import annotations

import math

import numpy as np

from planner.scenario import (G_MPS2, Obstacle, PlannerSettings, PlatformMotion, Scenario, SineTerm, StartState,
                              Vehicle)

UPRIGHT_RAD = 0.5 * math.pi
BENCH_SEED = 2026     # the seed of bench/bench_planner_generated.py's 50 scenarios (docs/planner.md)


def _vehicle(rng: np.random.Generator) -> Vehicle:
    m = rng.uniform(0.3, 2.0)
    arm = rng.uniform(0.08, 0.25)
    t_max = rng.uniform(2.5, 5.0) * m * G_MPS2
    t_min = rng.uniform(0.05, 0.2) * m * G_MPS2
    ixx = rng.uniform(0.2, 0.35) * m * arm * arm
    izz = ixx * rng.uniform(1.6, 2.0)
    kappa = rng.uniform(0.01, 0.02)
    # two rotors at T_max/4 against two at T_min/4, each at L/sqrt(2) from the roll/pitch axis
    tau_xy = arm / math.sqrt(2.0) * (t_max - t_min) / 2.0
    tau_z = kappa * (t_max - t_min) / 2.0
    e = UPRIGHT_RAD if rng.uniform() < 0.25 else rng.uniform(0.6, UPRIGHT_RAD)
    return Vehicle(float(m), (float(ixx), float(ixx), float(izz)), float(t_min), float(t_max),
                   (float(tau_xy), float(tau_xy), float(tau_z)), (float(e), float(e), math.pi))


def _term(rng, amp_lo, amp_hi, w_lo, w_hi) -> tuple[SineTerm, ...]:
    return (SineTerm(float(rng.uniform(amp_lo, amp_hi)), float(rng.uniform(w_lo, w_hi)),
                     float(rng.uniform(0.0, 2.0 * math.pi))),)


def _deck(rng: np.random.Generator) -> PlatformMotion:
    heave = _term(rng, 0.0, 0.4, 0.5, 2.5)
    roll = _term(rng, 0.0, 0.25, 0.5, 2.5)
    pitch = _term(rng, 0.0, 0.25, 0.5, 2.5)
    surge = _term(rng, 0.05, 0.3, 0.3, 1.5) if rng.uniform() < 0.3 else ()
    sway = _term(rng, 0.05, 0.3, 0.3, 1.5) if rng.uniform() < 0.3 else ()
    return PlatformMotion((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), surge=surge, sway=sway, heave=heave,
                          roll=roll, pitch=pitch)


def _start(rng: np.random.Generator) -> StartState:
    d = rng.uniform(0.5, 3.0)
    ang = rng.uniform(0.0, 2.0 * math.pi)
    h = rng.uniform(0.6, 2.5)
    return StartState((float(d * math.cos(ang)), float(d * math.sin(ang)), float(h)))


def _obstacle(rng: np.random.Generator, start: StartState) -> tuple[Obstacle, ...]:
    if rng.uniform() >= 0.3:
        return ()
    p0, p1 = np.asarray(start.position_m), np.zeros(3)
    s = rng.uniform(0.35, 0.65)
    drop = rng.uniform(0.0, 0.3)
    r = rng.uniform(0.1, 0.3)
    line = p1 - p0
    length = float(np.linalg.norm(line))
    # keep both ends outside the sphere with a margin: slide the centre along the line if needed
    margin = r + 0.15
    s = min(max(s, margin / length), 1.0 - margin / length) if length > 2 * margin else 0.5
    c = p0 + s * line - np.array([0.0, 0.0, drop])
    for end in (p0, p1):
        if np.linalg.norm(c - end) < margin:
            c = c + np.array([0.0, 0.0, margin - np.linalg.norm(c - end)])
    return (Obstacle((float(c[0]), float(c[1]), float(c[2])), float(r)),)


def generate(seed: int, count: int) -> list[Scenario]:
    """``count`` scenarios drawn from the module's distribution with ``numpy.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        veh = _vehicle(rng)
        deck = _deck(rng)
        start = _start(rng)
        obs = _obstacle(rng, start)
        n = int(rng.integers(40, 186))
        out.append(Scenario(f"generated-{seed}-{i}", veh, start, deck, obs, PlannerSettings(n),
                            source=f"<generated seed {seed} #{i}>"))
    return out


def hand_case() -> Scenario:
    """The first vehicle and deck a new user typed in: 0.8 kg, thrust 1-25 N, torques 2/2/1 N m,
    Euler limits 1.2 rad; the deck heaves 0.3 m at 0.8 rad/s, rolls 0.25 rad and pitches 0.2 rad;
    start 1.6 m away and 1.6 m above; N = 80. That case gave no inertia: this one is the
    generator's for an 0.17 m arm (k = 0.26)."""
    ixx = 0.26 * 0.8 * 0.17 ** 2
    veh = Vehicle(0.8, (ixx, ixx, 1.8 * ixx), 1.0, 25.0, (2.0, 2.0, 1.0), (1.2, 1.2, 1.2))
    deck = PlatformMotion((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), heave=(SineTerm(0.3, 0.8, 0.0),),
                          roll=(SineTerm(0.25, 0.8, 0.0),), pitch=(SineTerm(0.2, 0.8, 0.0),))
    return Scenario("issue15-hand-case", veh, StartState((-1.6, 0.0, 1.6)), deck, (), PlannerSettings(80),
                    source="<hand case>")


def infeasible_case() -> Scenario:
    """A deck rolling 0.8 +- 0.1 rad under a vehicle limited to 0.6 rad: no touchdown attitude exists."""
    veh = Vehicle(0.7, (8e-3, 8e-3, 1.4e-2), 1.0, 20.0, (1.0, 1.0, 0.3), (0.6, 0.6, math.pi))
    deck = PlatformMotion((0.0, 0.0, 0.3), (0.8, 0.0, 0.0), roll=(SineTerm(0.1, 1.5, 0.0),))
    return Scenario("always-tilted-deck", veh, StartState((-0.8, 0.0, 1.5)), deck, (), PlannerSettings(60),
                    source="<infeasible case>")


def _fmt(x) -> str:
    return repr(float(x))


def scenario_to_toml(sc: Scenario) -> str:
    """The scenario as a scenario file (docs/planner.md "Scenario file"): what ``land plan --scenario``
    reads back into an equal scenario (``load_scenario``). Only the keys a generated scenario uses."""
    v, s, d = sc.vehicle, sc.start, sc.platform
    vec = lambda xs: "[" + ", ".join(_fmt(x) for x in xs) + "]"  # noqa: E731
    lines = [f'name = "{sc.name}"', "", "[vehicle]", f"mass_kg = {_fmt(v.mass_kg)}",
             f"inertia_kgm2 = {vec(v.inertia_kgm2)}", f"thrust_n = {vec((v.thrust_min_n, v.thrust_max_n))}",
             f"torque_nm = {vec(v.torque_max_nm)}", f"euler_limit_rad = {vec(v.euler_limit_rad)}", "",
             "[start]", f"position_m = {vec(s.position_m)}", f"velocity_mps = {vec(s.velocity_mps)}",
             f"euler_rad = {vec(s.euler_rad)}", f"body_rate_radps = {vec(s.body_rate_radps)}", "",
             "[platform]", f"position_m = {vec(d.position_m)}", f"euler_rad = {vec(d.euler_rad)}"]
    for dof in ("surge", "sway", "heave", "roll", "pitch", "yaw"):
        unit = "amplitude_m" if dof in ("surge", "sway", "heave") else "amplitude_rad"
        for t in d.terms(dof):
            lines += ["", f"[[platform.{dof}]]", f"{unit} = {_fmt(t.amplitude)}", f"omega_radps = {_fmt(t.omega_radps)}",
                      f"phase_rad = {_fmt(t.phase_rad)}"]
    for ob in sc.obstacles:
        lines += ["", "[[obstacles]]", f"center_m = {vec(ob.center_m)}", f"clearance_m = {_fmt(ob.clearance_m)}"]
    lines += ["", "[planner]", f"segments = {sc.planner.segments}", ""]
    return "\n".join(lines)
