"""What a `MavsdkLink` hears: the MAVSDK Telemetry and MavlinkDirect callbacks (MAVSDK's
thread; each only updates state under the link's lock) and the `VehicleLink` reads over
that state (`state()`, the drains). Every sample on the vehicle clock (see
`agent.vehicle.mavsdk_link`); wind as the vector (east, north) m/s the air moves toward."""

from __future__ import annotations

import bisect
import logging
import math
import threading
from collections import deque
from typing import Any

from agent.vehicle import modes
from agent.vehicle.link import (
    Attitude,
    AutopilotWind,
    GasReading,
    Position,
    VehicleState,
    Velocity,
)
from agent.vehicle.modes import Mode

# the link's logger: one name for everything the MAVSDK link says
log = logging.getLogger("agent.vehicle.mavsdk_link")

FOREIGN_CLOCK_S = 2.0  # a component's time_boot_ms this far off the vehicle's is its own


class MavsdkTelemetry:
    """The state a `MavsdkLink` keeps from what it hears (guarded by `self._lock`, which
    the link creates), the callbacks that update it, and the reads over it."""

    gas_name: str
    _lock: threading.Lock
    _system: Any

    def _init_telemetry(self, buffer_len: int) -> None:
        # State (guarded by _lock).
        self._connected = False
        self._armed: bool | None = None
        self._in_air: bool | None = None
        self._flight_mode: str | None = None
        self._mode: Mode | None = None  # from the autopilot's HEARTBEAT
        self._health: Any = None
        self._battery: float | None = None
        self._position: Position | None = None
        self._home: Position | None = None  # from HOME_POSITION
        self._home_fallback: Position | None = None  # first position seen
        self._attitude: Attitude | None = None
        self._velocity: Velocity | None = None
        self._time_s: float | None = None
        self._vel_from_local = False
        self._vel_hist: deque[Velocity] = deque(maxlen=4096)
        # latest LOCAL_POSITION_NED: (t_s, north_m, east_m, down_m, vn, ve, vd m/s)
        self._heartbeats = 0
        self._local_ned: tuple[float, float, float, float, float, float, float] | None = None
        self._gas: deque[GasReading] = deque(maxlen=buffer_len)
        self.named_values_seen: dict[str, int] = {}  # every NAMED_VALUE_FLOAT name: count
        self._att: deque[Attitude] = deque(maxlen=buffer_len)
        self._wind: deque[AutopilotWind] = deque(maxlen=buffer_len)
        self._first_position = threading.Event()

    # ------------------------------------------------------------------ callbacks
    def _set(self, **kw: Any) -> None:
        with self._lock:
            for k, v in kw.items():
                setattr(self, k, v)

    def _on_connected(self, connected: bool, _ud: Any) -> None:
        if not connected:
            log.warning("vehicle link lost (no heartbeat)")
        elif not self._connected:
            log.info("vehicle link (re)established")
        self._set(_connected=bool(connected))

    def _on_battery(self, b: Any, _ud: Any) -> None:
        pct = b.remaining_percent
        if pct is None or not math.isfinite(pct) or pct < 0:
            return
        self._set(_battery=min(max(pct / 100.0, 0.0), 1.0))

    def _stamp(self, t_s: float) -> None:
        # Called under self._lock.
        if self._time_s is None or t_s > self._time_s:
            self._time_s = t_s

    def _on_heartbeat(self, f: dict[str, Any]) -> None:
        if int(f.get("autopilot", 8)) == 8:  # MAV_AUTOPILOT_INVALID: not a flight controller
            return
        m = modes.decode(int(f["autopilot"]), int(f.get("base_mode", 0)),
                         int(f.get("custom_mode", 0)))
        with self._lock:
            if m != self._mode:
                log.info("flight mode %s", m.name)
            self._mode = m
            self._heartbeats += 1

    def _on_attitude(self, f: dict[str, Any]) -> None:
        a = Attitude(f["time_boot_ms"] / 1000.0, f["roll"], f["pitch"], f["yaw"])
        with self._lock:
            self._attitude = a
            self._att.append(a)
            self._stamp(a.t_s)

    def _on_global_position(self, f: dict[str, Any]) -> None:
        t = f["time_boot_ms"] / 1000.0
        p = Position(t, f["lat"] / 1e7, f["lon"] / 1e7, f["alt"] / 1000.0,
                     f["relative_alt"] / 1000.0)
        with self._lock:
            self._position = p
            self._stamp(t)
            if self._home_fallback is None:
                self._home_fallback = Position(t, p.lat_deg, p.lon_deg,
                                               p.abs_alt_m - p.rel_alt_m, 0.0)
            if not self._vel_from_local:
                self._add_velocity(Velocity(t, f["vx"] / 100.0, f["vy"] / 100.0,
                                            f["vz"] / 100.0))
        self._first_position.set()

    def _on_local_position(self, f: dict[str, Any]) -> None:
        v = Velocity(f["time_boot_ms"] / 1000.0, f["vx"], f["vy"], f["vz"])
        with self._lock:
            self._local_ned = (v.t_s, f["x"], f["y"], f["z"], f["vx"], f["vy"], f["vz"])
            if not self._vel_from_local:
                self._vel_from_local = True
                self._vel_hist.clear()
            self._add_velocity(v)
            self._stamp(v.t_s)

    def _add_velocity(self, v: Velocity) -> None:
        # Called under self._lock; keeps _vel_hist sorted by time.
        if self._vel_hist and v.t_s < self._vel_hist[-1].t_s:
            if self._vel_hist[-1].t_s - v.t_s > 10.0:
                self._vel_hist.clear()  # vehicle clock restarted (reboot)
            else:
                return
        self._vel_hist.append(v)
        self._velocity = v

    def _on_home(self, f: dict[str, Any]) -> None:
        t = f.get("time_usec", 0) / 1e6
        with self._lock:
            t = t if t > 0 else (self._time_s or 0.0)
            self._home = Position(t, f["latitude"] / 1e7, f["longitude"] / 1e7,
                                  f["altitude"] / 1000.0, 0.0)

    def _on_named_value(self, f: dict[str, Any], compid: int = 1) -> None:
        """A NAMED_VALUE_FLOAT of the vehicle's system, any component. From the autopilot
        (component 0/1) time_boot_ms is the vehicle clock; from another component it is
        that component's own clock unless within `FOREIGN_CLOCK_S` of the vehicle's (a
        sensor that copies the autopilot's time): else the reading is stamped on arrival
        with the latest vehicle time seen, and it never moves the vehicle clock."""
        name = str(f.get("name", "")).rstrip("\x00").strip()
        with self._lock:
            self.named_values_seen[name] = self.named_values_seen.get(name, 0) + 1
        if name != self.gas_name:
            return
        raw = f.get("value")
        try:  # a NaN/inf reading arrives as null (JSON has no NaN): keep it, as NaN, so the
            value = float(raw)  # mission counts it as a bad reading, not a missing one
        except (TypeError, ValueError):
            value = math.nan
        t = f["time_boot_ms"] / 1000.0
        sysid = self._system.get_system_id() if self._system is not None else 1
        with self._lock:
            autopilot = compid in (0, 1)
            if not autopilot and self._time_s is not None \
                    and abs(t - self._time_s) > FOREIGN_CLOCK_S:
                t = self._time_s
            g = GasReading(t, name, value, f"{sysid}/{compid}")
            self._gas.append(g)
            if autopilot:
                self._stamp(g.t_s)

    def _on_wind(self, f: dict[str, Any]) -> None:
        # ArduPilot WIND: direction the wind comes FROM (deg), speed m/s. Ours: toward.
        d = math.radians(float(f["direction"]))
        s = float(f["speed"])
        with self._lock:
            t = self._time_s if self._time_s is not None else 0.0
            self._wind.append(AutopilotWind(t, -s * math.sin(d), -s * math.cos(d)))

    def _on_wind_cov(self, f: dict[str, Any]) -> None:
        # PX4 WIND_COV: wind_x north, wind_y east (m/s), the air's velocity over the ground,
        # i.e. already the direction the air moves toward. NaN (JSON null) = no estimate.
        try:
            north, east = float(f["wind_x"]), float(f["wind_y"])
        except (TypeError, ValueError, KeyError):
            return
        if not (math.isfinite(north) and math.isfinite(east)):
            return
        t = float(f.get("time_usec") or 0) / 1e6
        with self._lock:
            if t <= 0:
                t = self._time_s if self._time_s is not None else 0.0
            self._wind.append(AutopilotWind(t, east, north))

    # ------------------------------------------------------------------ VehicleLink reads
    def state(self) -> VehicleState:
        with self._lock:
            h = self._health
            home = self._home or self._home_fallback
            healthy = None
            if h is not None:
                healthy = bool(h.is_global_position_ok and h.is_local_position_ok
                               and h.is_armable and home is not None)
            return VehicleState(
                connected=self._connected,
                armed=self._armed,
                in_air=self._in_air,
                flight_mode=self._flight_mode,
                healthy=healthy,
                battery_remaining=self._battery,
                position=self._position,
                home=home,
                attitude=self._attitude,
                velocity=self._velocity,
                time_s=self._time_s,
                mode=self._mode,
                heartbeats=self._heartbeats,
            )

    def home_from_autopilot(self) -> bool:
        """True once home came from HOME_POSITION (not the first-position fallback)."""
        with self._lock:
            return self._home is not None

    def drain_gas(self) -> list[GasReading]:
        with self._lock:
            out = list(self._gas)
            self._gas.clear()
        return out

    def drain_attitude(self) -> list[tuple[Attitude, Velocity | None]]:
        with self._lock:
            atts = list(self._att)
            self._att.clear()
            vels = list(self._vel_hist)
        times = [v.t_s for v in vels]
        out: list[tuple[Attitude, Velocity | None]] = []
        for a in atts:
            out.append((a, _nearest(vels, times, a.t_s)))
        return out

    def drain_autopilot_wind(self) -> list[AutopilotWind]:
        with self._lock:
            out = list(self._wind)
            self._wind.clear()
        return out


def _nearest(vels: list[Velocity], times: list[float], t: float) -> Velocity | None:
    if not vels:
        return None
    i = bisect.bisect_left(times, t)
    if i == 0:
        return vels[0]
    if i >= len(vels):
        return vels[-1]
    before, after = vels[i - 1], vels[i]
    return before if t - before.t_s <= after.t_s - t else after
