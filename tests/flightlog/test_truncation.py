"""A log cut at random points is read back as a clean prefix and still reviewed."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from pymavlink import mavutil

from flightlog import topics as T
from flightlog.reader import RunFolderError, read_candump, read_mcap, read_run, read_tlog_records
from flightlog.review import review_run


def _chunk_ends_and_counts(path):
    """(end offset, message count) of every chunk of a complete MCAP, from its chunk index."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        out = []
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset)
            chunk = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
            n = sum(isinstance(r, McapMessage) for r in breakup_chunk(chunk))
            out.append((ci.chunk_start_offset + ci.chunk_length, n))
    return out


def _copy_cut(src, dst, name, cut):
    shutil.copytree(src, dst)
    data = (src / name).read_bytes()
    (dst / name).write_bytes(data[:cut])
    return dst


def test_mcap_cut_at_random_points_recovers_a_prefix_and_is_reviewed(flight, tmp_path):
    run_dir, truth = flight
    full = read_mcap(run_dir / T.MCAP_FILE)
    assert full.complete and full.error is None
    size = (run_dir / T.MCAP_FILE).stat().st_size
    chunks = _chunk_ends_and_counts(run_dir / T.MCAP_FILE)
    assert len(chunks) > 10 and sum(n for _, n in chunks) == sum(len(v) for v in full.messages.values())
    rng = np.random.default_rng(11)
    cuts = sorted(int(c) for c in rng.integers(200, size - 1, size=8))
    prev = -1
    for k, cut in enumerate(cuts):
        d = _copy_cut(run_dir, tmp_path / f"cut{k}", T.MCAP_FILE, cut)
        part = read_mcap(d / T.MCAP_FILE)
        assert not part.complete and part.error
        n = 0
        for topic, msgs in part.messages.items():
            # what is recovered is exactly the first len(msgs) messages of the topic, equal
            assert msgs == full.messages[topic][:len(msgs)]
            n += len(msgs)
        assert n >= prev  # a longer file never yields fewer messages
        prev = n
        # every chunk that ends before the cut is recovered whole; the torn one is dropped whole
        assert n == sum(c for end, c in chunks if end <= cut)
        rv = review_run(d)
        assert rv.metrics["truncated"] is True
        assert any(f"{T.MCAP_FILE} is truncated" in w for w in rv.warnings)
        assert rv.metrics["messages"] == {t: len(v) for t, v in sorted(part.messages.items())}


def test_cut_inside_the_header_reviews_what_else_is_there(flight, tmp_path):
    run_dir, _ = flight
    d = _copy_cut(run_dir, tmp_path / "cut", T.MCAP_FILE, 5)
    run = read_run(d)
    assert run.message_count == 0 and run.truncated
    rv = review_run(d)                 # the .tlog still holds the MAVLink traffic
    assert rv.metrics["mavlink_packets"] > 0 and rv.metrics["setpoints"] is None


def test_empty_run_is_refused_in_one_line(tmp_path):
    d = tmp_path / "20260101-000000-empty"
    d.mkdir()
    (d / T.MCAP_FILE).write_bytes(b"")
    (d / T.SUMMARY_FILE).write_text('{"closed": false}')
    with pytest.raises(RunFolderError, match="no messages recorded") as e:
        review_run(d)
    assert "\n" not in str(e.value)


def test_tlog_and_candump_cut_mid_record(flight, rig_move, tmp_path):
    run_dir, truth = flight
    recs = read_tlog_records(run_dir / T.TLOG_FILE)
    assert len(recs) == truth.attitude_targets + 2 * truth.gcs_heartbeats
    data = (run_dir / T.TLOG_FILE).read_bytes()
    # cut 5 bytes into the 101st packet's payload: 100 whole records remain
    offset = sum(8 + len(p) for _, p in recs[:100]) + 8 + 5
    d = _copy_cut(run_dir, tmp_path / "tlog", T.TLOG_FILE, offset)
    assert read_tlog_records(d / T.TLOG_FILE) == recs[:100]
    conn = mavutil.mavlink_connection(str(d / T.TLOG_FILE))
    try:
        n = 0
        for _ in range(1000):
            if conn.recv_match(blocking=False) is None:
                break
            n += 1
    finally:
        conn.close()
    assert n == 100
    assert len(data) > offset
    rig_dir, rig_truth = rig_move
    text = (rig_dir / T.CAN_FILE).read_text()
    cut = text.index("\n", len(text) // 2) + 10  # ten characters into a line
    d2 = _copy_cut(rig_dir, tmp_path / "can", T.CAN_FILE, cut)
    frames = read_candump(d2 / T.CAN_FILE)
    assert len(frames) == text[:cut].count("\n")
    full = read_candump(rig_dir / T.CAN_FILE)
    assert len(full) == rig_truth.can_frames
    assert [(f.arbitration_id, bytes(f.data)) for f in frames] == [(f.arbitration_id, bytes(f.data))
                                                                   for f in full[:len(frames)]]
