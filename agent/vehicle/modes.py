"""Flight modes from the autopilot's own HEARTBEAT, and which of them the agent owns.

MAVSDK's FlightMode enum folds distinct autopilot modes together (ArduCopter LOITER and
FLOWHOLD are both `HOLD`; PX4's AUTO.LOITER is `HOLD` whether the agent's reposition or the
pilot put it there), so ownership is decided here from the raw `custom_mode`:

- ArduCopter: `custom_mode` is the mode number (4 GUIDED, 5 LOITER, ...).
- PX4: `custom_mode = main << 16 | sub << 24` (main 3 POSCTL, 4 AUTO with sub 3 LOITER, 6
  OFFBOARD, ...).

The agent's search mode is the one mode only it can be in: GUIDED on ArduCopter, OFFBOARD on
PX4 (position setpoints the agent streams). Any other mode while the agent searches is the
pilot's or the autopilot's, and ends the agent's control.
"""

from __future__ import annotations

from dataclasses import dataclass

# MAV_AUTOPILOT
AUTOPILOT_GENERIC = 0
AUTOPILOT_ARDUPILOTMEGA = 3
AUTOPILOT_PX4 = 12

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

ARDUCOPTER_MODES: dict[int, str] = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE",
    16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS",
    21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID",
    26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE",
}

PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
            8: "RATTITUDE"}
PX4_AUTO_SUB = {1: "AUTO.READY", 2: "AUTO.TAKEOFF", 3: "AUTO.LOITER", 4: "AUTO.MISSION",
                5: "AUTO.RTL", 6: "AUTO.LAND", 8: "AUTO.FOLLOW_TARGET", 9: "AUTO.PRECLAND",
                10: "AUTO.VTOL_TAKEOFF"}


@dataclass(frozen=True)
class Mode:
    """One HEARTBEAT's mode. `autopilot`: "ARDUPILOT", "PX4" or "OTHER"; `name` as above
    (e.g. "GUIDED", "LOITER", "OFFBOARD", "AUTO.LOITER"), or "CUSTOM(n)" when unknown."""

    autopilot: str
    base_mode: int
    custom_mode: int
    name: str


def autopilot_name(autopilot_type: int) -> str:
    if autopilot_type == AUTOPILOT_ARDUPILOTMEGA:
        return "ARDUPILOT"
    if autopilot_type == AUTOPILOT_PX4:
        return "PX4"
    return "OTHER"


def decode(autopilot_type: int, base_mode: int, custom_mode: int) -> Mode:
    """The mode a HEARTBEAT reports (its `autopilot`, `base_mode`, `custom_mode` fields)."""
    ap = autopilot_name(autopilot_type)
    custom_mode = int(custom_mode) & 0xFFFFFFFF
    if ap == "ARDUPILOT":
        name = ARDUCOPTER_MODES.get(custom_mode, f"CUSTOM({custom_mode})")
    elif ap == "PX4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main == 4:
            name = PX4_AUTO_SUB.get(sub, f"AUTO.CUSTOM({sub})")
        else:
            name = PX4_MAIN.get(main, f"CUSTOM({custom_mode})")
    else:
        name = f"CUSTOM({custom_mode})"
    return Mode(ap, int(base_mode), custom_mode, name)


# The modes each agent command leads to, per autopilot. The search mode is the one the
# vehicle is in while the agent flies it; takeoff passes through the autopilot's own modes.
_AFTER: dict[str, dict[str, frozenset[str]]] = {
    "ARDUPILOT": {
        "arm": frozenset({"GUIDED"}),
        "takeoff": frozenset({"GUIDED"}),
        "search": frozenset({"GUIDED"}),
        "hold": frozenset({"BRAKE"}),
        "land": frozenset({"LAND"}),
        "rtl": frozenset({"RTL", "LAND"}),
    },
    "PX4": {
        "arm": frozenset({"AUTO.LOITER", "AUTO.READY", "AUTO.TAKEOFF"}),
        "takeoff": frozenset({"AUTO.TAKEOFF", "AUTO.LOITER"}),
        "search": frozenset({"OFFBOARD"}),
        "hold": frozenset({"AUTO.LOITER"}),
        "land": frozenset({"AUTO.LAND"}),
        "rtl": frozenset({"AUTO.RTL", "AUTO.LAND"}),
    },
}


def modes_after(autopilot: str, command: str) -> frozenset[str]:
    """Mode names the vehicle may report once `command` ("arm", "takeoff", "search" (a goto
    or the agent's own hold), "hold", "land", "rtl") took effect. Empty for an autopilot
    whose modes are unknown: then ownership cannot be decided from the raw mode."""
    return _AFTER.get(autopilot, {}).get(command, frozenset())


def search_mode(autopilot: str) -> str | None:
    """The one mode only the agent puts the vehicle in while it searches."""
    return {"ARDUPILOT": "GUIDED", "PX4": "OFFBOARD"}.get(autopilot)
