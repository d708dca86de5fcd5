"""Field statistics shared by the plume tests (test_fluid, test_truth_turbulent)."""

from __future__ import annotations

import numpy as np

from agent.science.fluid import Grid


def moments(c: np.ndarray, grid: Grid) -> tuple[float, float, float, float, float]:
    """(mass m^2*units, centroid east m, centroid north m, var east m^2, var north m^2)."""
    e = grid.east_centres()[None, :]
    n = grid.north_centres()[:, None]
    m = c.sum()
    ce = (c * e).sum() / m
    cn = (c * n).sum() / m
    return (m * grid.cell_m**2, ce, cn, (c * (e - ce) ** 2).sum() / m,
            (c * (n - cn) ** 2).sum() / m)


def gaussian(grid: Grid, e0: float, n0: float, sigma: float, mass: float = 1.0) -> np.ndarray:
    """Free-space 2-D Gaussian puff of `mass` on the cell centres, (n_north, n_east)."""
    e = grid.east_centres()[None, :]
    n = grid.north_centres()[:, None]
    return mass / (2 * np.pi * sigma**2) * np.exp(-((e - e0) ** 2 + (n - n0) ** 2) / (2 * sigma**2))


def rel_error(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| relative to max |b| (-)."""
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))
