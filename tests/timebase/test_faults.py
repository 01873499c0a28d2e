"""Fault injection at a process's links (timebase.faults) and the channel's CRC (timebase.channel)."""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import queue
import signal
import socket

import numpy as np
import pytest

from timebase import faults
from timebase.channel import Channel, ChannelError


@pytest.fixture(autouse=True)
def _no_fault_left():
    faults.start(None)
    yield
    faults.start(None)


def test_a_corrupted_message_has_one_byte_inverted_at_a_place_that_moves():
    data = bytes(range(200))
    outs = [faults.corrupted(data, k) for k in range(1, 50)]
    for out in outs:
        diff = [i for i in range(len(data)) if out[i] != data[i]]
        assert len(diff) == 1 and out[diff[0]] == data[diff[0]] ^ 0xFF
    assert len({next(i for i in range(200) if o[i] != data[i]) for o in outs}) > 30


def test_cut_sends_nothing_and_reads_nothing_corrupt_alters_what_is_sent(monkeypatch):
    monkeypatch.setenv(faults.ENV, "1")
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(1.0)
    tx = faults.wrap(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
    wrx = faults.wrap(rx)
    try:
        assert isinstance(tx, faults.FaultySocket)
        tx.sendto(b"hello", rx.getsockname())
        assert wrx.recvfrom(64)[0] == b"hello"
        faults.start(faults.CORRUPT)
        tx.sendto(b"hello", rx.getsockname())
        got = rx.recvfrom(64)[0]
        assert got != b"hello" and len(got) == 5 and sum(a != b for a, b in zip(got, b"hello")) == 1
        faults.start(faults.CUT)
        assert tx.sendto(b"lost", rx.getsockname()) == 4      # the sender sees it sent
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.sendto(b"to a cut socket", rx.getsockname())
        raw.close()
        with pytest.raises(BlockingIOError):
            wrx.recvfrom(64)                                 # arrived, dropped unread
        faults.start(None)
        rx.settimeout(0.05)
        with pytest.raises(socket.timeout):
            rx.recvfrom(64)                                  # neither the cut send nor the drained datagram is there
    finally:
        tx.close()
        rx.close()


def test_a_bus_with_a_crc_on_the_wire_loses_corrupted_frames(monkeypatch):
    monkeypatch.setenv(faults.ENV, "1")
    faults.start(faults.CORRUPT)
    assert faults.outgoing(b"frame", crc_on_wire=True) is None
    assert faults.outgoing(b"frame") not in (None, b"frame")


def test_without_the_environment_nothing_is_wrapped_or_armed(monkeypatch):
    monkeypatch.delenv(faults.ENV, raising=False)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert faults.wrap(s) is s
        assert faults.arm() is False
    finally:
        s.close()


def test_the_signal_starts_the_fault_in_an_armed_process(monkeypatch):
    monkeypatch.setenv(faults.ENV, "1")
    old = {f: signal.getsignal(faults.signal_for(f)) for f in faults.FAULTS}
    try:
        assert faults.arm()
        os.kill(os.getpid(), faults.signal_for(faults.CORRUPT))
        assert faults.active() == faults.CORRUPT
        os.kill(os.getpid(), faults.signal_for(faults.CUT))
        assert faults.active() == faults.CUT
    finally:
        for f, h in old.items():
            signal.signal(faults.signal_for(f), h)


def _answer():
    # what a planner answer carries: numbers a flipped byte turns into other numbers
    return {"id": 7, "t0_ns": 123456789, "p_world_m": np.linspace(0.0, 2.0, 60).reshape(20, 3)}


def test_a_message_with_any_byte_altered_raises_and_never_comes_out_as_an_object():
    ch = Channel(mp.get_context("spawn"))
    try:
        n = len(pickle.dumps(_answer(), protocol=pickle.HIGHEST_PROTOCOL)) + 4
        faults.start(faults.CORRUPT)
        for _ in range(n):       # the place of the inverted byte moves with each message: most places are hit
            ch.put(_answer())
            with pytest.raises(ChannelError):
                ch.get(1.0)
        faults.start(None)
        ch.put(_answer())
        assert np.array_equal(ch.get(1.0)["p_world_m"], _answer()["p_world_m"])
    finally:
        ch.close()


def test_a_cut_reader_drops_what_arrives_and_a_cut_writer_sends_nothing():
    ch = Channel(mp.get_context("spawn"))
    try:
        ch.put("before")
        faults.start(faults.CUT)
        with pytest.raises(queue.Empty):
            ch.get_nowait()                       # "before" arrived while cut: dropped
        ch.put("while cut")
        faults.start(None)
        with pytest.raises(queue.Empty):
            ch.get_nowait()                       # never written
        ch.put("after")
        assert ch.get(1.0) == "after"
    finally:
        ch.close()
