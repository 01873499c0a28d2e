"""gcs.phase: the flight's phases, each a function of plain values."""

import numpy as np
import pytest

from gcs.flight_logic import FailsafeLimits, Health, failsafe_cause
from gcs.phase import (DISARM_FORCE_AFTER_S, HANDED_ASK_S, STEPS, ClimbAway, DescentSettings, FailsafeInputs,
                       LandingInputs, Phase, PhaseInputs, PhaseTimes, Track, arming_step, failsafe_step, hover_step,
                       judged_health, landing_step, takeoff_step, touchdown_step)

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


D = DescentSettings()
C = ClimbAway()


def landing(**kw) -> LandingInputs:
    base = dict(phase=Phase.EXECUTE, t_plan_s=1.0, t_f_s=2.0, height_m=0.3, gear_height_m=0.0, follow_h0_m=0.0,
                settling=False, touched_down=False)
    return LandingInputs(**{**base, **kw})


def test_landing_tracks_the_plan_pressed_only_onto_a_seen_deck_without_gear():
    assert landing_step(landing(t_plan_s=None), D).track == Track.START
    s = landing_step(landing(), D)
    assert (s.track, s.next_phase, s.press, s.failsafe) == (Track.PLAN, None, True, None)
    assert landing_step(landing(t_plan_s=2.0), D).track == Track.PLAN          # t_f itself is the plan's
    assert not landing_step(landing(height_m=None), D).press                   # no deck pose this frame
    assert not landing_step(landing(gear_height_m=0.08), D).press              # a landing gear: no press
    from dataclasses import replace
    assert not landing_step(landing(), replace(D, press_depth_m=0.0)).press


def test_resting_on_the_deck_is_the_touchdown_whatever_the_plan():
    for t_plan_s in (None, 0.5, 3.0):
        s = landing_step(landing(t_plan_s=t_plan_s, touched_down=True, phase=Phase.FOLLOW), D)
        assert (s.track, s.next_phase, s.text) == (Track.HERE, Phase.TOUCHDOWN, "touchdown: thrust cut")


@pytest.mark.parametrize("height_m, gear_m, h0_m", [(0.2, 0.0, 0.05), (0.03, 0.0, 0.03), (-0.01, 0.0, 0.0),
                                                    (None, 0.08, 0.08), (0.2, 0.08, 0.13)])
def test_after_the_plan_the_descent_starts_from_where_the_vehicle_is(height_m, gear_m, h0_m):
    """The descent's start height: the vehicle's above the deck, at least 0 and at most 5 cm above
    the height at rest (no climb back to a plan that ended high); the gear's height without a deck pose."""
    t_after = 0.2
    s = landing_step(landing(t_plan_s=2.0 + t_after, height_m=height_m, gear_height_m=gear_m), D)
    assert s.next_phase == Phase.FOLLOW and s.track == Track.FOLLOW
    assert s.follow_h0_m == pytest.approx(h0_m)
    assert s.text == f"plan ended {h0_m * 100:.1f} cm above the deck: descending at {D.descent_mps:g} m/s"
    assert s.follow_height_m == pytest.approx(max(-D.descent_below_m, h0_m - D.descent_mps * t_after))
    assert s.match_attitude                        # within follow_match_s of the plan's end


def test_the_descent_levels_off_after_follow_match_s_unless_settling_and_gives_up_a_second_late():
    h0 = 0.04
    late_s = (h0 + D.descent_below_m) / D.descent_mps + 1.0      # the descent's time and a second
    f = dict(phase=Phase.FOLLOW, follow_h0_m=h0)
    s = landing_step(landing(t_plan_s=2.0 + D.follow_match_s + 0.01, **f), D)
    assert s.next_phase is None and s.track == Track.FOLLOW and not s.match_attitude and s.follow_h0_m == h0
    assert landing_step(landing(t_plan_s=2.0 + D.follow_match_s + 0.01, settling=True, **f), D).match_attitude
    s = landing_step(landing(t_plan_s=2.0 + late_s - 0.01, **f), D)
    assert s.track == Track.FOLLOW and s.follow_height_m == pytest.approx(-D.descent_below_m)   # aims below
    s = landing_step(landing(t_plan_s=2.0 + late_s + 0.01, **f), D)
    assert s.track == Track.NOTHING and s.failsafe[0] == "planner_failed"
    assert s.failsafe[1] == f"no touchdown {late_s + 0.01:.1f} s after the plan's end"


def failsafe(**kw) -> FailsafeInputs:
    base = dict(phase=Phase.CLIMB_AWAY, t_phase_s=0.5, has_fix=True, mocap_fix=True, in_mode=False, armed=True,
                climb_from_m=np.array([1.0, 0.0, 1.0]), climb_to_m=np.array([0.0, 1.0, 1.5]), yaw_rad=0.2)
    return FailsafeInputs(**{**base, **kw})


def test_the_climb_away_flies_a_minimum_jerk_climb_then_lands_and_never_lands_blind():
    s = failsafe_step(failsafe(t_phase_s=0.5 * C.duration_s), C)
    assert s.next_phase is None and s.asks == ()
    assert np.allclose(s.reference.position_m, [0.5, 0.5, 1.25])       # half way at half the time (symmetric)
    assert s.reference.yaw_rad == 0.2
    s = failsafe_step(failsafe(t_phase_s=C.duration_s + 0.5), C)
    assert (s.reference, s.next_phase, s.asks) == (None, Phase.LAND_MODE, ("land",))
    s = failsafe_step(failsafe(t_phase_s=C.duration_s + 0.5, mocap_fix=False), C)
    assert (s.next_phase, s.asks) == (Phase.HOLD_MODE, ("hold",))
    assert "(mocap still stale after the climb)" in s.text
    s = failsafe_step(failsafe(has_fix=False, mocap_fix=False), C)      # no fix of any kind: no setpoint
    assert (s.reference, s.next_phase, s.asks) == (None, Phase.HOLD_MODE, ("hold",))
    assert "(no fresh position fix)" in s.text
    assert failsafe_step(failsafe(has_fix=False), C).next_phase == Phase.LAND_MODE


@pytest.mark.parametrize("phase, mode, shown", [(Phase.LAND_MODE, "land", "LAND"), (Phase.HOLD_MODE, "hold", "Hold")])
def test_land_or_hold_is_asked_until_the_autopilot_shows_it(phase, mode, shown):
    s = failsafe_step(failsafe(phase=phase, t_phase_s=1.0), C)
    assert (s.reference, s.next_phase, s.asks) == (None, None, (mode,))
    s = failsafe_step(failsafe(phase=phase, in_mode=True), C)
    assert (s.next_phase, s.text, s.asks) == (Phase.DONE, f"failsafe handed to the autopilot's {shown}", ())
    assert failsafe_step(failsafe(phase=phase, t_phase_s=HANDED_ASK_S + 0.01), C).next_phase == Phase.DONE
    assert failsafe_step(failsafe(phase=phase, t_phase_s=HANDED_ASK_S), C).next_phase is None
    assert failsafe_step(failsafe(phase=phase, armed=False), C).text == "disarmed"


def test_the_pilots_take_over_ends_any_failsafe_phase_and_asks_nothing():
    for phase in (Phase.CLIMB_AWAY, Phase.LAND_MODE, Phase.HOLD_MODE):
        s = failsafe_step(failsafe(phase=phase, pilot_mode="POSCTL"), C)
        assert (s.reference, s.next_phase, s.asks, s.released) == (None, Phase.DONE, (), "POSCTL")
    s = failsafe_step(failsafe(phase=Phase.DONE, pilot_mode="POSCTL"), C)
    assert (s.next_phase, s.released) == (None, None)


# ---- what the failsafes judge in each phase (gcs.phase.judged_health)

def _all_wrong(**kw):
    base = dict(vehicle_pose_age_s=5.0, deck_pose_age_s=5.0, heartbeat_age_s=0.1, tracking_error_m=1.0,
                waiting_for_plan_s=None, planner_failed=True, rig_fault="drive 1: EMCY", outside_box_m=1.0)
    base.update(kw)
    return Health(**base)


def test_on_the_deck_only_the_link_the_operator_and_the_pilot_are_failsafes():
    lim = FailsafeLimits()
    # mocap gone, the planner dead, the rig faulted, outside the box: none lifts it off the deck
    assert failsafe_cause(judged_health(Phase.TOUCHDOWN, _all_wrong()), lim) is None
    assert failsafe_cause(judged_health(Phase.DONE, _all_wrong()), lim) is None
    assert failsafe_cause(judged_health(Phase.TOUCHDOWN, _all_wrong(link_age_s=1.0)), lim)[0] == "heartbeat_lost"
    assert failsafe_cause(judged_health(Phase.TOUCHDOWN, _all_wrong(interrupted=True)), lim)[0] == "interrupted"
    assert failsafe_cause(judged_health(Phase.TOUCHDOWN, _all_wrong(pilot_mode="POSCTL")), lim)[0] == "pilot_takeover"


@pytest.mark.parametrize("phase, first", [
    (Phase.HOVER, "mocap_stale"), (Phase.EXECUTE, "mocap_stale"), (Phase.FOLLOW, "mocap_stale"),
    (Phase.TAKEOFF, "mocap_stale"), (Phase.ARMING, "left_box")])
def test_in_the_air_every_failsafe_is_judged_the_worst_first(phase, first):
    assert failsafe_cause(judged_health(phase, _all_wrong()), FailsafeLimits())[0] == first


def test_the_planner_counts_while_a_plan_may_be_asked_and_the_rig_while_flying():
    for phase in Phase:
        h = judged_health(phase, _all_wrong())
        assert h.planner_failed == (phase in (Phase.ARMING, Phase.TAKEOFF, Phase.HOVER, Phase.EXECUTE)), phase
        assert (h.rig_fault is not None) == (phase in (Phase.TAKEOFF, Phase.HOVER, Phase.EXECUTE, Phase.FOLLOW)), phase
        assert (h.vehicle_pose_age_s > 0) == (phase not in (Phase.ARMING, Phase.TOUCHDOWN, Phase.DONE)), phase
