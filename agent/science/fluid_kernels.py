"""Numba kernels of the stable-fluids solver (Stam 2003), in Stam's own layout.

Every field is a float64 array of shape (n_north + 2, n_east + 2): the grid's cells
plus one ring of ghost cells, indexed [j, i] with cell (j, i) of the grid at [j + 1, i + 1].
Ghost cells carry the boundary condition, written by `set_bnd`:
  b = 0: Dirichlet zero (gas concentration, pressure): outside the domain is clean air.
  b = 1: zero-gradient copy of the edge cell (velocity perturbation): an open edge.
Fractional positions (fx, fy) passed to `splat` / `sample_*` are in grid-cell index
units (cell (j, i) centre at fx = i, fy = j; the domain spans [-0.5, n - 0.5]).

`fluid_reference` holds numpy versions of the same kernels, with the same signatures and
the same arithmetic (Jacobi sweeps, same operation order), so both agree to rounding.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from agent.science import fluid_reference


@njit(cache=True)
def set_bnd(b: int, x: np.ndarray) -> None:
    """Write the ghost ring of `x` (ny+2, nx+2): b=0 zero, b=1 copy of the edge cell."""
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
def shift_zero(dst: np.ndarray, src: np.ndarray, kj: int, ki: int) -> None:
    """dst cell (j, i) := src cell (j - kj, i - ki), or 0 when that is off the grid.

    Moves the content by (+kj, +ki) cells, exactly; gas shifted off the grid is lost and
    clean air flows in. The ghost ring of `dst` is set to zero.
    """
    ny = dst.shape[0] - 2
    nx = dst.shape[1] - 2
    for j in range(1, ny + 1):
        js = j - kj
        for i in range(1, nx + 1):
            i_s = i - ki
            if 1 <= js <= ny and 1 <= i_s <= nx:
                dst[j, i] = src[js, i_s]
            else:
                dst[j, i] = 0.0
    set_bnd(0, dst)


@njit(cache=True)
def splat(x: np.ndarray, fx: float, fy: float, amount: float) -> None:
    """Add `amount` at fractional cell position (fx, fy), split bilinearly over the 4 nearest
    cell centres (weights sum to 1); the parts that fall outside the grid are dropped."""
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


#: `fluid_reference.bilinear_stencil` compiled: the one bilinear formula of every kernel
bilinear_stencil = njit(cache=True, inline="always")(fluid_reference.bilinear_stencil)


@njit(cache=True, inline="always")
def _bilinear(x: np.ndarray, fx: float, fy: float) -> float:
    """Bilinear read at fractional cell position (fx, fy); 0 outside [-0.5, n-0.5]^2.
    Between the edge and the last cell centre it interpolates towards the ghost ring."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    if not (fx >= -0.5 and fx <= nx - 0.5 and fy >= -0.5 and fy <= ny - 0.5):
        return 0.0
    px = fx + 1.0
    py = fy + 1.0
    i0 = int(px)  # px >= 0.5, so int() is floor
    j0 = int(py)
    return bilinear_stencil(x, i0, j0, px - i0, py - j0)


@njit(cache=True)
def sample_points(x: np.ndarray, fx: np.ndarray, fy: np.ndarray, out: np.ndarray) -> None:
    """out[k] := bilinear read of x at (fx[k], fy[k]); all 1-D of equal length."""
    for k in range(fx.shape[0]):
        out[k] = _bilinear(x, fx[k], fy[k])


@njit(cache=True, parallel=True)
def sample_shifted(
    x: np.ndarray, fx: np.ndarray, fy: np.ndarray, sx: np.ndarray, sy: np.ndarray,
    out: np.ndarray,
) -> None:
    """out[k, m] := bilinear read of x at (fx[k] - sx[m], fy[k] - sy[m]).

    fx, fy: (K,) points, sx, sy: (M,) shifts, all in cell units; out: (K, M). Parallel over k.
    """
    for k in prange(fx.shape[0]):
        for m in range(sx.shape[0]):
            out[k, m] = _bilinear(x, fx[k] - sx[m], fy[k] - sy[m])


@njit(cache=True)
def sample_shifted_serial(
    x: np.ndarray, fx: np.ndarray, fy: np.ndarray, sx: np.ndarray, sy: np.ndarray,
    out: np.ndarray,
) -> None:
    """`sample_shifted` without threads: for a few points (one hover reading at a time) the
    thread start-up costs more than the reads."""
    for k in range(fx.shape[0]):
        for m in range(sx.shape[0]):
            out[k, m] = _bilinear(x, fx[k] - sx[m], fy[k] - sy[m])


@njit(cache=True)
def lin_solve(
    b: int, x: np.ndarray, x0: np.ndarray, a: float, c: float, tmp: np.ndarray, n_sweeps: int
) -> None:
    """Jacobi sweeps for c*x - a*(sum of the 4 neighbours of x) = x0, starting from x as given.

    `tmp` is a work array of x's shape; ghost rings are written with set_bnd(b) each sweep.
    """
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
    """Implicit (backward Euler) diffusion x - a*Laplacian5(x) = x0, a = D*dt/cell^2 (-),
    by `n_sweeps` Jacobi sweeps from x = x0 (see `fluid.diffusion_sweeps` for the count)."""
    x[:, :] = x0
    lin_solve(b, x, x0, a, 1.0 + 4.0 * a, tmp, n_sweeps)


@njit(cache=True)
def diffuse_explicit(x: np.ndarray, tmp: np.ndarray, a: float, n_sub: int) -> None:
    """Explicit diffusion in place: `n_sub` times the 3-tap kernel [a, 1-2a, a] along east,
    then along north, a = D*dt/(n_sub*cell^2) <= 1/4 (-). Each pass adds exactly 2a cell^2
    of variance per axis and keeps mass and centroid; clean air outside (b = 0 ghosts)."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    c = 1.0 - 2.0 * a
    set_bnd(0, x)
    set_bnd(0, tmp)
    for _ in range(n_sub):
        for j in range(1, ny + 1):
            for i in range(1, nx + 1):
                tmp[j, i] = c * x[j, i] + a * (x[j, i - 1] + x[j, i + 1])
        for j in range(1, ny + 1):
            for i in range(1, nx + 1):
                x[j, i] = c * tmp[j, i] + a * (tmp[j - 1, i] + tmp[j + 1, i])


@njit(cache=True)
def shift_box(x: np.ndarray, kj: int, ki: int, box: np.ndarray) -> None:
    """`shift_zero` in place for a field that is zero outside `box` = [j0, j1, i0, i1]
    (padded-array indices of the interior, inclusive; empty when j0 > j1): the box's content
    moves by (+kj, +ki) cells, what leaves the grid is lost, the vacated cells are zeroed
    and `box` becomes the moved box clipped to the grid. Costs the box, not the grid."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    j0, j1, i0, i1 = box[0], box[1], box[2], box[3]
    if j0 > j1 or i0 > i1:
        return
    nj0 = max(j0 + kj, 1)
    nj1 = min(j1 + kj, ny)
    ni0 = max(i0 + ki, 1)
    ni1 = min(i1 + ki, nx)
    if nj0 <= nj1 and ni0 <= ni1:
        # destination order that reads every source cell before it is overwritten
        m = ni1 - ni0 + 1
        for jj in range(nj1 - nj0 + 1):
            j = nj1 - jj if kj > 0 else nj0 + jj
            dst = x[j, ni0:ni1 + 1]
            src = x[j - kj, ni0 - ki:ni1 - ki + 1]
            if kj != 0:
                dst[:] = src
            elif ki > 0:
                for k in range(m - 1, -1, -1):
                    dst[k] = src[k]
            else:
                for k in range(m):
                    dst[k] = src[k]
    for j in range(j0, j1 + 1):  # zero what the moved box no longer covers
        if nj0 <= j <= nj1 and ni0 <= ni1:
            x[j, i0:min(ni0, i1 + 1)] = 0.0
            x[j, max(ni1 + 1, i0):i1 + 1] = 0.0
        else:
            x[j, i0:i1 + 1] = 0.0
    if nj0 <= nj1 and ni0 <= ni1:
        box[0], box[1], box[2], box[3] = nj0, nj1, ni0, ni1
    else:
        box[0], box[1], box[2], box[3] = 1, 0, 1, 0


@njit(cache=True)
def _pass_box(x: np.ndarray, tmp: np.ndarray, c: float, a: float, ja: int, jb: int,
              ia: int, ib: int, ta: int, tb: int) -> None:
    """One explicit pass east (tmp rows ta..tb) then north (x rows ja..jb), columns ia..ib.
    Unsigned indices: numba then drops its negative-index check and the loops vectorise
    (signed ones ran 2-3x slower than the whole-grid kernel)."""
    one = np.uint64(1)
    m = np.uint64(ib - ia + 1)
    i_a = np.uint64(ia)
    for j in range(ta, tb + 1):
        xr = x[j]
        tr = tmp[j]
        for k in range(m):
            i = i_a + k
            tr[i] = c * xr[i] + a * (xr[i - one] + xr[i + one])
    for j in range(ja, jb + 1):
        xr = x[j]
        t_m = tmp[j - 1]
        t_0 = tmp[j]
        t_p = tmp[j + 1]
        for k in range(m):
            i = i_a + k
            xr[i] = c * t_0[i] + a * (t_m[i] + t_p[i])


@njit(cache=True)
def _trim_box(x: np.ndarray, thr: float, box: np.ndarray) -> None:
    """Set |x| < thr to 0 inside box; box := the bounding box of what is left."""
    one = np.uint64(1)
    j0, j1, i0, i1 = box[0], box[1], box[2], box[3]
    m = np.uint64(i1 - i0 + 1)
    i_a = np.uint64(i0)
    bj0, bj1, bi0, bi1 = j1 + 1, j0 - 1, i1 + 1, i0 - 1
    for j in range(j0, j1 + 1):
        xr = x[j]
        for k in range(m):
            i = i_a + k
            v = xr[i]
            xr[i] = v if abs(v) >= thr else 0.0
        first = -1
        for k in range(m):
            if xr[i_a + k] != 0.0:
                first = i0 + k
                break
        if first < 0:
            continue
        last = first
        for k in range(m):
            if xr[i_a + (m - one - k)] != 0.0:
                last = i1 - k
                break
        bj0 = min(bj0, j)
        bj1 = max(bj1, j)
        bi0 = min(bi0, first)
        bi1 = max(bi1, last)
    if bj0 > bj1:
        box[0], box[1], box[2], box[3] = 1, 0, 1, 0
    else:
        box[0], box[1], box[2], box[3] = bj0, bj1, bi0, bi1


@njit(cache=True)
def diffuse_explicit_box(x: np.ndarray, tmp: np.ndarray, a: float, n_sub: int,
                         box: np.ndarray, thr: float) -> None:
    """`diffuse_explicit` for a field that is zero outside `box` (see `shift_box`): each
    pass reaches one cell further, so only the box grown by a cell per pass is computed
    (the same arithmetic, so the same values). Then, if thr > 0, cells with |x| < thr are
    set to 0 and `box` shrinks to the cells left (the plume's footprint)."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    c = 1.0 - 2.0 * a
    set_bnd(0, x)
    set_bnd(0, tmp)
    j0, j1, i0, i1 = box[0], box[1], box[2], box[3]
    if j0 > j1 or i0 > i1:
        return
    for _ in range(n_sub):
        i0 = max(i0 - 1, 1)
        i1 = min(i1 + 1, nx)
        # tmp rows j0-2..j1+2: the north pass reads one row beyond its own rows
        ta, tb = max(j0 - 2, 1), min(j1 + 2, ny)
        j0 = max(j0 - 1, 1)
        j1 = min(j1 + 1, ny)
        _pass_box(x, tmp, c, a, j0, j1, i0, i1, ta, tb)
    box[0], box[1], box[2], box[3] = j0, j1, i0, i1
    if thr > 0.0:
        _trim_box(x, thr, box)


@njit(cache=True)
def add_shifted_grid(x: np.ndarray, fx: float, fy: float, stride: int, n_east: int,
                     n_north: int, box: np.ndarray, weight: float, out: np.ndarray) -> None:
    """out[jj * n_east + ii] += weight * bilinear read of x at (fx - ii*stride,
    fy - jj*stride): `sample_shifted` for shifts on a regular grid of `stride` cells
    (fx, fy: the point minus the first shift, cell units). x is zero outside `box` (see
    `shift_box`), so only the shifts whose 2 x 2 stencil meets the box are read: the cost
    follows the plume, not the grid. The stencil's fractions are the same for every shift."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    j0, j1, i0, i1 = box[0], box[1], box[2], box[3]
    if j0 > j1 or i0 > i1:
        return
    px = fx + 1.0
    py = fy + 1.0
    ib = math.floor(px)
    jb = math.floor(py)
    s1 = px - ib
    t1 = py - jb
    # padded stencil columns ib - ii*stride and +1 meet [i0, i1]
    ii_lo = max(0, -((i1 - ib) // stride))
    ii_hi = min(n_east - 1, (ib + 1 - i0) // stride)
    jj_lo = max(0, -((j1 - jb) // stride))
    jj_hi = min(n_north - 1, (jb + 1 - j0) // stride)
    for jj in range(jj_lo, jj_hi + 1):
        j = jb - jj * stride
        pyc = py - jj * stride
        if not (pyc >= 0.5 and pyc <= ny + 0.5):
            continue
        row = jj * n_east
        for ii in range(ii_lo, ii_hi + 1):
            pxc = px - ii * stride
            if pxc >= 0.5 and pxc <= nx + 0.5:
                i = ib - ii * stride
                out[row + ii] += weight * bilinear_stencil(x, i, j, s1, t1)


@njit(cache=True)
def _row_pass(dst: np.ndarray, src: np.ndarray, c: float, a: float, i0: int, i1: int) -> None:
    """dst[i] = c src[i] + a (src[i-1] + src[i+1]) for i0 <= i <= i1 (unsigned indices, see
    `_pass_box`)."""
    if i1 < i0:
        return
    one = np.uint64(1)
    i_a = np.uint64(i0)
    for k in range(np.uint64(i1 - i0 + 1)):
        i = i_a + k
        dst[i] = c * src[i] + a * (src[i - one] + src[i + one])


@njit(cache=True)
def _col_pass(dst: np.ndarray, t_m: np.ndarray, t_0: np.ndarray, t_p: np.ndarray, c: float,
              a: float, i0: int, i1: int) -> None:
    """dst[i] = c t_0[i] + a (t_m[i] + t_p[i]) for i0 <= i <= i1."""
    if i1 < i0:
        return
    i_a = np.uint64(i0)
    for k in range(np.uint64(i1 - i0 + 1)):
        i = i_a + k
        dst[i] = c * t_0[i] + a * (t_m[i] + t_p[i])


@njit(cache=True)
def _hull3(lo: np.ndarray, hi: np.ndarray, j: int, r0: int, r1: int) -> tuple[int, int]:
    """Hull of the spans of rows j-1, j, j+1 that lie in [r0, r1] ((1, 0) if all empty)."""
    L = 1 << 62
    H = -1
    for r in range(max(j - 1, r0), min(j + 1, r1) + 1):
        if lo[r] <= hi[r]:
            L = min(L, lo[r])
            H = max(H, hi[r])
    if H < 0:
        return 1, 0
    return L, H


@njit(cache=True)
def diffuse_explicit_spans(x: np.ndarray, tmp: np.ndarray, a: float, n_sub: int,
                           box: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                           thr: float) -> None:
    """`diffuse_explicit_box` on row spans: x is zero outside [lo[j], hi[j]] on row j
    (padded indices, empty when lo > hi; rows outside box[0]..box[1] empty) and `box` is
    the spans' hull. Each pass computes, row by row, only the cells the spans can reach
    (a plume at an angle to the grid fills a band, not its bounding box): the same
    arithmetic on the same cells, so the same values as the box kernel. Then, if thr > 0,
    |x| < thr is set to 0 and the spans (and box) shrink to the cells left."""
    ny = x.shape[0] - 2
    nx = x.shape[1] - 2
    c = 1.0 - 2.0 * a
    set_bnd(0, x)
    set_bnd(0, tmp)
    j0, j1 = box[0], box[1]
    if j0 > j1 or box[2] > box[3]:
        return
    nlo = np.empty_like(lo)
    nhi = np.empty_like(hi)
    for _ in range(n_sub):
        for j in range(j0, j1 + 1):  # the east pass reaches a cell further
            if lo[j] <= hi[j]:
                lo[j] = max(lo[j] - 1, 1)
                hi[j] = min(hi[j] + 1, nx)
        a0, a1 = max(j0 - 1, 1), min(j1 + 1, ny)
        for j in range(a0, a1 + 1):  # the north pass a row further
            nlo[j], nhi[j] = _hull3(lo, hi, j, j0, j1)
        for r in range(max(a0 - 1, 1), min(a1 + 1, ny) + 1):
            # tmp rows wherever a north pass reads them
            w0, w1 = _hull3(nlo, nhi, r, a0, a1)
            _row_pass(tmp[r], x[r], c, a, w0, w1)
        for j in range(a0, a1 + 1):
            _col_pass(x[j], tmp[j - 1], tmp[j], tmp[j + 1], c, a, nlo[j], nhi[j])
        for j in range(j0, j1 + 1):
            lo[j], hi[j] = 1, 0
        for j in range(a0, a1 + 1):
            lo[j], hi[j] = nlo[j], nhi[j]
        j0, j1 = a0, a1
    bj0, bj1, bi0, bi1 = j1 + 1, j0 - 1, nx + 1, 0
    for j in range(j0, j1 + 1):
        if thr > 0.0 and lo[j] <= hi[j]:
            xr = x[j]
            first, last = -1, -1
            for i in range(lo[j], hi[j] + 1):
                v = xr[i]
                if abs(v) < thr:
                    xr[i] = 0.0
                elif first < 0:
                    first = i
                    last = i
                else:
                    last = i
            if first < 0:
                lo[j], hi[j] = 1, 0
            else:
                lo[j], hi[j] = first, last
        if lo[j] <= hi[j]:
            bj0 = min(bj0, j)
            bj1 = max(bj1, j)
            bi0 = min(bi0, lo[j])
            bi1 = max(bi1, hi[j])
    if bj0 > bj1:
        box[0], box[1], box[2], box[3] = 1, 0, 1, 0
    else:
        box[0], box[1], box[2], box[3] = bj0, bj1, bi0, bi1


@njit(cache=True)
def shift_spans(lo: np.ndarray, hi: np.ndarray, box: np.ndarray, kj: int, ki: int,
                nx: int, ny: int) -> None:
    """The spans after `shift_box` by (kj, ki): row j's span moves to row j + kj, its
    columns by ki, clipped to the grid; `box` (already moved by shift_box) is left as is
    and rows outside it emptied."""
    n = lo.shape[0]
    nlo = np.ones(n, dtype=lo.dtype)
    nhi = np.zeros(n, dtype=hi.dtype)
    for j in range(1, ny + 1):
        t = j + kj
        if lo[j] <= hi[j] and 1 <= t <= ny:
            l2 = max(lo[j] + ki, 1)
            h2 = min(hi[j] + ki, nx)
            if l2 <= h2:
                nlo[t] = l2
                nhi[t] = h2
    lo[:] = nlo
    hi[:] = nhi
