"""GP regression of the concentration map (the paper's baseline), with scikit-learn's
GaussianProcessRegressor (a well-kept, tested implementation; nothing here re-derives it).

Kernel: variance * RBF(lengthscale) (paper: variance 15, lengthscale 7 m), readings noise
`noise_var` (the paper does not state it; ours: 0.1 in the scaled units below). Fixed
hyperparameters by default (the paper's); `fixed=False` fits variance, lengthscale and
noise by maximum marginal likelihood instead.

Targets: the excess readings (gas - ambient) divided by a scale (`normalize`: 'std' = their
standard deviation (default), 'max', or 'none'). The posterior mean's shape depends only on
variance/noise, not on this scale; the scale sets how the mean and the standard deviation
trade off in the acquisition. The paper says its readings were normalised, not how.

Source: the peak of the posterior mean over the site's cell centres. Online: we seek the
maximum concentration, so the confidence bound is the UPPER one, UCB = mean + alpha * std
(alpha 3, the paper's "confidence bound alpha 3"), maximised over the points reachable in
one leg inside the fence and the site.
"""

from __future__ import annotations

from typing import Self

import numpy as np
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from agent.io.config import Config
from agent.io.measurements import Measurements

from .base import (
    Site,
    SourceMethod,
    candidate_points,
    constrained,
    prepare,
    site_config,
)


class GPMethod(SourceMethod):
    name = "gp"

    def __init__(self, variance: float = 15.0, lengthscale_m: float = 7.0,
                 noise_var: float = 0.1, fixed: bool = True, alpha: float = 3.0,
                 normalize: str = "std", cfg: Config | None = None, seed: int = 0):
        if normalize not in ("std", "max", "none"):
            raise ValueError(f"normalize must be 'std', 'max' or 'none', not {normalize!r}")
        self.variance, self.lengthscale_m, self.noise_var = variance, lengthscale_m, noise_var
        self.fixed, self.alpha, self.normalize, self.cfg, self.seed = (
            fixed, alpha, normalize, cfg, seed)
        self.gp: GaussianProcessRegressor | None = None

    def _kernel(self):
        if self.fixed:
            return ConstantKernel(self.variance, "fixed") * RBF(self.lengthscale_m, "fixed")
        return (ConstantKernel(self.variance, (1e-3, 1e4)) * RBF(self.lengthscale_m, (0.5, 200.0))
                + WhiteKernel(self.noise_var, (1e-6, 1e2)))

    def fit(self, meas: Measurements, site: Site) -> Self:
        r = prepare(meas, site_config(site, self.cfg))
        y = r.excess
        scale = {"std": float(np.std(y)), "max": float(np.max(np.abs(y))), "none": 1.0}[
            self.normalize]
        self.scale = scale if scale > 0 else 1.0
        self.gp = GaussianProcessRegressor(
            kernel=self._kernel(), alpha=self.noise_var if self.fixed else 1e-8,
            optimizer=None if self.fixed else "fmin_l_bfgs_b", normalize_y=False,
            random_state=self.seed)
        self.gp.fit(r.xy, y / self.scale)
        self.site = site
        self.east, self.north = site.centres()
        ee, nn = np.meshgrid(self.east, self.north)
        mean, std = self.predict(np.stack([ee.ravel(), nn.ravel()], axis=1))
        self.mean_map = mean.reshape(ee.shape)
        self.std_map = std.reshape(ee.shape)
        return self

    def predict(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and standard deviation of the excess concentration at (p, 2)."""
        mean, std = self.gp.predict(np.asarray(pts, float), return_std=True)
        return mean * self.scale, std * self.scale

    def _map_values(self) -> np.ndarray:
        return self.mean_map

    def next_waypoint(self, current_en, fence_box, max_leg_m: float) -> tuple[float, float]:
        self._check()
        pts = candidate_points(current_en, fence_box, max_leg_m, self.site)
        mean, std = self.predict(pts)
        best = pts[int(np.argmax(mean + self.alpha * std))]
        return constrained(current_en, best, fence_box, max_leg_m)
