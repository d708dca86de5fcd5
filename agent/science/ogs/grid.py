"""The candidate grid and the simulation domain of the OGS. Local east/north m."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.science.fluid import Grid
from agent.science.params import OGSParams


@dataclass(frozen=True)
class CandidateGrid:
    """Candidate source locations: cell centres of a regular grid over the search area.
    Flattened order is row-major over (n_north, n_east)."""

    east: np.ndarray  # (n_east,) m
    north: np.ndarray  # (n_north,) m
    spacing_m: float

    @classmethod
    def over(cls, east_range, north_range, spacing_m: float) -> CandidateGrid:
        def centres(lo, hi):
            n = max(2, int(round((hi - lo) / spacing_m)))
            step = (hi - lo) / n
            return lo + (np.arange(n) + 0.5) * step

        e, n = centres(*east_range), centres(*north_range)
        return cls(e, n, float(e[1] - e[0]))

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.north), len(self.east))

    @property
    def cell_area_m2(self) -> float:
        return float((self.east[1] - self.east[0]) * (self.north[1] - self.north[0]))

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """Flattened candidate (east, north), each (n_north * n_east,)."""
        ee, nn = np.meshgrid(self.east, self.north)
        return ee.ravel(), nn.ravel()

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        def edges(c):
            h = (c[1] - c[0]) / 2
            return np.concatenate([c - h, [c[-1] + h]])

        return edges(self.east), edges(self.north)


def model_grid(params: OGSParams, extra_margin_m: float | None = None) -> Grid:
    """The OGS simulation domain: source at (0, 0), half-widths = site size + margin, so that
    every reading minus every candidate lies inside."""
    (e0, e1), (n0, n1) = params.east_range, params.north_range
    cell = params.model.cell_m
    margin = (params.fence.margin_m if extra_margin_m is None else extra_margin_m) + 2 * cell
    half_e, half_n = (e1 - e0) + margin, (n1 - n0) + margin
    ne, nn = 2 * math.ceil(half_e / cell) + 1, 2 * math.ceil(half_n / cell) + 1
    return Grid(n_east=ne, n_north=nn, cell_m=cell, west_m=-ne * cell / 2,
                south_m=-nn * cell / 2)


def spinup_s(params: OGSParams, wind_speed_mps: float) -> float:
    """How long before the first reading the model's leak starts ('auto': long enough for
    the plume to cross the site twice, 60 s to 600 s)."""
    if params.model.spinup_s != "auto":
        return float(params.model.spinup_s)
    (e0, e1), (n0, n1) = params.east_range, params.north_range
    size = math.hypot(e1 - e0, n1 - n0)
    return float(np.clip(2 * size / max(wind_speed_mps, 0.5), 60.0, 600.0))
