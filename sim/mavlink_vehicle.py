"""The software vehicle behind a MAVLink 2 endpoint over UDP (pymavlink), behaving as PX4 does.

:class:`SimVehicleEndpoint` owns one pymavlink connection and one simulated vehicle (physics of
:mod:`sim.vehicle`, inner loops of :mod:`sim.autopilot`). Each :meth:`SimVehicleEndpoint.poll`
reads every pending message, advances the physics to the time it is given (a monotonic clock
passed in) and sends the telemetry that is due. :func:`run_sim_vehicle` is the loop around it.

What a client sees (PX4 flavour, the default):

* HEARTBEAT at 1 Hz: MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base mode with CUSTOM_MODE_ENABLED
  (and SAFETY_ARMED when armed), PX4's custom mode (main mode << 16 | sub mode << 24);
* SYS_STATUS, ATTITUDE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED and EXTENDED_SYS_STATE at rates set
  in :class:`EndpointConfig` and changeable with MAV_CMD_SET_MESSAGE_INTERVAL (511); MAV_CMD_REQUEST_MESSAGE
  (512) for AUTOPILOT_VERSION and the streamed messages;
* COMMAND_LONG arm/disarm (400; in the air only with the force code 21196), DO_SET_MODE (176),
  NAV_TAKEOFF (22: AUTO.TAKEOFF, then AUTO.LOITER) and NAV_LAND (21), each answered with
  COMMAND_ACK; PARAM_REQUEST_LIST / _READ / PARAM_SET on a small parameter table, PX4's INT32
  parameters sent byte-wise;
* SET_POSITION_TARGET_LOCAL_NED flown by PX4's position controller (:mod:`sim.position_control`);
* OFFBOARD as PX4's commander has it: entered while the last SET_ATTITUDE_TARGET is younger than
  ``COM_OF_LOSS_T`` (1 s; one setpoint is enough, as MAVSDK's ``offboard.start()`` expects), otherwise
  the mode command is TEMPORARILY_REJECTED; in OFFBOARD, no setpoint for ``COM_OF_LOSS_T`` switches to
  the ``COM_OBL_RC_ACT`` action (4 AUTO.LAND, the default here, or 5 AUTO.LOITER) on that tick; the
  intended mode stays OFFBOARD, so a setpoint arriving while still armed and in that action switches
  back to OFFBOARD, unless a mode was asked for meanwhile;
* GCS link loss: ``NAV_DLL_ACT`` after ``COM_DL_LOSS_T`` without a GCS HEARTBEAT (PX4's default 0
  ignores it);
* STATUSTEXT for each thing it does or refuses;
* ODOMETRY and VISION_POSITION_ESTIMATE are accepted and counted (the simulated EKF uses the true
  state; the last external pose is kept in :attr:`SimVehicleEndpoint.external_vision`).

ArduPilot flavour (``EndpointConfig(flavour="ardupilot")``): MAV_AUTOPILOT_ARDUPILOTMEGA, Copter's
custom modes, GUIDED_NOGPS (20) takes SET_ATTITUDE_TARGET at any time; its thrust is read as thrust
when bit 3 of GUID_OPTIONS is set (the default here, as the lab sets it up), otherwise as a climb
rate (0.5 = hold height); targets older than ``GUID_TIMEOUT`` (3 s) are replaced by level attitude
and zero climb, as Copter does. GUIDED takes NAV_TAKEOFF (armed: param7 m above home) and
SET_POSITION_TARGET_LOCAL_NED (a position held; a velocity or acceleration that ``GUID_TIMEOUT``
has not renewed stops the vehicle), flown by :mod:`sim.position_control`.

MAVLink 2 signing: ``EndpointConfig(signing_key=<32 bytes>)`` signs what the vehicle sends and
refuses unsigned or wrongly signed messages.

Frames: the physics are world ENU / body FLU; everything on the wire is NED / FRD, converted with
:mod:`frames` only.
"""

from __future__ import annotations

import math
import os
import socket
from dataclasses import dataclass, replace

import numpy as np

import frames
from gcs.link import decode_param_value, encode_param_value
from gcs.modes import APM_COPTER, PX4_AUTO_SUB, PX4_MAIN, px4_custom_mode, px4_mode_name  # noqa: F401 - re-exported
from sim.autopilot import (AttitudeCommand, AutopilotParams, AutopilotState, autopilot_params_for, autopilot_step,
                           scenario_autopilot_params)
from sim.vehicle import (ContactEvent, Surfaces, VehicleParams, VehicleState, Wind, landed_state,
                         step as vehicle_step)
from sim.position_control import (PositionControlParams, PositionControlState, PositionTarget,
                                  position_control_step)
import timebase
from timebase import faults

DEFAULT_URL = "udpout:127.0.0.1:14540"

# ArduCopter's modes this vehicle flies (numbers: pymavlink's table); others are refused
APM_MODES = {k: APM_COPTER[k] for k in ("STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "LAND", "BRAKE", "GUIDED_NOGPS")}

FORCE_ARM_MAGIC = 21196
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_FRAME_LOCAL_NED = 1
MAV_TYPE_GCS = 6
MAV_CMD_INJECT_FAILURE = 420
FAILURE_UNIT_SENSOR_VIO = 6
FAILURE_UNIT_SYSTEM_MOTOR = 101
FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL = 105
FAILURE_TYPE_OK, FAILURE_TYPE_OFF = 0, 1

# PX4's INT32 parameters among those modelled: PARAM_VALUE carries them byte-wise in the float field
# and MAVSDK's Param plugin asks for them with get_param_int (a REAL32 answer is its WRONG_TYPE)
PX4_INT_PARAMS = frozenset({"COM_OBL_RC_ACT", "MAV_SYS_ID", "EKF2_EV_CTRL", "EKF2_HGT_REF", "GF_ACTION",
                            "NAV_DLL_ACT", "COM_DL_LOSS_T", "SYS_FAILURE_EN"})
# NAV_DLL_ACT (PX4 v1.14+ numbering): 0 off, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Lockdown
NAV_DLL_ACTIONS = {1: "hold", 2: "land", 3: "land", 5: "disarm", 6: "disarm"}


def _num(x, default: float = 0.0) -> float:
    """A COMMAND_LONG parameter; NaN (MAVLink's "unused") and junk read as ``default``."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


def mavlink2():
    """pymavlink's mavutil with MAVLink 2 and the ardupilotmega dialect (a superset of common)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil
    if getattr(mavutil, "current_dialect", None) != "ardupilotmega" or "v20" not in mavutil.mavlink.__name__:
        mavutil.set_dialect("ardupilotmega")
    return mavutil


@dataclass(frozen=True)
class EndpointConfig:
    """Behaviour of the endpoint; rates in Hz (0 = off)."""

    flavour: str = "px4"                      # "px4" or "ardupilot"
    system_id: int = 1
    component_id: int = 1
    heartbeat_hz: float = 1.0
    sys_status_hz: float = 1.0
    attitude_quaternion_hz: float = 50.0
    attitude_hz: float = 10.0
    local_position_ned_hz: float = 30.0
    extended_sys_state_hz: float = 5.0
    offboard_loss_timeout_s: float = 1.0      # COM_OF_LOSS_T's start value (PX4 default 1.0 s)
    offboard_failsafe: str = "land"           # COM_OBL_RC_ACT's start value: "land" (4) or "hold" (5)
    physics_hz: float = 500.0
    land_speed_mps: float = 0.7               # MPC_LAND_SPEED, below land_alt_m
    descend_speed_mps: float = 1.5            # MPC_Z_V_AUTO_DN, above land_alt_m
    land_alt_m: float = 2.0                   # MPC_LAND_ALT1-like: where the slow final descent starts
    disarm_after_land_s: float = 2.0          # COM_DISARM_LAND
    disarm_preflight_s: float = 10.0          # COM_DISARM_PRFLT: armed on the ground without taking off (0: never)
    max_catch_up_s: float = 0.1               # a stalled caller does not make the physics run away
    apm_climb_up_mps: float = 2.5             # PILOT_SPEED_UP
    apm_climb_down_mps: float = 1.5           # PILOT_SPEED_DN
    apm_guided_timeout_s: float = 3.0         # GUID_TIMEOUT's start value (ArduCopter default 3 s)
    signing_key: bytes | None = None          # 32 bytes: sign what it sends, refuse unsigned messages
    battery_remaining_pct: int = 80           # SYS_STATUS battery_remaining (-1: not reported)
    ev_delay_ms: float = 10.0                 # EKF2_EV_DELAY / VISO_DELAY_MS as the lab set it
    ev_noaid_timeout_s: float = 5.0           # EKF2_NOAID_TOUT: external vision lost this long, no position
    takeoff_alt_m: float = 2.5                # MIS_TAKEOFF_ALT's start value (PX4 default 2.5 m)
    nav_dll_act: int = 0                      # NAV_DLL_ACT's start value (PX4 default 0: GCS loss ignored)
    failure_injection: bool = False           # SYS_FAILURE_EN's start value (PX4 default 0: injection refused)


# the MPC_* parameters of sim.position_control, by PX4 name
_MPC_NAMES = {"MPC_XY_P": "xy_p", "MPC_Z_P": "z_p", "MPC_XY_VEL_P_ACC": "xy_vel_p", "MPC_XY_VEL_I_ACC": "xy_vel_i",
              "MPC_XY_VEL_D_ACC": "xy_vel_d", "MPC_Z_VEL_P_ACC": "z_vel_p", "MPC_Z_VEL_I_ACC": "z_vel_i",
              "MPC_Z_VEL_D_ACC": "z_vel_d", "MPC_XY_VEL_MAX": "xy_vel_max_mps", "MPC_Z_VEL_MAX_UP": "z_vel_max_up_mps",
              "MPC_Z_VEL_MAX_DN": "z_vel_max_dn_mps", "MPC_THR_MIN": "thr_min", "MPC_THR_MAX": "thr_max"}


def _mpc_params(prm: PositionControlParams) -> dict:
    return {name: float(getattr(prm, field)) for name, field in _MPC_NAMES.items()}


@dataclass
class _Stream:
    period_s: float
    next_s: float = 0.0


@dataclass(frozen=True)
class OffboardLoss:
    """One offboard-signal loss, on the vehicle's clock (the ``now_s`` its poll was given)."""

    t_s: float                    # the tick that switched to the COM_OBL_RC_ACT action
    last_setpoint_t_s: float      # when the last setpoint before it arrived
    previous_tick_t_s: float      # the tick before: the signal was still fresh then
    mode: str                     # the mode switched to


@dataclass
class ExternalVision:
    count: int = 0
    last_msg: str = ""
    last_position_ned_m: tuple | None = None
    last_t_s: float | None = None


class SimVehicleEndpoint:
    """One software vehicle speaking MAVLink on ``conn`` (a pymavlink connection)."""

    def __init__(self, conn, vehicle: VehicleParams, start: VehicleState, *, t0_s: float,
                 config: EndpointConfig = EndpointConfig(), autopilot: AutopilotParams | None = None,
                 wind: Wind = Wind(), surfaces: Surfaces = Surfaces()):
        self.mavutil = mavlink2()
        self.mav = self.mavutil.mavlink
        self.conn = conn
        self.cfg = config
        self.params = vehicle
        self.ap = autopilot or autopilot_params_for(vehicle)
        self.wind = wind
        self.surfaces = surfaces
        self.state = start
        self.ap_state = AutopilotState()
        self.t0_s = float(t0_s)          # clock value at which the vehicle's time is start.t_s
        self.sim_t0 = start.t_s
        self.armed = False
        self.armed_at_s = 0.0
        self.flown_since_arming = False
        self.px4 = config.flavour == "px4"
        if self.px4:
            self.custom_mode = px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LOITER"])
        else:
            self.custom_mode = APM_MODES["STABILIZE"]
        self.setpoint: AttitudeCommand | None = None
        self.setpoint_raw_thrust = 0.0
        # the last offboard setpoint's kind: "attitude" (SET_ATTITUDE_TARGET) or "position"
        # (SET_POSITION_TARGET_LOCAL_NED: position, velocity and acceleration, any of them)
        self.setpoint_kind = "attitude"
        self.position_target: PositionTarget | None = None
        self.last_position_target_s: float | None = None     # ArduPilot's GUIDED: when the target came
        self.guided_stopped = False
        self.mpc_state = PositionControlState()
        self.mpc_t_s: float | None = None
        self.mpc_output = None                  # the position controller's last output (its v_sp, a_sp)
        self.home_p_world_m: np.ndarray | None = None      # PX4 sets home on the ground, and again on arming
        self.takeoff_target_p_world_m: np.ndarray | None = None
        self.takeoff_ramp_start_s: float | None = None
        self.last_gcs_heartbeat_s: float | None = None
        # injected failures (MAV_CMD_INJECT_FAILURE): motors stopped (0-based), external vision
        # ignored, the MAVLink signal cut both ways
        self.failed_motors: set[int] = set()
        self.vio_failed = False
        self.link_gate = _SignalGate(conn.mav.file)
        conn.mav.file = self.link_gate
        self.gcs_link_lost = False
        self.gcs_losses: list[tuple[float, float, str]] = []    # (tick, last GCS heartbeat, action)
        self.last_setpoint_s: float | None = None
        self.setpoints_received = 0
        # PX4 keeps the user's intended mode (OFFBOARD) under an offboard-loss action and returns to it
        # when the signal is back (failsafe/framework.cpp: mode fallbacks clear with their condition)
        self.offboard_loss_active = False
        self.offboard_losses: list[OffboardLoss] = []
        self.previous_tick_s: float | None = None
        self.hold_target: np.ndarray | None = None
        self.landed_since_s: float | None = 0.0
        self.contacts: list[ContactEvent] = []
        self.external_vision = ExternalVision()
        self.statustexts: list[str] = []
        self.failsafe_count = 0
        # the safety pilot: when they took over (now_s), and every mode the ground station asked for after
        self.pilot_took_over_s: float | None = None
        self.modes_asked_after_pilot: list[str] = []
        self.param_table = self._default_params()
        self._mpc_prm: PositionControlParams | None = None   # the table's MPC_* as the position controller's
        rates = {"HEARTBEAT": config.heartbeat_hz, "SYS_STATUS": config.sys_status_hz,
                 "ATTITUDE_QUATERNION": config.attitude_quaternion_hz, "ATTITUDE": config.attitude_hz,
                 "LOCAL_POSITION_NED": config.local_position_ned_hz,
                 "EXTENDED_SYS_STATE": config.extended_sys_state_hz}
        self.default_rates = dict(rates)
        self.streams = {name: _Stream(1.0 / hz if hz > 0 else math.inf) for name, hz in rates.items()}
        self.apm_climb_integral = 0.0

    # ------------------------------------------------------------ helpers
    def now_sim(self, now_s: float) -> float:
        return self.sim_t0 + (now_s - self.t0_s)

    def time_boot_ms(self) -> int:
        return int(max(0.0, (self.state.t_s - self.sim_t0)) * 1000.0) & 0xFFFFFFFF

    def mode_name(self) -> str:
        if self.px4:
            return px4_mode_name(self.custom_mode)
        return next((k for k, v in APM_MODES.items() if v == self.custom_mode), f"MODE{self.custom_mode}")

    def _in_takeoff(self) -> bool:
        return self.px4 and self.custom_mode == px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["TAKEOFF"])

    def in_offboard(self) -> bool:
        if self.px4:
            return (self.custom_mode >> 16) & 0xFF == PX4_MAIN["OFFBOARD"]
        return self.custom_mode == APM_MODES["GUIDED_NOGPS"]

    def _default_params(self) -> dict:
        if self.px4:
            # COM_OBL_RC_ACT as PX4 numbers it (v1.14+): 4 Land mode, 5 Hold mode
            return {"COM_OF_LOSS_T": self.cfg.offboard_loss_timeout_s,
                    "COM_OBL_RC_ACT": 4.0 if self.cfg.offboard_failsafe == "land" else 5.0,
                    "MPC_TILTMAX_AIR": math.degrees(self.ap.tilt_max_rad), "MPC_LAND_SPEED": self.cfg.land_speed_mps,
                    "COM_DISARM_LAND": self.cfg.disarm_after_land_s, "COM_DISARM_PRFLT": self.cfg.disarm_preflight_s,
                    "MAV_SYS_ID": float(self.cfg.system_id),
                    # the estimator on mocap as a lab sets it up: EV position and yaw (11), height from
                    # vision (3), the mocap-to-estimator delay; a fence of the lab's size that holds
                    "EKF2_EV_CTRL": 11.0, "EKF2_HGT_REF": 3.0, "EKF2_EV_DELAY": float(self.cfg.ev_delay_ms),
                    "GF_ACTION": 2.0, "GF_MAX_HOR_DIST": 8.0, "GF_MAX_VER_DIST": 4.0,
                    # takeoff (navigator/takeoff.cpp, mc_pos_control): height above home, climb speed, and
                    # the altitude acceptance radius at which AUTO.TAKEOFF hands over to AUTO.LOITER
                    "MIS_TAKEOFF_ALT": self.cfg.takeoff_alt_m, "MPC_TKO_SPEED": 1.5, "MPC_TKO_RAMP_T": 3.0,
                    "NAV_MC_ALT_RAD": 0.8,
                    # the GCS link: lost after COM_DL_LOSS_T s without a GCS HEARTBEAT; NAV_DLL_ACT 0 ignores it
                    "NAV_DLL_ACT": float(self.cfg.nav_dll_act), "COM_DL_LOSS_T": 10.0,
                    # MAV_CMD_INJECT_FAILURE is refused unless SYS_FAILURE_EN is 1 (PX4's default 0)
                    "SYS_FAILURE_EN": 1.0 if self.cfg.failure_injection else 0.0,
                    **_mpc_params(PositionControlParams())}
        # GUID_OPTIONS bit 3 (8): SET_ATTITUDE_TARGET thrust read as thrust, as the lab's vehicle is set up
        return {"GUID_OPTIONS": 8.0, "GUID_TIMEOUT": float(self.cfg.apm_guided_timeout_s),
                "ANGLE_MAX": math.degrees(self.ap.tilt_max_rad) * 100.0,
                "PILOT_SPEED_UP": self.cfg.apm_climb_up_mps * 100.0, "PILOT_SPEED_DN": self.cfg.apm_climb_down_mps * 100.0,
                "SYSID_THISMAV": float(self.cfg.system_id),
                "EK3_SRC1_POSXY": 6.0, "EK3_SRC1_POSZ": 6.0, "EK3_SRC1_YAW": 6.0, "VISO_TYPE": 1.0,
                "VISO_DELAY_MS": float(self.cfg.ev_delay_ms), "FENCE_ENABLE": 1.0}

    def statustext(self, text: str, severity: int | None = None):
        sev = self.mav.MAV_SEVERITY_INFO if severity is None else severity
        self.statustexts.append(text)
        self.conn.mav.statustext_send(sev, text.encode()[:50])

    def _ack(self, command: int, result: int):
        self.conn.mav.command_ack_send(command, result)

    # ------------------------------------------------------------ receive
    def _handle(self, msg, now_s: float):
        t = msg.get_type()
        if t == "BAD_DATA":
            return
        if t == "HEARTBEAT":
            if int(msg.type) == MAV_TYPE_GCS:
                self.last_gcs_heartbeat_s = now_s
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system not in (0, self.cfg.system_id):
                return
            self._on_position_target(msg, now_s)
        elif t == "SET_ATTITUDE_TARGET":
            if msg.target_system not in (0, self.cfg.system_id):
                return
            self._on_attitude_target(msg, now_s)
        elif t == "COMMAND_LONG":
            if msg.target_system not in (0, self.cfg.system_id):
                return
            self._on_command(msg, now_s)
        elif t == "SET_MODE":
            if msg.target_system in (0, self.cfg.system_id):
                self._set_mode(int(msg.custom_mode), now_s, command=None)
        elif t in ("ODOMETRY", "VISION_POSITION_ESTIMATE") and not self.vio_failed:
            ev = self.external_vision
            if ev.count == 0:
                self.statustext(f"EKF: using external vision ({t})")
            ev.count += 1
            ev.last_msg = t
            ev.last_position_ned_m = (float(msg.x), float(msg.y), float(msg.z))
            ev.last_t_s = now_s
        elif t == "TIMESYNC":
            if msg.tc1 == 0:     # a request: answered at once with our clock, its stamp echoed (as PX4)
                self.conn.mav.timesync_send(int(now_s * 1e9), msg.ts1)
        elif t.startswith("PARAM_"):
            self._on_param(t, msg)

    def _on_param(self, t: str, msg):
        if t == "PARAM_REQUEST_LIST":
            names = sorted(self.param_table)
            for i, n in enumerate(names):
                self._param_value(n, i, len(names))
        elif t == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            name = name.rstrip("\x00")
            names = sorted(self.param_table)
            if name in self.param_table:
                self._param_value(name, names.index(name), len(names))
            elif 0 <= msg.param_index < len(names):
                self._param_value(names[msg.param_index], msg.param_index, len(names))
        elif t == "PARAM_SET":
            name = (msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()).rstrip("\x00")
            if name in self.param_table:
                value = decode_param_value(self.cfg.flavour, msg.param_value, msg.param_type)
                if math.isfinite(value):
                    integer = self._param_type(name) != self.mav.MAV_PARAM_TYPE_REAL32
                    self.param_table[name] = float(round(value)) if integer else float(value)
                    self._mpc_prm = None     # built again from the table on the next position step
                names = sorted(self.param_table)
                self._param_value(name, names.index(name), len(names))

    def _param_type(self, name: str) -> int:
        if self.px4 and name in PX4_INT_PARAMS:
            return self.mav.MAV_PARAM_TYPE_INT32
        return self.mav.MAV_PARAM_TYPE_REAL32

    def _param_value(self, name: str, index: int, count: int):
        ptype = self._param_type(name)
        wire = encode_param_value(self.cfg.flavour, self.param_table[name], ptype)
        self.conn.mav.param_value_send(name.encode(), wire, ptype, count, index)

    def _on_attitude_target(self, msg, now_s: float):
        mask = int(msg.type_mask)
        q_ned_frd = np.array(msg.q, float)
        ignore_att = bool(mask & 128)
        ignore_rates = (mask & 7) == 7
        if ignore_att or not np.all(np.isfinite(q_ned_frd)) or np.linalg.norm(q_ned_frd) < 0.5:
            q = None                          # rate mode: the body rates are the setpoint
        else:
            q = frames.q_ned_frd_to_q_enu_flu(q_ned_frd)
        rates_frd = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], float)
        rates = np.zeros(3) if ignore_rates or not np.all(np.isfinite(rates_frd)) else frames.frd_to_flu(rates_frd)
        thrust = 0.0 if (mask & 64) or not math.isfinite(msg.thrust) else float(np.clip(msg.thrust, 0.0, 1.0))
        self.setpoint = AttitudeCommand(q, rates, thrust)
        self.setpoint_raw_thrust = thrust
        self.setpoint_kind = "attitude"
        self.setpoints_received += 1
        self.last_setpoint_s = now_s

    def _on_position_target(self, msg, now_s: float):
        """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED, as PX4's mavlink_receiver takes it:
        each of position, velocity and acceleration used unless all three of its type_mask bits are
        set; yaw (bit 10) and yaw rate (bit 11) likewise. Other frames are ignored (not modelled)."""
        if int(msg.coordinate_frame) != MAV_FRAME_LOCAL_NED:
            return
        mask = int(msg.type_mask)
        nan3 = (math.nan,) * 3

        def vec(bits: int, values) -> tuple:
            if mask & bits == bits:
                return nan3
            return tuple(float(x) for x in frames.ned_to_enu(np.array(values, float)))
        p = vec(0b111, (msg.x, msg.y, msg.z))
        v = vec(0b111000, (msg.vx, msg.vy, msg.vz))
        a = vec(0b111000000, (msg.afx, msg.afy, msg.afz))
        yaw = math.nan if mask & 1024 or not math.isfinite(msg.yaw) else frames.yaw_ned_to_enu(msg.yaw)
        yaw_rate = math.nan if mask & 2048 or not math.isfinite(msg.yaw_rate) else -float(msg.yaw_rate)
        if not any(math.isfinite(x) for x in p + v + a):
            return                                  # nothing usable: PX4 drops it too
        if not self.px4 and self.custom_mode != APM_MODES["GUIDED"]:
            return                                  # ArduCopter takes position targets in GUIDED only
        self.position_target = PositionTarget(p, v, a, yaw, yaw_rate)
        self.setpoints_received += 1
        if self.px4:
            self.setpoint_kind = "position"
            self.last_setpoint_s = now_s
        else:
            self.last_position_target_s = now_s
            self.guided_stopped = False
            self.takeoff_target_p_world_m = None

    def offboard_loss_timeout_s(self) -> float:
        return float(self.param_table.get("COM_OF_LOSS_T", self.cfg.offboard_loss_timeout_s))

    def stream_ok(self, now_s: float) -> bool:
        """PX4's offboard signal: a setpoint came less than COM_OF_LOSS_T ago; no minimum rate or duration;
        a position, velocity or acceleration setpoint also needs a valid local position."""
        # COM_OF_LOSS_T (PX4 default 1.0 s), HealthAndArmingChecks/checks/offboardCheck.cpp: the signal is
        # there while now < last setpoint + COM_OF_LOSS_T and the kind it asks is available; it gates
        # entering OFFBOARD and staying in it
        fresh = self.last_setpoint_s is not None and now_s < self.last_setpoint_s + self.offboard_loss_timeout_s()
        return fresh and (self.setpoint_kind == "attitude" or self.position_valid(now_s))

    def _on_command(self, msg, now_s: float):
        cmd = int(msg.command)
        R = self.mav
        if cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            arm = _num(msg.param1) > 0.5
            force = int(round(_num(msg.param2))) == FORCE_ARM_MAGIC
            if arm:
                if self.armed:
                    self._ack(cmd, R.MAV_RESULT_ACCEPTED)
                elif not self.state.landed and not force:
                    self.statustext("Arming denied: not landed", R.MAV_SEVERITY_CRITICAL)
                    self._ack(cmd, R.MAV_RESULT_DENIED)
                else:
                    self.armed = True
                    self.armed_at_s = now_s
                    if self.state.landed:
                        self.home_p_world_m = self.state.p_world_m.copy()   # PX4: home set again on arming
                    self.flown_since_arming = not self.state.landed
                    self.ap_state = AutopilotState()
                    self.hold_target = None
                    self.statustext("Armed" + (" (forced)" if force else ""))
                    self._ack(cmd, R.MAV_RESULT_ACCEPTED)
            else:
                if not self.armed:
                    self._ack(cmd, R.MAV_RESULT_ACCEPTED)
                elif not self.state.landed and not force:
                    self.statustext("Disarming denied: not landed", R.MAV_SEVERITY_CRITICAL)
                    self._ack(cmd, R.MAV_RESULT_DENIED)
                else:
                    self._disarm("Disarmed" + (" (forced)" if force else ""))
                    self._ack(cmd, R.MAV_RESULT_ACCEPTED)
        elif cmd == MAV_CMD_DO_SET_MODE:
            if self.px4:
                custom = px4_custom_mode(int(round(_num(msg.param2))) & 0xFF, int(round(_num(msg.param3))) & 0xFF)
            else:
                custom = int(round(_num(msg.param2)))
            self._set_mode(custom, now_s, command=cmd)
        elif cmd == MAV_CMD_INJECT_FAILURE:
            self._inject_failure(msg)
        elif cmd == MAV_CMD_NAV_TAKEOFF:
            self._takeoff(msg, now_s)
        elif cmd == MAV_CMD_NAV_LAND:
            land = px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LAND"]) if self.px4 else APM_MODES["LAND"]
            self._set_mode(land, now_s, command=cmd)
        elif cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
            self._set_interval(int(round(_num(msg.param1, -1))), _num(msg.param2, 0.0), now_s, cmd)
        elif cmd == MAV_CMD_REQUEST_MESSAGE:
            mid = int(round(_num(msg.param1, -1)))
            name = self._name_of(mid)
            if mid == R.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._ack(cmd, R.MAV_RESULT_ACCEPTED)
                self._send_autopilot_version()
            elif mid == R.MAVLINK_MSG_ID_HOME_POSITION:
                # PX4 answers once home is set (on the ground with a position, and on arming)
                self._ack(cmd, R.MAV_RESULT_ACCEPTED if self.home_p_world_m is not None else R.MAV_RESULT_TEMPORARILY_REJECTED)
                if self.home_p_world_m is not None:
                    self._send_home_position()
            elif name in self.streams:
                self._ack(cmd, R.MAV_RESULT_ACCEPTED)
                self._send(name)
            else:
                self._ack(cmd, R.MAV_RESULT_UNSUPPORTED)
        elif cmd == R.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(cmd, R.MAV_RESULT_ACCEPTED)
            self._send_autopilot_version()
        else:
            self._ack(cmd, R.MAV_RESULT_UNSUPPORTED)

    def _inject_failure(self, msg):
        """MAV_CMD_INJECT_FAILURE as PX4 SITL takes it (MAVSDK's Failure plugin): refused unless
        SYS_FAILURE_EN is 1; a motor (param3: 1-based instance, 0 all) OFF or OK, external vision
        (SENSOR_VIO) OFF or OK (ignored; the position goes after EKF2_NOAID_TOUT), the MAVLink signal
        OFF (acknowledged, then nothing in or out but MAV_CMD_INJECT_FAILURE, which can clear it)."""
        R, cmd = self.mav, MAV_CMD_INJECT_FAILURE
        unit, kind = int(round(_num(msg.param1, -1))), int(round(_num(msg.param2, -1)))
        instance = int(round(_num(msg.param3, 0)))
        if int(round(self.param_table.get("SYS_FAILURE_EN", 0.0))) != 1:
            self.statustext("Failure injection disabled (SYS_FAILURE_EN)", R.MAV_SEVERITY_WARNING)
            self._ack(cmd, R.MAV_RESULT_DENIED)
            return
        if kind not in (FAILURE_TYPE_OK, FAILURE_TYPE_OFF) or unit not in (
                FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_UNIT_SENSOR_VIO, FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL) or (
                unit == FAILURE_UNIT_SYSTEM_MOTOR and not 0 <= instance <= 4):
            self._ack(cmd, R.MAV_RESULT_UNSUPPORTED)
            return
        off = kind == FAILURE_TYPE_OFF
        if unit == FAILURE_UNIT_SYSTEM_MOTOR:
            motors = set(range(4)) if instance == 0 else {instance - 1}
            self.failed_motors = self.failed_motors | motors if off else self.failed_motors - motors
            what = f"motor {instance or 'all'}"
        elif unit == FAILURE_UNIT_SENSOR_VIO:
            self.vio_failed, what = off, "external vision"
        else:
            what = "MAVLink signal"
            if not off:
                self.link_gate.cut = False       # before the ACK: the client hears it was cleared
        self.statustext(f"Failure injected: {what} {'off' if off else 'ok'}", R.MAV_SEVERITY_CRITICAL)
        self._ack(cmd, R.MAV_RESULT_ACCEPTED)
        if unit == FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL and off:
            self.link_gate.cut = True            # after the ACK: the client knows it was taken

    def _takeoff(self, msg, now_s: float):
        """MAV_CMD_NAV_TAKEOFF. PX4 (commander, navigator/takeoff.cpp): AUTO.TAKEOFF to param7 (AMSL; home
        is at 0 m here) or, when NaN, MIS_TAKEOFF_ALT above home, climbing at MPC_TKO_SPEED; within
        NAV_MC_ALT_RAD of it, AUTO.LOITER there. ArduPilot Copter: in GUIDED and armed only, param7 m above home."""
        R = self.mav
        cmd = int(msg.command)
        if not self.position_valid(now_s) or self.home_p_world_m is None:
            self.statustext("Takeoff denied: no local position", R.MAV_SEVERITY_CRITICAL)
            self._ack(cmd, R.MAV_RESULT_TEMPORARILY_REJECTED)
            return
        alt = _num(msg.param7, math.nan)
        if self.px4:
            height = alt if math.isfinite(alt) else float(self.param_table["MIS_TAKEOFF_ALT"])
        elif self.custom_mode != APM_MODES["GUIDED"] or not self.armed or not math.isfinite(alt):
            self.statustext("Takeoff denied: not armed in GUIDED", R.MAV_SEVERITY_CRITICAL)
            self._ack(cmd, R.MAV_RESULT_FAILED)
            return
        else:
            height = alt
        x, y = self.state.p_world_m[:2]
        self.takeoff_target_p_world_m = np.array([x, y, self.home_p_world_m[2] + height])
        if self.px4:
            self._set_mode(px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["TAKEOFF"]), now_s, command=cmd)
        else:
            self.position_target = None         # the takeoff replaces a target given before it
            self._ack(cmd, R.MAV_RESULT_ACCEPTED)

    def _name_of(self, msgid: int) -> str | None:
        cls = self.mav.mavlink_map.get(msgid)
        return cls.msgname if cls is not None else None

    def _set_interval(self, msgid: int, interval_us: float, now_s: float, cmd: int):
        name = self._name_of(msgid)
        if name not in self.streams:
            self._ack(cmd, self.mav.MAV_RESULT_UNSUPPORTED)
            return
        if interval_us < 0:
            period = math.inf
        elif interval_us == 0:
            hz = self.default_rates[name]
            period = 1.0 / hz if hz > 0 else math.inf
        else:
            period = interval_us * 1e-6
        self.streams[name] = _Stream(period, now_s if math.isfinite(period) else math.inf)
        self._ack(cmd, self.mav.MAV_RESULT_ACCEPTED)

    def position_valid(self, now_s: float) -> bool:
        """The estimator's position: valid until external vision, once it came, has been silent for
        EKF2_NOAID_TOUT (it dead-reckons on the IMU meanwhile; here: the true state). Without a
        position the autopilot sends no LOCAL_POSITION_NED."""
        ev = self.external_vision
        return ev.last_t_s is None or now_s - ev.last_t_s <= self.cfg.ev_noaid_timeout_s

    def pilot_takeover(self, now_s: float) -> None:
        """The safety pilot flips the offboard switch (PX4: Position mode, sticks centred; ArduPilot:
        LOITER): the vehicle holds where it is and its setpoints from the link no longer act. A mode
        the link asks for later is still obeyed, as the autopilot would, and counted: a ground station
        that asks is fighting the pilot."""
        self.custom_mode = px4_custom_mode(PX4_MAIN["POSCTL"], 0) if self.px4 else APM_MODES["LOITER"]
        self.hold_target = None
        self.offboard_loss_active = False
        self.pilot_took_over_s = now_s
        self.statustext(f"Pilot took over: {self.mode_name()}", self.mav.MAV_SEVERITY_WARNING)

    def _set_mode(self, custom: int, now_s: float, command: int | None):
        R = self.mav
        ok = True
        if self.pilot_took_over_s is not None:
            self.modes_asked_after_pilot.append(px4_mode_name(custom) if self.px4 else str(custom))
        if self.px4:
            main = (custom >> 16) & 0xFF
            if main == PX4_MAIN["OFFBOARD"] and not self.stream_ok(now_s):
                ok = False
                self.statustext(f"Offboard denied: no setpoint in COM_OF_LOSS_T "
                                f"({self.offboard_loss_timeout_s():g} s)", R.MAV_SEVERITY_WARNING)
            elif main not in (PX4_MAIN["OFFBOARD"], PX4_MAIN["AUTO"], PX4_MAIN["POSCTL"]):
                ok = False
                self.statustext(f"Mode {px4_mode_name(custom)} not available (no RC)", R.MAV_SEVERITY_WARNING)
            elif main == PX4_MAIN["AUTO"] and ((custom >> 24) & 0xFF) not in (PX4_AUTO_SUB["LOITER"], PX4_AUTO_SUB["LAND"],
                                                                                PX4_AUTO_SUB["TAKEOFF"]):
                ok = False
                self.statustext(f"Mode {px4_mode_name(custom)} not available", R.MAV_SEVERITY_WARNING)
            elif custom == px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["TAKEOFF"]) and self.takeoff_target_p_world_m is None:
                if self.home_p_world_m is None or not self.position_valid(now_s):
                    ok = False
                    self.statustext("Takeoff denied: no local position", R.MAV_SEVERITY_WARNING)
                else:           # the mode asked by itself: MIS_TAKEOFF_ALT above home
                    x, y = self.state.p_world_m[:2]
                    self.takeoff_target_p_world_m = np.array(
                        [x, y, self.home_p_world_m[2] + float(self.param_table["MIS_TAKEOFF_ALT"])])
            if main == PX4_MAIN["POSCTL"] and self.pilot_took_over_s is None:
                custom = px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LOITER"])  # no sticks: position hold
        else:
            if custom not in APM_MODES.values():
                ok = False
                self.statustext(f"Mode {custom} not available", R.MAV_SEVERITY_WARNING)
        if ok:
            changed = custom != self.custom_mode
            self.custom_mode = custom
            self.hold_target = None
            if not self._in_takeoff():
                self.takeoff_target_p_world_m = None
            self.takeoff_ramp_start_s = None
            if not self.px4 and changed:
                self.position_target, self.last_position_target_s = None, None   # GUIDED starts from a hold
            self.offboard_loss_active = False      # a mode asked for replaces the intended OFFBOARD
            if changed:
                self.statustext(f"Mode: {self.mode_name()}")
        if command is not None:
            self._ack(command, R.MAV_RESULT_ACCEPTED if ok else R.MAV_RESULT_TEMPORARILY_REJECTED)

    def _disarm(self, why: str):
        self.armed = False
        self.setpoint = None
        self.offboard_loss_active = False          # disarmed: the action's mode is kept as the mode shown
        self.statustext(why)

    # ------------------------------------------------------------ control
    def _hold_command(self, target_p: np.ndarray, target_vz: float | None = None) -> AttitudeCommand:
        """A plain position/velocity hold (PX4's Hold and Land stand-in), ENU."""
        s = self.state
        m = self.params.mass_kg  # the autopilot's own mass estimate (hover thrust learnt in flight)
        kp, kd = np.array([2.0, 2.0, 4.0]), np.array([2.5, 2.5, 4.0])
        e_p = target_p - s.p_world_m
        v_sp = kp * e_p
        if target_vz is not None:
            v_sp[2] = target_vz
        a = kd * (v_sp - s.v_world_mps)
        a[:2] = np.clip(a[:2], -3.0, 3.0)
        F = m * (a + np.array([0.0, 0.0, self.params.g_mps2]))
        F[2] = max(F[2], 0.1)
        yaw = frames.quat_to_euler(s.q_world_body)[2]
        b3 = F / np.linalg.norm(F)
        y_c = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        b1 = np.cross(y_c, b3); b1 /= np.linalg.norm(b1)
        Rm = np.column_stack([b1, np.cross(b3, b1), b3])
        thrust = float(np.linalg.norm(F)) / self.ap.nominal_thrust_max_n
        return AttitudeCommand(frames.matrix_to_quat(Rm), np.zeros(3), float(np.clip(thrust, 0.0, 1.0)))

    def _guided_timeout_s(self) -> float:
        """ArduCopter's ModeGuided::get_timeout_ms: GUID_TIMEOUT, at least 0.1 s."""
        return max(0.1, float(self.param_table.get("GUID_TIMEOUT", self.cfg.apm_guided_timeout_s)))

    def _apm_guided_command(self, now_s: float) -> AttitudeCommand:
        """GUIDED: the last SET_POSITION_TARGET_LOCAL_NED (ArduCopter's mode_guided.cpp): a position
        target is held; a velocity or acceleration target older than GUID_TIMEOUT stops the vehicle
        where it is. Without a target (and after NAV_TAKEOFF): a position hold."""
        t = self.position_target
        if t is None and self.takeoff_target_p_world_m is not None:
            # NAV_TAKEOFF: straight up at WPNAV_SPEED_UP (2.5 m/s, ArduCopter's default)
            return self._position_command(PositionTarget(p_world_m=tuple(self.takeoff_target_p_world_m)), now_s,
                                          z_vel_max_up_mps=2.5)
        if t is None or self.last_position_target_s is None:
            if self.hold_target is None:
                self.hold_target = self.state.p_world_m.copy()
            return self._hold_command(self.hold_target)
        moving = any(math.isfinite(x) for x in t.v_world_mps + t.a_world_mps2)
        if moving and now_s - self.last_position_target_s > self._guided_timeout_s():
            if not self.guided_stopped:
                self.guided_stopped = True
                self.statustext("Guided: target timed out, stopping", self.mav.MAV_SEVERITY_WARNING)
            t = PositionTarget(v_world_mps=(0.0, 0.0, 0.0), yaw_rad=t.yaw_rad)
        return self._position_command(t, now_s)

    def _apm_command(self, now_s: float) -> AttitudeCommand:
        """GUIDED_NOGPS: attitude target; thrust as thrust (GUID_OPTIONS bit 3) or as a climb rate."""
        sp = self.setpoint
        stale = sp is None or self.last_setpoint_s is None or now_s - self.last_setpoint_s > self._guided_timeout_s()
        if stale:
            yaw = frames.quat_to_euler(self.state.q_world_body)[2]
            q, rates, raw = frames.euler_to_quat((0.0, 0.0, yaw)), np.zeros(3), 0.5
            as_thrust = False
        else:
            q, rates, raw = sp.q_world_body, sp.body_rate_radps, sp.thrust_normalized
            if q is None:
                q = self.state.q_world_body
            as_thrust = int(self.param_table.get("GUID_OPTIONS", 0.0)) & 8 != 0
        if as_thrust:
            return AttitudeCommand(q, rates, raw)
        climb = (raw - 0.5) * 2.0 * (self.cfg.apm_climb_up_mps if raw >= 0.5 else self.cfg.apm_climb_down_mps)
        Rq = frames.quat_to_matrix(q)
        a_z = 4.0 * (climb - self.state.v_world_mps[2])
        thrust_n = self.params.mass_kg * (self.params.g_mps2 + a_z) / max(Rq[2, 2], 0.3)
        return AttitudeCommand(q, rates, float(np.clip(thrust_n / self.ap.nominal_thrust_max_n, 0.0, 1.0)))

    def _position_command(self, target: PositionTarget, now_s: float, **limits) -> AttitudeCommand:
        """sim.position_control on the vehicle's state (the estimate is the truth), with the MPC_*
        parameters of the table; ``limits`` override fields of PositionControlParams."""
        s = self.state
        prm = self._mpc_prm
        if prm is None:     # once per PARAM_SET, not per step (a position mode steps at up to 500 Hz)
            prm = self._mpc_prm = PositionControlParams(
                tilt_max_rad=self.ap.tilt_max_rad, g_mps2=self.params.g_mps2,
                **{f: float(self.param_table.get(n, getattr(PositionControlParams, f))) for n, f in _MPC_NAMES.items()})
        if limits:
            prm = replace(prm, **limits)
        dt = 0.0 if self.mpc_t_s is None else max(0.0, now_s - self.mpc_t_s)
        if dt > 0.5:
            dt, self.mpc_state = 0.0, PositionControlState()   # a new engagement: the integrators start at 0
        self.mpc_t_s = now_s
        hover = self.params.mass_kg * self.params.g_mps2 / self.ap.nominal_thrust_max_n
        yaw = float(frames.quat_to_euler(s.q_world_body)[2])
        self.mpc_state, out = position_control_step(self.mpc_state, target, s.p_world_m, s.v_world_mps, yaw,
                                                    hover, dt, prm)
        self.mpc_output = out
        return AttitudeCommand(out.q_world_body, np.array([0.0, 0.0, out.yaw_rate_radps]), out.thrust_normalized)

    def _command(self, now_s: float) -> AttitudeCommand | None:
        """What the inner loops track now, by mode; None: motors off."""
        if not self.armed:
            return None
        s = self.state
        if not self.px4 and self.custom_mode == APM_MODES["GUIDED"] and (
                not s.landed or self.takeoff_target_p_world_m is not None or self.position_target is not None):
            return self._apm_guided_command(now_s)
        if self.in_offboard():
            if not self.px4:
                return self._apm_command(now_s)
            if self.setpoint_kind == "position" and self.position_target is not None:
                return self._position_command(self.position_target, now_s)
            return self.setpoint
        if self._in_takeoff() and self.takeoff_target_p_world_m is not None:
            # PX4's takeoff (TakeoffHandling): the climb speed ramps up to MPC_TKO_SPEED over MPC_TKO_RAMP_T
            if self.takeoff_ramp_start_s is None:
                self.takeoff_ramp_start_s = now_s
            ramp_s = float(self.param_table.get("MPC_TKO_RAMP_T", 3.0))
            share = 1.0 if ramp_s <= 0 else min(1.0, (now_s - self.takeoff_ramp_start_s) / ramp_s)
            tko = float(self.param_table.get("MPC_TKO_SPEED", 1.5)) * share
            return self._position_command(PositionTarget(p_world_m=tuple(self.takeoff_target_p_world_m)), now_s,
                                          z_vel_max_up_mps=tko)
        land = (self.px4 and self.custom_mode == px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LAND"])) or \
               (not self.px4 and self.custom_mode == APM_MODES["LAND"])
        if self.hold_target is None:
            self.hold_target = s.p_world_m.copy()
        if s.landed and not land:
            return AttitudeCommand(s.q_world_body, np.zeros(3), 0.0)  # armed on the ground: idle (takeoff above)
        if land:
            height = s.p_world_m[2] - (self.surfaces.ground_z_m or 0.0)
            speed = self.cfg.land_speed_mps if height < self.cfg.land_alt_m else self.cfg.descend_speed_mps
            return self._hold_command(np.array([self.hold_target[0], self.hold_target[1], s.p_world_m[2]]), -speed)
        return self._hold_command(self.hold_target)

    def _takeoff_done(self, now_s: float):
        """AUTO.TAKEOFF within its altitude acceptance of the altitude: AUTO.LOITER at the takeoff point.
        The acceptance is NAV_MC_ALT_RAD, at most half the height above home (PX4's navigator, so that
        a low takeoff is not done on the ground)."""
        target = self.takeoff_target_p_world_m
        if not (self._in_takeoff() and self.armed and target is not None and self.home_p_world_m is not None):
            return
        accept = min(float(self.param_table.get("NAV_MC_ALT_RAD", 0.8)), 0.5 * (target[2] - self.home_p_world_m[2]))
        if abs(self.state.p_world_m[2] - target[2]) < accept:
            self.custom_mode = px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LOITER"])
            self.hold_target = target.copy()
            self.takeoff_target_p_world_m = None
            self.statustext("Takeoff done: AUTO.LOITER")

    def _gcs_link(self, now_s: float):
        """PX4's data-link loss (commander, failsafe.cpp): after a GCS HEARTBEAT has been seen, none for
        COM_DL_LOSS_T s is a lost link; armed, NAV_DLL_ACT picks the action (0 ignores it; Return is
        flown as Land here: no Return mode), except in AUTO.LAND. Cleared by the next GCS HEARTBEAT;
        the action's mode stays until a mode is asked."""
        if self.last_gcs_heartbeat_s is None:
            return
        lost = now_s - self.last_gcs_heartbeat_s > float(self.param_table.get("COM_DL_LOSS_T", 10.0))
        if not lost:
            self.gcs_link_lost = False
            return
        if self.gcs_link_lost:
            return
        self.gcs_link_lost = True
        action = NAV_DLL_ACTIONS.get(int(round(self.param_table.get("NAV_DLL_ACT", 0.0))))
        land = px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LAND"])
        if action is None or not self.armed or not self.px4 or self.custom_mode == land:
            return
        self.gcs_losses.append((now_s, self.last_gcs_heartbeat_s, action))
        self.failsafe_count += 1
        self.offboard_loss_active = False
        if action == "disarm":
            self._disarm("Failsafe: GCS link lost, terminating")
            return
        self.custom_mode = px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LOITER" if action == "hold" else "LAND"])
        self.hold_target = None
        self.takeoff_target_p_world_m = None
        self.statustext(f"Failsafe: GCS link lost, {'holding' if action == 'hold' else 'landing'}",
                        self.mav.MAV_SEVERITY_CRITICAL)

    def _failsafes(self, now_s: float):
        R = self.mav
        self._takeoff_done(now_s)
        self._gcs_link(now_s)
        if self.home_p_world_m is None and self.state.landed and self.position_valid(now_s):
            self.home_p_world_m = self.state.p_world_m.copy()     # PX4: home set on the ground with a position
        if self.px4 and self.in_offboard() and self.armed and not self.stream_ok(now_s):
            # COM_OBL_RC_ACT (PX4 default 0 Position mode; v1.14+ numbering, 4 Land mode, 5 Hold mode),
            # failsafe/failsafe.cpp checkModeFallback: the action is taken on the tick the signal is lost;
            # values other than 5 land here (no RC, no Return or Terminate in this vehicle)
            hold = int(round(self.param_table.get("COM_OBL_RC_ACT", 4.0))) == 5
            self.custom_mode = px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LOITER" if hold else "LAND"])
            self.hold_target = None
            self.failsafe_count += 1
            self.offboard_loss_active = True
            self.offboard_losses.append(OffboardLoss(
                now_s, self.last_setpoint_s if self.last_setpoint_s is not None else math.nan,
                self.previous_tick_s if self.previous_tick_s is not None else math.nan, self.mode_name()))
            self.statustext(f"Failsafe: offboard signal lost, {'holding' if hold else 'landing'}",
                            R.MAV_SEVERITY_CRITICAL)
        elif self.px4 and self.offboard_loss_active and self.armed and self.stream_ok(now_s):
            # the same rule clearing: the signal is back, the intended OFFBOARD is flown again
            self.custom_mode = px4_custom_mode(PX4_MAIN["OFFBOARD"])
            self.hold_target = None
            self.offboard_loss_active = False
            self.statustext("Offboard signal regained: OFFBOARD", R.MAV_SEVERITY_WARNING)
        if self.armed and not self.state.landed:
            self.flown_since_arming = True
        if (self.armed and self.px4 and not self.flown_since_arming and self.cfg.disarm_preflight_s > 0
                and now_s - self.armed_at_s > self.cfg.disarm_preflight_s):
            self._disarm(f"Disarmed: no takeoff within {self.cfg.disarm_preflight_s:g} s of arming")
        # auto-disarm after touching down in a land mode (COM_DISARM_LAND)
        land_mode = (self.px4 and self.custom_mode == px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LAND"])) or \
                    (not self.px4 and self.custom_mode == APM_MODES["LAND"])
        if self.armed and self.state.landed and self.landed_since_s is not None and land_mode:
            if now_s - self.landed_since_s > self.cfg.disarm_after_land_s:
                self._disarm("Landing detected: disarmed")

    def _advance(self, now_s: float):
        t_target = self.now_sim(now_s)
        dt = 1.0 / self.cfg.physics_hz
        if t_target - self.state.t_s > self.cfg.max_catch_up_s:  # the caller stalled: skip ahead
            self.sim_t0 += (t_target - self.state.t_s) - self.cfg.max_catch_up_s
            t_target = self.now_sim(now_s)
        cmd = self._command(now_s)
        while self.state.t_s + dt <= t_target + 1e-9:
            if cmd is None:
                throttle = np.zeros(4)
                self.ap_state = AutopilotState()
            else:
                self.ap_state, throttle = autopilot_step(self.ap_state, cmd, self.state.q_world_body,
                                                         self.state.omega_body_radps, dt, self.ap)
                if self.failed_motors:
                    throttle = throttle.copy()
                    throttle[sorted(self.failed_motors)] = 0.0
            was_landed = self.state.landed
            r = vehicle_step(self.state, throttle, self.params, dt, self.wind, self.surfaces)
            self.state = r.state
            if r.event is not None:
                self.contacts.append(r.event)
                self.landed_since_s = now_s
                ev = r.event
                self.statustext(f"Touchdown on {ev.surface}: {ev.relative_normal_speed_mps:+.2f} m/s, "
                                f"{math.degrees(ev.attitude_error_rad):.1f} deg")
            elif r.lifted_off:
                self.landed_since_s = None
            if was_landed != self.state.landed or cmd is None:
                cmd = self._command(now_s)

    # ------------------------------------------------------------ send
    def landed_state_code(self) -> int:
        R = self.mav
        if self.state.landed:
            return R.MAV_LANDED_STATE_ON_GROUND
        if self.px4 and self.custom_mode == px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LAND"]):
            return R.MAV_LANDED_STATE_LANDING
        if self._in_takeoff():
            return R.MAV_LANDED_STATE_TAKEOFF
        return R.MAV_LANDED_STATE_IN_AIR

    def _send(self, name: str):
        R = self.mav
        m = self.conn.mav
        s = self.state
        if name == "HEARTBEAT":
            base = R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | R.MAV_MODE_FLAG_STABILIZE_ENABLED
            if self.armed:
                base |= R.MAV_MODE_FLAG_SAFETY_ARMED
            if self.in_offboard():
                base |= R.MAV_MODE_FLAG_GUIDED_ENABLED
            status = R.MAV_STATE_ACTIVE if self.armed else R.MAV_STATE_STANDBY
            ap = R.MAV_AUTOPILOT_PX4 if self.px4 else R.MAV_AUTOPILOT_ARDUPILOTMEGA
            m.heartbeat_send(R.MAV_TYPE_QUADROTOR, ap, base, self.custom_mode, status)
        elif name == "SYS_STATUS":
            sensors = (R.MAV_SYS_STATUS_SENSOR_3D_GYRO | R.MAV_SYS_STATUS_SENSOR_3D_ACCEL |
                       R.MAV_SYS_STATUS_SENSOR_3D_MAG | R.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE |
                       R.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | R.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION |
                       R.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | R.MAV_SYS_STATUS_SENSOR_VISION_POSITION |
                       R.MAV_SYS_STATUS_PREARM_CHECK)
            # healthy but for what is lost: vision position and the pre-arm checks (MAVSDK's health:
            # is_local_position_ok, is_armable) need a valid local position
            health = sensors
            if self.previous_tick_s is not None and not self.position_valid(self.previous_tick_s):
                health &= ~(R.MAV_SYS_STATUS_SENSOR_VISION_POSITION | R.MAV_SYS_STATUS_PREARM_CHECK)
            load = 250
            m.sys_status_send(sensors, sensors, health, load, 16000, 1500, int(self.cfg.battery_remaining_pct),
                              0, 0, 0, 0, 0, 0)
        elif name == "ATTITUDE_QUATERNION":
            q = frames.q_enu_flu_to_q_ned_frd(s.q_world_body)
            w = frames.flu_to_frd(s.omega_body_radps)
            m.attitude_quaternion_send(self.time_boot_ms(), *[float(x) for x in q], *[float(x) for x in w])
        elif name == "ATTITUDE":
            e = frames.matrix_to_euler(frames.R_enu_flu_to_R_ned_frd(s.R_world_body))
            w = frames.flu_to_frd(s.omega_body_radps)
            m.attitude_send(self.time_boot_ms(), *[float(x) for x in e], *[float(x) for x in w])
        elif name == "LOCAL_POSITION_NED":
            p = frames.enu_to_ned(s.p_world_m)
            v = frames.enu_to_ned(s.v_world_mps)
            m.local_position_ned_send(self.time_boot_ms(), *[float(x) for x in p], *[float(x) for x in v])
        elif name == "EXTENDED_SYS_STATE":
            m.extended_sys_state_send(R.MAV_VTOL_STATE_UNDEFINED, self.landed_state_code())

    def _send_home_position(self):
        """HOME_POSITION: local NED of home; no global position in a mocap lab (latitude, longitude,
        altitude 0)."""
        p = frames.enu_to_ned(self.home_p_world_m)
        self.conn.mav.home_position_send(0, 0, 0, *[float(x) for x in p], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                         int(max(0.0, self.state.t_s - self.sim_t0) * 1e6))

    def _send_autopilot_version(self):
        R = self.mav
        caps = (R.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | R.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET |
                R.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | R.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT |
                R.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED |
                (R.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if self.px4 else R.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST))
        self.conn.mav.autopilot_version_send(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)

    def poll(self, now_s: float, max_messages: int = 200):
        """Handle pending messages, advance the physics to ``now_s``, send what is due."""
        for _ in range(max_messages):
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                break
            if self.link_gate.cut and not (msg.get_type() == "COMMAND_LONG" and msg.command == MAV_CMD_INJECT_FAILURE):
                continue                             # an injected signal loss: the message never arrived
            try:
                self._handle(msg, now_s)
            except (ValueError, TypeError, AttributeError, OverflowError) as exc:  # a malformed message never stops the vehicle
                self.statustext(f"Ignored {msg.get_type()}: {exc}"[:50], self.mav.MAV_SEVERITY_WARNING)
        self._failsafes(now_s)
        self.previous_tick_s = now_s
        self._advance(now_s)
        for name, st in self.streams.items():
            if now_s >= st.next_s:
                if name == "LOCAL_POSITION_NED" and not self.position_valid(now_s):
                    st.next_s = now_s + st.period_s
                    continue
                self._send(name)
                # stay on the grid, but never burst to catch up
                st.next_s = max(st.next_s + st.period_s, now_s + 0.5 * st.period_s) if math.isfinite(st.period_s) else math.inf


class _SignalGate:
    """The endpoint's outgoing bytes (pymavlink's ``mav.file``): dropped while ``cut``."""

    def __init__(self, file):
        self.file = file
        self.cut = False

    def write(self, buf):
        if not self.cut:
            self.file.write(buf)

    def __getattr__(self, name):
        return getattr(self.file, name)


# ---------------------------------------------------------------- construction and the loop

class SimVehicleError(ValueError):
    """A bad URL or scenario for the software vehicle; str() is the one-line message."""


def open_connection(url: str, signing_key: bytes | None = None):
    """A pymavlink connection for ``url`` (udpout:HOST:PORT, udpin:HOST:PORT, udp:..., tcp:...).

    With a 32-byte ``signing_key``, MAVLink 2 signing: what it sends is signed, and unsigned or
    wrongly signed messages are refused (pymavlink hands them over as BAD_DATA, which is ignored).
    """
    mavutil = mavlink2()
    if not isinstance(url, str) or ":" not in url:
        raise SimVehicleError(f"--mavlink {url!r}: expected a pymavlink connection string such as {DEFAULT_URL}")
    kind, _, rest = url.partition(":")
    if kind not in ("udpout", "udpin", "udp", "tcp", "tcpin", "udpbcast"):
        raise SimVehicleError(f"--mavlink {url!r}: expected udpout:, udpin:, udp:, tcp: or tcpin: followed by HOST:PORT")
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise SimVehicleError(f"--mavlink {url!r}: expected HOST:PORT after {kind}: with a port 0-65535")
    if signing_key is not None and (not isinstance(signing_key, (bytes, bytearray)) or len(signing_key) != 32):
        raise SimVehicleError("signing key: expected 32 bytes")
    try:
        conn = mavutil.mavlink_connection(url, source_system=1, source_component=1, autoreconnect=True)
    except OSError as exc:
        raise SimVehicleError(f"--mavlink {url!r}: cannot open ({exc.strerror or exc})") from None
    if signing_key is not None:
        conn.setup_signing(bytes(signing_key), sign_outgoing=True)   # no allow_unsigned_callback: refuse unsigned
    if isinstance(getattr(conn, "port", None), socket.socket):
        conn.port = faults.wrap(conn.port)     # a dry run's fault injection (timebase.faults)
    return conn


def make_endpoint(conn, scenario=None, *, t0_s: float, config: EndpointConfig = EndpointConfig(),
                  mass_scale: float = 1.0, wind: Wind = Wind()) -> SimVehicleEndpoint:
    """An endpoint for a scenario (planner.scenario.Scenario) or, without one, the lab-deck-like default.

    The vehicle starts disarmed on the ground (z = 0) below the scenario's start position; the
    deck follows the scenario's platform motion on the vehicle's clock (t = 0 at start).
    """
    from sim.vehicle import vehicle_params_from_scenario
    if scenario is None:
        from planner.scenario import load_scenario, scenarios_dir
        scenario = load_scenario(scenarios_dir() / "lab-deck.toml")
    truth = vehicle_params_from_scenario(scenario.vehicle, mass_scale=mass_scale)
    start = landed_state(truth, scenario.start.position_m, 0.0, float(scenario.start.euler_rad[2]))
    surfaces = Surfaces(ground_z_m=0.0, deck_motion=scenario.platform)
    ap = scenario_autopilot_params(truth, scenario.vehicle.euler_limit_rad)
    return SimVehicleEndpoint(conn, truth, start, t0_s=t0_s, config=config, autopilot=ap, wind=wind, surfaces=surfaces)


def run_sim_vehicle(url: str = DEFAULT_URL, scenario=None, *, should_stop=lambda: False,
                    clock=timebase.monotonic, sleep=timebase.sleep, period_s: float = 0.002,
                    config: EndpointConfig = EndpointConfig(), on_ready=None, mass_scale: float = 1.0,
                    wind: Wind = Wind()) -> SimVehicleEndpoint:
    """Run the software vehicle on ``url`` until ``should_stop()`` is true; returns the endpoint.

    ``clock`` is a monotonic clock in seconds and ``sleep`` its sleep; ``on_ready(endpoint)`` is
    called once the connection is open (tests read the bound port from it).
    """
    conn = open_connection(url, signing_key=config.signing_key)
    try:
        ep = make_endpoint(conn, scenario, t0_s=clock(), config=config, mass_scale=mass_scale, wind=wind)
        if on_ready is not None:
            on_ready(ep)
        next_t = clock()
        while not should_stop():
            ep.poll(clock())
            next_t += period_s
            delay = next_t - clock()
            if delay > 0:
                sleep(delay)
            else:
                next_t = clock()
        return ep
    finally:
        conn.close()


def run_cli_vehicle(url: str, scenario=None, *, flavour: str = "px4", mass_scale: float = 1.0,
                    wind_mps=(0.0, 0.0, 0.0), should_stop=lambda: False, on_ready=None) -> SimVehicleEndpoint:
    """What ``land sim-vehicle`` runs: the software vehicle on ``url`` until Ctrl-C or ``should_stop()``."""
    return run_sim_vehicle(url, scenario, should_stop=should_stop, on_ready=on_ready, mass_scale=mass_scale,
                           wind=Wind(tuple(float(x) for x in wind_mps)), config=EndpointConfig(flavour=flavour))


def describe_run(ep: SimVehicleEndpoint, url: str) -> str:
    """One line for the operator: where the vehicle speaks, as what, where it stands."""
    p = ep.state.p_world_m
    kind = "PX4" if ep.px4 else "ArduPilot"
    return (f"software vehicle ({kind}, sysid {ep.cfg.system_id}) on {url}: mass {ep.params.mass_kg:.3f} kg, "
            f"on the ground at ENU ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m, mode {ep.mode_name()}; Ctrl-C to stop")
