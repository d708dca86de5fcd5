"""The posterior over the candidates and its summaries (`Posterior`)."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agent.science.ogs.grid import CandidateGrid


@dataclass(frozen=True)
class Posterior:
    """The answer. Positions local east/north metres; posterior (n_north, n_east) sums to 1
    and is conditional on a leak being there; p_leak says how likely that is."""

    grid: CandidateGrid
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


def missed_floor(ll: np.ndarray, p: float) -> np.ndarray:
    """log((1 - p) L + p), L = exp(ll): log-likelihood ratios against no source (any
    shape) under a chance p that the plume reached none of the readings, which then read
    as with no source (`model.plume_missed`). Unchanged for p = 0."""
    if p <= 0.0:
        return ll
    return np.logaddexp(math.log1p(-p) + np.asarray(ll, float), math.log(p))


def summarise(grid: CandidateGrid, ll: np.ndarray, release_scale: np.ndarray,
              level_weights: np.ndarray, levels: np.ndarray, *, ambient: float, n: int,
              evidence_ll: np.ndarray | None = None, prior_leak: float = 0.5,
              plume_missed: float = 0.0,
              detect_p: float = 0.95, min_readings: int = 1,
              exclusion: Callable[[], np.ndarray] | None = None, n_observations: int = 0,
              extra: dict | None = None) -> Posterior:
    """The one summary of a posterior: from the per-candidate log-likelihood ratios ll (m,)
    against no source (uniform prior over the candidates), release scale (m,) (sensor
    units * m^2/s) and the posterior weights of the release levels level_weights (L,) of
    `levels` (L,): the normalised posterior, p_leak (from `evidence_ll` (m,) where given),
    MAP, mean, credible areas (m^2), release quantiles (5%, 50%, 95%) and the status.
    `plume_missed` > 0 floors ll and evidence_ll first (`missed_floor`; the release
    levels' prior is normalised, so flooring each level's ratio and then averaging them is
    flooring their average)."""
    ll = missed_floor(ll, plume_missed)
    evidence_ll = None if evidence_ll is None else missed_floor(evidence_ll, plume_missed)
    p_leak, log_bf = leak_probability(ll if evidence_ll is None else evidence_ll, prior_leak)
    post = np.exp(ll - ll.max())
    post /= post.sum()
    release_q = tuple(float(np.exp(v)) for v in weighted_quantiles(
        np.log(levels), level_weights, (0.05, 0.5, 0.95)))
    min_release_rate = float(levels[0])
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


def posterior_from_scores(grid: CandidateGrid, ll_ja: np.ndarray, levels: np.ndarray,
                          ambient: float, n: int, *, prior_leak: float = 0.5,
                          detect_p: float = 0.95, min_readings: int = 1,
                          exclusion: Callable[[], np.ndarray] | None = None,
                          n_observations: int = 0, evidence_ja: np.ndarray | None = None,
                          extra: dict | None = None, plume_missed: float = 0.0) -> Posterior:
    """Summarise the log-likelihood ratios ll_ja (m, L) (candidate x release level, against
    no source): uniform prior over candidates, log-uniform over the levels. p_leak from
    `evidence_ja` (m, L) where given (the unweighed scores of an intermittent plume)."""
    ll = log_marginal(ll_ja)
    joint = np.exp(ll_ja - ll.max())
    cond = np.exp(ll_ja - ll_ja.max(axis=1, keepdims=True))  # P(level | candidate), each
    cond /= cond.sum(axis=1, keepdims=True)  # row scaled by its own peak: no 0/0 far out
    a_geo = np.exp(cond @ np.log(levels))
    wa = (joint / joint.sum()).sum(axis=0)  # marginal over the levels
    return summarise(grid, ll, a_geo, wa, levels, ambient=ambient, n=n,
                     evidence_ll=None if evidence_ja is None else log_marginal(evidence_ja),
                     prior_leak=prior_leak, plume_missed=plume_missed, detect_p=detect_p,
                     min_readings=min_readings, exclusion=exclusion,
                     n_observations=n_observations, extra=extra)
