"""An in-process vehicle implementing `agent.vehicle.link.VehicleLink`, for mission-loop tests
and fast evaluation runs: no MAVLink; the scripted MAVLink vehicle's own dynamics
(`sim_harness.vehicle.dynamics.PointMassQuad`: square-root position controller with speed,
acceleration and jerk limits, braking transient on arrival) and its attitude from the
airframe's drag/thrust balance (`Airframe`, never the agent's wind calibration), so a
mission test that recovers the wind from the attitude is not circular.

Clock: the vehicle clock runs `speedup` times faster than the wall (time spent computing the
truth plume excluded, so a slow truth never makes it jump), or, with `lockstep_s`, advances
by that much at each `drain_gas()` (the mission drains the sensor once per poll of its wait
and hover loops; reading the clock does not move it): then a mission is bit-reproducible
whatever the machine's load, and the agent's compute time costs no vehicle time (an
infinitely fast companion computer).

Modes: PX4's, with the agent's goto in OFFBOARD (as over MAVLink); `flight_mode` carries
MAVSDK's names (READY, TAKEOFF, HOLD, OFFBOARD, LAND, RETURN_TO_LAUNCH, POSCTL, ...),
`VehicleState.mode` the raw PX4 mode (AUTO.LOITER, OFFBOARD, AUTO.LAND, AUTO.RTL, POSCTL,
...). Hold (the agent's or a pilot's HOLD, POSCTL) brakes to the stopping point and holds
it; ALTCTL, STABILIZED, MANUAL, ACRO hold the altitude at level attitude, so the wind
carries the vehicle; LAND descends where it stopped; RETURN_TO_LAUNCH flies home and lands.

Gas: the environment's reading at the vehicle's position every 1/gas_rate_hz; with
`gas_rise_s` / `gas_decay_s` a lagged sensor (`vehicle.gas.SensorLag`, the truth's own
code): its element meets `env.concentration` along the path at gas_lag_rate_hz (legs
included) and a reading is `env.noisy` of the element's value.

Test hooks: `pilot_mode(mode)` (a pilot's mode switch, MAVSDK name), `link_up` (False =
link lost, True = back), `battery` (set the remaining fraction; None: no battery reported),
`deny` / `ignore` (command kinds to deny / leave unanswered), `fail` (command kind ->
the exception it raises: an autopilot driver's own bug), `ignore_speed` (fly at
`max_speed_mps` whatever speed the goto asks for, like an autopilot that ignores
DO_CHANGE_SPEED), `gps_offset` (east, north m added to the reported position; like an
autopilot trusting a bad GPS, the controller then steers the *reported* position to the
target, so the vehicle itself moves by minus the offset), `airframe` (the vehicle's drag:
e.g. a stiffer one than the agent's calibration assumes), `text_fault` ("refuse" / "raise":
the STATUSTEXT send fails); `status_texts` records the lines the agent sent.
"""

from __future__ import annotations

import math
import time

import numpy as np

from agent.io.geo import Origin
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

from .vehicle.dynamics import Airframe, Limits, PointMassQuad
from .vehicle.gas import SensorLag, lagged_reading

PHYSICS_DT_S = 0.02
# MAVSDK flight-mode names -> PX4 (main, sub) modes, for the HEARTBEAT-level `mode`
_PX4 = {"READY": (4, 1), "TAKEOFF": (4, 2), "HOLD": (4, 3), "MISSION": (4, 4),
        "RETURN_TO_LAUNCH": (4, 5), "LAND": (4, 6), "MANUAL": (1, 0), "ALTCTL": (2, 0),
        "POSCTL": (3, 0), "ACRO": (5, 0), "OFFBOARD": (6, 0), "STABILIZED": (7, 0)}
_DRIFT = {"ALTCTL", "STABILIZED", "MANUAL", "ACRO"}
_LAND = {"LAND"}
_RTL = {"RETURN_TO_LAUNCH"}


class InProcessVehicle:
    def __init__(self, env, origin: Origin, start_en=(0.0, 0.0), *, home_abs_alt_m=50.0,
                 speedup: float = 50.0, max_speed_mps: float = 5.0, accel_mps2: float = 2.0,
                 climb_mps: float = 2.0, gas_name: str = "CO2", gas_rate_hz: float = 2.0,
                 attitude_rate_hz: float = 5.0, battery_per_s: float = 1.0 / 1800,
                 attitude_noise_deg: float = 0.2, roll_bias_deg: float = 0.15,
                 airframe: Airframe | None = None, in_air: bool = False, seed: int = 0,
                 step_s: float = 0.1, lockstep_s: float | None = None,
                 autopilot_wind: bool = False, gas_rise_s: float = 0.0,
                 gas_decay_s: float = 0.0, gas_lag_rate_hz: float = 10.0):
        if lockstep_s is not None and not lockstep_s >= step_s:
            raise ValueError(f"lockstep_s must be >= step_s ({step_s} s), not {lockstep_s}")
        self.env, self.origin = env, origin
        self.home_en = np.asarray(start_en, dtype=float)
        self.home_alt = home_abs_alt_m
        self.speedup = speedup
        self.vmax = max_speed_mps  # the fastest it flies (and its speed when it ignores ours)
        self.gas_name, self.gas_dt = gas_name, 1.0 / gas_rate_hz
        # a lagged sensor (vehicle.gas.SensorLag): fed env.concentration along the path
        self.gas_lag = (SensorLag(gas_rise_s, gas_decay_s, gas_lag_rate_hz)
                        if gas_rise_s > 0 or gas_decay_s > 0 else None)
        self.att_dt = 1.0 / attitude_rate_hz
        self.drain = battery_per_s
        self.att_noise = math.radians(attitude_noise_deg)
        self.roll_bias = math.radians(roll_bias_deg)
        self.rng = np.random.default_rng(seed)
        self.step_s = step_s
        self.lockstep_s = lockstep_s
        self.quad = PointMassQuad(airframe or Airframe(),
                                  Limits(accel_mps2=accel_mps2, climb_mps=climb_mps),
                                  float(self.home_en[0]), float(self.home_en[1]))
        self.target: np.ndarray | None = None  # east, north, up of the reported position
        self.speed = max_speed_mps  # the commanded ground speed, m/s
        self.ignore_speed = False
        self.mode = "HOLD" if in_air else "READY"
        self.armed = in_air
        self.in_air = in_air
        if in_air:
            self.quad.u = 4.0
            self.target = self.pos.copy()
        self.battery = 1.0
        self.link_up = True
        self.deny: set[str] = set()
        self.ignore: set[str] = set()
        self.fail: dict[str, Exception] = {}
        self.gps_offset = np.zeros(2)
        self.t = 0.0
        self._wall0: float | None = None
        self._next_gas = self._next_att = 0.0
        self._gas: list[GasReading] = []
        self._att: list = []
        self._last_att: tuple = (None, None)  # the latest (attitude, velocity), kept on drains
        self._autopilot_wind: list[AutopilotWind] = []
        # the autopilot's own wind estimate: none by default, as PX4 SIH (and ArduCopter
        # without drag fusion, whose WIND is 0 and which the agent ignores); True: the exact
        # truth, for tests of how the agent uses or checks such an estimate
        self.autopilot_wind = autopilot_wind
        self.commands: list[str] = []
        # STATUSTEXT the agent sent, (vehicle t_s, severity, text); `text_fault`: None,
        # "refuse" (send_status_text returns False) or "raise" (it raises: a broken link)
        self.status_texts: list[tuple[float, int, str]] = []
        self.text_fault: str | None = None

    @property
    def airframe(self) -> Airframe:
        return self.quad.airframe

    @airframe.setter
    def airframe(self, value: Airframe) -> None:
        self.quad.airframe = value

    @property
    def pos(self) -> np.ndarray:
        """Truth position, east/north/up m (a copy)."""
        return np.array([self.quad.e, self.quad.n, self.quad.u])

    @property
    def vel(self) -> np.ndarray:
        return np.array([self.quad.ve, self.quad.vn, self.quad.vu])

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
        n = max(1, math.ceil(dt / PHYSICS_DT_S - 1e-9))
        for _ in range(n):
            self._physics(dt / n)
        self.t += dt
        if self.battery is not None:  # None: a vehicle that reports no battery
            self.battery = max(0.0, self.battery - self.drain * dt * (1 + 0.5 * self.in_air))
        if self.t >= self._next_att:
            self._next_att += self.att_dt
            self._last_att = self._attitude()
            self._att.append(self._last_att)
            if self.in_air and self.autopilot_wind:
                we, wn = self.env.wind(self.t)
                self._autopilot_wind.append(AutopilotWind(self.t, we, wn))
        lag, e, n = self.gas_lag, float(self.quad.e), float(self.quad.n)
        if lag is not None and lag.due(self.t):
            lag.track(self.t, float(self.env.concentration(self.t, [e], [n])[0]))
        if self.t >= self._next_gas:
            self._next_gas += self.gas_dt
            g = (self.env.gas(self.t, e, n) if lag is None else
                 lagged_reading(self.env, lag, self.t, e, n))
            self._gas.append(GasReading(self.t, self.gas_name, float(g)))

    def _physics(self, dt: float) -> None:
        q = self.quad
        if not self.in_air or self.target is None:
            return
        wind = self.env.wind(self.t)
        te, tn = self.target[0] - self.gps_offset[0], self.target[1] - self.gps_offset[1]
        landing = self.mode in _LAND or (self.mode in _RTL and self.target[2] < 0)
        vz = -(q.limits.land_mps if q.u < 3.0 else q.limits.descent_mps) if landing else None
        speed = self.vmax if self.ignore_speed else min(self.vmax, self.speed)
        q.step(dt, wind, (te, tn, float(self.target[2])), speed, vz=vz,
               free=self.mode in _DRIFT)
        if self.mode in _RTL and self.target[2] >= 0:
            if math.hypot(te - q.e, tn - q.n) < 0.5 and q.ground_speed() < 0.5:
                self.target = np.array([self.target[0], self.target[1], -1.0])
        if landing and q.u <= 0.0:
            q.rest_on_ground()
            self.in_air, self.armed, self.mode, self.target = False, False, "READY", None
        elif q.u < 0.0:
            q.u, q.vu = 0.0, max(q.vu, 0.0)

    def _attitude(self):
        q = self.quad
        roll, pitch = q.roll_pitch() if self.in_air else (0.0, 0.0)
        roll += self.roll_bias + self.att_noise * self.rng.standard_normal()
        pitch += self.att_noise * self.rng.standard_normal()
        att = Attitude(self.t, float(roll), float(pitch), float(q.yaw))
        vel = Velocity(self.t, float(q.vn), float(q.ve), float(-q.vu))
        return att, vel

    def _estimate(self) -> np.ndarray:
        """Where the vehicle believes it is (the reported position), east/north/up."""
        return self.pos + np.array([*self.gps_offset, 0.0])

    def _hold_target(self) -> np.ndarray:
        """The stopping point (reported frame): braking at the leg deceleration."""
        se, sn = self.quad.stopping_point(self.quad.limits.accel_mps2)
        est = self._estimate()
        return np.array([est[0] + se - self.quad.e, est[1] + sn - self.quad.n, est[2]])

    # ---- VehicleLink ------------------------------------------------------------------
    async def connect(self, timeout_s: float) -> None:
        if not self.link_up:
            raise LinkError(f"no heartbeat within {timeout_s} s")
        self._wall0 = time.monotonic()

    def _position(self) -> Position:
        e, n, u = self._estimate()
        lat, lon = self.origin.to_wgs84(float(e), float(n))
        return Position(self.t, lat, lon, self.home_alt + float(u), float(u))

    def state(self) -> VehicleState:
        self._advance()
        if not self.link_up:
            return VehicleState(connected=False, armed=None, in_air=None, flight_mode=None,
                                healthy=None, battery_remaining=None, position=None,
                                home=None, attitude=None, velocity=None, time_s=self.t)
        lat, lon = self.origin.to_wgs84(*self.home_en)
        home = Position(0.0, lat, lon, self.home_alt, 0.0)
        att, vel = self._last_att
        main, sub = _PX4[self.mode]
        mode = modes.decode(modes.AUTOPILOT_PX4, 1, main << 16 | sub << 24)
        return VehicleState(connected=True, armed=self.armed, in_air=self.in_air,
                            flight_mode=self.mode, healthy=True,
                            battery_remaining=self.battery, position=self._position(),
                            home=home, attitude=att, velocity=vel, time_s=self.t, mode=mode)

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
        return self._take("_autopilot_wind")

    def _cmd(self, kind: str) -> None:
        self._advance()
        self.commands.append(kind)
        if not self.link_up:
            raise LinkError(f"{kind}: no answer (link down)")
        if kind in self.deny:
            raise LinkError(f"{kind}: denied by the vehicle")
        if kind in self.ignore:
            raise LinkError(f"{kind}: no answer (command not acknowledged)")
        if kind in self.fail:
            raise self.fail[kind]

    async def arm(self) -> None:
        self._cmd("arm")
        self.armed = True

    async def takeoff(self, rel_alt_m: float) -> None:
        self._cmd("takeoff")
        if not self.armed:
            raise LinkError("takeoff: denied (not armed)")
        self.in_air, self.mode = True, "TAKEOFF"
        self.target = np.array([*self._estimate()[:2], rel_alt_m])
        self.mode = "HOLD"

    async def goto(self, lat_deg, lon_deg, abs_alt_m, speed_mps, yaw_deg=0.0) -> None:
        """Fly to the point at speed_mps (capped at max_speed_mps) and hold, in OFFBOARD."""
        self._cmd("goto")
        e, n = self.origin.to_local(lat_deg, lon_deg)
        self.mode = "OFFBOARD"
        self.speed = float(speed_mps)
        self.target = np.array([e, n, abs_alt_m - self.home_alt])

    async def hold(self) -> None:
        self._cmd("hold")
        self.mode, self.target = "HOLD", self._hold_target()

    async def disarm(self) -> None:
        self._cmd("disarm")
        if self.in_air:
            raise LinkError("disarm: denied (in the air)")
        self.armed = False

    async def land(self) -> None:
        self._cmd("land")
        self.mode = "LAND"
        self.target = np.array([*self._hold_target()[:2], -1.0])

    async def return_to_launch(self) -> None:
        self._cmd("rtl")
        self.mode = "RETURN_TO_LAUNCH"
        self.speed = self.vmax
        self.target = np.array([*self.home_en, self.quad.u])

    def send_status_text(self, text: str, severity: int) -> bool:
        if self.text_fault == "raise":
            raise LinkError("status text: link broken (test fault)")
        if self.text_fault == "refuse" or not self.link_up:
            return False
        self.status_texts.append((self.t, int(severity), str(text)))
        return True

    async def close(self) -> None:
        pass

    # ---- test hooks ---------------------------------------------------------------------
    def pilot_mode(self, mode: str) -> None:
        """A pilot's switch (MAVSDK name of a PX4 mode): hold, drift, land or return."""
        if mode not in _PX4:
            raise ValueError(f"pilot_mode {mode!r}: use one of {', '.join(sorted(_PX4))}")
        self._advance()
        self.mode = mode
        if mode in _RTL:
            self.target = np.array([*self.home_en, self.quad.u])
        elif mode in _LAND:
            self.target = np.array([*self._hold_target()[:2], -1.0])
        elif self.in_air:
            self.target = self._hold_target()

    def local_position(self) -> tuple[float, float, float]:
        self._advance()
        return float(self.quad.e), float(self.quad.n), float(self.quad.u)
