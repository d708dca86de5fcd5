"""Plain-numpy reference versions of `turbulent_kernels` (same names, signatures, semantics,
operation order): the oracle for tests, the baseline for `sim_harness.bench_fluid`."""

from __future__ import annotations

import numpy as np

from agent.science.fluid_reference import bilinear_stencil, lin_solve, set_bnd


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
