"""The gas sensor's own response: a first-order lag, faster rising than decaying.

Real sensors lag (metal-oxide: rise ~3 s, decay ~16 s; NDIR CO2 T90 ~30 s), so a reading
taken at a hover still holds some of what the sensor met on the leg before it. The model
does not undo the lag (a deconvolution amplifies noise); it applies it: every candidate's
predicted concentration along the path actually flown (legs included) is passed through
the same response, and the readings are scored against that lagged prediction
(`agent.science.ogs.OneShotGridSearch` with `sensor.response` set).

Response (per input u(t), reading y(t), time constants in s):
    dy/dt = (u - y) / rise   while u > y   (the reading rises toward more gas)
    dy/dt = (u - y) / decay  while u < y   (it decays toward less)
A time constant of 0 means the reading follows the input at once in that regime; both 0
is an ideal sensor (y = u). Between samples the input is linear in time (piecewise-linear;
a piecewise-constant input is the special case of equal neighbours), and each interval is
solved exactly: within one regime
    y(t) = u(t) - s tau + (y0 - u0 + s tau) exp(-t / tau),   s = du/dt,
and the regime switches at most once per interval, where u - y crosses 0 (at
t_x = tau log(1 + |u0 - y0| / (|s| tau))). The numba kernels are
`sensor_response_kernels`; `sensor_response_reference` is their plain-Python oracle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.science import sensor_response_kernels, sensor_response_reference

#: Longest step (s) between the points at which the prediction is read along the path: a
#: gap between known positions (path samples or readings) is cut into steps no longer than
#: this, the position interpolated linearly (a straight leg at constant speed). 0.25 s is
#: 1/12 of the fastest MOX rise (3 s); the vehicle moves 0.75 m in it at 3 m/s.
MAX_STEP_S = 0.25


@dataclass(frozen=True)
class SensorResponse:
    """First-order rise and decay time constants (s); both 0 = an ideal sensor."""

    rise_s: float = 0.0
    decay_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("rise_s", "decay_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"sensor.response.{name}: got {v!r}; must be a finite "
                                 "number >= 0 (seconds; 0 = instant)")

    @property
    def ideal(self) -> bool:
        return self.rise_s == 0.0 and self.decay_s == 0.0

    @classmethod
    def from_config(cls, sensor) -> SensorResponse:
        """From the config's `sensor` section (its `response` block)."""
        r = sensor.response
        return cls(float(r.rise_s), float(r.decay_s))


@dataclass(frozen=True, eq=False)
class FlightPath:
    """Where the vehicle was between readings: times t_s (p,) (s, vehicle clock, sorted)
    and positions east_m, north_m (p,) (local m). The legs, for the lagged model."""

    t_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray

    def __post_init__(self) -> None:
        for k in ("t_s", "east_m", "north_m"):
            object.__setattr__(self, k, np.atleast_1d(np.asarray(getattr(self, k), float)))
        if not (len(self.t_s) == len(self.east_m) == len(self.north_m)):
            raise ValueError("FlightPath: t_s, east_m and north_m must have one length")
        if np.any(np.diff(self.t_s) < 0):
            raise ValueError("FlightPath.t_s must be non-decreasing")

    def __len__(self) -> int:
        return len(self.t_s)

    @classmethod
    def empty(cls) -> FlightPath:
        return cls(np.zeros(0), np.zeros(0), np.zeros(0))

    def select_before(self, t_s: float) -> FlightPath:
        """The samples at or before t_s (s)."""
        k = int(np.searchsorted(self.t_s, t_s, side="right"))
        return FlightPath(self.t_s[:k], self.east_m[:k], self.north_m[:k])


def _kernels(backend: str):
    return sensor_response_kernels if backend == "numba" else sensor_response_reference


def respond(t_s: np.ndarray, u: np.ndarray, response: SensorResponse,
            y0: np.ndarray | float | None = None, backend: str = "numba") -> np.ndarray:
    """The readings y (p,) or (p, m) of the inputs u (p,) or (p, m) sampled at the times
    t_s (p,) (s, non-decreasing), the input linear between samples; the sensor starts at
    y0 (default: settled on u[0])."""
    t = np.ascontiguousarray(t_s, dtype=float)
    uu = np.asarray(u, dtype=float)
    flat = uu.ndim == 1
    u2 = np.ascontiguousarray(uu[:, None] if flat else uu)
    if len(t) == 0:
        return uu.copy()
    if np.any(np.diff(t) < 0):
        raise ValueError("respond: the times must be non-decreasing")
    y = (u2[0].copy() if y0 is None else
         np.ascontiguousarray(np.broadcast_to(np.asarray(y0, float), u2.shape[1:]).copy()))
    out = np.empty_like(u2)
    _kernels(backend).respond_rows(t, u2, y, u2[0].copy(), float(t[0]),
                                   float(response.rise_s), float(response.decay_s), out)
    return out[:, 0] if flat else out


class ResponseFilter:
    """The response of m inputs (every candidate's prediction), advanced in time order as
    samples arrive: `step(t (p,), u (p, m))` -> readings (p, m). The first sample sets the
    sensor settled on its input (y = u)."""

    def __init__(self, response: SensorResponse, m: int, backend: str = "numba"):
        self.response = response
        self.backend = backend
        self.y = np.zeros(m)
        self.u_prev = np.zeros(m)
        self.t_prev: float | None = None

    def step(self, t_s: np.ndarray, u: np.ndarray, out: np.ndarray | None = None
             ) -> np.ndarray:
        t = np.ascontiguousarray(t_s, dtype=float)
        u = np.ascontiguousarray(u, dtype=float)
        out = np.empty_like(u) if out is None else out
        if len(t) == 0:
            return out
        if self.t_prev is None:
            self.y[:] = u[0]
            self.u_prev[:] = u[0]
            self.t_prev = float(t[0])
        if t[0] < self.t_prev:
            raise ValueError(f"ResponseFilter: sample at t={t[0]} s is before the last "
                             f"one ({self.t_prev} s)")
        self.t_prev = float(_kernels(self.backend).respond_rows(
            t, u, self.y, self.u_prev, float(self.t_prev), float(self.response.rise_s),
            float(self.response.decay_s), out))
        return out


def fill_path(t_s: np.ndarray, east_m: np.ndarray, north_m: np.ndarray,
              t_last: float | None = None, e_last: float = math.nan,
              n_last: float = math.nan, max_step_s: float = MAX_STEP_S
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The points (t, east, north) at which to read the prediction: the given ones (p,)
    (time-sorted) and, in every gap over max_step_s (from the last point (t_last, e_last,
    n_last) if given), evenly spaced ones on the straight line between its ends. Returns
    (t, east, north, index (p,) of each given point in the result)."""
    t = np.asarray(t_s, float)
    e, n = np.asarray(east_m, float), np.asarray(north_m, float)
    if t_last is not None:
        t = np.concatenate([[t_last], t])
        e, n = np.concatenate([[e_last], e]), np.concatenate([[n_last], n])
    if len(t) < 2:  # nothing to fill: no given point, or one and no last point
        k = len(t_s)
        return t[len(t) - k:], e[len(t) - k:], n[len(t) - k:], np.arange(k)
    gaps = np.diff(t)
    cuts = np.maximum(np.ceil(gaps / max_step_s - 1e-9).astype(np.int64), 1)
    cuts[gaps <= 0] = 1
    frac = [np.arange(1, c + 1) / c for c in cuts]  # per gap: its points, end included
    seg = np.repeat(np.arange(len(gaps)), cuts)
    f = np.concatenate(frac)
    tt = t[seg] + f * gaps[seg]
    ee = e[seg] + f * (e[seg + 1] - e[seg])
    nn = n[seg] + f * (n[seg + 1] - n[seg])
    tt[np.cumsum(cuts) - 1] = t[1:]  # the given points exactly
    idx = np.cumsum(cuts) - 1
    if t_last is None:  # the first given point leads
        tt, ee, nn = (np.concatenate([[a[0]], b]) for a, b in ((t, tt), (e, ee), (n, nn)))
        idx = np.concatenate([[0], idx + 1])
    return tt, ee, nn, idx
