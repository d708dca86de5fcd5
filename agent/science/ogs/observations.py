"""Readings pooled into observation windows; the ambient level."""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from agent.science import ogs_kernels


def estimate_ambient(gas: np.ndarray, quantile: float, noise_floor: float = 0.0) -> float:
    """Robust ambient level: a low quantile of the readings (most readings miss the plume),
    plus `noise_floor` times the normal quantile it sits below the mean of clean-air
    readings (without it, clean air reads ~1.3 floors above 'ambient' at the 10% quantile)."""
    if not len(gas):
        return 0.0
    lift = noise_floor * -NormalDist().inv_cdf(quantile) if 0 < quantile < 0.5 else 0.0
    return float(np.quantile(gas, quantile)) + lift


def ambient_level(gas, sensor, floor_corrected: bool = True) -> float:
    """The ambient in force (sensor units): `sensor.ambient`, or for 'auto' `estimate_ambient`
    of the readings `gas` at sensor.ambient_quantile, lifted by sensor.noise_floor unless
    `floor_corrected` is False (the baselines of sim_harness.methods use the plain quantile)."""
    if sensor.ambient == "auto":
        return estimate_ambient(np.asarray(gas, dtype=float), sensor.ambient_quantile,
                                sensor.noise_floor if floor_corrected else 0.0)
    return float(sensor.ambient)


#: An observation of duration d counts min(1, d / CORRELATION_S) (s): shorter looks
#: average less of the plume's fluctuation.
CORRELATION_S = 15.0
#: A new observation window (and a new hover) when the vehicle moved over MAX_MOVE_M (m)
#: from the window's first reading or the readings paused over MAX_GAP_S (s).
MAX_MOVE_M = 3.0
MAX_GAP_S = 5.0


def window_ids(t_s, east_m, north_m, window_s: float, max_move_m: float = MAX_MOVE_M,
               max_gap_s: float = MAX_GAP_S, start: tuple | None = None
               ) -> tuple[np.ndarray, tuple]:
    """Observation window of each reading (0-based, non-decreasing): a new window when the
    position moved over max_move_m from the window's first reading, the readings paused
    over max_gap_s, or the window has lasted window_s. `start` = the state returned by the
    previous call (window id, first t, first east, first north, last t) to continue it."""
    t, e, n = (np.ascontiguousarray(a, dtype=float) for a in (t_s, east_m, north_m))
    ids = np.empty(len(t), dtype=np.int64)
    wid, t0, e0, n0, tl = start if start is not None else (-1, -np.inf, np.nan, np.nan, -np.inf)
    state = np.array([t0, e0, n0, tl], dtype=float)
    wid = ogs_kernels.window_ids(t, e, n, float(window_s), float(max_move_m),
                                   float(max_gap_s), int(wid), state, ids)
    return ids, (int(wid), float(state[0]), float(state[1]), float(state[2]),
                 float(state[3]))


@dataclass(frozen=True)
class Observations:
    """Readings pooled per window: mean excess g (k,), readings n (k,), weights w (k,),
    mean position east/north (k,) m, duration (k,) s, standard deviation of the readings
    sd (k,) (None: not known)."""

    g: np.ndarray
    n: np.ndarray
    w: np.ndarray
    east: np.ndarray
    north: np.ndarray
    duration_s: np.ndarray
    sd: np.ndarray | None = None

    def fluctuation_intensity(self, floor: float, rho: float, spikes: bool = False
                              ) -> float:
        """The plume's fluctuation intensity where it was seen: the median, over windows
        of at least 2 sensor floors mean excess (with `spikes`, also those whose readings
        spread over 2 floors about a positive mean of at least half a floor: a thin plume
        that came and went), of the readings' standard deviation less the sensor's noise
        (floor, fraction rho), over their mean. NaN without such windows or without sd."""
        if self.sd is None:
            return math.nan
        g = np.asarray(self.g, float)
        seen = g >= 2.0 * floor
        if spikes:
            seen |= (np.asarray(self.sd, float) >= 2.0 * floor) & (g >= 0.5 * floor)
        if not seen.any():
            return math.nan
        var = self.sd[seen] ** 2 - floor**2 - (rho * g[seen]) ** 2
        return float(np.median(np.sqrt(np.maximum(var, 0.0)) / g[seen]))

    @classmethod
    def pool(cls, ids: np.ndarray, t_s, east_m, north_m, excess, correlation_s: float,
             rate_hz: float | None = None) -> Observations:
        ids = np.asarray(ids)
        k = int(ids.max()) + 1 if len(ids) else 0
        cnt = np.bincount(ids, minlength=k).astype(float)
        t = np.asarray(t_s, float)

        def mean(x):
            return np.bincount(ids, weights=np.asarray(x, float), minlength=k) / cnt

        t_lo = np.full(k, np.inf)
        t_hi = np.full(k, -np.inf)
        np.minimum.at(t_lo, ids, t)
        np.maximum.at(t_hi, ids, t)
        dt_read = (1.0 / rate_hz if rate_hz else
                   float(np.median(np.diff(t))) if len(t) > 1 else 1.0)
        dur = t_hi - t_lo + dt_read
        w = np.minimum(1.0, dur / correlation_s) if correlation_s > 0 else np.ones(k)
        g = mean(excess)
        sd = np.sqrt(np.maximum(mean(np.square(excess)) - g * g, 0.0))
        return cls(g, cnt, w, mean(east_m), mean(north_m), dur, sd)


def hover_indices(t_s, east_m, north_m, max_move_m: float = MAX_MOVE_M,
                  max_gap_s: float = MAX_GAP_S) -> list[np.ndarray]:
    """The hovers of readings at times t_s (n,) s and positions east_m, north_m (n,) m:
    `window_ids`' rule without a length limit (runs within max_move_m of the run's first
    reading, gaps under max_gap_s). Index arrays (int64), in time order."""
    ids, _ = window_ids(t_s, east_m, north_m, math.inf, max_move_m, max_gap_s)
    if not len(ids):
        return []
    return np.split(np.arange(len(ids)), np.flatnonzero(np.diff(ids)) + 1)
