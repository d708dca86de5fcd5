"""A meandering plume's likelihood: the plume's direction bias marginalised per observation.

A thin plume that meanders points, for a minute at a time, some tens of degrees away from
the mean wind the vehicle measures (eddies larger than the site; the wind at the source is
not the wind at the vehicle). A hover then either meets the filament or it does not, and
which one depends on that bias, not on the smooth mean plume. The bias is unknown and
changes between hovers, so it is marginalised *per observation window*:

    p(z_o | j, a) = sum_r pi_r p(z_o | a M^r_oj),

where M^r is the unit-release prediction of the model whose wind history is rotated by
theta_r about the source (`model.meander_sd_deg` sd, `MEANDER_NODES` Gauss-Hermite
nodes and weights pi_r: exact for a normal bias up to degree 2n-1 in theta). Because the
model is isotropic, a rotated wind history is a rotated read of a simulation, and each
node is one OGS simulation (`BiasedOGS`), fed the same readings: still one simulation per
value, none per candidate. The window's error model (regimes, discrepancy scales, miss
chance, Student-t) is `agent.science.ogs`'s, unchanged; the error scale and regime stay
flight-wide (a model discrepancy is a property of the flight), the bias is per window, and
the window's weight w_o tempers the mixed density: w_o log sum_r pi_r p_r.

Against averaging the prediction over a direction spread (`model.direction_sd_deg`, the
time-mean plume), this keeps a hit window's evidence sharp (a rotated thin plume that
passes the hover explains it at full strength) and makes a silent window cheap where some
bias would have carried the plume elsewhere.

Public: `direction_bias_nodes`, `BiasedOGS`, `MeanderOGS` (an `OneShotGridSearch` over the
theta = 0 node whose `score` is the per-window mixture), `score_windows` (the mixture,
numba through `ogs.score`) and `score_windows_reference` (the same by brute force over the
bias combinations: the tests' oracle on small cases).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from agent.science import ogs_kernels, ogs_reference
from agent.science.ogs import (
    Observations,
    OneShotGridSearch,
    Posterior,
    error_regimes,
    exclusion_probability,
    for_intermittency,
    log_no_source,
    noise_model,
    score,
)
from agent.science.params import OGSParams

#: Gauss-Hermite nodes of model.meander_sd_deg, one simulation each.
MEANDER_NODES = 5


def direction_bias_nodes(sd_deg: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Hermite nodes (rad) and weights (sum 1) of a normal direction bias of sd_deg
    degrees: n nodes (1: theta = 0 only)."""
    if sd_deg <= 0 or n <= 1:
        return np.zeros(1), np.ones(1)
    x, w = np.polynomial.hermite_e.hermegauss(n)
    return np.radians(sd_deg) * x, w / w.sum()


class BiasedOGS(OneShotGridSearch):
    """OGS whose model wind history is rotated by `bias_rad` about the source (the read is
    rotated, `OneShotGridSearch.read`'s rotation with one node)."""

    def __init__(self, params: OGSParams, t_first_s: float, first_wind_mps: float,
                 backend: str, bias_rad: float):
        super().__init__(params, t_first_s, first_wind_mps, backend)
        self.angles, self.angle_w = np.array([float(bias_rad)]), np.ones(1)
        self._grid_stride = 0  # the strided grid read has no rotation


def score_windows(Ms: list[np.ndarray], pi: np.ndarray, obs: Observations,
                  levels: np.ndarray, params: OGSParams, backend: str = "numba",
                  weigh: bool = True) -> np.ndarray:
    """Log-likelihood ratios against no source (m, L) with the direction bias marginalised
    per window: Ms (R,) of (k, m) predictions of the bias nodes, pi (R,) their weights.
    Regimes and discrepancy scales mixed as `ogs.score_marginal` does."""
    nm = noise_model(params)
    weighed, intermittent = for_intermittency(obs, params)
    obs = weighed if weigh else obs
    regimes = error_regimes(params, intermittent)
    ne = max(len(r.sm2) for r in regimes)
    k, m = Ms[0].shape
    L = len(levels)
    lpi = np.log(np.asarray(pi, float))
    stack = np.zeros((len(regimes), ne, m, L))
    logw = np.empty(len(regimes))
    per = np.empty((len(Ms), ne, m, L))
    g, n, w = (np.asarray(a, float) for a in (obs.g, obs.n, obs.w))
    for o in range(k):
        one = Observations(g[o:o + 1], n[o:o + 1], np.ones(1), obs.east[o:o + 1],
                           obs.north[o:o + 1], obs.duration_s[o:o + 1])
        for i, r in enumerate(regimes):
            sm2 = np.resize(r.sm2, ne)
            for b, M in enumerate(Ms):
                score(np.ascontiguousarray(M[o:o + 1]), one, levels, backend=backend,
                      out=per[b], **dict(nm, sm2=sm2, miss=r.miss, nu=r.nu))
            mx = per.max(axis=0) + 0.0
            acc = np.exp(per[0] + lpi[0] - mx)
            for b in range(1, len(Ms)):
                acc += np.exp(per[b] + lpi[b] - mx)
            stack[i] += w[o] * (mx + np.log(acc))
    for i, r in enumerate(regimes):
        logw[i] = math.log(r.prior) + log_no_source(obs, floor=nm["floor"], c=nm["c"],
                                                    b2=nm["b2"], nu=r.nu)
    out = np.empty((m, L))
    (ogs_kernels if backend == "numba" else ogs_reference).mix_regimes(stack, logw, out)
    return out


def exclusion_windows(Ms: list[np.ndarray], pi: np.ndarray, obs: Observations,
                      rate: float, params: OGSParams, backend: str = "numba",
                      k_sigma: float = 3.0, t_s: np.ndarray | None = None) -> np.ndarray:
    """`ogs.exclusion_probability` with the bias marginalised per silent window: P(seen)
    = 1 - prod_o (sum_r pi_r P(window o misses | node r))^(w_o), the weights w_o shared
    within a model.exclusion_time_s block as there (windows' start times t_s (k,))."""
    out = np.zeros(Ms[0].shape[1])
    g, n = np.asarray(obs.g, float), np.asarray(obs.n, float)
    silent = np.flatnonzero(g < k_sigma * params.sensor.noise_floor
                            / np.sqrt(np.maximum(n, 1.0)))
    w = np.asarray(obs.w, float).copy()
    T = float(params.model.exclusion_time_s)
    if t_s is not None and T > 0 and silent.size:
        block = np.floor((np.asarray(t_s, float)[silent] - float(np.min(t_s))) / T)
        _, inv, cnt = np.unique(block, return_inverse=True, return_counts=True)
        w[silent] = w[silent] / cnt[inv]
    one_cfg = dataclasses.replace(params, model=dataclasses.replace(params.model,
                                                                 exclusion_time_s=0.0))
    for o in silent:
        one = Observations(g[o:o + 1], n[o:o + 1], np.ones(1),
                           obs.east[o:o + 1], obs.north[o:o + 1], obs.duration_s[o:o + 1])
        p_miss = sum(pi[b] * (1.0 - exclusion_probability(
            np.ascontiguousarray(M[o:o + 1]), one, rate, one_cfg, backend, k_sigma))
            for b, M in enumerate(Ms))
        out += w[o] * np.log(np.maximum(p_miss, 1e-300))
    return 1.0 - np.exp(out)


def score_windows_reference(Ms: list[np.ndarray], pi: np.ndarray, obs: Observations,
                            levels: np.ndarray, params: OGSParams) -> np.ndarray:
    """`score_windows` by brute force: the likelihood of every assignment of a bias node to
    each window, summed with its prior weight (R^k terms: small cases only), per regime
    and discrepancy scale, unweighed windows (w = 1)."""
    nm = noise_model(params)
    _, intermittent = for_intermittency(obs, params)
    regimes = error_regimes(params, intermittent)
    k, m = Ms[0].shape
    L = len(levels)
    g, n = np.asarray(obs.g, float), np.asarray(obs.n, float)
    total = np.zeros((m, L))
    norm = 0.0
    for r in regimes:
        h0 = log_no_source(obs, floor=nm["floor"], c=nm["c"], b2=nm["b2"], nu=r.nu)
        for sm2 in r.sm2:
            # per window and node: log-likelihood ratio (m, L)
            lr = [[score(np.ascontiguousarray(M[o:o + 1]),
                         Observations(g[o:o + 1], n[o:o + 1], np.ones(1), obs.east[o:o + 1],
                                      obs.north[o:o + 1], obs.duration_s[o:o + 1]),
                         levels, backend="reference",
                         **dict(nm, sm2=float(sm2), miss=r.miss, nu=r.nu))
                   for M in Ms] for o in range(k)]
            lik = np.zeros((m, L))
            for combo in itertools.product(range(len(Ms)), repeat=k):
                lp = sum(math.log(pi[b]) for b in combo)
                lik += np.exp(lp + sum(lr[o][b] for o, b in enumerate(combo)))
            total += r.prior / len(r.sm2) * math.exp(h0) * lik
        norm += r.prior * math.exp(h0)
    return np.log(total / norm)


class MeanderOGS(OneShotGridSearch):
    """OGS with the direction bias marginalised per window (module docstring): itself the
    theta = 0 node's search (what the planner reads), with one `BiasedOGS` per other node
    fed the same readings."""

    def __init__(self, params: OGSParams, t_first_s: float, first_wind_mps: float = 1.0,
                 backend: str = "numba"):
        super().__init__(params, t_first_s, first_wind_mps, backend)
        th, self.bias_w = direction_bias_nodes(params.model.meander_sd_deg,
                                               MEANDER_NODES)
        self.bias_rad = th
        self.centre = int(np.argmin(np.abs(th)))
        self.biased = {i: BiasedOGS(params, t_first_s, first_wind_mps, backend, float(t))
                       for i, t in enumerate(th) if i != self.centre}
        for o in self.biased.values():  # one release prior for every node
            o.min_release_rate, o.levels = self.min_release_rate, self.levels

    def add_readings(self, t_s, east_m, north_m, gas, wind) -> None:
        super().add_readings(t_s, east_m, north_m, gas, wind)
        for o in self.biased.values():
            o.add_readings(t_s, east_m, north_m, gas, wind)

    def node_matrices(self, M0: np.ndarray | None = None) -> list[np.ndarray]:
        """Each node's M (k, m), in node order (the centre's is `matrix()` or M0)."""
        M0 = OneShotGridSearch.matrix(self) if M0 is None else M0
        return [M0 if i == self.centre else self.biased[i].matrix()
                for i in range(len(self.bias_rad))]

    def posterior(self) -> Posterior:
        """OneShotGridSearch.posterior with this likelihood; the exclusion map marginalises
        the bias per window too (`exclusion_windows`)."""
        post = super().posterior()
        if len(self.bias_rad) == 1:
            return post
        obs = self.observations(post.ambient)
        Ms, pi, rate, params, backend = (self.node_matrices(), self.bias_w,
                                      self.min_release_rate, self.params, self.backend)
        t_win = self.window_starts()
        return dataclasses.replace(post, exclusion_fn=lambda: exclusion_windows(
            Ms, pi, obs, rate, params, backend, t_s=t_win))

    def encounter_nodes(self, M: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """The encounter likelihood mixes the bias per window too (`agent.science.encounter`):
        every node's M (the centre's is M) and the nodes' weights."""
        return self.node_matrices(M), self.bias_w

    def score(self, M: np.ndarray, obs: Observations, weigh: bool = True, **kw) -> np.ndarray:
        """The windows' means with the per-window mixture under model.meander_always; else
        the plain likelihood of the theta = 0 node, bit for bit (the meander then enters
        through the hits, `encounter_nodes`, and the exclusion map). Mixed where the
        fluctuation switch fired, the means moved smooth plumes' answers (offline turbulent
        and filament fresh flights 1000-1009: median error 1.8 -> 4.0 m, 3.4 -> 3.8 m)."""
        if len(self.bias_rad) == 1 or not self.params.model.meander_always:
            return super().score(M, obs, weigh, **kw)
        return score_windows(self.node_matrices(M), self.bias_w, obs, self.levels, self.params,
                             self.backend, weigh)
