"""Next-waypoint rules and the geometric limits every waypoint obeys.

- `map`: fly to the most likely source location (the paper's rule).
- `info`: fly to the reachable point whose next hover is expected to reduce the posterior's
  entropy the most, with predicted readings taken from the same OGS model (every
  hypothesis's predicted reading there, now, at its fitted release rate).
- `acquire` (before the first detection, whatever the rule): fly to the reachable point
  most likely to see the plume. Every candidate source gets a weight from the hovers at a
  nominal release `acquire_release` (a hover that saw nothing where candidate j's plume
  would have been above the detection level makes j unlikely: log w_j -= min(q Mbar_hj /
  threshold, 3), Mbar the hover's mean unit-release prediction; a hover with a reading
  over it makes the candidates whose plume covers it likely, `acquire_weights`),
  and a point's score is the weighted probability that a hover there sees the plume now,
  sum_j w_j (1 - exp(-q M_pj / threshold)) / sum_j w_j. With a reach (`filament_reach`)
  M_pj is scaled by exp(-d_pj / reach), d_pj the point's distance from candidate j: a
  filament far downwind is too dilute to read as a hit. The fitted release rate cannot
  do this: with no gas seen it fits 0 for every candidate, so nothing is excluded.
- `confirm` (convergence proposed but not yet tested): the point within `confirm_radius_m`
  (4 m) of the MAP where the MAP hypothesis now predicts the most gas (just downwind of it), so
  the next hover is a sharp out-of-sample test of the estimate.
Every target is clipped to the geofence rectangle and to the maximum leg length.
Positions are local east/north metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.science import planner_kernels, planner_reference
from agent.science.encounter import near_field
from agent.science.fluid import kernel_module
from agent.science.ogs import OneShotGridSearch, Posterior
from agent.science.ogs.observations import MAX_MOVE_M


@dataclass(frozen=True)
class Choice:
    east_m: float
    north_m: float
    rule: str
    expected_gain_nats: float | None = None
    clipped: bool = False
    p_see: float | None = None  # 'acquire': probability the hover there sees the plume


def clip_to_box(e: float, n: float, box) -> tuple[float, float]:
    (e0, e1), (n0, n1) = box
    return float(np.clip(e, e0, e1)), float(np.clip(n, n0, n1))


def clip_leg(cur: tuple[float, float], target: tuple[float, float], max_leg_m: float
             ) -> tuple[float, float]:
    d = np.hypot(target[0] - cur[0], target[1] - cur[1])
    if d <= max_leg_m:
        return float(target[0]), float(target[1])
    f = max_leg_m / d
    return float(cur[0] + f * (target[0] - cur[0])), float(cur[1] + f * (target[1] - cur[1]))


def constrain(cur, target, fence_box, max_leg_m: float) -> tuple[tuple[float, float], bool]:
    """Fence first, then leg length (a leg from inside the fence stays inside: it's convex).
    Returns the point and whether it was changed."""
    t = clip_to_box(target[0], target[1], fence_box)
    t = clip_leg(cur, t, max_leg_m)
    t = clip_to_box(t[0], t[1], fence_box)
    changed = bool(np.hypot(t[0] - target[0], t[1] - target[1]) > 1e-6)
    return t, changed


def expected_gain(pred: np.ndarray, prior: np.ndarray, sigma: np.ndarray,
                  rng: np.random.Generator, n_samples: int = 48, backend: str = "numba"
                  ) -> np.ndarray:
    """Expected entropy reduction (nats) of one observation at each of p points.

    pred (p, h) predicted observation under each of h hypotheses; prior (h,) sums to 1;
    sigma (p, h) observation noise. Monte Carlo over (hypothesis, noise) draws, the same
    draws for every point so that points compare fairly. backend: 'numba' or 'reference'.
    """
    cdf = np.cumsum(prior)
    u = (np.arange(n_samples) + rng.uniform()) / n_samples
    hyp = np.minimum(np.searchsorted(cdf, u * cdf[-1]), len(prior) - 1)
    z = rng.standard_normal(n_samples)
    gains = np.empty(pred.shape[0])
    k = kernel_module(backend, planner_kernels, planner_reference)
    k.expected_gains(np.ascontiguousarray(pred, dtype=float),
                     np.ascontiguousarray(sigma, dtype=float), hyp.astype(np.int64), z,
                     np.ascontiguousarray(prior, dtype=float), gains)
    return gains


def reachable_points(cur, fence_box, max_leg_m: float, spacing_m: float) -> np.ndarray:
    """Candidate waypoints on a lattice inside the fence and within one leg, (p, 2)."""
    (e0, e1), (n0, n1) = fence_box
    es = np.arange(e0, e1 + 1e-9, spacing_m)
    ns = np.arange(n0, n1 + 1e-9, spacing_m)
    ee, nn = np.meshgrid(es, ns)
    pts = np.stack([ee.ravel(), nn.ravel()], axis=1)
    d = np.hypot(pts[:, 0] - cur[0], pts[:, 1] - cur[1])
    return pts[d <= max_leg_m]


#: 'acquire': the chance a hover reads a hit (a reading over the detection level) from a
#: source whose modelled plume does not reach it: noise, an ambient estimate off, a
#: meandering plume wider than the model's mean.
FALSE_HIT = 0.05


def filament_reach(east_m, north_m, cand_east, cand_north, reach_m: float) -> np.ndarray:
    """(p, m): exp(-d / reach_m), d the distance (m) from candidate j (cand_east/north
    (m,)) to point i (east_m/north_m (p,)); ones with reach_m 0. The share of a
    candidate's mean plume at a point that comes as filaments dense enough to read as a
    hit: one far from its source has grown too dilute, however much gas it adds to the
    mean (pompy, tuning seed 0: hits in 0.6 of the mean plume's chance 5 m from the
    source, 0.06 at 20 m, 0.04 at 35 m)."""
    return near_field(east_m, north_m, cand_east, cand_north, 0.0, max(reach_m, 0.0))


def acquire_weights(M: np.ndarray, east_m, north_m, release: float, threshold: float,
                    max_penalty: float = 3.0, hits: np.ndarray | None = None,
                    false_hit: float = FALSE_HIT, reach: np.ndarray | None = None
                    ) -> np.ndarray:
    """Weights (m,) of the candidates from the hovers so far, before the plume is detected:
    M (k, m) unit-release predictions of the observations, east_m/north_m (k,) their
    positions (a hover = a run of observations at one point); release in sensor units *
    m^2/s, threshold in sensor units. A hover that saw nothing costs candidate j
    min(q Mbar_j / threshold, max_penalty) in log weight, Mbar its mean prediction there.
    `hits` (k,): readings over the threshold per observation; a hover with any met the
    plume, and j then weighs false_hit + (1 - false_hit) P_j, P_j = 1 - exp(-q Mbar_j /
    threshold) the chance its plume makes a hover see it (`detection_probability`): the
    sources upwind of a hit gain, so the next look goes toward them (a surge), not away.
    `reach` (k, m): `filament_reach` of each observation's point, the share of
    Mbar that comes as hits (M is scaled by it)."""
    e, n = np.asarray(east_m, float), np.asarray(north_m, float)
    h = np.zeros(len(e)) if hits is None else np.asarray(hits, float)
    logw = np.zeros(M.shape[1])
    start = 0
    for i in range(1, len(e) + 1):
        if i == len(e) or e[i] != e[start] or n[i] != n[start]:
            mbar = M[start:i].mean(axis=0)
            if reach is not None:
                mbar = mbar * reach[start]
            if h[start:i].sum() > 0:
                p = detection_probability(mbar, release, threshold)
                logw += np.log(false_hit + (1.0 - false_hit) * p)
            else:
                logw -= np.minimum(release * mbar / threshold, max_penalty)
            start = i
    w = np.exp(logw - logw.max()) if len(logw) else logw
    return w


#: 'surge' needs this much wind (m/s) to know which way is upwind.
SURGE_MIN_WIND_MPS = 0.5


def surge_target(cur, east_m, north_m, hits, wind_mps: tuple[float, float], surge_m: float
                 ) -> tuple[float, float] | None:
    """surge_m (m) upwind of `cur` (local east, north m) if the hover there (the last run of
    observations east_m/north_m (k,) within MAX_MOVE_M of it) has hits (k,) > 0 and the
    wind (east, north m/s, toward) is at least SURGE_MIN_WIND_MPS; else None."""
    e, n, h = (np.asarray(x, float) for x in (east_m, north_m, hits))
    speed = math.hypot(*wind_mps)
    if not len(e) or speed < SURGE_MIN_WIND_MPS:
        return None
    near = np.hypot(e - cur[0], n - cur[1]) <= MAX_MOVE_M
    last = len(e)
    while last > 0 and near[last - 1]:
        last -= 1
    if last == len(e) or h[last:].sum() <= 0:
        return None
    return (cur[0] - surge_m * wind_mps[0] / speed, cur[1] - surge_m * wind_mps[1] / speed)


def detection_probability(cols: np.ndarray, release: float, threshold: float) -> np.ndarray:
    """P(a hover sees the plume) from unit-release predictions `cols` (any shape)."""
    return 1.0 - np.exp(-release * np.maximum(cols, 0.0) / threshold)


def choose_next(rule: str, ogs: OneShotGridSearch, post: Posterior, cur: tuple[float, float],
                fence_box, max_leg_m: float, *, hover_readings: float = 3.0,
                lattice_m: float | None = None, top_mass: float = 0.999,
                max_hypotheses: int = 600, seed: int = 0, acquire_release: float = 100.0,
                detection_level: float | None = None, confirm_radius_m: float = 4.0,
                acquire_miss: float = 0.05, cast_spacing_m: float = 0.0,
                surge_m: float = 0.0, wind_mps: tuple[float, float] | None = None,
                upwind_m: float = 0.0, reach_m: float = 0.0) -> Choice:
    """The next waypoint under `rule` ('map', 'info', 'acquire' or 'confirm'), constrained
    to fence and leg. `detection_level` (sensor units above ambient) for 'acquire': default 4 noise
    floors. `acquire_miss`: the chance a hover inside a candidate's modelled plume misses
    it (a thin, meandering plume), so a silent hover costs a candidate at most -log of it;
    `cast_spacing_m` > 0: a point within about this of an earlier hover is discounted by
    1 - exp(-(d / spacing)^2), so silent looks spread across the plume's likely path (a
    cast) instead of repeating one spot. `surge_m` > 0 with `wind_mps` (east, north, toward;
    at least SURGE_MIN_WIND_MPS): if the hover at `cur` met the plume, 'acquire' flies
    surge_m upwind of it instead (rule 'surge'), and the cast's weights count the hovers
    that met it as such (`acquire_weights` with hits; with surge_m 0 every hover counts as
    silent, the rule measured before). `reach_m` > 0: a candidate's plume is met only
    near it (its mean scaled by `filament_reach`), in the weights and the
    points' scores. 'confirm_upwind': `upwind_m` (m) upwind of the MAP
    under `wind_mps`, where the MAP predicts clean air and a leak further up would not
    ('confirm' under SURGE_MIN_WIND_MPS of wind or without upwind_m)."""
    map_pt = (post.map_east_m, post.map_north_m)
    if rule == "confirm_upwind":
        speed = math.hypot(*wind_mps) if wind_mps is not None else 0.0
        if upwind_m > 0 and speed >= SURGE_MIN_WIND_MPS:
            t, clipped = constrain(cur, (map_pt[0] - upwind_m * wind_mps[0] / speed,
                                         map_pt[1] - upwind_m * wind_mps[1] / speed),
                                   fence_box, max_leg_m)
            return Choice(t[0], t[1], "confirm_upwind", None, clipped)
        rule = "confirm"
    if rule == "confirm":
        ang = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
        pts = np.array([map_pt] + [(map_pt[0] + r * np.cos(a), map_pt[1] + r * np.sin(a))
                                   for r in (confirm_radius_m / 2, confirm_radius_m)
                                   for a in ang])
        j = int(np.argmax(post.posterior.ravel()))
        pred = ogs.predict(pts[:, 0], pts[:, 1], post, candidates=np.array([j]))[:, 0]
        best = int(np.argmax(pred))
        t, clipped = constrain(cur, (pts[best, 0], pts[best, 1]), fence_box, max_leg_m)
        return Choice(t[0], t[1], "confirm", None, clipped)
    if rule == "acquire":
        spacing = lattice_m or max(2.0 * post.grid.spacing_m, max_leg_m / 8.0)
        pts = reachable_points(cur, fence_box, max_leg_m, spacing)
        if not len(pts):
            pts = np.array([cur], dtype=float)
        thr = detection_level or 4.0 * ogs.params.sensor.noise_floor
        obs = ogs.observations()  # M has one row per observation window, at these points
        hits = ogs.hits(thr) if surge_m > 0 else None  # counted only with the surge
        if hits is not None and wind_mps is not None:
            s = surge_target(cur, obs.east, obs.north, hits, wind_mps, surge_m)
            if s is not None:
                t, clipped = constrain(cur, s, fence_box, max_leg_m)
                if math.hypot(t[0] - cur[0], t[1] - cur[1]) >= 0.5 * surge_m:
                    return Choice(t[0], t[1], "surge", None, clipped)
        ce, cn = ogs.cand_east, ogs.cand_north
        reach = (filament_reach(obs.east, obs.north, ce, cn, reach_m) if reach_m > 0
                 else None)
        w = acquire_weights(ogs.matrix(), obs.east, obs.north, acquire_release, thr,
                            max_penalty=-math.log(max(acquire_miss, 1e-12)), hits=hits,
                            reach=reach)
        cols = ogs.read(pts[:, 0], pts[:, 1])
        if reach_m > 0:
            cols = cols * filament_reach(pts[:, 0], pts[:, 1], ce, cn, reach_m)
        p_see = detection_probability(cols, acquire_release, thr) @ w / max(w.sum(), 1e-300)
        if cast_spacing_m > 0 and len(obs.east):
            d = np.hypot(pts[:, None, 0] - obs.east[None, :], pts[:, None, 1] - obs.north[None, :])
            p_see = p_see * (1.0 - np.exp(-(d.min(axis=1) / cast_spacing_m) ** 2))
        # a point hovered at already has told its story under this wind: the plume there
        # now is what the weights say, so no extra rule; prefer nearer among equals, by 1%
        # of the chance per leg (relative: an absolute margin outweighs chances of ~0.01,
        # and the cast then crawls to the next point along the fence)
        dist = np.hypot(pts[:, 0] - cur[0], pts[:, 1] - cur[1])
        best = int(np.argmax(p_see * (1.0 - 0.01 * dist / max_leg_m)))
        t, clipped = constrain(cur, (pts[best, 0], pts[best, 1]), fence_box, max_leg_m)
        return Choice(t[0], t[1], "acquire", None, clipped, float(p_see[best]))
    if rule == "map":
        t, clipped = constrain(cur, map_pt, fence_box, max_leg_m)
        return Choice(t[0], t[1], "map", None, clipped)
    if rule != "info":
        raise ValueError(f"unknown planner rule {rule!r}; use 'info', 'map' or 'acquire'")
    spacing = lattice_m or max(2.0 * post.grid.spacing_m, max_leg_m / 8.0)
    pts = reachable_points(cur, fence_box, max_leg_m, spacing)
    mp, _ = constrain(cur, map_pt, fence_box, max_leg_m)
    pts = np.vstack([pts, [mp], [cur]]) if len(pts) else np.array([mp, cur])
    flat = post.posterior.ravel()
    order = np.argsort(flat)[::-1]
    n_top = int(min(max_hypotheses, np.searchsorted(np.cumsum(flat[order]), top_mass) + 1))
    keep = order[:max(n_top, 2)]
    prior = flat[keep] / flat[keep].sum()
    pred = ogs.predict(pts[:, 0], pts[:, 1], post, candidates=keep)  # (p, h) excess
    params = ogs.params
    rho2 = params.sensor.noise_fraction**2 + params.model.model_error**2
    sigma = np.sqrt(params.sensor.noise_floor**2 / hover_readings + rho2 * pred**2)
    gains = expected_gain(pred, prior, sigma, np.random.default_rng(seed), backend=ogs.backend)
    # prefer the nearer of two equally informative points: 1% of a nat per leg
    dist = np.hypot(pts[:, 0] - cur[0], pts[:, 1] - cur[1])
    best = int(np.argmax(gains - 0.01 * dist / max_leg_m))
    t, clipped = constrain(cur, (pts[best, 0], pts[best, 1]), fence_box, max_leg_m)
    return Choice(t[0], t[1], "info", float(gains[best]), clipped)
