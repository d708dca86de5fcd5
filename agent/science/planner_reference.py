"""Plain-numpy reference version of `planner_kernels.expected_gains`."""

from __future__ import annotations

import numpy as np


def expected_gains(pred, sigma, hyp, z, prior, out) -> None:
    """Expected entropy reduction per point, vectorised over draws and hypotheses, every
    hypothesis on its own (see planner_kernels.expected_gains)."""
    logp = np.log(np.maximum(prior, 1e-300))
    pos = prior > 0
    h0 = -float((prior[pos] * logp[pos]).sum())
    for x in range(pred.shape[0]):
        y = pred[x, hyp] + sigma[x, hyp] * z  # (s,)
        r = (y[:, None] - pred[x][None, :]) / sigma[x][None, :]
        ll = logp[None, :] - 0.5 * r * r - np.log(sigma[x])[None, :]
        ll -= ll.max(axis=1, keepdims=True)
        post = np.exp(ll)
        post /= post.sum(axis=1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            hpost = -np.where(post > 0, post * np.log(post), 0.0).sum(axis=1)
        out[x] = h0 - hpost.mean()
