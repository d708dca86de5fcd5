"""Helpers shared by the test modules (import them: `from tests.helpers import ...`; pytest
fixtures shared by several modules go in conftest.py).

- Missions on the in-process vehicle (test_mission, test_mission_faults): a 40 m x 40 m
  site with a coarse model, an analytic plume environment, `make_cfg`, `make_vehicle`
  (lockstep clock), `fly` (one mission -> result, flight-log records) and record filters.
- Missions on the scripted MAVLink vehicle in its own process (test_faults, test_resume):
  `FAULTS_SITE` and `FAULTS_SCENARIO`.
- Hovers for fitting the tilt law (test_wind, test_cli): `calibration_hovers`.
- A fresh loopback UDP port for a scripted vehicle or a link: `free_port`.
- The 40 m x 30 m site of the hidden-source likelihood tests (test_encounter,
  test_meander, test_physics): `hidden_source_cfg`.
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import math
import socket
import time
from pathlib import Path

import numpy as np

from agent.io.config import Config, config_from_dict
from agent.io.flightlog import read_flightlog
from agent.io.geo import Origin
from agent.mission import Mission
from agent.science.wind import WindCalibration, attitude_for_wind
from sim_harness.inprocess import InProcessVehicle

# ---- missions on the in-process vehicle ------------------------------------------------

ORIGIN = (47.3977, 8.5456)
SITE = (0.0, 40.0)
SOURCE = (12.6, 21.3)  # the hidden leak of the analytic plume, local metres; off the
# corners of the 2 m candidate lattice (at a corner four candidates tie: DESIGN.md)
WIND = (2.0, 0.0)  # toward east, m/s
HOME = (20.0, 5.0)  # vehicle start (home), local metres
START_WPS = [[30.0, 14.0], [30.0, 28.0]]  # 18 m downwind of the source, either side
SPEEDUP = 50.0
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# Bound on the localization error with the analytic plume, m. The source sits between
# candidate centres (odd metres), 1.41 m from the nearest four; in trial runs (seeds 0..5,
# both planner rules, known ambient) every estimate was one of those. 4 m admits the next
# ring of candidates and excludes the rest of the 40 m x 40 m site.
BOUND_M = 4.0

BASE = {
    "site": {"origin": {"lat": ORIGIN[0], "lon": ORIGIN[1]}, "east_m": list(SITE),
             "north_m": list(SITE)},
    # the ambient is known: with 'auto' (a low quantile) and every start hover inside this
    # strong plume, the ambient is overestimated and the estimate slides downwind
    "sensor": {"ambient": 420.0},
    "model": {"cell_m": 2.0, "candidate_spacing_m": 2.0},
    "fence": {"margin_m": 5.0},
    # 6 s hovers weigh 0.4 each: the posterior puts ~0.65 within 5 m of the MAP after 20 of
    # them, so these short test missions ask for 0.6 (the default 0.95 is tested alone)
    "flight": {"start_waypoints": START_WPS, "hover_s": 6.0, "max_leg_m": 20.0,
               "converge_mass": 0.6},
}


def make_cfg(**sections) -> Config:
    """BASE with `section={key: value}` overrides merged in, validated."""
    data = copy.deepcopy(BASE)
    for name, values in sections.items():
        data.setdefault(name, {}).update(values)
    return config_from_dict(data)


class PlumeEnv:
    """Analytic truth: wind(t) constant; gas(t, e, n) = ambient 420 + the steady plume of a
    2-D point source in uniform wind U with diffusivity K (the agent's model equation, in
    an unbounded plane): c = Q / (2 pi K) exp(U x / 2K) K0(U r / 2K), x downwind of the
    source, r the distance to it (>= 0.5 m), K0 by quadrature; with 10% multiplicative and
    2-unit additive seeded noise."""

    _T = np.linspace(0.0, 8.0, 801)  # K0(z) = int_0^inf exp(-z cosh t) dt, z >= 0.1 here

    def __init__(self, source=SOURCE, rate=1500.0, wind=WIND, diffusivity=2.0, seed=0):
        self.source, self.rate, self.w, self.k = source, rate, wind, diffusivity
        self.rng = np.random.default_rng(seed)

    def wind(self, t_s: float) -> tuple[float, float]:
        return self.w

    def concentration(self, east_m: float, north_m: float) -> float:
        u = math.hypot(*self.w)
        de, dn = east_m - self.source[0], north_m - self.source[1]
        x = (de * self.w[0] + dn * self.w[1]) / u
        r = max(math.hypot(de, dn), 0.5)
        a = u / (2.0 * self.k)
        integrand = np.exp(a * x - a * r * np.cosh(self._T))
        k0_term = float(np.sum(integrand[1:] + integrand[:-1]) * 0.5 * (self._T[1] - self._T[0]))
        return self.rate / (2.0 * math.pi * self.k) * k0_term

    def gas(self, t_s: float, east_m: float, north_m: float) -> float:
        c = self.concentration(east_m, north_m)
        return (420.0 + c * (1.0 + 0.1 * self.rng.standard_normal())
                + 2.0 * self.rng.standard_normal())


class LagPlumeEnv(PlumeEnv):
    """The analytic plume with the interface of a lagged sensor's truth (SensorLag):
    concentration(t, east[], north[]) and noisy(c) (the same noise as PlumeEnv.gas)."""

    def concentration(self, *args):
        if len(args) == 2:  # PlumeEnv's own (east, north)
            return super().concentration(*args)
        _, e, n = args
        return np.array([super(LagPlumeEnv, self).concentration(float(a), float(b))
                         for a, b in zip(e, n, strict=True)])

    def noisy(self, c: float) -> float:
        return (420.0 + c * (1.0 + 0.1 * self.rng.standard_normal())
                + 2.0 * self.rng.standard_normal())


class DeadSensorEnv(PlumeEnv):
    """The sensor reads NaN from `dies_s` of vehicle time on (from the start by default)."""

    def __init__(self, dies_s: float = 0.0):
        super().__init__()
        self.dies_s = dies_s

    def gas(self, t_s: float, east_m: float, north_m: float) -> float:
        return math.nan if t_s >= self.dies_s else super().gas(t_s, east_m, north_m)


class RecordingVehicle(InProcessVehicle):
    """Also records, for every goto, where the vehicle was when the target took effect."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.goto_from: list[tuple[float, float]] = []

    async def goto(self, lat_deg, lon_deg, abs_alt_m, speed_mps) -> None:
        await super().goto(lat_deg, lon_deg, abs_alt_m, speed_mps)
        self.goto_from.append((float(self.pos[0]), float(self.pos[1])))


def make_vehicle(cfg: Config, env=None, start=HOME, cls=InProcessVehicle, **kw):
    """The in-process vehicle on a lockstep clock (0.1 s of vehicle time per sensor poll),
    so no outcome depends on the machine's load."""
    kw.setdefault("lockstep_s", 0.1)
    return cls(env if env is not None else PlumeEnv(), Origin(cfg.site.origin.lat,
                                                              cfg.site.origin.lon),
               start, speedup=SPEEDUP, **kw)


def fly(cfg: Config, vehicle, run_dir: Path, trigger=None,
        search=None) -> tuple[dict, list[dict], dict]:
    """Run one mission -> (result, flight.jsonl records, trigger info). `trigger(vehicle)`
    is called once, from a side task, as soon as the log holds a 'reading' record; the info
    then holds the number of commands the vehicle had received before it. `search`: the
    estimator the mission uses (default: a new one)."""
    info: dict = {}

    async def go() -> dict:
        # lockstep: the vehicle clock moves only when polled, so the agent need not wait
        mission = Mission(cfg, vehicle, run_dir, search=search,
                          poll_s=0.001 if getattr(vehicle, "lockstep_s", None) else 0.02)

        async def watch() -> None:
            log = run_dir / "flight.jsonl"
            while not any(r["type"] == "reading" for r in read_flightlog(log)[0]):
                await asyncio.sleep(0.005)
            info["n_commands"] = len(vehicle.commands)
            trigger(vehicle)

        task = asyncio.create_task(watch()) if trigger is not None else None
        try:
            return await mission.run()
        finally:
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task

    result = asyncio.run(go())
    records, torn = read_flightlog(run_dir / "flight.jsonl")
    assert torn == 0
    return result, records, info


def of_type(records, kind: str) -> list[dict]:
    return [r for r in records if r["type"] == kind]


def gotos(records) -> list[tuple[float, float]]:
    return [(r["east_m"], r["north_m"]) for r in of_type(records, "command")
            if r["kind"] == "goto"]


def end_event(records) -> dict:
    (end,) = [r for r in of_type(records, "event") if r["kind"] == "end"]
    return end


def settle(vehicle, cond, vehicle_s: float) -> None:
    """Let the vehicle clock run on (up to `vehicle_s` more vehicle seconds) until cond()."""
    t_end = vehicle.t + vehicle_s
    while not cond() and vehicle.t < t_end:
        vehicle.drain_gas()  # one lockstep tick (on a wall clock: a poll)
        if vehicle.lockstep_s is None:
            time.sleep(0.005)


def dist(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


# ---- missions on the scripted MAVLink vehicle (its own process) --------------------------

FAULTS_SITE = {
    "site": {"origin": {"lat": 55.9445, "lon": -3.1892}, "east_m": [0, 40], "north_m": [0, 40]},
    "sensor": {"ambient": 420.0, "max_value": 5000.0},
    "model": {"cell_m": 2.0, "candidate_spacing_m": 2.0},
    "flight": {"altitude_m": 4.0, "hover_s": 6, "speed_mps": 4.0,
               "start_waypoints": [[12, 12], [26, 24]], "max_leg_m": 20,
               "max_iterations": 2, "min_iterations": 2},
    "fence": {"margin_m": 5},
    "link": {"reconnect_timeout_s": 10, "command_backoff_s": 0.2},
}
FAULTS_SCENARIO = {
    "name": "faults", "seed": 1,
    "source": {"east_m": 15.0, "north_m": 25.0, "release_rate": 500.0},
    "wind": {"kind": "constant", "speed_mps": 2.0, "toward_deg": 90.0},
    "sensor": {"ambient": 420.0, "noise_fraction": 0.1, "noise_floor": 2.0, "rate_hz": 2.0},
    "plume": {"cell_m": 2.0, "margin_m": 10.0, "spinup_s": 60.0},
    # ArduCopter: its gotos are DO_REPOSITION commands, which the faults count and deny
    # (on PX4 the agent streams offboard setpoints instead: tests/test_px4_sitl.py)
    "vehicle": {"flavour": "ardupilot", "east_m": 5.0, "north_m": 5.0, "speedup": 20.0},
}


# ---- hovers for fitting the tilt law --------------------------------------------------------


def calibration_hovers(true: WindCalibration, n_windy: int, n_calm: int, seed: int,
                       noise_deg: float = 0.0):
    """Steady hovers in `n_windy` random winds (1..8 m/s, any direction) and `n_calm` calm
    ones, random yaw, attitude from the law `true` plus `noise_deg` of Gaussian noise:
    (roll, pitch, yaw) rad and the true wind (east, north) m/s toward, each (n,)."""
    rng = np.random.default_rng(seed)
    speed = np.concatenate([rng.uniform(1.0, 8.0, n_windy), np.zeros(n_calm)])
    d = rng.uniform(0, 2 * math.pi, speed.size)
    yaw = rng.uniform(-math.pi, math.pi, speed.size)
    we, wn = speed * np.sin(d), speed * np.cos(d)
    r, p = attitude_for_wind(we, wn, yaw, true)
    r = r + math.radians(noise_deg) * rng.standard_normal(r.size)
    p = p + math.radians(noise_deg) * rng.standard_normal(p.size)
    return r, p, yaw, we, wn


# ---- network --------------------------------------------------------------------------
def free_port() -> int:
    """A free UDP port on 127.0.0.1 (bound and released: the caller binds it next)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def hidden_source_cfg(**model) -> Config:
    """A 40 m x 30 m site, ambient 0, a 1 m model (candidates every 1 m), fence margin
    5 m: the hidden-source likelihood tests' config, with `model` keys on top."""
    return config_from_dict({"site": {"east_m": [0, 40], "north_m": [0, 30]},
                             "sensor": {"ambient": 0.0},
                             "model": {"cell_m": 1.0, "candidate_spacing_m": 1.0, **model},
                             "fence": {"margin_m": 5.0},
                             "flight": {"start_waypoints": [[5, 5]]}})
