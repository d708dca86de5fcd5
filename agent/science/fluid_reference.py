"""Plain-numpy reference versions of `fluid_kernels` (same names, signatures, semantics).

Vectorised with slicing on the same (ny+2, nx+2) ghost-ring layout and written with the
same operation order, so results match the numba kernels to rounding. Used by the tests
as an oracle and by `sim_harness.bench_fluid` for the speed ratio.
"""

from __future__ import annotations

import math

import numpy as np


def set_bnd(b: int, x: np.ndarray) -> None:
    """Write the ghost ring of `x` (ny+2, nx+2): b=0 zero, b=1 copy of the edge cell."""
    if b == 0:
        x[0, :] = 0.0
        x[-1, :] = 0.0
        x[:, 0] = 0.0
        x[:, -1] = 0.0
        return
    x[0, 1:-1] = x[1, 1:-1]
    x[-1, 1:-1] = x[-2, 1:-1]
    x[1:-1, 0] = x[1:-1, 1]
    x[1:-1, -1] = x[1:-1, -2]
    x[0, 0] = 0.5 * (x[1, 0] + x[0, 1])
    x[0, -1] = 0.5 * (x[1, -1] + x[0, -2])
    x[-1, 0] = 0.5 * (x[-2, 0] + x[-1, 1])
    x[-1, -1] = 0.5 * (x[-2, -1] + x[-1, -2])


def shift_zero(dst: np.ndarray, src: np.ndarray, kj: int, ki: int) -> None:
    """dst cell (j, i) := src cell (j - kj, i - ki), or 0 when that is off the grid."""
    ny = dst.shape[0] - 2
    nx = dst.shape[1] - 2
    dst[:, :] = 0.0
    if abs(kj) >= ny or abs(ki) >= nx:
        return
    d_j = slice(1 + max(kj, 0), 1 + ny + min(kj, 0))
    s_j = slice(1 + max(-kj, 0), 1 + ny + min(-kj, 0))
    d_i = slice(1 + max(ki, 0), 1 + nx + min(ki, 0))
    s_i = slice(1 + max(-ki, 0), 1 + nx + min(-ki, 0))
    dst[d_j, d_i] = src[s_j, s_i]


def splat(x: np.ndarray, fx: float, fy: float, amount: float) -> None:
    """Add `amount` at fractional cell position (fx, fy), split bilinearly over 4 cells."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    px = fx + 1.0
    py = fy + 1.0
    i0 = int(math.floor(px))
    j0 = int(math.floor(py))
    s1 = px - i0
    t1 = py - j0
    for dj, wj in ((0, 1.0 - t1), (1, t1)):
        for di, wi in ((0, 1.0 - s1), (1, s1)):
            j = j0 + dj
            i = i0 + di
            if 1 <= j <= ny and 1 <= i <= nx:
                x[j, i] += amount * wj * wi


def bilinear_stencil(x: np.ndarray, i0, j0, s1, t1):
    """The bilinear formula, once for every kernel: x interpolated between x[j0, i0] and its
    east, north and north-east neighbours with the fractions s1 (east) and t1 (north) in
    [0, 1]. Plain arithmetic, so the same function serves scalars, numpy arrays (fancy
    indices) and, compiled, the numba kernels (`fluid_kernels.bilinear_stencil`)."""
    s0 = 1.0 - s1
    t0 = 1.0 - t1
    return t0 * (s0 * x[j0, i0] + s1 * x[j0, i0 + 1]) + t1 * (
        s0 * x[j0 + 1, i0] + s1 * x[j0 + 1, i0 + 1]
    )


def _bilinear(x: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    """Bilinear read at fractional cell positions (any shape); 0 outside [-0.5, n-0.5]^2."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    inside = (fx >= -0.5) & (fx <= nx - 0.5) & (fy >= -0.5) & (fy <= ny - 0.5)
    px = np.where(inside, fx + 1.0, 1.0)
    py = np.where(inside, fy + 1.0, 1.0)
    i0 = px.astype(np.intp)
    j0 = py.astype(np.intp)
    return np.where(inside, bilinear_stencil(x, i0, j0, px - i0, py - j0), 0.0)


def sample_points(x: np.ndarray, fx: np.ndarray, fy: np.ndarray, out: np.ndarray) -> None:
    """out[k] := bilinear read of x at (fx[k], fy[k]); all 1-D of equal length."""
    out[:] = _bilinear(x, fx, fy)


def sample_shifted(
    x: np.ndarray, fx: np.ndarray, fy: np.ndarray, sx: np.ndarray, sy: np.ndarray,
    out: np.ndarray,
) -> None:
    """out[k, m] := bilinear read of x at (fx[k] - sx[m], fy[k] - sy[m]) (cell units)."""
    out[:, :] = _bilinear(x, fx[:, None] - sx[None, :], fy[:, None] - sy[None, :])


def sample_shifted_serial(x, fx, fy, sx, sy, out) -> None:
    """Same as `sample_shifted` (numpy has no threads to avoid)."""
    sample_shifted(x, fx, fy, sx, sy, out)


def score_candidates(M, g, w, floor, rho, eps, a_max, ll, a) -> None:
    """OGS likelihood of every candidate, vectorised (see fluid_kernels.score_candidates)."""
    s2 = floor**2 + (rho * np.maximum(g, 0.0)) ** 2
    ws = (w / s2)[:, None]
    num = (ws * g[:, None] * M).sum(axis=0)
    den = (ws * M * M).sum(axis=0)
    aj = np.where(den > 0, np.maximum(num, 0.0) / np.where(den > 0, den, 1.0), 0.0)
    aj = np.minimum(aj, a_max)
    pred = M * aj[None, :]
    var = floor**2 + (rho**2 + eps**2) * pred * pred
    ll[:] = -0.5 * (w[:, None] * ((g[:, None] - pred) ** 2 / var + np.log(var))).sum(axis=0)
    a[:] = aj


def score_observations(M, z, n, w, levels, floor, rho, c, sm2, nu, miss, b2, ll) -> None:
    """Vectorised `fluid_kernels.score_observations` (same model), ll (E, m, L)."""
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


def detect_probability(M, n, w, rate, floor, rho, c, sm2, miss, b2, k_sigma, out) -> None:
    """Vectorised `fluid_kernels.detect_probability`."""
    mu = rate * M / (1.0 - miss)
    nn = n[:, None]
    s2 = b2 + (sm2 * nn * mu**2 + floor**2 + rho**2 * mu**2) / (nn * (c**2 + mu**2))
    zt = np.arcsinh(k_sigma * floor / np.sqrt(n) / c)[:, None]
    x = (np.arcsinh(mu / c) - zt) / np.sqrt(2.0 * s2)
    p_miss = miss + (1.0 - miss) * 0.5 * np.vectorize(math.erfc)(x)
    logs = np.where(M > 0.0, w[:, None] * np.log(np.maximum(p_miss, 1e-300)), 0.0)
    out[:] = 1.0 - np.exp(logs.sum(axis=0))


def expected_gains(pred, sigma, hyp, z, prior, out) -> None:
    """Expected entropy reduction per point, vectorised over draws and hypotheses, every
    hypothesis on its own (see fluid_kernels.expected_gains)."""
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


def lin_solve(
    b: int, x: np.ndarray, x0: np.ndarray, a: float, c: float, tmp: np.ndarray, n_sweeps: int
) -> None:
    """Jacobi sweeps for c*x - a*(sum of the 4 neighbours of x) = x0, starting from x."""
    src, dst = x, tmp
    for _ in range(n_sweeps):
        dst[1:-1, 1:-1] = (
            x0[1:-1, 1:-1]
            + a * (src[:-2, 1:-1] + src[2:, 1:-1] + src[1:-1, :-2] + src[1:-1, 2:])
        ) / c
        set_bnd(b, dst)
        src, dst = dst, src
    if n_sweeps % 2 == 1:
        x[:, :] = tmp


def diffuse(
    b: int, x: np.ndarray, x0: np.ndarray, a: float, tmp: np.ndarray, n_sweeps: int
) -> None:
    """Implicit diffusion x - a*Laplacian5(x) = x0 by Jacobi sweeps from x = x0."""
    x[:, :] = x0
    lin_solve(b, x, x0, a, 1.0 + 4.0 * a, tmp, n_sweeps)


def diffuse_explicit(x: np.ndarray, tmp: np.ndarray, a: float, n_sub: int) -> None:
    """Explicit separable diffusion in place: n_sub passes of [a, 1-2a, a] east, then north."""
    c = 1.0 - 2.0 * a
    set_bnd(0, x)
    set_bnd(0, tmp)
    for _ in range(n_sub):
        tmp[1:-1, 1:-1] = c * x[1:-1, 1:-1] + a * (x[1:-1, :-2] + x[1:-1, 2:])
        x[1:-1, 1:-1] = c * tmp[1:-1, 1:-1] + a * (tmp[:-2, 1:-1] + tmp[2:, 1:-1])


def nonzero_box(x: np.ndarray) -> np.ndarray:
    """[j0, j1, i0, i1] of the nonzero interior cells of a padded field ([1, 0, 1, 0] if
    none), padded-array indices, inclusive."""
    jj, ii = np.nonzero(x[1:-1, 1:-1])
    if not len(jj):
        return np.array([1, 0, 1, 0], dtype=np.int64)
    return np.array([jj.min() + 1, jj.max() + 1, ii.min() + 1, ii.max() + 1], dtype=np.int64)


def shift_box(x: np.ndarray, kj: int, ki: int, box: np.ndarray) -> None:
    """`fluid_kernels.shift_box` on the whole grid: shift in place, box = moved and clipped."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    src = x.copy()
    shift_zero(x, src, kj, ki)
    j0, j1, i0, i1 = (int(v) for v in box)
    if j0 > j1 or i0 > i1:
        return
    nb = [max(j0 + kj, 1), min(j1 + kj, ny), max(i0 + ki, 1), min(i1 + ki, nx)]
    box[:] = nb if nb[0] <= nb[1] and nb[2] <= nb[3] else [1, 0, 1, 0]


def diffuse_explicit_box(x: np.ndarray, tmp: np.ndarray, a: float, n_sub: int,
                         box: np.ndarray, thr: float) -> None:
    """`fluid_kernels.diffuse_explicit_box` on the whole grid: diffuse, drop |x| < thr."""
    if box[0] > box[1] or box[2] > box[3]:
        return
    diffuse_explicit(x, tmp, a, n_sub)
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    if thr > 0.0:
        inner = x[1:-1, 1:-1]
        inner[np.abs(inner) < thr] = 0.0
        box[:] = nonzero_box(x)
    else:
        box[:] = [max(box[0] - n_sub, 1), min(box[1] + n_sub, ny),
                  max(box[2] - n_sub, 1), min(box[3] + n_sub, nx)]
