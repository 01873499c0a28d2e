"""`land sim-vehicle` as a user runs it: a real process on a UDP port, Ctrl-C, bad input."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sim.mavlink_vehicle import mavlink2

mavutil = mavlink2()
LAND = [sys.executable, "-c", "from cli import land_app; land_app()"]
ROOT = Path(__file__).resolve().parents[2]


def run_land(*args, timeout=60):
    return subprocess.run(LAND + list(args), capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def test_sim_vehicle_serves_heartbeats_and_stops_on_ctrl_c():
    client = mavutil.mavlink_connection("udpin:127.0.0.1:0")
    port = client.port.getsockname()[1]
    proc = subprocess.Popen(LAND + ["sim-vehicle", "--mavlink", f"udpout:127.0.0.1:{port}",
                                    "--scenario", str(ROOT / "scenarios" / "paper-experiment.toml")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        hb = client.recv_match(type="HEARTBEAT", blocking=True, timeout=20.0)
        assert hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        lp = client.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5.0)
        assert lp is not None and abs(lp.x) < 1e-6 and abs(lp.y) < 1e-6   # paper-experiment starts at the origin
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10.0)
        assert proc.returncode == 0, err
        assert "Ctrl-C to stop" in out and "stopped" in out
        assert "Traceback" not in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        client.close()


@pytest.mark.parametrize("args, needle", [
    (["--mavlink", "serial0"], "--mavlink"),
    (["--mavlink", "udpout:127.0.0.1:99999"], "--mavlink"),
    (["--scenario", "/nonexistent/deck.toml"], "/nonexistent/deck.toml"),
    (["--flavour", "betaflight"], "--flavour"),
    (["--wind", "1,x,0"], "--wind"),
])
def test_bad_input_is_one_line_and_exit_2(args, needle):
    r = run_land("sim-vehicle", *args)
    assert r.returncode == 2
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and needle in lines[0] and lines[0].startswith("error:")
