"""The controller flying the software vehicle over real MAVLink on 127.0.0.1: telemetry in NED,
SET_ATTITUDE_TARGET out, every frame conversion through frames, as the flight program will."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from controller.tracking import Reference, VehicleMeasurement, make_controller, step
import frames
from planner.scenario import load_scenario, scenarios_dir
from sim.mavlink_vehicle import EndpointConfig, PX4_MAIN, run_sim_vehicle
from tests.sim.test_mavlink_vehicle import Client, M


@pytest.mark.exclusive       # real time: another test's load beside it is in its tracking error
@pytest.mark.parametrize("mode", ["attitude", "rates"])
def test_controller_takes_off_and_holds_over_mavlink(mode):
    sc = load_scenario(scenarios_dir() / "lab-deck.toml")
    client = Client()
    stop, box, ready = threading.Event(), {}, threading.Event()
    th = threading.Thread(target=run_sim_vehicle, daemon=True, kwargs=dict(
        url=f"udpout:127.0.0.1:{client.port}", should_stop=stop.is_set,
        on_ready=lambda ep: (box.setdefault("ep", ep), ready.set()),
        config=EndpointConfig(attitude_quaternion_hz=100.0, local_position_ned_hz=100.0)))
    th.start()
    try:
        assert ready.wait(10.0) and client.wait("HEARTBEAT", 3.0) is not None
        ep = box["ep"]
        ctrl = make_controller(sc.vehicle)
        target = np.array([-0.8, 0.0, 0.6])       # 0.6 m above the start pad (ENU)
        pos = vel = None
        q = np.array([1.0, 0.0, 0.0, 0.0])
        w = np.zeros(3)
        errs = []

        def tick(send_ok: bool, adapt: bool):
            nonlocal ctrl, pos, vel, q, w
            for _ in range(200):
                m = client.conn.recv_match(blocking=False)
                if m is None:
                    break
                if m.get_type() == "LOCAL_POSITION_NED":
                    pos = frames.ned_to_enu([m.x, m.y, m.z]); vel = frames.ned_to_enu([m.vx, m.vy, m.vz])
                elif m.get_type() == "ATTITUDE_QUATERNION":
                    q = frames.q_ned_frd_to_q_enu_flu([m.q1, m.q2, m.q3, m.q4])
                    w = frames.frd_to_flu([m.rollspeed, m.pitchspeed, m.yawspeed])
            if pos is None:
                return
            ctrl, sp = step(ctrl, Reference.hold(target), VehicleMeasurement(pos, vel, q, w), 0.01, adapt=adapt)
            q_ned, w_frd, thrust = sp.to_ned_frd()
            if mode == "rates":   # PX4 rate mode: attitude ignored, the controller's rate command
                rates = frames.flu_to_frd(sp.body_rate_cmd_radps)
                client.conn.mav.set_attitude_target_send(0, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], *[float(x) for x in rates], thrust)
            else:
                client.conn.mav.set_attitude_target_send(0, 1, 1, 0, [float(x) for x in q_ned], *[float(x) for x in w_frd], thrust)
            errs.append(float(np.linalg.norm(target - pos)))

        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED
        t0 = time.monotonic()
        k = 0
        entered = False
        while time.monotonic() - t0 < 7.0:
            tick(True, adapt=entered)
            if not entered and time.monotonic() - t0 > 1.2:
                client.conn.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                  PX4_MAIN["OFFBOARD"], 0, 0, 0, 0, 0)
                entered = True
            k += 1
            time.sleep(max(0.0, t0 + k * 0.01 - time.monotonic()))
        assert ep.mode_name() == "OFFBOARD"
        # settled in the last 2 s: within 5 cm of the target, flown through NED telemetry and setpoints
        last = errs[-150:]

        assert max(last) < 0.05, (max(last), ep.state.p_world_m)
        np.testing.assert_allclose(ep.state.p_world_m, target, atol=0.05)
    finally:
        stop.set()
        th.join(5.0)
        client.close()
    assert not th.is_alive()
