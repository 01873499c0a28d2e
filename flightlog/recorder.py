"""The run recorder: one folder per run with an MCAP file, a MAVLink .tlog, a candump log and a summary.

Callers (the 100 Hz loop, the mocap reader, the CAN notifier, the rig) never wait on the disk:
every ``log``/``log_pose``/``event``/``mavlink``/CAN call appends a tuple to a bounded in-memory
queue and returns; one writer thread serialises (JSON), writes and flushes. When the queue is full
the message is dropped and counted (``Recorder.dropped``), never blocking the caller.

Crash safety: MCAP chunks are small (``chunk_size``) and every file is flushed to the OS at least
every ``flush_interval_s`` (0.5 s by default), so after ``kill -9`` everything older than that is
in the files; ``flightlog.reader`` recovers it from the truncated MCAP. (An OS crash or power loss
can lose what the kernel had not written yet: ``fsync`` happens only on ``close``.)

Topic layout and keys: :mod:`flightlog.topics`.
"""

from __future__ import annotations

import atexit
import collections
import json
import os
import re
import struct
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from mcap.writer import CompressionType, Writer

from flightlog import topics as T
import timebase

RECORDER_VERSION = 1


@dataclass(frozen=True)
class RecorderSettings:
    """Tuning of the writer side; the defaults suit a 100 Hz loop with a few hundred messages/s."""

    max_queue: int = 200_000          # messages held before drops start (about minutes at 1 kHz)
    flush_interval_s: float = 0.5     # every file reaches the OS at least this often (<= 1 s: kill -9 budget)
    poll_interval_s: float = 0.02     # how often the writer thread looks at the queue
    chunk_size_bytes: int = 32 * 1024  # MCAP chunk size: a truncated file loses at most one chunk
    compression: str = "zstd"         # "zstd", "lz4" or "none"


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, (bytes, bytearray)):
        return o.hex()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, (tuple, set, frozenset)):
        return list(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def to_json_bytes(obj) -> bytes:
    """Compact JSON of a message (numpy arrays and scalars allowed); NaN/inf become null."""
    try:
        return json.dumps(obj, separators=(",", ":"), default=_json_default, allow_nan=False).encode()
    except ValueError:  # NaN or inf somewhere: JSON has no such numbers, store null
        return json.dumps(_nan_to_none(obj), separators=(",", ":"), default=_json_default,
                          allow_nan=False).encode()


def _nan_to_none(o):
    if isinstance(o, float):
        return o if np.isfinite(o) else None
    if isinstance(o, np.ndarray):
        return _nan_to_none(o.tolist())
    if isinstance(o, np.floating):
        return _nan_to_none(float(o))
    if isinstance(o, dict):
        return {k: _nan_to_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_nan_to_none(v) for v in o]
    return o


def _time_msg(t_wall_ns: int) -> dict:
    return {"sec": t_wall_ns // 1_000_000_000, "nsec": t_wall_ns % 1_000_000_000}


def _safe_name(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-.")
    return s or "run"


_OPEN: "weakref.WeakSet[Recorder]" = weakref.WeakSet()


@atexit.register
def _close_open_recorders() -> None:
    """At interpreter exit, close recorders the program forgot (the writer is a daemon thread)."""
    for rec in list(_OPEN):
        try:
            rec.close({"closed_by": "atexit"})
        except Exception:  # noqa: BLE001 - exiting anyway; the files stay readable as truncated
            pass


class _CanQueueListener(can.Listener):
    """A python-can Listener that hands frames to the recorder's queue (the Notifier never waits)."""

    def __init__(self, rec: "Recorder"):
        self._rec = rec

    def on_message_received(self, msg: can.Message) -> None:
        self._rec._put(("can", msg))

    def stop(self) -> None:  # the recorder owns the file; nothing to do here
        pass


class Recorder:
    """Writes one run folder. Thread-safe producers; one writer thread. See the module docstring."""

    def __init__(self, run_dir: Path, name: str, clock_ns, settings: RecorderSettings):
        self.run_dir = run_dir
        self.name = name
        self._clock_ns = clock_ns
        self.settings = settings
        # One (monotonic, wall) pair per file: log_time = wall0 + (t_mono - mono0).
        self.mono0_ns = int(clock_ns())
        self.wall0_ns = timebase.time_ns()
        self._q: collections.deque = collections.deque()
        self._max = settings.max_queue
        self._drop_lock = threading.Lock()
        self._dropped = 0
        self._closed = False
        self._stop = threading.Event()
        self._counts: dict[str, int] = collections.Counter()
        self._mav_counts = {"in": 0, "out": 0}
        self._can_frames = 0
        self._write_errors = 0
        self._first_error: str | None = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._topic_schema: dict[str, tuple[str, bytes]] = {}
        # called by the writer thread with each message written to run.mcap (flightlog.live)
        self._tees: list = []
        self._t_first_mono: int | None = None
        self._t_last_mono: int | None = None

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[settings.compression]
        self._mcap_f = open(run_dir / T.MCAP_FILE, "wb")
        self._mcap = Writer(self._mcap_f, chunk_size=settings.chunk_size_bytes, compression=comp)
        self._mcap.start(profile="", library=f"landing-gcs flightlog {RECORDER_VERSION}")
        self._mcap.add_metadata("recorder", {
            "name": name, "mono0_ns": str(self.mono0_ns), "wall0_ns": str(self.wall0_ns),
            "version": str(RECORDER_VERSION), "world_frame": "ENU", "body_frame": "FLU"})
        self._mcap_f.flush()
        self._tlog_f = open(run_dir / T.TLOG_FILE, "wb")
        self._can_f = open(run_dir / T.CAN_FILE, "w")
        self._can_writer = can.CanutilsLogWriter(self._can_f)
        self._write_summary({"closed": False})
        self._thread = threading.Thread(target=self._run, name=f"flightlog-{name}", daemon=True)
        self._thread.start()
        _OPEN.add(self)

    # ------------------------------------------------------------ construction

    @classmethod
    def create(cls, log_dir: Path | str, name: str, *, files: dict[str, str | bytes] | None = None,
               clock_ns=timebase.monotonic_ns, settings: RecorderSettings | None = None) -> "Recorder":
        """Make ``log_dir/<YYYYmmdd>-<HHMMSS>-<name>/``, copy ``files`` (file name -> content) in and start.

        ``clock_ns`` is the monotonic clock (ns) the callers' timestamps come from; it stamps any
        message logged without ``t_mono_ns``.
        """
        files = dict(files or {})
        for fname in files:
            if Path(fname).name != fname or fname in ("", ".", "..") or fname in (
                    T.MCAP_FILE, T.TLOG_FILE, T.CAN_FILE, T.SUMMARY_FILE):
                raise ValueError(f"files: {fname!r}: expected a plain file name other than the recorder's own")
        log_dir = Path(log_dir)
        log_dir.mkdir(parents=True, exist_ok=True)
        stem = f"{time.strftime('%Y%m%d-%H%M%S')}-{_safe_name(name)}"
        run_dir = log_dir / stem
        for i in range(2, 1000):
            try:
                run_dir.mkdir()
                break
            except FileExistsError:
                run_dir = log_dir / f"{stem}-{i}"
        else:  # pragma: no cover - a thousand runs in one second
            raise FileExistsError(f"{log_dir}: no free run folder name for {stem}")
        for fname, content in files.items():
            p = run_dir / fname
            if isinstance(content, bytes):
                p.write_bytes(content)
            else:
                p.write_text(content)
        return cls(run_dir, name, clock_ns, settings or RecorderSettings())

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.close({"error": f"{exc_type.__name__}: {exc}"})

    # ------------------------------------------------------------ producers (never block)

    @property
    def dropped(self) -> int:
        """Messages dropped because the queue was full (or logged after close)."""
        return self._dropped

    def _put(self, item) -> None:
        # deque.append is atomic under the GIL; the size check may overshoot by a few items
        # when several threads log at once, which is harmless for a bound.
        if self._closed or len(self._q) >= self._max:
            with self._drop_lock:
                self._dropped += 1
            return
        self._q.append(item)

    def log(self, topic: str, data: dict, t_mono_ns: int | None = None) -> None:
        """Queue ``data`` (a JSON-able dict; numpy allowed) on ``topic``. The dict is owned by the
        recorder from here on: do not mutate it (or arrays in it) afterwards."""
        self._put(("msg", topic, data, self._clock_ns() if t_mono_ns is None else int(t_mono_ns)))

    def log_pose(self, topic: str, p_world_m, q_world_body, t_mono_ns: int | None = None,
                 frame_id: str = "world") -> None:
        """Queue a pose (position m, quaternion (w, x, y, z) world <- body) as foxglove.PoseInFrame
        on ``topic`` and as foxglove.FrameTransform on ``/tf``."""
        t = self._clock_ns() if t_mono_ns is None else int(t_mono_ns)
        p, q = p_world_m, q_world_body  # copied into floats now: the caller may reuse its arrays
        self._put(("pose", topic, (float(p[0]), float(p[1]), float(p[2])),
                   (float(q[0]), float(q[1]), float(q[2]), float(q[3])), t, frame_id))

    def event(self, kind: str, text: str, t_mono_ns: int | None = None, **fields) -> None:
        """Queue an event on ``/events`` (mirrored on ``/log``): outcome, touchdown, failsafe, replan, ..."""
        t = self._clock_ns() if t_mono_ns is None else int(t_mono_ns)
        self._put(("event", kind, text, fields, t))

    def mavlink(self, direction: str, raw: bytes, t_wall_s: float | None = None) -> None:
        """Queue raw MAVLink bytes (one packet or a datagram of packets) for the .tlog.
        ``direction`` is 'in' (from the vehicle) or 'out' (to it); ``t_wall_s`` defaults to now."""
        if direction not in ("in", "out"):
            raise ValueError(f"direction: found {direction!r}, expected 'in' or 'out'")
        t_us = timebase.time_ns() // 1000 if t_wall_s is None else int(round(t_wall_s * 1e6))
        self._put(("mav", direction, bytes(raw), t_us))

    def add_tee(self, tee) -> None:
        """``tee(topic, schema_name, schema_json, data, log_time_ns)`` for every message written to
        run.mcap from now on, in the writer thread (it must not raise: flightlog.live.LiveView)."""
        self._tees.append(tee)

    def can_listener(self) -> can.Listener:
        """A python-can Listener (for ``can.Notifier``) that records every frame in ``can.log``."""
        return _CanQueueListener(self)

    # ------------------------------------------------------------ writer thread

    def _wall_ns(self, t_mono_ns: int) -> int:
        return max(0, self.wall0_ns + (t_mono_ns - self.mono0_ns))

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sname, sbytes = T.schema_for_topic(topic)
            self._topic_schema[topic] = (sname, sbytes)
            sid = self._schemas.get(sname)
            if sid is None:
                sid = self._mcap.register_schema(name=sname, encoding="jsonschema", data=sbytes)
                self._schemas[sname] = sid
            cid = self._mcap.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
        return cid

    def _write_mcap(self, topic: str, payload, t_mono_ns: int) -> None:
        data = to_json_bytes(payload)
        cid = self._channel(topic)
        log_time = self._wall_ns(t_mono_ns)
        self._mcap.add_message(channel_id=cid, log_time=log_time, data=data,
                               publish_time=max(0, t_mono_ns), sequence=self._counts[topic])
        for tee in self._tees:
            tee(topic, *self._topic_schema[topic], data, log_time)
        self._counts[topic] += 1
        if self._t_first_mono is None or t_mono_ns < self._t_first_mono:
            self._t_first_mono = t_mono_ns
        if self._t_last_mono is None or t_mono_ns > self._t_last_mono:
            self._t_last_mono = t_mono_ns

    def _handle(self, item) -> None:
        kind = item[0]
        if kind == "msg":
            _, topic, data, t = item
            self._write_mcap(topic, data, t)
        elif kind == "pose":
            _, topic, p, q, t, frame_id = item
            ts = _time_msg(self._wall_ns(t))
            w, x, y, z = q
            pos = {"x": p[0], "y": p[1], "z": p[2]}
            ori = {"x": x, "y": y, "z": z, "w": w}  # Foxglove field names; project tuples are (w, x, y, z)
            self._write_mcap(topic, {"timestamp": ts, "frame_id": frame_id,
                                     "pose": {"position": pos, "orientation": ori}}, t)
            self._write_mcap(T.TF, {"timestamp": ts, "parent_frame_id": frame_id,
                                    "child_frame_id": T.frame_child_of(topic),
                                    "translation": pos, "rotation": ori}, t)
        elif kind == "event":
            _, ekind, text, fields, t = item
            self._write_mcap(T.EVENTS, {**fields, "kind": ekind, "text": text}, t)
            level = T.LOG_LEVEL_WARNING if ekind == T.EVENT_FAILSAFE else T.LOG_LEVEL_INFO
            self._write_mcap(T.LOG, {"timestamp": _time_msg(self._wall_ns(t)), "level": level,
                                     "message": f"{ekind}: {text}", "name": self.name, "file": "", "line": 0}, t)
        elif kind == "mav":
            _, direction, raw, t_us = item
            self._tlog_f.write(struct.pack(">Q", max(0, t_us)) + raw)
            self._mav_counts[direction] += 1
        elif kind == "can":
            self._can_writer.on_message_received(item[1])
            self._can_frames += 1

    def _flush(self) -> None:
        self._mcap.flush()     # finishes the open chunk and writes it out
        self._mcap_f.flush()
        self._tlog_f.flush()
        self._can_f.flush()

    def _drain(self) -> int:
        n = 0
        q = self._q
        while q:
            item = q.popleft()
            try:
                self._handle(item)
            except Exception as exc:  # a bad message must not stop the recording
                self._write_errors += 1
                if self._first_error is None:
                    self._first_error = f"{item[0]} {item[1] if len(item) > 1 else ''}: {type(exc).__name__}: {exc}"
            n += 1
        return n

    def _run(self) -> None:
        s = self.settings
        last_flush = timebase.monotonic()
        dirty = False
        while not self._stop.is_set():
            if self._drain():
                dirty = True
            now = timebase.monotonic()
            if dirty and now - last_flush >= s.flush_interval_s:
                self._safe_flush()
                last_flush, dirty = now, False
            self._stop.wait(s.poll_interval_s)
        self._drain()
        self._safe_flush()

    def _safe_flush(self) -> None:
        try:
            self._flush()
        except Exception as exc:  # e.g. disk full: keep the thread alive, count it
            self._write_errors += 1
            if self._first_error is None:
                self._first_error = f"flush: {type(exc).__name__}: {exc}"

    # ------------------------------------------------------------ close and summary

    def _write_summary(self, extra: dict) -> None:
        summ = {
            "name": self.name, "recorder_version": RECORDER_VERSION,
            "mono0_ns": self.mono0_ns, "wall0_ns": self.wall0_ns,
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.wall0_ns / 1e9)),
            "files": sorted(p.name for p in self.run_dir.iterdir() if p.name != T.SUMMARY_FILE),
            **extra,
        }
        tmp = self.run_dir / (T.SUMMARY_FILE + ".tmp")
        tmp.write_bytes(to_json_bytes(summ) + b"\n")
        os.replace(tmp, self.run_dir / T.SUMMARY_FILE)

    def close(self, summary: dict | None = None) -> Path:
        """Drain the queue, finish the MCAP (index and summary), write ``summary.json``; returns run_dir.

        ``summary`` (JSON-able) is stored under the key ``run``. Calling close again does nothing."""
        if self._closed:
            return self.run_dir
        self._closed = True
        _OPEN.discard(self)
        self._stop.set()
        self._thread.join()
        try:
            self._mcap.finish()
        except Exception as exc:  # noqa: BLE001 - the summary must still be written
            self._write_errors += 1
            self._first_error = self._first_error or f"finish: {type(exc).__name__}: {exc}"
        for f in (self._mcap_f, self._tlog_f, self._can_f):
            try:
                f.flush()
                os.fsync(f.fileno())
            except OSError as exc:
                self._write_errors += 1
                self._first_error = self._first_error or f"close: {exc}"
            finally:
                f.close()
        self._write_summary({
            "closed": True,
            "duration_s": None if self._t_first_mono is None else (self._t_last_mono - self._t_first_mono) / 1e9,
            "messages": dict(sorted(self._counts.items())),
            "mavlink_records": dict(self._mav_counts),
            "can_frames": self._can_frames,
            "dropped": self._dropped,
            "write_errors": self._write_errors,
            "first_write_error": self._first_error,
            "run": summary,
        })
        return self.run_dir
