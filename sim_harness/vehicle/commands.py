"""MAVLink commands of the scripted vehicle: COMMAND_LONG / COMMAND_INT decoded and passed to
its flight controller (modes, arming, gotos, speed) or its streams (`execute`, called under
the vehicle's lock, returns the MAV_RESULT), and position setpoints (`on_setpoint`, likewise).
They act on the vehicle's parts (`CommandTarget`), not on the vehicle itself: `protocol`
imports this module, never the other way round."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import mode_tables as modes
from .autopilot import ACCEPTED, DENIED, FlightController
from .spec import VehicleConfig
from .telemetry import MSG, Streams

UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FORCE_MAGIC = 21196.0


@dataclass(frozen=True)
class CommandTarget:
    """The parts of the vehicle a command acts on: its flight controller and config, its
    telemetry streams, the message ids to send once (`once`, added to) and a sender of the
    MESSAGE_INTERVAL reply (message id, interval us)."""

    fc: FlightController
    cfg: VehicleConfig
    streams: Streams
    once: set[int]
    send_interval: Callable[[int, int], None]


def execute(v: CommandTarget, cmd: int, m: Any, is_int: bool, t: float  # noqa: C901
            ) -> int:
    fc = v.fc
    p = [m.param1, m.param2, m.param3, m.param4]
    x, y, z = (m.x / 1e7, m.y / 1e7, m.z) if is_int else (m.param5, m.param6, m.param7)
    if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        result = fc.arm(p[0] > 0.5, p[1] == FORCE_MAGIC, t)
        if result == ACCEPTED and fc.armed:
            v.once.add(MSG.MAVLINK_MSG_ID_HOME_POSITION)
        return result
    if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
        return fc.takeoff(z, t)
    if cmd == mavlink.MAV_CMD_DO_SET_MODE:
        if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED
        name = modes.from_numbers(int(p[1]), int(p[2]), fc.px4)
        return DENIED if name is None else fc.set_mode(name, t)
    if cmd == mavlink.MAV_CMD_DO_REPOSITION:
        return _reposition(v, m, is_int, x, y, z, t)
    if cmd == mavlink.MAV_CMD_NAV_LAND:
        return fc.set_mode("LAND", t)
    if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return fc.set_mode("RTL", t)
    if cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
        return fc.loiter(t)
    if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
        return fc.change_speed(p[0], p[1], t)
    if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
        if int(p[0]) == MSG.MAVLINK_MSG_ID_HEARTBEAT:
            return ACCEPTED  # wall-clock paced, not adjustable
        return ACCEPTED if v.streams.set_interval(int(p[0]), p[1], t) else UNSUPPORTED
    if cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
        iv = v.streams.intervals.get(int(p[0]))
        v.send_interval(int(p[0]), int(iv * 1e6) if iv else -1)
        return ACCEPTED
    if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
        mid = int(p[0])
        if v.streams.can_stream(mid) or mid in (MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                   MSG.MAVLINK_MSG_ID_HEARTBEAT):
            v.once.add(mid)
            return ACCEPTED
        return UNSUPPORTED
    if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        v.once.add(MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        return ACCEPTED
    if cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
        v.once.add(MSG.MAVLINK_MSG_ID_HOME_POSITION)
        return ACCEPTED
    if cmd == mavlink.MAV_CMD_DO_SET_HOME:
        e, n = v.cfg.origin.to_local(x, y) if p[0] <= 0.5 else (0.0, 0.0)
        fc.set_home(p[0] > 0.5, e, n, z)
        v.once.add(MSG.MAVLINK_MSG_ID_HOME_POSITION)
        return ACCEPTED
    return UNSUPPORTED

def _reposition(v: CommandTarget, m: Any, is_int: bool, lat: float, lon: float, z: float,
                t: float) -> int:
    frame = m.frame if is_int else mavlink.MAV_FRAME_GLOBAL
    e = n = None
    if math.isfinite(lat) and math.isfinite(lon) and (lat != 0 or lon != 0):
        e, n = v.cfg.origin.to_local(lat, lon)
    up = None
    if math.isfinite(z):
        rel = frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        up = z if rel else z - v.cfg.home_alt_amsl_m
    change_mode = bool(int(m.param2) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
    return v.fc.reposition(e, n, up, float(m.param1), change_mode, float(m.param4), t)


def on_setpoint(fc: FlightController, cfg: VehicleConfig, m: Any, t: float) -> None:
    """SET_POSITION_TARGET_*: position (reported frame) to the flight controller, at vehicle
    time t (s); called under the vehicle's lock."""
    mask = int(m.type_mask)
    ignore_xy = mask & 0b11 == 0b11
    ignore_z = bool(mask & 0b100)
    yaw = math.nan if mask & 1024 else float(m.yaw)
    e = n = up = None
    if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
        if m.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return
        if not ignore_xy:
            e, n = fc.ekf_origin[0] + m.y, fc.ekf_origin[1] + m.x
        up = None if ignore_z else -float(m.z)
    else:
        if m.coordinate_frame not in (mavlink.MAV_FRAME_GLOBAL_INT,
                                      mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return
        if not ignore_xy:
            e, n = cfg.origin.to_local(m.lat_int / 1e7, m.lon_int / 1e7)
        if not ignore_z:
            up = (float(m.alt) if m.coordinate_frame ==
                  mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                  else float(m.alt) - cfg.home_alt_amsl_m)
    fc.setpoint(e, n, up, yaw, t)
