"""Telemetry of the scripted vehicle: which messages stream at what rate, and how each one
is built from the flight controller's truth (reported position, attitude estimate, battery).
"""

from __future__ import annotations

import logging
import math
import random
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .autopilot import FlightController
from .spec import VehicleConfig

log = logging.getLogger(__name__)
MSG = mavlink

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
# Streams this vehicle can produce (message id -> name, for logs).
STREAMABLE = {
    MSG.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
    MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    MSG.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    MSG.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION",
    MSG.MAVLINK_MSG_ID_BATTERY_STATUS: "BATTERY_STATUS",
    MSG.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    MSG.MAVLINK_MSG_ID_SYSTEM_TIME: "SYSTEM_TIME",
    MSG.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
    MSG.MAVLINK_MSG_ID_WIND: "WIND",  # ArduPilot only
}
# Default rates (Hz of vehicle time), used by PX4 from boot and by "interval 0" requests.
DEFAULT_RATES_HZ = {
    MSG.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 5.0,
    MSG.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    MSG.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    MSG.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    MSG.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    MSG.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    MSG.MAVLINK_MSG_ID_VFR_HUD: 2.0,
    MSG.MAVLINK_MSG_ID_WIND: 2.0,
}
# ArduPilot REQUEST_DATA_STREAM groups.
APM_STREAM_GROUPS = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: [
        MSG.MAVLINK_MSG_ID_SYS_STATUS,
        MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        MSG.MAVLINK_MSG_ID_GPS_RAW_INT,
    ],
    mavlink.MAV_DATA_STREAM_POSITION: [
        MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ],
    mavlink.MAV_DATA_STREAM_EXTRA1: [MSG.MAVLINK_MSG_ID_ATTITUDE],
    mavlink.MAV_DATA_STREAM_EXTRA2: [MSG.MAVLINK_MSG_ID_VFR_HUD],
    mavlink.MAV_DATA_STREAM_EXTRA3: [
        MSG.MAVLINK_MSG_ID_WIND,
        MSG.MAVLINK_MSG_ID_BATTERY_STATUS,
        MSG.MAVLINK_MSG_ID_SYSTEM_TIME,
    ],
}


def tb_ms(t: float) -> int:
    return int(t * 1000.0) & 0xFFFFFFFF


class Streams:
    """Stream intervals (vehicle s) and their schedule. PX4 streams from boot; ArduPilot
    only what was requested (SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM)."""

    def __init__(self, px4: bool, speedup: float, max_wall_hz: float) -> None:
        self.px4 = px4
        self.intervals: dict[int, float] = {}
        if px4:
            self.intervals = {mid: 1.0 / hz for mid, hz in DEFAULT_RATES_HZ.items()
                              if mid != MSG.MAVLINK_MSG_ID_WIND}
        self.next_due: dict[int, float] = {}
        self.floor_s = speedup / max_wall_hz
        self._capped: set[int] = set()

    def can_stream(self, mid: int) -> bool:
        return mid in STREAMABLE and (mid != MSG.MAVLINK_MSG_ID_WIND or not self.px4)

    def set_interval(self, mid: int, interval_us: float, t: float) -> bool:
        """SET_MESSAGE_INTERVAL: < 0 stop, 0 default rate, else that interval. False: unknown."""
        if not self.can_stream(mid):
            return False
        if interval_us < 0:
            self.intervals.pop(mid, None)
        elif interval_us == 0:
            self.intervals[mid] = 1.0 / DEFAULT_RATES_HZ[mid]
        else:
            self.intervals[mid] = interval_us / 1e6
        self.next_due[mid] = t
        return True

    def request_group(self, group: int, rate_hz: float, start: bool, t: float) -> None:
        groups = list(APM_STREAM_GROUPS) if group == mavlink.MAV_DATA_STREAM_ALL else [group]
        for g in groups:
            for mid in APM_STREAM_GROUPS.get(g, []):
                if start and rate_hz > 0:
                    self.intervals[mid] = 1.0 / rate_hz
                    self.next_due[mid] = t
                else:
                    self.intervals.pop(mid, None)

    def due(self, t: float) -> list[int]:
        """Message ids due at t; each is rescheduled (no bursts when behind)."""
        out = []
        for mid, iv in self.intervals.items():
            nxt = self.next_due.get(mid, t)
            if t < nxt:
                continue
            ivx = max(iv, self.floor_s)
            if ivx > iv and mid not in self._capped:
                self._capped.add(mid)
                log.warning("%s capped at %.0f Hz wall (%.1f Hz vehicle time)",
                            STREAMABLE[mid], 1.0 / self.floor_s, 1.0 / ivx)
            nxt += ivx
            if nxt < t - ivx:
                nxt = t + ivx
            self.next_due[mid] = nxt
            out.append(mid)
        return out


class MessageBuilder:
    """Builds one telemetry message from the flight controller's state (call under its lock).
    """

    def __init__(self, cfg: VehicleConfig, fc: FlightController, t0_unix: float) -> None:
        self.cfg = cfg
        self.fc = fc
        self.origin = cfg.origin
        self.t0_unix = t0_unix
        self.rng = random.Random(cfg.seed)

    def attitude(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) rad as the AHRS reports it: truth + roll bias + seeded noise."""
        c, q = self.cfg, self.fc.quad
        roll, pitch = q.roll_pitch() if not self.fc.landed else (0.0, 0.0)
        sd = math.radians(c.attitude_noise_deg)
        roll += math.radians(c.roll_bias_deg) + self.rng.gauss(0.0, sd)
        pitch += self.rng.gauss(0.0, sd)
        return roll, pitch, q.yaw

    def build(self, tx: Any, mid: int, t: float) -> Any:  # noqa: C901 - a flat dispatch
        c, fc, q = self.cfg, self.fc, self.fc.quad
        tb = tb_ms(t)
        if mid == MSG.MAVLINK_MSG_ID_SYS_STATUS:
            mv, ca = self._electrics()
            return tx.sys_status_encode(SENSORS, SENSORS, SENSORS, 300, mv, ca,
                                        int(round(fc.battery.remaining_pct)), 0, 0, 0, 0, 0, 0)
        if mid == MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return tx.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                fc.landed_state())
        if mid in (MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MSG.MAVLINK_MSG_ID_GPS_RAW_INT):
            e, n = fc.reported_en(t)
            lat, lon = self.origin.to_wgs84(e, n)
            amsl = c.home_alt_amsl_m + q.u
            if mid == MSG.MAVLINK_MSG_ID_GPS_RAW_INT:
                cog = math.degrees(math.atan2(q.ve, q.vn)) % 360.0
                return tx.gps_raw_int_encode(int(t * 1e6), 3, int(round(lat * 1e7)),
                                             int(round(lon * 1e7)), int(amsl * 1000), 80, 120,
                                             int(q.ground_speed() * 100), int(cog * 100), 12)
            hdg = int(math.degrees(q.yaw) % 360.0 * 100) % 36000
            rel = q.u - (fc.home[2] - c.home_alt_amsl_m)
            return tx.global_position_int_encode(
                tb, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(amsl * 1000)),
                int(round(rel * 1000)), int(round(q.vn * 100)), int(round(q.ve * 100)),
                int(round(-q.vu * 100)), hdg)
        if mid == MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            e, n = fc.reported_en(t)
            return tx.local_position_ned_encode(tb, n - fc.ekf_origin[1], e - fc.ekf_origin[0],
                                                -q.u, q.vn, q.ve, -q.vu)
        if mid == MSG.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = self.attitude()
            return tx.attitude_encode(tb, roll, pitch, yaw, 0.0, 0.0, 0.0)
        if mid == MSG.MAVLINK_MSG_ID_HOME_POSITION:
            he, hn, halt = fc.home
            lat, lon = self.origin.to_wgs84(he, hn)
            return tx.home_position_encode(
                int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(halt * 1000)),
                hn - fc.ekf_origin[1], he - fc.ekf_origin[0], -(halt - c.home_alt_amsl_m),
                [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(t * 1e6))
        if mid == MSG.MAVLINK_MSG_ID_BATTERY_STATUS:
            mv, ca = self._electrics()
            cells = [int(mv / c.battery.cells)] * c.battery.cells + [65535] * (10 - c.battery.cells)
            return tx.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL,
                                            mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells, ca,
                                            int(fc.battery.used_mah), -1,
                                            int(round(fc.battery.remaining_pct)))
        if mid == MSG.MAVLINK_MSG_ID_SYSTEM_TIME:
            return tx.system_time_encode(int((self.t0_unix + t) * 1e6), tb)
        if mid == MSG.MAVLINK_MSG_ID_VFR_HUD:
            gs = q.ground_speed()
            throttle = int(min(100, 50 * math.cos(q.tilt_rad()) ** -1.5)) if fc.armed else 0
            return tx.vfr_hud_encode(gs, gs, int(math.degrees(q.yaw) % 360), throttle,
                                     c.home_alt_amsl_m + q.u, q.vu)
        if mid == MSG.MAVLINK_MSG_ID_WIND:  # no drag fusion: ArduCopter's estimate is 0
            we, wn = fc.wind if c.wind_estimate else (0.0, 0.0)
            direction = math.degrees(math.atan2(-we, -wn)) % 360.0  # where it comes FROM
            return tx.wind_encode(direction, math.hypot(we, wn), 0.0)
        if mid == MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.autopilot_version(tx)
        return None

    def autopilot_version(self, tx: Any) -> Any:
        cap = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
               | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
               | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
               | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
               | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
               | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        if self.fc.px4:
            cap |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            ver = (1 << 24) | (15 << 16) | (2 << 8) | 255
        else:
            cap |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            ver = (4 << 24) | (7 << 16) | (0 << 8) | 255
        return tx.autopilot_version_encode(cap, ver, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                           0, 0, self.cfg.system_id, [0] * 18)

    def _electrics(self) -> tuple[int, int]:
        """(pack millivolts, centiamps)."""
        b = self.fc.battery
        return int(b.voltage_v() * 1000), int(b.current_a * 100)
