"""The emulated CiA 402 drive: the pure model against CiA 402 and closed forms, then over the bus."""

from __future__ import annotations

import contextlib
import math
import time
import uuid

import can
import canopen
import pytest

from sim.cia402_emulator import CiA402Emulator, DriveModel, EMCY_FOLLOWING_ERROR, default_eds_path

STATE_MASK = 0x6F


@contextlib.contextmanager
def _on_a_virtual_bus(**emulator_kw):
    """(emulator of node 5, master network) on a fresh python-can virtual bus, closed after."""
    ch = f"test-emu-{uuid.uuid4().hex}"
    emu_net = canopen.Network(can.Bus(interface="virtual", channel=ch, receive_own_messages=False))
    emu_net.connect()
    master = canopen.Network()
    master.connect(interface="virtual", channel=ch, receive_own_messages=False)
    emu = CiA402Emulator(emu_net, 5, name="axis", **emulator_kw)
    try:
        yield emu, master
    finally:
        emu.close()
        master.disconnect()
        emu_net.disconnect()


def _model(params=None):
    m = DriveModel(x=0.0, encoder_offset=0.0)
    base = {(0x607F, 0): 1000, (0x6081, 0): 1000, (0x6083, 0): 4000, (0x6084, 0): 4000, (0x6085, 0): 8000,
            (0x6065, 0): 500, (0x6067, 0): 2, (0x605A, 0): 6, (0x6098, 0): 17, (0x6099, 1): 1000,
            (0x609A, 0): 10000, (0x607C, 0): 0, (0x1006, 0): 10000}
    base.update(params or {})
    m.params.update(base)
    return m


def _enable(m, mode):
    m.write(0x6060, 0, mode)
    for cw in (0x06, 0x07, 0x0F):
        m.controlword(cw)
    assert m.state == "OPERATION ENABLED"


def test_state_machine_statuswords_follow_cia402():
    m = _model()
    seq = [(None, 0x40), (0x06, 0x21), (0x07, 0x23), (0x0F, 0x27), (0x07, 0x23), (0x0F, 0x27), (0x02, 0x07),
           (0x00, 0x40), (0x06, 0x21), (0x00, 0x40)]
    for cw, expected in seq:
        if cw is not None:
            m.controlword(cw)
        assert m.statusword & STATE_MASK == expected, (hex(cw or 0), hex(m.statusword))
    # a fault: fault reaction (0x0F), then FAULT (0x08) once stopped; reset on the rising edge of bit 7
    _enable(m, 1)
    emcy = m.inject_fault(0x2310)
    assert emcy == [(0x2310, 0x03)] and m.statusword & 0x4F == 0x0F
    m.step(0.01)
    assert m.statusword & 0x4F == 0x08
    m.controlword(0x80)
    assert m.controlword(0x80) == [] and m.statusword & 0x4F == 0x40  # edge, not level
    assert m.error_code == 0


def _run_pp(m, target, dt=0.001, t_max=20.0):
    m.write(0x607A, 0, target)
    m.controlword(0x1F)
    m.controlword(0x0F)
    t, vmax, amax, prev_v = 0.0, 0.0, 0.0, 0.0
    while not (m.statusword & 0x0400) and t < t_max:
        m.step(dt)
        t += dt
        vmax = max(vmax, abs(m.v))
        amax = max(amax, abs(m.v - prev_v) / dt)
        prev_v = m.v
    return t, vmax, amax


@pytest.mark.parametrize("distance, expected_s", [
    (5000, 5000 / 1000 + 1000 / 4000),            # trapezoid: d/v + v/a
    (100, 2 * math.sqrt(100 / 4000)),             # triangle: 2 sqrt(d/a)
])
def test_profile_position_time_matches_closed_form(distance, expected_s):
    m = _model()
    _enable(m, 1)
    t, vmax, amax = _run_pp(m, distance)
    assert m.position_actual == distance
    assert t == pytest.approx(expected_s, abs=0.01)
    assert vmax <= 1000 + 1e-9 and amax <= 4000 * 1.001


def test_homing_on_the_negative_switch_sets_the_home_offset():
    m = _model({(0x607C, 0): 777})
    m.x = 1500.0
    m.encoder_offset = 4242.0
    _enable(m, 6)
    m.controlword(0x1F)
    t = 0.0
    while not m.homed and t < 5.0:
        m.step(0.005)
        t += 0.005
    assert m.homed and m.position_actual == 777
    assert t == pytest.approx(1500 / 1000 + 1000 / 10000 / 2, abs=0.02)   # ramp to speed, then cruise
    assert m.statusword & 0x1400 == 0x1400       # homing attained + target reached


def test_csp_reports_last_periods_target_on_sync():
    """Targets latched on SYNC k are reached by SYNC k+1 (a ramp at 300 counts/s, 100 Hz)."""
    m = _model()
    _enable(m, 8)
    T, t = 0.01, 0.0
    errors = []
    for k in range(200):
        m.write(0x607A, 0, int(round(3.0 * k)))
        m.advance_to(t)
        if k > 20:
            errors.append(m.position_actual - round(3.0 * (k - 1)))
        m.sync(t)
        t += T
    assert max(abs(e) for e in errors) <= 1


def _ramp_with_jittered_syncs(m, *, speed=600.0, jitter_s=0.002, periods=100, settle=50):
    """A CSP ramp (``speed`` counts/s, 100 Hz targets on their schedule) whose SYNCs go out
    alternately ``jitter_s`` early and late, as from a master on a loaded host. Returns the drive's
    velocity every 0.5 ms after ``settle`` periods (counts/s) and its cycle's offset from each
    SYNC's schedule (s)."""
    T, t = 0.01, 0.0
    v, cycle_offset_s = [], []
    for k in range(periods):
        t_sync = k * T + (jitter_s if k % 2 else -jitter_s)
        while t + 0.0005 < t_sync:
            t += 0.0005
            m.advance_to(t)
            if k > settle:
                v.append(m.v)
        m.write(0x607A, 0, int(round(speed * k * T)))
        m.advance_to(t_sync)
        t = t_sync
        m.sync(t_sync)
        cycle_offset_s.append(m.cycle_time_s - k * T)
    return v, cycle_offset_s


def test_the_csp_cycle_is_phase_locked_to_the_syncs_not_restarted_by_each(monkeypatch):
    """SYNCs alternately 2 ms early and late move the drive's cycle by SYNC_PLL_GAIN of their
    offset: it settles to K d / (2 - K) either side of the schedule (the PLL's closed form), and the
    axis keeps the ramp's speed within 7 %. Restarted by each SYNC (gain 1, no extrapolation: the
    emulated drives before), the cycle sat on each SYNC, 2 ms off, and the speed swung by over 12 %
    (a ramp's 20 % from one period of 8 ms or 12 ms to the next, through the drive's acceleration
    limit): the deck the dry run's vehicle touched down on jittered so (bench/bench_deck_jitter.py)."""
    import sim.cia402_emulator as emu
    K, d = emu.SYNC_PLL_GAIN, 0.002
    assert 0.0 < K < 1.0
    m = _model()
    _enable(m, 8)
    v, off = _ramp_with_jittered_syncs(m, jitter_s=d)
    for o in off[80:]:
        assert abs(o) == pytest.approx(K * d / (2.0 - K), abs=1e-6)
    assert max(abs(x - 600.0) for x in v) < 0.07 * 600.0

    monkeypatch.setattr(emu, "SYNC_PLL_GAIN", 1.0)
    monkeypatch.setattr(emu, "CSP_EXTRAPOLATE_PERIODS", 0.0)
    m = _model()
    _enable(m, 8)
    v, off = _ramp_with_jittered_syncs(m, jitter_s=d)
    assert all(abs(o) == pytest.approx(d, abs=1e-9) for o in off[80:])
    assert max(abs(x - 600.0) for x in v) > 0.12 * 600.0


def test_a_sync_far_off_the_cycle_relocks_it_and_a_missing_one_is_bridged_for_half_a_period():
    """A master that stood still sends its next SYNC 50 ms late: the cycle re-locks on it (it is
    further than SYNC_PLL_RELOCK periods from where the cycle expected it). A SYNC that does not
    come: the axis goes on at the last period's speed for CSP_EXTRAPOLATE_PERIODS, then holds
    (an acceleration limit high enough that the axis stops where its set-point does)."""
    import sim.cia402_emulator as emu
    m = _model({(0x6083, 0): 10 ** 6})
    _enable(m, 8)
    T = 0.01
    for k in range(30):
        m.write(0x607A, 0, 3 * k)
        m.advance_to(k * T)
        m.sync(k * T)
    assert m.cycle_time_s == pytest.approx(29 * T, abs=1e-9)
    m.advance_to(29 * T + 0.05)
    m.sync(29 * T + 0.05)
    assert m.cycle_time_s == pytest.approx(29 * T + 0.05, abs=1e-12)
    # the ramp's last target, 3 * 29, is where the set-point held in the gap; now a missing SYNC
    m.write(0x607A, 0, 3 * 30)
    m.advance_to(29 * T + 0.06)
    m.sync(29 * T + 0.06)
    m.advance_to(29 * T + 0.06 + 5 * T)
    assert m.demand == pytest.approx(3 * 30 + 3 * emu.CSP_EXTRAPOLATE_PERIODS, abs=0.05)
    assert abs(m.v) < 0.01                      # counts/s: stopped


def _cruising(params):
    m = _model({(0x6081, 0): 1000, (0x6084, 0): 4000, (0x6085, 0): 8000, **params})
    _enable(m, 1)
    m.write(0x607A, 0, 100000)
    m.controlword(0x1F)
    m.controlword(0x0F)
    for _ in range(1000):
        m.step(0.001)                           # cruising at 1000 counts/s by now
    assert m.v == pytest.approx(1000)
    return m


def test_quick_stop_distance_is_v_squared_over_two_a():
    m = _cruising({})
    x0 = m.x
    m.controlword(0x02)
    for _ in range(500):
        m.step(0.001)
    assert m.state == "QUICK STOP ACTIVE" and m.v == 0.0
    assert m.x - x0 == pytest.approx(1000 ** 2 / (2 * 8000), abs=1.0)


@pytest.mark.parametrize("option, distance", [(2, 1000 ** 2 / (2 * 8000)), (1, 1000 ** 2 / (2 * 4000)), (0, 0.0)])
def test_the_fault_reaction_follows_0x605E(option, distance):
    """2: the quick-stop deceleration (0x6085), 1: the profile deceleration (0x6084), then FAULT;
    0: FAULT at once, no controlled ramp."""
    m = _cruising({(0x605E, 0): option})
    x0 = m.x
    m.inject_fault(0x2310)
    for _ in range(500):
        m.step(0.001)
    assert m.state == "FAULT" and m.v == 0.0
    assert m.x - x0 == pytest.approx(distance, abs=1.5)


@pytest.mark.parametrize("option, state, emcy", [(0, "OPERATION ENABLED", []), (1, "FAULT", [(0x8130, 0x11)]),
                                                 (2, "SWITCH ON DISABLED", [(0x8130, 0x11)]),
                                                 (3, "QUICK STOP ACTIVE", [(0x8130, 0x11)])])
def test_a_lost_connection_follows_0x6007(option, state, emcy):
    m = _cruising({(0x6007, 0): option})
    assert m.abort_connection(0x8130, 0x11) == emcy
    for _ in range(500):
        m.step(0.001)
    assert m.state == state


def test_software_limits_clamp_targets():
    m = _model({(0x607D, 1): -50, (0x607D, 2): 300})
    _enable(m, 1)
    _run_pp(m, 5000)
    assert m.position_actual == 300


def test_a_stalled_axis_raises_a_following_error_fault():
    m = _model()
    _enable(m, 1)
    m.stalled = True
    m.write(0x607A, 0, 5000)
    m.controlword(0x1F)
    emcy = []
    for _ in range(2000):
        emcy += m.step(0.001)
        if emcy:
            break
    assert emcy == [(EMCY_FOLLOWING_ERROR, 0x01)]
    assert m.state in ("FAULT REACTION ACTIVE", "FAULT") and m.position_actual == 0


def test_emulator_over_the_bus_sdo_heartbeat_pdo_mapping():
    with _on_a_virtual_bus() as (emu, master):
        node = master.add_node(5, str(default_eds_path()))
        beats = []
        node.nmt.add_heartbeat_callback(beats.append)
        emu.boot()
        assert node.sdo[0x1000].raw == 0x00020192          # CiA 402 drive, device profile 402
        node.sdo[0x1017].raw = 20
        t = node.tpdo[1]
        t.clear()
        t.add_variable(0x6041)
        t.add_variable(0x6064)
        t.trans_type, t.enabled, t.cob_id = 1, True, 0x185
        for m in (node.tpdo[2], node.rpdo[1], node.rpdo[2]):
            m.clear()
            m.cob_id, m.enabled = m.predefined_cob_id, False
        node.tpdo.save()
        node.rpdo.save()
        node.nmt.state = "OPERATIONAL"
        deadline = time.monotonic() + 2.0
        while 5 not in beats and time.monotonic() < deadline:
            time.sleep(0.01)
        assert 127 in beats and 5 in beats                 # pre-operational, then operational
        node.sdo[0x6040].raw = 0x06                        # shutdown over SDO
        got = None
        for _ in range(50):
            master.sync.transmit()
            if t.wait_for_reception(0.05):
                got = (t["Statusword"].raw, t["Position actual value"].raw)
                if got[0] & 0x6F == 0x21:
                    break
        assert got is not None and got[0] & 0x6F == 0x21 and got[1] == emu.model.position_actual


def test_a_following_error_found_while_a_write_is_served_sends_its_emcy():
    """The drive notices its following error while serving a write (the catch-up of its model to
    now): the EMCY goes out then, before any TPDO could show the fault state. It was dropped, and
    the rig saw only "drive entered FAULT REACTION ACTIVE" (once in a clean-clone suite)."""
    now = [100.0]
    with _on_a_virtual_bus(clock=lambda: now[0], model=_model()) as (emu, master):
        node = master.add_node(5, str(default_eds_path()))
        got = []
        node.emcy.add_callback(got.append)
        emu.boot()
        with emu.lock:
            emu.model.params.update(_model().params)   # the pure tests' tuning (following-error window 500)
            _enable(emu.model, 1)
            emu.model.stalled = True
            emu.model.write(0x607A, 0, 5000)
            emu.model.controlword(0x1F)        # a move the jammed axis cannot follow
        now[0] += 2.0                          # the drive's own thread has not advanced it since
        node.sdo[0x6081].raw = 1000            # any write: the model catches up to now first
        deadline = time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [e.code for e in got] == [EMCY_FOLLOWING_ERROR]
        assert emu.model.state in ("FAULT REACTION ACTIVE", "FAULT")


def test_syncs_handled_late_are_recorded_as_a_stand_still():
    """SYNCs the emulator handles late (here: its drive lock held 0.2 s, as a starved process holds
    them) are one stand-still of about that length in ``sync_stalls``; SYNCs on time are none."""
    with _on_a_virtual_bus() as (emu, master):
        node = master.add_node(5, str(default_eds_path()))
        emu.boot()
        node.nmt.state = "OPERATIONAL"
        deadline = time.monotonic() + 2.0
        while emu.node.nmt.state != "OPERATIONAL" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert emu.node.nmt.state == "OPERATIONAL"
        for _ in range(10):
            master.sync.transmit()
            time.sleep(0.01)
        time.sleep(0.05)
        assert emu.sync_stalls == []
        with emu.lock:
            for _ in range(10):
                master.sync.transmit()
                time.sleep(0.02)
        deadline = time.monotonic() + 2.0
        while not emu.sync_stalls and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)
        assert len(emu.sync_stalls) == 1, emu.sync_stalls
        assert 0.12 <= emu.sync_stalls[0][1] <= 0.6, emu.sync_stalls


def test_a_sync_latches_when_it_was_sent_not_when_the_emulator_got_to_it():
    """A drive latches SYNC off the wire; this emulator's thread handles it some milliseconds
    later. Handled 4 ms after the sender stamped it, the CSP cycle starts at the stamp; a frame
    without a sender's stamp (0), or one from a stand-still longer than SYNC_BACKDATE_MAX_S,
    latches when handled."""
    from sim.cia402_emulator import SYNC_BACKDATE_MAX_S
    with _on_a_virtual_bus() as (emu, master):
        emu.node.nmt.state = "OPERATIONAL"
        _enable(emu.model, 8)
        for sent_ago_s, expect_ago_s in ((0.004, 0.004), (0.0, 0.0), (None, 0.0),
                                         (SYNC_BACKDATE_MAX_S + 0.03, 0.0)):
            stamp = 0.0 if sent_ago_s is None else time.time() - sent_ago_s
            before = emu.clock()
            emu._on_sync(0x80, b"", stamp)
            after = emu.clock()
            t = emu.model.sync_time_s
            assert before - expect_ago_s - 1e-3 <= t <= after - expect_ago_s + 1e-3, (sent_ago_s, before, t, after)
            assert before <= emu.model.time_s <= after   # the model itself is advanced to the handling
