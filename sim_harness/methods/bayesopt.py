"""Bayesian optimisation of the OGS objective over source locations (the paper's baseline).

Objective: f(l) = -log L(l), OGS's own likelihood (`agent.science.ogs.score`: fitted release scale,
noise floor, multiplicative noise + model error, correlation weights, the same ambient) of
the readings given ONE simulation of the agent's model (`agent.science.fluid.UniformWindPlume`)
with the source at l, driven by the same wind history, time step and spin-up as OGS. So
each evaluation costs one simulation; OGS gets every candidate from one.
`domain='ogs'` runs that simulation on OGS's own domain shifted to put the source where
OGS's is (f(l_j) then equals OGS's -log L at candidate l_j to rounding: a test);
`domain='site'` (default) on the site plus the fence margin only, the fair cost.

Surrogate: scikit-learn's GaussianProcessRegressor, constant * Matern(nu 5/2) + white
noise, hyperparameters by maximum marginal likelihood (targets normalised to mean 0,
standard deviation 1). The first
`n_init` locations are a Latin hypercube (seeded); then each next location minimises the
acquisition over a lattice of the site (spacing `spacing_m`, default the site cell),
skipping lattice points already evaluated:
    LCB  mu - alpha sigma               (alpha 0.5, 1, 2, 3 in the paper)
    EI   -E[max(f_best - f - xi, 0)]    (xi = 0.01 in normalised units)
    PI   -P(f < f_best - xi)
Source: the best evaluated location. map(): exp(-(mu - min mu)) of the surrogate's mean
over the site's cells, normalised (the posterior it implies under a uniform prior). Online
use (the paper's BO is offline): fly toward the current estimate, clipped to fence and leg.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Self

import numpy as np
from scipy.stats import norm, qmc
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

from agent.io.config import Config
from agent.io.measurements import Measurements
from agent.io.model_params import model_params
from agent.localize import wind_series
from agent.science.fluid import Grid, UniformWindPlume, WindFn, choose_dt
from agent.science.ogs import (
    CORRELATION_S,
    Observations,
    ambient_level,
    auto_min_release,
    log_marginal,
    model_grid,
    release_levels,
    score_marginal,
    spinup_s,
    window_ids,
)

from .base import Site, SourceMethod, constrained, site_config

ACQUISITIONS = ("lcb", "ei", "pi")


@dataclass
class BOResult:
    x: np.ndarray  # (n, d) evaluated points, in order
    y: np.ndarray  # (n,) objective values
    gp: GaussianProcessRegressor  # fitted on the unit cube to (y - y_mean) / y_scale
    y_mean: float
    y_scale: float

    @property
    def best_x(self) -> np.ndarray:
        return self.x[int(np.argmin(self.y))]

    @property
    def best_y(self) -> float:
        return float(self.y.min())


def acquisition(kind: str, mu: np.ndarray, sigma: np.ndarray, y_best: float, *,
                alpha: float = 2.0, xi: float = 0.01) -> np.ndarray:
    """Acquisition values to MINIMISE, for a minimisation problem (all normalised units)."""
    if kind == "lcb":
        return mu - alpha * sigma
    s = np.maximum(sigma, 1e-12)
    z = (y_best - xi - mu) / s
    if kind == "ei":
        return -((y_best - xi - mu) * norm.cdf(z) + s * norm.pdf(z))
    if kind == "pi":
        return -norm.cdf(z)
    raise ValueError(f"acquisition must be one of {ACQUISITIONS}, not {kind!r}")


def minimise(f: Callable[[np.ndarray], float], bounds, candidates: np.ndarray, *,
             budget: int = 30, n_init: int = 5, kind: str = "lcb", alpha: float = 2.0,
             xi: float = 0.01, seed: int = 0, n_restarts: int = 2) -> BOResult:
    """Minimise f over `candidates` (p, d) within `bounds` [(lo, hi), ...] in `budget`
    evaluations (the first n_init from a Latin hypercube, snapped to candidates)."""
    lo = np.array([b[0] for b in bounds], float)
    hi = np.array([b[1] for b in bounds], float)
    span = hi - lo
    cand = np.asarray(candidates, float)
    u = (cand - lo) / span  # the GP works in the unit cube
    lhs = qmc.LatinHypercube(d=len(bounds), seed=seed).random(min(n_init, budget))
    chosen: list[int] = []
    for p in lhs:  # snap to the nearest unused candidate
        d = ((u - p) ** 2).sum(axis=1)
        d[chosen] = np.inf
        chosen.append(int(np.argmin(d)))
    ys = [float(f(cand[i])) for i in chosen]
    kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * Matern(0.3, (1e-2, 10.0), nu=2.5)
              + WhiteKernel(1e-4, (1e-10, 1e-1)))
    gp = GaussianProcessRegressor(kernel, normalize_y=False, n_restarts_optimizer=n_restarts,
                                  random_state=seed)
    while True:
        y = np.asarray(ys)
        ym, sc = float(y.mean()), float(y.std()) or 1.0  # the GP sees normalised targets
        with warnings.catch_warnings():  # a deterministic objective drives the noise to
            warnings.simplefilter("ignore", ConvergenceWarning)  # its bound: expected
            gp.fit(u[chosen], (y - ym) / sc)
        if len(chosen) >= min(budget, len(cand)):
            break
        mu, sd = gp.predict(u, return_std=True)
        a = acquisition(kind, mu, sd, (y.min() - ym) / sc, alpha=alpha, xi=xi)
        a[chosen] = np.inf
        i = int(np.argmin(a))
        chosen.append(i)
        ys.append(float(f(cand[i])))
    return BOResult(cand[chosen], y, gp, ym, sc)


class OGSObjective:
    """-log L(l) of the readings for a source at l, one simulation per call."""

    def __init__(self, meas: Measurements, cfg: Config, domain: str = "site",
                 backend: str = "numba", wind: WindFn | None = None):
        if domain not in ("site", "ogs"):
            raise ValueError(f"domain must be 'site' or 'ogs', not {domain!r}")
        self.cfg, self.domain, self.backend = cfg, domain, backend
        self.params = model_params(cfg)
        self.meas = meas
        self.wind = wind if wind is not None else wind_series(meas, cfg)
        first = self.wind(float(meas.t_s[0]))
        self.t0 = float(meas.t_s[0]) - spinup_s(self.params, float(np.hypot(*first)))
        m = cfg.model
        self.dt = (choose_dt(m.cell_m, m.diffusivity_m2ps, m.max_wind_mps, courant=m.courant)
                   if m.dt_s == "auto" else float(m.dt_s))
        self.ambient = ambient_level(meas.gas, cfg.sensor)  # OGS's own (floor-corrected)
        self.g = meas.gas - self.ambient
        self.ids, _ = window_ids(meas.t_s, meas.east_m, meas.north_m, m.window_s)
        self.obs = Observations.pool(self.ids, meas.t_s, meas.east_m, meas.north_m, self.g,
                                     CORRELATION_S)
        self.levels = release_levels(auto_min_release(self.params, float(np.hypot(*first))),
                                     m.max_release_rate, m.release_levels)
        self.n_simulations = 0

    def _grid(self, east: float, north: float) -> Grid:
        cfg, h = self.cfg, self.cfg.model.cell_m
        if self.domain == "ogs":
            mg = model_grid(self.params)
            return Grid(mg.n_east, mg.n_north, h, mg.west_m + east, mg.south_m + north)
        (e0, e1), (n0, n1) = cfg.east_range, cfg.north_range
        pad = cfg.fence.margin_m + 2 * h
        return Grid(math.ceil((e1 - e0 + 2 * pad) / h), math.ceil((n1 - n0 + 2 * pad) / h), h,
                    e0 - pad, n0 - pad)

    def predicted(self, east: float, north: float) -> np.ndarray:
        """Model readings (k,) for a unit release at (east, north)."""
        m = self.cfg.model
        sim = UniformWindPlume(self._grid(east, north), east, north, 1.0, m.diffusivity_m2ps,
                               self.dt, t0_s=self.t0, backend=self.backend,
                               diffusion_tol=m.diffusion_tol, diffusion=m.diffusion,
                               smoothing_age=True)  # as OGS's model
        t, e, n = self.meas.t_s, self.meas.east_m, self.meas.north_m
        out = np.empty(len(t))
        start = 0
        while start < len(t):  # readings at one time share a step, as in OGS
            stop = start + int(np.searchsorted(t[start:], t[start], side="right"))
            sim.advance_to(float(t[start]), self.wind)
            out[start:stop] = sim.sample(e[start:stop], n[start:stop])
            start = stop
        self.n_simulations += 1
        return out

    def log_likelihood(self, east: float, north: float) -> float:
        pred = np.bincount(self.ids, weights=self.predicted(east, north)) / self.obs.n
        ll = score_marginal(pred[:, None], self.obs, self.levels, self.params,
                            backend=self.backend)
        return float(log_marginal(ll)[0])

    def __call__(self, x: np.ndarray) -> float:
        return -self.log_likelihood(float(x[0]), float(x[1]))


class BayesOptMethod(SourceMethod):
    """BO of the OGS objective (one simulation per evaluated location); `wind` as in
    `OGSMethod` (default: the readings' wind columns)."""

    def __init__(self, kind: str = "lcb", alpha: float = 2.0, budget: int = 30,
                 n_init: int = 5, spacing_m: float | None = None, domain: str = "site",
                 cfg: Config | None = None, seed: int = 0, xi: float = 0.01,
                 n_restarts: int = 2, wind: WindFn | None = None):
        if kind not in ACQUISITIONS:
            raise ValueError(f"acquisition must be one of {ACQUISITIONS}, not {kind!r}")
        self.kind, self.alpha, self.budget, self.n_init = kind, alpha, budget, n_init
        self.spacing_m, self.domain, self.cfg, self.seed, self.xi = (
            spacing_m, domain, cfg, seed, xi)
        self.n_restarts = n_restarts
        self.wind = wind
        self.name = f"bo-lcb{alpha:g}" if kind == "lcb" else f"bo-{kind}"

    def fit(self, meas: Measurements, site: Site) -> Self:
        cfg = site_config(site, self.cfg)
        self.objective = OGSObjective(meas, cfg, self.domain, wind=self.wind)
        ce, cn = site.centres(self.spacing_m)
        ee, nn = np.meshgrid(ce, cn)
        self.result = minimise(self.objective, site.box,
                               np.stack([ee.ravel(), nn.ravel()], axis=1), budget=self.budget,
                               n_init=self.n_init, kind=self.kind, alpha=self.alpha,
                               xi=self.xi, seed=self.seed, n_restarts=self.n_restarts)
        self.site = site
        self.east, self.north = site.centres()
        me, mn = np.meshgrid(self.east, self.north)
        lo = np.array([site.east_range[0], site.north_range[0]])
        span = np.array([site.east_range[1], site.north_range[1]]) - lo
        u = (np.stack([me.ravel(), mn.ravel()], axis=1) - lo) / span
        mu = self.result.gp.predict(u).reshape(me.shape) * self.result.y_scale  # -log L
        post = np.exp(-(mu - mu.min()))
        self.posterior = post / post.sum()
        return self

    def source(self) -> tuple[float, float]:
        self._check()
        e, n = self.result.best_x
        return float(e), float(n)

    def map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._check()
        return self.east, self.north, self.posterior

    def next_waypoint(self, current_en, fence_box, max_leg_m: float) -> tuple[float, float]:
        self._check()
        return constrained(current_en, self.source(), fence_box, max_leg_m)
