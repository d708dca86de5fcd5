"""Plain-numpy reference versions of `ogs_kernels` (same names, signatures, semantics)."""

from __future__ import annotations

import math

import numpy as np


def score_observations(M, z, n, w, levels, floor, rho, c, sm2, nu, miss, b2, ll) -> None:
    """Vectorised `ogs_kernels.score_observations` (same model), ll (E, m, L)."""
    hn = 0.5 * (nu + 1.0)
    s0 = b2 + floor**2 / (n * c**2)
    l0 = (-hn * np.log1p(z * z / (nu * s0)) - 0.5 * np.log(s0))[:, None, None]  # (k, 1, 1)
    raw = M[:, :, None] * levels[None, None, :]  # (k, m, L)
    keep = raw >= 1e-6 * c * (1.0 - miss)
    mu = raw / (1.0 - miss)
    nn = n[:, None, None]
    r = z[:, None, None] - np.arcsinh(mu / c)
    with np.errstate(divide="ignore"):
        lmiss = np.log(miss)
    for e, v in enumerate(np.atleast_1d(sm2)):
        s2 = b2 + (v * nn * mu**2 + floor**2 + rho**2 * mu**2) / (nn * (c**2 + mu**2))
        lh = np.log(1.0 - miss) - hn * np.log1p(r * r / (nu * s2)) - 0.5 * np.log(s2)
        t = np.logaddexp(lh, lmiss + l0) - l0
        ll[e] = (w[:, None, None] * np.where(keep, t, 0.0)).sum(axis=0)


def mix_regimes(ll, logw, out) -> None:
    """Vectorised `ogs_kernels.mix_regimes`."""
    t = ll + logw[:, None, None, None]
    mx = t.max(axis=(0, 1))
    acc = np.exp(t - mx).sum(axis=(0, 1)) / ll.shape[1]
    wmax = logw.max()
    out[:] = mx + np.log(acc) - (wmax + np.log(np.exp(logw - wmax).sum()))


def detect_probability(M, n, w, rate, floor, rho, c, sm2, miss, b2, k_sigma, out) -> None:
    """Vectorised `ogs_kernels.detect_probability`."""
    mu = rate * M / (1.0 - miss)
    nn = n[:, None]
    s2 = b2 + (sm2 * nn * mu**2 + floor**2 + rho**2 * mu**2) / (nn * (c**2 + mu**2))
    zt = np.arcsinh(k_sigma * floor / np.sqrt(n) / c)[:, None]
    x = (np.arcsinh(mu / c) - zt) / np.sqrt(2.0 * s2)
    p_miss = miss + (1.0 - miss) * 0.5 * np.vectorize(math.erfc)(x)
    logs = np.where(M > 0.0, w[:, None] * np.log(np.maximum(p_miss, 1e-300)), 0.0)
    out[:] = 1.0 - np.exp(logs.sum(axis=0))
