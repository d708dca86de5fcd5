"""A pilot (or ground-station operator) on its own MAVLink connection: watches the vehicle
and, at a chosen moment, switches its flight mode, as a person taking over would.

The switch is MAV_CMD_DO_SET_MODE with ArduCopter's custom mode (repeated until the
HEARTBEAT shows it); for a mode that flies on the sticks (LOITER, POSHOLD, ALT_HOLD...) the
pilot first centres them with RC_CHANNELS_OVERRIDE (SITL's own RC has the throttle at the
bottom, which in those modes means "descend"). ArduPilot takes RC overrides only from its
ground station's system id (MAV_GCS_SYSID/SYSID_MYGCS, 255 by default): `sysid` 255.

The pilot is also the run's independent observer: every HEARTBEAT of the autopilot, the
position and ground velocity (GLOBAL_POSITION_INT), STATUSTEXT, all on the vehicle clock
(time_boot_ms / 1000, s).
"""

from __future__ import annotations

import math
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402 - MAVLINK20 must be set before the import

from .ardupilot import (  # noqa: E402
    COPTER_MODES,
    EKF_ATTITUDE,
    EKF_POS_HORIZ_ABS,
    EKF_VELOCITY_HORIZ,
    PREARM_CHECK_BIT,
    RC_MODES,
    copter_mode_name,
)

CMD_SET_MESSAGE_INTERVAL = 511
CMD_DO_SET_MODE = 176
ARMED_FLAG = 128  # MAV_MODE_FLAG_SAFETY_ARMED
RC_IGNORE = 65535  # RC_CHANNELS_OVERRIDE: leave this channel alone


@dataclass
class View:
    """What the pilot sees now. Local frame: metres east/north of the first position."""

    t_s: float = 0.0
    mode: str | None = None
    armed: bool = False
    east_m: float = 0.0
    north_m: float = 0.0
    rel_alt_m: float = 0.0
    speed_mps: float = 0.0
    legs: int = 0  # horizontal legs flown so far (the current one included)
    leg_start: tuple[float, float] | None = None


Trigger = Callable[[View], bool]


def mid_leg(n: int, after_m: float = 8.0) -> Trigger:
    """Fires in the nth horizontal leg (1-based), once the vehicle is `after_m` metres from
    where that leg started: mid-flight at cruise speed."""
    def fire(v: View) -> bool:
        if v.legs < n or v.leg_start is None or v.mode is None:
            return False
        return math.hypot(v.east_m - v.leg_start[0], v.north_m - v.leg_start[1]) >= after_m
    return fire


def at_vehicle_time(t_s: float) -> Trigger:
    """Fires once the vehicle clock reads t_s (airborne or not)."""
    return lambda v: v.t_s >= t_s


@dataclass
class SwitchRecord:
    mode: str
    custom_mode: int
    t_trigger_s: float | None = None  # vehicle clock
    t_seen_s: float | None = None  # first HEARTBEAT in the new mode
    wall_seen: float | None = None  # time.monotonic() of that HEARTBEAT
    seen_index: int | None = None  # its index in Pilot.heartbeats
    tries: int = 0
    wall_last_try: float = 0.0
    acks: list = field(default_factory=list)
    rc_centred: bool = False


class Pilot:
    """url: pymavlink connection string (e.g. ``tcp:127.0.0.1:5762``). switch_to: an
    ArduCopter mode name, or None to only watch. trigger: when to switch (`mid_leg`,
    `at_vehicle_time`, or any ``View -> bool``)."""

    def __init__(self, url: str, switch_to: str | None = None, trigger: Trigger | None = None,
                 *, sysid: int = 255, compid: int = 190, vehicle_sysid: int = 1,
                 position_rate_hz: float = 10.0) -> None:
        if switch_to is not None:
            if switch_to not in COPTER_MODES:
                raise ValueError(f"pilot mode {switch_to!r} is not an ArduCopter mode; one of "
                                 f"{', '.join(COPTER_MODES)}")
            if trigger is None:
                raise ValueError("a pilot switch needs a trigger")
        self.url = url
        self.sysid, self.compid, self.vehicle_sysid = sysid, compid, vehicle_sysid
        self.position_rate_hz = position_rate_hz
        self.trigger = trigger
        self.switch = None if switch_to is None else SwitchRecord(switch_to,
                                                                  COPTER_MODES[switch_to])
        self.view = View()
        self.heartbeats: list[dict] = []  # every autopilot HEARTBEAT
        self.positions: list[tuple] = []  # (t_s, lat_deg, lon_deg, rel_alt_m, vn, ve) m/s
        self.statustext: list[tuple] = []  # (t_s, severity, text, src sysid, src compid)
        self.param_values: dict[str, float] = {}  # the latest PARAM_VALUE of each name
        self.ready = threading.Event()  # EKF absolute position and pre-arm checks good
        self._origin: tuple[float, float] | None = None
        self._moving = False
        self._still_since: float | None = None
        self._params: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn = None
        self._ekf_ok = self._prearm_ok = False
        self.lock = threading.Lock()

    # ---- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        self._conn = mavutil.mavlink_connection(self.url, source_system=self.sysid,
                                                source_component=self.compid,
                                                dialect="ardupilotmega", autoreconnect=True)
        self._thread = threading.Thread(target=self._run, name="pilot", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def wait_ready(self, timeout_s: float) -> None:
        """Block (wall clock, bounded) until the vehicle could arm with a GPS position."""
        if not self.ready.wait(timeout_s):
            raise TimeoutError(f"vehicle not ready within {timeout_s:.0f} s (EKF absolute "
                               f"position {self._ekf_ok}, pre-arm checks {self._prearm_ok})")

    def set_param(self, name: str, value: float) -> None:
        """PARAM_SET from the pilot's connection (thread-safe; e.g. SIM_WIND_DIR)."""
        self._params.put((name, float(value)))

    def set_params(self, params: dict[str, float], timeout_s: float = 30.0) -> None:
        """PARAM_SET each, as a ground station's operator would, until the autopilot echoes
        the value (PARAM_VALUE); TimeoutError naming the ones it did not (wall clock)."""
        t_end = time.monotonic() + timeout_s
        while True:
            with self.lock:
                left = {k: v for k, v in params.items()
                        if not math.isclose(self.param_values.get(k, math.nan), v,
                                            rel_tol=1e-6, abs_tol=1e-6)}
            if not left:
                return
            if time.monotonic() > t_end:
                raise TimeoutError(f"parameters not echoed by the autopilot: {left}")
            for k, v in left.items():
                self.set_param(k, v)
            time.sleep(1.0)

    @property
    def switched(self) -> bool:
        return self.switch is not None and self.switch.t_seen_s is not None

    # ---- the thread --------------------------------------------------------------------
    def _run(self) -> None:
        conn = self._conn
        last_hb = last_req = last_rc = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_hb >= 1.0:
                conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                        mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                        mavutil.mavlink.MAV_STATE_ACTIVE)
                last_hb = now
            if now - last_req >= 3.0 and (not self.positions or not self.ready.is_set()
                                          or now - last_req >= 10.0):
                for msg_id, hz in ((1, 2.0), (193, 2.0), (33, self.position_rate_hz)):
                    conn.mav.command_long_send(self.vehicle_sysid, 1, CMD_SET_MESSAGE_INTERVAL,
                                               0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
                last_req = now
            while not self._params.empty():
                name, value = self._params.get()
                conn.mav.param_set_send(self.vehicle_sysid, 1, name.encode(), value,
                                        mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            sw = self.switch
            if sw is not None and sw.t_trigger_s is not None and sw.t_seen_s is None \
                    and now - sw.wall_last_try >= 1.0 and sw.tries < 10:
                self._send_mode(sw)  # not shown in the HEARTBEAT yet: again, once a second
            if sw is not None and sw.rc_centred and now - last_rc >= 0.5:
                self._centre_sticks()
                last_rc = now
            m = conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            self._on_message(m)

    def _send_mode(self, sw: SwitchRecord) -> None:
        sw.tries += 1
        sw.wall_last_try = time.monotonic()
        self._conn.mav.command_long_send(self.vehicle_sysid, 1, CMD_DO_SET_MODE, 0,
                                         mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                         sw.custom_mode, 0, 0, 0, 0, 0)

    def _centre_sticks(self) -> None:
        # roll, pitch, throttle, yaw centred (throttle mid = hold altitude); the rest untouched
        self._conn.mav.rc_channels_override_send(self.vehicle_sysid, 1, 1500, 1500, 1500, 1500,
                                                 *([RC_IGNORE] * 4))

    def _on_message(self, m) -> None:
        kind = m.get_type()
        if kind == "STATUSTEXT":  # from any component: the agent's lines too, as a GCS sees
            with self.lock:
                self.statustext.append((self.view.t_s, int(m.severity), m.text,
                                        m.get_srcSystem(), m.get_srcComponent()))
            return
        if m.get_srcSystem() != self.vehicle_sysid or m.get_srcComponent() != 1:
            return
        v = self.view
        if kind == "GLOBAL_POSITION_INT":
            self._on_position(m)
        elif kind == "HEARTBEAT":
            if m.autopilot == mavutil.mavlink.MAV_AUTOPILOT_INVALID:
                return
            mode = copter_mode_name(m.custom_mode)
            with self.lock:
                v.mode, v.armed = mode, bool(m.base_mode & ARMED_FLAG)
                self.heartbeats.append({"t_s": v.t_s, "wall": time.monotonic(),
                                        "custom_mode": int(m.custom_mode), "mode": mode,
                                        "base_mode": int(m.base_mode), "armed": v.armed,
                                        "system_status": int(m.system_status)})
            sw = self.switch
            if sw is not None and sw.t_trigger_s is not None and sw.t_seen_s is None \
                    and m.custom_mode == sw.custom_mode:
                sw.t_seen_s, sw.wall_seen = v.t_s, time.monotonic()
                sw.seen_index = len(self.heartbeats) - 1
        elif kind == "COMMAND_ACK" and m.command == CMD_DO_SET_MODE and self.switch:
            self.switch.acks.append(int(m.result))
        elif kind == "PARAM_VALUE":
            with self.lock:
                self.param_values[m.param_id.rstrip("\x00")] = float(m.param_value)
        elif kind == "EKF_STATUS_REPORT":
            need = EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_POS_HORIZ_ABS
            self._ekf_ok = (m.flags & need) == need
        elif kind == "SYS_STATUS":
            self._prearm_ok = bool(m.onboard_control_sensors_health & PREARM_CHECK_BIT)
        if self._ekf_ok and self._prearm_ok and self.positions:
            self.ready.set()

    def _on_position(self, m) -> None:
        v = self.view
        t = m.time_boot_ms / 1000.0
        lat, lon = m.lat / 1e7, m.lon / 1e7
        vn, ve = m.vx / 100.0, m.vy / 100.0
        if self._origin is None:
            self._origin = (lat, lon)
        north = math.radians(lat - self._origin[0]) * 6371000.0
        east = math.radians(lon - self._origin[1]) * 6371000.0 * math.cos(math.radians(lat))
        speed = math.hypot(vn, ve)
        with self.lock:
            v.t_s, v.east_m, v.north_m = t, east, north
            v.rel_alt_m, v.speed_mps = m.relative_alt / 1000.0, speed
            self.positions.append((t, lat, lon, v.rel_alt_m, vn, ve))
            airborne = v.armed and v.rel_alt_m > 1.0
            if not self._moving and airborne and speed > 1.5:
                self._moving = True
                v.legs += 1
                v.leg_start = (east, north)
            elif self._moving and speed < 0.5:
                self._moving = False
        sw = self.switch
        if sw is not None and sw.t_trigger_s is None and v.armed and self.trigger(v):
            sw.t_trigger_s = t
            if sw.mode in RC_MODES:
                self._centre_sticks()
                sw.rc_centred = True
            self._send_mode(sw)
