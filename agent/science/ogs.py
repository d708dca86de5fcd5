"""One-shot Grid Search: one simulation, a posterior over every candidate source location.

Shift invariance: in a spatially uniform wind the field of a source at `l` read at `s`
equals the field of a source at the origin read at `s - l`. So one simulation, with the
source at the centre of a domain twice the search area per side, gives the predicted
reading of every candidate: `M[i, j] = c(s_i - l_j, t_i)` (bilinear). The simulation runs
with a unit release rate (1 sensor unit * m^2/s), so a release rate `a` scales it.

Likelihood (documented choice; the paper leaves it open), built to survive a model that is
wrong in the small (intermittent, meandering plumes, a biased wind):
  observations  the readings of a hover are pooled into windows of at most
                `model.window_s` (a new window when the vehicle moves > 3 m or the readings
                stop for > 5 s): mean excess g_o = mean(reading) - ambient over n_o
                readings, mean prediction M_oj; one row of M per window, not per reading;
  scale         z = asinh(x / c), c = the sensor floor: linear near zero, log for plumes
                (a model that is off by a factor is off by a constant);
  error         z_o - asinh(mu / c), mu = a M_oj / (1 - miss), ~ Student-t (nu =
                `model.tail_dof`) of variance
                b^2 + eps^2 mu^2 / (c^2 + mu^2) + the sensor noise of a mean of n_o
                readings: background error b where the model predicts nothing, model
                discrepancy eps (marginalised over `model.model_error` ..
                `model.model_error_max`) where it predicts gas; mixed with a chance
                `model.miss_probability` that the window missed the plume (intermittency),
                so a hover that missed (or hit) it against the model's mean costs a bounded
                amount, not the candidate;
  weights       each observation counts w_o = min(1, duration_o / `model.correlation_s`):
                readings seconds apart share their model error;
  release       marginalised over `model.release_levels` log-spaced rates (log-uniform
                prior from the smallest detectable release to `model.max_release_rate`);
  no source     H0 (mu = 0 everywhere) is scored by the same model; p_leak = P(a source
                >= min_release_rate in the area | readings) with prior `model.prior_leak`
                and a uniform prior over the candidates.
  sensor lag    with `sensor.response` set (`agent.science.sensor_response`), M_oj holds
                the mean of the readings' *lagged* predictions: every candidate's
                prediction along the path flown (`add_path`: the legs; straight lines at
                constant speed between known points), read every <= 0.25 s and passed
                through the sensor's rise/decay response, then read at the reading times;
log L_j = log mean_a exp(sum_o w_o log t(z_o; asinh(a M_oj / c), s)). The posterior over
locations is conditional on a leak; summed in likelihood space it never needs a second
simulation (one-shot).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from statistics import NormalDist

import numpy as np

from agent.io.config import Config
from agent.science import ogs_kernels, ogs_reference
from agent.science.fluid import Grid, UniformWindPlume, choose_dt
from agent.science.sensor_response import ResponseFilter, SensorResponse, fill_path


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
    """The answer. Positions local east/north metres; posterior (n_north, n_east) sums to 1
    and is conditional on a leak being there; p_leak says how likely that is."""

    grid: SearchGrid
    posterior: np.ndarray
    log_likelihood: np.ndarray  # (n_north, n_east), log L_j - log L(no source)
    release_scale: np.ndarray  # (n_north, n_east), sensor units * m^2/s (geometric mean)
    map_east_m: float
    map_north_m: float
    mean_east_m: float
    mean_north_m: float
    area50_m2: float
    area95_m2: float
    release_rate: float  # posterior median of the release rate, sensor units * m^2/s
    release_rate_90: tuple[float, float]  # 5% and 95% posterior quantiles
    ambient: float
    n_readings: int
    p_leak: float = 1.0  # P(a source >= min_release_rate in the search area | readings)
    detected: bool = True  # p_leak >= model.detect_p and enough readings
    status: str = "leak_detected"  # leak_detected | no_leak_detected | too_little_data
    min_release_rate: float = 0.0  # the smallest release searched for (and of `exclusion`)
    exclusion_fn: Callable[[], np.ndarray] | None = None  # computes `exclusion` on demand
    n_observations: int = 0
    log_bayes_factor: float = 0.0  # log P(readings | leak) - log P(readings | none)
    detect_p: float = 0.95
    extra: dict = field(default_factory=dict)

    def credible_mask(self, level: float) -> np.ndarray:
        return credible_mask(self.posterior, level)

    @functools.cached_property
    def exclusion(self) -> np.ndarray | None:
        """(n_north, n_east): P(a source of min_release_rate there would have been seen by
        some observation). Computed on first use (online updates never need it)."""
        if self.exclusion_fn is None:
            return None
        return np.asarray(self.exclusion_fn()).reshape(self.grid.shape)

    def summary(self) -> dict:
        return {"map_east_m": self.map_east_m, "map_north_m": self.map_north_m,
                "mean_east_m": self.mean_east_m, "mean_north_m": self.mean_north_m,
                "area50_m2": self.area50_m2, "area95_m2": self.area95_m2,
                "release_rate": self.release_rate,
                "release_rate_90": list(self.release_rate_90), "ambient": self.ambient,
                "n_readings": self.n_readings, "p_leak": self.p_leak,
                "detected": self.detected, "status": self.status,
                "n_observations": self.n_observations}

    def mass_within(self, radius_m: float) -> float:
        """Posterior probability that the leak is within radius_m (m) of the MAP."""
        e, n = np.meshgrid(self.grid.east, self.grid.north)
        near = np.hypot(e - self.map_east_m, n - self.map_north_m) <= radius_m
        return float(self.posterior[near].sum() / self.posterior.sum())

    def excluded_fraction(self, p: float = 0.9) -> float:
        """Fraction of the search area where a min_release_rate source would have been
        seen with probability >= p."""
        return 0.0 if self.exclusion is None else float(np.mean(self.exclusion >= p))


def credible_mask(posterior: np.ndarray, level: float) -> np.ndarray:
    """Smallest set of cells holding at least `level` of the probability."""
    flat = posterior.ravel()
    order = np.argsort(flat)[::-1]
    csum = np.cumsum(flat[order])
    n = int(np.searchsorted(csum, level * csum[-1]) + 1)
    mask = np.zeros(flat.size, dtype=bool)
    mask[order[:n]] = True
    return mask.reshape(posterior.shape)


def estimate_ambient(gas: np.ndarray, quantile: float, noise_floor: float = 0.0) -> float:
    """Robust ambient level: a low quantile of the readings (most readings miss the plume),
    plus `noise_floor` times the normal quantile it sits below the mean of clean-air
    readings (without it, clean air reads ~1.3 floors above 'ambient' at the 10% quantile)."""
    if not len(gas):
        return 0.0
    lift = noise_floor * -NormalDist().inv_cdf(quantile) if 0 < quantile < 0.5 else 0.0
    return float(np.quantile(gas, quantile)) + lift


def ambient_level(gas, sensor, floor_corrected: bool = True) -> float:
    """The ambient in force (sensor units): `sensor.ambient`, or for 'auto' `estimate_ambient`
    of the readings `gas` at sensor.ambient_quantile, lifted by sensor.noise_floor unless
    `floor_corrected` is False (the baselines of sim_harness.methods use the plain quantile)."""
    if sensor.ambient == "auto":
        return estimate_ambient(np.asarray(gas, dtype=float), sensor.ambient_quantile,
                                sensor.noise_floor if floor_corrected else 0.0)
    return float(sensor.ambient)


def correlation_weights(t_s: np.ndarray, correlation_s: float) -> np.ndarray:
    """w_i = min(1, gap to the previous reading / correlation_s); the first reading has 1."""
    if correlation_s <= 0 or len(t_s) == 0:
        return np.ones(len(t_s))
    gaps = np.diff(np.asarray(t_s, dtype=float), prepend=-np.inf)
    return np.minimum(1.0, gaps / correlation_s)


def window_ids(t_s, east_m, north_m, window_s: float, max_move_m: float = 3.0,
               max_gap_s: float = 5.0, start: tuple | None = None) -> tuple[np.ndarray, tuple]:
    """Observation window of each reading (0-based, non-decreasing): a new window when the
    position moved over max_move_m from the window's first reading, the readings paused
    over max_gap_s, or the window has lasted window_s. `start` = the state returned by the
    previous call (window id, first t, first east, first north, last t) to continue it."""
    t, e, n = (np.ascontiguousarray(a, dtype=float) for a in (t_s, east_m, north_m))
    ids = np.empty(len(t), dtype=np.int64)
    wid, t0, e0, n0, tl = start if start is not None else (-1, -np.inf, np.nan, np.nan, -np.inf)
    state = np.array([t0, e0, n0, tl], dtype=float)
    wid = ogs_kernels.window_ids(t, e, n, float(window_s), float(max_move_m),
                                   float(max_gap_s), int(wid), state, ids)
    return ids, (int(wid), float(state[0]), float(state[1]), float(state[2]),
                 float(state[3]))


@dataclass(frozen=True)
class Observations:
    """Readings pooled per window: mean excess g (k,), readings n (k,), weights w (k,),
    mean position east/north (k,) m, duration (k,) s, standard deviation of the readings
    sd (k,) (None: not known)."""

    g: np.ndarray
    n: np.ndarray
    w: np.ndarray
    east: np.ndarray
    north: np.ndarray
    duration_s: np.ndarray
    sd: np.ndarray | None = None

    def fluctuation_intensity(self, floor: float, rho: float, spikes: bool = False
                              ) -> float:
        """The plume's fluctuation intensity where it was seen: the median, over windows
        of at least 2 sensor floors mean excess (with `spikes`, also those whose readings
        spread over 2 floors about a positive mean of at least half a floor: a thin plume
        that came and went), of the readings' standard deviation less the sensor's noise
        (floor, fraction rho), over their mean. NaN without such windows or without sd."""
        if self.sd is None:
            return math.nan
        g = np.asarray(self.g, float)
        seen = g >= 2.0 * floor
        if spikes:
            seen |= (np.asarray(self.sd, float) >= 2.0 * floor) & (g >= 0.5 * floor)
        if not seen.any():
            return math.nan
        var = self.sd[seen] ** 2 - floor**2 - (rho * g[seen]) ** 2
        return float(np.median(np.sqrt(np.maximum(var, 0.0)) / g[seen]))

    @classmethod
    def pool(cls, ids: np.ndarray, t_s, east_m, north_m, excess, correlation_s: float,
             rate_hz: float | None = None) -> Observations:
        ids = np.asarray(ids)
        k = int(ids.max()) + 1 if len(ids) else 0
        cnt = np.bincount(ids, minlength=k).astype(float)
        t = np.asarray(t_s, float)

        def mean(x):
            return np.bincount(ids, weights=np.asarray(x, float), minlength=k) / cnt

        t_lo = np.full(k, np.inf)
        t_hi = np.full(k, -np.inf)
        np.minimum.at(t_lo, ids, t)
        np.maximum.at(t_hi, ids, t)
        dt_read = (1.0 / rate_hz if rate_hz else
                   float(np.median(np.diff(t))) if len(t) > 1 else 1.0)
        dur = t_hi - t_lo + dt_read
        w = np.minimum(1.0, dur / correlation_s) if correlation_s > 0 else np.ones(k)
        g = mean(excess)
        sd = np.sqrt(np.maximum(mean(np.square(excess)) - g * g, 0.0))
        return cls(g, cnt, w, mean(east_m), mean(north_m), dur, sd)


def direction_nodes(sd_deg: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (rad) and weights (sum 1) averaging a normal spread of the plume direction:
    n angles evenly spaced over +-2.25 sd (one angle, 0, when sd or n is 0/1)."""
    if sd_deg <= 0 or n <= 1:
        return np.zeros(1), np.ones(1)
    x = np.linspace(-2.25, 2.25, n)
    w = np.exp(-0.5 * x * x)
    return np.radians(sd_deg) * x, w / w.sum()


def noise_model(cfg: Config) -> dict:
    """The likelihood's constants from the config (the robust regime; see the module
    docstring)."""
    floor = float(cfg.sensor.noise_floor)
    return {"floor": floor, "rho": float(cfg.sensor.noise_fraction), "c": floor,
            "sm2": float(cfg.model.model_error) ** 2, "nu": float(cfg.model.tail_dof),
            "miss": float(cfg.model.miss_probability),
            "b2": float(cfg.model.background_error) ** 2}


def _scales(lo: float, hi: float, n: int) -> np.ndarray:
    if n <= 1 or hi <= lo:
        return np.array([float(lo)])
    return np.geomspace(max(lo, 1e-3), hi, n)


def error_levels(cfg: Config) -> np.ndarray:
    """The model-discrepancy scales of the robust regime (asinh units), geometric from
    model.model_error to model.model_error_max."""
    m = cfg.model
    return _scales(m.model_error, m.model_error_max, m.model_error_levels)


@dataclass(frozen=True)
class ErrorRegime:
    """One error model of the likelihood: its prior weight, discrepancy variances sm2 (E,)
    (averaged with equal weights), miss probability and Student-t dof."""

    prior: float
    sm2: np.ndarray
    miss: float
    nu: float


def error_regimes(cfg: Config, intermittent: bool = False) -> list[ErrorRegime]:
    """The regimes the likelihood averages over: the robust one and, with prior
    model.sharp_prior > 0 and a plume that is not `intermittent`, the sharp one."""
    m = cfg.model
    robust = ErrorRegime(1.0 - m.sharp_prior, error_levels(cfg) ** 2,
                         float(m.miss_probability), float(m.tail_dof))
    if m.sharp_prior <= 0.0 or intermittent:
        return [replace(robust, prior=1.0)]
    sharp = ErrorRegime(float(m.sharp_prior), _scales(
        m.sharp_model_error, m.sharp_model_error_max, m.model_error_levels) ** 2,
        float(m.sharp_miss_probability), float(m.sharp_tail_dof))
    return [r for r in (robust, sharp) if r.prior > 0.0]


def for_intermittency(obs: Observations, cfg: Config) -> tuple[Observations, bool]:
    """(observations, intermittent): where the plume's readings fluctuate more than
    model.fluctuation_max times their mean (`Observations.fluctuation_intensity` i), the
    error models' window means are i / fluctuation_max times as uncertain as they assume,
    so each window weighs (fluctuation_max / i)^2 (and the sharp regime is left out)."""
    i = obs.fluctuation_intensity(cfg.sensor.noise_floor, cfg.sensor.noise_fraction,
                                  cfg.model.fluctuation_spikes)
    ref = cfg.model.fluctuation_max
    if not i > ref:  # NaN (no plume seen) included
        return obs, False
    return replace(obs, w=np.asarray(obs.w, float) * (ref / i) ** 2), True


def plume_summary(obs: Observations, cfg: Config) -> dict:
    """The result's `plume` block: the readings' fluctuation intensity where the plume was
    seen (None without such windows) and whether it was treated as intermittent."""
    i = obs.fluctuation_intensity(cfg.sensor.noise_floor, cfg.sensor.noise_fraction,
                                  cfg.model.fluctuation_spikes)
    return {"fluctuation_intensity": None if math.isnan(i) else i,
            "intermittent": bool(i > cfg.model.fluctuation_max)}


def log_no_source(obs: Observations, *, floor: float, c: float, b2: float, nu: float
                  ) -> float:
    """log p(observations | no source) under a regime of `nu` dof, with the Student-t's
    normalising constant (the scores leave it out: it cancels within a regime)."""
    z = np.arcsinh(np.asarray(obs.g, float) / c)
    s0 = b2 + floor**2 / (np.asarray(obs.n, float) * c**2)
    l0 = -0.5 * (nu + 1.0) * np.log1p(z * z / (nu * s0)) - 0.5 * np.log(s0)
    const = (math.lgamma(0.5 * (nu + 1.0)) - math.lgamma(0.5 * nu)
             - 0.5 * math.log(nu * math.pi))
    return float(np.sum(np.asarray(obs.w, float) * (l0 + const)))


def score_marginal(M: np.ndarray, obs: Observations, levels: np.ndarray, cfg: Config,
                   backend: str = "numba", weigh: bool = True) -> np.ndarray:
    """`score` averaged in likelihood over the error regimes of `error_regimes` and each
    regime's discrepancy scales, the windows weighed `for_intermittency` (unless not
    `weigh`: the evidence for a leak, see `OneShotGridSearch.posterior`): (m, L)
    log-likelihood ratios against no source, itself averaged over the regimes. A regime's
    ratios are relative to its own no-source likelihood, so they are mixed as absolute
    likelihoods:
    log sum_r pi_r exp(ll_r + H_r) - log sum_r pi_r exp(H_r), H_r = log p(obs | H0, r)."""
    nm = noise_model(cfg)
    weighed, intermittent = for_intermittency(obs, cfg)
    obs = weighed if weigh else obs
    regimes = error_regimes(cfg, intermittent)
    ne = max(len(r.sm2) for r in regimes)
    stack = np.empty((len(regimes), ne, M.shape[1], len(levels)))  # score() zeroes it
    logw = np.empty(len(regimes))
    for i, r in enumerate(regimes):
        sm2 = np.resize(r.sm2, ne)  # a regime of one scale repeats it: the same mean
        score(M, obs, levels, backend=backend, out=stack[i],
              **dict(nm, sm2=sm2, miss=r.miss, nu=r.nu))
        logw[i] = math.log(r.prior) + log_no_source(obs, floor=nm["floor"], c=nm["c"],
                                                    b2=nm["b2"], nu=r.nu)
    out = np.empty((M.shape[1], len(levels)))
    (ogs_kernels if backend == "numba" else ogs_reference).mix_regimes(stack, logw, out)
    return out


def release_levels(lo: float, hi: float, n: int) -> np.ndarray:
    """n log-spaced release rates from lo to hi (sensor units * m^2/s)."""
    return np.geomspace(lo, hi, n)


def score(M: np.ndarray, obs: Observations, levels: np.ndarray, *, floor: float, rho: float,
          c: float, sm2, nu: float, miss: float = 0.0, b2: float = 0.0,
          backend: str = "numba", out: np.ndarray | None = None) -> np.ndarray:
    """Log-likelihood ratio against no source of every candidate at every release level:
    (m, L) for a scalar model-error variance sm2, (E, m, L) for an array of E of them
    (written into `out` (E, m, L), C-contiguous, when given). M (k, m) mean unit-release
    predictions of the k observations."""
    v = np.atleast_1d(np.asarray(sm2, dtype=float))
    ll = out if out is not None else np.zeros((v.size, M.shape[1], len(levels)))
    ll[...] = 0.0
    if M.shape[0]:
        k = ogs_kernels if backend == "numba" else ogs_reference
        z = np.arcsinh(np.asarray(obs.g, float) / c)
        k.score_observations(np.ascontiguousarray(M, dtype=float), z,
                             np.asarray(obs.n, float), np.asarray(obs.w, float),
                             np.asarray(levels, float), float(floor), float(rho), float(c),
                             v, float(nu), float(miss), float(b2), ll)
    return ll[0] if np.ndim(sm2) == 0 else ll


def detect_probability(M: np.ndarray, obs: Observations, rate: float, *, floor: float,
                       rho: float, c: float, sm2: float, nu: float = 0.0, miss: float = 0.0,
                       b2: float = 0.0, k_sigma: float = 3.0, backend: str = "numba"
                       ) -> np.ndarray:
    """P(a source of `rate` at each candidate would have raised some observation's mean
    above k_sigma standard errors of the floor), (m,)."""
    out = np.zeros(M.shape[1])
    if M.shape[0] == 0:
        return out
    k = ogs_kernels if backend == "numba" else ogs_reference
    k.detect_probability(np.ascontiguousarray(M, dtype=float), np.asarray(obs.n, float),
                         np.asarray(obs.w, float), float(rate), float(floor), float(rho),
                         float(c), float(sm2), float(miss), float(b2), float(k_sigma), out)
    return out


def exclusion_probability(M: np.ndarray, obs: Observations, rate: float, cfg: Config,
                          backend: str = "numba", k_sigma: float = 3.0,
                          t_s: np.ndarray | None = None) -> np.ndarray:
    """The exclusion map, (m,): P(a source of `rate` at each candidate would have been
    seen by an observation that saw nothing) under the configured noise model. Only the
    silent observations (mean excess under k_sigma standard errors of the floor) count:
    one that saw gas cannot say a source was absent. Each may miss the plume with
    probability max(model.miss_probability, model.exclusion_miss): a thin, meandering
    plume is missed by a hover inside its mean footprint far more often than a smooth
    plume is. The background error b excuses gas where the model predicts none; in
    "would this source have been seen" it would only add false alarms (1.4% a window
    with b 0.25, seen even where the source's plume never reached), so it is left out.
    `t_s` (k,): the windows' start times (s); silent windows in one `model.exclusion_time_s`
    block of the flight share their weight (their mean log miss counts once): a thin
    plume's path decorrelates over the meander time, not over a hover, so looks a few
    seconds apart are one look."""
    g, n = np.asarray(obs.g, float), np.asarray(obs.n, float)
    silent = g < k_sigma * cfg.sensor.noise_floor / np.sqrt(np.maximum(n, 1.0))
    if not silent.any():
        return np.zeros(M.shape[1])
    w = np.asarray(obs.w, float)[silent]
    T = float(cfg.model.exclusion_time_s)
    if t_s is not None and T > 0:
        block = np.floor((np.asarray(t_s, float)[silent] - float(np.min(t_s))) / T)
        _, inv, cnt = np.unique(block, return_inverse=True, return_counts=True)
        w = w / cnt[inv]
    sub = replace(obs, g=g[silent], n=n[silent], w=w)
    nm = noise_model(cfg)
    nm["miss"] = max(nm["miss"], float(cfg.model.exclusion_miss))
    return detect_probability(np.ascontiguousarray(M[silent]), sub, rate, backend=backend,
                              k_sigma=k_sigma, **dict(nm, b2=0.0))


def auto_min_release(cfg: Config, wind_speed_mps: float) -> float:
    """'auto' smallest release: its steady 2-D plume, c = q / sqrt(4 pi D x U), reads two
    noise floors x = 10 m downwind at U = max(wind, 1 m/s)."""
    if cfg.model.min_release_rate != "auto":
        return float(cfg.model.min_release_rate)
    u = max(float(wind_speed_mps), 1.0)
    q = 2.0 * cfg.sensor.noise_floor * math.sqrt(4 * math.pi * cfg.model.diffusivity_m2ps
                                                 * 10.0 * u)
    return float(min(q, 0.5 * cfg.model.max_release_rate))


def weighted_quantiles(x: np.ndarray, w: np.ndarray, qs) -> list[float]:
    """Quantiles of x under weights w, interpolated between neighbours (so the answer moves
    continuously with the weights rather than jumping between candidates)."""
    order = np.argsort(x, kind="stable")
    xs = x[order]
    cw = np.cumsum(w[order])
    cw = (cw - 0.5 * w[order]) / cw[-1]  # mid-point cumulative weight of each value
    return [float(np.interp(q, cw, xs)) for q in qs]


def _logmeanexp(x: np.ndarray, axis=None) -> np.ndarray:
    mx = np.max(x, axis=axis, keepdims=True)
    out = mx + np.log(np.mean(np.exp(x - mx), axis=axis, keepdims=True))
    return np.squeeze(out, axis=axis) if axis is not None else float(out.ravel()[0])


def log_marginal(ll_ja: np.ndarray) -> np.ndarray:
    """log L_j - log L(no source), (m,): ll_ja (m, L) averaged over the release levels
    (log-uniform prior)."""
    return _logmeanexp(ll_ja, axis=1)


def leak_probability(ll: np.ndarray, prior_leak: float) -> tuple[float, float]:
    """(p_leak, log Bayes factor) of a source among the candidates (log-likelihood ratios
    ll (m,) against no source, uniform prior) with prior P(leak) `prior_leak`."""
    log_bf = _logmeanexp(ll)
    logit = log_bf + math.log(prior_leak / (1.0 - prior_leak))
    return (float(1.0 / (1.0 + math.exp(-logit))) if logit > -700 else 0.0), float(log_bf)


def assemble_posterior(grid: SearchGrid, post: np.ndarray, ll: np.ndarray,
                       release_scale: np.ndarray, release_q: tuple, *, ambient: float,
                       n: int, p_leak: float, log_bf: float, min_release_rate: float,
                       detect_p: float, min_readings: int,
                       exclusion: Callable[[], np.ndarray] | None, n_observations: int,
                       extra: dict | None = None) -> Posterior:
    """The Posterior's summaries from the normalised posterior and the per-candidate
    log-likelihood and release scale (all (m,)), release quantiles (q05, q50, q95)."""
    shape = grid.shape
    post2 = post.reshape(shape)
    jn, ie = np.unravel_index(int(np.argmax(post2)), shape)
    area = grid.cell_area_m2
    enough = n >= min_readings
    detected = bool(enough and p_leak >= detect_p)
    status = ("too_little_data" if not enough else
              "leak_detected" if detected else "no_leak_detected")
    pe, pn = post2.sum(axis=0), post2.sum(axis=1)
    q05, q50, q95 = release_q
    return Posterior(
        grid=grid, posterior=post2, log_likelihood=ll.reshape(shape),
        release_scale=release_scale.reshape(shape),
        map_east_m=float(grid.east[ie]), map_north_m=float(grid.north[jn]),
        mean_east_m=float(pe @ grid.east), mean_north_m=float(pn @ grid.north),
        area50_m2=float(credible_mask(post2, 0.5).sum() * area),
        area95_m2=float(credible_mask(post2, 0.95).sum() * area),
        release_rate=q50, release_rate_90=(q05, q95), ambient=ambient, n_readings=n,
        p_leak=p_leak, detected=detected, status=status, min_release_rate=min_release_rate,
        exclusion_fn=exclusion, n_observations=n_observations, log_bayes_factor=log_bf,
        detect_p=detect_p, extra=dict(extra or {}))


def posterior_from_scores(grid: SearchGrid, ll_ja: np.ndarray, levels: np.ndarray,
                          ambient: float, n: int, *, prior_leak: float = 0.5,
                          detect_p: float = 0.95, min_readings: int = 1,
                          exclusion: Callable[[], np.ndarray] | None = None,
                          n_observations: int = 0, evidence_ja: np.ndarray | None = None,
                          extra: dict | None = None) -> Posterior:
    """Summarise the log-likelihood ratios ll_ja (m, L) (candidate x release level, against
    no source): uniform prior over candidates, log-uniform over the levels. p_leak from
    `evidence_ja` (m, L) where given (the unweighed scores of an intermittent plume)."""
    ll = log_marginal(ll_ja)
    p_leak, log_bf = leak_probability(
        ll if evidence_ja is None else log_marginal(evidence_ja), prior_leak)
    post = np.exp(ll - ll.max())
    post /= post.sum()
    joint = np.exp(ll_ja - ll.max())
    cond = joint / joint.sum(axis=1, keepdims=True)  # P(level | candidate)
    a_geo = np.exp(cond @ np.log(levels))
    wa = (joint / joint.sum()).sum(axis=0)  # marginal over the levels
    q = tuple(float(np.exp(v)) for v in weighted_quantiles(np.log(levels), wa,
                                                           (0.05, 0.5, 0.95)))
    return assemble_posterior(grid, post, ll, a_geo, q, ambient=ambient, n=n, p_leak=p_leak,
                              log_bf=log_bf, min_release_rate=float(levels[0]),
                              detect_p=detect_p, min_readings=min_readings,
                              exclusion=exclusion, n_observations=n_observations,
                              extra=extra)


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


#: Above model.exact_max_cells the footprint's diffusion runs in merged passes
#: (`UniformWindPlume(merge_passes=True)`: half the passes at the default a = 0.15; an
#: approximation that moves the posterior less than halving dt does, tests/test_scale.py).
MERGE_PASSES = True
#: The footprint's tolerance above model.exact_max_cells (`UniformWindPlume(footprint_tol)`):
#: a dropped cell holds under 1e-9 of one step's unit emission, so at the largest release
#: searched (1e5 units m^2/s, dt 0.1 s, 1 m cells) it reads under 1e-5 sensor units, 5e-6
#: of the default noise floor. 19% faster than FOOTPRINT_TOL (1e-12) at 500 m; the
#: posterior moves by 2e-8 (total variation, tests/test_scale.py's flight).
LARGE_SITE_TOL = 1e-9

#: Candidates scored per block (`OneShotGridSearch._score`): 65536 x 16 levels x 3 error
#: scales = 25 MB of work arrays, whatever the grid.
SCORE_BLOCK = 65536


class _Column:
    """A float64 (or int64) array that grows by doubling: appends cost amortised O(1) and
    hold 8 bytes a value (a Python list of floats holds ~32)."""

    def __init__(self, dtype=float):
        self._a = np.zeros(16, dtype=dtype)
        self.size = 0

    def extend(self, x: np.ndarray) -> None:
        need = self.size + len(x)
        if need > len(self._a):
            grown = np.zeros(max(2 * len(self._a), need), dtype=self._a.dtype)
            grown[:self.size] = self._a[:self.size]
            self._a = grown
        self._a[self.size:need] = x
        self.size = need

    @property
    def values(self) -> np.ndarray:
        """The values so far (a read-only view, (size,))."""
        v = self._a[:self.size]
        v.flags.writeable = False
        return v


def step_index(t0_s: float, dt_s: float, n_now: int, t_s: np.ndarray) -> np.ndarray:
    """The simulation's step count after `advance_to(t)` from step n_now, for each t (s):
    the first n >= n_now with t0 + n dt + dt/2 > t + 1e-9 dt, evaluated with the very float
    expression `_Plume.advance_to` uses, so readings with equal values see the same field."""
    half = 0.5 * dt_s
    lim = np.asarray(t_s, float) + 1e-9 * dt_s
    n = np.maximum(np.floor((lim - half - t0_s) / dt_s).astype(np.int64) + 1, n_now)
    for _ in range(3):  # the estimate is off by at most one step of rounding either way
        back = (n > n_now) & (t0_s + (n - 1) * dt_s + half > lim)
        n = np.where(back, n - 1, n)
        n = np.where(t0_s + n * dt_s + half <= lim, n + 1, n)
    return n


class OneShotGridSearch:
    """Incremental OGS: the simulation only ever moves forward; each reading's predictions
    are added to its observation window's row of M when the simulation passes its time
    (memory: one row per window, not per reading). Readings of one window at one position
    that fall in the same simulation step see the same field: they are read once and
    counted (exact; a 100 Hz sensor at 0.1 s steps reads 10x less). `wind` is read at each
    step, so append new wind samples to the series before adding the readings they cover.

    Memory: M is (windows x candidates) in a doubling buffer; per reading 5 numbers (t,
    east, north, gas, window: 40 bytes), so a flight's cost is bounded by the site and the
    windows, not by the sensor rate.

    Public: cfg, grid, cand_east/cand_north (m,), sim, backend, t/east/north/gas (arrays,
    one entry per reading), n (readings), n_observations, add_readings, matrix() (mean
    unit-release prediction per window, (k, m)), observations(), ambient(), posterior(),
    predict()."""

    def __init__(self, cfg: Config, t_first_s: float, first_wind_mps: float = 1.0,
                 backend: str = "numba", *,
                 points: tuple[np.ndarray, np.ndarray] | None = None):
        """`points`: (east, north) candidates (m,) to score instead of the grid's cell
        centres (the passes of `coarse_to_fine`; `posterior()` then refuses: the caller
        assembles the answer from `_score`)."""
        self.cfg = cfg
        self.grid = SearchGrid.over(cfg.east_range, cfg.north_range,
                                    cfg.model.candidate_spacing_m)
        self.custom_points = points is not None
        self.cand_east, self.cand_north = (
            self.grid.points() if points is None else
            (np.ascontiguousarray(points[0], float), np.ascontiguousarray(points[1], float)))
        mg = model_grid(cfg)
        dt = (choose_dt(mg.cell_m, cfg.model.diffusivity_m2ps, cfg.model.max_wind_mps,
                        courant=cfg.model.courant)
              if cfg.model.dt_s == "auto" else float(cfg.model.dt_s))
        t0 = t_first_s - spinup_s(cfg, first_wind_mps)
        self.backend = backend
        # above model.exact_max_cells the simulation tracks only the plume's footprint
        big = mg.n_east * mg.n_north > cfg.model.exact_max_cells
        self.sim = UniformWindPlume(mg, 0.0, 0.0, 1.0, cfg.model.diffusivity_m2ps, dt,
                                    t0_s=t0, backend=backend,
                                    diffusion_tol=cfg.model.diffusion_tol,
                                    diffusion=cfg.model.diffusion,
                                    footprint_tol=LARGE_SITE_TOL if big else 0.0,
                                    merge_passes=big and MERGE_PASSES)
        self.angles, self.angle_w = direction_nodes(cfg.model.direction_sd_deg,
                                                    cfg.model.direction_nodes)
        # above the threshold, grid candidates a whole number of cells apart are read by
        # `add_shifted_grid` straight into M: only where the footprint is, no (p, m) copy
        stride = self.grid.spacing_m / mg.cell_m
        self._grid_stride = (round(stride) if big and points is None and len(self.angles) == 1
                             and round(stride) >= 1 and abs(stride - round(stride)) < 1e-9
                             else 0)
        self.min_release_rate = auto_min_release(cfg, first_wind_mps)
        self.levels = release_levels(self.min_release_rate, cfg.model.max_release_rate,
                                     cfg.model.release_levels)
        # sum of the unit-release predictions of each window's readings; grows by doubling
        self._M = np.zeros((0, self.cand_east.size))
        self._cnt = np.zeros(0)  # readings per window
        self._tmp = np.zeros((0, self.cand_east.size))
        self._wstate: tuple | None = None
        self._cols = {k: _Column() for k in ("t", "east", "north", "gas")}
        self._win = _Column(np.int64)  # window id of each reading
        # sensor.response set: every candidate's prediction passed through the sensor's lag
        # along the path flown (`add_path`, readings, straight lines between)
        self.response = SensorResponse.from_config(cfg.sensor)
        self._lag = (None if self.response.ideal else
                     ResponseFilter(self.response, self.cand_east.size, backend))
        self._last_point: tuple[float, float, float] | None = None  # (t, east, north)

    @property
    def n(self) -> int:
        return self._win.size

    @property
    def n_observations(self) -> int:
        return int(self._win.values[-1]) + 1 if self._win.size else 0

    @property
    def t(self) -> np.ndarray:
        """Reading times (s), (n,)."""
        return self._cols["t"].values

    @property
    def east(self) -> np.ndarray:
        """Reading positions east (m), (n,)."""
        return self._cols["east"].values

    @property
    def north(self) -> np.ndarray:
        """Reading positions north (m), (n,)."""
        return self._cols["north"].values

    @property
    def gas(self) -> np.ndarray:
        """Raw readings (sensor units), (n,)."""
        return self._cols["gas"].values

    def add_readings(self, t_s, east_m, north_m, gas, wind: Callable[[float], tuple]) -> None:
        """Readings (arrays, sorted by time, not before the last one added)."""
        t_s, east_m, north_m, gas = (np.atleast_1d(np.asarray(a, dtype=float))
                                     for a in (t_s, east_m, north_m, gas))
        if len(t_s) and self.n and t_s[0] < self.t[-1]:
            raise ValueError(f"reading at t={t_s[0]} s is before the last one ({self.t[-1]} s)")
        ids, self._wstate = window_ids(t_s, east_m, north_m, self.cfg.model.window_s,
                                       start=self._wstate)
        if self._lag is not None:
            self._add_lagged(t_s, east_m, north_m, gas, ids, wind)
            return
        need = int(ids[-1]) + 1 if len(ids) else 0
        if need > len(self._M):  # amortised growth: no copy per update
            rows = max(2 * len(self._M), need, 16)
            grown = np.zeros((rows, self.cand_east.size))
            grown[:len(self._M)] = self._M
            self._M = grown
            self._cnt = np.concatenate([self._cnt, np.zeros(rows - len(self._cnt))])
        np.add.at(self._cnt, ids, 1.0)
        if len(t_s):
            sim = self.sim
            steps = step_index(sim.t0_s, sim.dt_s, sim.n_steps, t_s)
            # runs of readings that see one field at one point for one window: read once
            new = np.ones(len(t_s), dtype=bool)
            new[1:] = ((steps[1:] != steps[:-1]) | (ids[1:] != ids[:-1])
                       | (east_m[1:] != east_m[:-1]) | (north_m[1:] != north_m[:-1]))
            first = np.flatnonzero(new)
            count = np.diff(np.append(first, len(t_s))).astype(float)
            # the runs of one step are read together, after one advance
            step_new = np.ones(len(first), dtype=bool)
            step_new[1:] = steps[first[1:]] != steps[first[:-1]]
            bounds = np.append(np.flatnonzero(step_new), len(first))
            for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
                runs = first[lo:hi]
                sim.advance_to(float(t_s[runs[0]]), wind)
                if self._grid_stride:
                    for r in range(hi - lo):
                        sim.add_shifted_grid(
                            float(east_m[runs[r]]), float(north_m[runs[r]]),
                            float(self.grid.east[0]), float(self.grid.north[0]),
                            self._grid_stride, self.grid.shape, float(count[lo + r]),
                            self._M[ids[runs[r]]])
                    continue
                if hi - lo > len(self._tmp):
                    self._tmp = np.zeros((hi - lo, self.cand_east.size))
                pred = self.read(east_m[runs], north_m[runs], out=self._tmp[:hi - lo])
                for r in range(hi - lo):
                    c = count[lo + r]
                    if c == 1.0:
                        self._M[ids[runs[r]]] += pred[r]
                    else:
                        self._M[ids[runs[r]]] += c * pred[r]
        self._win.extend(ids)
        for k, v in (("t", t_s), ("east", east_m), ("north", north_m), ("gas", gas)):
            self._cols[k].extend(v)

    def _grow(self, ids: np.ndarray) -> None:
        need = int(ids[-1]) + 1 if len(ids) else 0
        if need > len(self._M):  # amortised growth: no copy per update
            rows = max(2 * len(self._M), need, 16)
            grown = np.zeros((rows, self.cand_east.size))
            grown[:len(self._M)] = self._M
            self._M = grown
            self._cnt = np.concatenate([self._cnt, np.zeros(rows - len(self._cnt))])

    def add_path(self, t_s, east_m, north_m, wind: Callable[[float], tuple]) -> None:
        """Positions of the vehicle without a reading (s, local m; the legs), sorted, not
        before the last reading or path sample: the lagged prediction is carried along
        them. Without sensor.response (an ideal sensor) they change nothing."""
        if self._lag is None:
            return
        t, e, n = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (t_s, east_m, north_m))
        keep = t >= self.sim.t0_s  # before the model's leak starts: nothing to carry
        if keep.any():
            self._lagged(t[keep], e[keep], n[keep], wind)

    def _lagged(self, t: np.ndarray, e: np.ndarray, n: np.ndarray,
                wind: Callable[[float], tuple]) -> np.ndarray:
        """Every candidate's lagged prediction (p, m) at the points (p,) (time-sorted, after
        the last one): the prediction read at those points and at fill points every
        sensor_response.MAX_STEP_S on straight lines between, each read after the
        simulation has advanced to its time, through the sensor's response."""
        last = self._last_point
        if last is not None and len(t) and t[0] < last[0]:
            raise ValueError(f"path sample at t={t[0]} s is before the last point "
                             f"({last[0]} s)")
        tt, ee, nn, idx = (fill_path(t, e, n) if last is None else
                           fill_path(t, e, n, t_last=last[0], e_last=last[1],
                                     n_last=last[2]))
        out = np.empty((len(t), self.cand_east.size))
        if not len(tt):
            return out
        sim = self.sim
        steps = step_index(sim.t0_s, sim.dt_s, sim.n_steps, tt)
        bounds = np.append(np.flatnonzero(np.diff(steps, prepend=-1)), len(tt))
        pos = np.full(len(tt), -1)
        pos[idx] = np.arange(len(t))
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
            sim.advance_to(float(tt[lo]), wind)
            if hi - lo > len(self._tmp):
                self._tmp = np.zeros((hi - lo, self.cand_east.size))
            u = self.read(ee[lo:hi], nn[lo:hi], out=self._tmp[:hi - lo])
            y = self._lag.step(tt[lo:hi], u, out=u)
            mine = pos[lo:hi] >= 0
            out[pos[lo:hi][mine]] = y[mine]
        self._last_point = (float(tt[-1]), float(ee[-1]), float(nn[-1]))
        return out

    def _add_lagged(self, t_s, east_m, north_m, gas, ids, wind) -> None:
        """`add_readings` with sensor.response: each reading's row of M gets the lagged
        prediction at its time (readings in chunks, bounding the (p, m) work array)."""
        self._grow(ids)
        np.add.at(self._cnt, ids, 1.0)
        for lo in range(0, len(t_s), 64):
            hi = min(lo + 64, len(t_s))
            y = self._lagged(t_s[lo:hi], east_m[lo:hi], north_m[lo:hi], wind)
            for r in range(hi - lo):
                self._M[ids[lo + r]] += y[r]
        self._win.extend(ids)
        for k, v in (("t", t_s), ("east", east_m), ("north", north_m), ("gas", gas)):
            self._cols[k].extend(v)

    def read(self, east_m: np.ndarray, north_m: np.ndarray, out: np.ndarray | None = None,
             candidates: np.ndarray | None = None) -> np.ndarray:
        """Unit-release prediction of every candidate (or of the flat indices `candidates`,
        (h,)) at points (p,) now, (p, m) (or (p, h)): the field read at the point's offset
        from the candidate, averaged over the rotations of `direction_nodes` about the
        source (a rotated offset = a rotated wind history: the model is isotropic, so every
        direction costs a read, not a simulation)."""
        e, n = np.asarray(east_m, float), np.asarray(north_m, float)
        ce, cn = ((self.cand_east, self.cand_north) if candidates is None else
                  (self.cand_east[candidates], self.cand_north[candidates]))
        if len(self.angles) == 1 and self.angles[0] == 0.0:
            return self.sim.sample_shifted(e, n, ce, cn, out=out)
        acc = np.zeros((e.size, ce.size)) if out is None else out
        acc[:] = 0.0
        tmp = np.empty_like(acc)
        for ang, w in zip(self.angles, self.angle_w, strict=True):
            c, s = math.cos(ang), math.sin(ang)
            # field at R(-ang)(x - l) = read at R(-ang) x, candidates R(-ang) l
            self.sim.sample_shifted(c * e + s * n, -s * e + c * n, c * ce + s * cn,
                                    -s * ce + c * cn, out=tmp)
            acc += w * tmp
        return acc

    def matrix(self) -> np.ndarray:
        """M, (k observations, n_candidates): mean unit-release prediction of each window."""
        k = self.n_observations
        return self._M[:k] / np.maximum(self._cnt[:k], 1.0)[:, None]

    def ambient(self) -> float:
        return ambient_level(self.gas, self.cfg.sensor)

    def observations(self, ambient: float | None = None) -> Observations:
        """The readings pooled per window, excess over `ambient` (default: self.ambient())."""
        amb = self.ambient() if ambient is None else ambient
        return Observations.pool(self._win.values, self.t, self.east,
                                 self.north, self.gas - amb,
                                 self.cfg.model.correlation_s)

    def posterior(self) -> Posterior:
        if self.custom_points:
            raise ValueError("an OGS over custom candidate points has no grid posterior: "
                             "assemble it from _score (see posterior_refined)")
        ambient = self.ambient()
        M = self.matrix()
        obs = self.observations(ambient)
        ll = self._score(M, obs)
        # an intermittent plume's windows weigh less for where the leak is, not for
        # whether there is one: gas far above the floor is no less there
        plume = plume_summary(obs, self.cfg)
        evidence = self._score(M, obs, weigh=False) if plume["intermittent"] else None
        enc = self.cfg.model.encounter
        if self.cfg.model.encounter_evidence:
            # whether there is a leak, from the hits: a reading 4 floors over ambient is
            # near impossible without one, however a thin plume's mean is diluted
            evidence = self._encounter(M, obs, ambient)
        if enc == "always" or (enc == "intermittent" and plume["intermittent"]):
            # where the leak is, from the hits and misses (agent.science.encounter);
            # whether there is one, from the concentrations, as above
            evidence = evidence if evidence is not None else self._score(M, obs, weigh=False)
            ll = self._encounter(M, obs, ambient)
            plume = dict(plume, likelihood="encounter")
        rate, backend = self.min_release_rate, self.backend

        t_win = self.window_starts()

        def excl() -> np.ndarray:
            return exclusion_probability(M, obs, rate, self.cfg, backend, t_s=t_win)

        m = self.cfg.model
        return posterior_from_scores(self.grid, ll, self.levels, ambient, self.n,
                                     prior_leak=m.prior_leak, detect_p=m.detect_p,
                                     min_readings=m.min_readings, exclusion=excl,
                                     n_observations=self.n_observations,
                                     evidence_ja=evidence, extra={"plume": plume})

    def window_starts(self) -> np.ndarray:
        """The first reading's time (s) of each observation window, (k,)."""
        k = self.n_observations
        t0 = np.full(k, np.inf)
        np.minimum.at(t0, self._win.values, self.t)
        return t0

    def _encounter(self, M: np.ndarray, obs: Observations, ambient: float) -> np.ndarray:
        """The encounter likelihood's scores (m, L) (`agent.science.encounter`)."""
        from agent.science.encounter import encounter_scores, window_hits

        m, floor = self.cfg.model, self.cfg.sensor.noise_floor
        level = m.encounter_level * floor
        hits = window_hits(self._win.values, self.gas - ambient, level, M.shape[0])
        return encounter_scores(M, hits, obs.n, obs.duration_s, obs.w, self.levels,
                                hit_level=level, eps=m.encounter_false_rate,
                                miss=m.miss_probability, time_s=m.encounter_time_s,
                                backend=self.backend)

    def _score(self, M: np.ndarray, obs: Observations, weigh: bool = True) -> np.ndarray:
        """`score_marginal` over blocks of SCORE_BLOCK candidates (each candidate's score
        is its own, so the same values), bounding the scoring's work arrays (error scales
        x candidates x release levels) on large grids."""
        m = M.shape[1]
        if m <= SCORE_BLOCK:
            return score_marginal(M, obs, self.levels, self.cfg, self.backend, weigh)
        out = np.empty((m, len(self.levels)))
        for lo in range(0, m, SCORE_BLOCK):
            hi = min(lo + SCORE_BLOCK, m)
            out[lo:hi] = score_marginal(np.ascontiguousarray(M[:, lo:hi]), obs, self.levels,
                                        self.cfg, self.backend, weigh)
        return out

    def predict(self, east_m: np.ndarray, north_m: np.ndarray, post: Posterior,
                candidates: np.ndarray | None = None) -> np.ndarray:
        """Predicted excess reading at points (p,) now, under every candidate: (p, m); or
        under the flat candidate indices `candidates` (h,) only: (p, h), the same values."""
        cols = self.read(np.asarray(east_m, float), np.asarray(north_m, float),
                         candidates=candidates)
        scale = post.release_scale.ravel()
        return cols * (scale if candidates is None else scale[candidates])[None, :]
