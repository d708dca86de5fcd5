"""The encounter likelihood: where a plume is intermittent, hits and misses carry the
information, not a hover's mean (infotaxis is built on encounter rates, Vergassola et al.
2007).

A reading is a *hit* when it is `model.encounter_level` sensor floors above ambient. In a
window of n_o readings over d_o seconds, hits cluster over the seconds the meander takes
to move the plume across the sensor (10 s by default), so the window holds
ne_o = min(n_o, d_o / `model.encounter_time_s`) independent looks, of
which h_o hit: each run of consecutive readings over the level (one filament passing)
counts its share of the looks, len ne_o / n_o, and at least one (`hit_looks`), so a
lone spike of a thin plume is one look that hit, not a quarter of one. Candidate j at
release a makes each look hit with chance
    p_oj = eps + (1 - eps) (1 - exp(-a M_oj / hit_level)),
M_oj the model's mean unit-release prediction (the time-mean plume: the more gas on
average, the more often a filament passes), hit_level the hit threshold in sensor units,
eps = `model.encounter_false_rate` the chance a look hits without the source (noise, an
ambient estimate off). Against no source (p = eps) a window's binomial log ratio is r_oj,
and with a chance miss = `model.encounter_miss` the window missed the plume altogether
(the meander carried it elsewhere for the whole hover), as in the robust model: a silent
hover costs a candidate at most -log(miss). So
    log L_j(a) - log L_0 = sum_o w_o log(miss + (1 - miss) exp(r_oj(a))),
w_o the windows' weights (min(1, duration / 15 s), the concentration model's; 1 with
`model.encounter_weigh_windows` false, where the looks alone count: a leg's sub-second
window is one look, and weighed it was 1/30 of one). The magnitude of a hit is not used:
a model that is off by a factor in the concentration a filament carries (a thin plume far
downwind) is not off in where filaments pass. The release levels are
`OneShotGridSearch.levels`; what they fit is the rate of hits.

With the meander marginalised (`agent.science.meander`, R direction-bias nodes of weights
pi_r, predictions M^r), a window's hits are explained by whichever bias carried the plume
during it: the term is log(miss + (1 - miss) sum_r pi_r exp(r^r_oj(a))).

Which likelihood places the leak (`model.encounter`): this one where the plume came as
*filaments*, its hits in runs shorter than `model.filament_max_s` on average
(`filament_s`: a thin plume's passing spikes, whose window means the concentration model
cannot explain), and the windows' means elsewhere (a plume the measured wind sweeps over a
hover rises and falls over many readings).
"""

from __future__ import annotations

import math

import numpy as np

from agent.science import encounter_kernels


def near_field(east: np.ndarray, north: np.ndarray, cand_east: np.ndarray,
               cand_north: np.ndarray, near_m: float, far_m: float = 0.0) -> np.ndarray:
    """(k, m): (1 - exp(-(d / near_m)^2)) exp(-d / far_m), d the distance (m) from each
    point (east, north (k,)) to each candidate (cand_east, cand_north (m,)); a factor is one
    where its length is 0. The share of a candidate's mean-plume hit chance a look d m from
    it meets: near the source the plume is a thin line that the meander swings, so a hover
    there rarely meets it; far from it the filaments have grown too dilute to read as hits
    (the planner's `filament_reach` is the far factor alone)."""
    e, n = np.atleast_1d(np.asarray(east, float)), np.atleast_1d(np.asarray(north, float))
    d2 = ((e[:, None] - np.asarray(cand_east, float)[None, :]) ** 2
          + (n[:, None] - np.asarray(cand_north, float)[None, :]) ** 2)
    g = -np.expm1(-d2 / near_m**2) if near_m > 0 else np.ones_like(d2)
    if far_m > 0:
        g *= np.exp(-np.sqrt(d2) / far_m)
    return g


def window_hits(ids: np.ndarray, excess: np.ndarray, level: float, k: int) -> np.ndarray:
    """Hits per window (k,): readings of window ids (n,) with excess (n,) over `level`."""
    return np.bincount(np.asarray(ids), weights=(np.asarray(excess, float) > level
                                                 ).astype(float), minlength=k)[:k]


def hit_looks(ids: np.ndarray, excess: np.ndarray, level: float, ne: np.ndarray,
              n: np.ndarray) -> np.ndarray:
    """Looks that hit per window (k,): readings of window ids (n_readings,) in time order
    with excess over `level`; a run of consecutive hits in a window counts
    max(1, len ne_o / n_o) looks, and a window at most ne_o (ne, n: (k,) looks and
    readings per window)."""
    ids = np.asarray(ids)
    hit = np.asarray(excess, float) > level
    k = len(ne)
    if not hit.any():
        return np.zeros(k)
    start = hit.copy()
    start[1:] &= ~(hit[:-1] & (ids[1:] == ids[:-1]))
    run = np.cumsum(start)[hit] - 1  # run index of every hit reading
    length = np.bincount(run).astype(float)
    owner = ids[hit][np.flatnonzero(np.diff(np.append(-1, run)))]  # window of each run
    ne, n = np.asarray(ne, float), np.maximum(np.asarray(n, float), 1.0)
    h = np.bincount(owner, weights=np.maximum(1.0, length * ne[owner] / n[owner]),
                    minlength=k)[:k]
    return np.minimum(h, ne)


def filament_s(ids: np.ndarray, t_s: np.ndarray, excess: np.ndarray, level: float
               ) -> float:
    """How long the plume's hits last, s: the mean duration of the runs of consecutive
    readings over `level` within a window (ids (n,), times t_s (n,) s, time order), each
    run weighted by its length (the run a hit reading is in, on average), a run of L
    readings lasting L median reading intervals. NaN without hits."""
    ids, t = np.asarray(ids), np.asarray(t_s, float)
    hit = np.asarray(excess, float) > level
    if not hit.any():
        return math.nan
    start = hit.copy()
    start[1:] &= ~(hit[:-1] & (ids[1:] == ids[:-1]))
    length = np.bincount(np.cumsum(start)[hit] - 1).astype(float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    return float(np.sum(length**2) / np.sum(length) * dt)


def looks(n: np.ndarray, duration_s: np.ndarray, time_s: float) -> np.ndarray:
    """Independent looks per window (k,): min(n, duration / time_s), at least 1."""
    n = np.asarray(n, float)
    if time_s <= 0:
        return n
    return np.maximum(np.minimum(n, np.asarray(duration_s, float) / time_s), 1.0)


def encounter_scores(M: np.ndarray, h: np.ndarray, ne: np.ndarray, w: np.ndarray,
                     levels: np.ndarray, *, hit_level: float, eps: float, miss: float,
                     backend: str = "numba", nodes: list[np.ndarray] | None = None,
                     node_w: np.ndarray | None = None) -> np.ndarray:
    """Log-likelihood ratios against no source (m, L) (module docstring). M (k, m); h
    (looks that hit, `hit_looks`), ne (looks, `looks`), w (k,); levels (L,) release
    rates, ascending. `nodes` (R of (k, m), M among them) with weights `node_w` (R,): the
    meander's direction-bias nodes, mixed per window."""
    h, ne = np.asarray(h, float), np.asarray(ne, float)
    w = np.asarray(w, float)
    levels = np.asarray(levels, float)
    ll = np.zeros((M.shape[1], len(levels)))
    if M.shape[0] == 0:
        return ll
    f = encounter_kernels.encounter_scores if backend == "numba" else \
        encounter_scores_reference
    args = (float(hit_level), float(eps), float(miss))
    if nodes is None or len(nodes) == 1:
        f(np.ascontiguousarray(M, dtype=float)[None], np.zeros(1), h, ne, w, levels, *args,
          ll)
        return ll
    lpi = np.log(np.asarray(node_w, float))
    part = np.zeros_like(ll)
    for o in range(M.shape[0]):  # one window at a time: R x m, not R x k x m, in memory
        Mo = np.stack([np.asarray(N[o], float) for N in nodes])[:, None, :]
        f(Mo, lpi, h[o:o + 1], ne[o:o + 1], w[o:o + 1], levels, *args, part)
        ll += part
    return ll


def encounter_scores_reference(M, lpi, h, ne, w, levels, hit_level, eps, miss, ll) -> None:
    """Vectorised `encounter_kernels.encounter_scores` (same model and cut-off)."""
    lam = M[:, :, :, None] * levels[None, None, None, :] / hit_level  # (R, k, m, L)
    ph = eps + (1.0 - eps) * -np.expm1(-lam)
    r = (h[None, :, None, None] * (np.log(ph) - np.log(eps))
         + (ne - h)[None, :, None, None] * -lam) + lpi[:, None, None, None]
    mx = r.max(axis=0)
    lse = mx + np.log(np.exp(r - mx).sum(axis=0))
    with np.errstate(divide="ignore"):
        t = np.logaddexp(np.log(miss), np.log(1.0 - miss) + lse)
    keep = (M.max(axis=0) * levels[-1] >= 1e-9 * hit_level)[:, :, None]
    ll[:] = (w[:, None, None] * np.where(keep, t, 0.0)).sum(axis=0)
