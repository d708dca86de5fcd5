"""Numba kernel of the encounter likelihood (`agent.science.encounter`); its plain-numpy
twin is `encounter.encounter_scores_reference` (the tests' oracle)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def encounter_scores(M: np.ndarray, lpi: np.ndarray, h: np.ndarray, ne: np.ndarray,
                     w: np.ndarray, levels: np.ndarray, hit_level: float, eps: float,
                     miss: float, ll: np.ndarray) -> None:
    """ll (m, L) := sum_o w_o log(miss + (1 - miss) sum_r exp(lpi_r + r_rojq)), r the
    binomial log-likelihood ratio against no source of h_o hits in ne_o looks, per-look
    hit chance p = eps + (1 - eps)(1 - exp(-a_q M_roj / hit_level)) against eps. M (R, k,
    m) the R bias nodes' predictions (R = 1: no meander), lpi (R,) their log weights; h,
    ne, w (k,), levels (L,) ascending. Windows no node's plume reaches (a M under 1e-9
    hit levels) add 0."""
    R, k, m = M.shape
    nl = levels.size
    top = levels[nl - 1]
    lmiss = math.log(miss) if miss > 0.0 else -np.inf
    lhit = math.log(1.0 - miss)
    leps = math.log(eps)
    r = np.empty(R)
    for j in range(m):
        for q in range(nl):
            ll[j, q] = 0.0
    for o in range(k):
        for j in range(m):
            p = 0.0
            for b in range(R):
                p = max(p, M[b, o, j])
            if p * top < 1e-9 * hit_level:
                continue
            for q in range(nl):
                mx = -np.inf
                for b in range(R):
                    lam = levels[q] * M[b, o, j] / hit_level
                    ph = eps + (1.0 - eps) * (-math.expm1(-lam))
                    r[b] = lpi[b] + h[o] * (math.log(ph) - leps) + (ne[o] - h[o]) * (-lam)
                    mx = max(mx, r[b])
                acc = 0.0
                for b in range(R):
                    acc += math.exp(r[b] - mx)
                a = lhit + mx + math.log(acc)
                t = max(a, lmiss) + math.log1p(math.exp(-abs(a - lmiss)))
                ll[j, q] += w[o] * t
