"""One interface for every gas-source localization method, scikit-learn style.

    method = SomeMethod(**settings).fit(meas, site)
    method.source()                      # (east_m, north_m), local metres
    method.map()                         # (east centres, north centres, values (n_north, n_east))
    method.next_waypoint(cur_en, fence_box, max_leg_m)   # online use: where to hover next

`meas` is `agent.io.measurements.Measurements` (times, positions, gas, wind and/or attitude);
`site` is a `Site` (search area and the cell size of the maps). Every method turns the
readings into the same `Readings` (`prepare`): excess gas over an ambient level (the
configured one, or the same low quantile OGS uses) and the wind at each reading's time
(the wind columns where given, else one estimate per hover from attitude, exactly as
`agent localize` does). Positions are local east/north metres; wind (east, north) m/s
the air moves toward.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Self

import numpy as np

from agent.io.config import Config, SiteCfg
from agent.io.measurements import Measurements
from agent.localize import wind_series
from agent.science.ogs import CandidateGrid, ambient_level
from agent.science.planner import constrain, reachable_points

Box = tuple[tuple[float, float], tuple[float, float]]


@dataclass(frozen=True)
class Site:
    """The search area (local metres) and the cell size of the maps the methods return."""

    east_range: tuple[float, float]
    north_range: tuple[float, float]
    cell_m: float = 1.0

    def __post_init__(self) -> None:
        (e0, e1), (n0, n1) = self.east_range, self.north_range
        if not (e1 > e0 and n1 > n0 and self.cell_m > 0):
            raise ValueError(f"bad site {self}")
        object.__setattr__(self, "east_range", (float(e0), float(e1)))
        object.__setattr__(self, "north_range", (float(n0), float(n1)))

    @classmethod
    def from_config(cls, cfg: Config, cell_m: float | None = None) -> Site:
        return cls(cfg.east_range, cfg.north_range,
                   float(cell_m if cell_m is not None else cfg.model.candidate_spacing_m))

    @property
    def box(self) -> Box:
        return self.east_range, self.north_range

    def centres(self, cell_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Cell centres covering the site (the same rule as OGS's candidate grid)."""
        g = CandidateGrid.over(self.east_range, self.north_range, cell_m or self.cell_m)
        return g.east, g.north

    def contains(self, east_m, north_m, tol_m: float = 1e-9) -> np.ndarray:
        (e0, e1), (n0, n1) = self.east_range, self.north_range
        e, n = np.asarray(east_m, float), np.asarray(north_m, float)
        return (e >= e0 - tol_m) & (e <= e1 + tol_m) & (n >= n0 - tol_m) & (n <= n1 + tol_m)


def site_config(site: Site, cfg: Config | None = None) -> Config:
    """`cfg` with the search area replaced by the site's. Without a cfg: the defaults, with
    the simulation cell and candidate spacing set to the site's cell size. (Not validated:
    the default start waypoints need not lie inside a small test site.)"""
    base = cfg if cfg is not None else Config()
    out = dataclasses.replace(base, site=dataclasses.replace(
        base.site if cfg is not None else SiteCfg(), east_m=list(site.east_range),
        north_m=list(site.north_range)))
    if cfg is None:
        out = dataclasses.replace(out, model=dataclasses.replace(
            out.model, cell_m=site.cell_m, candidate_spacing_m=site.cell_m))
    return out


@dataclass(frozen=True, eq=False)
class Readings:
    """What every method consumes: (k,) arrays in time order."""

    t_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    gas: np.ndarray  # raw readings, sensor units
    excess: np.ndarray  # gas - ambient
    ambient: float
    wind_east_mps: np.ndarray  # wind at each reading's time
    wind_north_mps: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.size)

    @property
    def xy(self) -> np.ndarray:
        return np.stack([self.east_m, self.north_m], axis=1)


def prepare(meas: Measurements, cfg: Config) -> Readings:
    if len(meas) == 0:
        raise ValueError("no readings")
    ws = wind_series(meas, cfg)
    if len(ws.t_s):
        we = np.interp(meas.t_s, ws.t_s, ws.east_mps)
        wn = np.interp(meas.t_s, ws.t_s, ws.north_mps)
    else:
        we = wn = np.zeros(len(meas))
    amb = ambient_level(meas.gas, cfg.sensor, floor_corrected=False)
    return Readings(meas.t_s.copy(), meas.east_m.copy(), meas.north_m.copy(), meas.gas.copy(),
                    meas.gas - amb, amb, we, wn)


def candidate_points(cur, fence_box: Box, max_leg_m: float, site: Site,
                     spacing_m: float | None = None) -> np.ndarray:
    """Where an acquisition may send the vehicle: lattice points inside the fence and the
    site (the maps cover the site only) within one leg of `cur`, plus `cur` itself and the
    site point nearest to it (leg-clipped: it may fall short of the site). (p, 2)."""
    spacing = spacing_m or max(site.cell_m, max_leg_m / 8.0)
    pts = reachable_points(cur, fence_box, max_leg_m, spacing)
    if len(pts):
        pts = pts[site.contains(pts[:, 0], pts[:, 1])]
    (e0, e1), (n0, n1) = site.box
    near = (float(np.clip(cur[0], e0, e1)), float(np.clip(cur[1], n0, n1)))
    near, _ = constrain(cur, near, fence_box, max_leg_m)
    extra = [near] + ([(float(cur[0]), float(cur[1]))] if site.contains(*cur[:2]) else [])
    return np.vstack([pts, extra]) if len(pts) else np.array(extra, dtype=float)


def constrained(cur, target, fence_box: Box, max_leg_m: float) -> tuple[float, float]:
    """The fence, then the leg (agent.science.planner.constrain)."""
    t, _ = constrain((float(cur[0]), float(cur[1])), (float(target[0]), float(target[1])),
                     fence_box, max_leg_m)
    return t


def lookup(east: np.ndarray, north: np.ndarray, values: np.ndarray, pts: np.ndarray
           ) -> np.ndarray:
    """Nearest-cell value of a map at points (p, 2) (clamped to the map)."""
    ie = np.clip(np.searchsorted(east, pts[:, 0]), 1, len(east) - 1)
    ie -= (pts[:, 0] - east[ie - 1]) < (east[ie] - pts[:, 0])
    jn = np.clip(np.searchsorted(north, pts[:, 1]), 1, len(north) - 1)
    jn -= (pts[:, 1] - north[jn - 1]) < (north[jn] - pts[:, 1])
    return values[jn, ie]


def argmax_point(east: np.ndarray, north: np.ndarray, values: np.ndarray) -> tuple[float, float]:
    jn, ie = np.unravel_index(int(np.argmax(values)), values.shape)
    return float(east[ie]), float(north[jn])


class SourceMethod(ABC):
    """fit(meas, site) -> self; source(); map(); next_waypoint(cur, fence_box, max_leg_m)."""

    name: str = "method"
    site: Site | None = None
    east: np.ndarray  # map cell centres, set by fit()
    north: np.ndarray

    @abstractmethod
    def fit(self, meas: Measurements, site: Site) -> Self:
        """Use every reading in `meas` (sorted by time); return self."""

    def source(self) -> tuple[float, float]:
        """Estimated source, local (east, north) metres: the peak of the map by default."""
        return argmax_point(*self.map())

    def map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(east centres (n_east,), north centres (n_north,), values (n_north, n_east))."""
        self._check()
        return self.east, self.north, self._map_values()

    def _map_values(self) -> np.ndarray:
        """The map's values, for methods that keep `east`, `north` and one grid."""
        raise NotImplementedError(f"{type(self).__name__} must define map() or _map_values()")

    @abstractmethod
    def next_waypoint(self, current_en, fence_box: Box, max_leg_m: float
                      ) -> tuple[float, float]:
        """Next hover point, inside the fence and within one leg of `current_en`."""

    def _check(self) -> None:
        if self.site is None:
            raise RuntimeError(f"{type(self).__name__}: call fit() first")

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name}>"
