"""gcs.phase: the phases before and after the landing, on plain values."""

import numpy as np
import pytest

from gcs.phase import (DISARM_FORCE_AFTER_S, STEPS, Phase, PhaseInputs, PhaseTimes, arming_step, hover_step,
                       takeoff_step, touchdown_step)

T = PhaseTimes()
GROUND = np.array([0.2, -0.1, 0.05])
START = np.array([0.0, 0.0, 2.0])


def inputs(**kw) -> PhaseInputs:
    base = dict(t_phase_s=0.0, p_m=GROUND, yaw_rad=0.3, offboard=False, armed=False, ground_m=GROUND,
                climb_from_m=GROUND, start_m=START)
    return PhaseInputs(**{**base, **kw})


def test_arming_streams_the_ground_then_asks_offboard_then_arm_then_climbs():
    s = arming_step(inputs(t_phase_s=T.offboard_after_s - 0.01), T)
    assert s.asks == () and s.next_phase is None
    np.testing.assert_array_equal(s.reference.position_m, GROUND)
    assert np.all(s.reference.velocity_mps == 0) and s.reference.yaw_rad == 0.3
    assert arming_step(inputs(t_phase_s=T.offboard_after_s), T).asks == ("offboard",)
    assert arming_step(inputs(t_phase_s=5.0, offboard=True), T).asks == ("arm",)
    s = arming_step(inputs(t_phase_s=5.0, offboard=True, armed=True), T)
    assert s.next_phase == Phase.TAKEOFF and s.asks == () and "[0.0, 0.0, 2.0]" in s.text
    # armed but out of OFFBOARD (the pilot's switch): OFFBOARD again, no climb
    assert arming_step(inputs(t_phase_s=5.0, armed=True), T).asks == ("offboard",)


def test_takeoff_climbs_on_a_minimum_jerk_path_then_hovers():
    mid = takeoff_step(inputs(t_phase_s=T.climb_s / 2), T)
    # half way in time is half way in space (the quintic's symmetry), at its top speed 15/8 x mean
    np.testing.assert_allclose(mid.reference.position_m, (GROUND + START) / 2, atol=1e-12)
    np.testing.assert_allclose(mid.reference.velocity_mps, 15 / 8 * (START - GROUND) / T.climb_s, atol=1e-12)
    assert mid.next_phase is None
    end = takeoff_step(inputs(t_phase_s=T.climb_s), T)
    assert end.next_phase == Phase.HOVER
    np.testing.assert_allclose(end.reference.position_m, START, atol=1e-12)


def test_hover_holds_the_start_until_a_plan_waits_and_the_hover_is_long_enough():
    s = hover_step(inputs(t_phase_s=T.hover_min_s - 0.01, plan_waiting=True), T)
    assert s.next_phase is None and not s.drop_plan
    np.testing.assert_array_equal(s.reference.position_m, START)
    s = hover_step(inputs(t_phase_s=T.hover_min_s, plan_waiting=True, plan_taken_over=True), T)
    assert s.next_phase == Phase.EXECUTE and s.drop_plan
    # a plan that took over while hovering, with none waiting: dropped, the hover goes on
    s = hover_step(inputs(t_phase_s=T.hover_min_s, plan_taken_over=True), T)
    assert s.next_phase is None and s.drop_plan


def test_touchdown_cuts_the_thrust_then_disarms_and_forces_it_if_need_be():
    p = np.array([1.0, 1.0, 0.3])
    s = touchdown_step(inputs(t_phase_s=T.cut_thrust_s - 0.01, p_m=p, armed=True), T)
    assert s.asks == () and s.next_phase is None
    np.testing.assert_array_equal(s.reference.position_m, p)
    assert touchdown_step(inputs(t_phase_s=T.cut_thrust_s, p_m=p, armed=True), T).asks == ("disarm",)
    late = T.cut_thrust_s + DISARM_FORCE_AFTER_S + 0.01
    assert touchdown_step(inputs(t_phase_s=late, p_m=p, armed=True), T).asks == ("disarm", "disarm_force")
    s = touchdown_step(inputs(t_phase_s=T.cut_thrust_s, p_m=p, armed=False), T)
    assert s.reference is None and s.next_phase == Phase.DONE and s.landed and s.asks == ()


@pytest.mark.parametrize("phase", [Phase.ARMING, Phase.TAKEOFF, Phase.HOVER, Phase.TOUCHDOWN])
def test_each_phase_before_and_after_the_landing_has_its_step(phase):
    assert STEPS[phase].__name__.startswith(phase.value)
