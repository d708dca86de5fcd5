"""The measurements behind the `pompy` truth's settings, run against the scenario's truths
(`sim_harness.scenario`): how far pompy's wind at the source strays from the scenario's
mean wind (`source_wind_deviation`, m/s), the near-source readings' 99th percentile of a
truth (`near_source_p99`) and the rule of issue 20 that sets `POMPY_SCALE`
(`derive_scale`). Frame and wind convention as `sim_harness.truth.pompy_plume`."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from sim_harness.scenario import (
    PlumeTruth,
    Scenario,
    SourceCfg,
    TruthEnvironment,
    WindSchedule,
    WindTruth,
)
from sim_harness.truth.pompy_plume import PompyParams, PompyPlume


def source_wind_deviation(params: PompyParams | None = None, seeds: Sequence[int] = (0, 1, 2),
                          duration_s: float = 600.0, spinup_s: float = 240.0,
                          site: tuple[tuple[float, float], tuple[float, float]] = (
                              (0.0, 80.0), (0.0, 80.0)),
                          speed_mps: float = 2.5) -> tuple[float, float]:
    """(rms, max) of |pompy's wind at the source - the scenario's mean wind| (m/s), read
    every second over `duration_s` after `spinup_s`, source at the site's centre, the
    paper's variable wind (`scenario.WindTruth`) per seed. Only the wind model runs."""
    (e0, e1), (n0, n1) = site
    se, sn = 0.5 * (e0 + e1), 0.5 * (n0 + n1)
    dev = []
    for seed in seeds:
        wind = WindTruth(WindSchedule(kind="variable", speed_mps=speed_mps), seed,
                         t0_s=-spinup_s)
        p = dataclasses.replace(params or PompyParams(), puff_release_rate=1e-9)
        plume = PompyPlume(site[0], site[1], se, sn, 1.0, t0_s=-spinup_s, params=p, seed=seed)
        plume.advance_to(0.0, wind)
        for t in np.arange(1.0, duration_s + 0.5, 1.0):
            plume.advance_to(float(t), wind)
            u, v = plume.wind_at(se, sn)
            we, wn = wind(plume.t_s)
            dev.append(math.hypot(u - we, v - wn))
    d = np.asarray(dev)
    return float(np.sqrt(np.mean(d * d))), float(d.max())


def annulus_points(east_m: float, north_m: float, radii_m: Sequence[float] = (2, 3, 4, 5),
                   n_angles: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Points on rings of the given radii (m) about a point, n_angles per ring, (k,) each."""
    a = np.arange(n_angles) * 2 * math.pi / n_angles
    r = np.repeat(np.asarray(radii_m, float), n_angles)
    a = np.tile(a, len(radii_m))
    return east_m + r * np.sin(a), north_m + r * np.cos(a)


def near_source_p99(kind: str, seeds: Sequence[int] = (0, 1), spinup_s: float = 60.0,
                    duration_s: float = 240.0, every_s: float = 0.5,
                    params: PompyParams | None = None) -> float:
    """The 99th percentile of noise-free readings 2-5 m from the source (sensor units):
    `annulus_points` (radii 2, 3, 4, 5 m, 16 directions) read every `every_s` for
    `duration_s` after `spinup_s`, pooled over seeds; the evaluate scenario (site 80 m x
    80 m, source at its centre, release 500, the paper's variable wind at 2.5 m/s) with
    truth `kind` ('pompy' with `params`, or any `scenario.PLUME_KINDS`)."""
    vals = []
    for seed in seeds:
        sc = Scenario(seed=seed, source=SourceCfg(40.0, 40.0, 500.0),
                      wind=WindSchedule(kind="variable", speed_mps=2.5),
                      plume=PlumeTruth(kind=kind, spinup_s=spinup_s,
                                       pompy=params or PompyParams()))
        env = TruthEnvironment(sc, (0.0, 80.0), (0.0, 80.0))
        pe, pn = annulus_points(40.0, 40.0)
        for t in np.arange(0.0, duration_s, every_s):
            vals.append(env.concentration(float(t), pe, pn))
    return float(np.percentile(np.concatenate(vals), 99))


def derive_scale(seeds: Sequence[int] = (0, 1), params: PompyParams | None = None) -> float:
    """The rule of issue 20 for `scale` (m): the filament truth's `near_source_p99` over
    pompy's at scale 1 (the same seeds, points and times), so that readings 2-5 m from
    the source have the same 99th percentile in both truths. POMPY_SCALE is its value at
    the defaults (seeds 0, 1; PompyParams())."""
    p = dataclasses.replace(params or PompyParams(), scale=1.0)
    return near_source_p99("filament", seeds) / near_source_p99("pompy", seeds, params=p)
