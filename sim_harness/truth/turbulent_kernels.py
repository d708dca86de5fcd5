"""Numba kernels of the ground-truth velocity and density steps (Stam 2003): ghost rings,
the Jacobi solve and implicit diffusion, the source's bilinear splat and the bilinear read,
semi-Lagrangian advection, its BFECC correction and limiter, and the pressure projection.

The truth's own code: it shares none with the agent's model (`agent.science.fluid_kernels`),
so a bug in one cannot cancel in a test of the other. Layout: float64 fields of shape
(n_north + 2, n_east + 2), one ghost ring, [j_north, i_east]. `turbulent_reference` holds
numpy versions with the same signatures and operation order.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import turbulent_reference

#: `turbulent_reference.bilinear_stencil` compiled: the truth's one bilinear formula
bilinear_stencil = njit(cache=True, inline="always")(turbulent_reference.bilinear_stencil)


@njit(cache=True)
def set_bnd(b: int, x: np.ndarray) -> None:
    """Ghost ring of `x` (ny+2, nx+2): b=0 zero (clean air outside), b=1 the edge cell's
    value (open: zero normal gradient), the corners the mean of their two neighbours."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    if b == 0:
        for i in range(nx + 2):
            x[0, i] = 0.0
            x[ny + 1, i] = 0.0
        for j in range(ny + 2):
            x[j, 0] = 0.0
            x[j, nx + 1] = 0.0
        return
    for i in range(1, nx + 1):
        x[0, i] = x[1, i]
        x[ny + 1, i] = x[ny, i]
    for j in range(1, ny + 1):
        x[j, 0] = x[j, 1]
        x[j, nx + 1] = x[j, nx]
    x[0, 0] = 0.5 * (x[1, 0] + x[0, 1])
    x[0, nx + 1] = 0.5 * (x[1, nx + 1] + x[0, nx])
    x[ny + 1, 0] = 0.5 * (x[ny, 0] + x[ny + 1, 1])
    x[ny + 1, nx + 1] = 0.5 * (x[ny, nx + 1] + x[ny + 1, nx])


@njit(cache=True)
def lin_solve(
    b: int, x: np.ndarray, x0: np.ndarray, a: float, c: float, tmp: np.ndarray, n_sweeps: int
) -> None:
    """`n_sweeps` Jacobi sweeps of c*x - a*(4 neighbours of x) = x0 from x as given; `tmp`
    a work array of x's shape; the ghost ring set_bnd(b) after every sweep."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    src = x
    dst = tmp
    for _ in range(n_sweeps):
        for j in range(1, ny + 1):
            for i in range(1, nx + 1):
                dst[j, i] = (
                    x0[j, i] + a * (src[j - 1, i] + src[j + 1, i] + src[j, i - 1] + src[j, i + 1])
                ) / c
        set_bnd(b, dst)
        src, dst = dst, src
    if n_sweeps % 2 == 1:
        x[:, :] = tmp


@njit(cache=True)
def diffuse(
    b: int, x: np.ndarray, x0: np.ndarray, a: float, tmp: np.ndarray, n_sweeps: int
) -> None:
    """Backward-Euler diffusion x - a*Laplacian5(x) = x0 (a = D dt / cell^2) by Jacobi
    sweeps from x = x0."""
    x[:, :] = x0
    lin_solve(b, x, x0, a, 1.0 + 4.0 * a, tmp, n_sweeps)


@njit(cache=True)
def splat(x: np.ndarray, fx: float, fy: float, amount: float) -> None:
    """Add `amount` at the fractional cell position (fx, fy) (cell (j, i)'s centre at
    (i, j)) over its 4 nearest cells, bilinear weights; what falls off the grid is lost."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    px = fx + 1.0
    py = fy + 1.0
    i0 = int(math.floor(px))
    j0 = int(math.floor(py))
    s1 = px - i0
    t1 = py - j0
    for dj in range(2):
        wj = t1 if dj == 1 else 1.0 - t1
        j = j0 + dj
        for di in range(2):
            wi = s1 if di == 1 else 1.0 - s1
            i = i0 + di
            if 1 <= j <= ny and 1 <= i <= nx:
                x[j, i] += amount * wj * wi


@njit(cache=True)
def sample_points(x: np.ndarray, fx: np.ndarray, fy: np.ndarray, out: np.ndarray) -> None:
    """out[k] := x read bilinearly at (fx[k], fy[k]) (cell units); 0 outside
    [-0.5, n - 0.5] (between the last centre and the edge it reads toward the ghost ring)."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    for k in range(fx.shape[0]):
        f, g = fx[k], fy[k]
        if not (f >= -0.5 and f <= nx - 0.5 and g >= -0.5 and g <= ny - 0.5):
            out[k] = 0.0
            continue
        px = f + 1.0
        py = g + 1.0
        i0 = int(px)  # px >= 0.5: int() is floor
        j0 = int(py)
        out[k] = bilinear_stencil(x, i0, j0, px - i0, py - j0)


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
