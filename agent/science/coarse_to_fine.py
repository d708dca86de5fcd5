"""Coarse-to-fine candidates for large sites (offline): score the centres of f x f blocks
of fine candidates on a coarser simulation, then the fine candidates only in the blocks that
hold the coarse posterior (`agent.search.estimate` runs the two passes). Units: m."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from agent.science.ogs import (
    CandidateGrid,
    Posterior,
    credible_mask,
    log_marginal,
    summarise,
)
from agent.science.params import OGSParams

#: Coarse-to-fine (offline, `agent.search.estimate(refine=True)`): the coarse posterior's
#: smallest set of blocks holding this much mass is refined, dilated by REFINE_DILATE blocks.
REFINE_MASS = 0.999
REFINE_DILATE = 2


def refine_factor(params: OGSParams) -> int:
    """Fine candidates per coarse block side for an offline run, 0 for none: with
    model.coarse_to_fine 'auto' and more candidates than model.coarse_to_fine_candidates,
    the smallest integer f whose f x f blocks number at most that many."""
    m = params.model
    sg = CandidateGrid.over(params.east_range, params.north_range, m.candidate_spacing_m)
    n = sg.east.size * sg.north.size
    if m.coarse_to_fine != "auto" or n <= m.coarse_to_fine_candidates:
        return 0
    f = max(2, math.ceil(math.sqrt(n / m.coarse_to_fine_candidates)))
    while math.ceil(sg.east.size / f) * math.ceil(sg.north.size / f) > \
            m.coarse_to_fine_candidates:
        f += 1
    return f


def online_factor(params: OGSParams) -> int:
    """The candidate spacing's multiple in flight: 1 up to model.online_candidates
    candidates, else the smallest integer f whose grid at f x model.candidate_spacing_m has
    at most that many."""
    m = params.model
    (e0, e1), (n0, n1) = params.east_range, params.north_range
    f = 1
    while True:
        sg = CandidateGrid.over((e0, e1), (n0, n1), f * m.candidate_spacing_m)
        if sg.east.size * sg.north.size <= m.online_candidates or \
                min(sg.east.size, sg.north.size) <= 2:
            return f
        f += 1


def online_params(params: OGSParams) -> OGSParams:
    """The parameters the flight's search scores with (`agent.search.Search`, `estimate` without
    `refine`): params itself up to model.online_candidates candidates, else the candidates
    `online_factor` times further apart on the same simulation (a fine simulation read at
    fewer shifts: each candidate's score is exact, the grid is coarser)."""
    import dataclasses

    f = online_factor(params)
    if f == 1:
        return params
    m = params.model
    return dataclasses.replace(params, model=dataclasses.replace(
        m, candidate_spacing_m=m.candidate_spacing_m * f))


def coarse_params(params: OGSParams, factor: int) -> OGSParams:
    """The coarse pass's parameters: simulation cells s = floor(block spacing / cell) times
    larger (at least 1) and a numeric dt s times longer (same Courant number; explicit
    diffusion only gets more stable), so pass 1 costs ~1/s^3 of pass 2's simulation. Its
    plume is smoother than the fine one (a coarser grid diffuses more): a wider coarse
    posterior, so a wider refined region, not a missed one."""
    import dataclasses

    m = params.model
    s = max(1, int(math.floor(factor * m.candidate_spacing_m / m.cell_m + 1e-9)))
    if s == 1:
        return params
    dt = m.dt_s if m.dt_s == "auto" else min(float(m.dt_s) * s, 1.0)
    return dataclasses.replace(params, model=dataclasses.replace(m, cell_m=m.cell_m * s,
                                                              dt_s=dt))


@dataclass(frozen=True)
class Blocks:
    """The fine candidate grid cut into f x f blocks (the last row / column of blocks may be
    narrower): the coarse candidates are the blocks' centroids (local east/north m).
    parent (n_fine,): block index of each fine candidate (flattened row-major, like the grid);
    count (n_blocks,): fine candidates per block; shape: (blocks north, blocks east)."""

    grid: CandidateGrid
    factor: int
    parent: np.ndarray
    east: np.ndarray
    north: np.ndarray
    count: np.ndarray
    shape: tuple[int, int]

    @classmethod
    def of(cls, grid: CandidateGrid, factor: int) -> Blocks:
        f = int(factor)
        nn, ne = grid.shape
        bn, be = -(-nn // f), -(-ne // f)

        def centroids(c, nb):
            lab = np.arange(c.size) // f
            return np.bincount(lab, weights=c, minlength=nb) / np.bincount(lab, minlength=nb)

        ce, cn = centroids(grid.east, be), centroids(grid.north, bn)
        parent = ((np.arange(nn) // f)[:, None] * be + (np.arange(ne) // f)[None, :]).ravel()
        ee, bb = np.meshgrid(ce, cn)
        return cls(grid, f, parent, ee.ravel(), bb.ravel(),
                   np.bincount(parent, minlength=bn * be).astype(float), (bn, be))

    @property
    def spacing_m(self) -> float:
        return self.factor * self.grid.spacing_m

    def region(self, ll_blocks: np.ndarray, mass: float = REFINE_MASS,
               dilate: int = REFINE_DILATE, max_fine: int | None = None
               ) -> tuple[np.ndarray, float, bool]:
        """The blocks to refine, from the coarse log-likelihoods ll_blocks (n_blocks,) (a
        uniform prior over the fine candidates: a block weighs its count): the smallest set
        holding `mass` of the coarse posterior, dilated by `dilate` blocks. Over `max_fine`
        fine candidates, the most probable blocks that fit instead (truncated). Returns
        (mask (n_blocks,) bool, coarse mass inside, truncated)."""
        w = self.count * np.exp(ll_blocks - ll_blocks.max())
        w = w / w.sum()
        core = credible_mask(w, mass).reshape(self.shape)
        d = int(dilate)
        grown = core.copy()
        bn, be = self.shape
        for dn in range(-d, d + 1):
            for de in range(-d, d + 1):
                src = core[max(0, -dn):bn - max(0, dn), max(0, -de):be - max(0, de)]
                grown[max(0, dn):bn - max(0, -dn), max(0, de):be - max(0, -de)] |= src
        mask = grown.ravel()
        truncated = max_fine is not None and self.count[mask].sum() > max_fine
        if truncated:
            order = np.argsort(w)[::-1]
            keep = order[:max(1, int(np.searchsorted(np.cumsum(self.count[order]), max_fine,
                                                     side="right")))]
            mask = np.zeros(w.size, dtype=bool)
            mask[keep] = True
        return mask, float(w[mask].sum()), bool(truncated)


def posterior_refined(blocks: Blocks, refined: np.ndarray, ll_fine: np.ndarray,
                      ll_coarse: np.ndarray, levels: np.ndarray, ambient: float, n: int, *,
                      prior_leak: float = 0.5, detect_p: float = 0.95, min_readings: int = 1,
                      exclusion: Callable[[], np.ndarray] | None = None,
                      n_observations: int = 0,
                      evidence: tuple[np.ndarray, np.ndarray] | None = None,
                      extra: dict | None = None, plume_missed: float = 0.0) -> Posterior:
    """The coarse-to-fine answer on the full fine grid: each fine candidate of the refined
    blocks (flat indices `refined` (r,), scores ll_fine (r, L)) has its own score, every
    other one its block's coarse score ll_coarse (n_blocks, L) held over the block
    (piecewise constant, so the mass outside the refined region stays what the coarse pass
    gave it, and p_leak and the credible regions are over the whole site). The same
    summaries as `posterior_from_scores` with a uniform prior over the fine candidates,
    computed without a (fine candidates x levels) array. p_leak from `evidence` (fine,
    coarse scores shaped like ll_fine, ll_coarse) where given: the unweighed scores of an
    intermittent plume, as in `posterior_from_scores`."""
    grid = blocks.grid

    def over_fine(fine_ja: np.ndarray, coarse_ja: np.ndarray) -> np.ndarray:
        out = log_marginal(coarse_ja)[blocks.parent]
        out[refined] = log_marginal(fine_ja)
        return out

    ll = over_fine(ll_fine, ll_coarse)
    mx = ll.max()
    loglev = np.log(levels)

    def geo(ll_ja):
        joint = np.exp(ll_ja - ll_ja.max(axis=1, keepdims=True))
        return np.exp((joint @ loglev) / joint.sum(axis=1))

    a_geo = geo(ll_coarse)[blocks.parent]
    a_geo[refined] = geo(ll_fine)
    outside = blocks.count.copy()
    np.subtract.at(outside, blocks.parent[refined], 1.0)  # fine candidates not refined
    wa = (np.exp(ll_fine - mx).sum(axis=0)
          + (outside[:, None] * np.exp(ll_coarse - mx)).sum(axis=0))
    return summarise(grid, ll, a_geo, wa / wa.sum(), levels, ambient=ambient, n=n,
                     evidence_ll=None if evidence is None else over_fine(*evidence),
                     prior_leak=prior_leak, plume_missed=plume_missed, detect_p=detect_p,
                     min_readings=min_readings, exclusion=exclusion,
                     n_observations=n_observations, extra=extra)
