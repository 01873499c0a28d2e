"""The driver against the emulated drives: real CANopen frames over CAN-over-UDP, every party
on one lockstep clock (conftest): a loaded host cannot move the instants these tests measure.

Times of frames are the sender's clock time when it sent the frame, read by an independent
monitor on the same bus.
"""

from __future__ import annotations

import struct
import threading

import can
import numpy as np
import pytest

from frames import rotation_angle_between
from planner.scenario import load_scenario, scenarios_dir
from rig.bus import CanBus, RigBusError
from rig.config import BusSettings
from rig.kinematics import DeckPose, deck_rotation, inverse_kinematics
from rig.limits import RigLimitError
from rig.profile import scenario_profile
from rig.rig import Rig, RigError
from rig.stream import loop_stats, stream_profile, tracking_errors
from rig.udp_can import encode_message
import timebase
from rig.app import open_rig

RPDO_CW_QUICK_STOP = 0x0002
# frames are stamped with the clock's time of day (about 1.8e9 s): a difference of two stamps is
# good to 0.24 us, so "not before the timeout" holds to this
STAMP_S = 1e-6


def _quick_stop_times(frames, node_ids):
    """First time each node got a controlword quick stop in its RPDO1 (0x200 + id)."""
    out = {}
    for m in frames:
        nid = m.arbitration_id - 0x200
        if nid in node_ids and nid not in out and len(m.data) >= 2 \
                and struct.unpack_from("<H", m.data)[0] == RPDO_CW_QUICK_STOP:
            out[nid] = m.timestamp
    return out


def _frames_with_quick_stops(monitor, node_ids, timeout_s: float = 1.0):
    """The monitor's frames once it has heard a quick stop for each node (its notifier thread can
    be a little behind the rig's under load; bounded wait)."""
    deadline = timebase.monotonic() + timeout_s
    while True:
        frames = monitor.snapshot()
        if set(node_ids) <= set(_quick_stop_times(frames, node_ids)) or timebase.monotonic() > deadline:
            return frames
        timebase.sleep(0.01)


def _prepare(rig, prof):
    rig.home()
    rig.move_to(DeckPose.from_array(prof.poses[0]))


@pytest.fixture
def lab_profile(cfg):
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    return lambda duration_s: scenario_profile(cfg, sc.platform, duration_s, fade_s=1.0, name="lab-deck")


@pytest.fixture
def timers(clock):
    ts = []
    yield ts
    for stop, t in ts:
        stop.set()
        with timebase.released():
            t.join(5.0)


def _after(timers, delay_s, fn):
    """``fn()`` after ``delay_s`` of the clock, from a participant thread (at that very instant)."""
    stop = threading.Event()

    def run():
        with timebase.participant("test-timer"):
            if not timebase.wait_event(stop, delay_s):
                fn()
    t = threading.Thread(target=run, daemon=True)
    timers.append((stop, t))
    timebase.start(t)


def test_home_then_move_reaches_target_within_tolerance(cfg, rig, software_rig):
    assert not any(d.homed for d in rig.drives)
    rig.home()
    assert all(d.homed for d in rig.drives)
    # after homing the drives report the physical position in counts (heave 0 at the switch)
    np.testing.assert_allclose(software_rig.true_joints(), [0.0, 0.0, 0.0], atol=1e-9)
    target = DeckPose(0.18, 0.15, -0.2)
    res = rig.move_to(target)
    q_target = inverse_kinematics(cfg, target)
    q_true = np.array(software_rig.true_joints())
    for i, ax in enumerate(cfg.axes):
        assert abs(q_true[i] - q_target[i]) <= ax.position_tolerance, ax.name
        assert abs(res.joint_error[i]) <= ax.position_tolerance, ax.name
    deck = software_rig.deck_pose()
    assert abs(deck.heave_m - target.heave_m) <= cfg.heave.position_tolerance
    # a servo within its tolerance moves the deck by less than that angle (lever ratio r/d < 1)
    assert rotation_angle_between(deck_rotation(deck.roll_rad, deck.pitch_rad),
                                  deck_rotation(target.roll_rad, target.pitch_rad)) <= cfg.roll.position_tolerance
    assert [s.state for s in rig.status()] == ["OPERATION ENABLED"] * 3


def test_motion_before_homing_is_refused(rig):
    with pytest.raises(RigError, match=r"heave \(node 1\) is not homed"):
        rig.move_to(DeckPose(0.15, 0.0, 0.0))


def test_out_of_range_move_is_refused_before_any_frame(cfg, rig, software_rig, monitor):
    rig.home()
    timebase.sleep(0.05)
    n0 = len(monitor.snapshot())
    targets_before = [d.model._target for d in software_rig.drives.values()]
    rpdo_before = [d.frames_rpdo for d in software_rig.drives.values()]
    with pytest.raises(RigLimitError, match=r"roll .* beyond deck.roll_max_rad .* by 0.0863 rad"):
        rig.move_to(DeckPose(0.15, 0.35 + 0.0863, 0.0))
    timebase.sleep(0.05)
    after = monitor.snapshot()[n0:]
    driver_frames = [m for m in after if 0x201 <= m.arbitration_id <= 0x203 or 0x601 <= m.arbitration_id <= 0x603]
    assert driver_frames == []
    assert any(m.arbitration_id == 0x80 for m in after)          # the bus was alive all along (SYNC)
    assert [d.model._target for d in software_rig.drives.values()] == targets_before
    assert [d.frames_rpdo for d in software_rig.drives.values()] == rpdo_before


def test_emcy_during_profile_latches_quick_stop_within_one_period(cfg, rig, software_rig, monitor, lab_profile, timers):
    prof = lab_profile(4.0)
    _prepare(rig, prof)
    _after(timers, 1.5, lambda: software_rig.drives["heave"].inject_emcy(0x2310))
    res = stream_profile(rig, prof)
    assert not res.completed
    assert "heave (node 1): EMCY 0x2310" in res.stop_reason
    frames = _frames_with_quick_stops(monitor, {1, 2, 3})
    emcy = [m for m in frames if m.arbitration_id == 0x81 and struct.unpack_from("<H", m.data)[0] == 0x2310]
    assert len(emcy) == 1
    qs = _quick_stop_times(frames, {1, 2, 3})
    T = cfg.timing.control_period_s
    for nid in (1, 2, 3):
        assert nid in qs, f"node {nid} got no quick stop"
        assert -STAMP_S <= qs[nid] - emcy[0].timestamp <= T, (nid, qs[nid] - emcy[0].timestamp)
    # no more than the one period's targets already on their way after the EMCY
    late = [m for m in frames if m.arbitration_id in (0x202, 0x203) and m.timestamp > emcy[0].timestamp
            and struct.unpack_from("<H", m.data)[0] == 0x000F]
    assert len(late) <= 2
    timebase.sleep(0.3)
    assert software_rig.drives["roll"].model.state == "QUICK STOP ACTIVE"
    assert software_rig.drives["pitch"].model.state == "QUICK STOP ACTIVE"
    assert software_rig.drives["heave"].model.state == "FAULT"
    assert software_rig.drives["roll"].model.v == 0.0


def test_lost_heartbeat_stops_the_rig_within_two_heartbeat_periods(cfg, rig, software_rig, monitor, lab_profile, timers):
    prof = lab_profile(4.0)
    _prepare(rig, prof)
    _after(timers, 1.5, software_rig.drives["roll"].stop_heartbeat)
    res = stream_profile(rig, prof)
    assert not res.completed and "roll (node 2): heartbeat lost" in res.stop_reason
    frames = _frames_with_quick_stops(monitor, {1, 3})
    t_last_hb = max(m.timestamp for m in frames if m.arbitration_id == 0x702)
    qs = _quick_stop_times(frames, {1, 3})
    hb = cfg.timing.heartbeat_period_s
    for nid in (1, 3):
        dt = qs[nid] - t_last_hb
        # not before the timeout (no spurious stop), and within two heartbeat periods
        assert cfg.timing.heartbeat_timeout_s - STAMP_S <= dt <= 2 * hb, (nid, dt)
    timebase.sleep(0.3)
    assert software_rig.drives["heave"].model.state == "QUICK STOP ACTIVE"


def test_receive_grace_only_when_every_drive_is_quiet(cfg, rig, software_rig):
    # connected, SYNC runs: every drive reports every control period, so no grace now; seen from
    # 50 ms later (nothing heard from anyone for 5 periods) the heartbeats get one more period
    timebase.sleep(0.2)
    now = rig.clock_ns()
    assert rig.receive_grace_s(now) == 0.0
    assert rig.receive_grace_s(now + 50_000_000) == cfg.timing.heartbeat_period_s
    # one drive silent while the others report: no grace, it is that drive
    software_rig.drives["roll"].silent = True
    software_rig.drives["roll"].stop_heartbeat()
    timebase.sleep(0.2)
    assert rig.receive_grace_s() == 0.0
    deadline = timebase.monotonic() + 2.0
    while rig.fault is None and timebase.monotonic() < deadline:
        timebase.sleep(0.01)
    assert rig.fault is not None and "roll (node 2): heartbeat lost" in rig.fault


def test_receive_lag_is_read_from_the_frames_timestamps(cfg, rig, server):
    # a frame that reached the bus 0.1 s before we handle it (a backlog) grants the grace; a frame
    # stamped on another clock (an adapter's uptime) is no measure of lag and grants nothing, even
    # right after a late one (sent back to back: no frame between them resets the lag)
    timebase.sleep(0.2)
    seen = {}

    def at_handling(msg):
        if msg.arbitration_id == 0x7F0:
            seen[msg.data[0]] = (rig.bus.receive_lag_s(), rig.receive_grace_s())
    rig.bus.add_tap(at_handling)
    for tag, stamp in ((1, timebase.time() - 0.1), (2, 12345.0)):
        server._sendto(encode_message(can.Message(arbitration_id=0x7F0, data=bytes([tag])), stamp), server.peers())
    deadline = timebase.monotonic() + 1.0
    while len(seen) < 2 and timebase.monotonic() < deadline:
        timebase.sleep(0.01)
    lag1, grace1 = seen[1]
    assert 0.1 - STAMP_S <= lag1 < 0.1 + 3 * cfg.timing.control_period_s and grace1 == cfg.timing.heartbeat_period_s
    lag2, grace2 = seen[2]
    assert lag2 < 3 * cfg.timing.control_period_s and grace2 == 0.0
    assert rig.fault is None


def test_a_receive_stall_while_streaming_is_not_a_missing_report(cfg, rig, lab_profile, timers):
    # our CAN receive thread stops in the middle of a profile (as a loaded machine did to the dry
    # run's rig process: every frame sent on time, heard 0.19-0.26 s late): no position report is
    # heard for longer than timing.status_timeout_s and the heartbeats age, but the drives were fine
    # and the stream's own loop ran on time; the frames were only queued
    prof = lab_profile(3.0)
    _prepare(rig, prof)
    stall_s = cfg.timing.status_timeout_s + 0.03
    assert stall_s < cfg.timing.status_timeout_s + cfg.timing.heartbeat_period_s
    armed, stalled = threading.Event(), threading.Event()
    in_backlog = []

    def stall_once(can_id, data, timestamp):
        if armed.is_set() and not stalled.is_set():
            timebase.sleep(stall_s)
            stalled.set()

    def first_report_after(msg):
        # the backlog drains in order: its first position report is fresh to the drive that sent
        # it while the others' heartbeats still wait in the queue; the watchdog judging now must
        # still grant the grace (it is our thread that is behind) and must not stop the rig
        if stalled.is_set() and not in_backlog and 0x181 <= msg.arbitration_id <= 0x183:
            in_backlog.append(rig.receive_grace_s())
            rig.check_watchdog()
    rig.bus.network.subscribe(0x181, stall_once)
    rig.bus.add_tap(first_report_after)
    _after(timers, 1.0, armed.set)
    res = stream_profile(rig, prof)
    assert stalled.is_set()
    assert in_backlog == [cfg.timing.heartbeat_period_s]
    assert res.completed and res.stop_reason is None, res.stop_reason


def test_a_drive_that_stops_following_faults_and_stops_the_rig(rig, software_rig, lab_profile, timers):
    prof = lab_profile(4.0)
    _prepare(rig, prof)
    _after(timers, 1.5, software_rig.drives["heave"].stall)
    res = stream_profile(rig, prof)
    assert not res.completed and "EMCY 0x8611" in res.stop_reason     # following error


def test_a_drive_that_stops_reporting_stops_the_rig(cfg, lab_profile):
    """The drive falls silent 1.5 s into the profile (its heartbeat goes on, no more TPDOs): the
    rig stops on the missing position report, the other drives quick-stopped within a period of
    the timeout. On the dry run's lockstep clock (rig.app.open_rig), so a loaded host cannot move
    the instants this measures."""
    prof = lab_profile(4.0)
    frames = []
    T = cfg.timing.control_period_s
    with open_rig(cfg, cfg.bus, True, taps=(frames.append,)) as r:
        _prepare(r, prof)

        def mute():
            with timebase.participant("test-mute"):
                timebase.sleep(1.5)
                r.software_rig.drives["pitch"].silent = True
        with timebase.participant("test-stream"):
            timebase.start(threading.Thread(target=mute, daemon=True))
            res = stream_profile(r, prof)
            timebase.sleep(0.1)
    assert not res.completed and "pitch (node 3): no position report" in res.stop_reason
    t_last = max(m.timestamp for m in frames if m.arbitration_id == 0x183)
    t_unanswered = min(m.timestamp for m in frames if m.arbitration_id == 0x80 and m.timestamp > t_last)
    qs = _quick_stop_times(frames, {1, 2})
    assert set(qs) == {1, 2}, qs
    for nid in (1, 2):
        # judged once per period: on the first or second period after the timeout
        assert cfg.timing.status_timeout_s - STAMP_S <= qs[nid] - t_unanswered <= cfg.timing.status_timeout_s + 2 * T


def test_a_late_loop_slips_then_catches_up_without_bursting_syncs_or_jumping(cfg, rig, monitor, lab_profile):
    """The loop thread stalls 45 ms once (its sleep oversleeps): the profile slips by the lost
    periods, no SYNCs come closer than half a period, no sample is skipped. During the stall the
    drives hold their last target (CSP), so they brake and overshoot; 0.3 s later tracking is
    back within the stated bound. Then the profile plays 20 % faster, ramped, until every SYNC
    carries the sample of its own time again (a deck predicted from mocap keeps its phase)."""
    prof = lab_profile(4.0)
    _prepare(rig, prof)
    calls = {"n": 0}

    def sleep(s):
        calls["n"] += 1
        timebase.sleep(s + (0.045 if calls["n"] == 100 else 0.0))
    heard = []
    res = stream_profile(rig, prof, sleep=sleep, on_disturbed=lambda a, b: heard.append((a, b)))
    n = len(prof.t_s)
    # 45 ms plus the sleep's own wake-up latency (up to 15 ms on a loaded machine): 4 to 6 periods
    assert res.completed and res.slipped_periods in (4, 5, 6)
    assert res.catch_up == 0.2 and res.lag_periods == 0.0              # the lab rig's limits allow 20 %
    tau = res.period_index
    step = np.diff(tau)
    assert tau[0] == 0.0 and tau[-1] == n - 1
    assert np.all(step[:-1] >= 1.0) and np.all(step <= 1.2 + 1e-12)    # no sample skipped, at most 20 % faster
    T_ns = int(round(cfg.timing.control_period_s * 1e9))
    wall = (res.t_sched_ns - res.t_sched_ns[0]) / T_ns      # each SYNC's own instant, in periods
    lost = np.rint(np.diff(wall)) - 1                        # periods lost before each SYNC (a slip)
    assert lost.min() >= 0 and lost.sum() == res.slipped_periods
    j_stall = int(np.argmax(lost))                           # the injected one (others: the host)
    assert lost[j_stall] >= 4
    lag = wall - tau                                         # how far behind its own instant
    assert np.all(lag[:j_stall + 1] == 0.0) and np.all(lag >= -1e-9)
    dlag = np.diff(lag)
    # the lag grows by the periods lost and by nothing else; it shrinks by at most 20 % of a period
    np.testing.assert_allclose(dlag[lost > 0] + step[lost > 0] - 1, lost[lost > 0], atol=1e-9)
    assert np.all((dlag[lost == 0] <= 1e-9) & (dlag[lost == 0] >= -0.2 - 1e-9))
    # back on its schedule in 50 + 49 periods of ramps plus the cruise at 20 % (closed form in
    # test_catch_up) per slip, and at the end
    back = j_stall + 1 + int(np.argmax(lag[j_stall + 1:] <= 1e-9))
    assert lag[back] <= 1e-9 and back - j_stall <= res.slipped_periods / 0.2 + 100 * int(np.sum(lost > 0))
    assert lag[-1] <= 1e-9
    # the flight is told: off schedule from the last SYNC on time before the first stall, until the
    # last SYNC sent behind it; each interval twice, open then closed
    first_back = j_stall + 1 + int(np.argmax(lag[j_stall + 1:] <= 1e-9))
    j_first = int(np.argmax(lost > 0))
    assert heard[0] == (int(res.t_sent_ns[j_first]), None)
    assert len(heard) % 2 == 0 and all(b is None for _, b in heard[0::2])
    assert all(a2 == a1 and b2 is not None and b2 > a2 for (a1, _), (a2, b2) in zip(heard[0::2], heard[1::2]))
    if j_first == j_stall:      # no host stall before the injected one
        assert heard[1][1] == int(res.t_sent_ns[first_back - 1])


def test_drives_stop_by_themselves_when_the_ground_station_goes_silent(cfg, rig, software_rig, monitor):
    rig.home()
    rig.bus.stop_gcs_heartbeat()          # as if this process had died (its bus thread with it)
    timebase.sleep(cfg.timing.gcs_heartbeat_timeout_s + 0.25)
    frames = monitor.snapshot()
    t_last = max(m.timestamp for m in frames if m.arbitration_id == 0x77F)
    for nid, d in zip((1, 2, 3), software_rig.drives.values()):
        emcy = [m for m in frames if m.arbitration_id == 0x80 + nid and struct.unpack_from("<H", m.data)[0] == 0x8130]
        assert len(emcy) == 1, nid
        assert cfg.timing.gcs_heartbeat_timeout_s - STAMP_S <= emcy[0].timestamp - t_last <= cfg.timing.gcs_heartbeat_timeout_s + 0.05
        assert d.model.state == "FAULT"
        # the rig set the reaction, not the drive's default (0x605E 0 in its EDS: power off at once):
        # a lost heartbeat is a fault (0x6007 1), and a fault ramps down on the quick-stop deceleration
        assert (d.model.p(0x6007), d.model.p(0x605E)) == (1, 2), nid
        assert d.node.object_dictionary[0x605E].default == 0


def test_a_normal_close_leaves_the_drives_holding(cfg, rig, software_rig):
    rig.home()
    rig.move_to(DeckPose(0.15, 0.05, 0.05))
    rig.close()                           # ends our heartbeat, after switching the drives' consumer off
    timebase.sleep(cfg.timing.gcs_heartbeat_timeout_s + 0.2)
    assert {d.model.state for d in software_rig.drives.values()} == {"OPERATION ENABLED"}


def test_ctrl_c_in_the_loop_quick_stops_the_rig(rig, software_rig, lab_profile):
    prof = lab_profile(3.0)
    _prepare(rig, prof)
    calls = {"n": 0}

    def sleep(s):
        calls["n"] += 1
        if calls["n"] == 120:
            raise KeyboardInterrupt
        timebase.sleep(s)
    with pytest.raises(KeyboardInterrupt) as e:
        stream_profile(rig, prof, sleep=sleep)
    assert rig.fault == "stopped on Ctrl-C"
    part = e.value.stream_result            # what was played so far, for the run's log
    assert not part.completed and part.stop_reason == "stopped on Ctrl-C"
    assert 100 <= len(part.t_sent_ns) < 120 and np.isfinite(part.measured_counts[:-2]).all()
    timebase.sleep(0.3)
    assert {d.model.state for d in software_rig.drives.values()} == {"QUICK STOP ACTIVE"}


def test_exception_inside_the_rig_session_stops_it(cfg, bus_settings, software_rig):
    with pytest.raises(ZeroDivisionError):
        with Rig(cfg, CanBus(bus_settings).open()) as r:
            r.home()
            1 / 0
    timebase.sleep(0.2)
    assert {d.model.state for d in software_rig.drives.values()} == {"QUICK STOP ACTIVE"}


def test_a_stop_from_another_terminal_latches_the_rig(cfg, bus_settings, rig, software_rig):
    """`rig stop` run elsewhere quick-stops the drives over SDO: the streaming side must latch, or
    its next command would enable the drives again."""
    from rig.app import _probe
    rig.home()
    other = CanBus(bus_settings).open()
    try:
        statuses = _probe(cfg, other, quick_stop=True)
    finally:
        other.close()
    assert [s.state for s in statuses] == ["QUICK STOP ACTIVE"] * 3
    deadline = timebase.monotonic() + 1.0
    while rig.fault is None and timebase.monotonic() < deadline:
        timebase.sleep(0.01)
    assert rig.fault is not None and "left OPERATION ENABLED without our command" in rig.fault
    timebase.sleep(0.3)
    assert {d.model.state for d in software_rig.drives.values()} == {"QUICK STOP ACTIVE"}


def test_error_frame_latches_a_stop(rig, monitor):
    # an error frame as python-can carries it: the flag, and the error class in the id (4: the
    # controller's problems; socketcan's raw CAN_ERR_FLAG bit is not part of it)
    monitor.bus.send(can.Message(is_error_frame=True, arbitration_id=0x00000004, is_extended_id=True, data=b"\0" * 8))
    deadline = timebase.monotonic() + 1.0
    while rig.fault is None and timebase.monotonic() < deadline:
        timebase.sleep(0.01)
    assert rig.fault is not None and "CAN error frame" in rig.fault
    with pytest.raises(RigError, match="rig stopped: CAN error frame"):
        rig.move_to(DeckPose(0.15, 0.0, 0.0))


def test_lab_deck_motion_is_tracked_within_the_stated_error(cfg, lab_profile):
    """Stated error: measured on SYNC k against the command of period k-1 (the CSP pipeline),
    at most the deck's motion in one control period at its peak speed, RMS a quarter of it.

    The statement is for a loop that keeps its period: the rig and the emulated drives run on one
    lockstep clock (the dry run's, rig.app.open_rig), so the host's stalls cannot make it slip."""
    prof = lab_profile(6.0)
    T = cfg.timing.control_period_s
    bound = np.max(np.abs(np.diff(prof.poses, axis=0)), axis=0)    # peak speed x one period (m, rad)

    def check(res, end):
        assert res.completed and res.stop_reason is None, res.stop_reason
        assert len(res.t_sent_ns) == len(prof.t_s)
        tr = tracking_errors(cfg, res)
        assert tr["samples"] >= len(prof.t_s) - 2
        assert np.all(tr["max_abs"] <= bound), (tr["max_abs"], bound)
        assert np.all(tr["rms"] <= 0.25 * bound), (tr["rms"], bound)
        assert loop_stats(res.t_sent_ns, T)["periods"] == len(prof.t_s) - 1
        # it ends where the profile ends: the neutral pose, at rest
        assert abs(end.heave_m - cfg.neutral_heave_m) <= cfg.heave.position_tolerance
        assert rotation_angle_between(deck_rotation(end.roll_rad, end.pitch_rad), np.eye(3)) <= cfg.roll.position_tolerance

    with open_rig(cfg, cfg.bus, True) as r:
        _prepare(r, prof)
        with timebase.participant("test-stream"):
            res = stream_profile(r, prof)
            timebase.sleep(0.1)
        end = r.software_rig.deck_pose()
    assert res.slipped_periods == 0
    check(res, end)


def test_a_profile_not_starting_at_the_rig_pose_is_refused(rig, lab_profile, monitor):
    prof = lab_profile(2.0)
    rig.home()
    rig.move_to(DeckPose(0.2, 0.0, 0.0))
    with pytest.raises(RigError, match="not at the profile's start: heave"):
        stream_profile(rig, prof)


@pytest.mark.parametrize("iface, channel", [("socketcan", "can0"), ("pcan", "PCAN_USBBUS1"), ("slcan", "/dev/ttyACM0")])
def test_hardware_interface_that_is_not_there_is_one_line(iface, channel):
    """No SocketCAN (no AF_CAN), PCAN library or serial adapter here: opening one is a one-line
    RigBusError. Where the hardware exists, this cannot be checked and is skipped."""
    bus = CanBus(BusSettings(iface, channel, 500_000))
    try:
        bus.open()
    except RigBusError as e:
        assert str(e).startswith(f"cannot open CAN bus {iface}:{channel} at 500000 bit/s (") and "\n" not in str(e)
        return
    bus.close()
    pytest.skip(f"{iface}:{channel} exists on this machine")
