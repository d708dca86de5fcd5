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

import dataclasses
from collections import deque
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
class WindSegment:
    """What one window of usable samples saw, independent of any calibration.

    `tan_east`/`tan_north`: mean raw tan(tilt) vector in the earth frame (horizontal thrust
    over vertical thrust, attitude bias NOT removed; it points where the vehicle leans).
    `yaw_rad`: circular mean yaw. `ground_*`: mean ground velocity, m/s. `spread_mps`: the
    standard deviation of the per-sample wind within the window (noise, gusts), m/s.
    """

    t_start_s: float
    t_end_s: float
    kind: str  # "hover" (settled) or "transit" (steady leg)
    n: int
    tan_east: float
    tan_north: float
    yaw_rad: float
    ground_east_mps: float
    ground_north_mps: float
    spread_mps: float

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> WindSegment:
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls)})


def bias_tan_earth(cal: WindCalibration, yaw_rad) -> tuple[np.ndarray, np.ndarray]:
    """The attitude bias as a tan(tilt) vector in the earth frame (east, north) at this yaw
    (first order in the bias, which is under a degree)."""
    fwd, right = -np.tan(cal.pitch_bias_rad), np.tan(cal.roll_bias_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    return fwd * sy + right * cy, fwd * cy - right * sy


def air_velocity(tan_east, tan_north, yaw_rad, cal: WindCalibration
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle velocity relative to the air (east, north) m/s from a raw tan(tilt) vector:
    the vehicle leans toward where it moves through the air."""
    be, bn = bias_tan_earth(cal, yaw_rad)
    te, tn = np.asarray(tan_east, float) - be, np.asarray(tan_north, float) - bn
    tan = np.hypot(te, tn)
    speed = cal.speed(tan)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (np.where(tan > 0, speed * te / np.where(tan > 0, tan, 1), 0.0),
                np.where(tan > 0, speed * tn / np.where(tan > 0, tan, 1), 0.0))


def segment_wind(seg: WindSegment, cal: WindCalibration) -> tuple[float, float]:
    """Wind (east, north) m/s over a segment: ground velocity minus air velocity."""
    ae, an = air_velocity(seg.tan_east, seg.tan_north, seg.yaw_rad, cal)
    return float(seg.ground_east_mps - ae), float(seg.ground_north_mps - an)


@dataclass(frozen=True)
class WindEstimate:
    """Wind over one window. (east, north) m/s, toward; t_s the mean time of its samples.
    `kind`: hover (settled), transit (steady leg) or held (no usable sample); `segment`
    the window's raw attitude and ground velocity (for the in-flight calibration)."""

    t_s: float
    east_mps: float
    north_mps: float
    n_used: int
    n_rejected: int
    source: str = "attitude"
    kind: str = "hover"
    segment: WindSegment | None = None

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


def calm_debiased(east_mps: float, north_mps: float, sd_mps: float) -> tuple[float, float]:
    """A measured wind (east, north) m/s with its speed debiased for its noise: with
    independent errors of `sd_mps` per component, E|w_measured|^2 = |w|^2 + 2 sd^2, so the
    speed becomes sqrt(max(0, |w|^2 - 2 sd^2)), the direction kept. A wind within its own
    noise (under sqrt(2) sd) is calm, 0: its direction is noise, and a model advecting the
    plume with it skews the plume over ~2D/|w| (D 1.5 m^2/s, 0.2 m/s: 15 m). A strong wind
    barely changes (2.5 m/s, sd 0.2: -0.6%)."""
    m2 = east_mps * east_mps + north_mps * north_mps
    if sd_mps <= 0.0 or m2 <= 0.0:
        return float(east_mps), float(north_mps)
    f = float(np.sqrt(max(0.0, 1.0 - 2.0 * sd_mps * sd_mps / m2)))
    return float(east_mps) * f, float(north_mps) * f


def _angle_diff(a: float, b: float) -> float:
    return float((a - b + np.pi) % (2 * np.pi) - np.pi)


class WindTracker:
    """Continuous wind from attitude, in windows of the vehicle clock.

    In steady flight the tilt balances drag from the air-relative velocity, so each sample
    gives wind = ground velocity - air velocity(tilt). A sample is usable only while the
    vehicle is steady: acceleration and tilt rate (each from the means of the last two
    `baseline_s`) at most `max_accel_mps2` and `max_tilt_rate_rad_s`, tilt plausible; its
    state is hover (ground speed under `settle_speed_mps`, all of it held for `settle_s`) or
    transit. A window
    holds samples of one state and one heading; it ends after `window_s` or where the
    vehicle left that state (its first rejected sample). The braking transient on arrival
    thus belongs to the hover window that follows it: every reading of a hover is paired
    with that hover's settled attitude, never with the transient.

    `settle_speed_mps=0, max_tilt_rate_rad_s=inf, settle_s=0` is the ungated tracker
    (windows by time only, samples rejected on acceleration and tilt alone).
    `close(t)` returns the windows ended by t; `close(t, partial=True)` also the running one.
    """

    max_turn_rad = float(np.radians(15.0))  # a heading change starts a new window

    def __init__(self, cal: WindCalibration, window_s: float = 5.0, max_accel_mps2: float = 0.5,
                 max_tilt_rad: float = np.radians(35.0), *, settle_speed_mps: float = 0.3,
                 max_tilt_rate_rad_s: float = np.radians(3.0), settle_s: float = 1.0,
                 baseline_s: float = 0.5):
        self.cal, self.window_s = cal, window_s
        self.max_accel, self.max_tilt = max_accel_mps2, max_tilt_rad
        self.settle_speed, self.max_rate = settle_speed_mps, max_tilt_rate_rad_s
        self.settle_s, self.baseline_s = settle_s, baseline_s
        self._hist: deque = deque()  # (t, v_east, v_north, thrust_east, thrust_north)
        self._run: tuple[str, float] | None = None  # (state, since) while quiet
        self._buf: list[tuple[float, ...]] = []
        self._kind: str | None = None
        self._yaw0 = 0.0
        self._end: float | None = None
        self._t_break: float | None = None
        self._t_prev: float | None = None
        self._rejected = 0
        self._start: float | None = None
        self._done: list[tuple[float, float, WindEstimate]] = []
        self._last: WindEstimate | None = None

    def _classify(self, t_s, roll, pitch, yaw, ve, vn) -> str | None:
        """The sample's state (hover or transit) if usable, else None."""
        if ve is None or not all(np.isfinite(x) for x in (roll, pitch, yaw, ve, vn)):
            self._run = None
            return None
        e, n = (float(x) for x in thrust_tilt(roll, pitch, yaw))
        h, b = self._hist, self.baseline_s
        h.append((t_s, ve, vn, e, n))
        while h and h[0][0] <= t_s - 2 * b:
            h.popleft()
        # rates from the means of the last two baselines (noise averages out)
        a = np.asarray(h)
        new, old = a[a[:, 0] > t_s - b], a[a[:, 0] <= t_s - b]
        r, p = roll - self.cal.roll_bias_rad, pitch - self.cal.pitch_bias_rad
        tilt = float(np.arccos(np.clip(np.cos(r) * np.cos(p), -1, 1)))
        quiet = len(old) > 0 and tilt <= self.max_tilt
        if quiet:
            d = new.mean(axis=0) - old.mean(axis=0)
            dt = max(d[0], 1e-9)
            quiet = (np.hypot(d[1], d[2]) <= self.max_accel * dt
                     and np.hypot(d[3], d[4]) <= self.max_rate * dt)
        state = "hover" if np.hypot(ve, vn) < self.settle_speed else "transit"
        if not quiet:
            self._run = None
            return None
        if self._run is None or self._run[0] != state:
            self._run = (state, t_s)
        # a leg is steady once its rates are (legs are short); a hover must also settle
        settle = self.settle_s if state == "hover" else 0.0
        return state if t_s - self._run[1] >= settle else None

    def add(self, t_s: float, roll: float, pitch: float, yaw: float,
            v_east: float | None, v_north: float | None) -> None:
        """One attitude sample (rad) with the ground velocity (m/s) nearest in time."""
        if self._t_prev is not None and t_s <= self._t_prev:
            return  # a repeated or out-of-order sample
        self._t_prev = t_s
        if self._start is None:
            self._start = t_s
        state = self._classify(t_s, roll, pitch, yaw, v_east, v_north)
        if state is None:
            self._rejected += 1
            if self._buf and self._t_break is None:
                self._t_break = t_s
            return
        if self._buf:
            if state != self._kind or abs(_angle_diff(yaw, self._yaw0)) > self.max_turn_rad:
                self._finish_at_break(self._t_break if self._t_break is not None else t_s)
            elif self._end is not None and t_s >= self._end:
                self._finish(self._end)
        if not self._buf:
            self._kind, self._yaw0 = state, yaw
            self._end = max(self._start + self.window_s, t_s + 0.5 * self.window_s)
        self._t_break = None
        vert = np.cos(roll) * np.cos(pitch)
        e, n = thrust_tilt(roll, pitch, yaw)
        we, wn = wind_from_attitude(roll, pitch, yaw, self.cal)
        self._buf.append((t_s, float(e / vert), float(n / vert), yaw, v_east, v_north,
                          float(we) + v_east, float(wn) + v_north))

    def _finish_at_break(self, end: float) -> None:
        """End the window where the vehicle left its state. The rates are means over
        baseline_s and notice a change up to half of it late, so the samples just before
        the break are the transient's onset: dropped. If none is left, the window stays open
        (empty): the gap goes to the next window."""
        keep = [x for x in self._buf if x[0] < end - 0.5 * self.baseline_s]
        self._rejected += len(self._buf) - len(keep)
        self._buf = keep
        if keep:
            self._finish(end)
        else:
            self._kind, self._end, self._t_break = None, None, None

    def _finish(self, end: float) -> None:
        a = np.asarray(self._buf)
        t, te, tn, yaw, ve, vn, we, wn = a.T
        spread = float(np.sqrt(0.5 * (we.var() + wn.var())))
        seg = WindSegment(float(self._start), float(end), str(self._kind), len(a),
                          float(te.mean()), float(tn.mean()),
                          float(np.arctan2(np.sin(yaw).mean(), np.cos(yaw).mean())),
                          float(ve.mean()), float(vn.mean()), spread)
        e, n = segment_wind(seg, self.cal)
        est = WindEstimate(float(t.mean()), e, n, len(a), self._rejected, kind=seg.kind,
                           segment=seg)
        self._done.append((float(self._start), float(end), est))
        self._last = est
        self._buf, self._kind, self._end, self._t_break = [], None, None, None
        self._rejected = 0
        self._start = end

    def close(self, t_s: float, partial: bool = False) -> list[tuple[float, float, WindEstimate]]:
        """[(t_start, t_end, estimate)] for windows ended by t_s (and the running one)."""
        if self._buf and self._t_break is not None and t_s >= self._t_break:
            self._finish_at_break(self._t_break)
        if self._buf and self._end is not None and t_s >= self._end:
            self._finish(self._end)
        if partial and self._start is not None and t_s > self._start + 1e-6:
            if self._buf:
                self._finish(t_s)
            elif self._last is not None:
                # no usable sample: the last value holds, said explicitly so that the
                # history replayed from the log is the one used in flight
                self._done.append((self._start, t_s, WindEstimate(
                    0.5 * (self._start + t_s), self._last.east_mps, self._last.north_mps, 0,
                    self._rejected, source="held", kind="held")))
                self._rejected = 0
                self._start = t_s
        out, self._done = self._done, []
        return out
