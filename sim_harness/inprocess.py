"""An in-process vehicle implementing `agent.vehicle.link.VehicleLink`, for mission-loop tests and
fast evaluation runs: no MAVLink, the same point-mass dynamics and drag-tilt model as the
scripted MAVLink vehicle, a vehicle clock running `speedup` times faster than the wall
(time spent computing the truth plume excluded, so a slow truth never makes it jump), or,
with `lockstep_s`, advancing by that much at each `drain_gas()` (the mission drains the
sensor once per poll of its wait and hover loops; reading the clock does not move it):
then a mission is bit-reproducible whatever the machine's load, and the agent's compute
time costs no vehicle time (an infinitely fast companion computer).

Modes: PX4's, with the agent's goto in OFFBOARD (as over MAVLink); `flight_mode` carries
MAVSDK's names (HOLD, OFFBOARD, LAND, RETURN_TO_LAUNCH, POSCTL, ...), `VehicleState.mode` the
raw PX4 mode (AUTO.LOITER, OFFBOARD, AUTO.LAND, AUTO.RTL, POSCTL, ...).

Test hooks: `pilot_mode(mode)` (a pilot's mode switch, MAVSDK name), `link_up` (False =
link lost, True = back), `battery` (set the remaining fraction), `deny` / `ignore` (command
kinds to deny / leave unanswered), `ignore_speed` (fly at `max_speed_mps` whatever speed the
goto asks for, like an autopilot that ignores DO_CHANGE_SPEED), `gps_offset` (east, north m
added to the reported position; like an autopilot trusting a bad GPS, the controller then
steers the *reported* position to the target, so the vehicle itself moves by minus the
offset).
"""

from __future__ import annotations

import math
import time

import numpy as np

from agent.io.geo import Origin
from agent.science.wind import WindCalibration, attitude_for_wind
from agent.vehicle import modes
from agent.vehicle.link import (
    Attitude,
    AutopilotWind,
    GasReading,
    LinkError,
    Position,
    VehicleState,
    Velocity,
)

G = 9.81
# MAVSDK flight-mode names -> PX4 (main, sub) modes, for the HEARTBEAT-level `mode`
_PX4 = {"READY": (4, 1), "TAKEOFF": (4, 2), "HOLD": (4, 3), "MISSION": (4, 4),
        "RETURN_TO_LAUNCH": (4, 5), "LAND": (4, 6), "MANUAL": (1, 0), "ALTCTL": (2, 0),
        "POSCTL": (3, 0), "ACRO": (5, 0), "OFFBOARD": (6, 0), "STABILIZED": (7, 0)}


class InProcessVehicle:
    def __init__(self, env, origin: Origin, start_en=(0.0, 0.0), *, home_abs_alt_m=50.0,
                 speedup: float = 50.0, max_speed_mps: float = 5.0, accel_mps2: float = 2.0,
                 climb_mps: float = 2.0, gas_name: str = "CO2", gas_rate_hz: float = 2.0,
                 attitude_rate_hz: float = 5.0, battery_per_s: float = 1.0 / 1800,
                 attitude_noise_deg: float = 0.2, in_air: bool = False, seed: int = 0,
                 step_s: float = 0.1, lockstep_s: float | None = None):
        if lockstep_s is not None and not lockstep_s >= step_s:
            raise ValueError(f"lockstep_s must be >= step_s ({step_s} s), not {lockstep_s}")
        self.env, self.origin = env, origin
        self.home_en = np.asarray(start_en, dtype=float)
        self.home_alt = home_abs_alt_m
        self.speedup = speedup
        self.vmax, self.amax, self.climb = max_speed_mps, accel_mps2, climb_mps
        self.gas_name, self.gas_dt = gas_name, 1.0 / gas_rate_hz
        self.att_dt = 1.0 / attitude_rate_hz
        self.drain = battery_per_s
        self.att_noise = math.radians(attitude_noise_deg)
        self.cal = WindCalibration()
        self.rng = np.random.default_rng(seed)
        self.step_s = step_s
        self.lockstep_s = lockstep_s
        self.pos = np.array([*self.home_en, 0.0])  # east, north, up (m, local)
        self.vel = np.zeros(3)
        self.target = None
        self.speed = max_speed_mps  # the commanded ground speed, m/s
        self.ignore_speed = False
        self.mode = "HOLD" if in_air else "READY"
        self.armed = in_air
        self.in_air = in_air
        if in_air:
            self.pos[2] = 4.0
            self.target = self.pos.copy()
        self.battery = 1.0
        self.link_up = True
        self.deny: set[str] = set()
        self.ignore: set[str] = set()
        self.gps_offset = np.zeros(2)
        self.t = 0.0
        self._wall0: float | None = None
        self._next_gas = self._next_att = 0.0
        self._gas: list[GasReading] = []
        self._att: list = []
        self._last_att: tuple = (None, None)  # the latest (attitude, velocity), kept on drains
        self._apw: list[AutopilotWind] = []
        self.commands: list[str] = []

    # ---- clock and physics ------------------------------------------------------------
    def _advance(self, tick: bool = False) -> None:
        if self._wall0 is None:
            return
        if self.lockstep_s is not None:
            if tick:
                t_now = self.t + self.lockstep_s
                while self.t + self.step_s <= t_now + 1e-9:
                    self._step(self.step_s)
            return
        wall = time.monotonic()
        t_now = (wall - self._wall0) * self.speedup
        while self.t + self.step_s <= t_now:
            self._step(self.step_s)
        # the vehicle's own computing (the truth plume) does not count as elapsed time
        self._wall0 += time.monotonic() - wall

    def _step(self, dt: float) -> None:
        self.t += dt
        if self.in_air and self.target is not None:
            d = self.target - self.pos
            d[:2] -= self.gps_offset
            dist = float(np.hypot(d[0], d[1]))
            want = np.zeros(3)
            if dist > 1e-3:
                sp = min(self.vmax if self.ignore_speed else min(self.vmax, self.speed),
                         math.sqrt(2 * self.amax * dist))
                want[:2] = d[:2] / dist * sp
            want[2] = float(np.clip(d[2], -self.climb, self.climb))
            dv = want - self.vel
            dvh = float(np.hypot(dv[0], dv[1]))
            lim = self.amax * dt
            if dvh > lim:
                dv[:2] *= lim / dvh
            self.vel += dv
            self.pos += self.vel * dt
            if self.mode == "RETURN_TO_LAUNCH" and dist < 0.5 and d[2] >= -0.5:
                self.target = np.array([self.pos[0], self.pos[1], -1.0])
            if self.mode in ("LAND", "RETURN_TO_LAUNCH") and self.pos[2] <= 0.05 and d[2] < 0:
                self.pos[2], self.vel[:] = 0.0, 0.0
                self.in_air, self.armed, self.mode, self.target = False, False, "READY", None
        if self.battery is not None:  # None: a vehicle that reports no battery
            self.battery = max(0.0, self.battery - self.drain * dt * (1 + 0.5 * self.in_air))
        if self.t >= self._next_att:
            self._next_att += self.att_dt
            self._last_att = self._attitude()
            self._att.append(self._last_att)
            if self.in_air:
                we, wn = self.env.wind(self.t)
                self._apw.append(AutopilotWind(self.t, we, wn))
        if self.t >= self._next_gas:
            self._next_gas += self.gas_dt
            g = self.env.gas(self.t, float(self.pos[0]), float(self.pos[1]))
            self._gas.append(GasReading(self.t, self.gas_name, float(g)))

    def _attitude(self):
        we, wn = self.env.wind(self.t) if self.in_air else (0.0, 0.0)
        ae, an = we - self.vel[0], wn - self.vel[1]  # air relative to the vehicle
        roll, pitch = attitude_for_wind(ae, an, 0.0, self.cal)
        roll += self.att_noise * self.rng.standard_normal()
        pitch += self.att_noise * self.rng.standard_normal()
        att = Attitude(self.t, float(roll), float(pitch), 0.0)
        vel = Velocity(self.t, float(self.vel[1]), float(self.vel[0]), float(-self.vel[2]))
        return att, vel

    def _estimate(self) -> np.ndarray:
        """Where the vehicle believes it is (the reported position), east/north/up."""
        return self.pos + np.array([*self.gps_offset, 0.0])

    # ---- VehicleLink ------------------------------------------------------------------
    async def connect(self, timeout_s: float) -> None:
        if not self.link_up:
            raise LinkError(f"no heartbeat within {timeout_s} s")
        self._wall0 = time.monotonic()

    def _position(self) -> Position:
        lat, lon = self.origin.to_wgs84(float(self.pos[0] + self.gps_offset[0]),
                                        float(self.pos[1] + self.gps_offset[1]))
        return Position(self.t, lat, lon, self.home_alt + float(self.pos[2]), float(self.pos[2]))

    def state(self) -> VehicleState:
        self._advance()
        if not self.link_up:
            return VehicleState(False, None, None, None, None, None, None, None, None, None,
                                self.t)
        lat, lon = self.origin.to_wgs84(*self.home_en)
        home = Position(0.0, lat, lon, self.home_alt, 0.0)
        att, vel = self._last_att
        main, sub = _PX4[self.mode]
        mode = modes.decode(modes.AUTOPILOT_PX4, 1, main << 16 | sub << 24)
        return VehicleState(True, self.armed, self.in_air, self.mode, True, self.battery,
                            self._position(), home, att, vel, self.t, mode=mode)

    def modes_after(self, command: str) -> frozenset[str]:
        return modes.modes_after("PX4", command)

    def _take(self, name, tick: bool = False):
        self._advance(tick)
        items = getattr(self, name)
        setattr(self, name, [])
        return items if self.link_up else []

    def drain_gas(self):
        return self._take("_gas", tick=True)

    def drain_attitude(self):
        return self._take("_att")

    def drain_autopilot_wind(self):
        return self._take("_apw")

    def _cmd(self, kind: str) -> None:
        self._advance()
        self.commands.append(kind)
        if not self.link_up:
            raise LinkError(f"{kind}: no answer (link down)")
        if kind in self.deny:
            raise LinkError(f"{kind}: denied by the vehicle")
        if kind in self.ignore:
            raise LinkError(f"{kind}: no answer (command not acknowledged)")

    async def arm(self) -> None:
        self._cmd("arm")
        self.armed = True

    async def takeoff(self, rel_alt_m: float) -> None:
        self._cmd("takeoff")
        if not self.armed:
            raise LinkError("takeoff: denied (not armed)")
        self.in_air, self.mode = True, "TAKEOFF"
        self.target = np.array([self.pos[0], self.pos[1], rel_alt_m])
        self.mode = "HOLD"

    async def goto(self, lat_deg, lon_deg, abs_alt_m, speed_mps, yaw_deg=0.0) -> None:
        self._cmd("goto")
        e, n = self.origin.to_local(lat_deg, lon_deg)
        self.mode = "OFFBOARD"
        self.speed = float(speed_mps)
        self.target = np.array([e, n, abs_alt_m - self.home_alt])

    async def hold(self) -> None:
        self._cmd("hold")
        self.mode, self.target = "HOLD", self._estimate()

    async def disarm(self) -> None:
        self._cmd("disarm")
        if self.in_air:
            raise LinkError("disarm: denied (in the air)")
        self.armed = False

    async def land(self) -> None:
        self._cmd("land")
        self.mode = "LAND"
        self.target = np.array([*self._estimate()[:2], -1.0])

    async def return_to_launch(self) -> None:
        self._cmd("rtl")
        self.mode = "RETURN_TO_LAUNCH"
        self.target = np.array([*self.home_en, self.pos[2]])

    async def close(self) -> None:
        pass

    # ---- test hooks ---------------------------------------------------------------------
    def pilot_mode(self, mode: str) -> None:
        self._advance()
        self.mode = mode
        self.target = self._estimate()

    def local_position(self) -> tuple[float, float, float]:
        self._advance()
        return float(self.pos[0]), float(self.pos[1]), float(self.pos[2])
