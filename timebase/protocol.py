"""What the lockstep clock's master and its participants share: the files, the shared memory and
the messages. Linux only (abstract UNIX sockets, SOCK_SEQPACKET, descriptors passed with
SCM_RIGHTS)."""

from __future__ import annotations

import json
import mmap
import os
import struct
import time
from pathlib import Path

INFO_FILE = "clock.json"        # written by the master when it is ready: {"socket", "shm", "rate", "pid"}
SHM_FILE = "clock.shm"
REPORT_FILE = "clock-report.json"

# shared memory: a seqlock (odd while the master writes), then the clock
SHM = struct.Struct("<qqqqd")   # seq, now_ns, sim0_ns, wall0_ns (epoch ns at sim0), rate
SHM_SIZE = 64

# participant <-> master, one fixed-size message each way (SOCK_SEQPACKET keeps the boundaries)
MSG = struct.Struct("<qq48s")   # op, value (ns), name (HELLO only)
HELLO, SLEEP, RELEASE, GO = 1, 2, 3, 4
NEVER = (1 << 63) - 1           # a wake time that never comes: the participant waits on an input only
MAX_FDS = 8


def read_info(directory: str | Path) -> dict:
    return json.loads((Path(directory) / INFO_FILE).read_text())


def write_shm(mm: mmap.mmap, seq: int, now_ns: int, sim0_ns: int, wall0_ns: int, rate: float) -> int:
    """Write the clock under the seqlock; returns the next (even) sequence number."""
    struct.pack_into("<q", mm, 0, seq + 1)
    SHM.pack_into(mm, 0, seq + 1, now_ns, sim0_ns, wall0_ns, rate)
    struct.pack_into("<q", mm, 0, seq + 2)
    return seq + 2


def read_now_ns(mm: mmap.mmap) -> int:
    """The clock's instant, consistent under the seqlock. A writer preempted inside its few
    instructions (a loaded host) is waited for, yielding the CPU to it: never given up on."""
    unpack = SHM.unpack_from
    k = 0
    while True:
        s1, now, _, _, _ = unpack(mm, 0)
        if not s1 & 1 and struct.unpack_from("<q", mm, 0)[0] == s1:
            return now
        k += 1
        if k > 100:
            time.sleep(0.0001 if k > 1000 else 0)


def open_shm(path: str | Path, create: bool = False) -> mmap.mmap:
    flags = os.O_RDWR | (os.O_CREAT if create else 0)
    fd = os.open(path, flags, 0o600)
    try:
        if create:
            os.ftruncate(fd, SHM_SIZE)
        return mmap.mmap(fd, SHM_SIZE, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE)
    finally:
        os.close(fd)


class Work:
    """What ``computing`` yields: the body may set ``charge_s``, the simulated time the work takes."""

    __slots__ = ("charge_s",)

    def __init__(self):
        self.charge_s: float | None = None
