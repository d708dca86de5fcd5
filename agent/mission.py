"""The mission loop: plan, fly, hover, read, update.

One waypoint at a time: fly there, hover `flight.hover_s` (vehicle clock), collect gas
readings and attitude, estimate the wind, advance the simulation to now (incrementally),
update the posterior, checkpoint, choose the next waypoint, until converged or out of
budget; then the end action. Everything is appended to `flight.jsonl` as it happens. The
search itself is `agent.search.Search`; the vehicle side is `agent.flight`: one state
snapshot per poll for every check and command, one `poll` for every wait, each poll a
`Tick` the mission routes (attitude and autopilot wind to the search, the display)
(`cockpit`), connecting and the checks before arming (`startup`), the wind calibration
pattern (`calibration`), position faults (`faults`), checkpoint and resume (`resume`), the
end (`ending`). The mission's state is one `MissionState` (`agent.flight.state`).

Safety rules enforced (the checks themselves are pure functions in `agent.safety`; see
docs/SAFETY.md):
- every goto goes through `Cockpit.send_goto`, which refuses (UnsafeCommand) a target
  outside the fence, an altitude outside the band or a leg over `flight.max_leg_m`;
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

Each estimate update and the end go to the ground station as a STATUSTEXT line
(`agent.flight.groundstation`); a line that cannot be sent is logged, never waited on.
"""

from __future__ import annotations

import asyncio
import math
import traceback
from collections import Counter
from contextlib import aclosing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.flight import calibration, ending, faults, resume, startup
from agent.flight.cockpit import Cockpit, Tick
from agent.flight.groundstation import GroundStatus
from agent.flight.interrupts import Disturbance, MissionEnd
from agent.flight.state import MissionState
from agent.io.config import Config
from agent.io.flightlog import FlightLog, read_flightlog
from agent.io.geo import Origin
from agent.localize import warm_up
from agent.safety import rules as safety
from agent.safety.rules import UnsafeCommand
from agent.science.ogs import Posterior
from agent.search import Search
from agent.vehicle.link import LinkError, VehicleLink


@dataclass
class Hover:
    """One hover's valid gas readings: times `t_s` (s, vehicle clock, sorted) and values
    `gas` (sensor units), at (east_m, north_m) (local m); `rejected` counts the readings
    refused by reason; `short`: under flight.min_valid_readings."""

    t_start_s: float
    t_end_s: float
    east_m: float
    north_m: float
    t_s: np.ndarray
    gas: np.ndarray
    rejected: dict
    short: bool = False
    leg: Leg | None = None

    def readings(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every reading to score, time-sorted: the leg's (flight.transit_readings), then
        the hover's; times s, east and north local m, gas sensor units."""
        n = len(self.t_s)
        hover = (self.t_s, np.full(n, self.east_m), np.full(n, self.north_m), self.gas)
        if self.leg is None or not len(self.leg.t_s):
            return hover
        leg = (self.leg.t_s, self.leg.east_m, self.leg.north_m, self.leg.gas)
        return tuple(np.concatenate([a, b]) for a, b in zip(leg, hover, strict=True))


@dataclass(frozen=True)
class Leg:
    """The valid gas readings taken on one leg: times `t_s` (s, vehicle clock, sorted),
    values `gas`, each where the vehicle was at its time (`east_m`, `north_m`, local m,
    interpolated on the leg's track)."""

    t_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    gas: np.ndarray


@dataclass
class PathTrack:
    """The positions of one leg (vehicle clock s, local m), one every PATH_STEP_S."""

    t: list = field(default_factory=list)
    e: list = field(default_factory=list)
    n: list = field(default_factory=list)

    def see(self, snap) -> None:
        if snap.here is None or (self.t and snap.t_s < self.t[-1] + PATH_STEP_S):
            return
        self.t.append(snap.t_s)
        self.e.append(snap.here[0])
        self.n.append(snap.here[1])


#: Spacing of the leg positions logged with sensor.response set (s): 0.2 s = 0.6 m at 3 m/s
PATH_STEP_S = 0.2


class Mission:
    """Runs one mission on a VehicleLink. `display` (optional) gets `update(mission)`.
    `resume=True` continues the mission recorded in `run_dir` (flight.jsonl and
    checkpoint.json) after an agent restart. `search` (optional) is the estimator to use
    (default: a new `Search(cfg, backend)`)."""

    def __init__(self, cfg: Config, link: VehicleLink, run_dir: str | Path, display=None,
                 poll_s: float = 0.02, backend: str = "numba", resume: bool = False,
                 search: Search | None = None):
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
        self.origin = Origin.of(cfg.site.origin)
        self.display = display
        self.backend = backend
        # the counters and the plan, starting with the start waypoints to fly
        self.state = MissionState(queue=[tuple(map(float, wp))
                                         for wp in cfg.flight.start_waypoints])
        self.search = Search(cfg, backend) if search is None else search
        self.cockpit = Cockpit(cfg, link, self.log, self.origin, poll_s)
        self.fence = self.cockpit.fence
        self.ground = GroundStatus(link, self.log)  # the search's lines on the ground station

    @property
    def progress(self) -> MissionState:
        """The mission's state, as the display and the result read it."""
        return self.state

    def request_stop(self, why: str) -> None:
        """Ask the mission to end at its next check with `flight.signal_action` (from a
        signal handler; safe to call from the event loop at any time)."""
        self.cockpit.request_stop(why)

    # ---- the loop, top to bottom -------------------------------------------------------
    async def run(self) -> dict:
        cfg, cockpit = self.cfg, self.cockpit
        if self.resume:
            self.log.append("event", None, kind="resume_requested")
        else:
            self.log.append("config", None, config=cfg.to_dict())
        if self.backend == "numba":  # JIT before take-off, not in the first hover
            self.log.append("event", None, kind="warm_up", seconds=warm_up())
        end: MissionEnd | None = None
        try:
            self._phase("connect")
            await startup.connect(cockpit)
            if self.resume:
                self.search = resume.restore(self.run_dir, cfg, self.backend, self.state,
                                             cockpit)
            else:
                await self._take_off_or_require_airborne()
                await self._calibrate()
            await self._search()
        except MissionEnd as e:
            end = e
        except UnsafeCommand as e:
            end = MissionEnd("unsafe_command", str(e), action="hold")
        except LinkError as e:
            end = MissionEnd("link_error", str(e), command_end=cockpit.in_charge)
        except (asyncio.CancelledError, KeyboardInterrupt):
            end = MissionEnd("signal", "cancelled", action=cfg.flight.signal_action,
                             command_end=cockpit.in_charge)
        except Exception as e:  # noqa: BLE001 - the guard: any bug still ends the flight safely
            self.log.append("event", cockpit.now(), kind="internal_error",
                            error=f"{type(e).__name__}: {e}",
                            traceback=traceback.format_exc(limit=20))
            end = MissionEnd("internal_error", f"{type(e).__name__}: {e}",
                             command_end=cockpit.in_charge)
        self._record_gas()  # readings that came while the last update ran: kept too
        self.log.append("event", cockpit.now(), kind="end", reason=end.reason, message=str(end),
                        sensor=cockpit.sensor.counts())
        self.ground.end(end.reason, self.state.post, cockpit.now())
        if end.command_end:
            await ending.end_action(cockpit, end.action or cfg.flight.end_action, self._phase)
        await ending.disarm_if_grounded(cockpit)
        self._record_gas()
        return self._finish(end)

    def _record_gas(self) -> None:
        """Every gas reading still waiting in the link into the log (`gas` records)."""
        try:
            self.cockpit.drain_gas()
        except Exception:  # noqa: BLE001 - a broken link must not stop the ending
            pass

    async def _search(self) -> None:
        f, state = self.cfg.flight, self.state
        while True:
            if state.pending is None:
                planned = not state.queue  # an iteration = a hover after the start waypoints
                target = state.queue.pop(0) if state.queue else self._plan()  # plan
                state.pending = (target, planned)
                self._checkpoint()
            target, planned = state.pending
            try:
                leg = await self._fly_to(target)              # fly (reading on the leg)
                hover = await self._hover(leg)                # hover, read
            except Disturbance as d:
                await self._recover(d)
                continue                                      # fly the same target again
            self.cockpit.hover_done()
            self._count_short(hover)
            post = None
            if len(hover.gas):
                self._record(hover)                           # estimate wind
                post = self._update(hover)                    # simulate, score
            if planned:
                state.iteration += 1
            state.pending = None
            self._checkpoint()
            if not state.queue and post is not None:
                self._check_converged()
            # the budget holds even when min_iterations >= max_iterations
            if state.iteration >= f.max_iterations:
                raise MissionEnd("max_iterations", f"{f.max_iterations} iterations done")
            self._check_budget()

    # ---- the steps ---------------------------------------------------------------------
    async def _take_off_or_require_airborne(self) -> None:
        cockpit, f = self.cockpit, self.cfg.flight
        st = self.link.state()
        if st.in_air:
            self._phase("airborne")
        elif not f.takeoff:
            raise MissionEnd("on_ground", "vehicle is on the ground and flight.takeoff is "
                             "false; take off manually or set flight.takeoff: true",
                             command_end=False)
        else:
            await startup.preflight(cockpit)
            self._phase("takeoff")
            await cockpit.command("arm", self.link.arm)
            cockpit.take_charge()  # from here on a mode we did not command is the pilot's
            alt = f.altitude_m
            await cockpit.command("takeoff", lambda: self.link.takeoff(alt), alt_m=alt)
            async for tick in cockpit.wait(lambda snap: snap.state.position is not None
                                           and snap.state.position.rel_alt_m >= 0.9 * alt,
                                           f.leg_timeout_s, "takeoff_timeout",
                                           "did not reach the takeoff altitude"):
                self._route(tick)
        cockpit.take_charge()
        self.state.t_takeoff_s = cockpit.now()
        self.state.path.append(cockpit.here())
        self._checkpoint()

    async def _calibrate(self) -> None:
        """The wind calibration pattern (`agent.flight.calibration`), its first leg toward
        the first waypoint; a disturbance ends the pattern (the search starts)."""
        cockpit, w = self.cockpit, self.cfg.wind
        toward = self.state.queue[0] if self.state.queue else cockpit.here()
        for p in calibration.pattern(cockpit, toward):
            try:
                await self._fly_to(p)
            except Disturbance as d:
                await self._recover(d)
                return
            t_end = cockpit.now() + w.settle_s + w.window_s
            async for tick in cockpit.poll(cockpit.poll_s, cockpit.clock_reached(t_end),
                                           sense="skip", guard="before"):
                self._route(tick, show=False)

    async def _recover(self, d: Disturbance) -> None:
        """A disturbance: the hover in progress is discarded (`agent.flight.faults`)."""
        async with aclosing(faults.recover(self.cockpit, d)) as ticks:
            async for tick in ticks:
                self._route(tick)

    def _plan(self) -> tuple[float, float]:
        self._phase("plan")
        cockpit = self.cockpit
        rule, self.state.confirm = ("confirm" if self.state.confirm else None), False
        choice = self.search.next_target(cockpit.here(), self.fence.box, self.state.iteration,
                                         rule=rule)
        self.log.append("plan", cockpit.now(), rule=choice.rule, east_m=choice.east_m,
                        north_m=choice.north_m, expected_gain_nats=choice.expected_gain_nats,
                        clipped=choice.clipped, p_see=choice.p_see)
        return (choice.east_m, choice.north_m)

    async def _fly_to(self, target: tuple[float, float]) -> Leg | None:
        """Fly to `target` (clipped to the fence); the leg's valid gas readings when
        flight.transit_readings (else None)."""
        cockpit = self.cockpit
        keep = self.cfg.flight.transit_readings
        cur = cockpit.here()
        (e, n), clipped = safety.constrain_target(self.fence, cur, target,
                                                  same_m=self.cfg.flight.arrive_tol_m)
        if clipped:
            self.log.append("event", cockpit.now(), kind="clipped", asked=list(target), sent=[e, n])
        self._phase("fly")
        self.state.waypoints.append((e, n))
        await cockpit.send_goto((e, n), cur)
        lagged = not self.search.ogs_response_ideal
        track = PathTrack() if lagged or keep else None
        ts, gs = [], []
        async for tick in cockpit.arrive((e, n), "leg_timeout",
                                         f"waypoint ({e:.1f}, {n:.1f}) not reached",
                                         None if track is None else track.see,
                                         sense="keep" if keep else "skip"):
            self._route(tick)
            for r in self._valid(tick.gas, Counter()):
                ts.append(r.t_s)
                gs.append(r.value)
        if lagged and track.t:  # the leg, for the model of the sensor's lag
            self.log.append("path", cockpit.now(), samples_t_s=track.t, east_m=track.e,
                            north_m=track.n)
            self.search.add_path(track.t, track.e, track.n)
        here = cockpit.here()
        self.state.distance_m += math.hypot(here[0] - cur[0], here[1] - cur[1])
        self.state.path.append(here)
        if not keep:
            return None
        if track.t:  # positions on the leg's track, else where it ended
            track_t = np.asarray(track.t)
            pos = (np.interp(ts, track_t, track.e), np.interp(ts, track_t, track.n))
        else:
            pos = (np.full(len(ts), here[0]), np.full(len(ts), here[1]))
        order = np.argsort(ts, kind="stable")
        return Leg(np.asarray(ts, float)[order], pos[0][order], pos[1][order],
                   np.asarray(gs, float)[order])

    async def _hover(self, leg: Leg | None = None) -> Hover:
        """Hold for hover_s (vehicle clock) collecting valid gas readings (`leg`: the
        readings of the leg flown to it, kept with them). A short hover
        (under min_valid_readings) is extended by the same time up to max_short_hovers
        times (flight.short_hover: repeat; then the sensor is dead) or returned marked
        short (skip)."""
        cockpit, f, sen = self.cockpit, self.cfg.flight, self.cfg.sensor
        self._phase("hover")
        cockpit.skip_readings()  # what arrived in transit is not a hover reading
        t0 = cockpit.now()
        ts, gs, rejected = [], [], Counter()
        attempts = f.max_short_hovers if f.short_hover == "repeat" else 1
        for attempt in range(attempts):
            t_end = cockpit.now() + f.hover_s
            async for tick in cockpit.poll(cockpit.poll_s, cockpit.clock_reached(t_end),
                                           sense="keep", guard="before"):
                self._route(tick, show=False)
                for r in self._valid(tick.gas, rejected):
                    ts.append(r.t_s)
                    gs.append(r.value)
                    self.state.last_gas = r.value
                self._show()
            if len(gs) >= f.min_valid_readings:
                break
            self.log.append("event", cockpit.now(), kind="hover_extended"
                            if f.short_hover == "repeat" else "hover_short", valid=len(gs),
                            attempt=attempt + 1, rejected=dict(rejected))
        short = len(gs) < f.min_valid_readings
        if short and f.short_hover == "repeat":
            raise MissionEnd("sensor_dead", f"only {len(gs)} valid gas readings in "
                             f"{attempts * f.hover_s:.0f} s hovering; check the sensor "
                             f"(name {sen.name!r}; rejected: {dict(rejected) or 'none'})")
        here = cockpit.here()
        order = np.argsort(ts, kind="stable")
        return Hover(t0, cockpit.now(), here[0], here[1], np.asarray(ts, float)[order],
                     np.asarray(gs, float)[order], dict(rejected), short, leg)

    def _valid(self, gas: list, rejected: Counter) -> list:
        """The readings of `gas` the sensor check passes; the others counted in `rejected`
        by reason."""
        keep = []
        for r in gas:
            why = self.cockpit.sensor.check(r.t_s, r.name, r.value, r.source)
            if why is None:
                keep.append(r)
            else:
                rejected[why] += 1
        return keep

    def _count_short(self, hover: Hover) -> None:
        """flight.short_hover: skip -- a short hover is skipped; too many in a row = dead."""
        f = self.cfg.flight
        if not hover.short:
            self.state.short = 0
            return
        self.state.short += 1
        self.log.append("event", self.cockpit.now(), kind="hover_skipped",
                        valid=len(hover.gas), in_a_row=self.state.short)
        if self.state.short >= f.max_short_hovers:
            raise MissionEnd("sensor_dead", f"{self.state.short} short hovers in a row "
                             f"(under {f.min_valid_readings} valid readings each)")

    def _route(self, tick: Tick, show: bool = True) -> None:
        """A poll's attitude samples to the wind tracker, the autopilot's own wind estimates
        to the search; the display refreshed (`show`)."""
        self.search.add_attitude(tick.attitude)
        self.search.add_autopilot_wind(tick.autopilot_wind)
        if show:
            self._show()

    def _record(self, h: Hover) -> None:
        """Close the wind windows up to now into the wind history; log them and the
        readings (each with the wind the model uses at its time)."""
        cockpit = self.cockpit
        self._route(cockpit.read(), show=False)  # every attitude sample up to now (gas: unused)
        leg = [] if h.leg is None else self.search.reading_records(
            h.leg.t_s, h.leg.east_m, h.leg.north_m, h.leg.gas, transit=True)
        for r in (self.search.close_wind(cockpit.now()) + leg
                  + self.search.reading_records(h.t_s, h.east_m, h.north_m, h.gas)):
            self.log.append(r.type, r.t_s, **r.fields)
        if h.rejected:
            self.log.append("event", cockpit.now(), kind="readings_rejected",
                            count=sum(h.rejected.values()), reasons=h.rejected)

    def _update(self, h: Hover) -> Posterior:
        self._phase("update")
        post = self.search.update(*h.readings())
        self.state.post = post
        self.log.append("posterior", self.cockpit.now(), iteration=self.state.iteration,
                        **post.summary())
        self.ground.update(post, self.cockpit.now())
        self._show()
        return post

    def _check_converged(self) -> None:
        v = self.search.verdict(self.state.iteration)
        self.state.confirm = v.confirm
        if v.converged:
            raise MissionEnd("converged", v.reason)
        now = self.cockpit.now()
        if v.confirm:
            post = self.search.post
            self.log.append("event", now, kind="confirm", reason=v.reason,
                            nearest_reading_m=v.nearest_reading_m,
                            target=[post.map_east_m, post.map_north_m])
        elif v.reason:  # proposed, but the check disagrees: search on
            self.log.append("event", now, kind="not_converged", reason=v.reason)

    def _check_budget(self) -> None:
        """The flight-time budget, keeping the time to fly home (after each hover)."""
        f = self.cfg.flight
        if self.state.t_takeoff_s is None:
            return
        snap = self.cockpit.snapshot()
        elapsed = snap.t_s - self.state.t_takeoff_s
        left = safety.time_left_s(elapsed, f.max_flight_s, snap.dist_home_m, f.altitude_m,
                                  f.speed_mps, f.reserve_factor)
        if left < 0:
            raise MissionEnd("flight_time", f"flight time {elapsed:.0f} s: no time left in "
                             f"the {f.max_flight_s:.0f} s budget after keeping the way home",
                             action=f.reserve_action)

    def _finish(self, end: MissionEnd) -> dict:
        records, _ = read_flightlog(self.run_dir / "flight.jsonl")
        if self.state.post is None and self.resume:  # never worse than the log holds
            self.search, _ = resume.replay(self.run_dir, self.cfg, self.backend, records,
                                           self.state)
        result = ending.write_result(self.run_dir, self.cfg, self.search, self.state,
                                     records, end, self.cockpit)
        self.log.append("result", self.cockpit.now(), result=result)
        self.log.close()
        self._phase("done")
        return result

    # ---- display -----------------------------------------------------------------------
    def _checkpoint(self) -> None:
        resume.checkpoint(self.run_dir, self.state, self.cockpit, self.search)

    def _phase(self, phase: str) -> None:
        self.state.phase = phase
        self._show()

    def _show(self) -> None:
        if self.display is not None:
            self.display.update(self)
