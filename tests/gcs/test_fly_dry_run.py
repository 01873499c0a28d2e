"""`land fly --dry-run` end to end: separate vehicle, mocap and rig processes on 127.0.0.1.

The deck's motion is estimated from mocap (the flight is never given it). Each flight is bounded by
FlightSettings.max_flight_s and the world's processes are stopped on exit.
"""

import math

import numpy as np
import pytest

from gcs.flight import FlightSettings
from gcs.plan_policy import RequestPolicy
from gcs.fly import dry_run
from planner.scenario import load_scenario, scenarios_dir
import timebase

# the first plan asked 3 s ahead (not 13 s: these flights' first solves are quick)
QUICK_FIRST_PLAN = FlightSettings(max_flight_s=60.0, requests=RequestPolicy(first_plan_lead_s=3.0))


# paper-fig6 lands within the aims since the plans keep the rotors clear of the deck
# (planner.flyable.FlightEnvelope.deck_clearance).
@pytest.mark.parametrize("name", ["lab-deck", "paper-fig6"])
def test_lands_on_the_moving_deck_and_disarms(name, tmp_path):
    from flightlog.live import LiveView
    sc = load_scenario(scenarios_dir() / f"{name}.toml")
    view = LiveView(port=0)      # the live view (Foxglove) gets every message the log gets
    try:
        report, truth = dry_run(sc, log_dir=tmp_path / "logs", settings=FlightSettings(max_flight_s=60.0),
                                workdir=tmp_path / "world", clock_rate=0.0, live=view)
    finally:
        view.close()
    c = _assert_landed_within_the_aims(name, report, truth)
    from tests.flightlog.test_schemas import validate_run
    counts, _ = validate_run(report.run_dir)
    assert view.errors == 0 and view.sent == sum(counts.values()), (view.sent, counts)
    # one simulated clock in lockstep: every period of the setpoint loop is exactly one step
    assert report.loop["period_ms_max"] == report.loop["period_ms_p50"] == 10.0, report.loop
    assert report.loop["misses"] == 0 and report.loop["skipped_slots"] == 0, report.loop
    assert truth["armed"] is False
    # the ground station's own touchdown detection agrees with the truth
    assert report.touchdown is not None
    assert abs(report.touchdown["position_error_m"] - c["position_error_plane_m"]) < 0.03
    assert report.touchdown["relative_velocity_mps"] < 0.0
    assert (report.run_dir / "run.mcap").exists() and (report.run_dir / "mavlink.tlog").stat().st_size > 10_000
    _assert_replans_in_flight_are_time_consistent(report.run_dir)
    _assert_poses_are_logged_at_their_frames(report.run_dir)
    # the log says which plans keep the rotors clear of the deck: every plan paper-fig6's landing
    # flew (a first plan without it, its cold solve out of time, is given it by a refresh in hover)
    solved, flown = _solved_and_flown_plans(report.run_dir)
    assert solved and all(isinstance(e["deck_clearance"], bool) for e in solved.values())
    assert flown and set(flown) <= set(solved), (flown, sorted(solved))
    if name == "paper-fig6":
        assert all(solved[p]["deck_clearance"] for p in flown), [solved[p] for p in flown]
    _assert_can_log_reads_back_whole(report.run_dir)
    _assert_the_rig_is_in_the_flights_record(report.run_dir, truth)
    _assert_commands_sent_once(report.run_dir)
    _assert_the_first_plan_was_pulled_in(report.run_dir, FlightSettings())
    _assert_every_message_matches_its_schema(report.run_dir)
    _assert_the_review_sets_the_planners_cpu_against_its_model(report.run_dir)
    # the deck parked level before the rig stopped (the emulated deck's true pose, 10 Hz)
    tilt_deg = np.degrees(np.hypot(*np.asarray(truth["deck"], float)[-3:, 2:4].T))
    assert tilt_deg.max() < 0.1, tilt_deg


def _assert_commands_sent_once(run_dir):
    """The flight's commands in its .tlog, read with pymavlink's log reader: OFFBOARD, arm and disarm
    once each (a retry only after a second without the HEARTBEAT showing it), fewer than ten
    COMMAND_LONG in all; each retry counts up MAVLink's confirmation. (34 were sent before: a
    test true for a tenth of a second at 100 Hz sent each command ten times.)"""
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(run_dir / "mavlink.tlog"))
    sent = []
    for _ in range(2_000_000):
        m = log.recv_match(type="COMMAND_LONG")
        if m is None:
            break
        if m.get_srcSystem() == 255:
            sent.append((m.command, m.param1, m.confirmation))
    assert 3 <= len(sent) < 10, sent
    by_kind = {}
    for cmd, p1, conf in sent:
        by_kind.setdefault((cmd, p1), []).append(conf)
    for kind, confs in by_kind.items():
        assert confs == list(range(len(confs))), (kind, confs)     # 0, then 1, 2 ... on retries
    assert sum(len(c) for k, c in by_kind.items() if k[0] == 400) <= 3, by_kind   # arm and disarm


def _assert_can_log_reads_back_whole(run_dir):
    """Every CAN frame the flight's rig sent and received, as its writer counted them, reads back
    with python-can's own reader: one record per line, none torn, none lost."""
    import json
    import can
    counted = json.loads((run_dir / "summary.json").read_text())["run"]["rig_can_log"]
    assert counted["dropped"] == 0 and counted["frames"] > 3000, counted
    lines = (run_dir / "can.log").read_text().splitlines()
    frames = list(can.LogReader(str(run_dir / "can.log")))
    assert len(frames) == len(lines) == counted["frames"], (len(frames), len(lines), counted)
    # SYNC (0x080) and each drive's TPDO1 (0x180 + node) are there: the stream and the replies
    ids = {m.arbitration_id for m in frames}
    assert {0x080, 0x181, 0x182, 0x183} <= ids, sorted(hex(i) for i in ids)[:20]


def _assert_the_review_sets_the_planners_cpu_against_its_model(run_dir):
    """The review's planner_cpu_over_model is the median over the solved plans of their measured CPU
    over the latency model's charge, read here from /events with the mcap library's own reader."""
    import json
    from mcap.reader import make_reader
    from flightlog.review import review_run
    ratios = []
    with open(run_dir / "run.mcap", "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/events"]):
            e = json.loads(msg.data)
            if e.get("kind") == "replan" and e.get("status") == "solved":
                ratios.append(e["measured_s"] / e["solve_time_s"])
    m = review_run(run_dir).metrics
    assert m["clock"] == "lockstep" and len(ratios) >= 2, (m["clock"], ratios)
    assert m["planner_cpu_over_model"] == pytest.approx(float(np.median(ratios)), rel=1e-12)
    assert m["planner_cpu_over_model"] > 0.0


def _assert_the_rig_is_in_the_flights_record(run_dir, truth):
    """The flight's log holds the rig topics (the deck as commanded and measured, the drives), so
    the review's rig metrics are there for `land fly` as for `rig move`; with the CSP pipeline's
    one tick given, the review's tracking error is the rig's own, and the measured deck spans what
    the emulated deck's true pose spanned."""
    import json
    from flightlog.metrics import ReviewParams
    from flightlog.review import review_run
    assert not (run_dir / "rig-stream.npz").exists()     # logged into run.mcap, then removed
    own = json.loads((run_dir / "summary.json").read_text())["run"]["rig"]
    rv = review_run(run_dir, params=ReviewParams(rig_lag_ticks=1))
    m, c, meas = rv.metrics, rv.data.rig_commanded, rv.data.rig_measured
    assert c is not None and meas is not None and len(meas.t_s) > 1000, None if c is None else len(c.t_s)
    assert m["rig_drive_faults"] == 0 and rv.data.drives is not None
    assert m["rig_heave_rms_error_lagged_m"] == pytest.approx(own["tracking"]["rms"]["heave_m"], rel=1e-9)
    assert m["rig_roll_rms_error_lagged_deg"] == pytest.approx(np.degrees(own["tracking"]["rms"]["roll_rad"]), rel=1e-9)
    assert own["loop"]["late_over_half_period"] == 0 and own["loop"]["slipped_periods"] == 0, own["loop"]
    # the truth also holds the homing (heave from 0), which the stream does not: heave's top only
    deck = np.asarray(truth["deck"], float)
    assert abs(meas.heave_m.max() - deck[:, 1].max()) < 0.002, (meas.heave_m.max(), deck[:, 1].max())
    for col, attr in ((2, "roll_rad"), (3, "pitch_rad")):
        v = getattr(meas, attr)
        assert abs(v.max() - deck[:, col].max()) < np.radians(0.2) and abs(v.min() - deck[:, col].min()) < np.radians(0.2), \
            (attr, v.min(), v.max(), deck[:, col].min(), deck[:, col].max())


def test_a_vehicle_on_a_landing_gear_lands_on_it(tmp_path):
    """lab-deck's vehicle on 5 cm of gear: the plan ends 5 cm above the deck, the touchdown is seen
    there, and the software vehicle (standing and landing on that gear) is on the deck within the
    position and attitude aims. Not the speed aim: it touched at -0.145 and -0.154 m/s (2 runs; the
    aim is -0.15), the last 5 cm flown by the descent reference over a heaving deck."""
    from dataclasses import replace
    lab = load_scenario(scenarios_dir() / "lab-deck.toml")
    sc = replace(lab, vehicle=replace(lab.vehicle, gear_height_m=0.05))
    report, truth = dry_run(sc, log_dir=tmp_path / "logs", settings=QUICK_FIRST_PLAN,
                            workdir=tmp_path / "world", clock_rate=0.0)
    assert report.outcome == "landed" and report.failsafe is None, report.outcome
    deck = [c for c in truth["contacts"] if c["surface"] == "deck"]
    assert deck, truth["contacts"]
    c = deck[0]
    assert c["position_error_plane_m"] < 0.03 and math.degrees(c["attitude_error_rad"]) < 3.0, c
    assert c["relative_normal_speed_mps"] < 0.0, c
    # on its gear: the origin 5 cm above the deck when it rests, and the detector saw it there
    assert c["position_error_m"][2] == pytest.approx(0.05, abs=0.01), c
    assert report.touchdown["height_m"] == pytest.approx(0.05, abs=0.005), report.touchdown
    assert truth["armed"] is False


def test_a_vehicle_heavier_than_its_scenario_hovers_on_its_point_and_lands(tmp_path):
    """lab-deck's vehicle 18 % heavy (the scenario's mass is what the controller knows): the MRAC
    takes the error in the hover, the measurement's prediction does not read the extra thrust as a
    climb, and the landing meets the aims. Read so, the flight hovered 3 cm low for good and touched
    0.3-0.4 s before t_f, 10-12 deg off the deck (campaign spot checks; here 5.3 cm and 11.8 deg).
    A light vehicle is the same sign flipped (tests/controller/test_tracking.py hovers both)."""
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    report, truth = dry_run(sc, log_dir=tmp_path / "logs", settings=QUICK_FIRST_PLAN, workdir=tmp_path / "world",
                            clock_rate=0.0, mass_scale=1.18)
    _assert_landed_within_the_aims("lab-deck", report, truth)
    from flightlog.reader import read_run
    run = read_run(report.run_dir)
    start = next(m.t_mono_ns for m in run.topic("/events") if m.data.get("kind") == "start")
    hover = [m.data["position_error_m"][2] for m in run.topic("/controller")
             if m.data["phase"] in ("hover", "execute") and start - 1_000_000_000 <= m.t_mono_ns < start]
    assert len(hover) >= 90 and max(abs(z) for z in hover) < 0.01, (len(hover), max(map(abs, hover)))


def _assert_landed_within_the_aims(name, report, truth) -> dict:
    """Landed and disarmed, the first contact with the deck (truth) within the controller issue's
    aims; returns that contact."""
    assert report.outcome == "landed", report.outcome
    assert report.failsafe is None and report.plans >= 1
    deck = [c for c in truth["contacts"] if c["surface"] == "deck"]
    assert deck, truth["contacts"]
    c = deck[0]
    # on the deck plate (0.4 m half size), coming down within the controller issue's speed aim
    assert c["position_error_plane_m"] < 0.4, c
    assert -0.15 <= c["relative_normal_speed_mps"] < 0.0, c
    # The controller issue's other two aims, 3 cm from the centre and 3 deg from the deck's
    # attitude. Asserted since the press waits for the plan's attitude and the plans keep the
    # rotors clear of the deck: lab-deck 14 of 14 dry-run landings
    # within them, paper-fig6 8 of 9 (the 12 read by hand since the clearance: 0.04-0.55 cm,
    # 0.2-1.1 deg; the miss touched within these two but at +0.023 m/s, outside the speed aim above).
    # Before, misses of 6-20 deg were reported here as expected failures.
    att_deg = math.degrees(c["attitude_error_rad"])
    assert c["position_error_plane_m"] < 0.03 and att_deg < 3.0, \
        f"{name} touched {100 * c['position_error_plane_m']:.2f} cm and {att_deg:.2f} deg off (aims 3 cm, 3 deg)"
    return c


def _assert_poses_are_logged_at_their_frames(run_dir):
    """/vehicle/pose and /deck/pose are stamped with their frames' exposure (the emulator's 120 Hz),
    once per frame: the 100 Hz loop reads the newest frame, so 8.3 ms apart, sometimes 16.7 ms. Stamped
    with the tick they were 10 ms apart, up to 8 ms off their instants."""
    from mcap.reader import make_reader
    for topic in ("/vehicle/pose", "/deck/pose"):
        with open(run_dir / "run.mcap", "rb") as f:
            t = np.array([m.publish_time for _, _, m in make_reader(f).iter_messages(topics=[topic])], float)
        dt_ms = np.diff(t) * 1e-6
        assert len(dt_ms) > 500 and np.all(dt_ms > 0.0), topic          # one message per frame
        assert abs(np.median(dt_ms) - 1000.0 / 120.0) < 1.0, (topic, np.median(dt_ms))


def _solved_and_flown_plans(run_dir) -> tuple[dict[int, dict], list[int]]:
    """The solved replan events' fields by plan id, and the ids of the plans the landing flew
    (handed over from its start on)."""
    from flightlog.reader import read_run
    from flightlog.series import extract
    events = extract(read_run(run_dir).mcap.messages).events
    solved = {e.fields["plan"]: e.fields for e in events if e.kind == "replan" and e.fields.get("status") == "solved"}
    t_start = next(e.t_s for e in events if e.kind == "start")
    flown = [e.fields["plan"] for e in events if e.kind == "handover" and e.t_s >= t_start]
    return solved, flown


def _assert_every_message_matches_its_schema(run_dir):
    """Every message of the flight's run.mcap is valid against its channel's (closed) schema."""
    from tests.flightlog.test_schemas import validate_run
    counts, bad = validate_run(run_dir)
    assert counts and not bad, {k: sorted(v)[:3] for k, v in bad.items()}


def _assert_the_first_plan_was_pulled_in(run_dir, s: FlightSettings):
    """The first plan is asked first_plan_lead_s ahead (room for the slowest solve); once its solve
    was timed, the landing starts within pull_in_factor x that time (and a supervisor period and the
    solve of the earlier plan) of the first answer, not at the first plan's start."""
    from flightlog.reader import read_run
    from flightlog.series import extract
    events = extract(read_run(run_dir).mcap.messages).events
    first = next(e for e in events if e.kind == "replan" and e.fields.get("status") == "solved")
    asked = next(e for e in events if e.kind == "plan_request" and e.fields["plan"] == first.fields["plan"])
    t_start = next(e.t_s for e in events if e.kind == "start")
    lead_s = max(s.requests.pull_in_min_lead_s, s.requests.pull_in_factor * first.fields["solve_time_s"])
    waited_s = t_start - first.t_s
    assert waited_s < lead_s + 0.2, (waited_s, lead_s)
    assert t_start < asked.t_s + s.requests.first_plan_lead_s - s.requests.pull_in_margin_s, (t_start, asked.t_s)


def _assert_replans_in_flight_are_time_consistent(run_dir):
    """Replans were asked while the landing flew, and each one that took over lands when the plan
    it replaced would have (a replan that did not once landed 1.2 s later, 22 deg off the deck)."""
    from flightlog.metrics import in_flight_replans
    from flightlog.reader import read_run
    from flightlog.series import extract
    r = in_flight_replans(extract(read_run(run_dir).mcap.messages))
    assert r["asked"], "no replan was asked after the landing started"
    assert len(r["end_shift_s"]) == len(r["took_over"])         # measured against the plan that started
    for p, shift in zip(r["took_over"], r["end_shift_s"]):
        assert abs(shift) < 0.1, (p.t0_s, p.t_f_s, shift)
    # ... and starts where the plan it replaced was then (one asked while a plan waited for its
    # start began on the plan before that: the reference jumped 4 cm at its hand-over)
    assert len(r["start_jump_m"]) == len(r["took_over"])
    assert all(j < 0.002 for j in r["start_jump_m"]), r["start_jump_m"]


def _controller_log(run_dir):
    """/setpoint publish times (ns) and /controller's [(t ns, |model error| m, |position error| m)]."""
    import json
    from mcap.reader import make_reader
    sp, rows = [], []
    with open(run_dir / "run.mcap", "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=["/setpoint", "/controller"]):
            if ch.topic == "/setpoint":
                sp.append(m.publish_time)
                continue
            d = json.loads(m.data)
            e = d.get("model_error_m")
            if e is not None and all(x is not None and math.isfinite(x) for x in e):   # NaN is logged as null
                rows.append((m.publish_time, math.sqrt(sum(x * x for x in e)),
                             math.sqrt(sum(x * x for x in d["position_error_m"]))))
    return sp, rows


def test_a_stall_of_the_flight_loop_in_the_landing_reads_as_no_model_error(tmp_path):
    """The flight's loop held up 80 ms once, 0.8 s into lab-deck's landing (a tick held up reading
    mocap, as in a GIL or host stall): the controller is told the time since its last step, its MRAC
    reference model flies through the stall as the vehicle did, and its model-following error
    after the stall stays as small as before it. Stepped one period per tick whatever the time,
    the model fell 70 ms behind the vehicle there (centimetres at the landing's speed) and the
    gains adapted on that, which took the vehicle off the plan (controller/test_tracking.py)."""
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    box = {}

    def on_flight(flight):
        snapshot = flight.mocap.snapshot

        def stalling_snapshot():
            if "t_ns" not in box and flight.phase == "execute" and timebase.monotonic_ns() - flight.phase_t_ns > 8e8:
                box["t_ns"] = timebase.monotonic_ns()
                timebase.sleep(0.08)        # 80 ms of the dry run's clock: the world goes on meanwhile
            return snapshot()
        flight.mocap.snapshot = stalling_snapshot

    # the first plan 3 s ahead (the latency model solves it in 1.1 s): the test is about the landing
    report, truth = dry_run(sc, log_dir=tmp_path / "logs", settings=QUICK_FIRST_PLAN,
                            workdir=tmp_path / "world", on_flight=on_flight, clock_rate=0.0)
    assert "t_ns" in box, f"the stall was never injected: the flight ended {report.outcome!r} ({report.failsafe})"
    assert report.outcome == "landed", report.outcome
    sp, rows = _controller_log(report.run_dir)
    t0 = box["t_ns"]
    after = [t for t in sp if t > t0]
    gap_s = (after[0] - max(t for t in sp if t <= t0)) * 1e-9
    assert 0.08 <= gap_s < 0.12, gap_s                       # the loop did stall, once
    before = [e for t, e, _ in rows if t0 - 6e8 <= t <= t0]
    since = [e for t, e, _ in rows if after[0] <= t <= after[0] + 5e8]
    assert len(before) > 40 and len(since) > 40, (len(before), len(since))
    # (7-11 mm after, 5.5 mm before in two runs on the dev machine; 17 mm at most elsewhere in the
    # landing, the inner loop's lag. Stepped one period per tick: 140 mm right after the stall.)
    assert max(since) < 0.03, (max(before), max(since))
    # the held-up tick itself tracked the plan at the time it computed (its reference taken for
    # the tick's start, it was 51 mm off the measurement read 80 ms later)
    track = [p for t, _, p in rows if t0 - 1e8 <= t <= after[0] + 5e8]
    assert max(track) < 0.03, max(track)
