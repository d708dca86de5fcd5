"""OGS (ours) behind the common interface: `agent.localize.localize`'s pipeline, keeping the
`OneShotGridSearch` object so that `agent.science.planner.choose_next` can plan with rule 'map'
(fly to the MAP) or 'info' (expected entropy reduction from the same model)."""

from __future__ import annotations

from typing import Self

import numpy as np

from agent.io.config import Config
from agent.io.measurements import Measurements
from agent.localize import wind_series
from agent.science.fluid import WindFn
from agent.science.ogs import OneShotGridSearch, Posterior
from agent.science.planner import choose_next
from agent.search import estimate

from .base import Site, SourceMethod, site_config


class OGSMethod(SourceMethod):
    """cfg: the agent's config (model, sensor, wind); its search area is replaced by the
    site's. Without a cfg, the defaults with the model cell and candidate spacing set to
    `site.cell_m`. map() is the posterior over the OGS candidate grid (sums to 1).
    wind: t_s -> (east, north) m/s toward, the wind history the model runs on (e.g. a dense
    log when readings are sparse); default: the readings' wind columns, interpolated."""

    def __init__(self, rule: str = "map", cfg: Config | None = None, backend: str = "numba",
                 seed: int = 0, wind: WindFn | None = None):
        if rule not in ("map", "info"):
            raise ValueError(f"rule must be 'map' or 'info', not {rule!r}")
        self.rule, self.cfg, self.backend, self.seed = rule, cfg, backend, seed
        self.wind = wind
        self.name = f"ogs-{rule}"
        self.ogs: OneShotGridSearch | None = None
        self.posterior: Posterior | None = None

    def fit(self, meas: Measurements, site: Site) -> Self:
        if len(meas) == 0:
            raise ValueError("no readings to localize from")
        cfg = site_config(site, self.cfg)
        wind = self.wind if self.wind is not None else wind_series(meas, cfg)
        self.ogs, self.posterior = estimate(cfg, meas, wind, self.backend)
        self.site = site
        return self

    def source(self) -> tuple[float, float]:
        self._check()
        return self.posterior.map_east_m, self.posterior.map_north_m

    def map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._check()
        g = self.posterior.grid
        return g.east, g.north, self.posterior.posterior

    def next_waypoint(self, current_en, fence_box, max_leg_m: float) -> tuple[float, float]:
        self._check()
        c = choose_next(self.rule, self.ogs, self.posterior,
                        (float(current_en[0]), float(current_en[1])), fence_box, max_leg_m,
                        seed=self.seed)
        return c.east_m, c.north_m
