"""Infotaxis (Vergassola, Villermaux & Shraiman, Nature 2007) with its parametric plume.

Detections: a reading whose excess over ambient exceeds `threshold` (default 3 x the
sensor's noise floor) is a hit, else a miss. Encounter rate of a sensor at r for a source
at r0 in a mean wind v (2-D, the paper's model with the coordinates turned so the wind
blows along its axis: (y0 - y) V becomes (r - r0) . v, positive downwind):
    mu(r | r0) = R / ln(lambda/a) * exp((r - r0) . v / (2D)) * K0(|r - r0| / lambda) + mu_bg
    lambda     = sqrt(D tau / (1 + |v|^2 tau / (4D)))
R emission rate (hits/s), D diffusivity (m^2/s), tau particle lifetime (s), a sensor
radius (m); |r - r0| is floored at a, ln(lambda/a) at ln 1.5 (the formula needs
lambda >> a), and mu_bg is a false-alarm rate so one stray hit does not zero the belief.
Each reading covers dt_i = min(gap to the previous reading, median gap) seconds with the
wind of its time; Poisson arrivals give P(hit) = 1 - exp(-mu dt), P(miss) = exp(-mu dt).
The belief over the site's cells starts uniform and is multiplied by each reading's
likelihood (in logs, vectorised over cells and readings).

Next waypoint: of staying and the four neighbour moves (step `step_m`, clipped to one leg,
the fence and the site), the one with the least expected entropy after a hover of
`hover_s` with the latest wind, treating "any hit during the hover" as the observation
(P = 1 - exp(-mu hover_s)) and counting the chance that the source is at the move's cell
(found: entropy 0), as Vergassola et al. do:
    E[S'] = (1 - P_found) [P_hit S(belief | hit) + (1 - P_hit) S(belief | miss)].
Source estimate: the belief's most probable cell. map(): the belief (sums to 1).
"""

from __future__ import annotations

from typing import Self

import numpy as np
from scipy.special import k0e

from agent.io.config import Config
from agent.io.measurements import Measurements

from .base import Site, SourceMethod, constrained, prepare, site_config

_CHUNK = 2_000_000


def encounter_rate(re: np.ndarray, rn: np.ndarray, se: np.ndarray, sn: np.ndarray,
                   ve: np.ndarray, vn: np.ndarray, *, emission_rate: float, diffusivity: float,
                   lifetime_s: float, sensor_radius_m: float,
                   background_rate: float = 0.0) -> np.ndarray:
    """mu (c, m) for sensors at (re, rn) (c,) in winds (ve, vn) (c,), sources (se, sn) (m,)."""
    D, tau, a = diffusivity, lifetime_s, sensor_radius_m
    v2 = ve**2 + vn**2
    lam = np.sqrt(D * tau / (1.0 + v2 * tau / (4.0 * D)))  # (c,)
    de = re[:, None] - se[None, :]
    dn = rn[:, None] - sn[None, :]
    dist = np.maximum(np.hypot(de, dn), a)
    x = dist / lam[:, None]
    # K0(x) = k0e(x) exp(-x): combine the exponentials so nothing overflows
    expo = (de * ve[:, None] + dn * vn[:, None]) / (2.0 * D) - x
    norm = emission_rate / np.log(np.maximum(lam / a, 1.5))
    return norm[:, None] * np.exp(expo) * k0e(x) + background_rate


def entropy(p: np.ndarray, axis=None) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return -np.where(p > 0, p * np.log(p), 0.0).sum(axis=axis)


class Infotaxis(SourceMethod):
    name = "infotaxis"

    def __init__(self, emission_rate: float = 10.0, diffusivity: float = 1.5,
                 lifetime_s: float = 200.0, sensor_radius_m: float = 0.1,
                 threshold: float | None = None, background_rate: float = 1e-3,
                 step_m: float = 10.0, hover_s: float = 10.0, cfg: Config | None = None):
        self.emission_rate, self.diffusivity, self.lifetime_s = (
            emission_rate, diffusivity, lifetime_s)
        self.sensor_radius_m, self.threshold, self.background_rate = (
            sensor_radius_m, threshold, background_rate)
        self.step_m, self.hover_s, self.cfg = step_m, hover_s, cfg

    def _rate(self, re, rn, ve, vn) -> np.ndarray:
        return encounter_rate(np.atleast_1d(re), np.atleast_1d(rn), self._se, self._sn,
                              np.atleast_1d(ve), np.atleast_1d(vn),
                              emission_rate=self.emission_rate, diffusivity=self.diffusivity,
                              lifetime_s=self.lifetime_s, sensor_radius_m=self.sensor_radius_m,
                              background_rate=self.background_rate)

    def fit(self, meas: Measurements, site: Site) -> Self:
        cfg = site_config(site, self.cfg)
        r = prepare(meas, cfg)
        self.site = site
        self.east, self.north = site.centres()
        ee, nn = np.meshgrid(self.east, self.north)
        self._se, self._sn = ee.ravel(), nn.ravel()
        thr = self.threshold if self.threshold is not None else 3.0 * cfg.sensor.noise_floor
        self.hits = r.excess > thr
        gaps = np.diff(r.t_s)
        typical = float(np.median(gaps[gaps > 0])) if np.any(gaps > 0) else 1.0
        dt = np.minimum(np.concatenate([[typical], gaps]), typical)
        log_b = np.zeros(self._se.size)
        step = max(1, _CHUNK // self._se.size)
        for s in range(0, len(r), step):
            sl = slice(s, s + step)
            mu_dt = self._rate(r.east_m[sl], r.north_m[sl], r.wind_east_mps[sl],
                               r.wind_north_mps[sl]) * dt[sl, None]
            h = self.hits[sl, None]
            log_b += np.where(h, np.log(-np.expm1(-mu_dt)), -mu_dt).sum(axis=0)
        b = np.exp(log_b - log_b.max())
        self.belief = (b / b.sum()).reshape(ee.shape)
        self.last_wind = (float(r.wind_east_mps[-1]), float(r.wind_north_mps[-1]))
        return self

    def _map_values(self) -> np.ndarray:
        return self.belief

    def expected_entropy(self, pts: np.ndarray) -> np.ndarray:
        """E[S'] after one hover at each of the points (p, 2)."""
        b = self.belief.ravel()
        we, wn = self.last_wind
        mu = self._rate(pts[:, 0], pts[:, 1], np.full(len(pts), we), np.full(len(pts), wn))
        p1 = -np.expm1(-mu * self.hover_s)  # (p, m) P(hit | source at cell)
        ph = p1 @ b  # (p,)
        post1 = p1 * b[None, :]
        post0 = (1.0 - p1) * b[None, :]
        with np.errstate(invalid="ignore", divide="ignore"):
            post1 /= np.maximum(post1.sum(axis=1, keepdims=True), 1e-300)
            post0 /= np.maximum(post0.sum(axis=1, keepdims=True), 1e-300)
        s_next = ph * entropy(post1, axis=1) + (1.0 - ph) * entropy(post0, axis=1)
        half = 0.5 * self.site.cell_m
        found = np.array([b[(np.abs(self._se - e) <= half) & (np.abs(self._sn - n) <= half)].sum()
                          for e, n in pts])
        return (1.0 - found) * s_next

    def next_waypoint(self, current_en, fence_box, max_leg_m: float) -> tuple[float, float]:
        self._check()
        cur = (float(current_en[0]), float(current_en[1]))
        s = min(self.step_m, max_leg_m)
        (e0, e1), (n0, n1) = self.site.box
        moves = []
        for de, dn in ((0, 0), (s, 0), (-s, 0), (0, s), (0, -s)):
            t = (float(np.clip(cur[0] + de, e0, e1)), float(np.clip(cur[1] + dn, n0, n1)))
            moves.append(constrained(cur, t, fence_box, max_leg_m))
        pts = np.array(moves)
        return tuple(map(float, pts[int(np.argmin(self.expected_entropy(pts)))]))
