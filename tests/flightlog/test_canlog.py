"""can.log written from several threads at once reads back whole with python-can's own reader."""

import threading

import can

from flightlog.canlog import CanLog

THREADS, FRAMES = 4, 3000


def test_frames_from_several_threads_read_back_whole_and_in_each_threads_order(tmp_path):
    path = tmp_path / "can.log"
    log = CanLog(path)
    go = threading.Barrier(THREADS)

    def send(k: int):
        go.wait(5.0)
        for i in range(FRAMES):
            # id says the thread, data its sequence number: a torn or merged record cannot read back as one
            log.on_message_received(can.Message(arbitration_id=0x180 + k, is_extended_id=False,
                                                data=i.to_bytes(4, "little") + bytes([k] * 4),
                                                timestamp=1000.0 + i * 1e-4, channel="can0"))

    threads = [threading.Thread(target=send, args=(k,)) for k in range(THREADS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30.0)
    log.stop()
    assert log.frames == THREADS * FRAMES and log.dropped == 0

    lines = path.read_text().splitlines()
    assert len(lines) == THREADS * FRAMES
    seen = {k: [] for k in range(THREADS)}
    for msg in can.LogReader(str(path)):
        k = msg.arbitration_id - 0x180
        assert bytes(msg.data[4:]) == bytes([k] * 4), msg
        seen[k].append(int.from_bytes(msg.data[:4], "little"))
    assert {k: v for k, v in seen.items()} == {k: list(range(FRAMES)) for k in range(THREADS)}


def test_a_full_queue_drops_and_counts_and_never_blocks(tmp_path):
    log = CanLog(tmp_path / "can.log", max_queue=0)
    log.on_message_received(can.Message(arbitration_id=1, data=b"\x01"))
    log.stop()
    assert (log.frames, log.dropped) == (0, 1)
    assert (tmp_path / "can.log").read_text() == ""
