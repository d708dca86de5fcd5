"""Scenarios: a hidden leak, a wind schedule, a noisy sensor, a vehicle start. The truth.

A scenario YAML (see configs/scenario_default.yaml) says where the leak is, how much it
releases, how the wind blows (none, constant, or variable as in the paper: the direction
redrawn uniformly within +-spread every `redraw_s`), and how the sensor reads. The truth
plume (`plume.kind`) is never the agent's own uniform-wind model:
  turbulent (default)  `sim_harness.truth.turbulent.TurbulentPlume`: Stam's full velocity step with
                       small-scale turbulence, BFECC density advection;
  semi_lagrangian      the same with Stam's plain semi-Lagrangian density step (more
                       numerical, direction-dependent crosswind diffusion);
  filament             `sim_harness.puff.FilamentPlume`: Farrell et al. (2002) puffs with a
                       meandering, spatially varying wind (no grid, no shared code);
  intermittent         the same puff model, strongly intermittent: compact puffs let go at
                       random (Poisson) times, a strong meander with a large eddy scale
                       (150 m, 60 s): long zero stretches and spikes inside the plume.
  pompy                `sim_harness.truth.pompy_plume.PompyPlume`: the public pompy package's
                       Farrell et al. (2002) puff and wind models (code nobody here wrote):
                       thin, meandering, intermittent; its own wind field differs from
                       the mean wind the vehicle measures (`PompyParams`, `plume.pompy`).

Wind directions here are where the air moves TOWARD, degrees clockwise from north
(270 = toward west, i.e. the paper's "coming from the right").
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from agent.io.config import _build
from agent.science.fluid import Grid, choose_dt

from .puff import FilamentPlume
from .truth.pompy_plume import PompyParams, PompyPlume
from .truth.turbulent import TurbulentPlume


@dataclass(frozen=True)
class WindSchedule:
    kind: str = "variable"  # none | constant | variable
    speed_mps: float = 2.5
    toward_deg: float = 270.0
    spread_deg: float = 90.0  # variable: direction uniform in toward +- spread
    redraw_s: float = 30.0
    ramp_s: float = 5.0  # direction changes are ramped over this long


@dataclass(frozen=True)
class SourceCfg:
    east_m: float = 60.0
    north_m: float = 45.0
    release_rate: float = 100.0  # sensor units * m^2/s


@dataclass(frozen=True)
class SensorTruth:
    ambient: float = 420.0
    noise_fraction: float = 0.1
    noise_floor: float = 2.0
    rate_hz: float = 2.0


PLUME_KINDS = ("turbulent", "semi_lagrangian", "filament", "intermittent", "pompy")


@dataclass(frozen=True)
class FilamentTruth:
    """Parameters of the filament truth (`sim_harness.puff.FilamentPlume`); the puffs grow
    with PlumeTruth.diffusivity_m2ps."""

    puff_rate_hz: float = 4.0  # puffs released per second (one per step)
    sigma0_m: float = 0.5  # puff standard deviation at release, m
    walk_m2ps: float = 0.3  # small-scale random walk of the puff centres, m^2/s
    meander_mps: float = 0.3  # meander velocity, rms per component, m/s
    meander_time_s: float = 20.0  # meander correlation time (low-pass filter), s
    meander_length_m: float = 50.0  # meander spatial scale (wavelength), m
    release_interval_s: float = 0.0  # > 0: puffs let go at random gaps of this mean, s
    growth_m2ps: float | None = None  # puff growth, m^2/s (None: PlumeTruth.diffusivity)


#: the strongly intermittent, meandering filament truth (plume kind 'intermittent')
INTERMITTENT = FilamentTruth(sigma0_m=0.3, walk_m2ps=0.5, meander_mps=0.8,
                             meander_time_s=60.0, meander_length_m=150.0,
                             release_interval_s=2.0, growth_m2ps=0.3)


@dataclass(frozen=True)
class PlumeTruth:
    kind: str = "turbulent"  # one of PLUME_KINDS
    cell_m: float = 1.0
    diffusivity_m2ps: float = 1.0
    turbulence_mps: float = 0.3
    turbulence_length_m: float = 8.0
    turbulence_time_s: float = 5.0
    margin_m: float = 30.0
    spinup_s: float = 240.0  # the leak starts this long before the vehicle's clock reads 0
    filament: FilamentTruth = field(default_factory=FilamentTruth)  # kind 'filament' only
    intermittent: FilamentTruth = INTERMITTENT  # kind 'intermittent' only
    pompy: PompyParams = field(default_factory=PompyParams)  # kind 'pompy' only


@dataclass(frozen=True)
class VehicleStart:
    flavour: str = "px4"
    east_m: float = 10.0
    north_m: float = 10.0
    speedup: float = 20.0
    home_alt_amsl_m: float = 50.0
    battery_mah: float = 3300.0  # ArduCopter SITL's pack: ~25% left after ~5 min of flight


@dataclass(frozen=True)
class Scenario:
    name: str = "default"
    seed: int = 1
    source: SourceCfg = field(default_factory=SourceCfg)
    wind: WindSchedule = field(default_factory=WindSchedule)
    sensor: SensorTruth = field(default_factory=SensorTruth)
    plume: PlumeTruth = field(default_factory=PlumeTruth)
    vehicle: VehicleStart = field(default_factory=VehicleStart)
    faults: list = field(default_factory=list)

    def replace(self, **kw) -> Scenario:
        return dataclasses.replace(self, **kw)

    def truth(self) -> dict:
        return {"source_east_m": self.source.east_m, "source_north_m": self.source.north_m,
                "release_rate": self.source.release_rate, "ambient": self.sensor.ambient,
                "seed": self.seed, "wind": dataclasses.asdict(self.wind)}


def load_scenario(path: str | Path) -> Scenario:
    data = yaml.safe_load(Path(path).read_text()) or {}
    try:
        return _build(Scenario, data, "")
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


class WindTruth:
    """The scenario's wind, (east, north) m/s toward, as a function of time (s)."""

    def __init__(self, sched: WindSchedule, seed: int, t0_s: float = -600.0):
        self.s = sched
        self.t0 = t0_s
        rng = np.random.default_rng(seed + 7919)
        self.dirs = np.radians(sched.toward_deg + rng.uniform(-sched.spread_deg,
                                                              sched.spread_deg, 4096))

    def __call__(self, t: float) -> tuple[float, float]:
        s = self.s
        if s.kind == "none" or s.speed_mps == 0:
            return 0.0, 0.0
        if s.kind == "constant":
            d = math.radians(s.toward_deg)
        else:
            k = int((t - self.t0) // s.redraw_s)
            frac = ((t - self.t0) - k * s.redraw_s) / max(s.ramp_s, 1e-9)
            a, b = self.dirs[max(k - 1, 0) % 4096], self.dirs[k % 4096]
            d = b if frac >= 1 else a + (b - a) * frac
        return s.speed_mps * math.sin(d), s.speed_mps * math.cos(d)


class TruthEnvironment:
    """Ground truth for the scripted vehicle: wind(t) and a noisy gas reading gas(t, e, n).

    The truth plume (`sc.plume.kind`) is advanced lazily to the asked time (vehicle clock,
    s), over a domain covering the site plus a margin, in the site's local frame."""

    def __init__(self, sc: Scenario, east_range, north_range):
        self.sc = sc
        self.wind = WindTruth(sc.wind, sc.seed, t0_s=-sc.plume.spinup_s)
        p = sc.plume
        w0, e1 = east_range[0] - p.margin_m, east_range[1] + p.margin_m
        s0, n1 = north_range[0] - p.margin_m, north_range[1] + p.margin_m
        grid = Grid(n_east=int(math.ceil((e1 - w0) / p.cell_m)),
                    n_north=int(math.ceil((n1 - s0) / p.cell_m)), cell_m=p.cell_m,
                    west_m=w0, south_m=s0)
        if p.kind not in PLUME_KINDS:
            raise ValueError(f"plume.kind must be one of {PLUME_KINDS}, not {p.kind!r}")
        if p.kind == "pompy":
            self.plume = PompyPlume(east_range, north_range, sc.source.east_m,
                                    sc.source.north_m, sc.source.release_rate,
                                    t0_s=-p.spinup_s, params=p.pompy, seed=sc.seed,
                                    cell_m=p.cell_m)
        elif p.kind in ("filament", "intermittent"):
            f = p.filament if p.kind == "filament" else p.intermittent
            self.plume = FilamentPlume(
                grid, sc.source.east_m, sc.source.north_m, sc.source.release_rate,
                t0_s=-p.spinup_s, puff_rate_hz=f.puff_rate_hz, sigma0_m=f.sigma0_m,
                growth_m2ps=p.diffusivity_m2ps if f.growth_m2ps is None else f.growth_m2ps,
                walk_m2ps=f.walk_m2ps, meander_mps=f.meander_mps,
                meander_time_s=f.meander_time_s, meander_length_m=f.meander_length_m,
                release_interval_s=f.release_interval_s, seed=sc.seed)
        else:
            speed = sc.wind.speed_mps if sc.wind.kind != "none" else 0.0
            dt = choose_dt(p.cell_m, p.diffusivity_m2ps, speed + 3 * p.turbulence_mps + 0.5)
            self.plume = TurbulentPlume(
                grid, sc.source.east_m, sc.source.north_m, sc.source.release_rate,
                p.diffusivity_m2ps, dt, t0_s=-p.spinup_s, turbulence_mps=p.turbulence_mps,
                turbulence_length_m=p.turbulence_length_m,
                turbulence_time_s=p.turbulence_time_s, seed=sc.seed,
                density_advection="bfecc" if p.kind == "turbulent" else "semi_lagrangian")
        self.rng = np.random.default_rng(sc.seed + 104729)

    def concentration(self, t_s: float, east_m, north_m) -> np.ndarray:
        """Noise-free excess concentration at the points, advancing the truth to t_s."""
        if t_s > self.plume.t_s:
            self.plume.advance_to(t_s, self.wind)
        return self.plume.sample(np.asarray(east_m, float), np.asarray(north_m, float))

    def gas(self, t_s: float, east_m: float, north_m: float) -> float:
        c = float(self.concentration(t_s, np.array([east_m]), np.array([north_m]))[0])
        s = self.sc.sensor
        noisy = c * (1.0 + s.noise_fraction * self.rng.standard_normal())
        return s.ambient + noisy + s.noise_floor * self.rng.standard_normal()
