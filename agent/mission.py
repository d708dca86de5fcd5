"""The mission loop: read, estimate, simulate, score, plan, fly.

One waypoint at a time: fly there, hover `flight.hover_s` (vehicle clock), collect gas
readings and attitude, estimate the wind, advance the simulation to now (incrementally),
update the posterior, choose the next waypoint, until converged or out of budget; then
the end action. Everything is appended to `flight.jsonl` as it happens.

Safety rules enforced here: every target inside the geofence and within one leg; the pilot
wins (a flight mode the agent did not command ends its control: no further commands);
battery, flight-time and link-loss budgets end the mission with the configured action.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import Config, fence_box
from .flightlog import FlightLog
from .geo import Origin
from .link import LinkError, VehicleLink
from .localize import write_outputs
from .ogs import OneShotGridSearch, Posterior
from .planner import choose_next, constrain
from .wind import WindCalibration, WindSeries, WindTracker

# Modes the vehicle may report while following each of our commands (MAVSDK FlightMode
# names; ArduCopter GUIDED is reported as OFFBOARD). Any other mode = the pilot took over.
_SEARCH = {"HOLD", "OFFBOARD"}
_MODES_AFTER = {
    "arm": _SEARCH | {"READY", "TAKEOFF"},
    "takeoff": _SEARCH | {"READY", "TAKEOFF"},
    "goto": _SEARCH,
    "hold": _SEARCH,
    "land": {"LAND"} | _SEARCH,
    "rtl": {"RETURN_TO_LAUNCH", "LAND"} | _SEARCH,
}


class MissionEnd(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Ends the search; `reason` goes to result.json, `command_end` says whether the end
    action may still be sent (not after the pilot took over or the link died)."""

    def __init__(self, reason: str, message: str, command_end: bool = True):
        super().__init__(message)
        self.reason = reason
        self.command_end = command_end


@dataclass
class Hover:
    t_start_s: float
    t_end_s: float
    east_m: float
    north_m: float
    t_s: np.ndarray
    gas: np.ndarray
    rejected: int


@dataclass
class MissionState:
    phase: str = "connect"
    iteration: int = 0
    distance_m: float = 0.0
    t_takeoff_s: float | None = None
    last_gas: float | None = None
    post: Posterior | None = None
    path: list = field(default_factory=list)
    waypoints: list = field(default_factory=list)
    map_history: list = field(default_factory=list)


class Mission:
    """Runs one mission on a VehicleLink. `display` (optional) gets `update(mission)`."""

    def __init__(self, cfg: Config, link: VehicleLink, run_dir: str | Path, display=None,
                 poll_s: float = 0.02, backend: str = "numba"):
        self.cfg = cfg
        self.link = link
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if (self.run_dir / "flight.jsonl").exists():
            raise FileExistsError(f"{self.run_dir / 'flight.jsonl'} exists: a run directory "
                                  "holds one mission; choose a new --run-dir")
        self.log = FlightLog(self.run_dir / "flight.jsonl")
        self.origin = Origin(cfg.site.origin.lat, cfg.site.origin.lon)
        self.fence = fence_box(cfg)
        self.cal = WindCalibration.from_config(cfg.wind)
        self.display = display
        self.poll_s = poll_s
        self.backend = backend
        self.s = MissionState()
        self.ogs: OneShotGridSearch | None = None
        self.wind = WindSeries.from_samples([], [], [])
        self.tracker = WindTracker(self.cal, cfg.wind.window_s, cfg.wind.max_accel_mps2,
                                   math.radians(cfg.wind.max_tilt_deg))
        self._apw: list = []
        self.home_abs_alt: float | None = None
        self._mode_ok: set[str] = set(_SEARCH)
        self._mode_next: set[str] | None = None
        self._pilot_check = False

    # ---- the loop, top to bottom -------------------------------------------------------
    async def run(self) -> dict:
        cfg = self.cfg
        self.log.append("config", None, config=cfg.to_dict())
        end: MissionEnd | None = None
        try:
            await self._connect()
            await self._take_off_or_require_airborne()
            queue = [tuple(map(float, wp)) for wp in cfg.flight.start_waypoints]
            while True:
                planned = not queue  # an iteration = a hover after the start waypoints
                target = queue.pop(0) if queue else self._plan()
                await self._fly_to(target)
                hover = await self._hover()                       # read
                self._record(hover)                               # estimate wind
                post = self._update(hover)                        # simulate, score
                if planned:
                    self.s.iteration += 1
                if not queue:
                    self._check_converged(post)
                self._check_budget()
        except MissionEnd as e:
            end = e
        except LinkError as e:
            end = MissionEnd("link_error", str(e), command_end=False)
        self.log.append("event", self._now(), kind="end", reason=end.reason, message=str(end))
        if end.command_end:
            await self._end_action()
        return self._finish(end)

    # ---- phases ------------------------------------------------------------------------
    async def _connect(self) -> None:
        self._phase("connect")
        await self.link.connect(self.cfg.link.connect_timeout_s)
        deadline = time.monotonic() + self.cfg.link.connect_timeout_s
        while not self.link.state().healthy or self.link.state().position is None:
            if time.monotonic() > deadline:
                raise MissionEnd("not_healthy", "vehicle connected but not healthy (GPS/home/"
                                 f"sensors) within {self.cfg.link.connect_timeout_s} s",
                                 command_end=False)
            await asyncio.sleep(self.poll_s)
        st = self.link.state()
        home = st.home or st.position
        self.home_abs_alt = home.abs_alt_m - (0.0 if st.home else st.position.rel_alt_m)
        self.log.append("event", st.time_s, kind="connected", mode=st.flight_mode,
                        in_air=st.in_air, home_lat=home.lat_deg, home_lon=home.lon_deg,
                        home_abs_alt_m=self.home_abs_alt)

    async def _take_off_or_require_airborne(self) -> None:
        st = self.link.state()
        if st.in_air:
            self._phase("airborne")
        elif not self.cfg.flight.takeoff:
            raise MissionEnd("on_ground", "vehicle is on the ground and flight.takeoff is "
                             "false; take off manually or set flight.takeoff: true",
                             command_end=False)
        else:
            self._phase("takeoff")
            await self._command("arm", self.link.arm())
            self._pilot_check = True  # from here on a mode we did not command is the pilot's
            await self._command("takeoff", self.link.takeoff(self.cfg.flight.altitude_m),
                                alt_m=self.cfg.flight.altitude_m)
            await self._wait(lambda s: s.position is not None and s.position.rel_alt_m
                             >= 0.9 * self.cfg.flight.altitude_m, self.cfg.flight.leg_timeout_s,
                             "takeoff_timeout", "did not reach the takeoff altitude")
        self._pilot_check = True
        self.s.t_takeoff_s = self._now()
        self.s.path.append(self._here())

    def _plan(self) -> tuple[float, float]:
        self._phase("plan")
        f = self.cfg.flight
        choice = choose_next(f.planner, self.ogs, self.s.post, self._here(), self.fence,
                             f.max_leg_m, hover_readings=max(f.hover_s / 5.0, 1.0),
                             seed=self.s.iteration)
        self.log.append("plan", self._now(), rule=choice.rule, east_m=choice.east_m,
                        north_m=choice.north_m, expected_gain_nats=choice.expected_gain_nats,
                        clipped=choice.clipped)
        return (choice.east_m, choice.north_m)

    async def _fly_to(self, target: tuple[float, float]) -> None:
        f = self.cfg.flight
        cur = self._here()
        (e, n), clipped = constrain(cur, target, self.fence, f.max_leg_m)
        if clipped:
            self.log.append("event", self._now(), kind="clipped", asked=list(target),
                            sent=[e, n])
        self._phase("fly")
        lat, lon = self.origin.to_wgs84(e, n)
        alt = self.home_abs_alt + f.altitude_m
        self.s.waypoints.append((e, n))
        await self._command("goto", self.link.goto(lat, lon, alt, 0.0), east_m=e, north_m=n,
                            lat=lat, lon=lon, abs_alt_m=alt)
        await self._wait(lambda s: self._dist_to(s, e, n) <= f.arrive_tol_m, f.leg_timeout_s,
                         "leg_timeout", f"waypoint ({e:.1f}, {n:.1f}) not reached")
        here = self._here()
        self.s.distance_m += math.hypot(here[0] - cur[0], here[1] - cur[1])
        self.s.path.append(here)

    async def _hover(self) -> Hover:
        """Hold for hover_s (vehicle clock) collecting valid gas readings. A hover with too
        few is extended once by the same time; still too few = the sensor is dead."""
        f, sen = self.cfg.flight, self.cfg.sensor
        self._phase("hover")
        self._sense()  # what arrived in transit is not a hover reading
        t0 = self._now()
        ts, gs, rejected = [], [], 0
        for _attempt in range(2):
            t_end = self._now() + f.hover_s
            while self._now() < t_end:
                await asyncio.sleep(self.poll_s)
                self._check_vehicle()
                for r in self._sense():
                    if (r.name == sen.name and math.isfinite(r.value)
                            and sen.min_value <= r.value <= sen.max_value):
                        ts.append(r.t_s)
                        gs.append(r.value)
                        self.s.last_gas = r.value
                    else:
                        rejected += 1
                self._show()
            if len(gs) >= f.min_valid_readings:
                break
            self.log.append("event", self._now(), kind="hover_extended", valid=len(gs))
        if len(gs) < f.min_valid_readings:
            raise MissionEnd("sensor_dead", f"only {len(gs)} valid gas readings in "
                             f"{2 * f.hover_s:.0f} s hovering; check the sensor "
                             f"(name {sen.name!r})")
        here = self._here()
        order = np.argsort(ts, kind="stable")
        return Hover(t0, self._now(), here[0], here[1], np.asarray(ts)[order],
                     np.asarray(gs)[order], rejected)

    def _sense(self) -> list:
        """Feed attitude to the wind tracker, keep the autopilot's wind; return new gas."""
        for att, vel in self.link.drain_attitude():
            self.tracker.add(att.t_s, att.roll_rad, att.pitch_rad, att.yaw_rad,
                             None if vel is None else vel.east_mps,
                             None if vel is None else vel.north_mps)
        self._apw.extend(self.link.drain_autopilot_wind())
        return self.link.drain_gas()

    def _record(self, h: Hover) -> None:
        """Close the wind windows up to now into the wind history; log them and the
        readings (each with the wind the model uses at its time)."""
        mode = self.cfg.wind.autopilot
        for t_a, t_b, w in self.tracker.close(self._now(), partial=True):
            ap = [x for x in self._apw if t_a <= x.t_s < t_b]
            ap_en = (float(np.mean([x.east_mps for x in ap])),
                     float(np.mean([x.north_mps for x in ap]))) if ap else None
            we, wn, src = w.east_mps, w.north_mps, "attitude"
            if ap_en is not None and mode == "prefer":
                (we, wn), src = ap_en, "autopilot"
            elif ap_en is not None and mode == "fuse":
                we, wn, src = (we + ap_en[0]) / 2, (wn + ap_en[1]) / 2, "fused"
            self.log.append("wind", t_b, t_start_s=t_a, t_end_s=t_b, east_mps=we, north_mps=wn,
                            source=src, n_samples=w.n_used, n_rejected=w.n_rejected,
                            attitude_east_mps=w.east_mps, attitude_north_mps=w.north_mps,
                            autopilot=None if ap_en is None else list(ap_en))
            # the window's mean holds over the window (same history online and offline)
            self.wind = self.wind.appended(t_a, we, wn).appended(t_b, we, wn)
        self._apw = [x for x in self._apw if x.t_s >= self._now()]
        alt = self.cfg.flight.altitude_m
        for t, g in zip(h.t_s, h.gas, strict=True):
            we, wn = self.wind(float(t))
            self.log.append("reading", float(t), east_m=h.east_m, north_m=h.north_m,
                            alt_m=alt, gas=float(g), wind_east_mps=we, wind_north_mps=wn)
        if h.rejected:
            self.log.append("event", self._now(), kind="readings_rejected", count=h.rejected)

    def _update(self, h: Hover) -> Posterior:
        self._phase("update")
        if self.ogs is None:
            first = self.wind(float(h.t_s[0]))
            self.ogs = OneShotGridSearch(self.cfg, float(h.t_s[0]),
                                         first_wind_mps=math.hypot(*first), backend=self.backend)
        n = len(h.t_s)
        self.ogs.add_readings(h.t_s, np.full(n, h.east_m), np.full(n, h.north_m), h.gas,
                              self.wind)
        post = self.ogs.posterior()
        self.s.post = post
        self.s.map_history.append((post.map_east_m, post.map_north_m))
        self.log.append("posterior", self._now(), iteration=self.s.iteration, **post.summary())
        self._show()
        return post

    def _check_converged(self, post: Posterior) -> None:
        f = self.cfg.flight
        hist = self.s.map_history
        if self.s.iteration >= f.min_iterations:
            if post.area95_m2 <= f.converge_area95_m2:
                raise MissionEnd("converged", f"95% credible area {post.area95_m2:.0f} m^2 <= "
                                 f"{f.converge_area95_m2:.0f} m^2")
            if len(hist) > f.converge_updates:
                last = np.asarray(hist[-(f.converge_updates + 1):])
                stable = np.hypot(*(last - last[-1]).T).max() <= f.converge_tol_m
                if stable and post.area95_m2 <= f.converge_max_area95_m2:
                    raise MissionEnd("converged", f"MAP stable within {f.converge_tol_m} m "
                                     f"for {f.converge_updates} updates")
        # the budget holds even when min_iterations >= max_iterations
        if self.s.iteration >= f.max_iterations:
            raise MissionEnd("max_iterations", f"{f.max_iterations} iterations done")

    def _check_budget(self) -> None:
        f = self.cfg.flight
        st = self.link.state()
        if st.battery_remaining is not None and st.battery_remaining < f.min_battery:
            raise MissionEnd("battery", f"battery {st.battery_remaining:.0%} under "
                             f"{f.min_battery:.0%}")
        if self.s.t_takeoff_s is not None and self._now() - self.s.t_takeoff_s > f.max_flight_s:
            raise MissionEnd("flight_time", f"flight time over {f.max_flight_s:.0f} s")

    async def _end_action(self) -> None:
        action = self.cfg.flight.end_action
        st = self.link.state()
        if st.in_air is False:
            return
        self._phase(f"end:{action}")
        try:
            if action == "land":
                await self._command("land", self.link.land())
            elif action == "rtl":
                await self._command("rtl", self.link.return_to_launch())
            else:
                await self._command("hold", self.link.hold())
        except (LinkError, MissionEnd) as e:
            self.log.append("event", self._now(), kind="end_action_failed", message=str(e))

    def _finish(self, end: MissionEnd) -> dict:
        post = self.s.post
        st = self.link.state()
        flight_s = (self._now() - self.s.t_takeoff_s) if self.s.t_takeoff_s is not None else 0.0
        extra = dict(iterations=self.s.iteration, distance_flown_m=self.s.distance_m,
                     flight_time_s=flight_s, converged=end.reason == "converged",
                     end_reason=end.reason, end_message=str(end),
                     final_mode=st.flight_mode,
                     waypoints=[list(w) for w in self.s.waypoints])
        if post is None:
            result = {"source": None, **extra}
            (self.run_dir / "result.json").write_text(json.dumps(result, indent=2))
        else:
            from .flightlog import measurements_from_log, read_flightlog

            records, _ = read_flightlog(self.run_dir / "flight.jsonl")
            meas = measurements_from_log(records)
            result = write_outputs(self.run_dir, post, self.wind, self.cfg, meas,
                                   path_en=np.asarray(self.s.path),
                                   waypoints_en=np.asarray(self.s.waypoints),
                                   title="gas-leak search", **extra)
        self.log.append("result", self._now(), result=result)
        self.log.close()
        self._phase("done")
        return result

    # ---- helpers -----------------------------------------------------------------------
    async def _command(self, kind: str, coro, **fields) -> None:
        self.log.append("command", self._now(), kind=kind, **fields)
        # until the vehicle reports one of the new modes, the mode it was in (and the ones
        # allowed before) may still be reported: mode telemetry lags the commands
        self._mode_ok = self._mode_ok | {self.link.state().flight_mode} | _MODES_AFTER[kind]
        self._mode_next = _MODES_AFTER[kind]
        await coro

    async def _wait(self, cond, timeout_s: float, reason: str, message: str) -> None:
        """Wait on the vehicle clock for cond(state), checking safety meanwhile."""
        t_end = self._now() + timeout_s
        while not cond(self.link.state()):
            if self._now() > t_end:
                raise MissionEnd(reason, f"{message} within {timeout_s:.0f} s")
            await asyncio.sleep(self.poll_s)
            self._sense()
            self._check_vehicle()
            self._show()

    def _check_vehicle(self) -> None:
        st = self.link.state()
        if not st.connected:
            raise MissionEnd("link_lost", "vehicle link lost; the autopilot's own failsafe "
                             "is in charge", command_end=False)
        if self._mode_next and st.flight_mode in self._mode_next:
            self._mode_ok, self._mode_next = self._mode_next, None
        if self._pilot_check and st.flight_mode not in self._mode_ok:
            raise MissionEnd("pilot_override", f"flight mode changed to {st.flight_mode} "
                             "by someone else; the agent stopped commanding",
                             command_end=False)
        if st.battery_remaining is not None and st.battery_remaining < self.cfg.flight.min_battery:
            raise MissionEnd("battery", f"battery {st.battery_remaining:.0%} under "
                             f"{self.cfg.flight.min_battery:.0%}")

    def _now(self) -> float:
        t = self.link.state().time_s
        return float(t) if t is not None else 0.0

    def _here(self) -> tuple[float, float]:
        p = self.link.state().position
        return self.origin.to_local(p.lat_deg, p.lon_deg)

    def _dist_to(self, st, e: float, n: float) -> float:
        if st.position is None:
            return math.inf
        here = self.origin.to_local(st.position.lat_deg, st.position.lon_deg)
        return math.hypot(here[0] - e, here[1] - n)

    def _phase(self, phase: str) -> None:
        self.s.phase = phase
        self._show()

    def _show(self) -> None:
        if self.display is not None:
            self.display.update(self)
