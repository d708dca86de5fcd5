"""Kernel DM+V (Lilienthal et al. 2009) and TD Kernel DM+V/W (Reggente & Lilienthal 2009,
wind; Asadi et al. 2011, time), from the published formulas (not the td-kernel-dmvw
package, which drops the square on W in the confidence and uses another variance).

For every map cell k and reading i (position x_i, excess reading r_i, wind v_i, time t_i):
  w_i(k)  = N(x_k - x_i; Sigma_i) * phi_i,    phi_i = exp(-beta (t* - t_i))
  Sigma_i = R(v_i) diag(a_i^2, b_i^2) R(v_i)^T, a_i = sigma + gamma |v_i|, b_i = sigma^2 / a_i
            (the ellipse's long axis along the wind; a_i b_i = sigma^2, so the normaliser
            1/(2 pi a b) = N(0; sigma) is that of the round kernel)
  W(k) = sum_i w_i(k),   R(k) = sum_i w_i(k) r_i
  alpha(k) = 1 - exp(-W(k)^2 / sigma_W^2),   sigma_W = confidence_scale * N(0; sigma)
  mean r(k) = alpha R/W + (1 - alpha) r0,    r0 = sum phi_i r_i / sum phi_i
  V(k) = sum_i w_i(k) (r_i - r(k(i)))^2      (k(i): the cell of reading i)
  var v(k) = alpha V/W + (1 - alpha) v0,     v0 = sum phi_i (r_i - r0)^2 / sum phi_i
N is the 2-D normal density, t* the time of the last reading. A reading contributes only
within `evaluation_radius` * a_i of its position (0: everywhere).

Units and the paper's settings (cell 0.2, kernel size 10, evaluation radius 10, time scale
1, wind scale 0.001): the names are those of the td-kernel-dmvw package, whose units we
keep: kernel size = sigma in metres, evaluation radius in kernel sizes, wind scale gamma in
s (m per m/s), time scale beta per second of the readings' clock. With beta = 1/s only the
last few seconds of readings carry weight (confidence ~0 elsewhere, the map falls to r0);
the paper's clock unit is not stated, so the grid search over settings (issue 4) should
include beta in {0, 1e-3, 1e-2, 1}. `KernelDMV` is the plain method (gamma = beta = 0).

Source: the peak of the mean map. Online: maximise mean + alpha * sqrt(variance) (alpha 3)
over the points reachable in one leg inside the fence and the site (the variance map is
the spread of the readings, the method's own uncertainty measure).
"""

from __future__ import annotations

from typing import Self

import numpy as np

from agent.io.config import Config
from agent.io.measurements import Measurements

from .base import (
    Readings,
    Site,
    SourceMethod,
    candidate_points,
    constrained,
    lookup,
    prepare,
    site_config,
)

_CHUNK = 2_000_000  # kernel entries per block (memory bound, ~16 MB a block)


def kernel_weights(pe: np.ndarray, pn: np.ndarray, xe: np.ndarray, xn: np.ndarray,
                   ve: np.ndarray, vn: np.ndarray, sigma: float, gamma: float,
                   radius: float) -> np.ndarray:
    """N(p - x_i; Sigma_i): (c, m) for readings (c,) at x with wind v, points (m,)."""
    speed = np.hypot(ve, vn)
    with np.errstate(invalid="ignore", divide="ignore"):
        ue = np.where(speed > 0, ve / speed, 1.0)
        un = np.where(speed > 0, vn / speed, 0.0)
    a = sigma + gamma * speed
    b = sigma**2 / a
    de = pe[None, :] - xe[:, None]
    dn = pn[None, :] - xn[:, None]
    along = de * ue[:, None] + dn * un[:, None]
    across = -de * un[:, None] + dn * ue[:, None]
    w = np.exp(-0.5 * ((along / a[:, None]) ** 2 + (across / b[:, None]) ** 2))
    w *= 1.0 / (2.0 * np.pi * sigma**2)
    if radius > 0:
        w[de**2 + dn**2 > (radius * a[:, None]) ** 2] = 0.0
    return w


class KernelDMV(SourceMethod):
    name = "kernel-dmv"

    def __init__(self, kernel_size: float = 10.0, evaluation_radius: float = 10.0,
                 cell_m: float | None = 0.2, wind_scale: float = 0.0, time_scale: float = 0.0,
                 confidence_scale: float = 1.0, r0: float | None = None, alpha: float = 3.0,
                 cfg: Config | None = None):
        """cell_m None: the site's cell. r0 None: the (time-weighted) mean reading; a number
        fixes it (0 gives the package's `low_confidence_calculation_zero`)."""
        self.sigma, self.radius, self.cell_m = float(kernel_size), evaluation_radius, cell_m
        self.gamma, self.beta = float(wind_scale), float(time_scale)
        self.confidence_scale, self.r0_fixed, self.alpha, self.cfg = (
            confidence_scale, r0, alpha, cfg)

    def _accumulate(self, r: Readings, pe, pn, phi, values) -> tuple[np.ndarray, np.ndarray]:
        """sum_i w_i(k) and sum_i w_i(k) values_i over the points, in blocks of readings."""
        W, S = np.zeros(pe.size), np.zeros(pe.size)
        step = max(1, _CHUNK // max(pe.size, 1))
        for s in range(0, len(r), step):
            sl = slice(s, s + step)
            w = kernel_weights(pe, pn, r.east_m[sl], r.north_m[sl], r.wind_east_mps[sl],
                               r.wind_north_mps[sl], self.sigma, self.gamma, self.radius)
            w *= phi[sl, None]
            W += w.sum(axis=0)
            S += values[sl] @ w
        return W, S

    def fit(self, meas: Measurements, site: Site) -> Self:
        r = prepare(meas, site_config(site, self.cfg))
        self.site = site
        self.east, self.north = site.centres(self.cell_m)
        ee, nn = np.meshgrid(self.east, self.north)
        pe, pn = ee.ravel(), nn.ravel()
        phi = np.exp(-self.beta * (r.t_s[-1] - r.t_s))
        x = r.excess
        r0 = (float(self.r0_fixed) if self.r0_fixed is not None
              else float((phi * x).sum() / phi.sum()) if phi.sum() > 0 else float(x[-1]))
        W, R = self._accumulate(r, pe, pn, phi, x)
        sigma_w = self.confidence_scale / (2.0 * np.pi * self.sigma**2)
        conf = 1.0 - np.exp(-(W**2) / sigma_w**2)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = conf * np.where(W > 0, R / W, 0.0) + (1.0 - conf) * r0
        mean_map = mean.reshape(ee.shape)
        at_reading = lookup(self.east, self.north, mean_map, r.xy)
        W2, V = self._accumulate(r, pe, pn, phi, (x - at_reading) ** 2)
        v0 = (float((phi * (x - r0) ** 2).sum() / phi.sum()) if phi.sum() > 0 else 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            var = conf * np.where(W > 0, V / W, 0.0) + (1.0 - conf) * v0
        self.weight_map = W.reshape(ee.shape)
        self.confidence_map = conf.reshape(ee.shape)
        self.mean_map = mean_map
        self.variance_map = var.reshape(ee.shape)
        self.r0, self.v0 = r0, v0
        return self

    def _map_values(self) -> np.ndarray:
        return self.mean_map

    def next_waypoint(self, current_en, fence_box, max_leg_m: float) -> tuple[float, float]:
        self._check()
        pts = candidate_points(current_en, fence_box, max_leg_m, self.site)
        score = self.mean_map + self.alpha * np.sqrt(np.maximum(self.variance_map, 0.0))
        best = pts[int(np.argmax(lookup(self.east, self.north, score, pts)))]
        return constrained(current_en, best, fence_box, max_leg_m)


class TDKernelDMVW(KernelDMV):
    """Time-dependent Kernel DM+V/W with the paper's settings as defaults."""

    name = "td-kernel-dmvw"

    def __init__(self, kernel_size: float = 10.0, evaluation_radius: float = 10.0,
                 cell_m: float | None = 0.2, wind_scale: float = 0.001, time_scale: float = 1.0,
                 **kw):
        super().__init__(kernel_size, evaluation_radius, cell_m, wind_scale, time_scale, **kw)
