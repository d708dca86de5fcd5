"""Flight-mode tables of the two autopilots and what each mode makes the vehicle do.

Native names: PX4's short names (``HOLD`` is AUTO.LOITER, ``TAKEOFF`` AUTO.TAKEOFF, ...;
the dotted names are accepted as aliases) and ArduCopter's mode names. HEARTBEAT
``custom_mode``: PX4 ``main << 16 | sub << 24``; ArduCopter the mode number.
"""

from __future__ import annotations

# PX4 custom modes: name -> (main mode, sub mode).
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "READY": (4, 1),
    "TAKEOFF": (4, 2),
    "HOLD": (4, 3),
    "MISSION": (4, 4),
    "RTL": (4, 5),
    "LAND": (4, 6),
    "FOLLOW_TARGET": (4, 8),
    "PRECLAND": (4, 9),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
    "RATTITUDE": (8, 0),
}
PX4_ALIASES = {"AUTO.READY": "READY", "AUTO.TAKEOFF": "TAKEOFF", "AUTO.LOITER": "HOLD",
               "AUTO.MISSION": "MISSION", "AUTO.RTL": "RTL", "AUTO.LAND": "LAND",
               "AUTO.FOLLOW_TARGET": "FOLLOW_TARGET", "AUTO.PRECLAND": "PRECLAND"}
# ArduCopter custom modes: name -> number (ArduCopter/mode.h).
APM_MODES: dict[str, int] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15,
    "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20,
    "SMART_RTL": 21, "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24, "SYSTEMID": 25,
    "AUTOROTATE": 26, "AUTO_RTL": 27,
}

# What a mode does in the air (behaviour names used by the flight controller):
#   hold   brake at the leg deceleration and hold the stopping point (sticks centred)
#   brake  the same at BRAKE's deceleration
#   drift  level attitude, altitude held: the wind carries the vehicle
#   guided hold until told where to go (goto / setpoints)
#   land / rtl / takeoff
_PX4_BEHAVIOUR = {
    "MANUAL": "drift", "ALTCTL": "drift", "STABILIZED": "drift", "ACRO": "drift",
    "RATTITUDE": "drift", "POSCTL": "hold", "HOLD": "hold", "READY": "hold",
    "MISSION": "hold", "FOLLOW_TARGET": "hold", "OFFBOARD": "guided", "TAKEOFF": "takeoff",
    "LAND": "land", "PRECLAND": "land", "RTL": "rtl",
}
_APM_BEHAVIOUR = {
    "STABILIZE": "drift", "ACRO": "drift", "ALT_HOLD": "drift", "DRIFT": "drift",
    "SPORT": "drift", "FLIP": "drift", "AUTOTUNE": "hold", "THROW": "hold",
    "GUIDED_NOGPS": "drift", "SYSTEMID": "drift", "AUTOROTATE": "drift",
    "GUIDED": "guided", "AUTO": "hold", "LOITER": "hold", "POSHOLD": "hold",
    "CIRCLE": "hold", "FLOWHOLD": "hold", "FOLLOW": "hold", "ZIGZAG": "hold",
    "AVOID_ADSB": "hold", "BRAKE": "brake", "LAND": "land", "RTL": "rtl",
    "SMART_RTL": "rtl", "AUTO_RTL": "rtl",
}
# Modes that need a pilot's transmitter (PX4 refuses them from a ground station without one).
PX4_MANUAL = {"MANUAL", "ALTCTL", "POSCTL", "STABILIZED", "ACRO", "RATTITUDE"}
# Modes that need a mission (none is ever uploaded to the scripted vehicle).
NEEDS_MISSION = {"MISSION", "AUTO"}


def canonical(name: str, px4: bool) -> str | None:
    """The native name for a (possibly aliased) mode name, or None if unknown."""
    name = name.upper()
    if px4:
        name = PX4_ALIASES.get(name, name)
        return name if name in PX4_MODES else None
    return name if name in APM_MODES else None


def behaviour(name: str, px4: bool) -> str:
    return (_PX4_BEHAVIOUR if px4 else _APM_BEHAVIOUR)[name]


def custom_mode(name: str, px4: bool) -> int:
    """HEARTBEAT custom_mode of a native mode name."""
    if px4:
        main, sub = PX4_MODES[name]
        return (main << 16) | (sub << 24)
    return APM_MODES[name]


def from_numbers(custom_main: int, custom_sub: int, px4: bool) -> str | None:
    """The mode DO_SET_MODE (param2 = main or number, param3 = sub) asks for, or None."""
    if px4:
        if custom_main == 4 and custom_sub == 0:
            custom_sub = 3  # AUTO without a sub mode: PX4 picks LOITER
        for k, v in PX4_MODES.items():
            if v == (custom_main, custom_sub):
                return k
        return None
    for k, v in APM_MODES.items():
        if v == custom_main:
            return k
    return None


def from_custom_mode(custom: int, px4: bool) -> str | None:
    """Inverse of custom_mode (HEARTBEAT or SET_MODE custom_mode)."""
    if px4:
        return from_numbers((custom >> 16) & 0xFF, (custom >> 24) & 0xFF, True)
    return from_numbers(custom, 0, False)
