"""Wind from a hovering multirotor's attitude, and a dense wind history w(t).

A hovering multirotor tilts into the wind: the horizontal component of its thrust balances
drag. The tilt's azimuth (earth frame, yaw taken out) points upwind; its magnitude maps to
speed through a calibration: a power law `speed = k * tan(tilt)^p` or a monotone table,
after removing the attitude bias read at zero wind. No drag-squared law is assumed.

Conventions: roll/pitch/yaw aerospace ZYX in radians, yaw clockwise from north. Wind is the
vector (east, north) in m/s that the air moves TOWARD. `from_direction_deg` is the
meteorological direction the wind blows FROM, for display only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WindCalibration:
    """Tilt -> speed. Power law unless a table is given. Biases in radians."""

    k: float = 15.3
    p: float = 0.73
    roll_bias_rad: float = float(np.radians(0.15))
    pitch_bias_rad: float = 0.0
    table_tan_tilt: tuple[float, ...] = ()
    table_speed_mps: tuple[float, ...] = ()

    @classmethod
    def from_config(cls, wind_cfg) -> WindCalibration:
        return cls(k=wind_cfg.k, p=wind_cfg.p,
                   roll_bias_rad=float(np.radians(wind_cfg.roll_bias_deg)),
                   pitch_bias_rad=float(np.radians(wind_cfg.pitch_bias_deg)),
                   table_tan_tilt=tuple(np.tan(np.radians(wind_cfg.table_tilt_deg))),
                   table_speed_mps=tuple(float(s) for s in wind_cfg.table_speed_mps))

    def speed(self, tan_tilt: np.ndarray) -> np.ndarray:
        """Wind speed, m/s, from tan(tilt)."""
        tan_tilt = np.maximum(np.asarray(tan_tilt, dtype=float), 0.0)
        if self.table_tan_tilt:
            return np.interp(tan_tilt, self.table_tan_tilt, self.table_speed_mps)
        return self.k * tan_tilt ** self.p

    def tan_tilt(self, speed_mps: np.ndarray) -> np.ndarray:
        """Inverse of `speed` (for simulators and tests)."""
        speed_mps = np.maximum(np.asarray(speed_mps, dtype=float), 0.0)
        if self.table_tan_tilt:
            return np.interp(speed_mps, self.table_speed_mps, self.table_tan_tilt)
        return (speed_mps / self.k) ** (1.0 / self.p)


def thrust_tilt(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal part of the unit thrust vector in the earth frame: (east, north).

    Its norm is sin(tilt); it points where the vehicle leans (upwind when hovering).
    """
    cr, sr = np.cos(roll), np.sin(roll)
    sp = np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    # thrust = -z_body; z_body in NED is the third column of R = Rz(yaw) Ry(pitch) Rx(roll)
    north = -(cy * sp * cr + sy * sr)
    east = -(sy * sp * cr - cy * sr)
    return east, north


def wind_from_attitude(roll, pitch, yaw, cal: WindCalibration
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample wind (east, north) m/s from attitude, biases removed. Arrays or scalars."""
    roll = np.asarray(roll, dtype=float) - cal.roll_bias_rad
    pitch = np.asarray(pitch, dtype=float) - cal.pitch_bias_rad
    e, n = thrust_tilt(roll, pitch, np.asarray(yaw, dtype=float))
    sin_tilt = np.hypot(e, n)
    cos_tilt = np.sqrt(np.maximum(1.0 - sin_tilt**2, 1e-12))
    speed = cal.speed(sin_tilt / cos_tilt)
    with np.errstate(invalid="ignore", divide="ignore"):
        ue = np.where(sin_tilt > 0, -e / sin_tilt, 0.0)
        un = np.where(sin_tilt > 0, -n / sin_tilt, 0.0)
    return speed * ue, speed * un


def attitude_for_wind(wind_east, wind_north, yaw, cal: WindCalibration
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (rad) of a vehicle hovering in this wind at this yaw (biases added).

    The inverse of `wind_from_attitude`, used to synthesise attitude in tests and harness.
    """
    we, wn, yaw = (np.asarray(a, dtype=float) for a in (wind_east, wind_north, yaw))
    speed = np.hypot(we, wn)
    tilt = np.arctan(cal.tan_tilt(speed))
    with np.errstate(invalid="ignore", divide="ignore"):
        ue = np.where(speed > 0, -we / np.where(speed > 0, speed, 1), 0.0)
        un = np.where(speed > 0, -wn / np.where(speed > 0, speed, 1), 0.0)
    # lean direction in the body frame: forward (x) and right (y) components
    fwd = un * np.cos(yaw) + ue * np.sin(yaw)
    right = -un * np.sin(yaw) + ue * np.cos(yaw)
    # yaw removed, thrust = (-sin(pitch)cos(roll), sin(roll)) along (forward, right)
    roll = np.arcsin(np.clip(np.sin(tilt) * right, -1, 1))
    pitch = np.arcsin(np.clip(-np.sin(tilt) * fwd / np.maximum(np.cos(roll), 1e-12), -1, 1))
    return roll + cal.roll_bias_rad, pitch + cal.pitch_bias_rad


@dataclass(frozen=True)
class WindEstimate:
    """Wind over one hover window. (east, north) m/s, toward; t_s the window's mid time."""

    t_s: float
    east_mps: float
    north_mps: float
    n_used: int
    n_rejected: int
    source: str = "attitude"

    @property
    def speed_mps(self) -> float:
        return float(np.hypot(self.east_mps, self.north_mps))

    @property
    def from_direction_deg(self) -> float:
        """Meteorological direction the wind blows FROM, degrees clockwise from north."""
        return from_direction_deg(self.east_mps, self.north_mps)


def from_direction_deg(east_mps: float, north_mps: float) -> float:
    return float(np.degrees(np.arctan2(-east_mps, -north_mps)) % 360.0)


def hover_wind(t_s, roll, pitch, yaw, cal: WindCalibration, *, accel_mps2=None,
               max_accel_mps2: float = 0.5, max_tilt_rad: float = np.radians(35.0)
               ) -> WindEstimate | None:
    """Average wind over a hover window from attitude samples (arrays of equal length).

    Samples taken while accelerating more than `max_accel_mps2` (if `accel_mps2` is given)
    or tilted more than `max_tilt_rad` are rejected. The tilt vectors are averaged (their
    noise cancels at low wind) and then mapped to speed. None if no sample survives.
    """
    t_s, roll, pitch, yaw = (np.asarray(a, dtype=float) for a in (t_s, roll, pitch, yaw))
    r = roll - cal.roll_bias_rad
    p = pitch - cal.pitch_bias_rad
    tilt = np.arccos(np.clip(np.cos(r) * np.cos(p), -1, 1))
    ok = np.isfinite(r) & np.isfinite(p) & np.isfinite(yaw) & (tilt <= max_tilt_rad)
    if accel_mps2 is not None:
        ok &= np.nan_to_num(np.asarray(accel_mps2, dtype=float), nan=np.inf) <= max_accel_mps2
    n_rej = int((~ok).sum())
    if not ok.any():
        return None
    e, n = thrust_tilt(r[ok], p[ok], yaw[ok])
    # tan(tilt) vector: horizontal thrust / vertical thrust
    vert = np.cos(r[ok]) * np.cos(p[ok])
    te, tn = float(np.mean(e / vert)), float(np.mean(n / vert))
    tan_tilt = np.hypot(te, tn)
    speed = float(cal.speed(tan_tilt))
    if tan_tilt > 0:
        we, wn = -te / tan_tilt * speed, -tn / tan_tilt * speed
    else:
        we = wn = 0.0
    return WindEstimate(float(np.mean(t_s[ok])), we, wn, int(ok.sum()), n_rej)


def fit_calibration(roll, pitch, yaw, wind_east, wind_north) -> WindCalibration:
    """Fit bias and power law `speed = k*tan(tilt)^p` from hovers with known wind.

    Inputs are per-hover mean attitudes (rad) and the known wind (m/s). Hovers with speed
    under 0.3 m/s fix the bias (their mean roll/pitch); without any the bias is fitted
    jointly by a small grid search. Needs at least two hovers with wind >= 0.3 m/s.
    """
    roll, pitch, yaw, we, wn = (np.asarray(a, dtype=float)
                                for a in (roll, pitch, yaw, wind_east, wind_north))
    speed = np.hypot(we, wn)
    calm, windy = speed < 0.3, speed >= 0.3
    if windy.sum() < 2:
        raise ValueError("wind calibration needs at least two hovers with wind >= 0.3 m/s")

    def fit_for_bias(br, bp):
        e, n = thrust_tilt(roll[windy] - br, pitch[windy] - bp, yaw[windy])
        vert = np.cos(roll[windy] - br) * np.cos(pitch[windy] - bp)
        tan_t = np.maximum(np.hypot(e, n) / vert, 1e-9)
        x, y = np.log(tan_t), np.log(speed[windy])
        A = np.stack([x, np.ones_like(x)], axis=1)
        (p, logk), *_ = np.linalg.lstsq(A, y, rcond=None)
        resid = float(np.sum((A @ np.array([p, logk]) - y) ** 2))
        return float(np.exp(logk)), float(p), resid

    if calm.any():
        br, bp = float(roll[calm].mean()), float(pitch[calm].mean())
    else:
        grid = np.radians(np.linspace(-2.0, 2.0, 41))
        best = min((fit_for_bias(a, b)[2], a, b) for a in grid for b in grid)
        br, bp = float(best[1]), float(best[2])
    k, p, _ = fit_for_bias(br, bp)
    return WindCalibration(k=k, p=p, roll_bias_rad=br, pitch_bias_rad=bp)


@dataclass(frozen=True)
class WindSeries:
    """Sparse wind samples -> dense w(t) by linear interpolation of the vector components
    (never of angles). Before the first sample the first value holds (the leak was blowing
    before take-off); after the last, the last holds. Empty series = calm."""

    t_s: np.ndarray
    east_mps: np.ndarray
    north_mps: np.ndarray

    @classmethod
    def from_samples(cls, t_s, east, north) -> WindSeries:
        t, e, n = (np.asarray(a, dtype=float).ravel() for a in (t_s, east, north))
        ok = np.isfinite(t) & np.isfinite(e) & np.isfinite(n)
        order = np.argsort(t[ok], kind="stable")
        return cls(t[ok][order], e[ok][order], n[ok][order])

    def __call__(self, t: float) -> tuple[float, float]:
        if len(self.t_s) == 0:
            return 0.0, 0.0
        return (float(np.interp(t, self.t_s, self.east_mps)),
                float(np.interp(t, self.t_s, self.north_mps)))

    def max_speed(self) -> float:
        return float(np.hypot(self.east_mps, self.north_mps).max()) if len(self.t_s) else 0.0

    def appended(self, t_s: float, east: float, north: float) -> WindSeries:
        return WindSeries.from_samples(np.append(self.t_s, t_s), np.append(self.east_mps, east),
                                       np.append(self.north_mps, north))


class WindTracker:
    """Continuous wind from attitude, in fixed windows of the vehicle clock.

    In steady flight the tilt balances drag from the air-relative velocity (wind minus
    ground velocity), so each sample gives wind = tilt-wind + ground velocity. Samples
    taken while accelerating (from successive velocities) or tilted implausibly are
    rejected. `close(t)` returns the windows that ended by `t`, each as an estimate
    stamped with its start and end; `close(t, partial=True)` also closes the one running.
    """

    def __init__(self, cal: WindCalibration, window_s: float = 5.0, max_accel_mps2: float = 0.5,
                 max_tilt_rad: float = np.radians(35.0)):
        self.cal, self.window_s = cal, window_s
        self.max_accel, self.max_tilt = max_accel_mps2, max_tilt_rad
        self._t: list[float] = []
        self._e: list[float] = []
        self._n: list[float] = []
        self._rejected = 0
        self._start: float | None = None
        self._prev_vel = None
        self._last: WindEstimate | None = None

    def add(self, t_s: float, roll: float, pitch: float, yaw: float,
            v_east: float | None, v_north: float | None) -> None:
        if self._start is None:
            self._start = t_s
        accel = 0.0
        if v_east is not None and self._prev_vel is not None:
            tp, ve, vn = self._prev_vel
            if t_s > tp:
                accel = float(np.hypot(v_east - ve, v_north - vn) / (t_s - tp))
        if v_east is not None:
            self._prev_vel = (t_s, v_east, v_north)
        r, p = roll - self.cal.roll_bias_rad, pitch - self.cal.pitch_bias_rad
        tilt = float(np.arccos(np.clip(np.cos(r) * np.cos(p), -1, 1)))
        finite = all(np.isfinite(x) for x in (roll, pitch, yaw))
        if not finite or tilt > self.max_tilt or accel > self.max_accel or v_east is None:
            self._rejected += 1
            return
        we, wn = wind_from_attitude(roll, pitch, yaw, self.cal)
        self._t.append(t_s)
        self._e.append(float(we) + v_east)
        self._n.append(float(wn) + v_north)

    def close(self, t_s: float, partial: bool = False) -> list[tuple[float, float, WindEstimate]]:
        """[(t_start, t_end, estimate)] for windows ended by t_s (and the running one)."""
        out = []
        while self._start is not None:
            end = self._start + self.window_s
            if end > t_s:
                if not (partial and t_s > self._start):
                    break
                end = t_s
            t = np.asarray(self._t)
            sel = t < end  # samples arrive in time order, all >= the window start
            if sel.any():
                e, n = np.asarray(self._e), np.asarray(self._n)
                est = WindEstimate(float(t[sel].mean()), float(e[sel].mean()),
                                   float(n[sel].mean()), int(sel.sum()), self._rejected)
                self._last = est
                out.append((self._start, end, est))
                self._t, self._e, self._n = list(t[~sel]), list(e[~sel]), list(n[~sel])
            elif self._last is not None:
                # no usable sample: the last value holds, said explicitly so that the
                # history replayed from the log is the one used in flight
                out.append((self._start, end, WindEstimate(
                    0.5 * (self._start + end), self._last.east_mps, self._last.north_mps, 0,
                    self._rejected, source="held")))
            self._rejected = 0
            self._start = end
        return out
