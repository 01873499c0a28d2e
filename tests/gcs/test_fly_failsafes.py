"""Each failsafe of `land fly` through the whole dry run: the fault, the action, and how long it took.

The world (vehicle, mocap, rig) runs as separate processes on 127.0.0.1; faults are injected from
the flight's main thread (``on_wait``, 4 Hz) or by settings. Times come from the flight's own
monotonic stamps and the log's /events.
"""

import json
from dataclasses import replace
import math

import pytest
from mcap.reader import make_reader

from gcs.flight import FlightSettings
from gcs.plan_policy import RequestPolicy
from gcs.flight_logic import FailsafeLimits
from gcs.fly import dry_run
from planner.scenario import load_scenario, scenarios_dir
import timebase

# the first plan asked 3 s ahead (not 13 s: these flights' first solves are quick)
QUICK_FIRST_PLAN = FlightSettings(max_flight_s=60.0, requests=RequestPolicy(first_plan_lead_s=3.0))


@pytest.fixture(scope="module")
def lab():
    return load_scenario(scenarios_dir() / "lab-deck.toml")


def _events(run_dir):
    out = []
    with open(run_dir / "run.mcap", "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=["/events", "/setpoint"]):
            d = json.loads(m.data)
            out.append((ch.topic, m.publish_time, d))
    return out


def _fly(lab, tmp_path, settings, inject=None, settle_s=0.3, expect=None, took=None, on_flight=None):
    """One dry run (lockstep, as fast as the CPU allows) with ``inject`` called from the flight's
    main thread (4 times a second of the run's clock); checks that the fault was injected and that
    the failsafe ``expect`` took ``took`` = (lo, hi) s of the run's clock after it."""
    box = {}

    def on_world(world):
        box["world"] = world

    def on_wait(flight):
        box["flight"] = flight
        if inject is not None and "t_ns" not in box:
            t_ns = timebase.monotonic_ns()     # before: the world goes on while a kill is reaped
            if inject(flight, box["world"]):
                box["t_ns"] = t_ns

    report, truth = dry_run(lab, log_dir=tmp_path / "logs", settings=settings, workdir=tmp_path / "world",
                            on_world=on_world, on_wait=on_wait, settle_s=settle_s, clock_rate=0.0,
                            on_flight=on_flight)
    # a flight that ended before the fault could be injected tested nothing
    assert inject is None or "t_ns" in box, \
        f"the fault was never injected: the flight ended {report.outcome!r} ({report.failsafe})"
    if took is not None and report.failsafe is not None and report.failsafe[0] == expect:
        assert took[0] <= _after(box) <= took[1], f"reaction {_after(box):.3f} s outside {took}"
    return report, truth, box


def _first(ev, kind):
    """Monotonic time (ns) of the first /events message of this kind."""
    return next(t for topic, t, d in ev if topic == "/events" and d["kind"] == kind)


def _phases(ev):
    return [d.get("phase") for topic, _, d in ev if topic == "/events" and d["kind"] == "phase"]


def _after(box):
    return (box["flight"].failsafe_t_ns - box["t_ns"]) * 1e-9


def _no_setpoint_after(events, t_ns, slack_ns=15_000_000):
    sent = [d["t_sent_ns"] for topic, _, d in events if topic == "/setpoint" and not d.get("failsafe")]
    return max(sent) <= t_ns + slack_ns


def _modes(truth):
    return [h["mode"] for h in truth["history"]]


def _off_deck_m(run_dir, phase: str) -> float:
    """Horizontal distance (m) of the vehicle from the deck centre, from the logged mocap poses,
    when the flight entered ``phase``."""
    import numpy as np
    from flightlog.reader import read_run
    from flightlog.series import extract
    d = extract(read_run(run_dir).mcap.messages)
    t = next(e.t_s for e in d.events if e.kind == "phase" and e.fields.get("phase") == phase)
    i, j = (int(np.searchsorted(x.t_s, t)) - 1 for x in (d.vehicle, d.deck))
    return float(np.hypot(*(d.vehicle.p_m[i, :2] - d.deck.p_m[j, :2])))


def _assert_deck_leveled(truth, box, report, within_s=1.0 + 0.2):
    """The deck's true pose (the emulated rig, 10 Hz) after the failsafe: level and at the rig's
    neutral heave within ``within_s`` (the 1 s blend, a 10 Hz sample and the SYNC pipeline), and held
    there to the end; it was moving before (a check that could not fail otherwise)."""
    import numpy as np
    neutral_m = box["world"].rig_config.neutral_heave_m
    deck = np.asarray(truth["deck"], float)
    assert len(deck), "no deck truth reported"
    t_fs = box["flight"].failsafe_t_ns * 1e-9
    before = deck[(deck[:, 0] > t_fs - 2.0) & (deck[:, 0] < t_fs)]
    assert np.ptp(before[:, 2]) > np.radians(1.0) or np.ptp(before[:, 1]) > 0.01, "the deck did not move before"
    after = deck[deck[:, 0] >= t_fs + within_s]
    assert len(after) >= 5, f"only {len(after)} deck samples after {within_s} s"
    tilt_deg = np.degrees(np.hypot(after[:, 2], after[:, 3]))
    assert tilt_deg.max() < 0.1, f"deck tilted {tilt_deg.max():.3f} deg after the failsafe"
    assert np.abs(after[:, 1] - neutral_m).max() < 1e-3, after[:, 1]
    texts = [d["text"] for topic, _, d in _events(report.run_dir) if topic == "/events" and d["kind"] == "rig"]
    assert any(t.startswith("leveling the deck (failsafe") for t in texts), texts
    assert any(t.startswith("deck level and holding") for t in texts), texts


def test_mocap_lost_in_hover_climbs_away_on_the_autopilots_estimate_and_never_lands_blind(lab, tmp_path):
    def inject(flight, world):
        if flight.phase == "hover":
            world.kill("mocap")
            return True
    s = FlightSettings(max_flight_s=40.0)
    # the last frame before the kill is at most 1/120 s old; the stale limit is 0.2 s; one tick more
    lo, hi = s.limits.mocap_stale_s - 1 / 120 - 0.01, s.limits.mocap_stale_s + 0.05
    report, truth, box = _fly(lab, tmp_path, s, inject, expect="mocap_stale", took=(lo, hi), settle_s=1.0)
    assert report.failsafe is not None and report.failsafe[0] == "mocap_stale", report.failsafe
    assert report.outcome.startswith("aborted: mocap_stale")
    assert lo <= _after(box) <= hi
    ev = _events(report.run_dir)
    texts = [d["text"] for topic, _, d in ev if topic == "/events"]
    assert "mocap stale: climbing away on the autopilot's estimate" in texts
    phases = _phases(ev)
    assert phases.index("climb_away") < phases.index("hold_mode"), phases
    # the climb, then Hold within the climb's time and a tick: never LAND without a fix
    t_hold = next(t for topic, t, d in ev if topic == "/events" and d.get("phase") == "hold_mode")
    assert 0.0 < (t_hold - box["flight"].failsafe_t_ns) * 1e-9 <= s.climb_away.duration_s + 0.5 + 0.02
    modes = _modes(truth)
    assert "AUTO.LAND" not in modes, modes
    assert modes[-1] == "AUTO.LOITER" and truth["armed"], (modes, truth["armed"])
    # where the vehicle holds (its own truth): climbed away from the hover, clear of the deck
    p = truth["state"]["p_world_m"]
    assert p[2] >= lab.start.position_m[2] + s.climb_away.up_m - 0.1, p
    deck_xy = lab.platform.position_m[:2]
    assert math.hypot(p[0] - deck_xy[0], p[1] - deck_xy[1]) >= s.touchdown.deck_half_size_m * math.sqrt(2.0), p
    _assert_deck_leveled(truth, box, report)


def test_ctrl_c_lands_at_once(lab, tmp_path):
    def inject(flight, world):
        if flight.phase == "hover":
            flight.interrupt()
            return True
    # settle 1 s: the deck's level is read over a second after the flight's end
    report, truth, box = _fly(lab, tmp_path, FlightSettings(max_flight_s=40.0), inject, expect="interrupted",
                              took=(0.0, 0.05), settle_s=1.0)
    assert report.failsafe[0] == "interrupted"
    assert 0.0 <= _after(box) <= 0.05            # the next tick
    assert "AUTO.LAND" in _modes(truth)
    # the preflight measured the link: every TIMESYNC answered, the round trip the vehicle's 2 ms step
    link = [d for topic, _, d in _events(report.run_dir) if topic == "/events" and d["kind"] == "preflight"
            and d["text"].startswith("link:")]
    assert len(link) == 1 and len(link[0]["rtt_s"]) == 10, link
    assert all(0.0 < x <= 0.004 for x in link[0]["rtt_s"]), link[0]["rtt_s"]
    _assert_deck_leveled(truth, box, report)
    assert _no_setpoint_after(_events(report.run_dir), box["flight"].failsafe_t_ns)


def test_a_failure_in_the_ground_stations_own_thread_lands_before_it_closes_the_link(lab, tmp_path):
    # the main thread (dashboard, hooks) raises while the loop flies: the loop must land the vehicle
    # and end before the link, mocap and rig are closed under it, and the error still comes out
    box = {}

    def on_wait(flight):
        if flight.phase == "hover" and "t_ns" not in box:
            box["t_ns"], box["flight"] = timebase.monotonic_ns(), flight
            raise RuntimeError("the dashboard broke")
    with pytest.raises(RuntimeError, match="the dashboard broke"):
        dry_run(lab, log_dir=tmp_path / "logs", settings=FlightSettings(max_flight_s=40.0), workdir=tmp_path / "world",
                on_wait=on_wait, clock_rate=0.0)
    assert "t_ns" in box, "never raised: the flight ended before its hover"
    (run_dir,) = [d for d in (tmp_path / "logs").iterdir() if d.is_dir()]
    summary = json.loads((run_dir / "summary.json").read_text())["run"]
    assert summary["failsafe"][0] == "internal_error", summary["failsafe"]
    assert "the dashboard broke" in summary["failsafe"][1]
    assert summary["outcome"].startswith("aborted: internal_error")
    flight = box["flight"]
    assert 0.0 <= (flight.failsafe_t_ns - box["t_ns"]) * 1e-9 <= 0.26     # the next tick after the raise is seen
    ev = _events(run_dir)
    fs = [d for topic, _, d in ev if topic == "/events" and d["kind"] == "failsafe"]
    assert [(d["cause"], d["action"]) for d in fs] == [("internal_error", "land")]
    # the loop ended on its own (its outcome event), before the records closed
    assert [d["text"] for topic, _, d in ev if topic == "/events" and d["kind"] == "outcome"] == [summary["outcome"]]
    assert _no_setpoint_after(ev, flight.failsafe_t_ns)


def test_heartbeat_lost_stops_streaming(lab, tmp_path):
    # The downlink goes deaf (a radio fade): nothing more is received from the vehicle, which keeps
    # flying and hearing us. (Killing the vehicle process would also stop its mocap truth, and
    # mocap-stale would come first.) Injected at the connection's receive call, the one fake here.
    def inject(flight, world):
        if flight.phase == "hover":
            flight.link.conn.recv_match = lambda *a, **k: None
            return True
    s = FlightSettings(max_flight_s=40.0)
    lim = s.limits.link_timeout_s
    # attitude comes at 100 Hz: the last message was 0..10 ms before the fade; then one 10 ms tick
    report, truth, box = _fly(lab, tmp_path, s, inject, settle_s=2.0, expect="heartbeat_lost",
                              took=(lim - 0.011, lim + 0.011))
    assert report.failsafe[0] == "heartbeat_lost", report.failsafe
    took = _after(box)
    assert lim - 0.011 <= took <= lim + 0.011, took
    # inside the vehicle's own COM_OF_LOSS_T (1 s here): the ground station knew first
    assert took < 1.0
    ev = _events(report.run_dir)
    assert _no_setpoint_after(ev, box["flight"].failsafe_t_ns)
    assert report.outcome.startswith("aborted: heartbeat_lost")
    # without our stream the vehicle's own offboard-loss failsafe (COM_OF_LOSS_T 1 s) landed it
    assert "AUTO.LAND" in _modes(truth)
    _assert_deck_leveled(truth, box, report)


def test_rig_fault_climbs_away_then_lands(lab, tmp_path):
    def inject(flight, world):
        if flight.phase == "hover":
            world.kill("rig")
            return True
    report, truth, box = _fly(lab, tmp_path, FlightSettings(max_flight_s=40.0), inject, expect="rig_fault",
                              took=(0.0, 0.15 + 0.1))
    assert report.failsafe[0] == "rig_fault", report.failsafe
    # the rig's watchdog: drive heartbeats older than the rig file's own limit (0.15 s: lockstep
    # keeps it), then one tick
    limit_s = box["world"].rig_config.timing.heartbeat_timeout_s
    assert limit_s == 0.15
    assert _after(box) <= limit_s + 0.1
    ev = _events(report.run_dir)
    phases = _phases(ev)
    assert phases.index("climb_away") < phases.index("land_mode")
    # climbed: the setpoints after the failsafe aim 0.5 m above where it was
    assert "AUTO.LAND" in _modes(truth)
    # a faulted rig quick-stopped where it was: it is not asked to move again
    assert not [d for topic, _, d in ev if topic == "/events" and d["kind"] == "rig"
                and d["text"].startswith("leveling the deck")]


def test_planner_process_dies(lab, tmp_path):
    def inject(flight, world):
        if flight.phase == "hover":
            flight.planner._proc.kill()
            return True
    report, truth, box = _fly(lab, tmp_path, FlightSettings(max_flight_s=40.0), inject, expect="planner_failed",
                              took=(0.0, 0.1))
    assert report.failsafe[0] == "planner_failed", report.failsafe
    assert _after(box) <= 0.1
    assert "AUTO.LAND" in _modes(truth)


class StuckGuess:
    """A plan guess any of whose fields takes for ever to read: the solve given it computes and
    never answers, as one stuck inside an IPOPT iteration, where its wall-time bound is not looked
    at (a pathological factorisation once took 206 s for 35 iterations). Bounded in the CPU time it
    burns (60 s, four times what the flight needs to see it stuck: on the lockstep clock its CPU
    time is what moves the clock), and by 900 s of wall time on a host that gives it no CPU."""

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        import time
        cpu_end, wall_end = time.thread_time() + 60.0, time.monotonic() + 900.0
        while time.thread_time() < cpu_end and time.monotonic() < wall_end:
            pass
        raise RuntimeError("StuckGuess: 60 s of CPU")


def test_a_stuck_solve_restarts_the_planner_and_the_flight_goes_on(lab, tmp_path):
    # The first request in the hover gets a guess that never finishes reading: the solve keeps a core
    # busy and does not answer. On the lockstep clock it holds the clock for its first
    # planner_solve_hold_s CPU seconds, then lets it move with the CPU time it burns (a stopped
    # process would stop the clock instead, and nothing could time out). The flight restarts the
    # planner after planner_stuck_s and lands. The limit must be above what a restarted planner's
    # first answer takes: its cold solve (the latency model charges lab-deck's 1.0-1.4 s). Both
    # below their defaults (13 s, 16 s: a slow host's real requests) so the burn is 11 CPU-s, not 29.
    box = {}

    def on_flight(flight):
        submit = flight.planner.submit

        def stuck_once(req):
            if "t_ns" not in box and flight.phase == "hover":
                box["t_ns"] = timebase.monotonic_ns()
                req = replace(req, guess=StuckGuess())
            submit(req)
        flight.planner.submit = stuck_once

    s = FlightSettings(max_flight_s=90.0, requests=RequestPolicy(planner_stuck_s=8.0), planner_solve_hold_s=3.0,
                       limits=FailsafeLimits(first_plan_timeout_s=45.0))
    report, truth, _ = _fly(lab, tmp_path, s, on_flight=on_flight)
    assert "t_ns" in box, f"no request was made stuck: the flight ended {report.outcome!r}"
    ev = _events(report.run_dir)
    t_restart = _first(ev, "planner_restart")
    # busy from the request on; the supervisor looks every 50 ms of the run's clock
    assert s.requests.planner_stuck_s <= (t_restart - box["t_ns"]) * 1e-9 <= s.requests.planner_stuck_s + 0.06
    assert report.failsafe is None, report.failsafe
    assert report.outcome == "landed", report.outcome
    solved_after = [d for topic, t, d in ev if topic == "/events" and d["kind"] == "replan"
                    and t > t_restart and d.get("status") == "solved"]
    assert solved_after, "no plan solved after the restart"


def test_planner_late(lab, tmp_path):
    # 50 ms: no cold solve is that quick (0.6-6 s measured), so the first plan is always late
    s = FlightSettings(max_flight_s=40.0, limits=FailsafeLimits(first_plan_timeout_s=0.05))
    report, truth, box = _fly(lab, tmp_path, s, expect="planner_late")
    assert report.failsafe[0] == "planner_late", report.failsafe
    ev = _events(report.run_dir)
    # measured from the first plan request (the planner cannot be late before it is asked)
    t_ask = _first(ev, "plan_request")
    t_fs = _first(ev, "failsafe")
    assert 0.05 <= (t_fs - t_ask) * 1e-9 <= 0.05 + 0.03


def test_tracking_error_aborts_the_landing(lab, tmp_path):
    # the first plan 3 s ahead (the latency model solves it in 1.1 s): the fault is in the landing
    s = replace(QUICK_FIRST_PLAN, limits=FailsafeLimits(tracking_error_max_m=0.004))
    report, truth, box = _fly(lab, tmp_path, s, expect="tracking_error")
    assert report.failsafe[0] == "tracking_error", report.failsafe
    ev = _events(report.run_dir)
    t_start = _first(ev, "start")
    t_fs = _first(ev, "failsafe")
    assert t_fs > t_start                        # while executing the plan
    phases = _phases(ev)
    assert "climb_away" in phases and "AUTO.LAND" in _modes(truth)
    assert not [c for c in truth["contacts"] if c["surface"] == "deck"]
    # LAND was asked clear of the deck: beyond the plate's corners (0.4 m x sqrt 2 + 0.3 m; once,
    # straight up 0.8 s before t_f, LAND came down on the moving deck at 0.67 m/s)
    assert _off_deck_m(report.run_dir, "land_mode") >= max(0.87, _off_deck_m(report.run_dir, "climb_away")) - 0.05
    _assert_deck_leveled(truth, box, report)


@pytest.mark.parametrize("phase", ["hover", "execute"])
def test_the_pilot_takes_over_and_the_ground_station_lets_go(lab, tmp_path, phase):
    """The safety pilot flips the offboard switch (the software vehicle goes to Position mode and
    holds): the ground station stops streaming within one HEARTBEAT period (5 Hz) and a tick of
    seeing it, asks for no mode after (not OFFBOARD, not LAND), and the vehicle is still flying,
    in the pilot's mode, where the pilot took it."""
    def inject(flight, world):
        if flight.phase == phase and timebase.monotonic_ns() - flight.phase_t_ns > 3e8:
            world.pilot_takeover()
            return True
    s = FlightSettings(max_flight_s=40.0, requests=RequestPolicy(first_plan_lead_s=3.0))
    report, truth, box = _fly(lab, tmp_path, s, inject, settle_s=2.0)
    assert report.failsafe is not None and report.failsafe[0] == "pilot_takeover", (report.outcome, report.failsafe)
    assert "POSCTL" in report.failsafe[1]
    pilot = truth["pilot"]
    assert pilot is not None and pilot["modes_asked_after"] == [], pilot
    t_pilot = pilot["t_monotonic_ns"]
    seen_s = (box["flight"].failsafe_t_ns - t_pilot) * 1e-9
    assert 0.0 <= seen_s <= 0.2 + 0.01 + 0.002, seen_s            # a 5 Hz HEARTBEAT, a 10 ms tick
    ev = _events(report.run_dir)
    assert _no_setpoint_after(ev, box["flight"].failsafe_t_ns)
    assert _phases(ev)[-1] == "done"
    # the vehicle: still armed and in the air, in Position mode, 2 s later
    assert truth["armed"] and truth["mode"] == "POSCTL", (truth["armed"], truth["mode"])
    _assert_deck_leveled(truth, box, report)
    assert truth["state"]["landed_on"] is None
    assert not [c for c in truth["contacts"] if c["surface"] == "deck"]


def test_leaving_the_flight_box_climbs_back_into_it_then_lands(lab, tmp_path):
    """In the hover the box is moved 0.3 m behind the vehicle (as if the vehicle had drifted out of
    it): the next tick is the failsafe, the climb-away goes up but inside the box, and the
    autopilot's LAND comes down there."""
    from dataclasses import replace
    from planner.scenario import FlightBox
    sc = replace(lab, flight_box=FlightBox((-3.0, -3.0, -0.5), (3.0, 3.0, 3.0)))
    x_max = lab.start.position_m[0] - 0.3

    def inject(flight, world):
        if flight.phase == "hover":
            flight.box = FlightBox((-3.0, -3.0, -0.5), (x_max, 3.0, 3.0))
            return True
    s = FlightSettings(max_flight_s=40.0)
    report, truth, box = _fly(sc, tmp_path, s, inject, settle_s=2.0, expect="left_box", took=(0.0, 0.02))
    assert report.failsafe[0] == "left_box", report.failsafe
    assert "0.30 m outside the flight box" in report.failsafe[1]
    assert 0.0 <= _after(box) <= 0.02                       # the next 10 ms tick (or the one after)
    flight = box["flight"]
    assert flight._climb_to[0] <= x_max + 1e-9, flight._climb_to
    assert flight._climb_to[2] == pytest.approx(lab.start.position_m[2] + s.climb_away.up_m, abs=0.05)
    phases = _phases(_events(report.run_dir))
    assert phases.index("climb_away") < phases.index("land_mode"), phases
    assert "AUTO.LAND" in _modes(truth)
    # where the autopilot's LAND brought it (its own truth): back inside the box, within a tracking error
    p = truth["state"]["p_world_m"]
    assert p[0] <= x_max + 0.05, p
    _assert_deck_leveled(truth, box, report)


def test_a_vehicle_standing_outside_the_flight_box_is_refused_before_arming(lab, tmp_path):
    from dataclasses import replace
    from gcs.fly import FlyError
    from planner.scenario import FlightBox
    # the start (1.5 m up) and the deck (0.3 m) inside, the floor the vehicle stands on not
    sc = replace(lab, flight_box=FlightBox((-3.0, -3.0, 0.2), (3.0, 3.0, 3.0)))
    with pytest.raises(FlyError, match=r"preflight refused: the vehicle stands at .* outside \[flight_box\]") as exc:
        dry_run(sc, log_dir=tmp_path / "logs", settings=FlightSettings(max_flight_s=10.0), workdir=tmp_path / "world",
                clock_rate=0.0)
    assert "\n" not in str(exc.value)


def test_a_supervisor_that_raises_fails_safe_at_the_loops_next_tick(lab, tmp_path):
    # A bug in the supervisor thread (here: the planner's poll raising once in the hover) ended the
    # thread unseen: no more plans, replans or deck estimates, and the hover waited for a plan until
    # first_plan_timeout_s. Now the loop sees the thread's error at its next tick: internal_error, LAND.
    box = {}

    def on_flight(flight):
        poll = flight.planner.poll

        def broken():
            if flight.phase == "hover" and "t_ns" not in box:
                box["t_ns"] = timebase.monotonic_ns()
                raise RuntimeError("a bug in the supervisor")
            return poll()
        flight.planner.poll = broken

    report, truth, fly_box = _fly(lab, tmp_path, FlightSettings(max_flight_s=60.0), on_flight=on_flight)
    assert "t_ns" in box, f"the supervisor never raised: the flight ended {report.outcome!r}"
    assert report.failsafe is not None and report.failsafe[0] == "internal_error", report.failsafe
    assert report.failsafe[1] == "flight supervisor: RuntimeError: a bug in the supervisor", report.failsafe
    after_s = (fly_box["flight"].failsafe_t_ns - box["t_ns"]) * 1e-9
    assert 0.0 < after_s <= 0.02, after_s       # the loop's next tick, 10 ms at most (and a tick of slack)
    assert any(d["kind"] == "error" and d["text"].startswith("flight supervisor: RuntimeError")
               for topic, t, d in _events(report.run_dir) if topic == "/events")
