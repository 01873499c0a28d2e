"""The live view: a recorder's messages served over the Foxglove WebSocket protocol, read back by
a plain WebSocket client (the `websockets` package) speaking the Foxglove protocol by hand
(subprotocol foxglove.sdk.v1: serverInfo, advertise, subscribe, binary message data)."""

from __future__ import annotations

import asyncio
import json
import struct
import time

import pytest

from flightlog.live import LiveView, LiveViewError
from flightlog.recorder import Recorder

SUBPROTOCOL = "foxglove.sdk.v1"


async def _read_pose(url: str, topic: str, produce, timeout_s: float = 20.0) -> dict:
    import websockets
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], open_timeout=timeout_s) as ws:
        end = time.monotonic() + timeout_s
        chans = {}
        subscribed = False
        while time.monotonic() < end:
            produce()        # the producer logs; channels appear as they are first written
            try:
                msg = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except asyncio.TimeoutError:
                continue
            if isinstance(msg, str):
                d = json.loads(msg)
                if d.get("op") == "advertise":
                    for c in d["channels"]:
                        chans[c["topic"]] = c
                    if topic in chans and not subscribed:
                        await ws.send(json.dumps({"op": "subscribe",
                                                  "subscriptions": [{"id": 7, "channelId": chans[topic]["id"]}]}))
                        subscribed = True
                continue
            # binary: opcode 1 (message data), subscription id u32, log time u64, payload
            op, sub_id, t_ns = struct.unpack_from("<BIQ", msg, 0)
            if op == 1 and sub_id == 7:
                return {"channel": chans[topic], "log_time_ns": t_ns, "data": json.loads(msg[13:])}
        raise AssertionError(f"no {topic} message within {timeout_s} s (channels seen: {sorted(chans)})")


def test_a_pose_logged_by_the_recorder_reaches_a_websocket_client(tmp_path):
    live = LiveView(port=0)
    rec = Recorder.create(tmp_path, "live")
    rec.add_tee(live.tee)
    try:
        k = [0]

        def produce():
            k[0] += 1
            rec.log_pose("/vehicle/pose", (1.0, 2.0, 0.5 + 0.001 * k[0]), (1.0, 0.0, 0.0, 0.0))
            time.sleep(0.02)
        got = asyncio.run(_read_pose(live.url, "/vehicle/pose", produce))
    finally:
        rec.close()
        live.close()
    assert got["channel"]["encoding"] == "json" and got["channel"]["schemaName"] == "foxglove.PoseInFrame"
    p = got["data"]["pose"]["position"]
    assert (p["x"], p["y"]) == (1.0, 2.0) and 0.5 < p["z"] < 0.6
    assert got["data"]["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert live.errors == 0 and live.sent > 0


def test_a_port_in_use_is_one_line(tmp_path):
    a = LiveView(port=0)
    try:
        with pytest.raises(LiveViewError, match=f"cannot serve the live view on 127.0.0.1:{a.port}"):
            LiveView(port=a.port)
    finally:
        a.close()
