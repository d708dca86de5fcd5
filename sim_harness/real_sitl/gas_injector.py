"""A gas sensor on the vehicle as its own MAVLink component: readings of the project's own
truth plume at the vehicle's position, sent as NAMED_VALUE_FLOAT.

Autopilot-agnostic (ArduPilot or PX4): it asks for GLOBAL_POSITION_INT on its own connection
(MAV_CMD_SET_MESSAGE_INTERVAL), and for every `1 / rate_hz` seconds of the *vehicle's* clock
it evaluates `env.gas(t, east, north)` (t = the position's time_boot_ms / 1000; east/north =
local metres about `origin`) and sends it with that time_boot_ms, from system `sysid`,
component `compid` (MAV_COMP_ID_PERIPHERAL 158 by default), as a companion sensor would.
Pacing by the vehicle clock keeps the readings per hover the same at any SITL speed-up and
on any machine load.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402 - MAVLINK20 must be set before the import

from agent.io.geo import Origin  # noqa: E402

MSG_GLOBAL_POSITION_INT = 33
CMD_SET_MESSAGE_INTERVAL = 511


@dataclass
class InjectorStats:
    sent: int = 0
    first_t_s: float | None = None
    last_t_s: float | None = None
    max_value: float | None = None
    errors: int = 0
    last_error: str | None = None


class GasInjector:
    """url: pymavlink connection string to the vehicle (e.g. ``tcp:127.0.0.1:5761``).
    env: anything with ``gas(t_s, east_m, north_m) -> float`` (sensor units, ambient
    included), e.g. `sim_harness.scenario.TruthEnvironment`. name: the NAMED_VALUE_FLOAT
    name (the site config's sensor.name). rate_hz: readings per second of vehicle clock."""

    def __init__(self, url: str, env, origin: Origin, name: str, rate_hz: float = 2.0,
                 sysid: int = 1, compid: int = 158, *, vehicle_compid: int = 1,
                 position_rate_hz: float = 10.0, heartbeat: bool = True) -> None:
        if rate_hz <= 0 or position_rate_hz < rate_hz:
            raise ValueError("need 0 < rate_hz <= position_rate_hz")
        if len(name.encode()) > 10:
            raise ValueError(f"NAMED_VALUE_FLOAT names hold 10 characters, not {name!r}")
        self.url = url
        self.env = env
        self.origin = origin
        self.name = name
        self.rate_hz = float(rate_hz)
        self.sysid = int(sysid)
        self.compid = int(compid)
        self.vehicle_compid = int(vehicle_compid)
        self.position_rate_hz = float(position_rate_hz)
        self.heartbeat = heartbeat
        self.stats = InjectorStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn = None
        self._next_t: float | None = None

    def start(self) -> None:
        """Connect and start sending (a background thread); returns at once."""
        self._conn = mavutil.mavlink_connection(self.url, source_system=self.sysid,
                                                source_component=self.compid,
                                                dialect="ardupilotmega", autoreconnect=True)
        self._thread = threading.Thread(target=self._run, name="gas-injector", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread and close the connection. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def _request_position(self) -> None:
        self._conn.mav.command_long_send(self.sysid, self.vehicle_compid,
                                         CMD_SET_MESSAGE_INTERVAL, 0, MSG_GLOBAL_POSITION_INT,
                                         1e6 / self.position_rate_hz, 0, 0, 0, 0, 0)

    def _run(self) -> None:
        conn = self._conn
        last_req = last_hb = 0.0
        last_pos_wall = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_hb >= 1.0 and self.heartbeat:
                conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                        mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                        mavutil.mavlink.MAV_STATE_ACTIVE)
                last_hb = now
            if now - last_pos_wall > 2.0 and now - last_req > 2.0:  # (re)ask for positions
                self._request_position()
                last_req = now
            m = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != self.sysid \
                    or m.get_srcComponent() != self.vehicle_compid:
                continue
            last_pos_wall = time.monotonic()
            self._on_position(m)

    def _on_position(self, m) -> None:
        t = m.time_boot_ms / 1000.0
        if self._next_t is not None and t < self._next_t - 1.0 / self.rate_hz:
            self._next_t = None  # the vehicle clock went back (reboot)
        if self._next_t is not None and t < self._next_t:
            return
        self._next_t = t + 1.0 / self.rate_hz if self._next_t is None else max(
            self._next_t + 1.0 / self.rate_hz, t)
        east, north = self.origin.to_local(m.lat / 1e7, m.lon / 1e7)
        try:
            value = float(self.env.gas(t, east, north))
        except Exception as e:  # a broken truth is counted and reported, the thread goes on
            self.stats.errors += 1
            self.stats.last_error = repr(e)
            return
        self._conn.mav.named_value_float_send(m.time_boot_ms, self.name.encode(), value)
        s = self.stats
        s.sent += 1
        s.first_t_s = t if s.first_t_s is None else s.first_t_s
        s.last_t_s = t
        s.max_value = value if s.max_value is None else max(s.max_value, value)
