"""Flight-mode numbers and names of PX4 and ArduCopter, from pymavlink's own tables.

PX4 puts its main mode in HEARTBEAT.custom_mode bits 16-23 and, for AUTO, the sub mode in bits
24-31 (px4_custom_mode.h); pymavlink names both as ``PX4_CUSTOM_MAIN_MODE_*`` and
``PX4_CUSTOM_SUB_MODE_AUTO_*``. Names are PX4's (``AUTO.LOITER``, as its commander prints them).
ArduCopter's custom modes are pymavlink's ``mode_mapping_acm``. The ground station's link and the
software vehicle read the same tables.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")   # before pymavlink is imported anywhere: MAVLink 2 framing
from pymavlink import mavutil  # noqa: E402

_MAIN_PREFIX, _SUB_PREFIX = "PX4_CUSTOM_MAIN_MODE_", "PX4_CUSTOM_SUB_MODE_AUTO_"

# name -> number
PX4_MAIN: dict[str, int] = {k[len(_MAIN_PREFIX):]: int(v) for k, v in vars(mavutil).items()
                            if k.startswith(_MAIN_PREFIX)}
PX4_AUTO_SUB: dict[str, int] = {k[len(_SUB_PREFIX):]: int(v) for k, v in vars(mavutil).items()
                                if k.startswith(_SUB_PREFIX)}
# px4_custom_mode.h modes newer than pymavlink's tables (a vehicle in flight termination must say so)
PX4_MAIN.update({k: v for k, v in {"SIMPLE": 9, "TERMINATION": 10}.items() if k not in PX4_MAIN})
PX4_AUTO_SUB.update({k: v for k, v in {"PRECLAND": 9, "VTOL_TAKEOFF": 10}.items() if k not in PX4_AUTO_SUB})
APM_COPTER: dict[str, int] = {name: int(num) for num, name in mavutil.mode_mapping_acm.items()}

_PX4_MAIN_NAMES = {v: k for k, v in PX4_MAIN.items()}
_PX4_SUB_NAMES = {v: k for k, v in PX4_AUTO_SUB.items()}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 main mode and (AUTO) sub mode."""
    return (int(main) << 16) | (int(sub) << 24)


def px4_mode_name(custom_mode: int) -> str:
    """PX4's mode name from HEARTBEAT.custom_mode, e.g. ``OFFBOARD``, ``AUTO.LAND``; numbers
    pymavlink does not name read ``MAIN9``, ``AUTO.SUB9``."""
    main = (int(custom_mode) >> 16) & 0xFF
    sub = (int(custom_mode) >> 24) & 0xFF
    name = _PX4_MAIN_NAMES.get(main, f"MAIN{main}")
    if main == PX4_MAIN["AUTO"]:
        name += "." + _PX4_SUB_NAMES.get(sub, f"SUB{sub}")
    return name


def apm_mode_name(custom_mode: int) -> str:
    """ArduCopter's mode name from HEARTBEAT.custom_mode, e.g. ``GUIDED_NOGPS``."""
    return mavutil.mode_mapping_acm.get(int(custom_mode), f"MODE{int(custom_mode)}")
