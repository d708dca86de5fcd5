"""Numba kernels of One-shot Grid Search (`agent.science.ogs`): observation windows, the
scores of every candidate and the detection probability. `ogs_reference` holds numpy
versions with the same names, signatures and arithmetic (the tests' oracle)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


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
def mix_regimes(ll: np.ndarray, logw: np.ndarray, out: np.ndarray) -> None:
    """out (m, L) := log(sum_r exp(logw_r) mean_e exp(ll[r, e])) - log(sum_r exp(logw_r))
    for ll (R, E, m, L) (regime x error scale x candidate x level), logw (R,)."""
    nr, ne, m, nl = ll.shape
    wmax = logw.max()
    norm = 0.0
    for r in range(nr):
        norm += math.exp(logw[r] - wmax)
    lnorm = wmax + math.log(norm)
    for j in range(m):
        for q in range(nl):
            mx = -np.inf
            for r in range(nr):
                for e in range(ne):
                    mx = max(mx, ll[r, e, j, q] + logw[r])
            acc = 0.0
            for r in range(nr):
                for e in range(ne):
                    acc += math.exp(ll[r, e, j, q] + logw[r] - mx)
            out[j, q] = mx + math.log(acc / ne) - lnorm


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
