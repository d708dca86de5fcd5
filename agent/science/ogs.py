"""One-shot Grid Search: one simulation, a posterior over every candidate source location.

Shift invariance: in a spatially uniform wind the field of a source at `l` read at `s`
equals the field of a source at the origin read at `s - l`. So one simulation, with the
source at the centre of a domain twice the search area per side, gives the predicted
reading of every candidate: `M[i, j] = c(s_i - l_j, t_i)` (bilinear). The simulation runs
with a unit release rate (1 sensor unit * m^2/s), so the fitted per-candidate scale `a_j`
is the release-rate estimate in sensor units * m^2/s.

Likelihood (documented choice; the paper leaves it open):
  g_i   = reading - ambient                      (ambient configured, or a low quantile)
  a_j   = clip(argmin_a sum_i w_i (g_i - a M_ij)^2 / s_i^2, 0, a_max),
          s_i^2 = floor^2 + (rho g_i+)^2
  var_ij = floor^2 + (rho^2 + eps^2) (a_j M_ij)^2  (sensor noise rho, model error eps)
  log L_j = -1/2 sum_i w_i [ (g_i - a_j M_ij)^2 / var_ij + log var_ij ]
with w_i = min(1, dt_i / correlation_s) discounting readings whose errors are correlated
(30 readings in a 15 s hover are not 30 independent facts). Prior uniform over the
candidates; posterior = normalised likelihood.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from agent.io.config import Config
from agent.science import fluid_kernels, fluid_reference
from agent.science.fluid import Grid, UniformWindPlume, choose_dt


@dataclass(frozen=True)
class SearchGrid:
    """Candidate source locations: cell centres of a regular grid over the search area.
    Flattened order is row-major over (n_north, n_east)."""

    east: np.ndarray  # (n_east,) m
    north: np.ndarray  # (n_north,) m
    spacing_m: float

    @classmethod
    def over(cls, east_range, north_range, spacing_m: float) -> SearchGrid:
        def centres(lo, hi):
            n = max(2, int(round((hi - lo) / spacing_m)))
            step = (hi - lo) / n
            return lo + (np.arange(n) + 0.5) * step

        e, n = centres(*east_range), centres(*north_range)
        return cls(e, n, float(e[1] - e[0]))

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.north), len(self.east))

    @property
    def cell_area_m2(self) -> float:
        return float((self.east[1] - self.east[0]) * (self.north[1] - self.north[0]))

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """Flattened candidate (east, north), each (n_north * n_east,)."""
        ee, nn = np.meshgrid(self.east, self.north)
        return ee.ravel(), nn.ravel()

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        def edges(c):
            h = (c[1] - c[0]) / 2
            return np.concatenate([c - h, [c[-1] + h]])

        return edges(self.east), edges(self.north)


@dataclass(frozen=True)
class Posterior:
    """The answer. Positions local east/north metres; posterior (n_north, n_east) sums to 1."""

    grid: SearchGrid
    posterior: np.ndarray
    log_likelihood: np.ndarray  # (n_north, n_east)
    release_scale: np.ndarray  # (n_north, n_east), sensor units * m^2/s
    map_east_m: float
    map_north_m: float
    mean_east_m: float
    mean_north_m: float
    area50_m2: float
    area95_m2: float
    release_rate: float  # posterior median of the release scale, sensor units * m^2/s
    release_rate_90: tuple[float, float]  # 5% and 95% posterior quantiles
    ambient: float
    n_readings: int

    def credible_mask(self, level: float) -> np.ndarray:
        return credible_mask(self.posterior, level)

    def summary(self) -> dict:
        return {"map_east_m": self.map_east_m, "map_north_m": self.map_north_m,
                "mean_east_m": self.mean_east_m, "mean_north_m": self.mean_north_m,
                "area50_m2": self.area50_m2, "area95_m2": self.area95_m2,
                "release_rate": self.release_rate,
                "release_rate_90": list(self.release_rate_90), "ambient": self.ambient,
                "n_readings": self.n_readings}


def credible_mask(posterior: np.ndarray, level: float) -> np.ndarray:
    """Smallest set of cells holding at least `level` of the probability."""
    flat = posterior.ravel()
    order = np.argsort(flat)[::-1]
    csum = np.cumsum(flat[order])
    n = int(np.searchsorted(csum, level * csum[-1]) + 1)
    mask = np.zeros(flat.size, dtype=bool)
    mask[order[:n]] = True
    return mask.reshape(posterior.shape)


def estimate_ambient(gas: np.ndarray, quantile: float) -> float:
    """Robust ambient level: a low quantile of the readings (most readings miss the plume)."""
    return float(np.quantile(gas, quantile)) if len(gas) else 0.0


def correlation_weights(t_s: np.ndarray, correlation_s: float) -> np.ndarray:
    """w_i = min(1, gap to the previous reading / correlation_s); the first reading has 1."""
    if correlation_s <= 0 or len(t_s) == 0:
        return np.ones(len(t_s))
    gaps = np.diff(np.asarray(t_s, dtype=float), prepend=-np.inf)
    return np.minimum(1.0, gaps / correlation_s)


def score(M: np.ndarray, g: np.ndarray, w: np.ndarray, *, floor: float, rho: float,
          eps: float, a_max: float = np.inf, backend: str = "numba"
          ) -> tuple[np.ndarray, np.ndarray]:
    """Log-likelihood (m,) and fitted release scale (m,) of every candidate.

    M (k, m) predicted readings for unit release; g (k,) readings minus ambient; w (k,)
    weights. See the module docstring for the model.
    """
    m = M.shape[1]
    ll, a = np.zeros(m), np.zeros(m)
    if M.shape[0] == 0:
        return ll, a
    k = fluid_kernels if backend == "numba" else fluid_reference
    k.score_candidates(np.ascontiguousarray(M, dtype=float), np.asarray(g, dtype=float),
                       np.asarray(w, dtype=float), float(floor), float(rho), float(eps),
                       float(a_max), ll, a)
    return ll, a


def weighted_quantiles(x: np.ndarray, w: np.ndarray, qs) -> list[float]:
    """Quantiles of x under weights w, interpolated between neighbours (so the answer moves
    continuously with the weights rather than jumping between candidates)."""
    order = np.argsort(x, kind="stable")
    xs = x[order]
    cw = np.cumsum(w[order])
    cw = (cw - 0.5 * w[order]) / cw[-1]  # mid-point cumulative weight of each value
    return [float(np.interp(q, cw, xs)) for q in qs]


def posterior_from_scores(grid: SearchGrid, ll: np.ndarray, a: np.ndarray, ambient: float,
                          n: int) -> Posterior:
    """Normalise a log-likelihood over the grid (uniform prior) and summarise it."""
    shape = grid.shape
    ll2 = ll.reshape(shape)
    post = np.exp(ll2 - ll2.max())
    post /= post.sum()
    ee, nn = np.meshgrid(grid.east, grid.north)
    jn, ie = np.unravel_index(int(np.argmax(post)), shape)
    area = grid.cell_area_m2
    q05, q50, q95 = weighted_quantiles(a, post.ravel(), (0.05, 0.5, 0.95))
    return Posterior(
        grid=grid, posterior=post, log_likelihood=ll2, release_scale=a.reshape(shape),
        map_east_m=float(grid.east[ie]), map_north_m=float(grid.north[jn]),
        mean_east_m=float((post * ee).sum()), mean_north_m=float((post * nn).sum()),
        area50_m2=float(credible_mask(post, 0.5).sum() * area),
        area95_m2=float(credible_mask(post, 0.95).sum() * area),
        release_rate=q50, release_rate_90=(q05, q95), ambient=ambient, n_readings=n)


def model_grid(cfg: Config, extra_margin_m: float | None = None) -> Grid:
    """The OGS simulation domain: source at (0, 0), half-widths = site size + margin, so that
    every reading minus every candidate lies inside."""
    (e0, e1), (n0, n1) = cfg.east_range, cfg.north_range
    cell = cfg.model.cell_m
    margin = (cfg.fence.margin_m if extra_margin_m is None else extra_margin_m) + 2 * cell
    half_e, half_n = (e1 - e0) + margin, (n1 - n0) + margin
    ne, nn = 2 * math.ceil(half_e / cell) + 1, 2 * math.ceil(half_n / cell) + 1
    return Grid(n_east=ne, n_north=nn, cell_m=cell, west_m=-ne * cell / 2,
                south_m=-nn * cell / 2)


def spinup_s(cfg: Config, wind_speed_mps: float) -> float:
    """How long before the first reading the model's leak starts ('auto': long enough for
    the plume to cross the site twice, 60 s to 600 s)."""
    if cfg.model.spinup_s != "auto":
        return float(cfg.model.spinup_s)
    (e0, e1), (n0, n1) = cfg.east_range, cfg.north_range
    size = math.hypot(e1 - e0, n1 - n0)
    return float(np.clip(2 * size / max(wind_speed_mps, 0.5), 60.0, 600.0))


class OneShotGridSearch:
    """Incremental OGS: the simulation only ever moves forward; each reading adds one row
    of M when the simulation passes its time. `wind` is read at each step, so append new
    wind samples to the series before adding the readings they cover."""

    def __init__(self, cfg: Config, t_first_s: float, first_wind_mps: float = 1.0,
                 backend: str = "numba"):
        self.cfg = cfg
        self.grid = SearchGrid.over(cfg.east_range, cfg.north_range,
                                    cfg.model.candidate_spacing_m)
        self.cand_east, self.cand_north = self.grid.points()
        mg = model_grid(cfg)
        dt = (choose_dt(mg.cell_m, cfg.model.diffusivity_m2ps, cfg.model.max_wind_mps,
                        courant=cfg.model.courant)
              if cfg.model.dt_s == "auto" else float(cfg.model.dt_s))
        t0 = t_first_s - spinup_s(cfg, first_wind_mps)
        self.backend = backend
        self.sim = UniformWindPlume(mg, 0.0, 0.0, 1.0, cfg.model.diffusivity_m2ps, dt,
                                    t0_s=t0, backend=backend,
                                    diffusion_tol=cfg.model.diffusion_tol,
                                    diffusion=cfg.model.diffusion)
        self._M = np.zeros((0, self.cand_east.size))  # grows by doubling; rows [:n] in use
        self.t: list[float] = []
        self.east: list[float] = []
        self.north: list[float] = []
        self.gas: list[float] = []

    @property
    def n(self) -> int:
        return len(self.gas)

    def add_readings(self, t_s, east_m, north_m, gas, wind: Callable[[float], tuple]) -> None:
        """Readings (arrays, sorted by time, not before the last one added)."""
        t_s, east_m, north_m, gas = (np.atleast_1d(np.asarray(a, dtype=float))
                                     for a in (t_s, east_m, north_m, gas))
        if len(t_s) and self.t and t_s[0] < self.t[-1]:
            raise ValueError(f"reading at t={t_s[0]} s is before the last one ({self.t[-1]} s)")
        start = 0
        while start < len(t_s):
            stop = start
            while stop < len(t_s) and t_s[stop] == t_s[start]:
                stop += 1
            self.sim.advance_to(float(t_s[start]), wind)
            k = len(self.gas) + start
            if k + (stop - start) > len(self._M):  # amortised growth: no copy per update
                grown = np.zeros((max(2 * len(self._M), k + stop - start, 64),
                                  self.cand_east.size))
                grown[:k] = self._M[:k]
                self._M = grown
            self.sim.sample_shifted(east_m[start:stop], north_m[start:stop], self.cand_east,
                                    self.cand_north, out=self._M[k:k + stop - start])
            start = stop
        self.t.extend(t_s.tolist())
        self.east.extend(east_m.tolist())
        self.north.extend(north_m.tolist())
        self.gas.extend(gas.tolist())

    def matrix(self) -> np.ndarray:
        """M, (k, n_candidates): a view of the rows added so far."""
        return self._M[:len(self.gas)]

    def ambient(self) -> float:
        amb = self.cfg.sensor.ambient
        if amb == "auto":
            return estimate_ambient(np.asarray(self.gas), self.cfg.sensor.ambient_quantile)
        return float(amb)

    def posterior(self) -> Posterior:
        ambient = self.ambient()
        g = np.asarray(self.gas) - ambient
        w = correlation_weights(np.asarray(self.t), self.cfg.model.correlation_s)
        ll, a = score(self.matrix(), g, w, floor=self.cfg.sensor.noise_floor,
                      rho=self.cfg.sensor.noise_fraction, eps=self.cfg.model.model_error,
                      a_max=self.cfg.model.max_release_rate, backend=self.backend)
        return posterior_from_scores(self.grid, ll, a, ambient, self.n)

    def predict(self, east_m: np.ndarray, north_m: np.ndarray, post: Posterior) -> np.ndarray:
        """Predicted excess reading at points (p,) now, under every candidate: (p, m)."""
        cols = self.sim.sample_shifted(np.asarray(east_m, float), np.asarray(north_m, float),
                                       self.cand_east, self.cand_north)
        return cols * post.release_scale.ravel()[None, :]
