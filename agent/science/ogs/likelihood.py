"""The likelihood of the observations under every candidate (see `agent.science.ogs`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from agent.science import ogs_kernels, ogs_reference
from agent.science.ogs.observations import Observations
from agent.science.params import OGSParams

#: Rotations averaged for model.direction_sd_deg (`direction_nodes`).
DIRECTION_NODES = 7


@dataclass(frozen=True)
class SharpRegime:
    """The sharp error regime of `error_regimes`: its prior weight (0: the robust regime
    only), discrepancy range model_error .. model_error_max (asinh units, averaged over
    model.model_error_levels scales), miss probability and Student-t dof."""

    prior: float = 0.5
    model_error: float = 0.15
    model_error_max: float = 0.6
    miss_probability: float = 0.05
    tail_dof: float = 10.0


#: The sharp regime the likelihood averages with the robust one.
SHARP = SharpRegime()


def direction_nodes(sd_deg: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (rad) and weights (sum 1) averaging a normal spread of the plume direction:
    n angles evenly spaced over +-2.25 sd (one angle, 0, when sd or n is 0/1)."""
    if sd_deg <= 0 or n <= 1:
        return np.zeros(1), np.ones(1)
    x = np.linspace(-2.25, 2.25, n)
    w = np.exp(-0.5 * x * x)
    return np.radians(sd_deg) * x, w / w.sum()


def noise_model(params: OGSParams) -> dict:
    """The likelihood's constants from the config (the robust regime; see the module
    docstring)."""
    floor = float(params.sensor.noise_floor)
    return {"floor": floor, "rho": float(params.sensor.noise_fraction), "c": floor,
            "sm2": float(params.model.model_error) ** 2, "nu": float(params.model.tail_dof),
            "miss": float(params.model.miss_probability),
            "b2": float(params.model.background_error) ** 2}


def _scales(lo: float, hi: float, n: int) -> np.ndarray:
    if n <= 1 or hi <= lo:
        return np.array([float(lo)])
    return np.geomspace(max(lo, 1e-3), hi, n)


def error_levels(params: OGSParams) -> np.ndarray:
    """The model-discrepancy scales of the robust regime (asinh units), geometric from
    model.model_error to model.model_error_max."""
    m = params.model
    return _scales(m.model_error, m.model_error_max, m.model_error_levels)


@dataclass(frozen=True)
class ErrorRegime:
    """One error model of the likelihood: its prior weight, discrepancy variances sm2 (E,)
    (averaged with equal weights), miss probability and Student-t dof."""

    prior: float
    sm2: np.ndarray
    miss: float
    nu: float


def error_regimes(params: OGSParams, intermittent: bool = False,
                  sharp: SharpRegime = SHARP) -> list[ErrorRegime]:
    """The regimes the likelihood averages over: the robust one and, with prior
    sharp.prior > 0 and a plume that is not `intermittent`, the sharp one."""
    m = params.model
    robust = ErrorRegime(1.0 - sharp.prior, error_levels(params) ** 2,
                         float(m.miss_probability), float(m.tail_dof))
    if sharp.prior <= 0.0 or intermittent:
        return [replace(robust, prior=1.0)]
    regime = ErrorRegime(float(sharp.prior), _scales(
        sharp.model_error, sharp.model_error_max, m.model_error_levels) ** 2,
        float(sharp.miss_probability), float(sharp.tail_dof))
    return [r for r in (robust, regime) if r.prior > 0.0]


def for_intermittency(obs: Observations, params: OGSParams) -> tuple[Observations, bool]:
    """(observations, intermittent): where the plume's readings fluctuate more than
    model.fluctuation_max times their mean (`Observations.fluctuation_intensity` i), the
    error models' window means are i / fluctuation_max times as uncertain as they assume,
    so each window weighs (fluctuation_max / i)^2 (and the sharp regime is left out)."""
    i = obs.fluctuation_intensity(params.sensor.noise_floor, params.sensor.noise_fraction,
                                  params.model.fluctuation_spikes)
    ref = params.model.fluctuation_max
    if not i > ref:  # NaN (no plume seen) included
        return obs, False
    return replace(obs, w=np.asarray(obs.w, float) * (ref / i) ** 2), True


def plume_summary(obs: Observations, params: OGSParams, filament_s: float = math.nan
                  ) -> dict:
    """The result's `plume` block: the readings' fluctuation intensity where the plume was
    seen (None without such windows) and whether it was treated as intermittent; how long
    its hits lasted (`encounter.filament_s`, s; None without hits) and whether that makes
    it a plume of filaments (under model.filament_max_s)."""
    i = obs.fluctuation_intensity(params.sensor.noise_floor, params.sensor.noise_fraction,
                                  params.model.fluctuation_spikes)
    f = float(filament_s)
    return {"fluctuation_intensity": None if math.isnan(i) else i,
            "intermittent": bool(i > params.model.fluctuation_max),
            "filament_s": None if math.isnan(f) else f,
            "filaments": bool(f < params.model.filament_max_s)}


def encounter_locates(rule: str, plume: dict) -> bool:
    """Whether the encounter likelihood places the leak under model.encounter `rule`
    ('off', 'filaments', 'intermittent', 'always') for the `plume_summary` `plume`."""
    return (rule == "always" or (rule == "filaments" and plume["filaments"])
            or (rule == "intermittent" and (plume["intermittent"] or plume["filaments"])))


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


def score_marginal(M: np.ndarray, obs: Observations, levels: np.ndarray, params: OGSParams,
                   backend: str = "numba", weigh: bool = True, sharp: SharpRegime = SHARP
                   ) -> np.ndarray:
    """`score` averaged in likelihood over the error regimes of `error_regimes` and each
    regime's discrepancy scales, the windows weighed `for_intermittency` (unless not
    `weigh`: the evidence for a leak, see `OneShotGridSearch.posterior`): (m, L)
    log-likelihood ratios against no source, itself averaged over the regimes. A regime's
    ratios are relative to its own no-source likelihood, so they are mixed as absolute
    likelihoods:
    log sum_r pi_r exp(ll_r + H_r) - log sum_r pi_r exp(H_r), H_r = log p(obs | H0, r)."""
    nm = noise_model(params)
    weighed, intermittent = for_intermittency(obs, params)
    obs = weighed if weigh else obs
    regimes = error_regimes(params, intermittent, sharp)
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


def exclusion_probability(M: np.ndarray, obs: Observations, rate: float, params: OGSParams,
                          backend: str = "numba", k_sigma: float = 3.0,
                          t_s: np.ndarray | None = None) -> np.ndarray:
    """The exclusion map, (m,): P(a source of `rate` at each candidate would have been
    seen by an observation that saw nothing) under the configured noise model. Only the
    silent observations (mean excess under k_sigma standard errors of the floor) count:
    one that saw gas cannot say a source was absent. Each may miss the plume with
    probability max(model.miss_probability, model.exclusion_miss): a thin, meandering
    plume is missed by a hover inside its mean footprint far more often than a smooth
    plume is. The background error b excuses gas where the model predicts none; in
    "would this source have been seen" it would only add false alarms, so it is left
    out.
    `t_s` (k,): the windows' start times (s); silent windows in one `model.exclusion_time_s`
    block of the flight share their weight (their mean log miss counts once): a thin
    plume's path decorrelates over the meander time, not over a hover, so looks a few
    seconds apart are one look."""
    g, n = np.asarray(obs.g, float), np.asarray(obs.n, float)
    silent = g < k_sigma * params.sensor.noise_floor / np.sqrt(np.maximum(n, 1.0))
    if not silent.any():
        return np.zeros(M.shape[1])
    w = np.asarray(obs.w, float)[silent]
    T = float(params.model.exclusion_time_s)
    if t_s is not None and T > 0:
        block = np.floor((np.asarray(t_s, float)[silent] - float(np.min(t_s))) / T)
        _, inv, cnt = np.unique(block, return_inverse=True, return_counts=True)
        w = w / cnt[inv]
    sub = replace(obs, g=g[silent], n=n[silent], w=w)
    nm = noise_model(params)
    nm["miss"] = max(nm["miss"], float(params.model.exclusion_miss))
    return detect_probability(np.ascontiguousarray(M[silent]), sub, rate, backend=backend,
                              k_sigma=k_sigma, **dict(nm, b2=0.0))


def auto_min_release(params: OGSParams, wind_speed_mps: float) -> float:
    """'auto' smallest release: its steady 2-D plume, c = q / sqrt(4 pi D x U), reads two
    noise floors x = 10 m downwind at U = max(wind, 1 m/s)."""
    if params.model.min_release_rate != "auto":
        return float(params.model.min_release_rate)
    u = max(float(wind_speed_mps), 1.0)
    q = 2.0 * params.sensor.noise_floor * math.sqrt(4 * math.pi * params.model.diffusivity_m2ps
                                                 * 10.0 * u)
    return float(min(q, 0.5 * params.model.max_release_rate))
