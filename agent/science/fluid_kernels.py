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
def window_ids(t: np.ndarray, e: np.ndarray, n: np.ndarray, window_s: float,
               max_move_m: float, max_gap_s: float, wid: int, state: np.ndarray,
               ids: np.ndarray) -> int:
    """`agent.science.ogs.window_ids`' loop: ids (k,) := the window of each reading; state
    = (first t, first east, first north, last t) of the open window, updated; returns the
    last window id."""
    t0, e0, n0, tl = state[0], state[1], state[2], state[3]
    for i in range(t.shape[0]):
        if (wid < 0 or t[i] - tl > max_gap_s or t[i] - t0 >= window_s - 1e-9
                or math.hypot(e[i] - e0, n[i] - n0) > max_move_m):
            wid += 1
            t0, e0, n0 = t[i], e[i], n[i]
        ids[i] = wid
        tl = t[i]
    state[0], state[1], state[2], state[3] = t0, e0, n0, tl
    return wid


@njit(cache=True)
def score_candidates(
    M: np.ndarray, g: np.ndarray, w: np.ndarray, floor: float, rho: float, eps: float,
    a_max: float, ll: np.ndarray, a: np.ndarray,
) -> None:
    """OGS likelihood of every candidate (see agent.science.ogs): M (k, m) unit-release predictions,
    g (k,) excess readings, w (k,) weights -> ll (m,) log-likelihood, a (m,) release scale.
    Row by row (M is C-contiguous); log(f2 + r2 p^2) = log f2 + q to rounding for q < 1e-10."""
    k, m = M.shape
    f2 = floor * floor
    r2 = rho * rho + eps * eps
    lf2 = np.log(f2)
    num = np.zeros(m)
    den = np.zeros(m)
    for i in range(k):
        gp = max(g[i], 0.0)
        ws = w[i] / (f2 + rho * rho * gp * gp)
        for j in range(m):
            num[j] += ws * g[i] * M[i, j]
            den[j] += ws * M[i, j] * M[i, j]
    for j in range(m):
        a[j] = min(max(num[j], 0.0) / den[j], a_max) if den[j] > 0.0 else 0.0
        ll[j] = 0.0
    for i in range(k):
        for j in range(m):
            p = a[j] * M[i, j]
            var = f2 + r2 * p * p
            q = r2 * p * p / f2
            r = g[i] - p
            ll[j] += w[i] * (r * r / var + (lf2 + q if q < 1e-10 else np.log(var)))
    for j in range(m):
        ll[j] *= -0.5


@njit(cache=True)
def score_observations(
    M: np.ndarray, z: np.ndarray, n: np.ndarray, w: np.ndarray, levels: np.ndarray,
    floor: float, rho: float, c: float, sm2: np.ndarray, nu: float, miss: float, b2: float,
    ll: np.ndarray,
) -> None:
    """Robust OGS likelihood (see agent.science.ogs), relative to no source.

    M (k, m) mean unit-release prediction of each observation; z (k,) asinh(mean excess / c);
    n (k,) readings pooled; w (k,) weights; levels (L,) release rates, ascending; sm2 (E,)
    model-error variances -> ll (E, m, L) = sum_o w_o [log p(z_o | a_l M_oj) - log p(z_o | 0)],
    where p(z | mu) = miss t(z; 0, s0) + (1 - miss) t(z; asinh(mu / ((1 - miss) c)), s(mu))
    (the window missed the plume, or saw it at its conditional mean), t the Student-t
    density (nu dof) of scale^2 s(mu)^2 = b2 + sm2 mu^2 / (c^2 + mu^2) + (floor^2 + rho^2
    mu^2) / (n (c^2 + mu^2)): background error b2, model error sm2 where the plume is.
    Predictions under 1e-6 c add 0 (their term is O(1e-6)), so observations a candidate's
    plume never reached cost nothing. The term is tabulated per observation over log(a M)
    and interpolated (agrees with the exact reference to ~1e-4 nats per observation)."""
    k, m = M.shape
    nl = levels.size
    ne = sm2.size
    f2 = floor * floor
    c2 = c * c
    hn = 0.5 * (nu + 1.0)
    lmiss = math.log(miss) if miss > 0.0 else -np.inf
    lhit = math.log(1.0 - miss)
    tiny = 1e-6 * c * (1.0 - miss)
    top = levels[nl - 1]
    loglv = np.log(levels)
    # the term depends on (o, e) and a M_oj only: tabulate it per observation over
    # u = log(a M) on fixed points (spacing dx from log(tiny), so any M gives the same
    # values) and interpolate linearly (error ~1e-4 nats per observation)
    dx = 0.01
    x0 = math.log(tiny)
    for e in range(ne):
        for j in range(m):
            for q in range(nl):
                ll[e, j, q] = 0.0
    for o in range(k):
        pmax = 0.0
        for j in range(m):
            pmax = max(pmax, M[o, j])
        if pmax * top < tiny:
            continue
        s0 = b2 + f2 / (n[o] * c2)
        l0 = -hn * math.log(1.0 + z[o] * z[o] / (nu * s0)) - 0.5 * math.log(s0)
        lm = lmiss + l0
        G = int((math.log(pmax * top) - x0) / dx) + 2
        tab = np.empty((ne, G))
        for i in range(G):
            mu = math.exp(x0 + i * dx) / (1.0 - miss)
            d = n[o] * (c2 + mu * mu)
            vn = b2 + (f2 + rho * rho * mu * mu) / d
            fr = n[o] * mu * mu / d
            r = z[o] - math.asinh(mu / c)
            r2 = r * r / nu
            for e in range(ne):
                s2 = vn + sm2[e] * fr
                lh = lhit - hn * math.log(1.0 + r2 / s2) - 0.5 * math.log(s2)
                if lh > lm:
                    t = lh + math.log(1.0 + math.exp(lm - lh))
                else:
                    t = lm + math.log(1.0 + math.exp(lh - lm))
                tab[e, i] = w[o] * (t - l0)
        for j in range(m):
            p = M[o, j]
            if p * top < tiny:
                continue
            lp = math.log(p)
            for q in range(nl):
                f = (lp + loglv[q] - x0) / dx
                if f < 0.0:
                    continue
                i = int(f)
                if i > G - 2:
                    i = G - 2
                t = f - i
                for e in range(ne):
                    ll[e, j, q] += tab[e, i] + t * (tab[e, i + 1] - tab[e, i])


@njit(cache=True)
def detect_probability(
    M: np.ndarray, n: np.ndarray, w: np.ndarray, rate: float, floor: float, rho: float,
    c: float, sm2: float, miss: float, b2: float, k_sigma: float, out: np.ndarray,
) -> None:
    """Probability that a source of `rate` at each candidate would have been seen by at
    least one observation: mean excess above k_sigma floor standard errors (normal
    approximation of the observation model, on the asinh scale, with its chance `miss` of
    missing the plume; weights as exponents of the miss probabilities). M (k, m), n, w (k,)
    -> out (m,)."""
    k, m = M.shape
    f2 = floor * floor
    c2 = c * c
    for j in range(m):
        out[j] = 0.0
    for o in range(k):
        zt = math.asinh(k_sigma * floor / math.sqrt(n[o]) / c)
        for j in range(m):
            p = M[o, j]
            if p <= 0.0:
                continue
            mu = rate * p / (1.0 - miss)
            s2 = b2 + (sm2 * n[o] * mu * mu + f2 + rho * rho * mu * mu) / (
                n[o] * (c2 + mu * mu))
            x = (math.asinh(mu / c) - zt) / math.sqrt(2.0 * s2)
            p_miss = miss + (1.0 - miss) * 0.5 * math.erfc(x)
            out[j] += w[o] * math.log(max(p_miss, 1e-300))
    for j in range(m):
        out[j] = 1.0 - math.exp(out[j])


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
