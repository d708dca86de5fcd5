"""The mission loop: read, estimate, simulate, score, plan, fly.

One waypoint at a time: fly there, hover `flight.hover_s` (vehicle clock), collect gas
readings and attitude, estimate the wind, advance the simulation to now (incrementally),
update the posterior, checkpoint, choose the next waypoint, until converged or out of
budget; then the end action. Everything is appended to `flight.jsonl` as it happens.

Safety rules enforced here (the checks themselves are pure functions in `agent.safety.rules` and
`agent.safety.sensor_check`; see docs/SAFETY.md):
- every goto goes through `_send_goto`, which refuses (UnsafeCommand) a target outside the
  fence, an altitude outside the band or a leg over `flight.max_leg_m`;
- the pilot wins: a flight mode the agent did not command ends its control, no commands;
- a vehicle found outside the fence (or whose position jumps) is brought back inside
  (`fence.outside_action: return`) or the mission ends (`end`); the hover in progress is
  discarded and flown again;
- link loss: no commands; the link back within `link.reconnect_timeout_s` in the mode it
  was left in = carry on, else the mission ends without commands;
- a denied or unanswered command is retried `link.command_retries` times with doubling
  backoff, then the mission ends with the end action;
- bad gas readings are rejected, counted and logged; a dead sensor ends the mission;
- the battery reserve (from the distance home) and the flight-time budget end the mission
  with `flight.reserve_action`; a stop request (SIGINT/SIGTERM) with `flight.signal_action`.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.io.checkpoint import read_checkpoint, write_checkpoint
from agent.io.config import Config
from agent.io.flightlog import FlightLog, measurements_from_log, read_flightlog
from agent.io.geo import Origin
from agent.localize import warm_up, write_outputs
from agent.safety import rules as safety
from agent.safety.guards import Guards
from agent.safety.ownership import ModeOwnership
from agent.safety.preflight import preflight_problem
from agent.safety.rules import UnsafeCommand
from agent.safety.sensor_check import SensorCheck
from agent.science.ogs import Posterior
from agent.science.wind_calibration import calibration_pattern
from agent.search import Search
from agent.vehicle.link import LinkError, VehicleLink

# which modes (agent.vehicle.modes.modes_after) each agent command leads to
_COMMAND_MODES = {"arm": "arm", "takeoff": "takeoff", "goto": "search", "hold": "hold",
                  "land": "land", "rtl": "rtl"}


def _mode_name(st) -> str | None:
    """The autopilot's own mode name (HEARTBEAT), else MAVSDK's."""
    return st.mode.name if st.mode is not None else st.flight_mode


class MissionEnd(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Ends the search; `reason` goes to result.json, `command_end` says whether the end
    action may still be sent (not after the pilot took over or the link died); `action`
    overrides `flight.end_action` (land, rtl, hold)."""

    def __init__(self, reason: str, message: str, command_end: bool = True,
                 action: str | None = None):
        super().__init__(message)
        self.reason = reason
        self.command_end = command_end
        self.action = action


class _LinkDown(Exception):  # noqa: N818
    """The vehicle stopped answering (internal: handled by `_await_link`)."""


class _Disturbance(Exception):  # noqa: N818
    """The vehicle is outside the fence or its position jumped (internal: the hover in
    progress is discarded; handled by `_on_disturbance`)."""

    def __init__(self, kind: str, message: str, **fields):
        super().__init__(message)
        self.kind = kind
        self.fields = fields


@dataclass
class Hover:
    t_start_s: float
    t_end_s: float
    east_m: float
    north_m: float
    t_s: np.ndarray
    gas: np.ndarray
    rejected: dict
    short: bool = False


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


class Mission:
    """Runs one mission on a VehicleLink. `display` (optional) gets `update(mission)`.
    `resume=True` continues the mission recorded in `run_dir` (flight.jsonl and
    checkpoint.json) after an agent restart."""

    def __init__(self, cfg: Config, link: VehicleLink, run_dir: str | Path, display=None,
                 poll_s: float = 0.02, backend: str = "numba", resume: bool = False):
        self.cfg = cfg
        self.link = link
        self.run_dir = Path(run_dir)
        self.resume = resume
        log_path = self.run_dir / "flight.jsonl"
        if resume and not log_path.exists():
            raise FileNotFoundError(f"{log_path} not found: nothing to resume")
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if log_path.exists() and not resume:
            raise FileExistsError(f"{log_path} exists: a run directory "
                                  "holds one mission; choose a new --run-dir (or --resume it)")
        self.log = FlightLog(log_path)
        self.origin = Origin(cfg.site.origin.lat, cfg.site.origin.lon)
        self.fence = safety.fence_from_config(cfg)
        self.guards = Guards(cfg.flight, self.fence)
        self.display = display
        self.poll_s = poll_s
        self.backend = backend
        self.s = MissionState()
        self.search = Search(cfg, backend)
        self.sensor = SensorCheck.from_config(cfg.sensor)
        self.home_abs_alt: float | None = None
        self.home_en: tuple[float, float] | None = None
        self.owner = ModeOwnership(lag_s=cfg.flight.mode_lag_s)
        self._in_charge = False  # armed by the agent or handed over airborne
        self._stopped = asyncio.Event()  # a stop request, for waits that cannot poll
        self._queue: list[tuple[float, float]] = [tuple(map(float, wp))
                                                  for wp in cfg.flight.start_waypoints]
        self._pending: tuple[tuple[float, float], bool] | None = None  # (target, planned)
        self._stop_request: str | None = None
        self._returning = False
        self._ending = False
        self._breaches = 0
        self._disturbed = 0  # disturbances since the last completed hover
        self._short = 0  # short hovers in a row
        self._last_mode: str | None = None
        self._stale = False
        self.end_action_sent: str | None = None

    def request_stop(self, why: str) -> None:
        """Ask the mission to end at its next check with `flight.signal_action` (from a
        signal handler; safe to call from the event loop at any time)."""
        if self._stop_request is None:
            self._stop_request = why
        self._stopped.set()

    # ---- the loop, top to bottom -------------------------------------------------------
    async def run(self) -> dict:
        cfg = self.cfg
        if self.resume:
            self.log.append("event", None, kind="resume_requested")
        else:
            self.log.append("config", None, config=cfg.to_dict())
        if self.backend == "numba":  # JIT before take-off, not in the first hover
            self.log.append("event", None, kind="warm_up", seconds=warm_up())
        end: MissionEnd | None = None
        try:
            await self._connect()
            if self.resume:
                self._restore()
            else:
                await self._take_off_or_require_airborne()
                await self._calibration_pattern()
            await self._search()
        except MissionEnd as e:
            end = e
        except UnsafeCommand as e:
            end = MissionEnd("unsafe_command", str(e), action="hold")
        except LinkError as e:
            end = MissionEnd("link_error", str(e), command_end=self._in_charge)
        except (asyncio.CancelledError, KeyboardInterrupt):
            end = MissionEnd("signal", "cancelled", action=cfg.flight.signal_action,
                             command_end=self._in_charge)
        except Exception as e:  # noqa: BLE001 - the guard: any bug still ends the flight safely
            import traceback

            self.log.append("event", self._now(), kind="internal_error",
                            error=f"{type(e).__name__}: {e}",
                            traceback=traceback.format_exc(limit=20))
            end = MissionEnd("internal_error", f"{type(e).__name__}: {e}",
                             command_end=self._in_charge)
        self.log.append("event", self._now(), kind="end", reason=end.reason, message=str(end),
                        sensor=self.sensor.counts())
        if end.command_end:
            await self._end_action(end.action or cfg.flight.end_action)
        await self._disarm_if_grounded()
        return self._finish(end)

    async def _search(self) -> None:
        f = self.cfg.flight
        while True:
            if self._pending is None:
                planned = not self._queue  # an iteration = a hover after the start waypoints
                target = self._queue.pop(0) if self._queue else self._plan()
                self._pending = (target, planned)
                self._checkpoint()
            target, planned = self._pending
            try:
                await self._fly_to(target)
                hover = await self._hover()                   # read
            except _Disturbance as d:
                await self._on_disturbance(d)
                continue                                      # fly the same target again
            self._disturbed = 0
            if hover.short:                                   # flight.short_hover: skip
                self._short += 1
                self.log.append("event", self._now(), kind="hover_skipped",
                                valid=len(hover.gas), in_a_row=self._short)
                if self._short >= f.max_short_hovers:
                    raise MissionEnd("sensor_dead", f"{self._short} short hovers in a row "
                                     f"(under {f.min_valid_readings} valid readings each)")
            else:
                self._short = 0
            post = None
            if len(hover.gas):
                self._record(hover)                           # estimate wind
                post = self._update(hover)                    # simulate, score
            if planned:
                self.s.iteration += 1
            self._pending = None
            self._checkpoint()
            if not self._queue and post is not None:
                self._check_converged()
            elif self.s.iteration >= f.max_iterations:
                raise MissionEnd("max_iterations", f"{f.max_iterations} iterations done")
            self._check_budget()

    # ---- phases ------------------------------------------------------------------------
    async def _connect(self) -> None:
        self._phase("connect")
        connecting = asyncio.ensure_future(self.link.connect(self.cfg.link.connect_timeout_s))
        stop = asyncio.ensure_future(self._stopped.wait())
        await asyncio.wait({connecting, stop}, return_when=asyncio.FIRST_COMPLETED)
        stop.cancel()
        if not connecting.done():
            connecting.cancel()
            await asyncio.gather(connecting, return_exceptions=True)
            raise MissionEnd("signal", f"stopped by {self._stop_request} while connecting; "
                             "nothing was sent", command_end=False)
        connecting.result()  # LinkError if it failed
        deadline = time.monotonic() + self.cfg.link.connect_timeout_s
        while not self.link.state().healthy or self.link.state().position is None:
            if self._stop_request is not None:
                raise MissionEnd("signal", f"stopped by {self._stop_request} while waiting for "
                                 "the vehicle's health; nothing was sent", command_end=False)
            if time.monotonic() > deadline:
                raise MissionEnd("not_healthy", "vehicle connected but not healthy (GPS/home/"
                                 f"sensors) within {self.cfg.link.connect_timeout_s} s",
                                 command_end=False)
            await asyncio.sleep(self.poll_s)
        st = self.link.state()
        home = st.home or st.position
        self.home_abs_alt = home.abs_alt_m - (0.0 if st.home else st.position.rel_alt_m)
        self.home_en = self.origin.to_local(home.lat_deg, home.lon_deg)
        self._last_mode = _mode_name(st)
        self.sensor.restart(self._now())
        self.log.append("event", st.time_s, kind="connected", mode=_mode_name(st),
                        autopilot=None if st.mode is None else st.mode.autopilot,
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
            await self._preflight()
            self._phase("takeoff")
            await self._command("arm", self.link.arm)
            self._in_charge = True  # from here on a mode we did not command is the pilot's
            alt = self.cfg.flight.altitude_m
            await self._command("takeoff", lambda: self.link.takeoff(alt), alt_m=alt)
            await self._wait(lambda s: s.position is not None and s.position.rel_alt_m
                             >= 0.9 * self.cfg.flight.altitude_m, self.cfg.flight.leg_timeout_s,
                             "takeoff_timeout", "did not reach the takeoff altitude")
        self._in_charge = True
        self.s.t_takeoff_s = self._now()
        self.s.path.append(self._here())
        self._checkpoint()

    async def _preflight(self) -> None:
        """Checks before arming; a refusal ends the mission with nothing sent (exit 2)."""
        cfg = self.cfg
        st = self.link.state()

        def refuse(check: str, message: str) -> MissionEnd:
            self.log.append("event", self._now(), kind="preflight_refused", check=check,
                            message=message)
            return MissionEnd("preflight", f"pre-flight check '{check}' failed: {message}; "
                              "the vehicle was not armed", command_end=False)

        here = self._here()
        problem = preflight_problem(cfg, self.fence, st, here)
        if problem is not None:
            raise refuse(*problem)
        # the sensor: a valid reading within sensor.dead_timeout_s (vehicle clock)
        t_end = self._now() + cfg.sensor.dead_timeout_s
        while True:
            readings = self.link.drain_gas()
            if any(self.sensor.check(r.t_s, r.name, r.value) is None for r in readings):
                break
            if self._now() > t_end:
                raise refuse("sensor", f"no valid {cfg.sensor.name!r} reading (MAVLink "
                             f"NAMED_VALUE_FLOAT) within sensor.dead_timeout_s "
                             f"{cfg.sensor.dead_timeout_s:g} s; check the sensor and "
                             "sensor.name")
            if self._stop_request is not None:
                raise MissionEnd("signal", f"stopped by {self._stop_request} before take-off",
                                 command_end=False)
            await asyncio.sleep(self.poll_s)
        self.sensor.restart(self._now())
        self.log.append("event", self._now(), kind="preflight_ok", east_m=here[0],
                        north_m=here[1], battery=st.battery_remaining)

    def _restore(self) -> None:
        """Resume: the vehicle must be airborne in the mode the agent itself left it in (as
        checkpointed); the counters and plan come from the checkpoint, the estimator from
        replaying every logged reading."""
        st = self.link.state()
        if not st.in_air:
            raise MissionEnd("resume_refused", "the vehicle is not airborne; a mission is "
                             "resumed only in the air", command_end=False)
        cp = read_checkpoint(self.run_dir) or {}
        own = frozenset(cp.get("own_modes") or ())
        search = self._expect("search")
        mode = _mode_name(st)
        if not own or mode not in own or mode not in search:
            raise MissionEnd("resume_refused", f"the vehicle is in {mode}, not in the mode the "
                             f"agent left it in ({'/'.join(sorted(own)) or 'none recorded'}); "
                             "the pilot or the autopilot has it", command_end=False)
        self.owner.own, self.owner.active = own, True
        records, torn = read_flightlog(self.run_dir / "flight.jsonl")
        s = self.s
        s.iteration = int(cp.get("iteration", 0))
        s.distance_m = float(cp.get("distance_m", 0.0))
        s.t_takeoff_s = cp.get("t_takeoff_s", self._now())
        s.path = [tuple(p) for p in cp.get("path", [])] or [self._here()]
        s.waypoints = [tuple(p) for p in cp.get("waypoints", [])]
        if "queue" in cp:
            self._queue = [tuple(p) for p in cp["queue"]]
        pend = cp.get("pending")
        self._pending = None if pend is None else (tuple(pend[0]), bool(pend[1]))
        if cp.get("home_abs_alt_m") is not None:
            self.home_abs_alt = float(cp["home_abs_alt_m"])
            self.home_en = tuple(cp["home_en"])
        self._breaches = int(cp.get("breaches", 0))
        meas = self._replay(records)
        self._in_charge = True
        self.log.append("event", self._now(), kind="resumed", n_readings=len(meas),
                        torn_lines=torn, iteration=s.iteration, mode=mode,
                        pending=None if self._pending is None else list(self._pending[0]))
        self._checkpoint()
    def _replay(self, records: list[dict]):
        """The search rebuilt from every logged reading and wind window (resume, or a result
        for a run resumed without reaching the vehicle); returns the readings."""
        self.search, meas = Search.replay(self.cfg, records, self.backend)
        cp = read_checkpoint(self.run_dir) or {}
        if "map_history" in cp:
            self.search.map_history = [tuple(p) for p in cp["map_history"]]
        self.s.post = self.search.post
        return meas

    def _plan(self) -> tuple[float, float]:
        self._phase("plan")
        choice = self.search.next_target(self._here(), self.fence.box, self.s.iteration)
        self.log.append("plan", self._now(), rule=choice.rule, east_m=choice.east_m,
                        north_m=choice.north_m, expected_gain_nats=choice.expected_gain_nats,
                        clipped=choice.clipped, p_see=choice.p_see)
        return (choice.east_m, choice.north_m)

    async def _fly_to(self, target: tuple[float, float]) -> None:
        f = self.cfg.flight
        cur = self._here()
        (e, n), clipped = safety.constrain_target(self.fence, cur, target)
        if clipped:
            self.log.append("event", self._now(), kind="clipped", asked=list(target),
                            sent=[e, n])
        self._phase("fly")
        self.s.waypoints.append((e, n))
        await self._send_goto((e, n), cur)
        await self._wait(lambda s: self._dist_to(s, e, n) <= f.arrive_tol_m, f.leg_timeout_s,
                         "leg_timeout", f"waypoint ({e:.1f}, {n:.1f}) not reached")
        here = self._here()
        self.s.distance_m += math.hypot(here[0] - cur[0], here[1] - cur[1])
        self.s.path.append(here)

    async def _send_goto(self, target: tuple[float, float], cur: tuple[float, float],
                         returning: bool = False) -> None:
        """The one place a goto is sent: refused (UnsafeCommand) unless the target is inside
        the fence, the altitude in the band and the leg from `cur` (the position the target
        was clipped from: the same snapshot, not a later read) within the limit."""
        alt = self.cfg.flight.altitude_m
        safety.assert_safe_goto(self.fence, cur, target, alt, returning)
        e, n = target
        lat, lon = self.origin.to_wgs84(e, n)
        abs_alt = self.home_abs_alt + alt
        speed = self.cfg.flight.speed_mps
        await self._command("goto", lambda: self.link.goto(lat, lon, abs_alt, speed), east_m=e,
                            north_m=n, lat=lat, lon=lon, abs_alt_m=abs_alt, speed_mps=speed)

    async def _hover(self) -> Hover:
        """Hold for hover_s (vehicle clock) collecting valid gas readings. A short hover
        (under min_valid_readings) is extended by the same time up to max_short_hovers
        times (flight.short_hover: repeat; then the sensor is dead) or returned marked
        short (skip)."""
        f, sen = self.cfg.flight, self.cfg.sensor
        self._phase("hover")
        for r in self._sense():  # what arrived in transit is not a hover reading
            self.sensor.seen(r.t_s, r.name)
        t0 = self._now()
        ts, gs, rejected = [], [], Counter()
        attempts = f.max_short_hovers if f.short_hover == "repeat" else 1
        for attempt in range(attempts):
            t_end = self._now() + f.hover_s
            while self._now() < t_end:
                await asyncio.sleep(self.poll_s)
                await self._guard()
                for r in self._sense():
                    why = self.sensor.check(r.t_s, r.name, r.value)
                    if why is None:
                        ts.append(r.t_s)
                        gs.append(r.value)
                        self.s.last_gas = r.value
                    else:
                        rejected[why] += 1
                self._show()
            if len(gs) >= f.min_valid_readings:
                break
            self.log.append("event", self._now(), kind="hover_extended"
                            if f.short_hover == "repeat" else "hover_short", valid=len(gs),
                            attempt=attempt + 1, rejected=dict(rejected))
        short = len(gs) < f.min_valid_readings
        if short and f.short_hover == "repeat":
            raise MissionEnd("sensor_dead", f"only {len(gs)} valid gas readings in "
                             f"{attempts * f.hover_s:.0f} s hovering; check the sensor "
                             f"(name {sen.name!r}; rejected: {dict(rejected) or 'none'})")
        here = self._here()
        order = np.argsort(ts, kind="stable")
        return Hover(t0, self._now(), here[0], here[1], np.asarray(ts, float)[order],
                     np.asarray(gs, float)[order], dict(rejected), short)

    def _sense(self) -> list:
        """Feed attitude to the wind tracker, keep the autopilot's wind; return new gas."""
        samples = self.link.drain_attitude()
        if not self.link.state().in_air:
            samples = []  # on the ground the tilt says nothing about the wind
        self.search.add_attitude(samples)
        self.search.add_autopilot_wind(self.link.drain_autopilot_wind())
        return self.link.drain_gas()

    def _record(self, h: Hover) -> None:
        """Close the wind windows up to now into the wind history; log them and the
        readings (each with the wind the model uses at its time)."""
        self._sense()  # every attitude sample up to now into the tracker (later gas: unused)
        for r in (self.search.close_wind(self._now())
                  + self.search.reading_records(h.t_s, h.east_m, h.north_m, h.gas)):
            self.log.append(r.type, r.t_s, **r.fields)
        if h.rejected:
            self.log.append("event", self._now(), kind="readings_rejected",
                            count=sum(h.rejected.values()), reasons=h.rejected)

    async def _calibration_pattern(self) -> None:
        """wind.calibration_pattern: three short legs 120 deg apart inside the fence, each
        ending in a short settled hover (no readings), so that the tilt law is fitted before
        the first hover's readings."""
        w = self.cfg.wind
        if not w.calibration_pattern:
            return
        toward = self._queue[0] if self._queue else self._here()
        pts = calibration_pattern(self._here(), toward, self.fence.box, w.calibration_leg_m)
        self.log.append("event", self._now(), kind="calibration_pattern",
                        waypoints=[list(p) for p in pts])
        for p in pts:
            try:
                await self._fly_to(p)
            except _Disturbance as d:
                await self._on_disturbance(d)
                return
            t_end = self._now() + w.settle_s + w.window_s
            while self._now() < t_end:
                await asyncio.sleep(self.poll_s)
                await self._guard()
                for r in self._sense():
                    self.sensor.seen(r.t_s, r.name)

    def _update(self, h: Hover) -> Posterior:
        self._phase("update")
        n = len(h.t_s)
        post = self.search.update(h.t_s, np.full(n, h.east_m), np.full(n, h.north_m), h.gas)
        self.s.post = post
        self.log.append("posterior", self._now(), iteration=self.s.iteration, **post.summary())
        self._show()
        return post

    def _check_converged(self) -> None:
        f = self.cfg.flight
        v = self.search.verdict(self.s.iteration)
        if v.converged:
            raise MissionEnd("converged", v.reason)
        if v.confirm:
            post = self.search.post
            self.log.append("event", self._now(), kind="confirm", reason=v.reason,
                            nearest_reading_m=v.nearest_reading_m,
                            target=[post.map_east_m, post.map_north_m])
        elif v.reason:  # proposed, but the check disagrees: search on
            self.log.append("event", self._now(), kind="not_converged", reason=v.reason)
        # the budget holds even when min_iterations >= max_iterations
        if self.s.iteration >= f.max_iterations:
            raise MissionEnd("max_iterations", f"{f.max_iterations} iterations done")

    def _check_budget(self) -> None:
        """The flight-time budget, keeping the time to fly home (after each hover)."""
        f = self.cfg.flight
        if self.s.t_takeoff_s is None:
            return
        elapsed = self._now() - self.s.t_takeoff_s
        left = safety.time_left_s(elapsed, f.max_flight_s, self._dist_home(), f.altitude_m,
                                  f.speed_mps, f.reserve_factor)
        if left < 0:
            raise MissionEnd("flight_time", f"flight time {elapsed:.0f} s: no time left in "
                             f"the {f.max_flight_s:.0f} s budget after keeping the way home",
                             action=f.reserve_action)

    async def _end_action(self, action: str) -> None:
        st = self.link.state()
        if st.in_air is False:
            return
        self._ending = True
        self._phase(f"end:{action}")
        try:
            if action == "land":
                await self._command("land", self.link.land)
            elif action == "rtl":
                await self._command("rtl", self.link.return_to_launch)
            else:
                await self._command("hold", self.link.hold)
            self.end_action_sent = action
            await self._await_mode(self._expect(action), timeout_s=5.0)
        except (LinkError, MissionEnd, _LinkDown) as e:
            self.log.append("event", self._now(), kind="end_action_failed", action=action,
                            message=str(e))

    async def _await_mode(self, modes: frozenset[str], timeout_s: float) -> None:
        """Wait (wall clock, bounded) until the vehicle reports one of `modes`."""
        t_end = time.monotonic() + timeout_s
        while modes and _mode_name(self.link.state()) not in modes:
            if time.monotonic() > t_end or not self.link.state().connected:
                return
            await asyncio.sleep(max(self.poll_s, 0.02))
            self.link.drain_gas()

    def _finish(self, end: MissionEnd) -> dict:
        records, _ = read_flightlog(self.run_dir / "flight.jsonl")
        if self.s.post is None and self.resume:  # never a worse result than the log holds
            self._replay(records)
        post = self.s.post
        st = self.link.state()
        flight_s = (self._now() - self.s.t_takeoff_s) if self.s.t_takeoff_s is not None else 0.0
        extra = dict(iterations=self.s.iteration, distance_flown_m=self.s.distance_m,
                     flight_time_s=flight_s, converged=end.reason == "converged",
                     end_reason=end.reason, end_message=str(end),
                     end_action=self.end_action_sent, final_mode=_mode_name(st),
                     sensor=self.sensor.counts(),
                     waypoints=[list(w) for w in self.s.waypoints],
                     wind_calibration=self.search.calibration_summary())
        if post is None:  # not one reading: nothing to answer with
            result = {"source": None, "status": "too_little_data", "detected": False,
                      "message": "no readings", **extra}
            (self.run_dir / "result.json").write_text(json.dumps(result, indent=2))
        else:
            meas = measurements_from_log(records)
            result = write_outputs(self.run_dir, post, self.search.wind, self.cfg, meas,
                                   path_en=np.asarray(self.s.path),
                                   waypoints_en=np.asarray(self.s.waypoints),
                                   title="gas-leak search", **extra)
        self.log.append("result", self._now(), result=result)
        self.log.close()
        self._phase("done")
        return result

    # ---- faults ------------------------------------------------------------------------
    async def _on_disturbance(self, d: _Disturbance) -> None:
        """The hover in progress is discarded. Outside the fence: return or end."""
        fc = self.cfg.fence
        self._disturbed += 1
        self.log.append("event", self._now(), kind=d.kind, message=str(d), **d.fields)
        if self._disturbed > fc.max_returns + 2:
            raise MissionEnd("position_unreliable", f"{self._disturbed} position faults "
                             "without completing a hover")
        here = self._here()
        if safety.contains(self.fence, here, tol_m=self.cfg.flight.arrive_tol_m):
            return
        self._breaches += 1
        if fc.outside_action == "end" or self._breaches > fc.max_returns:
            why = ("fence.outside_action is 'end'" if fc.outside_action == "end"
                   else f"more than fence.max_returns ({fc.max_returns}) breaches")
            raise MissionEnd("fence_breach", f"vehicle at ({here[0]:.1f}, {here[1]:.1f}) "
                             f"is outside the fence; {why}")
        back = safety.nearest_inside(self.fence, here, fc.return_inset_m)
        self.log.append("event", self._now(), kind="fence_return", at=list(here),
                        to=list(back), breaches=self._breaches)
        self._returning = True
        try:
            await self._send_goto(back, here, returning=True)
            await self._wait(lambda s: self._dist_to(s, *back) <= self.cfg.flight.arrive_tol_m,
                             self.cfg.flight.leg_timeout_s, "fence_breach",
                             f"could not return inside the fence to ({back[0]:.1f}, "
                             f"{back[1]:.1f})")
        finally:
            self._returning = False
        self.guards.forget_position()

    async def _await_link(self) -> None:
        """Link lost: send nothing; wait (wall clock) for it to come back in the mode it was
        left in, else end the mission without commands."""
        lc = self.cfg.link
        mode_before = self._last_mode
        t_lost = time.monotonic()
        self.log.append("event", self._now(), kind="link_lost", mode=mode_before,
                        wait_s=lc.reconnect_timeout_s)
        while not self.link.state().connected:
            if self._stop_request is not None:
                raise MissionEnd("signal", f"stopped by {self._stop_request} while the link "
                                 "was down; nothing could be sent", command_end=False)
            if time.monotonic() - t_lost > lc.reconnect_timeout_s:
                raise MissionEnd("link_lost", f"vehicle link lost for over "
                                 f"{lc.reconnect_timeout_s:.0f} s; the autopilot's own "
                                 "failsafe is in charge", command_end=False)
            await asyncio.sleep(max(self.poll_s, 0.05))
        # the link is back: let fresh telemetry arrive (bounded), then check it
        t_back = time.monotonic()
        while time.monotonic() - t_back < 1.0:
            await asyncio.sleep(max(self.poll_s, 0.05))
        st = self.link.state()
        out_s = time.monotonic() - t_lost
        if _mode_name(st) != mode_before:
            raise MissionEnd("link_lost", f"link back after {out_s:.1f} s but the vehicle is "
                             f"in {_mode_name(st)} (left in {mode_before}): the autopilot or "
                             "the pilot has it; the agent does not resume", command_end=False)
        here = self._here()
        inside = safety.contains(self.fence, here, tol_m=self.cfg.flight.arrive_tol_m)
        self.log.append("event", self._now(), kind="link_restored", outage_s=out_s,
                        mode=_mode_name(st), east_m=here[0], north_m=here[1], inside=inside)
        self.sensor.restart(self._now())
        self.guards.forget_position()
        for r in self._sense():  # whatever arrived around the outage is not trusted
            self.sensor.seen(r.t_s, r.name)

    # ---- helpers -----------------------------------------------------------------------
    async def _command(self, kind: str, make, **fields) -> None:
        """Send a command (`make()` returns the awaitable), retrying a denied or unanswered
        one link.command_retries times with doubling backoff (wall clock), watching the
        vehicle meanwhile. All attempts failed = MissionEnd('command_failed')."""
        lc = self.cfg.link
        err: Exception | None = None
        for attempt in range(lc.command_retries + 1):
            if not self.link.state().connected:
                if self._ending:
                    raise LinkError(f"{kind}: vehicle link lost")
                await self._await_link()
            if not self._ending:
                for r in self._sense():  # commands are sent in transit: no hover readings
                    self.sensor.seen(r.t_s, r.name)
                self._check_vehicle()  # the pilot may have taken over while we computed
            self.log.append("command", self._now(), kind=kind, **fields,
                            **({"attempt": attempt + 1} if attempt else {}))
            try:
                await make()
                self.owner.commanded(self._expect(_COMMAND_MODES[kind]), self._now(),
                                     current=_mode_name(self.link.state()))
                return
            except LinkError as e:
                err = e
                self.log.append("event", self._now(), kind="command_failed", command=kind,
                                attempt=attempt + 1, message=str(e))
            if attempt < lc.command_retries:
                t_end = time.monotonic() + lc.command_backoff_s * 2 ** attempt
                while (left := t_end - time.monotonic()) > 0:  # back off, keeping watch
                    await asyncio.sleep(min(left, max(self.poll_s, 0.05)))
                    for r in self._sense():  # not hover readings, but the sensor is alive
                        self.sensor.seen(r.t_s, r.name)
                    if not self._ending:
                        await self._guard()
        raise MissionEnd("command_failed", f"{kind} failed {lc.command_retries + 1} times "
                         f"(last: {err}); the mission ends")

    async def _wait(self, cond, timeout_s: float, reason: str, message: str) -> None:
        """Wait on the vehicle clock for cond(state), checking safety meanwhile."""
        t_end = self._now() + timeout_s
        while not cond(self.link.state()):
            if self._now() > t_end:
                raise MissionEnd(reason, f"{message} within {timeout_s:.0f} s")
            await asyncio.sleep(self.poll_s)
            for r in self._sense():
                self.sensor.seen(r.t_s, r.name)
            await self._guard()
            self._show()

    async def _guard(self) -> None:
        """Every safety check, each poll; a lost link is waited for here."""
        try:
            self._check_vehicle()
        except _LinkDown:
            await self._await_link()
            self._check_vehicle()

    def _check_vehicle(self) -> None:
        f = self.cfg.flight
        if self._stop_request is not None:
            raise MissionEnd("signal", f"stopped by {self._stop_request}",
                             action=f.signal_action)
        st = self.link.state()
        if not st.connected:
            raise _LinkDown()
        mode = _mode_name(st)
        why = self.owner.check(mode, self._now()) if self._in_charge else None
        if why is not None:
            self.log.append("event", self._now(), kind="pilot_override", mode=mode,
                            mavsdk_mode=st.flight_mode, own=sorted(self.owner.own))
            raise MissionEnd("pilot_override", f"{why}: someone else has the vehicle; the "
                             "agent stopped commanding", command_end=False)
        self._last_mode = mode
        now = self._now()
        if self.sensor.dead(now):
            raise MissionEnd("sensor_dead", f"no {self.cfg.sensor.name} reading for "
                             f"{self.sensor.silent_s(now):.0f} s (sensor.dead_timeout_s "
                             f"{self.cfg.sensor.dead_timeout_s:.0f} s)")
        stale = self.sensor.stale(now)
        if stale != self._stale:
            self._stale = stale
            self.log.append("event", now, kind="sensor_stale" if stale else "sensor_recovered",
                            silent_s=self.sensor.silent_s(now))
        if not self._in_charge:
            return
        here = None if st.position is None else self.origin.to_local(st.position.lat_deg,
                                                                      st.position.lon_deg)
        found = self.guards.check(st, here, self._dist_home(), returning=self._returning)
        if found is None:
            return
        if found.end:
            raise MissionEnd(found.kind, found.message, action=found.action)
        raise _Disturbance(found.kind, found.message, **found.fields)

    def _expect(self, command: str) -> frozenset[str]:
        """The modes `command` leads to on this vehicle (see agent.vehicle.modes)."""
        return self.link.modes_after(command)

    async def _disarm_if_grounded(self) -> None:
        """Never leave a vehicle the agent armed sitting armed on the ground."""
        st = self.link.state()
        if not (self._in_charge and st.connected and st.armed and st.in_air is False):
            return
        try:
            await self.link.disarm()
            self.log.append("command", self._now(), kind="disarm")
        except LinkError as e:
            self.log.append("event", self._now(), kind="disarm_failed", message=str(e))

    def _checkpoint(self) -> None:
        s = self.s
        write_checkpoint(self.run_dir, {
            "iteration": s.iteration, "distance_m": s.distance_m, "t_takeoff_s": s.t_takeoff_s,
            "path": [list(p) for p in s.path], "waypoints": [list(p) for p in s.waypoints],
            "map_history": [list(map(float, p)) for p in self.search.map_history],
            "queue": [list(p) for p in self._queue],
            "pending": None if self._pending is None else [list(self._pending[0]),
                                                           self._pending[1]],
            "home_abs_alt_m": self.home_abs_alt,
            "home_en": None if self.home_en is None else list(self.home_en),
            "breaches": self._breaches,
            "n_readings": 0 if self.search.ogs is None else self.search.ogs.n,
            "own_modes": sorted(self.owner.own),
        })

    def _dist_home(self) -> float:
        st = self.link.state()
        if self.home_en is None or st.position is None:
            return 0.0
        here = self.origin.to_local(st.position.lat_deg, st.position.lon_deg)
        return math.hypot(here[0] - self.home_en[0], here[1] - self.home_en[1])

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
