"""gcs.modes against pymavlink's own mode tables and its PX4 mode interpreter."""

from pymavlink import mavutil

from gcs.modes import APM_COPTER, PX4_AUTO_SUB, PX4_MAIN, apm_mode_name, px4_custom_mode, px4_mode_name

# pymavlink's short names for PX4's AUTO sub modes and the one it spells differently
_PYMAVLINK_AUTO = {"FOLLOW_TARGET": "FOLLOWME"}


def test_every_px4_mode_pymavlink_knows_reads_as_pymavlink_reads_it():
    seen = 0
    for name, (_base, main, sub) in mavutil.px4_map.items():
        custom = px4_custom_mode(main, sub)
        ours = px4_mode_name(custom)
        theirs = mavutil.interpret_px4_mode(0, custom)
        if main == PX4_MAIN["AUTO"]:
            assert ours.startswith("AUTO."), ours
            short = ours[len("AUTO."):]
            assert _PYMAVLINK_AUTO.get(short, short) == theirs == name, (ours, theirs, name)
        else:
            assert ours == theirs == name, (ours, theirs, name)
        seen += 1
    assert seen == len(mavutil.px4_map) >= 14


def test_the_numbers_are_px4s_and_unknown_ones_say_so():
    assert px4_custom_mode(PX4_MAIN["OFFBOARD"]) == 6 << 16 == 393216
    assert px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LAND"]) == (4 << 16) | (6 << 24)
    assert px4_mode_name(px4_custom_mode(10)) == "TERMINATION"
    assert px4_mode_name(px4_custom_mode(4, 9)) == "AUTO.PRECLAND"
    assert px4_mode_name(px4_custom_mode(42)) == "MAIN42"
    assert px4_mode_name(px4_custom_mode(4, 42)) == "AUTO.SUB42"


def test_arducopter_modes_are_pymavlinks_both_ways():
    assert APM_COPTER["GUIDED_NOGPS"] == 20 and APM_COPTER["LAND"] == 9 and APM_COPTER["LOITER"] == 5
    for num, name in mavutil.mode_mapping_acm.items():
        assert apm_mode_name(num) == name and APM_COPTER[name] == num
    assert apm_mode_name(250) == "MODE250"
