"""Read a run folder back: the MCAP (tolerant of truncation), summary.json, the .tlog and the candump log.

How the ``mcap`` package (1.x) meets a truncated file: its seeking reader (``make_reader``) looks for
the footer at the end of the file and, without one, fails (it reads the tail as a footer and raises,
e.g. ``RecordLengthLimitExceeded``); its ``StreamReader`` yields records in file order and raises
(``EndOfFile``, ``struct.error``, a CRC or decompression error) only when it reaches the cut. So
this reader walks the records with ``StreamReader(validate_crcs=True)`` and keeps everything
before the first error: every complete chunk survives, a partial chunk fails its CRC (or its
decompression) and is dropped as a whole, never half-decoded.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

from flightlog import topics as T

# A truncated or corrupt length field can claim gigabytes: refuse records larger than this.
_RECORD_SIZE_LIMIT = 256 * 1024 * 1024


class RunFolderError(ValueError):
    """A path that is not a readable run folder; ``str()`` is the one-line message for the user."""


@dataclass(frozen=True)
class Message:
    """One decoded MCAP message: the producer's monotonic time, the wall time, the JSON payload."""

    topic: str
    t_mono_ns: int
    t_wall_ns: int
    data: dict


@dataclass
class McapContents:
    messages: dict[str, list[Message]] = field(default_factory=dict)   # per topic, in file order
    schemas: dict[str, tuple[str, str, bytes]] = field(default_factory=dict)  # topic -> (name, encoding, data)
    message_encodings: dict[str, str] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False        # the footer was reached
    error: str | None = None      # what stopped the reader, if it stopped early
    bad_messages: int = 0         # messages whose JSON did not decode
    bytes_total: int = 0


def read_mcap(path: str | Path) -> McapContents:
    """Every message that can be recovered from ``path`` (complete or truncated)."""
    from mcap.records import Channel, Footer, Message as McapMessage, Metadata, Schema
    from mcap.stream_reader import StreamReader

    path = Path(path)
    out = McapContents(bytes_total=path.stat().st_size)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with path.open("rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=_RECORD_SIZE_LIMIT)
        try:
            for rec in reader.records:
                if isinstance(rec, McapMessage):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        out.bad_messages += 1
                        continue
                    try:
                        data = json.loads(rec.data)
                    except ValueError:
                        out.bad_messages += 1
                        continue
                    out.messages.setdefault(ch.topic, []).append(
                        Message(ch.topic, int(rec.publish_time), int(rec.log_time), data))
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                    s = schemas.get(rec.schema_id)
                    if s is not None:
                        out.schemas[rec.topic] = (s.name, s.encoding, bytes(s.data))
                    out.message_encodings[rec.topic] = rec.message_encoding
                elif isinstance(rec, Metadata):
                    out.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Footer):
                    out.complete = True
        except Exception as exc:  # noqa: BLE001 - any failure past this point is the truncation
            if not out.complete:
                out.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return out


@dataclass
class RunLog:
    """A run folder as read back."""

    run_dir: Path
    mcap: McapContents
    summary: dict | None
    files: list[str]
    warnings: list[str] = field(default_factory=list)

    def topic(self, name: str) -> list[Message]:
        return self.mcap.messages.get(name, [])

    @property
    def truncated(self) -> bool:
        return not self.mcap.complete

    @property
    def message_count(self) -> int:
        return sum(len(v) for v in self.mcap.messages.values())


def is_run_folder(path: Path) -> bool:
    return path.is_dir() and ((path / T.MCAP_FILE).is_file() or (path / T.SUMMARY_FILE).is_file())


def read_run(run_dir: str | Path) -> RunLog:
    """Read a run folder; raises :class:`RunFolderError` (one line) if it is not one.

    A truncated MCAP, a missing or unreadable summary.json are warnings in ``RunLog.warnings``.
    """
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise RunFolderError(f"{run_dir}: no such folder, expected a run folder (logs/<date>-<time>-<name>/)")
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: is a file, expected a run folder (logs/<date>-<time>-<name>/)")
    if not is_run_folder(run_dir):
        runs = sorted(p.name for p in run_dir.iterdir() if is_run_folder(p))
        if runs:
            raise RunFolderError(f"{run_dir}: a folder of {len(runs)} runs, expected one run folder "
                                 f"(e.g. {run_dir / runs[-1]})")
        raise RunFolderError(f"{run_dir}: not a run folder, expected {T.MCAP_FILE} and {T.SUMMARY_FILE} "
                             "written by the flight-log recorder")
    warnings: list[str] = []
    summary = None
    sp = run_dir / T.SUMMARY_FILE
    if sp.is_file():
        try:
            summary = json.loads(sp.read_text())
            if not isinstance(summary, dict):
                raise ValueError("not a JSON object")
        except (ValueError, OSError) as exc:
            warnings.append(f"{sp.name}: unreadable ({exc}); ignored")
            summary = None
    else:
        warnings.append(f"{T.SUMMARY_FILE} missing")
    mp = run_dir / T.MCAP_FILE
    if mp.is_file():
        mc = read_mcap(mp)
    else:
        mc = McapContents(error="no file")
        warnings.append(f"{T.MCAP_FILE} missing")
    if mp.is_file() and not mc.complete:
        n = sum(len(v) for v in mc.messages.values())
        warnings.append(f"{T.MCAP_FILE} is truncated ({mc.error}); recovered {n} messages from "
                        f"{mc.bytes_total} bytes")
    if mc.bad_messages:
        warnings.append(f"{T.MCAP_FILE}: {mc.bad_messages} messages could not be decoded; skipped")
    if summary is not None and summary.get("closed") is False:
        warnings.append("the recorder did not close this run (the process ended without close())")
    if summary is not None and summary.get("dropped"):
        warnings.append(f"the recorder dropped {summary['dropped']} messages (queue full)")
    files = sorted(p.name for p in run_dir.iterdir())
    return RunLog(run_dir, mc, summary, files, warnings)


# ---------------------------------------------------------------- .tlog and candump

def read_tlog_records(path: str | Path) -> list[tuple[int, bytes]]:
    """Split a .tlog into (t_us since the Unix epoch, MAVLink packet bytes), one per packet.

    Uses the MAVLink framing (v1 0xFE / v2 0xFD with its signature flag) to find each packet's
    length; a torn last record (a kill mid-write) is left out.
    """
    data = Path(path).read_bytes()
    out, i, n = [], 0, len(data)
    while i + 8 < n:
        (t_us,) = struct.unpack_from(">Q", data, i)
        j = i + 8
        stx = data[j]
        if stx == 0xFE and j + 2 <= n:
            length = 8 + data[j + 1]
        elif stx == 0xFD and j + 3 <= n:
            length = 12 + data[j + 1] + (13 if data[j + 2] & 0x01 else 0)
        else:
            break  # not a packet start: the rest cannot be framed
        if j + length > n:
            break
        out.append((t_us, data[j:j + length]))
        i = j + length
    return out


def read_candump(path: str | Path) -> list:
    """The frames of a candump -L log as python-can Messages (a torn last line is left out)."""
    import io

    import can

    text = Path(path).read_text(errors="replace")
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    return list(can.CanutilsLogReader(io.StringIO(text)))
