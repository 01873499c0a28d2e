"""Recorder: round trip, formats the field reads (mcap, pymavlink, candump), drops, kill -9."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from flightlog import topics as T
from flightlog.reader import read_candump, read_run, read_tlog_records
from flightlog.recorder import Recorder, RecorderSettings
from frames import euler_to_quat, quat_to_matrix, rotation_angle_between

ROOT = Path(__file__).resolve().parents[2]


class FakeClock:
    def __init__(self, t_ns=10_000_000_000):
        self.t_ns = t_ns

    def __call__(self):
        return self.t_ns


def test_round_trip_messages_read_back_equal(tmp_path):
    clock = FakeClock()
    rng = np.random.default_rng(3)
    sent = []
    with Recorder.create(tmp_path, "round trip", clock_ns=clock,
                         files={"scenario.toml": "name = 'x'\n", "blob.bin": b"\x00\x01\xff"}) as rec:
        for k in range(250):
            clock.t_ns += 10_000_000
            sp = {"q_enu_flu": rng.normal(size=4), "body_rate_radps": rng.normal(size=3).tolist(),
                  "thrust_norm": float(rng.uniform()), "thrust_n": np.float64(rng.uniform(1, 20)),
                  "t_sched_ns": clock.t_ns, "t_sent_ns": clock.t_ns + int(rng.integers(0, 500_000)),
                  "period_ms": None if k == 0 else 10.0, "failsafe": bool(k % 7 == 0)}
            rec.log(T.SETPOINT, sp)
            rec.log(T.RIG_MEASURED, {"heave_m": 0.1 * k, "roll_rad": -0.01 * k, "pitch_rad": 0.0},
                    t_mono_ns=clock.t_ns + 1)
            sent.append((clock.t_ns, sp))
        rec.event("failsafe", "mocap stale", cause="mocap", age_s=0.25)
    run = read_run(rec.run_dir)
    assert run.mcap.complete and not run.truncated and run.warnings == []
    got = run.topic(T.SETPOINT)
    assert len(got) == len(sent)
    for m, (t, sp) in zip(got, sent):
        expected = json.loads(json.dumps({k: (v.tolist() if isinstance(v, np.ndarray) else
                                              float(v) if isinstance(v, np.floating) else v) for k, v in sp.items()}))
        assert m.data == expected
        assert m.t_mono_ns == t
        # wall time is mapped from the monotonic clock by the one (mono0, wall0) pair of the file
        assert m.t_wall_ns == rec.wall0_ns + (t - rec.mono0_ns)
    rig = run.topic(T.RIG_MEASURED)
    assert [m.data["heave_m"] for m in rig] == [0.1 * k for k in range(250)]
    ev = run.topic(T.EVENTS)
    assert [e.data for e in ev] == [{"cause": "mocap", "age_s": 0.25, "kind": "failsafe", "text": "mocap stale"}]
    assert run.topic(T.LOG)[0].data["message"] == "failsafe: mocap stale"
    assert run.topic(T.LOG)[0].data["level"] == T.LOG_LEVEL_WARNING
    # files as run, byte for byte
    assert (rec.run_dir / "scenario.toml").read_text() == "name = 'x'\n"
    assert (rec.run_dir / "blob.bin").read_bytes() == b"\x00\x01\xff"
    summ = json.loads((rec.run_dir / T.SUMMARY_FILE).read_text())
    assert summ["closed"] is True and summ["dropped"] == 0 and summ["write_errors"] == 0
    assert summ["messages"] == {T.EVENTS: 1, T.LOG: 1, T.RIG_MEASURED: 250, T.SETPOINT: 250}
    assert summ["mono0_ns"] == rec.mono0_ns and summ["wall0_ns"] == rec.wall0_ns


def test_producers_in_several_threads_keep_their_order(tmp_path):
    import threading
    with Recorder.create(tmp_path, "threads") as rec:
        def produce(tid):
            for k in range(500):
                rec.log("/x", {"tid": tid, "k": k})
        threads = [threading.Thread(target=produce, args=(i,)) for i in range(4)]
        for th in threads:
            th.start()
        for th in threads:
            th.join(timeout=10)
    assert not any(th.is_alive() for th in threads)
    got = [m.data for m in read_run(rec.run_dir).topic("/x")]
    assert len(got) == 2000 and rec.dropped == 0
    for tid in range(4):
        assert [d["k"] for d in got if d["tid"] == tid] == list(range(500))


def test_run_folder_name_and_collision(tmp_path, monkeypatch):
    # the folder's stamp is the wall clock's second: held still, or the two runs fall into two
    # seconds on a slow host and do not collide (seen once beside a 5-worker suite)
    import flightlog.recorder as recorder_module
    real = time.strftime
    monkeypatch.setattr(recorder_module.time, "strftime",
                        lambda fmt, *t: "20261224-120000" if fmt == "%Y%m%d-%H%M%S" and not t else real(fmt, *t))
    a = Recorder.create(tmp_path, "my run/1").close()
    b = Recorder.create(tmp_path, "my run/1").close()
    assert re.fullmatch(r"\d{8}-\d{6}-my-run-1", a.name)
    assert a != b and b.name.startswith(a.name[:15])
    with pytest.raises(ValueError, match="plain file name"):
        Recorder.create(tmp_path, "x", files={"../escape.toml": "x"})
    with pytest.raises(ValueError, match="plain file name"):
        Recorder.create(tmp_path, "x", files={T.MCAP_FILE: "x"})


def test_pose_is_foxglove_pose_in_frame_with_xyzw_quaternion(tmp_path):
    q = euler_to_quat([0.3, -0.2, 1.1])            # project order (w, x, y, z)
    with Recorder.create(tmp_path, "pose", clock_ns=FakeClock()) as rec:
        rec.log_pose(T.VEHICLE_POSE, [1.0, -2.0, 0.5], q, t_mono_ns=12_345_678_901)
    run = read_run(rec.run_dir)
    (m,) = run.topic(T.VEHICLE_POSE)
    o = m.data["pose"]["orientation"]
    q_back = np.array([o["w"], o["x"], o["y"], o["z"]])
    assert rotation_angle_between(quat_to_matrix(q), quat_to_matrix(q_back)) < 1e-12
    assert o["x"] == pytest.approx(q[1]) and o["w"] == pytest.approx(q[0])  # not shuffled
    assert m.data["pose"]["position"] == {"x": 1.0, "y": -2.0, "z": 0.5}
    assert m.data["frame_id"] == "world"
    wall = rec.wall0_ns + (12_345_678_901 - rec.mono0_ns)
    assert m.data["timestamp"] == {"sec": wall // 10**9, "nsec": wall % 10**9}
    (tf,) = run.topic(T.TF)
    assert tf.data["parent_frame_id"] == "world" and tf.data["child_frame_id"] == "vehicle"
    assert tf.data["rotation"] == o and tf.data["translation"] == m.data["pose"]["position"]


def test_mcap_opens_with_mcap_reader_and_schemas_are_foxglove(flight):
    run_dir, truth = flight
    with open(run_dir / T.MCAP_FILE, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_topic = {c.topic: (summary.schemas[c.schema_id], c) for c in summary.channels.values()}
        n = sum(1 for _ in reader.iter_messages())
    assert n == summary.statistics.message_count > 2000
    for topic, name in ((T.VEHICLE_POSE, "foxglove.PoseInFrame"), (T.DECK_POSE, "foxglove.PoseInFrame"),
                        (T.TF, "foxglove.FrameTransform"), (T.LOG, "foxglove.Log"),
                        (T.SETPOINT, "landing.Setpoint"), (T.PLAN, "landing.Plan"), (T.EVENTS, "landing.Event")):
        schema, channel = by_topic[topic]
        assert schema.name == name and schema.encoding == "jsonschema" and channel.message_encoding == "json"
    pose = json.loads(by_topic[T.VEHICLE_POSE][0].data)
    assert set(pose["properties"]) == {"timestamp", "frame_id", "pose"}
    assert set(pose["properties"]["timestamp"]["properties"]) == {"sec", "nsec"}
    assert set(pose["properties"]["pose"]["properties"]["orientation"]["properties"]) == {"x", "y", "z", "w"}
    assert set(pose["properties"]["pose"]["properties"]["position"]["properties"]) == {"x", "y", "z"}
    tf = json.loads(by_topic[T.TF][0].data)
    assert {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"} == set(tf["properties"])
    log = json.loads(by_topic[T.LOG][0].data)
    assert {"timestamp", "level", "message", "name", "file", "line"} == set(log["properties"])
    # every message decodes as JSON and validates the Foxglove field layout of its schema
    with open(run_dir / T.MCAP_FILE, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=[T.DECK_POSE]):
            d = json.loads(message.data)
            assert set(d) == {"timestamp", "frame_id", "pose"}
            assert d["timestamp"]["sec"] * 10**9 + d["timestamp"]["nsec"] == message.log_time


def test_tlog_opens_with_pymavlink_and_holds_both_directions(tmp_path):
    """Real MAVLink bytes over UDP on 127.0.0.1: a 'vehicle' socket sends heartbeats to the 'GCS'
    socket; the GCS logs what it received ('in') and what it sends ('out')."""
    vmav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gmav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        gcs.bind(("127.0.0.1", 0))
        veh.bind(("127.0.0.1", 0))
        gcs.settimeout(2.0)
        veh.settimeout(2.0)
        stamps = []
        with Recorder.create(tmp_path, "mav") as rec:
            for k in range(5):
                veh.sendto(vmav.heartbeat_encode(2, 3, 0, 0, 4).pack(vmav), gcs.getsockname())
                data, _ = gcs.recvfrom(2048)
                t_in = time.time()
                rec.mavlink("in", data, t_wall_s=t_in)
                out = gmav.heartbeat_encode(6, 8, 0, 0, 4).pack(gmav)
                gcs.sendto(out, veh.getsockname())
                veh.recvfrom(2048)
                t_out = time.time()
                rec.mavlink("out", out, t_wall_s=t_out)
                q = [1.0, 0.0, 0.0, 0.0]
                sat = gmav.set_attitude_target_encode(k, 1, 1, 0, q, 0.0, 0.0, 0.0, 0.5).pack(gmav)
                gcs.sendto(sat, veh.getsockname())
                veh.recvfrom(2048)
                rec.mavlink("out", sat)
                stamps += [t_in, t_out]
            with pytest.raises(ValueError, match="'in' or 'out'"):
                rec.mavlink("sideways", b"")
    finally:
        gcs.close()
        veh.close()
    conn = mavutil.mavlink_connection(str(rec.run_dir / T.TLOG_FILE))
    got = []
    try:
        for _ in range(100):  # bounded: 15 packets in the file
            m = conn.recv_match(blocking=False)
            if m is None:
                break
            got.append(m)
    finally:
        conn.close()
    hb = [(m.get_srcSystem(), m._timestamp) for m in got if m.get_type() == "HEARTBEAT"]
    assert [s for s, _ in hb] == [1, 255] * 5
    assert np.allclose([t for _, t in hb], stamps, atol=1e-6)  # the tlog's microsecond stamps
    sats = [m for m in got if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert [m.time_boot_ms for m in sats] == list(range(5)) and all(m.get_srcSystem() == 255 for m in sats)
    recs = read_tlog_records(rec.run_dir / T.TLOG_FILE)
    assert len(recs) == 15
    summ = json.loads((rec.run_dir / T.SUMMARY_FILE).read_text())
    assert summ["mavlink_records"] == {"in": 5, "out": 10}


def test_can_listener_writes_candump_from_a_virtual_bus(tmp_path):
    channel = f"flightlog-{uuid.uuid4().hex}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    frames = [can.Message(arbitration_id=0x600 + n, data=bytes([0x40, 0x41, 0x60, 0, n, 0, 0, 0]),
                          is_extended_id=False) for n in range(1, 6)]
    frames.append(can.Message(arbitration_id=0x80 + 2, data=bytes([0x10, 0x86, 0x11, 0, 0, 0, 0, 0]),
                              is_extended_id=False))  # an EMCY
    with Recorder.create(tmp_path, "can") as rec:
        notifier = can.Notifier(rx, [rec.can_listener()])
        try:
            for f in frames:
                tx.send(f)
            deadline = time.monotonic() + 3.0
            while rec._can_frames + len(rec._q) < len(frames) and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            notifier.stop()
            rx.shutdown()
            tx.shutdown()
    text = (rec.run_dir / T.CAN_FILE).read_text().splitlines()
    assert len(text) == len(frames)
    assert re.fullmatch(r"\(\d+\.\d{6}\) \S+ 601#4041600001000000 R", text[0])
    back = read_candump(rec.run_dir / T.CAN_FILE)
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [(f.arbitration_id, bytes(f.data)) for f in frames]


def test_full_queue_drops_and_counts_without_blocking(tmp_path):
    # The writer thread polls every 30 s here, so (after its first, empty look) nothing drains
    # while we log: the queue of 10 fills and the other 90 are dropped and counted.
    settings = RecorderSettings(max_queue=10, poll_interval_s=30.0)
    rec = Recorder.create(tmp_path, "drops", settings=settings)
    time.sleep(0.05)
    for k in range(100):
        rec.log(T.SETPOINT, {"k": k, "t_sent_ns": k})
    dropped = rec.dropped
    rec.close()
    run = read_run(rec.run_dir)
    written = [m.data["k"] for m in run.topic(T.SETPOINT)]
    assert dropped + len(written) == 100 and written == sorted(set(written))
    # exactly the first 10 unless a loaded machine delayed the writer's first look into our loop
    assert written[:10] == list(range(10)) and dropped >= 80
    assert run.summary["dropped"] == dropped
    assert any(f"dropped {dropped}" in w for w in run.warnings)
    rec.log(T.SETPOINT, {"k": 100})  # after close: counted, not written, no exception
    assert rec.dropped == dropped + 1


def test_unserialisable_message_is_counted_not_fatal(tmp_path):
    with Recorder.create(tmp_path, "bad") as rec:
        rec.log("/x", {"obj": object()})
        rec.log("/x", {"ok": 1, "nan": float("nan")})
    run = read_run(rec.run_dir)
    assert [m.data for m in run.topic("/x")] == [{"ok": 1, "nan": None}]
    assert run.summary["write_errors"] == 1 and "object is not JSON serialisable" in run.summary["first_write_error"]


_CHILD = textwrap.dedent("""
    import sys, time
    from flightlog.recorder import Recorder
    from pymavlink.dialects.v20 import common as mavlink2
    rec = Recorder.create(sys.argv[1], "crash", files={"scenario.toml": "name = 'crash'\\n"})
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    t_end = time.monotonic() + 20.0            # bounded even if the parent never kills us
    i = 0
    while time.monotonic() < t_end:
        rec.log("/setpoint", {"i": i, "t_sent_ns": time.monotonic_ns(), "pad": "x" * 200})
        rec.mavlink("out", mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav))
        print(i, flush=True)
        i += 1
        time.sleep(0.01)
""")


def test_a_recorder_left_open_is_closed_at_exit(tmp_path):
    code = ("import sys; from flightlog.recorder import Recorder\n"
            "rec = Recorder.create(sys.argv[1], 'forgot')\n"
            "[rec.log('/x', {'k': k}) for k in range(50)]\n")  # no close(): the program just ends
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True, timeout=60, cwd=ROOT)
    (run_dir,) = list(tmp_path.iterdir())
    run = read_run(run_dir)
    assert run.mcap.complete and run.summary["closed"] is True and run.summary["run"] == {"closed_by": "atexit"}
    assert [m.data["k"] for m in run.topic("/x")] == list(range(50))


def test_kill_9_loses_at_most_the_last_second(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(tmp_path)], stdout=subprocess.PIPE,
                            text=True, cwd=ROOT)
    last = -1
    try:
        t_start = time.monotonic()
        t_first = None
        while time.monotonic() - t_start < 30.0:
            line = proc.stdout.readline()
            if not line:
                break
            last = int(line)
            t_first = t_first or time.monotonic()
            if time.monotonic() - t_first > 2.5:   # 2.5 s of logging, then kill -9
                break
        proc.send_signal(signal.SIGKILL)
        t_kill = time.monotonic_ns()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL and last > 100
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    run = read_run(run_dir)
    assert run.truncated and run.summary["closed"] is False
    got = [m.data["i"] for m in run.topic(T.SETPOINT)]
    assert got == list(range(len(got)))                      # a clean prefix, nothing torn or reordered
    t_sent = [m.data["t_sent_ns"] for m in run.topic(T.SETPOINT)]
    # Everything logged more than 1 s before the kill is there: the newest recovered message is at
    # most 1 s older than the kill (the child logged right up to it).
    assert t_kill - t_sent[-1] <= 1_000_000_000, (t_kill - t_sent[-1]) / 1e9
    assert len(got) >= last - 100
    tlog = read_tlog_records(run_dir / T.TLOG_FILE)
    assert len(tlog) >= last - 100
    assert (run_dir / "scenario.toml").read_text() == "name = 'crash'\n"
    # and the review accepts it, with warnings
    from flightlog.review import review_run
    rv = review_run(run_dir)
    assert rv.metrics["truncated"] is True and rv.metrics["setpoints"] == len(got)
    assert any("truncated" in w for w in rv.warnings) and any("did not close" in w for w in rv.warnings)
    assert os.path.getsize(run_dir / T.MCAP_FILE) > 0
