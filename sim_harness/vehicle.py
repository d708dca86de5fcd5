"""A scripted MAVLink quadrotor (PX4 or ArduCopter flavour) for loopback tests and sims.

The vehicle speaks MAVLink 2 over UDP: it sends to ``host:port`` (where the agent's MAVSDK
listens with ``udpin://``) from an ephemeral port and answers whoever talks back.

Clock: the vehicle's own clock (``time_boot_ms``/``time_usec``) runs ``speedup`` times faster
than the wall clock; physics, battery, gas sampling and stream scheduling all run on it.
Only the HEARTBEAT is paced by the wall clock (MAVSDK's link timeouts are wall-clock).

Frames: the truth state is kept in the *site* frame (east/north metres about
``VehicleConfig.origin``) plus ``up`` metres above home altitude. LOCAL_POSITION_NED is
reported about the start position (the EKF origin).

Drag model (attitude): the vehicle leans into the air-relative wind. With
``V_air = wind - v_ground`` (horizontal, the air's motion relative to the vehicle), the
hover tilt is ``arctan((|V_air| / k) ** (1 / p))`` (k = 15.3, p = 0.73: the inverse of
``speed = k * tan(tilt) ** p``), its azimuth pointing upwind (-V_air). The acceleration tilt
``arctan(a / g)`` along the acceleration is added as a specific force, then a roll bias
(+0.15 deg) and seeded Gaussian attitude noise. Attitude is aerospace ZYX (roll, pitch, yaw)
with the body z axis along minus the thrust direction.

Threads: an I/O thread (receive, commands and their ACKs, wall-clock heartbeat) and a sim
thread (physics, streams, gas). The environment is only called from the sim thread.
"""

from __future__ import annotations

import argparse
import logging
import math
import random
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from agent.io.geo import Origin

log = logging.getLogger(__name__)

G = 9.80665

# --- MAVLink constants used here ------------------------------------------------------
MSG = mavlink  # short alias for message ids
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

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

# PX4 custom modes: name -> (main mode, sub mode). Heartbeat custom_mode = main<<16 | sub<<24.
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
# ArduCopter custom modes: name -> number.
APM_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "POSHOLD": 16,
    "BRAKE": 17,
    "SMART_RTL": 21,
    "FOLLOW": 23,
    "AUTO_RTL": 27,
}
_LAND_MODES = {"LAND", "PRECLAND"}
_RTL_MODES = {"RTL", "SMART_RTL", "AUTO_RTL"}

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

FORCE_MAGIC = 21196.0


class Environment(Protocol):
    """The world the vehicle flies in. ``t_s`` is vehicle time; east/north in the site frame."""

    def wind(self, t_s: float) -> tuple[float, float]:
        """(east, north) m/s, the direction the air moves TOWARD."""
        ...

    def gas(self, t_s: float, east_m: float, north_m: float) -> float:
        """The raw sensor reading at that place and time (noise and ambient included)."""
        ...


@dataclass
class Fault:
    """A scheduled fault, active for vehicle time ``[t_s, t_s + duration_s)``.

    Kinds and params:
      - ``link_drop``: nothing sent or received.
      - ``pilot_mode``: at ``t_s`` switch to ``params["mode"]`` (native name, e.g. "POSCTL",
        "LOITER"), as a pilot with a transmitter would (one shot).
      - ``deny_command`` / ``ignore_command``: ``params["command"]`` (MAV_CMD id) is DENIED /
        not acknowledged at all.
      - ``battery_drain``: at ``t_s`` drop the battery by ``params["pct"]`` (one shot).
      - ``gps_jump``: reported position offset by ``params["east_m"]``, ``params["north_m"]``;
        the controller steers the reported position (as an autopilot trusting a bad GPS
        does), so the vehicle itself moves by minus the offset.
      - ``gas_freeze`` (repeat the last value), ``gas_spike`` (add ``params["value"]``),
        ``gas_nan`` (report NaN), ``gas_stop`` (send nothing).

    ``relative_to: takeoff`` counts ``t_s`` from the first take-off, ``goto:N`` from the N-th
    accepted goto (the agent's start time on the vehicle clock is not known in advance).
    """

    kind: str
    t_s: float
    duration_s: float = math.inf
    params: dict[str, Any] = field(default_factory=dict)
    # "boot": t_s on the vehicle clock; "takeoff": after the first take-off; "goto:N": after
    # the N-th goto (DO_REPOSITION) the vehicle accepted
    relative_to: str = "boot"

    def start(self, marks: dict[str, float] | None = None) -> float:
        """Vehicle time the fault starts (inf while its reference event has not happened)."""
        if self.relative_to == "boot":
            return self.t_s
        ok = self.relative_to == "takeoff" or (self.relative_to.startswith("goto:")
                                               and self.relative_to[5:].isdigit())
        if not ok:
            raise ValueError(f"fault relative_to {self.relative_to!r}: use boot, takeoff or "
                             "goto:N")
        t0 = (marks or {}).get(self.relative_to)
        return math.inf if t0 is None else t0 + self.t_s

    def active(self, t_s: float, marks: dict[str, float] | None = None) -> bool:
        t0 = self.start(marks)
        return t0 <= t_s < t0 + self.duration_s


@dataclass
class VehicleConfig:
    """Everything that defines a scripted vehicle. Times are vehicle seconds unless noted."""

    port: int = 14540  # where the agent listens (udpin); the vehicle sends there
    host: str = "127.0.0.1"
    flavour: str = "px4"  # "px4" | "ardupilot"
    speedup: float = 1.0  # vehicle clock rate / wall clock rate
    # Site: agent.io.geo.Origin of local (0, 0), the start position on the ground, home AMSL.
    origin_lat_deg: float = 47.397742
    origin_lon_deg: float = 8.545594
    start_east_m: float = 0.0
    start_north_m: float = 0.0
    home_alt_amsl_m: float = 488.0
    system_id: int = 1
    component_id: int = 1
    # Dynamics.
    max_speed_mps: float = 5.0
    max_accel_mps2: float = 2.0
    climb_rate_mps: float = 2.5
    descent_rate_mps: float = 1.5
    land_speed_mps: float = 0.7  # final descent below 3 m
    yaw_rate_dps: float = 90.0
    takeoff_alt_m: float = 2.5  # MIS_TAKEOFF_ALT default
    rtl_alt_m: float = 10.0  # RTL climbs to at least this above home
    auto_disarm_s: float = 2.0  # disarm this long after touchdown
    physics_dt_s: float = 0.02
    # Attitude model.
    drag_k: float = 15.3
    drag_p: float = 0.73
    roll_bias_deg: float = 0.15
    attitude_noise_deg: float = 0.05
    seed: int = 0
    # Battery.
    battery_start_pct: float = 100.0
    battery_drain_pct_per_min: float = 2.0  # hovering; +50 % at full speed
    # Gas sensor (NAMED_VALUE_FLOAT, sent regardless of stream requests).
    gas_name: str = "CO2"
    gas_rate_hz: float = 2.0
    # Link.
    heartbeat_hz: float = 4.0  # wall clock
    max_stream_wall_hz: float = 400.0  # cap per stream, wall clock (protects high speedups)
    faults: list[Fault] = field(default_factory=list)

    @property
    def origin(self) -> Origin:
        return Origin(self.origin_lat_deg, self.origin_lon_deg)


@dataclass(frozen=True)
class TruthState:
    """Ground truth, for tests. Position in the site frame, up above home altitude."""

    t_s: float
    east_m: float
    north_m: float
    up_m: float
    v_east_mps: float
    v_north_mps: float
    v_up_mps: float
    yaw_rad: float
    mode: str  # native mode name of the flavour (PX4 "HOLD", ArduCopter "GUIDED", ...)
    armed: bool
    landed: bool
    battery_pct: float


class ConstantWindBlobEnv:
    """Trivial environment: constant wind and a Gaussian gas blob over an ambient level."""

    def __init__(
        self,
        wind_en: tuple[float, float] = (3.0, 0.0),
        source_en: tuple[float, float] = (40.0, 20.0),
        peak: float = 500.0,
        sigma_m: float = 15.0,
        ambient: float = 420.0,
        noise_sd: float = 2.0,
        seed: int = 0,
    ) -> None:
        self.wind_en = wind_en
        self.source_en = source_en
        self.peak = peak
        self.sigma_m = sigma_m
        self.ambient = ambient
        self.noise_sd = noise_sd
        self._rng = random.Random(seed)

    def wind(self, t_s: float) -> tuple[float, float]:
        return self.wind_en

    def gas(self, t_s: float, east_m: float, north_m: float) -> float:
        d2 = (east_m - self.source_en[0]) ** 2 + (north_m - self.source_en[1]) ** 2
        blob = self.peak * math.exp(-0.5 * d2 / self.sigma_m**2)
        return self.ambient + blob + self._rng.gauss(0.0, self.noise_sd)


class _UdpWriter:
    """File-like sink that pymavlink's MAVLink.send() writes packets into."""

    def __init__(self, sock: socket.socket, addr: tuple[str, int], gate: threading.Event):
        self.sock = sock
        self.addr = addr
        self.gate = gate  # set while the link is up

    def write(self, buf: bytes) -> None:
        if not self.gate.is_set():
            return
        try:
            self.sock.sendto(buf, self.addr)
        except OSError:
            pass  # nobody listening yet, or shutting down


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class ScriptedVehicle:
    """The scripted vehicle. ``start()``/``stop()`` for tests, ``run_forever()`` for a process."""

    def __init__(self, config: VehicleConfig, env: Environment) -> None:
        if config.flavour not in ("px4", "ardupilot"):
            raise ValueError(f"unknown flavour {config.flavour!r}")
        self.cfg = config
        self.env = env
        self._px4 = config.flavour == "px4"
        self._origin = config.origin
        self._rng = random.Random(config.seed)
        self._lock = threading.RLock()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._link_up = threading.Event()
        self._link_up.set()
        self._threads: list[threading.Thread] = []
        self._sock: socket.socket | None = None
        self._tx: Any = None
        self._rx: Any = None
        self._t0_wall = time.monotonic()
        self._t0_unix = time.time()
        self._boot_s = 1.0  # vehicle clock at start
        # Truth state (site frame).
        self._e = config.start_east_m
        self._n = config.start_north_m
        self._u = 0.0
        self._ve = self._vn = self._vu = 0.0
        self._ae = self._an = self._au = 0.0
        self._yaw = 0.0
        self._yaw_target = 0.0
        self._armed = False
        self._landed = True
        self._landed_since: float | None = None  # set when a landing completes
        self._nav = "idle"  # idle | takeoff | track | land | rtl_climb | rtl_return
        self._target = (self._e, self._n, 0.0)
        self._speed_limit = config.max_speed_mps
        self._mode = "HOLD" if self._px4 else "STABILIZE"
        self._home = (self._e, self._n, config.home_alt_amsl_m)
        self._ekf_origin = (self._e, self._n)
        self._battery = config.battery_start_pct
        self._wind = (0.0, 0.0)
        self._phys_t = self._boot_s
        self._takeoff_alt = config.takeoff_alt_m
        self._rtl_alt = config.rtl_alt_m
        # Params (PX4 or ArduPilot names), echoed on PARAM_SET.
        if self._px4:
            self._params: dict[str, float] = {
                "MIS_TAKEOFF_ALT": config.takeoff_alt_m,
                "RTL_RETURN_ALT": config.rtl_alt_m,
                "MPC_XY_CRUISE": config.max_speed_mps,
                "NAV_ACC_RAD": 2.0,
            }
        else:
            self._params = {
                "RTL_ALT": config.rtl_alt_m * 100.0,
                "WPNAV_SPEED": config.max_speed_mps * 100.0,
                "PILOT_TKOFF_ALT": config.takeoff_alt_m * 100.0,
            }
        # Streams: msg id -> interval (vehicle s); next due time.
        self._intervals: dict[int, float] = {}
        if self._px4:
            for mid, hz in DEFAULT_RATES_HZ.items():
                if mid != MSG.MAVLINK_MSG_ID_WIND:
                    self._intervals[mid] = 1.0 / hz
        self._next_due: dict[int, float] = {}
        self._pending_once: set[int] = set()
        self._capped: set[int] = set()
        # Gas.
        self._next_gas_t = self._boot_s
        self._last_gas = math.nan
        self.gas_dropped = 0
        self.gas_sent = 0
        # Faults.
        self._faults: list[Fault] = list(config.faults)
        self._marks: dict[str, float] = {}  # fault reference events -> vehicle time
        self._n_goto = 0
        self._fired: set[int] = set()
        # Commands: last (key, wall time, result) for retry idempotency; and a log.
        self._last_cmd: tuple[tuple, float, int] | None = None
        self.command_log: list[tuple[float, str, int]] = []  # (vehicle t, description, result)
        self._gcs: tuple[int, int] = (0, 0)
        self._warned: set[str] = set()

    # ------------------------------------------------------------------ public API
    def start(self) -> ScriptedVehicle:
        """Open the socket and run the I/O and sim threads in the background."""
        if self._threads:
            return self
        self._open()
        for name, target in (("io", self._io_loop), ("sim", self._sim_loop)):
            t = threading.Thread(target=self._guard(target), name=f"vehicle-{name}", daemon=True)
            self._threads.append(t)
            t.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop both threads, join them and close the socket. Idempotent."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout_s)
        self._threads.clear()
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def run_forever(self) -> None:
        """Run in the foreground until KeyboardInterrupt (process main)."""
        self.start()
        try:
            while not self._stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def __enter__(self) -> ScriptedVehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def vehicle_time(self) -> float:
        """The vehicle clock, seconds since boot."""
        return self._boot_s + self.cfg.speedup * (time.monotonic() - self._t0_wall)

    def truth_state(self) -> TruthState:
        with self._lock:
            return TruthState(
                t_s=self._phys_t,
                east_m=self._e,
                north_m=self._n,
                up_m=self._u,
                v_east_mps=self._ve,
                v_north_mps=self._vn,
                v_up_mps=self._vu,
                yaw_rad=self._yaw,
                mode=self._mode,
                armed=self._armed,
                landed=self._landed,
                battery_pct=self._battery,
            )

    def add_fault(self, fault: Fault) -> None:
        """Schedule a fault at run time."""
        with self._lock:
            self._faults.append(fault)

    def pilot_set_mode(self, mode: str) -> None:
        """Switch mode as a pilot would (native name of the flavour)."""
        with self._lock:
            self._set_mode(mode, self.vehicle_time())

    # ------------------------------------------------------------------ plumbing
    def _guard(self, fn):
        def run() -> None:
            try:
                fn()
            except Exception:  # pragma: no cover - surfaced in logs
                log.exception("vehicle thread %s crashed", threading.current_thread().name)

        return run

    def _open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((self.cfg.host, 0))
        sock.settimeout(0.02)
        self._sock = sock
        writer = _UdpWriter(sock, (self.cfg.host, self.cfg.port), self._link_up)
        self._tx = mavlink.MAVLink(writer, srcSystem=self.cfg.system_id,
                                   srcComponent=self.cfg.component_id)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self._t0_wall = time.monotonic()
        self._t0_unix = time.time()

    def _send(self, msg: Any) -> None:
        with self._send_lock:
            self._tx.send(msg)

    def _warn_once(self, key: str, text: str, *args: object) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning(text, *args)

    def _tb_ms(self, t: float) -> int:
        return int(t * 1000.0) & 0xFFFFFFFF

    # ------------------------------------------------------------------ I/O thread
    def _io_loop(self) -> None:
        assert self._sock is not None
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0 / self.cfg.heartbeat_hz
                self._send_heartbeat()
            try:
                data, _addr = self._sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            if not self._link_up.is_set():
                continue  # link dropped: the packet is lost
            try:
                msgs = self._rx.parse_buffer(data) or []
            except mavlink.MAVError as e:
                log.debug("bad packet: %s", e)
                continue
            for m in msgs:
                try:
                    self._handle(m)
                except Exception:
                    log.exception("error handling %s", m.get_type())

    def _send_heartbeat(self) -> None:
        with self._lock:
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if self._armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            custom = self._custom_mode()
            status = mavlink.MAV_STATE_ACTIVE if self._armed else mavlink.MAV_STATE_STANDBY
        autopilot = mavlink.MAV_AUTOPILOT_PX4 if self._px4 else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        self._send(self._tx.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, autopilot, base, custom, status))

    def _custom_mode(self) -> int:
        if self._px4:
            main, sub = PX4_MODES[self._mode]
            return (main << 16) | (sub << 24)
        return APM_MODES[self._mode]

    def _handle(self, m: Any) -> None:
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            return
        if mtype == "HEARTBEAT":
            self._gcs = (m.get_srcSystem(), m.get_srcComponent())
            return
        tsys = getattr(m, "target_system", 0)
        tcomp = getattr(m, "target_component", 0)
        if tsys not in (0, self.cfg.system_id) or tcomp not in (0, self.cfg.component_id):
            return
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(m)
        elif mtype == "PARAM_SET":
            self._on_param_set(m)
        elif mtype == "PARAM_REQUEST_READ":
            self._on_param_read(m)
        elif mtype == "PARAM_REQUEST_LIST":
            for i, name in enumerate(self._params):
                self._send_param(name, i)
        elif mtype == "REQUEST_DATA_STREAM":
            self._on_request_data_stream(m)
        elif mtype == "TIMESYNC":
            if m.tc1 == 0:
                tns = int(self.vehicle_time() * 1e9)
                self._send(self._tx.timesync_encode(tns, m.ts1))
        else:
            log.debug("ignored %s", mtype)

    # ------------------------------------------------------------------ commands
    def _on_command(self, m: Any) -> None:
        is_int = m.get_type() == "COMMAND_INT"
        cmd = int(m.command)
        if is_int:
            key = (True, cmd, m.frame, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
        else:
            key = (False, cmd, m.param1, m.param2, m.param3, m.param4, m.param5, m.param6,
                   m.param7)
        key = tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in key)
        t = self.vehicle_time()
        now = time.monotonic()
        for f in self._faults:
            if f.active(t, self._marks) and f.params.get("command") == cmd:
                if f.kind == "ignore_command":
                    self.command_log.append((t, f"{self._cmd_name(cmd)} (ignored)", -1))
                    return
                if f.kind == "deny_command":
                    self._ack(m, cmd, DENIED)
                    self.command_log.append((t, f"{self._cmd_name(cmd)} (denied)", DENIED))
                    return
        last = self._last_cmd
        if last is not None and last[0] == key and now - last[1] < 1.0:
            self._ack(m, cmd, last[2])  # a retry: same answer, not executed again
            return
        with self._lock:
            result = self._execute(cmd, m, is_int, t)
        self._last_cmd = (key, now, result)
        self.command_log.append((t, self._describe(cmd, m, is_int), result))
        log.debug("command %s -> %d", self._describe(cmd, m, is_int), result)
        self._ack(m, cmd, result)
        self._flush_once()

    @staticmethod
    def _cmd_name(cmd: int) -> str:
        e = mavlink.enums["MAV_CMD"].get(cmd)
        return e.name if e is not None else str(cmd)

    def _describe(self, cmd: int, m: Any, is_int: bool) -> str:
        if is_int:
            args = (m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
        else:
            args = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        return f"{self._cmd_name(cmd)}{'(int)' if is_int else ''} {args}"

    def _ack(self, m: Any, cmd: int, result: int) -> None:
        self._send(self._tx.command_ack_encode(
            cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def _execute(self, cmd: int, m: Any, is_int: bool, t: float) -> int:
        p = [m.param1, m.param2, m.param3, m.param4]
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._cmd_arm(p[0] > 0.5, p[1] == FORCE_MAGIC, t)
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            alt = m.z if is_int else m.param7
            return self._cmd_takeoff(alt, t)
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            return self._cmd_set_mode(p[0], p[1], p[2], t)
        if cmd == mavlink.MAV_CMD_DO_REPOSITION:
            return self._cmd_reposition(m, is_int, t)
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            return self._set_mode("LAND", t)
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._set_mode("RTL", t)
        if cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            return self._set_mode("HOLD" if self._px4 else "LOITER", t)
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] > 0:
                self._speed_limit = min(float(p[1]), 2.0 * self.cfg.max_speed_mps)
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._cmd_set_interval(int(p[0]), p[1], t)
        if cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            iv = self._intervals.get(mid)
            self._send(self._tx.message_interval_encode(mid, int(iv * 1e6) if iv else -1))
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            if mid in STREAMABLE and self._can_stream(mid) or mid in (
                MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION, MSG.MAVLINK_MSG_ID_HEARTBEAT
            ):
                self._pending_once.add(mid)
                return ACCEPTED
            return UNSUPPORTED
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._pending_once.add(MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            self._pending_once.add(MSG.MAVLINK_MSG_ID_HOME_POSITION)
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_DO_SET_HOME:
            if p[0] > 0.5:
                self._home = (self._e, self._n, self.cfg.home_alt_amsl_m + self._u)
            else:
                lat, lon, alt = m.param5, m.param6, m.param7
                if is_int:
                    lat, lon, alt = m.x / 1e7, m.y / 1e7, m.z
                e, n = self._origin.to_local(lat, lon)
                self._home = (e, n, alt)
            self._pending_once.add(MSG.MAVLINK_MSG_ID_HOME_POSITION)
            return ACCEPTED
        return UNSUPPORTED

    def _cmd_arm(self, arm: bool, force: bool, t: float) -> int:
        if arm:
            if self._armed:
                return ACCEPTED
            if not self._landed:
                return DENIED
            if self._mode in _LAND_MODES | _RTL_MODES and not self._px4:
                return DENIED  # ArduCopter cannot arm in LAND/RTL
            self._armed = True
            self._landed_since = None
            self._home = (self._e, self._n, self.cfg.home_alt_amsl_m + self._u)
            self._pending_once.add(MSG.MAVLINK_MSG_ID_HOME_POSITION)
            return ACCEPTED
        if not self._armed:
            return ACCEPTED
        if not self._landed and not force:
            return DENIED
        self._disarm()
        return ACCEPTED

    def _disarm(self) -> None:
        self._armed = False
        if not self._landed:  # forced in the air: drop to the ground (crudely)
            self._u = 0.0
            self._landed = True
        self._ve = self._vn = self._vu = 0.0
        self._nav = "idle"

    def _cmd_takeoff(self, alt: float, t: float) -> int:
        if not self._armed:
            return DENIED if self._px4 else FAILED
        if self._px4:
            rel = alt - self.cfg.home_alt_amsl_m if math.isfinite(alt) and alt != 0 else None
            if rel is None or rel <= 0.5:
                rel = self._takeoff_alt
            if not self._landed and self._nav != "takeoff":
                return DENIED
            self._mode = "TAKEOFF"
            self._begin_takeoff(rel)
            return ACCEPTED
        if self._mode != "GUIDED":
            return FAILED
        rel = alt if math.isfinite(alt) and alt > 0 else self._takeoff_alt
        if not self._landed:
            return ACCEPTED if self._nav == "takeoff" else FAILED
        self._begin_takeoff(rel)
        return ACCEPTED

    def _begin_takeoff(self, rel_alt: float) -> None:
        self._marks.setdefault("takeoff", self.vehicle_time())
        self._nav = "takeoff"
        self._target = (self._e, self._n, rel_alt)
        self._landed_since = None

    def _cmd_set_mode(self, base: float, p2: float, p3: float, t: float) -> int:
        if not int(base) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED
        name: str | None = None
        if self._px4:
            main, sub = int(p2), int(p3)
            if main == 4 and sub == 0:
                sub = 3
            for k, v in PX4_MODES.items():
                if v == (main, sub):
                    name = k
        else:
            for k, v in APM_MODES.items():
                if v == int(p2):
                    name = k
        if name is None:
            return DENIED
        return self._set_mode(name, t)

    def _set_mode(self, name: str, t: float) -> int:
        """Enter a mode (native name; "HOLD"/"LAND"/"RTL" are mapped for ArduPilot)."""
        if not self._px4 and name == "HOLD":
            name = "LOITER"
        modes = PX4_MODES if self._px4 else APM_MODES
        if name not in modes:
            return DENIED
        if name == "TAKEOFF":
            if not self._armed:
                return DENIED
            self._mode = name
            self._begin_takeoff(self._takeoff_alt if self._landed else max(self._u, 0.5))
            return ACCEPTED
        self._mode = name
        if self._landed:
            if self._nav != "takeoff":
                self._nav = "idle"
            return ACCEPTED
        e, n = self._reported_en(t)
        if name in _LAND_MODES:
            self._nav = "land"
            self._target = (e, n, 0.0)
        elif name in _RTL_MODES:
            self._nav = "rtl_climb"
            self._target = (e, n, max(self._u, self._rtl_alt))
        else:
            self._hold_here()
        return ACCEPTED

    def _hold_here(self) -> None:
        """Brake and hold at the stopping point."""
        a = max(self.cfg.max_accel_mps2, 0.1)
        e, n = self._reported_en(self._phys_t)
        self._nav = "track"
        self._target = (
            e + self._ve * abs(self._ve) / (2 * a),
            n + self._vn * abs(self._vn) / (2 * a),
            max(self._u, 0.5),
        )
        self._speed_limit = self.cfg.max_speed_mps

    def _cmd_reposition(self, m: Any, is_int: bool, t: float) -> int:
        if not self._armed or self._landed:
            return DENIED
        if is_int:
            lat, lon, z, frame = m.x / 1e7, m.y / 1e7, m.z, m.frame
        else:
            lat, lon, z, frame = m.param5, m.param6, m.param7, mavlink.MAV_FRAME_GLOBAL
        if math.isfinite(lat) and math.isfinite(lon) and (lat != 0 or lon != 0):
            e, n = self._origin.to_local(lat, lon)
        else:
            e, n = self._target[0], self._target[1]
        if not math.isfinite(z):
            up = self._u
        elif frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                       mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            up = z
        else:
            up = z - self.cfg.home_alt_amsl_m
        if self._px4:
            self._mode = "HOLD"
        elif self._mode != "GUIDED":
            if int(m.param2) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                self._mode = "GUIDED"
            else:
                return DENIED
        speed = m.param1
        self._speed_limit = (min(float(speed), 2.0 * self.cfg.max_speed_mps)
                             if math.isfinite(speed) and speed > 0 else self.cfg.max_speed_mps)
        if math.isfinite(m.param4):
            self._yaw_target = _wrap_pi(float(m.param4))  # radians, as MAVSDK sends it
        self._nav = "track"
        self._target = (e, n, max(up, 0.5))
        self._n_goto += 1
        self._marks[f"goto:{self._n_goto}"] = t
        return ACCEPTED

    def _can_stream(self, mid: int) -> bool:
        return mid != MSG.MAVLINK_MSG_ID_WIND or not self._px4

    def _cmd_set_interval(self, mid: int, interval_us: float, t: float) -> int:
        if mid == MSG.MAVLINK_MSG_ID_HEARTBEAT:
            return ACCEPTED  # wall-clock paced, not adjustable
        if mid not in STREAMABLE or not self._can_stream(mid):
            return UNSUPPORTED
        if interval_us < 0:
            self._intervals.pop(mid, None)
        elif interval_us == 0:
            self._intervals[mid] = 1.0 / DEFAULT_RATES_HZ[mid]
        else:
            self._intervals[mid] = interval_us / 1e6
        self._next_due[mid] = t
        return ACCEPTED

    def _on_request_data_stream(self, m: Any) -> None:
        if self._px4:
            return
        groups = (list(APM_STREAM_GROUPS) if m.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
                  else [m.req_stream_id])
        t = self.vehicle_time()
        with self._lock:
            for g in groups:
                for mid in APM_STREAM_GROUPS.get(g, []):
                    if m.start_stop and m.req_message_rate > 0:
                        self._intervals[mid] = 1.0 / m.req_message_rate
                        self._next_due[mid] = t
                    else:
                        self._intervals.pop(mid, None)

    # ------------------------------------------------------------------ params
    def _on_param_set(self, m: Any) -> None:
        name = m.param_id.rstrip("\x00")
        with self._lock:
            if name not in self._params:
                log.info("PARAM_SET of unknown %s accepted", name)
            self._params[name] = float(m.param_value)
            self._apply_param(name, float(m.param_value))
        self._send_param(name, list(self._params).index(name))

    def _apply_param(self, name: str, v: float) -> None:
        if name == "MIS_TAKEOFF_ALT":
            self._takeoff_alt = v
        elif name == "RTL_RETURN_ALT":
            self._rtl_alt = v
        elif name == "RTL_ALT":
            self._rtl_alt = v / 100.0
        elif name == "PILOT_TKOFF_ALT":
            self._takeoff_alt = v / 100.0

    def _on_param_read(self, m: Any) -> None:
        names = list(self._params)
        name = m.param_id.rstrip("\x00")
        if m.param_index >= 0 and m.param_index < len(names):
            name = names[m.param_index]
        if name in self._params:
            self._send_param(name, names.index(name))

    def _send_param(self, name: str, index: int) -> None:
        self._send(self._tx.param_value_encode(
            name.encode()[:16], float(self._params[name]), mavlink.MAV_PARAM_TYPE_REAL32,
            len(self._params), index))

    # ------------------------------------------------------------------ sim thread
    def _sim_loop(self) -> None:
        tick_wall = 0.0025
        behind_logged = 0.0
        while not self._stop.is_set():
            t0 = time.monotonic()
            t = self.vehicle_time()
            self._apply_faults(t)
            try:
                w = self.env.wind(t)
                self._wind = (float(w[0]), float(w[1]))
            except Exception:
                self._warn_once("wind", "environment wind() failed; keeping last wind")
            with self._lock:
                lag = self._step_to(t)
            if lag > 0 and time.monotonic() - behind_logged > 5.0:
                behind_logged = time.monotonic()
                log.warning("vehicle physics fell %.2f s (vehicle) behind; skipped ahead", lag)
            self._send_streams(t)
            self._flush_once()
            self._sample_gas()
            spent = time.monotonic() - t0
            self._stop.wait(max(0.0, tick_wall - spent))

    def _apply_faults(self, t: float) -> None:
        drop = False
        with self._lock:
            for i, f in enumerate(self._faults):
                if f.kind == "link_drop" and f.active(t, self._marks):
                    drop = True
                if i in self._fired or t < f.start(self._marks):
                    continue
                if f.kind == "pilot_mode":
                    self._fired.add(i)
                    log.info("fault: pilot switches to %s", f.params["mode"])
                    self._set_mode(str(f.params["mode"]), t)
                elif f.kind == "battery_drain":
                    self._fired.add(i)
                    self._battery = max(0.0, self._battery - float(f.params.get("pct", 20.0)))
        if drop and self._link_up.is_set():
            log.info("fault: link down at t=%.1f", t)
            self._link_up.clear()
        elif not drop and not self._link_up.is_set():
            log.info("fault: link up at t=%.1f", t)
            self._link_up.set()

    def _fault_active(self, kind: str, t: float) -> Fault | None:
        for f in self._faults:
            if f.kind == kind and f.active(t, self._marks):
                return f
        return None

    def _step_to(self, t: float) -> float:
        """Integrate physics up to vehicle time t. Returns the time skipped if far behind."""
        gap = t - self._phys_t
        if gap <= 0:
            return 0.0
        dt_nom = self.cfg.physics_dt_s
        max_steps = 200
        skipped = 0.0
        if gap > dt_nom * max_steps * 5:  # stalled for long: do not replay it all
            skipped = gap - dt_nom * max_steps * 5
            self._phys_t += skipped
            gap -= skipped
        n = max(1, math.ceil(gap / dt_nom))
        if n > max_steps:
            n = max_steps
        dt = gap / n
        for _ in range(n):
            self._phys_t += dt
            self._step(dt)
        return skipped

    def _step(self, dt: float) -> None:
        c = self.cfg
        t = self._phys_t
        # Battery.
        if self._armed:
            speed = math.hypot(self._ve, self._vn)
            rate = c.battery_drain_pct_per_min * (1.0 + 0.5 * min(speed / c.max_speed_mps, 1.0))
        else:
            rate = c.battery_drain_pct_per_min * 0.02
        self._battery = max(0.0, self._battery - rate * dt / 60.0)
        # Auto-disarm after touchdown.
        if (self._armed and self._landed and self._landed_since is not None
                and t - self._landed_since >= c.auto_disarm_s):
            self._disarm()
        if self._landed and not (self._armed and self._nav == "takeoff"):
            self._ve = self._vn = self._vu = 0.0
            self._ae = self._an = self._au = 0.0
            self._u = 0.0
            return
        self._landed = False
        # Navigation logic. Targets are in the frame of the reported position: during a GPS
        # jump the controller steers the (wrong) estimate, so the vehicle moves by -offset.
        te, tn, tu = self._target
        jump = self._fault_active("gps_jump", t)
        if jump is not None:
            te -= float(jump.params.get("east_m", 0.0))
            tn -= float(jump.params.get("north_m", 0.0))
        vz_des: float
        if self._nav == "land":
            limit = c.land_speed_mps if self._u < 3.0 else c.descent_rate_mps
            vz_des = -limit
        else:
            vz_des = max(-c.descent_rate_mps, min(c.climb_rate_mps, 1.5 * (tu - self._u)))
        self._horizontal(te, tn, dt)
        au = max(-4.0, min(4.0, (vz_des - self._vu) / 0.2))
        self._au = au
        self._vu += au * dt
        self._u += self._vu * dt
        # Yaw slew.
        dy = _wrap_pi(self._yaw_target - self._yaw)
        step = math.radians(c.yaw_rate_dps) * dt
        self._yaw = _wrap_pi(self._yaw + max(-step, min(step, dy)))
        # Phase transitions.
        if self._nav == "takeoff" and abs(self._u - tu) < 0.15:
            if self._px4:
                self._mode = "HOLD"
            self._nav = "track"
        elif self._nav == "rtl_climb" and self._u >= tu - 0.3:
            self._nav = "rtl_return"
            self._target = (self._home[0], self._home[1], tu)
        elif self._nav == "rtl_return":
            d = math.hypot(self._home[0] - self._e, self._home[1] - self._n)
            if d < 0.5 and math.hypot(self._ve, self._vn) < 0.5:
                self._nav = "land"
                self._target = (self._home[0], self._home[1], 0.0)
        if self._u <= 0.0 and self._nav == "land":
            self._u = 0.0
            self._landed = True
            self._landed_since = t
            self._nav = "idle"
            self._ve = self._vn = self._vu = 0.0
        elif self._u < 0.0:
            self._u = 0.0
            self._vu = max(self._vu, 0.0)

    def _horizontal(self, te: float, tn: float, dt: float) -> None:
        c = self.cfg
        ee, en = te - self._e, tn - self._n
        d = math.hypot(ee, en)
        amax = c.max_accel_mps2
        if d > 1e-6:
            vmag = min(self._speed_limit, math.sqrt(2.0 * amax * 0.8 * d), 1.5 * d)
            vde, vdn = ee / d * vmag, en / d * vmag
        else:
            vde = vdn = 0.0
        ae, an = (vde - self._ve) / 0.25, (vdn - self._vn) / 0.25
        a = math.hypot(ae, an)
        if a > amax:
            ae, an = ae * amax / a, an * amax / a
        self._ae, self._an = ae, an
        self._ve += ae * dt
        self._vn += an * dt
        self._e += self._ve * dt
        self._n += self._vn * dt

    # ------------------------------------------------------------------ attitude model
    def _attitude(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) rad from the drag + acceleration tilt model (call under lock)."""
        c = self.cfg
        if self._landed:
            roll, pitch = 0.0, 0.0
        else:
            air_e, air_n = self._wind[0] - self._ve, self._wind[1] - self._vn
            s = math.hypot(air_e, air_n)
            # Specific force the thrust must supply horizontally: acceleration minus drag,
            # drag = g * tan(tilt_drag) along the air-relative wind.
            drag = G * math.tan(math.atan((s / c.drag_k) ** (1.0 / c.drag_p))) if s > 0 else 0.0
            te = self._ae - (drag * air_e / s if s > 0 else 0.0)
            tn = self._an - (drag * air_n / s if s > 0 else 0.0)
            tz = G + self._au
            # Body z (down) axis = minus thrust direction, NED.
            norm = math.sqrt(te * te + tn * tn + tz * tz)
            zn, ze, zd = -tn / norm, -te / norm, tz / norm
            cy, sy = math.cos(self._yaw), math.sin(self._yaw)
            xp = cy * zn + sy * ze
            yp = -sy * zn + cy * ze
            roll = math.asin(max(-1.0, min(1.0, -yp)))
            pitch = math.atan2(xp, zd)
        sd = math.radians(c.attitude_noise_deg)
        roll += math.radians(c.roll_bias_deg) + self._rng.gauss(0.0, sd)
        pitch += self._rng.gauss(0.0, sd)
        return roll, pitch, self._yaw

    # ------------------------------------------------------------------ streams
    def _send_streams(self, t: float) -> None:
        if not self._link_up.is_set():
            return
        floor = self.cfg.speedup / self.cfg.max_stream_wall_hz
        with self._lock:
            due = []
            for mid, iv in self._intervals.items():
                nxt = self._next_due.get(mid, t)
                if t >= nxt:
                    ivx = max(iv, floor)
                    if ivx > iv and mid not in self._capped:
                        self._capped.add(mid)
                        log.warning("%s capped at %.0f Hz wall (%.1f Hz vehicle time)",
                                    STREAMABLE[mid], self.cfg.max_stream_wall_hz, 1.0 / ivx)
                    nxt += ivx
                    if nxt < t - ivx:  # more than one interval behind: do not burst
                        nxt = t + ivx
                    self._next_due[mid] = nxt
                    due.append(mid)
            msgs = [self._build(mid, t) for mid in due]
        for msg in msgs:
            if msg is not None:
                self._send(msg)

    def _flush_once(self) -> None:
        with self._lock:
            once, self._pending_once = self._pending_once, set()
            t = self.vehicle_time()
            msgs = [self._build(mid, t) for mid in once]
        for msg in msgs:
            if msg is not None:
                self._send(msg)

    def _reported_en(self, t: float) -> tuple[float, float]:
        e, n = self._e, self._n
        f = self._fault_active("gps_jump", t)
        if f is not None:
            e += float(f.params.get("east_m", 0.0))
            n += float(f.params.get("north_m", 0.0))
        return e, n

    def _build(self, mid: int, t: float) -> Any:  # noqa: C901 - a flat dispatch
        tx = self._tx
        c = self.cfg
        tb = self._tb_ms(t)
        if mid == MSG.MAVLINK_MSG_ID_SYS_STATUS:
            mv, ca = self._battery_electrics()
            return tx.sys_status_encode(SENSORS, SENSORS, SENSORS, 300, int(mv), int(ca),
                                        int(round(self._battery)), 0, 0, 0, 0, 0, 0)
        if mid == MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return tx.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                self._landed_state())
        if mid in (MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MSG.MAVLINK_MSG_ID_GPS_RAW_INT):
            e, n = self._reported_en(t)
            lat, lon = self._origin.to_wgs84(e, n)
            amsl = c.home_alt_amsl_m + self._u
            if mid == MSG.MAVLINK_MSG_ID_GPS_RAW_INT:
                vel = math.hypot(self._ve, self._vn)
                cog = math.degrees(math.atan2(self._ve, self._vn)) % 360.0
                return tx.gps_raw_int_encode(int(t * 1e6), 3, int(round(lat * 1e7)),
                                             int(round(lon * 1e7)), int(amsl * 1000), 80, 120,
                                             int(vel * 100), int(cog * 100), 12)
            hdg = int(math.degrees(self._yaw) % 360.0 * 100) % 36000
            rel = self._u - (self._home[2] - c.home_alt_amsl_m)
            return tx.global_position_int_encode(
                tb, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(amsl * 1000)),
                int(round(rel * 1000)), int(round(self._vn * 100)), int(round(self._ve * 100)),
                int(round(-self._vu * 100)), hdg)
        if mid == MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            e, n = self._reported_en(t)
            return tx.local_position_ned_encode(tb, n - self._ekf_origin[1],
                                                e - self._ekf_origin[0], -self._u,
                                                self._vn, self._ve, -self._vu)
        if mid == MSG.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = self._attitude()
            return tx.attitude_encode(tb, roll, pitch, yaw, 0.0, 0.0, 0.0)
        if mid == MSG.MAVLINK_MSG_ID_HOME_POSITION:
            he, hn, halt = self._home
            lat, lon = self._origin.to_wgs84(he, hn)
            return tx.home_position_encode(
                int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(halt * 1000)),
                hn - self._ekf_origin[1], he - self._ekf_origin[0],
                -(halt - c.home_alt_amsl_m), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                int(t * 1e6))
        if mid == MSG.MAVLINK_MSG_ID_BATTERY_STATUS:
            mv, ca = self._battery_electrics()
            cells = [int(mv / 4)] * 4 + [65535] * 6
            used_mah = int((c.battery_start_pct - self._battery) / 100.0 * 5000)
            return tx.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL,
                                            mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
                                            int(ca), used_mah, -1, int(round(self._battery)))
        if mid == MSG.MAVLINK_MSG_ID_SYSTEM_TIME:
            return tx.system_time_encode(int((self._t0_unix + t) * 1e6), tb)
        if mid == MSG.MAVLINK_MSG_ID_VFR_HUD:
            gs = math.hypot(self._ve, self._vn)
            return tx.vfr_hud_encode(gs, gs, int(math.degrees(self._yaw) % 360),
                                     50 if self._armed else 0, c.home_alt_amsl_m + self._u,
                                     self._vu)
        if mid == MSG.MAVLINK_MSG_ID_WIND:
            we, wn = self._wind
            speed = math.hypot(we, wn)
            direction = math.degrees(math.atan2(-we, -wn)) % 360.0  # where it comes FROM
            return tx.wind_encode(direction, speed, 0.0)
        if mid == MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_version()
        if mid == MSG.MAVLINK_MSG_ID_HEARTBEAT:
            self._send_heartbeat()
            return None
        return None

    def _autopilot_version(self) -> Any:
        cap = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
               | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
               | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
               | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
               | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
               | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        if self._px4:
            cap |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            ver = (1 << 24) | (15 << 16) | (0 << 8) | 255
        else:
            cap |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            ver = (4 << 24) | (5 << 16) | (0 << 8) | 255
        return self._tx.autopilot_version_encode(cap, ver, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                 0, 0, self.cfg.system_id, [0] * 18)

    def _landed_state(self) -> int:
        if self._landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self._nav == "takeoff":
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self._nav == "land":
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _battery_electrics(self) -> tuple[float, float]:
        """(pack millivolts, centiamps)."""
        mv = 4 * (3500.0 + 700.0 * self._battery / 100.0)
        amps = 15.0 + 5.0 * math.hypot(self._ve, self._vn) / self.cfg.max_speed_mps
        ca = (amps if self._armed else 0.5) * 100.0
        return mv, ca

    # ------------------------------------------------------------------ gas
    def _sample_gas(self) -> None:
        c = self.cfg
        if c.gas_rate_hz <= 0:
            return
        t = self.vehicle_time()
        if t < self._next_gas_t:
            return
        period = 1.0 / c.gas_rate_hz
        due = int((t - self._next_gas_t) / period) + 1
        if due > 1:
            self.gas_dropped += due - 1
            if self.gas_dropped == due - 1 or self.gas_dropped % 100 < due - 1:
                log.warning("gas sensor behind: dropped %d sample(s) (total %d)", due - 1,
                            self.gas_dropped)
        self._next_gas_t += due * period
        with self._lock:
            e, n = self._e, self._n
        try:
            value = float(self.env.gas(t, e, n))
        except Exception:
            self._warn_once("gas", "environment gas() failed; sample skipped")
            return
        if self._fault_active("gas_stop", t) is not None:
            return
        if self._fault_active("gas_freeze", t) is not None and math.isfinite(self._last_gas):
            value = self._last_gas
        spike = self._fault_active("gas_spike", t)
        if spike is not None:
            value += float(spike.params.get("value", 1000.0))
        if self._fault_active("gas_nan", t) is not None:
            value = math.nan
        self._last_gas = value if math.isfinite(value) else self._last_gas
        if not self._link_up.is_set():
            return
        self._send(self._tx.named_value_float_encode(self._tb_ms(t), c.gas_name.encode()[:10],
                                                     value))
        self.gas_sent += 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run a scripted vehicle with the built-in constant-wind, Gaussian-blob environment."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=14540, help="UDP port the agent listens on")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--gas-name", default="CO2")
    ap.add_argument("--gas-rate", type=float, default=2.0, help="Hz of vehicle time")
    ap.add_argument("--wind", type=float, nargs=2, default=(3.0, 0.0), metavar=("E", "N"),
                    help="wind toward east/north, m/s")
    ap.add_argument("--source", type=float, nargs=2, default=(40.0, 20.0), metavar=("E", "N"))
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = VehicleConfig(port=args.port, host=args.host, flavour=args.flavour,
                        speedup=args.speedup, gas_name=args.gas_name, gas_rate_hz=args.gas_rate)
    env = ConstantWindBlobEnv(wind_en=tuple(args.wind), source_en=tuple(args.source))
    log.info("scripted %s vehicle -> %s:%d, speedup %.1f", args.flavour, args.host, args.port,
             args.speedup)
    ScriptedVehicle(cfg, env).run_forever()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
