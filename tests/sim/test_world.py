"""The dry-run world (sim/world.py): vehicle, mocap and rig as three processes on 127.0.0.1.

The ground-station side uses plain pymavlink, gcs.mocap.MocapClient and rig.app.open_rig over
the udp CAN bus, as `land fly --dry-run` will. Every port is ephemeral, nothing multicasts,
every wait is bounded, and every process is reaped (fixtures stop the world even on failure).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import timebase

import frames
from gcs.mocap import MocapClient, MocapConfig
from planner.scenario import load_scenario, scenarios_dir
from rig.app import open_rig, plan_scenario
from rig.kinematics import DeckPose, deck_world_pose
from rig.limits import RigLimitError
from rig.config import default_rig_path, load_rig
from sim.mavlink_vehicle import PX4_AUTO_SUB, PX4_MAIN, mavlink2
from sim.truth_feed import TruthReceiver, TruthSample, TruthSender, decode, encode
from sim.vehicle import Surfaces, hover_state, step, vehicle_params_from_scenario
from sim.world import DryRunWorld, LiveDeck, WorldError, dry_run_rig_config

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def lab_deck():
    return load_scenario(scenarios_dir() / "lab-deck.toml")


def _wait(pred, timeout_s: float, every_s: float = 0.02):
    """Poll ``pred`` for ``timeout_s`` of the world's clock (a lockstep world's while one runs: a
    loaded host slows it, and the wait with it)."""
    deadline = timebase.monotonic() + timeout_s
    while timebase.monotonic() < deadline:
        v = pred()
        if v:
            return v
        timebase.sleep(every_s)
    return pred()


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # a zombie is gone for our purpose only once reaped; ours are reaped by stop()/kill()
    return Path(f"/proc/{pid}/stat").exists() and Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"


# ---------------------------------------------------------------- the truth feed (no processes)

def test_truth_feed_round_trip_latest_interpolation_and_hold():
    rx = TruthReceiver()
    tx = TruthSender([rx.address])
    try:
        q0 = frames.euler_to_quat((0.0, 0.0, 0.0))
        t0 = time.monotonic_ns()
        tx.send("deck", t0, (1.0, 2.0, 0.3), q0, (0.0, 0.0, 0.5), (0.0, 0.0, 1.0))
        tx.send("deck", t0 + 10_000_000, (1.0, 2.0, 0.305), q0, (0.0, 0.0, 0.5), (0.0, 0.0, 1.0))
        tx.send("deck", t0 + 5_000_000, (9.0, 9.0, 9.0), q0)          # older than the newest: dropped
        tx.send("vehicle", t0, (-0.8, 0.0, 0.0), q0)
        _wait(lambda: rx.poll() or (rx.received + rx.out_of_order) >= 4, 1.0)
        assert set(rx.names()) == {"deck", "vehicle"} and rx.out_of_order == 1
        last = rx.latest("deck")
        assert last.t_ns == t0 + 10_000_000 and last.p_world_m[2] == pytest.approx(0.305)
        mid = rx.at("deck", t0 + 5_000_000)
        assert mid.p_world_m[2] == pytest.approx(0.3025)
        ahead = rx.at("deck", t0 + 30_000_000, extrapolate_s=0.05)     # 20 ms past: p + v dt, yaw + r dt
        assert ahead.p_world_m[2] == pytest.approx(0.315)
        R = frames.quat_to_matrix(ahead.q_world_body)
        assert frames.rotation_angle_between(R, frames.euler_to_matrix((0, 0, 0.02))) < 1e-9
        held = rx.at("deck", t0 + 1_000_000_000, extrapolate_s=0.05)  # long silent: held where the extrapolation ended
        assert held.p_world_m[2] == pytest.approx(0.305 + 0.5 * 0.05) and not held.v_world_mps.any()
        assert rx.at("nothing", t0) is None
    finally:
        rx.close()
        tx.close()


def test_truth_datagrams_encode_decode_and_refuse_junk():
    s = TruthSample("vehicle", 123, np.array([1.0, 2, 3]), np.array([1.0, 0, 0, 0]), np.array([0.1, 0, 0]),
                    np.array([0, 0, 0.2]))
    back = decode(encode(s))
    assert back.name == "vehicle" and back.t_ns == 123
    np.testing.assert_array_equal(back.p_world_m, s.p_world_m)
    np.testing.assert_array_equal(back.omega_world_radps, s.omega_world_radps)
    for junk in (b"", b"TRU1", encode(s)[:-1], b"XXXX" + encode(s)[4:]):
        with pytest.raises(ValueError):
            decode(junk)
    with pytest.raises(ValueError, match="body name"):
        encode(TruthSample("", 0, s.p_world_m, s.q_world_body, s.v_world_mps, s.omega_world_radps))


class _Clock:
    """The two attributes of SimVehicleEndpoint that LiveDeck maps vehicle time with."""

    def __init__(self, t0_s: float):
        self.t0_s, self.sim_t0 = t0_s, 0.0


def test_the_vehicle_touches_down_on_the_deck_the_feed_reports_and_rides_it(lab_deck):
    """sim.vehicle with Surfaces(deck_provider=LiveDeck): contact follows the fed deck pose."""
    rx = TruthReceiver()
    tx = TruthSender([rx.address])
    try:
        t0_s = time.monotonic()
        q_deck = frames.euler_to_quat((0.1, 0.0, 0.0))

        def feed(t_s: float, z: float, vz: float = 0.0):
            tx.send("deck", int((t0_s + t_s) * 1e9), (0.0, 0.0, z), q_deck, (0.0, 0.0, vz))

        for k in range(-10, 1):
            feed(k * 0.004, 0.4)
        _wait(lambda: rx.poll() or rx.latest("deck") is not None and rx.latest("deck").t_ns >= int(t0_s * 1e9), 1.0)
        deck = LiveDeck(rx)
        deck.endpoint = _Clock(t0_s)
        params = vehicle_params_from_scenario(lab_deck.vehicle)
        surf = Surfaces(ground_z_m=0.0, deck_provider=deck, deck_top_m=1.0)
        s = hover_state(params, (0.05, 0.0, 0.7), t_s=0.0)
        event = None
        for _ in range(1000):                      # rotors off: it falls onto the tilted deck
            r = step(s, np.zeros(4), params, 0.002, surfaces=surf)
            s = r.state
            if r.event is not None:
                event = r.event
                break
        assert event is not None and event.surface == "deck"
        assert event.position_error_plane_m == pytest.approx(0.05, abs=0.01)
        assert event.tilt_error_rad == pytest.approx(0.1, abs=0.02)
        assert s.p_world_m[2] == pytest.approx(0.4, abs=1e-3)   # x is along the roll axis: no height change
        t_land = s.t_s
        for k in range(1, 60):                     # the deck rises 0.1 m: the landed vehicle rides it
            feed(t_land + k * 0.004, 0.4 + min(0.1, k * 0.004 * 0.5), 0.5 if k * 0.004 * 0.5 < 0.1 else 0.0)
        _wait(lambda: rx.poll() or rx.latest("deck").t_ns >= int((t0_s + t_land + 59 * 0.004) * 1e9), 1.0)
        for _ in range(150):
            s = step(s, np.zeros(4), params, 0.002, surfaces=surf).state
        assert s.landed and s.p_world_m[2] == pytest.approx(0.5, abs=2e-3)
    finally:
        rx.close()
        tx.close()



def test_the_deck_the_vehicle_sits_on_is_the_deck_at_that_instant():
    """A deck sinking at 0.3 m/s and rolling at 0.5 rad/s, fed at the rig's 250 Hz: LiveDeck gives
    its pose at the instant asked (as mocap reports it), not the pose 8 ms earlier that it
    interpolates between samples (2.4 mm higher: the vehicle touched that much early)."""
    rx = TruthReceiver()
    tx = TruthSender([rx.address])
    try:
        t0_s = time.monotonic()
        vz, wx = -0.3, 0.5

        def pose(t_s):
            return np.array([0.0, 0.0, 0.4 + vz * t_s]), frames.euler_to_quat((wx * t_s, 0.0, 0.0))

        n = 26
        for k in range(n):                          # 0 .. 0.1 s
            p, q = pose(k * 0.004)
            tx.send("deck", int((t0_s + k * 0.004) * 1e9), p, q, (0.0, 0.0, vz), (wx, 0.0, 0.0))
        _wait(lambda: rx.poll() or rx.latest("deck") is not None
              and rx.latest("deck").t_ns >= int((t0_s + (n - 1) * 0.004) * 1e9), 1.0)
        deck = LiveDeck(rx)
        deck.endpoint = _Clock(t0_s)
        for t_s in (0.05, 0.0571, 0.09):
            got = deck(t_s)
            p, q = pose(t_s)
            assert np.linalg.norm(got.p_world_m - p) < 1e-6, (t_s, got.p_world_m - p)
            assert frames.rotation_angle_between(got.R_world_deck, frames.quat_to_matrix(q)) < 1e-6
            np.testing.assert_allclose(got.v_world_mps, [0.0, 0.0, vz], atol=1e-12)
    finally:
        rx.close()
        tx.close()

# ---------------------------------------------------------------- the rig of a dry run (no processes)

def test_dry_run_rig_plays_lab_deck_and_paper_fig6(lab_deck):
    lab = load_rig(default_rig_path())
    # lockstep (the default): the rig file's own watchdogs, as on the real rig
    assert dry_run_rig_config(lab_deck) == replace(lab, name="lab-rig-dry-run")
    assert DryRunWorld(lab_deck, workdir=Path("unused"), clock_rate=0.0).rig_config.timing == lab.timing
    cfg = dry_run_rig_config(lab_deck, lockstep=False)
    assert DryRunWorld(lab_deck, workdir=Path("unused"), clock_rate=None).rig_config == cfg
    assert cfg.name == "lab-rig-dry-run" and cfg.limits == lab.limits and cfg.heave == lab.heave
    # free-running: a lost emulated heartbeat is noticed as soon as the lab rig's own rule has it (< 2 of its
    # periods), while the emulated drives beat twice as often: one beat late by a whole lab period
    # (measured under load) is not a loss
    assert cfg.timing.heartbeat_timeout_s < 2 * lab.timing.heartbeat_period_s
    assert cfg.timing.heartbeat_timeout_s - cfg.timing.heartbeat_period_s >= lab.timing.heartbeat_period_s
    plan_scenario(cfg, lab_deck, 60.0)
    fig6 = load_scenario(scenarios_dir() / "paper-fig6.toml")
    with pytest.raises(RigLimitError):
        plan_scenario(lab, fig6, 60.0)                           # +-1 m heave, +-0.6 rad: not the lab's rig
    assert dry_run_rig_config(fig6).timing == lab.timing       # a sized rig keeps the lab's watchdogs too
    big = dry_run_rig_config(fig6, lockstep=False)
    assert big.name == "sized-paper-fig6-dry-run" and big.world_position_m == (1.0, 1.0, 0.0)
    prof = plan_scenario(big, fig6, 60.0)                        # passes every limit
    p, _ = deck_world_pose(big, DeckPose.from_array(prof.poses[int(np.pi / 2 / prof.period_s)]))
    assert p[2] == pytest.approx(1.0, abs=0.01)                 # the deck's world height is the scenario's


# ---------------------------------------------------------------- the world (three processes)

@pytest.fixture(scope="module")
def world(lab_deck, tmp_path_factory):
    w = DryRunWorld(lab_deck, workdir=tmp_path_factory.mktemp("world"))
    try:
        w.start(timeout_s=20.0)
        yield w
    finally:
        w.stop()


@pytest.fixture
def mav(world):
    mavutil = mavlink2()
    conn = mavutil.mavlink_connection(world.endpoints.mavlink_url, source_system=255, source_component=190)
    yield conn
    conn.close()


def _heartbeat(conn, timeout_s: float = 5.0):
    """Speak first (udpin vehicle), then wait for the vehicle's heartbeat."""
    R = conn.mav
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        R.heartbeat_send(6, 8, 0, 0, 4)   # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, active
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
        if m is not None and m.get_srcSystem() == 1:
            return m
    return None


@pytest.fixture
def mocap(world):
    host, port = world.endpoints.natnet_server
    c = MocapClient(MocapConfig(server_ip=host, command_port=port)).start()
    yield c
    c.close()


def _tracked(client, name):
    st = client.snapshot().body(name)
    return None if st is None or st.last_tracked is None else st.last_tracked


def test_world_endpoints_and_processes(world):
    ep = world.endpoints
    assert ep.mavlink_url.startswith("udpout:127.0.0.1:") and ep.natnet_server[0] == "127.0.0.1"
    assert dict(ep.natnet_bodies) == {"vehicle": 1, "deck": 2}
    assert ep.rig_bus.interface == "udp" and ep.rig_bus.channel.startswith("127.0.0.1:")
    assert ep.rig_config.bus == ep.rig_bus and ep.rig_config.name == "lab-rig-dry-run"
    assert world.alive() == {"mocap": True, "vehicle": True, "rig": True}
    rep = world.read_vehicle_report()
    assert rep["written_on"] == "start" and rep["contacts"] == [] and rep["state"]["landed_on"] == "ground"
    assert rep["history"][0]["armed"] is False


def test_the_vehicle_heartbeats_over_mavlink(world, mav):
    hb = _heartbeat(mav)
    assert hb is not None, "no HEARTBEAT from the vehicle within 5 s"
    assert hb.autopilot == mavlink2().mavlink.MAV_AUTOPILOT_PX4
    assert not hb.base_mode & 128                               # disarmed


def test_mocap_sees_both_bodies_and_the_vehicle_where_mavlink_says(world, mav, mocap):
    assert _heartbeat(mav) is not None
    lp = mav.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=3.0)
    assert lp is not None
    p_mavlink_world = frames.ned_to_enu([lp.x, lp.y, lp.z])
    assert _wait(lambda: _tracked(mocap, "vehicle") and _tracked(mocap, "deck"), 3.0)
    v = _tracked(mocap, "vehicle")
    assert v.id == 1 and _tracked(mocap, "deck").id == 2
    # the vehicle rests on the ground: no motion between the two samples, no mocap noise by default
    np.testing.assert_allclose(v.p_world_m, p_mavlink_world, atol=1e-4)
    np.testing.assert_allclose(v.p_world_m, [-0.8, 0.0, 0.0], atol=1e-4)   # below lab-deck's start


def test_the_deck_in_mocap_follows_the_rig_commanded_over_udp_can(world, mocap):
    ep = world.endpoints
    target = DeckPose(0.20, 0.15, -0.10)
    with open_rig(ep.rig_config, ep.rig_bus, dry_run=False) as rig:
        rig.home()
        res = rig.move_to(target)
        measured = rig.measured_pose()
    p_want, q_want = deck_world_pose(ep.rig_config, target)
    p_meas, q_meas = deck_world_pose(ep.rig_config, measured)

    def settled():
        d = _tracked(mocap, "deck")
        return d if d is not None and abs(d.p_world_m[2] - p_want[2]) < 1e-3 else None
    d = _wait(settled, 2.0)
    assert d is not None, f"mocap deck at {_tracked(mocap, 'deck')}, expected {p_want}"
    # Tolerance: the drives stop within their target windows (heave 0.5 mm; servos 3 mrad, which
    # the lab's 2:1 linkage (50 mm horn, 100 mm attachment) makes ~1.5 mrad of deck angle each);
    # mocap has no noise here and the deck is at rest, so latency does not matter.
    np.testing.assert_allclose(d.p_world_m, p_want, atol=1e-3)
    ang = frames.rotation_angle_between(frames.quat_to_matrix(d.q_world_body), frames.quat_to_matrix(q_want))
    assert ang < 4e-3
    # against what the drives report (their encoders): the same deck up to float32 on the wire
    np.testing.assert_allclose(d.p_world_m, p_meas, atol=1e-4)
    ang = frames.rotation_angle_between(frames.quat_to_matrix(d.q_world_body), frames.quat_to_matrix(q_meas))
    assert ang < 1e-3 and max(abs(e) for e in res.joint_error) < 3e-3


def _set_mode_land(conn):
    conn.mav.command_long_send(1, 1, 176, 0, 1, PX4_MAIN["AUTO"], PX4_AUTO_SUB["LAND"], 0, 0, 0, 0)


def test_landing_on_the_rigs_deck_is_reported_and_the_vehicle_rides_it_then_kill_and_stop(lab_deck, tmp_path):
    """A vehicle holding above the deck (test start) lands in AUTO.LAND on the deck the rig
    holds; touchdown is reported against that deck; the rig then lowers the deck and the landed
    vehicle goes down with it (in mocap). Then failsafe kills and a clean stop."""
    w = DryRunWorld(lab_deck, workdir=tmp_path, vehicle_hover_at_m=(0.05, -0.05, 0.9))
    try:
        ep = w.start(timeout_s=20.0)
        mavutil = mavlink2()
        conn = mavutil.mavlink_connection(ep.mavlink_url, source_system=255, source_component=190)
        host, port = ep.natnet_server
        mc = MocapClient(MocapConfig(server_ip=host, command_port=port)).start()
        try:
            assert _heartbeat(conn) is not None
            with open_rig(ep.rig_config, ep.rig_bus, dry_run=False) as rig:
                rig.home()
                rig.move_to(DeckPose(0.20, 0.1, 0.0))           # deck centre at z 0.37, rolled 0.1 rad
                _set_mode_land(conn)
                rep = _wait(lambda: (r := w.read_vehicle_report())["contacts"] and r, 8.0, 0.05)
                assert rep, "no touchdown within 8 s"
                ev = rep["contacts"][0]
                assert ev["surface"] == "deck", ev
                assert ev["position_error_plane_m"] < 0.1             # it held at (0.05, -0.05)
                assert -1.0 < ev["relative_normal_speed_mps"] < -0.2  # MPC_LAND_SPEED 0.7 m/s
                assert ev["tilt_error_rad"] == pytest.approx(0.1, abs=0.05)   # level vehicle, rolled deck
                assert rep["written_on"] == "touchdown" and rep["state"]["landed_on"] == "deck"
                # disarmed after COM_DISARM_LAND (2 s): no thrust left to lift off when the deck moves
                assert _wait(lambda: not w.read_vehicle_report()["armed"], 5.0, 0.05)
                z0 = _tracked(mc, "vehicle").p_world_m[2]
                rig.move_to(DeckPose(0.10, 0.1, 0.0))           # the deck goes down 0.1 m
                assert _wait(lambda: abs(_tracked(mc, "vehicle").p_world_m[2] - (z0 - 0.1)) < 3e-3, 2.0), \
                    (z0, _tracked(mc, "vehicle").p_world_m)
                assert len(w.read_vehicle_report()["contacts"]) == 1   # it rode the deck, no bounce
            w.kill("mocap")
            assert w.alive() == {"mocap": False, "vehicle": True, "rig": True}
            assert _wait(lambda: mc.snapshot().is_stale("vehicle", timebase.monotonic_ns()), 2.0)
            w.kill("vehicle")
            assert not w.alive()["vehicle"]
            assert w.read_vehicle_report()["contacts"][0]["surface"] == "deck"   # the touchdown report stays
        finally:
            mc.close()
            conn.close()
    finally:
        w.stop()
    assert w.alive() == {"mocap": False, "vehicle": False, "rig": False}
    assert all(_gone(pid) for pid in ep.pids.values())


def test_stop_writes_the_exit_report_and_leaves_no_process(lab_deck, tmp_path):
    w = DryRunWorld(lab_deck, workdir=tmp_path)
    ep = w.start()
    w.stop()
    assert w.read_vehicle_report()["written_on"] == "exit"
    assert all(_gone(pid) for pid in ep.pids.values())


def test_the_world_dies_with_its_parent(tmp_path):
    """No orphans even if the orchestrator is killed outright (SIGKILL: no cleanup runs)."""
    code = textwrap.dedent(f"""
        import json, sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from sim.world import DryRunWorld
        from planner.scenario import load_scenario, scenarios_dir
        w = DryRunWorld(load_scenario(scenarios_dir() / "lab-deck.toml"), workdir={str(tmp_path)!r})
        ep = w.start()
        print(json.dumps(dict(ep.pids)), flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        line = parent.stdout.readline()
        pids = json.loads(line)
        assert set(pids) == {"mocap", "vehicle", "rig"}
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait(5.0)
    # the children are not ours to reap: they are gone once init has reaped them
    assert _wait(lambda: all(not Path(f"/proc/{pid}").exists() for pid in pids.values()), 5.0, 0.05), pids


def test_a_process_that_cannot_start_is_one_line(lab_deck, tmp_path):
    w = DryRunWorld(lab_deck, workdir=tmp_path, python="/bin/false")
    with pytest.raises(WorldError, match=r"the mocap process exited with code 1 before it was ready") as e:
        w.start(timeout_s=5.0)
    assert "\n" not in str(e.value)
    assert w.alive() == {"mocap": False, "vehicle": False, "rig": False}
    with pytest.raises(WorldError, match="flavour"):
        DryRunWorld(lab_deck, workdir=tmp_path, flavour="inav")


@pytest.mark.exclusive       # free-running: another test's load beside it is a stall it would report
def test_the_vehicle_reports_its_own_loop_standing_still(lab_deck, tmp_path):
    """SIGSTOP (what a starved or stalled host does to one process) for 0.3 s of a free-running
    world (on the lockstep clock a stopped process stops the clock, and there is no stand-still to
    see): the software vehicle's report lists one stand-still of about that long (shorter ones
    would be this shared machine's own)."""
    w = DryRunWorld(lab_deck, workdir=tmp_path, clock_rate=None)
    ep = w.start()
    try:
        time.sleep(0.5)
        pid = ep.pids["vehicle"]
        os.kill(pid, signal.SIGSTOP)
        time.sleep(0.3)
        os.kill(pid, signal.SIGCONT)
        time.sleep(0.3)
    finally:
        w.stop()
    stalls = w.read_vehicle_report()["loop_stalls"]
    long = [g for _, g in stalls if g >= 0.2]
    assert len(long) == 1 and 0.28 <= long[0] <= 0.6, stalls
