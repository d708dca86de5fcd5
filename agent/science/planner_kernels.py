"""Numba kernel of the planner (`agent.science.planner`): the expected information gain.
`planner_reference` is its numpy version (the tests' oracle)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def expected_gains(pred, sigma, hyp, z, prior, out) -> None:
    """Expected entropy reduction (nats) of one observation at each of p points, by the
    same s Monte Carlo draws (hypothesis hyp[s], noise z[s]) at every point.

    pred, sigma (p, h) predicted observation and its noise per hypothesis; prior (h,) sums
    to 1 -> out (p,). Posterior entropy per draw as log Z - sum(e^d d)/Z, d the log
    likelihood shifted to max 0. Hypotheses that predict nothing at a point
    (pred <= 1e-9 sigma) have the same likelihood there to 1e-9: they are summed as one
    group (prior mass P0, sum p log p Q0), so exps are spent on the others only.
    """
    p, h = pred.shape
    logp = np.log(np.maximum(prior, 1e-300))
    h0 = 0.0
    for j in range(h):
        if prior[j] > 0.0:
            h0 -= prior[j] * logp[j]
    base = np.empty(h)
    act = np.empty(h, dtype=np.int64)
    d = np.empty(h)
    for x in range(p):
        na = 0
        p0 = 0.0
        q0 = 0.0
        lp0 = -np.inf
        s0 = 1.0
        for j in range(h):
            if pred[x, j] > 1e-9 * sigma[x, j]:
                act[na] = j
                base[na] = logp[j] - np.log(sigma[x, j])
                na += 1
            else:
                p0 += prior[j]
                q0 += prior[j] * logp[j]
                lp0 = max(lp0, logp[j])
                s0 = sigma[x, j]
        acc = 0.0
        for s in range(hyp.size):
            y = pred[x, hyp[s]] + sigma[x, hyp[s]] * z[s]
            c0 = -0.5 * (y / s0) ** 2 - np.log(s0)  # the group's log likelihood
            lmax = c0 + lp0 if p0 > 0.0 else -np.inf
            for t in range(na):
                j = act[t]
                r = (y - pred[x, j]) / sigma[x, j]
                d[t] = base[t] - 0.5 * r * r
                lmax = max(lmax, d[t])
            e0 = math.exp(c0 - lmax) if p0 > 0.0 else 0.0
            zsum = p0 * e0
            esum = e0 * (q0 + (c0 - lmax) * p0)
            for t in range(na):
                dt = d[t] - lmax
                e = math.exp(dt)
                zsum += e
                esum += e * dt
            acc += math.log(zsum) - esum / zsum
        out[x] = h0 - acc / hyp.size
