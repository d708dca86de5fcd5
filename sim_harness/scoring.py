"""The log score of a posterior over the leak location (issue 20): a proper score, so
coverage bought with vagueness and over-confidence both show.

    score = log2( M_post / M_flat )   bits gained over a flat prior on the site

M_post is the posterior's JOINT mass "a leak, within the truth's square": p_leak times the
(leak-conditional) location posterior integrated over the square of side `square_m`
(default 3 m) centred on the true source; M_flat is a uniform prior's mass there (the
square's area inside the site over the site's area). The location posterior is taken as
piecewise constant over its cells (each cell's probability spread evenly over the cell),
so the square's mass is the probability-weighted overlap of the square with each cell, and
the score does not depend on the grid spacing (for a posterior smooth on the scale of
the cells). Readings of the scale:
  *  0 bits  the flat posterior with p_leak = 1 (nothing learned);
  *  log2(site area / 9 m^2) (e.g. +8.8 bits on 80 m x 45 m): all the mass in the square;
  *  p_leak enters as log2(p_leak): a confident "no leak" on a real leak (p_leak -> 0)
     scores very negative, as does location mass placed elsewhere.
The joint mass is floored at `floor` (default 1e-12) so that an underflowed posterior
gives a finite, very negative score (about -31 bits on the 80 m x 45 m site) rather than
-inf, and means stay defined. Positions local east/north metres.
"""

from __future__ import annotations

import math

import numpy as np

SQUARE_M = 3.0
FLOOR = 1e-12


def _overlap(edges: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Length (m) of [lo, hi] inside each interval [edges[i], edges[i+1]], (n,)."""
    return np.clip(np.minimum(edges[1:], hi) - np.maximum(edges[:-1], lo), 0.0, None)


def square_mass(posterior: np.ndarray, east_edges, north_edges, east_m: float,
                north_m: float, square_m: float = SQUARE_M) -> float:
    """Mass of a piecewise-constant posterior (n_north, n_east), cells bounded by
    east_edges (n_east + 1,) and north_edges (n_north + 1,) (m), in the square of side
    square_m (m) centred on (east_m, north_m); the posterior normalised to sum 1."""
    p = np.asarray(posterior, float)
    ee, ne = np.asarray(east_edges, float), np.asarray(north_edges, float)
    if p.shape != (len(ne) - 1, len(ee) - 1):
        raise ValueError(f"posterior {p.shape} does not match the edges "
                         f"({len(ne) - 1}, {len(ee) - 1})")
    h = 0.5 * square_m
    fe = _overlap(ee, east_m - h, east_m + h) / np.diff(ee)  # fraction of each cell inside
    fn = _overlap(ne, north_m - h, north_m + h) / np.diff(ne)
    total = p.sum()
    return float(fn @ p @ fe / total) if total > 0 else 0.0


def log_score(posterior: np.ndarray, east_edges, north_edges, east_m: float, north_m: float,
              p_leak: float = 1.0, square_m: float = SQUARE_M, floor: float = FLOOR) -> float:
    """Bits gained over a flat prior on the site (the grid's extent) at the true source
    (east_m, north_m): log2(max(p_leak * M_post, floor) / M_flat), see the module doc.
    posterior (n_north, n_east): the location posterior given a leak (any positive
    scale); p_leak in [0, 1]."""
    ee, ne = np.asarray(east_edges, float), np.asarray(north_edges, float)
    h = 0.5 * square_m
    inside = (_overlap(ee[[0, -1]], east_m - h, east_m + h)[0]
              * _overlap(ne[[0, -1]], north_m - h, north_m + h)[0])
    if inside <= 0:
        raise ValueError(f"the truth ({east_m}, {north_m}) m is off the posterior's grid")
    flat = inside / ((ee[-1] - ee[0]) * (ne[-1] - ne[0]))
    if not 0.0 <= p_leak <= 1.0 or math.isnan(p_leak):
        raise ValueError(f"p_leak {p_leak}: expected a probability in [0, 1]")
    joint = p_leak * square_mass(posterior, ee, ne, east_m, north_m, square_m)
    return math.log2(max(joint, floor) / flat)


def posterior_log_score(post, east_m: float, north_m: float, **kw) -> float:
    """`log_score` of an `agent.science.ogs.Posterior` (its grid's cell edges, its p_leak;
    an estimator without p_leak counts as p_leak = 1)."""
    ee, ne = post.grid.edges()
    p_leak = getattr(post, "p_leak", 1.0)
    p_leak = 1.0 if p_leak is None or (isinstance(p_leak, float) and math.isnan(p_leak)) \
        else float(p_leak)
    return log_score(post.posterior, ee, ne, east_m, north_m, p_leak=p_leak, **kw)


def score_stats(scores) -> dict:
    """{"median", "mean", "worst"} of the finite log scores (bits; None if there are none)."""
    s = np.array([float(x) for x in scores if x is not None and x == x and x != ""], float)
    s = s[np.isfinite(s)]
    if not s.size:
        return {"median": None, "mean": None, "worst": None}
    return {"median": float(np.median(s)), "mean": float(s.mean()), "worst": float(s.min())}
