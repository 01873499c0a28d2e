"""A run's records read back with the field's own readers, and the processes of a run found by a tag.

After a fault, every record of the run must read back up to the fault: run.mcap with mcap's own
stream reader (a file cut anywhere: what came before the cut), mavlink.tlog with pymavlink,
can.log with python-can's candump reader, summary.json as JSON, and ``land review``
(flightlog.review.review_run) must say what happened and when. :func:`read_back` reads them;
:func:`problems` says, in words, where they fall short of a fault at an instant. The fault matrix
(bench.fault_matrix) and tests/gcs/test_fly_killed.py both use these.

Times: run.mcap's log times, the .tlog's and can.log's stamps are the run's wall clock
(``wall0_ns + (t_mono - mono0_ns)``, the pair in summary.json); a fault instant is given on the
monotonic clock and mapped through the same pair.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

FLUSH_BUDGET_S = 0.5       # flightlog.recorder's flush interval: what a killed recorder may lose
TICK_S = 0.01              # the flight loop's period: a failsafe's event is stamped on its tick


def tagged(tag: str, var: str = "LAND_TEST_RUN") -> list[tuple[int, str]]:
    """(pid, command line) of every process whose environment has ``var=tag`` (every process of a
    run inherits it: the ground station, the clock's master, the world's roles, its workers)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            env = Path(f"/proc/{d}/environ").read_bytes()
            if f"{var}={tag}".encode() in env.split(b"\0"):
                out.append((int(d), Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:100]))
        except OSError:
            continue
    return out


def wait_gone(tag: str, since_s: float, limit_s: float = 10.0) -> tuple[list[tuple[int, str]], float]:
    """Wait (host time, every 20 ms, at most ``limit_s`` after ``since_s``, a ``time.monotonic()``)
    until no process tagged ``tag`` is left: (those left, seconds from ``since_s`` to the last look)."""
    left = tagged(tag)
    while left and time.monotonic() - since_s < limit_s:
        time.sleep(0.02)
        left = tagged(tag)
    return left, time.monotonic() - since_s


def mcap_messages(path: Path) -> list:
    """Every message mcap's own stream reader gets out of a file cut anywhere."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk
    out = []
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Chunk):
                    out.extend(r for r in breakup_chunk(rec) if isinstance(r, Message))
                elif isinstance(rec, Message):
                    out.append(rec)
        except Exception:         # noqa: BLE001 - the torn end of the file: what came before it is the record
            pass
    return out


def tlog_packets(path: Path, limit: int = 10 ** 6) -> list[tuple[float, str]]:
    """(stamp s, message type) of every packet pymavlink reads from a .tlog, in order."""
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(str(path))
    out = []
    try:
        for _ in range(limit):
            m = conn.recv_match(blocking=False)
            if m is None:
                break
            out.append((float(getattr(m, "_timestamp", 0.0)), m.get_type()))
    finally:
        conn.close()
    return out


def can_frames(path: Path) -> list:
    """Every frame python-can's candump reader gets from a can.log."""
    import can
    return list(can.CanutilsLogReader(str(path)))


@dataclass
class Readback:
    run_dir: Path
    mcap: list = field(default_factory=list)             # mcap Message records
    events: list[dict] = field(default_factory=list)     # the JSON events among them
    tlog: list[tuple[float, str]] = field(default_factory=list)
    can: list = field(default_factory=list)
    can_whole: bool = True                               # the last line of can.log ends with a newline
    summary: dict | None = None
    review: object | None = None                         # flightlog.review.Review
    errors: list[str] = field(default_factory=list)      # a reader that failed outright

    def wall_ns(self, t_mono_ns: int) -> int | None:
        s = self.summary or {}
        if isinstance(s.get("mono0_ns"), int) and isinstance(s.get("wall0_ns"), int):
            return s["wall0_ns"] + (t_mono_ns - s["mono0_ns"])
        return None


def read_back(run_dir: Path) -> Readback:
    """Read every record of ``run_dir`` with its own reader; what fails outright is in ``errors``."""
    from flightlog.review import review_run
    run_dir = Path(run_dir)
    rb = Readback(run_dir)
    try:
        rb.mcap = mcap_messages(run_dir / "run.mcap")
        rb.events = [json.loads(m.data) for m in rb.mcap if m.data[:1] == b"{"]
    except (OSError, ValueError) as exc:
        rb.errors.append(f"run.mcap: {exc}")
    try:
        rb.tlog = tlog_packets(run_dir / "mavlink.tlog")
    except Exception as exc:     # noqa: BLE001 - pymavlink raises bare exceptions
        rb.errors.append(f"mavlink.tlog: {type(exc).__name__}: {exc}")
    try:
        rb.can = can_frames(run_dir / "can.log")
        rb.can_whole = (run_dir / "can.log").read_bytes().endswith(b"\n") or not rb.can
    except Exception as exc:     # noqa: BLE001 - python-can raises ValueError and others on a torn line
        rb.errors.append(f"can.log: {type(exc).__name__}: {exc}")
    try:
        rb.summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        rb.errors.append(f"summary.json: {exc}")
    try:
        rb.review = review_run(run_dir)
    except Exception as exc:     # noqa: BLE001 - a review that cannot be made is the finding
        rb.errors.append(f"land review: {type(exc).__name__}: {exc}")
    return rb


def problems(rb: Readback, *, fault_t_ns: int | None, closed: bool, failsafe: str | None,
             failsafe_t_ns: int | None, outcome: str | None, with_rig: bool = True) -> list[str]:
    """Where the records fall short: each reads back up to the fault (a killed recorder: up to
    FLUSH_BUDGET_S before it), summary.json says whether the recorder closed the run, and the review
    names the outcome (``outcome``; None: a killed ground station, the review says where the record
    ends) and the failsafe with its instant (within a loop tick)."""
    out = list(rb.errors)
    lose_s = 0.0 if closed else FLUSH_BUDGET_S + 2 * TICK_S
    fault_wall = None if fault_t_ns is None else rb.wall_ns(fault_t_ns)
    if not rb.mcap:
        out.append("run.mcap: no message read back")
    elif fault_wall is not None and max(m.log_time for m in rb.mcap) < fault_wall - int(lose_s * 1e9):
        out.append(f"run.mcap: ends {(fault_wall - max(m.log_time for m in rb.mcap)) * 1e-9:.3f} s before the fault")
    if not rb.tlog:
        out.append("mavlink.tlog: no packet read back")
    elif fault_wall is not None and rb.tlog[-1][0] < fault_wall * 1e-9 - lose_s - 1e-6:   # stamps are whole us
        out.append(f"mavlink.tlog: ends {fault_wall * 1e-9 - rb.tlog[-1][0]:.3f} s before the fault")
    if with_rig:
        if not rb.can:
            out.append("can.log: no frame read back")
        elif fault_wall is not None and max(f.timestamp for f in rb.can) < fault_wall * 1e-9 - lose_s - 0.2:
            # the drives' frames are 0.1 s apart at the slowest (heartbeats), and a cut rig sends none
            out.append(f"can.log: ends {fault_wall * 1e-9 - max(f.timestamp for f in rb.can):.3f} s before the fault")
        if not rb.can_whole:
            out.append("can.log: the last line is torn")
    if rb.summary is not None and bool(rb.summary.get("closed")) != closed:
        out.append(f"summary.json: closed is {rb.summary.get('closed')!r}, expected {closed}")
    rv = rb.review
    if rv is None:
        return out
    text = rv.metrics.get("outcome") or ""
    if outcome is None:
        if not text.startswith("unknown: no outcome recorded (log truncated); the record ends at ") or ", in phase " not in text:
            out.append(f"land review: outcome {text!r}, expected where the record ends and in which phase")
    elif text != outcome:
        out.append(f"land review: outcome {text!r}, expected {outcome!r}")
    if failsafe is not None:
        fs = [e for e in rv.data.events if e.kind == "failsafe" and e.text.startswith(f"{failsafe}:")]
        if not fs:
            out.append(f"land review: no {failsafe} failsafe among {[e.text[:40] for e in rv.data.events if e.kind == 'failsafe']}")
        elif failsafe_t_ns is not None:
            t_ns = rv.data.t0_mono_ns + int(round(fs[0].t_s * 1e9))
            if abs(t_ns - failsafe_t_ns) > TICK_S * 1e9:
                out.append(f"land review: {failsafe} at {(t_ns - failsafe_t_ns) * 1e-9:+.3f} s from the flight's own instant")
    return out
