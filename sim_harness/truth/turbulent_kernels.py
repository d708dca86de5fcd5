"""Numba kernels of the ground-truth velocity and density steps (Stam 2003): semi-Lagrangian
advection, its BFECC correction and limiter, and the pressure projection.

Same layout as `agent.science.fluid_kernels` (float64 fields of shape (n_north + 2,
n_east + 2) with one ghost ring, boundary conditions by its `set_bnd`), whose shared kernels
(ghost rings, Jacobi solve) these build on. `turbulent_reference` holds numpy versions with
the same signatures and operation order.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from agent.science.fluid_kernels import bilinear_stencil, lin_solve, set_bnd


@njit(cache=True, inline="always")
def _backtrace(i: int, j: int, u: float, v: float, dt_over_h: float, nx: int, ny: int):
    """Back-trace cell (j, i) by (u, v)*dt, clamped to the ghost-cell centres: the lower-left
    stencil cell (i0, j0) and the fractions (s1, t1) toward its east and north neighbours."""
    px = min(max(i - dt_over_h * u, 0.0), nx + 1.0)
    py = min(max(j - dt_over_h * v, 0.0), ny + 1.0)
    i0 = min(int(px), nx)
    j0 = min(int(py), ny)
    return i0, j0, px - i0, py - j0


@njit(cache=True)
def advect(
    b: int, d: np.ndarray, d0: np.ndarray, u: np.ndarray, v: np.ndarray, dt_over_h: float
) -> None:
    """Semi-Lagrangian advection (Stam's `advect`): d := d0 read bilinearly at the back-traced
    point x - u*dt. u, v: east/north velocity (m/s); dt_over_h = dt/cell (s/m). Back-traced
    points are clamped to the ghost-cell centres, so what flows in is the ghost value of d0."""
    ny = d.shape[0] - 2
    nx = d.shape[1] - 2
    for j in range(1, ny + 1):
        for i in range(1, nx + 1):
            i0, j0, s1, t1 = _backtrace(i, j, u[j, i], v[j, i], dt_over_h, nx, ny)
            d[j, i] = bilinear_stencil(d0, i0, j0, s1, t1)
    set_bnd(b, d)


@njit(cache=True)
def advect_limited(
    b: int, d: np.ndarray, d0: np.ndarray, lim: np.ndarray, u: np.ndarray, v: np.ndarray,
    dt_over_h: float,
) -> None:
    """`advect` of d0, each result clamped to [min, max] of `lim` over the same bilinear
    stencil: the (up to) 4 cells around the clamped back-traced point that carry weight
    (2 or 1 when the point is on a cell-centre line, so an axis-aligned flow is limited
    exactly along that axis). With lim = the old field this is the limiter of BFECC /
    MacCormack advection (Selle et al. 2008): no new extrema, d >= 0 if lim >= 0."""
    ny = d.shape[0] - 2
    nx = d.shape[1] - 2
    for j in range(1, ny + 1):
        for i in range(1, nx + 1):
            i0, j0, s1, t1 = _backtrace(i, j, u[j, i], v[j, i], dt_over_h, nx, ny)
            x = bilinear_stencil(d0, i0, j0, s1, t1)
            i1 = i0 + 1 if s1 > 0.0 else i0  # a zero-weight neighbour is not in the stencil
            j1 = j0 + 1 if t1 > 0.0 else j0
            a00 = lim[j0, i0]
            a01 = lim[j0, i1]
            a10 = lim[j1, i0]
            a11 = lim[j1, i1]
            lo = min(min(a00, a01), min(a10, a11))
            hi = max(max(a00, a01), max(a10, a11))
            if x < lo:
                x = lo
            elif x > hi:
                x = hi
            d[j, i] = x
    set_bnd(b, d)


@njit(cache=True)
def advect_bfecc(
    b: int, d: np.ndarray, d0: np.ndarray, u: np.ndarray, v: np.ndarray, dt_over_h: float,
    w1: np.ndarray, w2: np.ndarray,
) -> None:
    """BFECC advection (back and forth error compensation and correction, Dupont & Liu 2003;
    Kim et al. 2005) with the min/max limiter of Selle et al. (2008).

    With A the semi-Lagrangian step of `advect` and A' the same by -u:
      d_bar = A' A d0;  d := A (d0 + (d0 - d_bar)/2), limited to the range of d0 over A's
    stencil (`advect_limited`). (d0 - d_bar)/2 estimates the error of one bilinear step, so
    A's first-order smoothing cancels; the limiter keeps the step monotone where the
    correction would overshoot. w1, w2: work arrays of d's shape (overwritten).
    """
    ny = d.shape[0] - 2
    nx = d.shape[1] - 2
    advect(b, w1, d0, u, v, dt_over_h)
    advect(b, w2, w1, u, v, -dt_over_h)
    for j in range(1, ny + 1):
        for i in range(1, nx + 1):
            w1[j, i] = d0[j, i] + 0.5 * (d0[j, i] - w2[j, i])
    set_bnd(b, w1)
    advect_limited(b, d, w1, d0, u, v, dt_over_h)


@njit(cache=True)
def project(
    u: np.ndarray, v: np.ndarray, p: np.ndarray, div: np.ndarray, tmp: np.ndarray,
    h: float, n_sweeps: int,
) -> None:
    """Stam's `project`: subtract grad p from (u, v) (m/s), Laplacian(p) = div(u, v) solved by
    `n_sweeps` Jacobi sweeps warm-started from p (m^2/s; ghost p = 0: open edges). h: cell (m).
    Central differences on the collocated grid, as in Stam; velocity ghosts set_bnd(1)."""
    ny = u.shape[0] - 2
    nx = u.shape[1] - 2
    for j in range(1, ny + 1):
        for i in range(1, nx + 1):
            div[j, i] = -0.5 * h * (u[j, i + 1] - u[j, i - 1] + v[j + 1, i] - v[j - 1, i])
    set_bnd(0, div)
    set_bnd(0, p)
    lin_solve(0, p, div, 1.0, 4.0, tmp, n_sweeps)
    for j in range(1, ny + 1):
        for i in range(1, nx + 1):
            u[j, i] -= 0.5 * (p[j, i + 1] - p[j, i - 1]) / h
            v[j, i] -= 0.5 * (p[j + 1, i] - p[j - 1, i]) / h
    set_bnd(1, u)
    set_bnd(1, v)
