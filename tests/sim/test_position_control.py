"""PX4's position controller (sim.position_control) against closed forms, then flying the physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from frames import euler_to_matrix, quat_to_matrix, rotation_angle_between
from sim.autopilot import AttitudeCommand, AutopilotState, autopilot_params_for, autopilot_step
from sim.position_control import (PositionControlParams, PositionControlState, PositionTarget, _constrain_xy,
                                  position_control_step, velocity_setpoint)
from sim.vehicle import RotorParams, VehicleParams, hover_state, step

PRM = PositionControlParams()
G = PRM.g_mps2
HOVER = 0.35
NAN3 = (math.nan,) * 3


def one_step(target, p=(0.0, 0.0, 1.0), v=(0.0, 0.0, 0.0), yaw=0.0, state=PositionControlState(), dt=0.01, prm=PRM):
    return position_control_step(state, target, np.array(p, float), np.array(v, float), yaw, HOVER, dt, prm)


def tilt_of(q) -> float:
    return math.acos(float(np.clip(quat_to_matrix(q)[2, 2], -1.0, 1.0)))


def test_at_the_target_at_rest_it_asks_the_hover_thrust_level_at_the_yaw_set():
    _, out = one_step(PositionTarget(p_world_m=(0.0, 0.0, 1.0), yaw_rad=0.7))
    assert out.thrust_normalized == pytest.approx(HOVER, abs=1e-12)
    assert rotation_angle_between(quat_to_matrix(out.q_world_body), euler_to_matrix((0.0, 0.0, 0.7))) < 1e-9


def test_a_metre_off_in_x_gives_the_p_pull_and_the_tilt_of_its_acceleration():
    _, out = one_step(PositionTarget(p_world_m=(1.0, 0.0, 1.0)))
    assert out.v_sp_world_mps == pytest.approx([PRM.xy_p, 0.0, 0.0])             # MPC_XY_P * 1 m
    a_x = PRM.xy_vel_p * PRM.xy_p                                                  # MPC_XY_VEL_P_ACC * v_sp
    assert out.a_sp_world_mps2 == pytest.approx([a_x, 0.0, 0.0])
    tilt = math.atan2(a_x, G)
    assert tilt_of(out.q_world_body) == pytest.approx(tilt, abs=1e-9)
    assert quat_to_matrix(out.q_world_body)[0, 2] > 0.0                            # leaning towards +x
    assert out.thrust_normalized == pytest.approx(HOVER / math.cos(tilt), rel=1e-9)


@pytest.mark.parametrize("dz, v_expected", [(-10.0, -PRM.z_vel_max_dn_mps), (10.0, PRM.z_vel_max_up_mps),
                                            (0.5, 0.5 * PRM.z_p)])
def test_the_vertical_speed_is_limited_up_and_down(dz, v_expected):
    v_sp = velocity_setpoint(PositionTarget(p_world_m=(0.0, 0.0, 1.0 + dz)), (0.0, 0.0, 1.0), PRM)
    assert v_sp[2] == pytest.approx(v_expected)


def test_a_far_target_is_flown_at_mpc_xy_vel_max_straight_at_it():
    v_sp = velocity_setpoint(PositionTarget(p_world_m=(60.0, 80.0, 1.0)), (0.0, 0.0, 1.0), PRM)
    assert np.linalg.norm(v_sp[:2]) == pytest.approx(PRM.xy_vel_max_mps)
    assert v_sp[:2] / np.linalg.norm(v_sp[:2]) == pytest.approx([0.6, 0.8])


def test_the_feed_forward_is_cut_before_the_position_pull():
    # |(3, 0) + s (0, 20)| = 5 at s = 0.2: the pull kept whole, the feed-forward cut to (0, 4)
    assert _constrain_xy(np.array([3.0, 0.0]), np.array([0.0, 20.0]), 5.0) == pytest.approx([3.0, 4.0])
    assert _constrain_xy(np.array([8.0, 6.0]), np.array([0.0, 20.0]), 5.0) == pytest.approx([4.0, 3.0])
    assert _constrain_xy(np.array([1.0, 0.0]), np.array([0.0, 1.0]), 5.0) == pytest.approx([1.0, 1.0])


def test_a_velocity_setpoint_alone_is_tracked_and_the_tilt_is_limited():
    _, out = one_step(PositionTarget(v_world_mps=(20.0, 0.0, 0.0)))
    assert out.v_sp_world_mps == pytest.approx([PRM.xy_vel_max_mps, 0.0, 0.0])   # the feed-forward, limited
    assert tilt_of(out.q_world_body) == pytest.approx(PRM.tilt_max_rad, abs=1e-9)  # MPC_TILTMAX_AIR


def test_the_vertical_integral_stops_while_the_thrust_is_saturated():
    st = PositionControlState()
    target = PositionTarget(v_world_mps=(0.0, 0.0, 3.0))
    for _ in range(50):
        st, out = one_step(target, v=(0.0, 0.0, -20.0), state=st)     # falling fast: all the thrust there is
        assert out.thrust_normalized == PRM.thr_max
    assert st.vel_int_mps2[2] == 0.0
    st, out = one_step(target, v=(0.0, 0.0, 2.9), state=st)           # not saturated: it integrates again
    assert st.vel_int_mps2[2] == pytest.approx(PRM.z_vel_i * 0.1 * 0.01)


def test_no_yaw_set_holds_the_yaw_it_had_when_it_started():
    st, out = one_step(PositionTarget(p_world_m=(0.0, 0.0, 1.0)), yaw=0.4)
    st, out = one_step(PositionTarget(p_world_m=(0.0, 0.0, 1.0)), yaw=0.9, state=st)
    assert rotation_angle_between(quat_to_matrix(out.q_world_body), euler_to_matrix((0.0, 0.0, 0.4))) < 1e-9


VEHICLE = VehicleParams(0.71, (8.1e-3, 8.1e-3, 14.2e-3), RotorParams(5.0), 0.17)


def fly_to(target: PositionTarget, t_s: float, p0=(0.0, 0.0, 1.0), dt=0.002, control_every=5):
    """The controller at 100 Hz over PX4's inner loops and the physics at 500 Hz."""
    ap = autopilot_params_for(VEHICLE)
    hover = VEHICLE.mass_kg * 9.81 / VEHICLE.thrust_max_n
    s = hover_state(VEHICLE, p0)
    pc, ast, cmd = PositionControlState(), AutopilotState(), None
    speeds = []
    for k in range(int(round(t_s / dt))):
        if k % control_every == 0:
            yaw = math.atan2(quat_to_matrix(s.q_world_body)[1, 0], quat_to_matrix(s.q_world_body)[0, 0])
            pc, out = position_control_step(pc, target, s.p_world_m, s.v_world_mps, yaw, hover, dt * control_every)
            cmd = AttitudeCommand(out.q_world_body, np.array([0.0, 0.0, out.yaw_rate_radps]), out.thrust_normalized)
        ast, u = autopilot_step(ast, cmd, s.q_world_body, s.omega_body_radps, dt, ap)
        s = step(s, u, VEHICLE, dt).state
        speeds.append(float(np.linalg.norm(s.v_world_mps)))
    return s, speeds


def test_flying_the_physics_it_settles_on_a_position_target():
    s, speeds = fly_to(PositionTarget(p_world_m=(1.0, -0.5, 1.5), yaw_rad=0.3), 10.0)
    assert np.linalg.norm(s.p_world_m - [1.0, -0.5, 1.5]) < 0.02
    assert np.linalg.norm(s.v_world_mps) < 0.02
    assert max(speeds) < PRM.xy_vel_max_mps
    assert rotation_angle_between(quat_to_matrix(s.q_world_body), euler_to_matrix((0.0, 0.0, 0.3))) < math.radians(1.0)


def test_flying_the_physics_it_holds_a_velocity_target():
    s, _ = fly_to(PositionTarget(v_world_mps=(0.5, 0.0, 0.2)), 6.0)
    assert s.v_world_mps == pytest.approx([0.5, 0.0, 0.2], abs=0.02)
