"""What `land fly` plans: the scenario's problem tightened so that a real vehicle can track it.

The paper's problem (eq. 24) bounds thrust and torques apart and nothing else, and its optimum is
bang-bang: thrust at T_min or T_max with full torques and body rates of 10-35 rad/s. A quadrotor
makes thrust and torques with the same four rotors, its rotors lag, and its rate loop saturates:
such a plan asks negative or over-limit rotor thrust on nearly every sample (bench/RESULTS.md).
:func:`flyable` adds what the vehicle needs, each as data with units in :class:`FlightEnvelope`:
per-rotor thrust bounds (quad-X geometry), body-rate, jerk and angular-acceleration limits where
the scenario sets none or looser ones, and a touchdown approach (planner.scenario.Approach) that
keeps the rotors clear of the deck. Pure: scenario in, scenario out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from planner.scenario import G_MPS2, Approach, Scenario


@dataclass(frozen=True)
class FlightEnvelope:
    """Limits a plan must keep to be flown (defaults: a ~0.5-0.7 kg lab quadrotor, PX4 inner loops)."""

    arm_length_m: float = 0.17                   # centre to rotor axis, X configuration
    yaw_moment_per_thrust_m: float = 0.016       # rotor drag moment per thrust (N m / N)
    body_rate_limit_radps: tuple[float, float, float] = (3.0, 3.0, 3.0)   # what the rate loop follows closely
    jerk_limit_mps3: tuple[float, float, float] = (20.0, 20.0, 40.0)      # rotor lag: thrust cannot jump
    # what the attitude loop follows: the torque bound becomes at most I * this (rad/s^2); a plan
    # that swings its rates faster than the loop can follow touches the deck at the attitude it lags
    angular_accel_limit_radps2: tuple[float, float, float] = (15.0, 15.0, 8.0)
    # sink at most 0.05 m/s + h / 0.5 s: the touchdown speed aim with room for model error. No
    # final tilt window (Approach.final_tilt_rad): over a rolling deck it stalls IPOPT or makes the
    # plan swing its attitude before it; the terminal constraint matches the deck's attitude at t_f.
    approach: Approach = Approach(0.05, 0.5)
    # A cost on the thrust axis's tilt from the deck normal over the plan's last align_window_s
    # (Approach.final_align_cost_s), for decks heaving at least align_from_heave_mps (peak, the sum
    # of the heave terms' A omega): on a fast deck a few millimetres of tracking error along the
    # normal are a tenth of a second early, so the plan must be near the deck's attitude before t_f.
    # A slow deck is touched at t_f, where the cone and the rotor clearance hold the attitude already.
    align_cost_s: float = 30.0
    align_window_s: float = 0.4
    align_from_heave_mps: float = 0.5
    # What a plan may use of the thrust: at least hover_fraction_min of the hover thrust m g, at most
    # max_fraction of T_max (per rotor with the geometry); the rest is the feedback's (wind, model
    # error): at the rotor limits the mixer saturates and attitude control is lost.
    hover_fraction_min: float = 0.85
    max_fraction: float = 0.8
    # Keep the rotors clear of the deck (Approach.clearance_radius_m = the arm length): without it a
    # plan may swing into the deck's attitude millimetres above it and a rotor touches first
    # (bench/bench_touchdown.py). Where it does not solve, the plan is made without it
    # (planner.api.solve_cold).
    deck_clearance: bool = True


def _tighter(a, b):
    return b if a is None else tuple(min(x, y) for x, y in zip(a, b))


def flyable(scenario: Scenario, envelope: FlightEnvelope = FlightEnvelope()) -> Scenario:
    """``scenario`` with the envelope's limits added (the tighter of the scenario's and the envelope's)."""
    v = scenario.vehicle
    vehicle = replace(v,
                      thrust_min_n=max(v.thrust_min_n, envelope.hover_fraction_min * v.mass_kg * G_MPS2),
                      thrust_max_n=envelope.max_fraction * v.thrust_max_n,
                      arm_length_m=v.arm_length_m if v.arm_length_m is not None else envelope.arm_length_m,
                      yaw_moment_per_thrust_m=(v.yaw_moment_per_thrust_m if v.arm_length_m is not None
                                               else envelope.yaw_moment_per_thrust_m),
                      body_rate_limit_radps=_tighter(v.body_rate_limit_radps, envelope.body_rate_limit_radps),
                      jerk_limit_mps3=_tighter(v.jerk_limit_mps3, envelope.jerk_limit_mps3),
                      torque_max_nm=_tighter(v.torque_max_nm, tuple(i * a for i, a in zip(
                          v.inertia_kgm2, envelope.angular_accel_limit_radps2))))
    approach = scenario.planner.approach
    if approach is None:
        approach = envelope.approach
        heave_mps = sum(abs(t.amplitude * t.omega_radps) for t in scenario.platform.heave)
        if heave_mps >= envelope.align_from_heave_mps and approach.final_align_cost_s == 0.0:
            approach = replace(approach, final_align_cost_s=envelope.align_cost_s,
                               final_align_window_s=envelope.align_window_s)
    if approach.terminal_height_m == 0.0 and v.gear_height_m > 0.0:
        # the plan ends with the gear on the deck: the origin that high above it (the touchdown's band)
        approach = replace(approach, terminal_height_m=v.gear_height_m)
    if envelope.deck_clearance and approach.clearance_radius_m is None:
        approach = replace(approach, clearance_radius_m=vehicle.arm_length_m)
    planner = replace(scenario.planner, approach=approach)
    return replace(scenario, vehicle=vehicle, planner=planner)
