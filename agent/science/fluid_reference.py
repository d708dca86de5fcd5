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


def add_shifted_grid(x: np.ndarray, fx: float, fy: float, stride: int, n_east: int,
                     n_north: int, box: np.ndarray, weight: float, out: np.ndarray) -> None:
    """`fluid_kernels.add_shifted_grid` by the generic read of every shift."""
    ii, jj = np.meshgrid(np.arange(n_east), np.arange(n_north))
    out += weight * _bilinear(x, fx - stride * ii.ravel(), fy - stride * jj.ravel())


def row_spans(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """lo, hi (ny+2,): first and last nonzero interior column of each padded row (padded
    indices; lo = 1, hi = 0 for an empty row)."""
    nz = x != 0
    nz[:, 0] = nz[:, -1] = False
    nz[0, :] = nz[-1, :] = False
    any_ = nz.any(axis=1)
    lo = np.where(any_, nz.argmax(axis=1), 1).astype(np.int64)
    hi = np.where(any_, x.shape[1] - 1 - nz[:, ::-1].argmax(axis=1), 0).astype(np.int64)
    return lo, hi


def diffuse_explicit_spans(x: np.ndarray, tmp: np.ndarray, a: float, n_sub: int,
                           box: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                           thr: float) -> None:
    """`fluid_kernels.diffuse_explicit_spans` on the whole grid (the box as
    `diffuse_explicit_box` leaves it; the spans those of the nonzero cells)."""
    diffuse_explicit_box(x, tmp, a, n_sub, box, thr)
    lo[:], hi[:] = row_spans(x)


def shift_spans(lo: np.ndarray, hi: np.ndarray, box: np.ndarray, kj: int, ki: int,
                nx: int, ny: int) -> None:
    """Nothing to do: the reference recomputes the spans from the field."""
