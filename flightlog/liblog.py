"""The libraries' log lines (canopen, python-can, pymavlink) through the project's own reporting.

Without a handler, Python prints a library's warnings and errors to the terminal as they are
("Transfer aborted by client with code 0x05040000"), with nothing to say which link or drive
they came from or what the code means. :func:`route_library_logs` takes those loggers over: each
record becomes one line in words, with the library and the CiA 301 meaning of an SDO abort code,
handed to a sink the caller owns (the run's record, the rig process's events, stderr with a prefix).
"""

from __future__ import annotations

import logging
import re

LIBRARIES = ("canopen", "can", "pymavlink")

# CiA 301 SDO abort codes canopen reports (7.2.4.3.17)
SDO_ABORT_CODES = {
    0x05030000: "toggle bit not alternated",
    0x05040000: "SDO protocol timed out",
    0x05040001: "command specifier not valid",
    0x05040004: "CRC error",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write-only object",
    0x06010002: "attempt to write a read-only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06070010: "data type does not match",
    0x06090011: "sub-index does not exist",
    0x06090030: "value range of parameter exceeded",
    0x08000000: "general error",
    0x08000020: "data cannot be transferred or stored",
    0x08000022: "data cannot be transferred in the device's present state",
}

_ABORT_RE = re.compile(r"Transfer aborted by (client|server) with code 0x([0-9A-Fa-f]{8})")


def describe(record: logging.LogRecord) -> str:
    """One line for a library's log record: the library, then the message in words."""
    lib = record.name.split(".")[0]
    msg = record.getMessage().strip()
    text = msg.splitlines()[0] if msg else record.levelname
    m = _ABORT_RE.search(text)
    if m:
        code = int(m.group(2), 16)
        who = "this side" if m.group(1) == "client" else "the drive"
        meaning = SDO_ABORT_CODES.get(code, "an abort code CiA 301 does not name")
        text = f"an SDO transfer was aborted by {who}: 0x{code:08X} ({meaning})"
    elif lib == "canopen" and text.startswith("No SDO response received"):
        text = "no SDO answer in time; asking again"
    return f"{lib}: {text}"


class _Route(logging.Handler):
    def __init__(self, sink, level: int):
        super().__init__(level)
        self.sink = sink

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.sink(record.levelno, describe(record))
        except Exception:  # noqa: BLE001 - a reporting sink must never break the library's caller
            self.handleError(record)


def route_library_logs(sink, level: int = logging.WARNING) -> logging.Handler:
    """Hand the records of :data:`LIBRARIES` at ``level`` or above to ``sink(levelno, line)`` and
    nowhere else (no propagation to the root logger, so nothing reaches the terminal unasked).
    Returns the handler; :func:`unroute_library_logs` takes it off again."""
    h = _Route(sink, level)
    for name in LIBRARIES:
        lg = logging.getLogger(name)
        lg.addHandler(h)
        lg.propagate = False
        if lg.level == logging.NOTSET or lg.level > level:
            lg.setLevel(level)
    return h


def unroute_library_logs(handler: logging.Handler) -> None:
    for name in LIBRARIES:
        lg = logging.getLogger(name)
        lg.removeHandler(handler)
        if not any(isinstance(x, _Route) for x in lg.handlers):
            lg.propagate = True
