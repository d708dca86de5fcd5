"""Numba kernel of the encounter likelihood (`agent.science.encounter`); its plain-numpy
twin is `encounter.encounter_scores_reference` (the tests' oracle)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def encounter_scores(M: np.ndarray, h: np.ndarray, ne: np.ndarray, w: np.ndarray,
                     levels: np.ndarray, hit_level: float, eps: float, miss: float,
                     ll: np.ndarray) -> None:
    """ll (m, L) := sum_o w_o log(miss + (1 - miss) exp(r_ojq)), r the binomial
    log-likelihood ratio against no source of h_o hits in ne_o looks, per-look hit chance
    p = eps + (1 - eps)(1 - exp(-a_q M_oj / hit_level)) against eps. M (k, m), h, ne, w (k,),
    levels (L,) ascending. Windows a candidate's plume does not reach (a M under 1e-9
    hit levels) add 0."""
    k, m = M.shape
    nl = levels.size
    top = levels[nl - 1]
    lmiss = math.log(miss) if miss > 0.0 else -np.inf
    lhit = math.log(1.0 - miss)
    leps = math.log(eps)
    for j in range(m):
        for q in range(nl):
            ll[j, q] = 0.0
    for o in range(k):
        for j in range(m):
            p = M[o, j]
            if p * top < 1e-9 * hit_level:
                continue
            for q in range(nl):
                lam = levels[q] * p / hit_level
                ph = eps + (1.0 - eps) * (-math.expm1(-lam))
                r = h[o] * (math.log(ph) - leps) + (ne[o] - h[o]) * (-lam)
                a = lhit + r
                t = max(a, lmiss) + math.log1p(math.exp(-abs(a - lmiss)))
                ll[j, q] += w[o] * t
