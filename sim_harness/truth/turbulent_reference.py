"""Plain-numpy reference versions of `turbulent_kernels` (same names, signatures, semantics,
operation order): the oracle for tests, the baseline for `sim_harness.bench_fluid`. The
truth's own code, sharing none with the agent's `agent.science.fluid_reference`."""

from __future__ import annotations

import math

import numpy as np


def bilinear_stencil(x: np.ndarray, i0, j0, s1, t1):
    """x interpolated between x[j0, i0] and its east, north and north-east neighbours with
    the fractions s1 (east), t1 (north) in [0, 1]. Plain arithmetic: serves scalars, numpy
    fancy indices and, compiled, `turbulent_kernels`."""
    s0 = 1.0 - s1
    t0 = 1.0 - t1
    return t0 * (s0 * x[j0, i0] + s1 * x[j0, i0 + 1]) + t1 * (
        s0 * x[j0 + 1, i0] + s1 * x[j0 + 1, i0 + 1]
    )


def set_bnd(b: int, x: np.ndarray) -> None:
    """Ghost ring: b=0 zero, b=1 the edge cell's value, corners the mean of two neighbours."""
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


def lin_solve(
    b: int, x: np.ndarray, x0: np.ndarray, a: float, c: float, tmp: np.ndarray, n_sweeps: int
) -> None:
    """Jacobi sweeps of c*x - a*(4 neighbours of x) = x0 from x as given."""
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
    """Backward-Euler diffusion x - a*Laplacian5(x) = x0 by Jacobi sweeps from x = x0."""
    x[:, :] = x0
    lin_solve(b, x, x0, a, 1.0 + 4.0 * a, tmp, n_sweeps)


def splat(x: np.ndarray, fx: float, fy: float, amount: float) -> None:
    """Add `amount` at fractional cell position (fx, fy) over its 4 nearest cells."""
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


def sample_points(x: np.ndarray, fx: np.ndarray, fy: np.ndarray, out: np.ndarray) -> None:
    """out[k] := bilinear read of x at (fx[k], fy[k]); 0 outside [-0.5, n - 0.5]."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    inside = (fx >= -0.5) & (fx <= nx - 0.5) & (fy >= -0.5) & (fy <= ny - 0.5)
    px = np.where(inside, fx + 1.0, 1.0)
    py = np.where(inside, fy + 1.0, 1.0)
    i0 = px.astype(np.intp)
    j0 = py.astype(np.intp)
    out[:] = np.where(inside, bilinear_stencil(x, i0, j0, px - i0, py - j0), 0.0)


def _stencil_index(
    d: np.ndarray, u: np.ndarray, v: np.ndarray, dt_over_h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(i0, j0, s1, t1) of the clamped back-traced points, as in `advect`."""
    ny = d.shape[0] - 2
    nx = d.shape[1] - 2
    jj, ii = np.meshgrid(
        np.arange(1, ny + 1, dtype=float), np.arange(1, nx + 1, dtype=float), indexing="ij"
    )
    px = np.minimum(np.maximum(ii - dt_over_h * u[1:-1, 1:-1], 0.0), nx + 1.0)
    py = np.minimum(np.maximum(jj - dt_over_h * v[1:-1, 1:-1], 0.0), ny + 1.0)
    i0 = np.minimum(px.astype(np.intp), nx)
    j0 = np.minimum(py.astype(np.intp), ny)
    return i0, j0, px - i0, py - j0


def advect(
    b: int, d: np.ndarray, d0: np.ndarray, u: np.ndarray, v: np.ndarray, dt_over_h: float
) -> None:
    """Semi-Lagrangian advection: d := d0 read bilinearly at the clamped back-traced point."""
    i0, j0, s1, t1 = _stencil_index(d, u, v, dt_over_h)
    d[1:-1, 1:-1] = bilinear_stencil(d0, i0, j0, s1, t1)
    set_bnd(b, d)


def advect_limited(
    b: int, d: np.ndarray, d0: np.ndarray, lim: np.ndarray, u: np.ndarray, v: np.ndarray,
    dt_over_h: float,
) -> None:
    """`advect` of d0 clamped to [min, max] of lim over the same bilinear stencil,
    zero-weight neighbours excluded (the BFECC limiter)."""
    i0, j0, s1, t1 = _stencil_index(d, u, v, dt_over_h)
    x = bilinear_stencil(d0, i0, j0, s1, t1)
    i1 = np.where(s1 > 0.0, i0 + 1, i0)  # a zero-weight neighbour is not in the stencil
    j1 = np.where(t1 > 0.0, j0 + 1, j0)
    a00 = lim[j0, i0]
    a01 = lim[j0, i1]
    a10 = lim[j1, i0]
    a11 = lim[j1, i1]
    lo = np.minimum(np.minimum(a00, a01), np.minimum(a10, a11))
    hi = np.maximum(np.maximum(a00, a01), np.maximum(a10, a11))
    d[1:-1, 1:-1] = np.minimum(np.maximum(x, lo), hi)
    set_bnd(b, d)


def advect_bfecc(
    b: int, d: np.ndarray, d0: np.ndarray, u: np.ndarray, v: np.ndarray, dt_over_h: float,
    w1: np.ndarray, w2: np.ndarray,
) -> None:
    """BFECC advection with the min/max limiter: d := A(d0 + (d0 - A'A d0)/2), limited."""
    advect(b, w1, d0, u, v, dt_over_h)
    advect(b, w2, w1, u, v, -dt_over_h)
    w1[1:-1, 1:-1] = d0[1:-1, 1:-1] + 0.5 * (d0[1:-1, 1:-1] - w2[1:-1, 1:-1])
    set_bnd(b, w1)
    advect_limited(b, d, w1, d0, u, v, dt_over_h)


def project(
    u: np.ndarray, v: np.ndarray, p: np.ndarray, div: np.ndarray, tmp: np.ndarray,
    h: float, n_sweeps: int,
) -> None:
    """Stam's `project`, Jacobi pressure solve warm-started from p (ghost p = 0)."""
    div[1:-1, 1:-1] = -0.5 * h * (u[1:-1, 2:] - u[1:-1, :-2] + v[2:, 1:-1] - v[:-2, 1:-1])
    set_bnd(0, div)
    set_bnd(0, p)
    lin_solve(0, p, div, 1.0, 4.0, tmp, n_sweeps)
    u[1:-1, 1:-1] -= 0.5 * (p[1:-1, 2:] - p[1:-1, :-2]) / h
    v[1:-1, 1:-1] -= 0.5 * (p[2:, 1:-1] - p[:-2, 1:-1]) / h
    set_bnd(1, u)
    set_bnd(1, v)
