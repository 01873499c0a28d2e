"""The topic layout of a run's MCAP file: the contract between everyone who logs and `land review`.

Every run folder ``logs/<YYYYmmdd>-<HHMMSS>-<name>/`` holds

* ``run.mcap``      -- the topics below; schema encoding ``jsonschema``, message encoding ``json``.
  Each MCAP message carries ``publish_time`` = the producer's monotonic clock (ns, the clock the
  loops run on) and ``log_time`` = that instant on the wall clock (ns since the Unix epoch, mapped
  once per file from one (monotonic, wall) pair so it is monotonic too; Foxglove shows it).
  The pair is in the MCAP metadata record ``recorder`` and in ``summary.json``.
* ``mavlink.tlog``  -- both directions of the MAVLink link, MAVProxy/QGC format: per packet an
  8-byte big-endian uint64 of microseconds since the Unix epoch, then the raw MAVLink bytes.
* ``can.log``       -- CAN traffic in candump ``-L`` format (python-can's CanutilsLogWriter).
* the scenario and configs as run (``scenario.toml``, ``rig.toml``, ...) and ``summary.json``.

World frame ENU (z up), body frame FLU; project quaternions are scalar-first (w, x, y, z).
Foxglove's own schemas spell quaternions as fields x, y, z, w: the recorder converts at that edge.

Topics and their keys (a producer may add keys; these keep their meaning):

``/vehicle/pose``, ``/deck/pose`` -- ``foxglove.PoseInFrame`` (use ``Recorder.log_pose``): the
    vehicle body (FLU) and the deck in the world (ENU), from mocap or the simulator. ``land fly``
    logs each body's pose as its mocap frame gave it, once per frame it read, at the frame's
    exposure instant (``publish_time``). Each pose is also published on ``/tf`` as a
    ``foxglove.FrameTransform`` (parent ``world``, child ``vehicle``
    or ``deck``) so Foxglove's 3-D panel shows them.

``/plan`` -- ``landing.Plan``, one message per plan the flight accepts (the first and every replan):
    ``t0_mono_ns`` (int, the monotonic instant of the plan's t_s = 0), ``t_f_s``, ``solve_time_s``,
    ``status`` ("solved" or a reason), ``t_s`` (N,), ``position_m`` (N, 3), ``velocity_mps`` (N, 3),
    ``acceleration_mps2`` (N, 3), ``euler_rad`` (N, 3), ``body_rate_radps`` (N, 3),
    ``thrust_n`` (N,), ``torque_nm`` (N, 3); optional ``bounds`` = {``thrust_n``: [min, max],
    ``body_rate_limit_radps``: [3] or null, ``euler_limit_rad``: [3]}; optional ``plan_id`` (the
    request id the ``plan_request``, ``replan`` and ``handover`` events name). Build it with
    :func:`plan_record`.

``/setpoint`` -- ``landing.Setpoint``, one per setpoint sent (100 Hz): ``q_enu_flu`` [w, x, y, z],
    ``body_rate_radps`` [p, q, r] (FLU), ``thrust_norm`` (0..1), ``thrust_n``, ``t_sched_ns`` (the
    deadline the loop aimed at, monotonic), ``t_sent_ns`` (when it went out, monotonic); optional
    ``failsafe`` (bool: the loop was commanding its failsafe, not the plan).

``/controller`` -- ``landing.Controller``, per loop step: ``position_error_m`` [3],
    ``velocity_error_mps`` [3] (reference minus measured, world), ``adaptive_accel_mps2`` [3] (the
    MRAC's share of the command), ``model_error_m`` [3] (the MRAC reference model's position less the
    vehicle's, what the gains adapt on; null while the model is not running) and ``phase``.

``/mocap/quality`` -- ``landing.MocapQuality``, per mocap frame and body: ``body`` ("vehicle" or
    "deck"), ``tracking_valid`` (bool), ``mean_error_m`` (marker residual), ``frame_number`` (int),
    ``latency_ms``.

``/rig/commanded``, ``/rig/measured`` -- ``landing.RigPose``: ``heave_m``, ``roll_rad``, ``pitch_rad``.
``/rig/drive`` -- ``landing.RigDrive``: ``node_id`` (int), ``name`` (the drive's axis, e.g. "heave"),
    ``state`` (CiA 402 state name), ``position`` (drive units or SI as the rig documents), ``fault``
    (bool or the fault text).

``/events`` -- ``landing.Event`` (use ``Recorder.event``): ``kind``, ``text`` and free fields.
    Each event is mirrored on ``/log`` as a ``foxglove.Log``. The kinds review understands:

    * ``outcome``   -- text ``"landed"`` or ``"aborted: <reason>"`` (the last one counts).
    * ``touchdown`` -- when touchdown was detected; optional fields ``position_error_m``,
      ``relative_velocity_mps``, ``attitude_error_deg`` (computed by the detector; otherwise
      review computes them from ``/vehicle/pose`` and ``/deck/pose`` at the event's time).
    * ``failsafe``  -- a failsafe action was taken (text: what and why; optional ``action``, ``cause``).
    * ``replan``    -- a replan was requested or finished (optional ``solve_time_s``, ``status``,
      ``deck_clearance``: the plan keeps the approach's rotor clearance).
    * ``start``     -- the flight (or rig move) started executing; anything else is informational.
"""

from __future__ import annotations

import json

import numpy as np

VEHICLE_POSE = "/vehicle/pose"
DECK_POSE = "/deck/pose"
TF = "/tf"
PLAN = "/plan"
SETPOINT = "/setpoint"
CONTROLLER = "/controller"
MOCAP_QUALITY = "/mocap/quality"
RIG_COMMANDED = "/rig/commanded"
RIG_MEASURED = "/rig/measured"
RIG_DRIVE = "/rig/drive"
EVENTS = "/events"
LOG = "/log"

MCAP_FILE = "run.mcap"
TLOG_FILE = "mavlink.tlog"
CAN_FILE = "can.log"
SUMMARY_FILE = "summary.json"

EVENT_OUTCOME = "outcome"
EVENT_TOUCHDOWN = "touchdown"
PHASE_LANDING = "execute"   # /controller's phase while the landing's plan is flown (gcs.flight)
EVENT_FAILSAFE = "failsafe"
EVENT_REPLAN = "replan"
EVENT_START = "start"
EVENT_PHASE = "phase"

# ---------------------------------------------------------------- JSON schemas

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}


def _vec(n: int | None = None) -> dict:
    s = {"type": "array", "items": _NUM}
    if n is not None:
        s["minItems"] = s["maxItems"] = n
    return s


def _mat(cols: int) -> dict:
    return {"type": "array", "items": _vec(cols)}


def _xyz(title: str) -> dict:
    return {"type": "object", "title": title,
            "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}


_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_QUAT = {"type": "object", "title": "foxglove.Quaternion",
         "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_POSE = {"type": "object", "title": "foxglove.Pose",
         "properties": {"position": _xyz("foxglove.Vector3"), "orientation": _QUAT}}

# Field layout of Foxglove's published schemas (foxglove/schemas), JSON-schema flavour.
FOXGLOVE_SCHEMAS: dict[str, dict] = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": _STR, "pose": _POSE}},
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform", "description": "A transform between two reference frames in 3D space",
        "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": _STR, "child_frame_id": _STR,
                       "translation": _xyz("foxglove.Vector3"), "rotation": _QUAT}},
    "foxglove.Log": {
        "title": "foxglove.Log", "description": "A log message", "type": "object",
        "properties": {"timestamp": _TIME,
                       "level": {"title": "foxglove.LogLevel", "description": "Log level",
                                 "oneOf": [{"title": n, "const": i} for i, n in enumerate(
                                     ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))]},
                       "message": _STR, "name": _STR, "file": _STR, "line": {"type": "integer", "minimum": 0}}},
}

LOG_LEVEL_INFO = 2
LOG_LEVEL_WARNING = 3
LOG_LEVEL_ERROR = 4


def _obj(title: str, props: dict, required: tuple[str, ...] = ()) -> dict:
    # closed: a field the writer adds without declaring it is caught by validation (a drifted schema)
    return {"title": title, "type": "object", "properties": props, "required": list(required),
            "additionalProperties": False}


PROJECT_SCHEMAS: dict[str, dict] = {
    "landing.Plan": _obj("landing.Plan", {
        "t0_mono_ns": _INT, "t_f_s": _NUM, "solve_time_s": _NUM, "status": _STR,
        "t_s": _vec(), "position_m": _mat(3), "velocity_mps": _mat(3), "acceleration_mps2": _mat(3),
        "euler_rad": _mat(3), "body_rate_radps": _mat(3), "thrust_n": _vec(), "torque_nm": _mat(3),
        "bounds": {"type": "object"}, "plan_id": _INT}, ("t0_mono_ns", "t_s", "position_m")),
    "landing.Setpoint": _obj("landing.Setpoint", {
        "q_enu_flu": _vec(4), "body_rate_radps": _vec(3), "thrust_norm": _NUM, "thrust_n": _NUM,
        "t_sched_ns": _INT, "t_sent_ns": _INT, "failsafe": _BOOL},
        ("t_sent_ns",)),
    "landing.Controller": _obj("landing.Controller", {
        "position_error_m": _vec(3), "velocity_error_mps": _vec(3), "adaptive_accel_mps2": _vec(3),
        "model_error_m": {"oneOf": [_vec(3), {"type": "null"}]}, "phase": _STR},
        ("position_error_m", "velocity_error_mps")),
    "landing.MocapQuality": _obj("landing.MocapQuality", {
        "body": _STR, "tracking_valid": _BOOL, "mean_error_m": _NUM, "frame_number": _INT, "latency_ms": _NUM}),
    "landing.RigPose": _obj("landing.RigPose", {"heave_m": _NUM, "roll_rad": _NUM, "pitch_rad": _NUM},
                            ("heave_m", "roll_rad", "pitch_rad")),
    "landing.RigDrive": _obj("landing.RigDrive", {
        "node_id": _INT, "name": _STR, "state": _STR, "position": _NUM, "fault": {}}, ("node_id",)),
    # open: each kind of event carries its own fields beside these two
    "landing.Event": {**_obj("landing.Event", {"kind": _STR, "text": _STR}, ("kind", "text")),
                      "additionalProperties": True},
    "landing.Record": _obj("landing.Record", {}),  # any other topic: a free JSON object
}

TOPIC_SCHEMA: dict[str, str] = {
    VEHICLE_POSE: "foxglove.PoseInFrame",
    DECK_POSE: "foxglove.PoseInFrame",
    TF: "foxglove.FrameTransform",
    LOG: "foxglove.Log",
    PLAN: "landing.Plan",
    SETPOINT: "landing.Setpoint",
    CONTROLLER: "landing.Controller",
    MOCAP_QUALITY: "landing.MocapQuality",
    RIG_COMMANDED: "landing.RigPose",
    RIG_MEASURED: "landing.RigPose",
    RIG_DRIVE: "landing.RigDrive",
    EVENTS: "landing.Event",
}


def schema_for_topic(topic: str) -> tuple[str, bytes]:
    """(schema name, JSON-schema bytes) the recorder registers for a topic."""
    name = TOPIC_SCHEMA.get(topic, "landing.Record")
    body = FOXGLOVE_SCHEMAS.get(name) or PROJECT_SCHEMAS[name]
    return name, json.dumps(body, separators=(",", ":")).encode()


def frame_child_of(topic: str) -> str:
    """The /tf child frame a pose topic publishes: ``/vehicle/pose`` -> ``vehicle``."""
    parts = [p for p in topic.split("/") if p]
    return parts[0] if parts else "body"


def plan_record(traj, t0_mono_ns: int, *, solve_time_s: float | None = None, status: str = "solved",
                bounds: dict | None = None, plan_id: int | None = None) -> dict:
    """The ``/plan`` message of a :class:`planner.trajectory.Trajectory` that starts at ``t0_mono_ns``."""
    rec = {
        "t0_mono_ns": int(t0_mono_ns), "t_f_s": float(traj.t_f_s),
        "solve_time_s": None if solve_time_s is None else float(solve_time_s), "status": status,
        "t_s": np.asarray(traj.t_s, float).tolist(),
        "position_m": np.asarray(traj.position_m, float).tolist(),
        "velocity_mps": np.asarray(traj.velocity_mps, float).tolist(),
        "acceleration_mps2": np.asarray(traj.acceleration_mps2, float).tolist(),
        "euler_rad": np.asarray(traj.euler_rad, float).tolist(),
        "body_rate_radps": np.asarray(traj.body_rate_radps, float).tolist(),
        "thrust_n": np.asarray(traj.thrust_n, float).tolist(),
        "torque_nm": np.asarray(traj.torque_nm, float).tolist(),
    }
    if bounds is not None:
        rec["bounds"] = bounds
    if plan_id is not None:
        rec["plan_id"] = int(plan_id)
    return rec


def vehicle_bounds(vehicle) -> dict:
    """The ``bounds`` of a plan record from a :class:`planner.scenario.Vehicle`."""
    return {"thrust_n": [vehicle.thrust_min_n, vehicle.thrust_max_n],
            "body_rate_limit_radps": None if vehicle.body_rate_limit_radps is None else list(vehicle.body_rate_limit_radps),
            "euler_limit_rad": list(vehicle.euler_limit_rad)}
