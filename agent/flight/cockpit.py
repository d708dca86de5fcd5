"""The vehicle as the mission loop sees it: one snapshot per poll, commands, waits, checks.

Every loop that waits on the vehicle is one `poll`: each poll takes one `Snapshot` of the
vehicle state; every safety check of that poll (stop request, link, pilot override, sensor,
the guards of `agent.safety.guards`) runs on it. Gas readings are drained once per poll
(`sense`); what is not a hover reading only tells the sensor check that the sensor is
alive (`skip_readings`). The attitude and autopilot wind drained are held until a `Tick`
hands them to the mission, which routes them (to the wind estimate). A lost link is waited
for here (`await_link`). Units: m, s on the vehicle clock unless a docstring says wall
clock; positions in local east/north metres.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator, Callable
from contextlib import contextmanager
from dataclasses import dataclass

from agent.flight.interrupts import Disturbance, LinkDown, MissionEnd
from agent.io.config import Config
from agent.io.flightlog import FlightLog
from agent.io.geo import Origin
from agent.safety import rules as safety
from agent.safety.guards import Guards
from agent.safety.ownership import ModeOwnership
from agent.safety.sensor_check import SensorCheck
from agent.vehicle.link import LinkError, VehicleLink, VehicleState

# which modes (agent.vehicle.modes.modes_after) each agent command leads to
COMMAND_MODES = {"arm": "arm", "takeoff": "takeoff", "goto": "search", "hold": "hold",
                 "land": "land", "rtl": "rtl"}


def mode_name(st: VehicleState) -> str | None:
    """The autopilot's own mode name (HEARTBEAT), else MAVSDK's."""
    return st.mode.name if st.mode is not None else st.flight_mode


@dataclass(frozen=True)
class Snapshot:
    """One read of the vehicle: its state, the vehicle clock `t_s` (s; 0 before telemetry),
    its `mode` (`mode_name`), the position `here` (local east/north m, None without a fix)
    and its distance from home `dist_home_m` (m; 0 while either is unknown)."""

    state: VehicleState
    t_s: float
    mode: str | None
    here: tuple[float, float] | None
    dist_home_m: float


@dataclass(frozen=True)
class Tick:
    """One poll: the snapshot its safety checks ran on (None if none ran), the gas readings
    it drained (`sense="keep"` or `"gas"`; else empty), and the attitude samples (in the air
    only) and autopilot wind estimates drained since the last tick that carried them."""

    snapshot: Snapshot | None
    gas: list
    attitude: list
    autopilot_wind: list


@dataclass(frozen=True)
class CockpitState:
    """The cockpit's part of the checkpoint: home (absolute altitude m, local east/north m),
    fence breaches so far, the modes the agent's last command leads to."""

    home_abs_alt: float | None = None
    home_en: tuple[float, float] | None = None
    breaches: int = 0
    own: frozenset[str] = frozenset()

    def to_checkpoint(self) -> dict:
        return {"home_abs_alt_m": self.home_abs_alt,
                "home_en": None if self.home_en is None else list(self.home_en),
                "breaches": self.breaches, "own_modes": sorted(self.own)}

    @classmethod
    def from_checkpoint(cls, cp: dict) -> CockpitState:
        """From checkpoint.json's keys (`to_checkpoint`); a missing home stays unknown."""
        home = cp.get("home_abs_alt_m") is not None
        return cls(float(cp["home_abs_alt_m"]) if home else None,
                   tuple(cp["home_en"]) if home else None, int(cp.get("breaches", 0)),
                   frozenset(cp.get("own_modes") or ()))


class Cockpit:
    """The link with the mission's safety state, changed only through its methods."""

    def __init__(self, cfg: Config, link: VehicleLink, log: FlightLog, origin: Origin,
                 poll_s: float) -> None:
        self.cfg = cfg
        self.link = link
        self.log = log
        self.origin = origin
        self.poll_s = poll_s
        self.fence = safety.fence_from_config(cfg)
        self.guards = Guards(cfg.flight, self.fence)
        self.sensor = SensorCheck.from_config(cfg.sensor)
        self.owner = ModeOwnership(lag_s=cfg.flight.mode_lag_s)
        self.home_abs_alt: float | None = None
        self.home_en: tuple[float, float] | None = None
        self.in_charge = False  # armed by the agent or handed over airborne
        self.stopped = asyncio.Event()  # a stop request, for waits that cannot poll
        self.stop_request: str | None = None
        self.returning = False  # flying back inside the fence: no fence/jump checks
        self.ending = False  # the end action: no checks, a lost link is final
        self.breaches = 0
        self.disturbed = 0  # disturbances since the last completed hover
        self.last_mode: str | None = None
        self.end_action_sent: str | None = None
        self._stale = False
        self._snap: Snapshot | None = None  # the last one the checks ran on
        self._attitude: list = []  # drained, not yet handed on by a tick
        self._autopilot_wind: list = []

    # ---- the state, changed here only --------------------------------------------------
    def take_home(self, snap: Snapshot) -> None:
        """Home from the first healthy snapshot (its home, else where it is now)."""
        st = snap.state
        home = st.home or st.position
        self.home_abs_alt = home.abs_alt_m - (0.0 if st.home else st.position.rel_alt_m)
        self.home_en = self.origin.to_local(home.lat_deg, home.lon_deg)
        self.last_mode = snap.mode
        self.sensor.restart(snap.t_s)

    def take_charge(self) -> None:
        """From here on a mode the agent did not command is the pilot's."""
        self.in_charge = True

    def note_disturbance(self) -> int:
        """One more disturbance since the last completed hover; returns how many."""
        self.disturbed += 1
        return self.disturbed

    def hover_done(self) -> None:
        self.disturbed = 0

    def note_breach(self) -> int:
        """One more fence breach; returns how many so far."""
        self.breaches += 1
        return self.breaches

    @contextmanager
    def returning_inside(self):
        """Flying back inside the fence: no fence or jump checks meanwhile."""
        self.returning = True
        try:
            yield
        finally:
            self.returning = False

    def begin_ending(self) -> None:
        """The end action: no checks from here, a lost link is final."""
        self.ending = True

    def end_action_done(self, action: str) -> None:
        self.end_action_sent = action

    def saved(self) -> CockpitState:
        """What a resumed mission needs of this cockpit (`restore`)."""
        return CockpitState(self.home_abs_alt, self.home_en, self.breaches, self.owner.own)

    def restore(self, state: CockpitState) -> None:
        """Resume: home, breaches and the modes the agent owns (as saved); the agent is
        in charge again once `take_charge` is called."""
        self.owner.own, self.owner.active = state.own, True
        if state.home_abs_alt is not None:
            self.home_abs_alt, self.home_en = state.home_abs_alt, state.home_en
        self.breaches = state.breaches

    # ---- reading the vehicle -----------------------------------------------------------
    def snapshot(self) -> Snapshot:
        st = self.link.state()
        t = float(st.time_s) if st.time_s is not None else 0.0
        here = None if st.position is None else self.origin.to_local(st.position.lat_deg,
                                                                     st.position.lon_deg)
        dist = 0.0
        if here is not None and self.home_en is not None:
            dist = math.hypot(here[0] - self.home_en[0], here[1] - self.home_en[1])
        return Snapshot(st, t, mode_name(st), here, dist)

    def now(self) -> float:
        """The vehicle clock (s)."""
        t = self.link.state().time_s
        return float(t) if t is not None else 0.0

    def clock_reached(self, t_s: float) -> Callable[[], bool]:
        """A `poll` end: the vehicle clock at `t_s` (s) or later."""
        return lambda: self.now() >= t_s

    def here(self) -> tuple[float, float]:
        """The vehicle's position (local east/north m); it must have a fix."""
        p = self.link.state().position
        return self.origin.to_local(p.lat_deg, p.lon_deg)

    def dist_home(self) -> float:
        return self.snapshot().dist_home_m

    @staticmethod
    def dist_to(snap: Snapshot, e: float, n: float) -> float:
        """Distance (m) from the snapshot's position to (e, n); inf without a fix."""
        return math.inf if snap.here is None else math.hypot(snap.here[0] - e, snap.here[1] - n)

    def expect(self, command: str) -> frozenset[str]:
        """The modes `command` leads to on this vehicle (see agent.vehicle.modes)."""
        return self.link.modes_after(command)

    def sense(self) -> list:
        """Attitude and autopilot wind held for the next tick; returns the new gas readings."""
        samples = self.link.drain_attitude()
        if not self.link.state().in_air:
            samples = []  # on the ground the tilt says nothing about the wind
        self._attitude.extend(samples)
        self._autopilot_wind.extend(self.link.drain_autopilot_wind())
        return self.drain_gas()

    def read(self) -> Tick:
        """One sense now, outside a poll: its gas and every attitude sample and autopilot
        wind estimate held."""
        gas = self.sense()
        return Tick(None, gas, *self._take_wind())

    def _take_wind(self) -> tuple[list, list]:
        att, apw = self._attitude, self._autopilot_wind
        self._attitude, self._autopilot_wind = [], []
        return att, apw

    def drain_gas(self) -> list:
        """The new gas readings, each recorded as it came (a `gas` record: hover or not,
        valid or not); a second sender of the sensor's name is reported once (an
        `gas_sender_ignored` event; its readings are refused by the sensor check)."""
        readings = self.link.drain_gas()
        for r in readings:
            source = getattr(r, "source", "")
            # written at once, fsynced with the next synced record (2-10 Hz: an fsync
            # each would hold the loop up on a slow disk)
            self.log.append("gas", r.t_s, sync=False, name=r.name, value=r.value,
                            source=source)
            if self.sensor.note_source(r.name, source):
                self.log.append("event", r.t_s, kind="gas_sender_ignored", source=source,
                                used=self.sensor.source, message=(
                                    f"a second sender ({source}) of {r.name!r} readings: "
                                    f"ignored; the first one seen ({self.sensor.source}) is "
                                    "the sensor"))
        return readings

    def skip_readings(self) -> None:
        """Sense, keeping no gas reading: they only tell the sensor check it is alive."""
        for r in self.sense():
            self.sensor.seen(r.t_s, r.name, getattr(r, "source", ""))

    # ---- checks ------------------------------------------------------------------------
    def request_stop(self, why: str) -> None:
        if self.stop_request is None:
            self.stop_request = why
        self.stopped.set()

    async def guard(self) -> None:
        """Every safety check, each poll; a lost link is waited for here."""
        try:
            self.check_vehicle()
        except LinkDown:
            await self.await_link()
            self.check_vehicle()

    async def await_link(self) -> None:
        """Link lost: send nothing; wait (wall clock) for it to come back in the mode it was
        left in, else end the mission without commands."""
        lc = self.cfg.link
        mode_before = self.last_mode
        t_lost = time.monotonic()
        self.log.append("event", self.now(), kind="link_lost", mode=mode_before,
                        wait_s=lc.reconnect_timeout_s)

        def back() -> bool:
            if self.link.state().connected:
                return True
            if self.stop_request is not None:
                raise MissionEnd("signal", f"stopped by {self.stop_request} while the link "
                                 "was down; nothing could be sent", command_end=False)
            if time.monotonic() - t_lost > lc.reconnect_timeout_s:
                raise MissionEnd("link_lost", f"vehicle link lost for over "
                                 f"{lc.reconnect_timeout_s:.0f} s; the autopilot's own "
                                 "failsafe is in charge", command_end=False)
            return False

        every_s = max(self.poll_s, 0.05)
        async for _ in self.poll(every_s, back, sense=None, guard=None, wind=False):
            pass
        # the link is back: let fresh telemetry arrive (bounded), then check it
        t_back = time.monotonic()
        async for _ in self.poll(every_s, lambda: time.monotonic() - t_back >= 1.0,
                                 sense=None, guard=None, wind=False):
            pass
        snap = self.snapshot()
        out_s = time.monotonic() - t_lost
        mode = snap.mode
        if mode != mode_before:
            raise MissionEnd("link_lost", f"link back after {out_s:.1f} s but the vehicle is "
                             f"in {mode} (left in {mode_before}): the autopilot or "
                             "the pilot has it; the agent does not resume", command_end=False)
        here = self.here()
        inside = safety.contains(self.fence, here, tol_m=self.cfg.flight.arrive_tol_m)
        self.log.append("event", snap.t_s, kind="link_restored", outage_s=out_s,
                        mode=mode, east_m=here[0], north_m=here[1], inside=inside)
        self.sensor.restart(snap.t_s)
        self.guards.forget_position()
        self.skip_readings()  # whatever arrived around the outage is not trusted

    def check_vehicle(self) -> None:
        """Raise MissionEnd, LinkDown or Disturbance for the first problem of one snapshot."""
        f = self.cfg.flight
        if self.stop_request is not None:
            raise MissionEnd("signal", f"stopped by {self.stop_request}",
                             action=f.signal_action)
        snap = self._snap = self.snapshot()
        st, now, mode = snap.state, snap.t_s, snap.mode
        if not st.connected:
            raise LinkDown()
        why = self.owner.check(mode, now, st.heartbeats) if self.in_charge else None
        if why is not None:
            self.log.append("event", now, kind="pilot_override", mode=mode,
                            mavsdk_mode=st.flight_mode, own=sorted(self.owner.own))
            raise MissionEnd("pilot_override", f"{why}: someone else has the vehicle; the "
                             "agent stopped commanding", command_end=False)
        self.last_mode = mode
        if self.sensor.dead(now):
            raise MissionEnd("sensor_dead", f"no {self.cfg.sensor.name} reading for "
                             f"{self.sensor.silent_s(now):.0f} s (sensor.dead_timeout_s "
                             f"{self.cfg.sensor.dead_timeout_s:.0f} s)")
        stale = self.sensor.stale(now)
        if stale != self._stale:
            self._stale = stale
            self.log.append("event", now, kind="sensor_stale" if stale else "sensor_recovered",
                            silent_s=self.sensor.silent_s(now))
        if not self.in_charge:
            return
        found = self.guards.check(st, snap.here, snap.dist_home_m, returning=self.returning)
        if found is None:
            return
        if found.end:
            raise MissionEnd(found.kind, found.message, action=found.action)
        raise Disturbance(found.kind, found.message, **found.fields)

    # ---- the poll ----------------------------------------------------------------------
    async def poll(self, every_s: float | Callable[[], float],
                   until: Callable[[], bool] | None = None, *, sense: str | None = "skip",
                   guard: str | None = "after", wind: bool = True) -> AsyncIterator[Tick]:
        """Every loop that waits on the vehicle. Each round: `until()` (True ends the poll
        before sleeping; it may raise), a sleep of `every_s` (s, wall clock; a callable gives
        it each round), then the safety checks (`guard="before"`), the sense, the checks
        (`guard="after"`; None: none), and a `Tick`. `sense`: "keep" (the gas readings are
        the tick's), "skip" (`skip_readings`), "gas" (gas only, no attitude), "discard" (gas
        drained unrecorded), None (nothing drained). `wind`: the tick hands on the attitude
        and autopilot wind held (False: they stay held, for a poll nobody routes)."""
        while until is None or not until():
            await asyncio.sleep(every_s() if callable(every_s) else every_s)
            if guard == "before":
                await self.guard()
            gas = self._sense(sense)
            if guard == "after":
                await self.guard()
            yield Tick(self._snap if guard else None, gas,
                       *(self._take_wind() if wind else ([], [])))

    def _sense(self, how: str | None) -> list:
        if how == "keep":
            return self.sense()
        if how == "skip":
            self.skip_readings()
        elif how == "gas":
            return self.drain_gas()
        elif how == "discard":
            self.link.drain_gas()
        elif how is not None:
            raise ValueError(f"poll: sense {how!r} is not keep, skip, gas, discard or None")
        return []

    # ---- acting ------------------------------------------------------------------------
    async def command(self, kind: str, make, **fields) -> None:
        """Send a command (`make()` returns the awaitable), retrying a denied or unanswered
        one link.command_retries times with doubling backoff (wall clock), watching the
        vehicle meanwhile. All attempts failed = MissionEnd('command_failed')."""
        lc = self.cfg.link
        err: Exception | None = None
        for attempt in range(lc.command_retries + 1):
            if not self.link.state().connected:
                if self.ending:
                    raise LinkError(f"{kind}: vehicle link lost")
                await self.await_link()
            if not self.ending:
                self.skip_readings()  # commands are sent in transit: no hover readings
                self.check_vehicle()  # the pilot may have taken over while we computed
            self.log.append("command", self.now(), kind=kind, **fields,
                            **({"attempt": attempt + 1} if attempt else {}))
            try:
                await make()
                snap = self.snapshot()
                self.owner.commanded(self.expect(COMMAND_MODES[kind]), snap.t_s,
                                     current=snap.mode, heartbeats=snap.state.heartbeats)
                return
            except LinkError as e:
                err = e
                self.log.append("event", self.now(), kind="command_failed", command=kind,
                                attempt=attempt + 1, message=str(e))
            if attempt < lc.command_retries:  # back off, keeping watch
                t_end = time.monotonic() + lc.command_backoff_s * 2 ** attempt
                async for _ in self.poll(
                        lambda t_end=t_end: min(t_end - time.monotonic(),
                                                max(self.poll_s, 0.05)),
                        lambda t_end=t_end: t_end - time.monotonic() <= 0, sense="skip",
                        guard=None if self.ending else "after", wind=False):
                    pass  # not hover readings, but the sensor is alive
        raise MissionEnd("command_failed", f"{kind} failed {lc.command_retries + 1} times "
                         f"(last: {err}); the mission ends")

    async def wait(self, cond: Callable[[Snapshot], bool], timeout_s: float, reason: str,
                   message: str, watch: Callable[[Snapshot], None] | None = None,
                   sense: str = "skip") -> AsyncIterator[Tick]:
        """Wait on the vehicle clock for cond(snapshot), checking safety meanwhile, a tick
        each poll; `watch` sees every snapshot taken; `sense` as in `poll`."""
        t_end = self.now() + timeout_s

        def done() -> bool:
            if self._met(cond, watch):
                return True
            if self.now() > t_end:
                raise MissionEnd(reason, f"{message} within {timeout_s:.0f} s")
            return False

        async for tick in self.poll(self.poll_s, done, sense=sense, guard="after"):
            yield tick

    def _met(self, cond: Callable[[Snapshot], bool],
             watch: Callable[[Snapshot], None] | None) -> bool:
        snap = self.snapshot()
        if watch is not None:
            watch(snap)
        return cond(snap)

    async def arrive(self, target: tuple[float, float], reason: str, message: str,
                     watch: Callable[[Snapshot], None] | None = None,
                     sense: str = "skip") -> AsyncIterator[Tick]:
        """Wait until within flight.arrive_tol_m of `target` (flight.leg_timeout_s), a tick
        each poll; `watch` sees every snapshot of the leg; `sense` as in `poll`."""
        f = self.cfg.flight
        e, n = target
        async for tick in self.wait(lambda snap: self.dist_to(snap, e, n) <= f.arrive_tol_m,
                                    f.leg_timeout_s, reason, message, watch, sense):
            yield tick

    async def send_goto(self, target: tuple[float, float], cur: tuple[float, float],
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
        await self.command("goto", lambda: self.link.goto(lat, lon, abs_alt, speed), east_m=e,
                           north_m=n, lat=lat, lon=lon, abs_alt_m=abs_alt, speed_mps=speed)
