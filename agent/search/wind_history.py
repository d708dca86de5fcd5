"""The wind history of one search: attitude through the wind tracker into windows, the
tilt law refitted in flight (self-calibration), the autopilot's own wind recorded, preferred
or fused, and the whole history re-derived when a refit moves a past window.

Units and frames: vehicle-clock seconds, wind as the vector (east, north) m/s the air moves
toward.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from agent.io.config import WindCfg
from agent.science.wind import (
    WindCalibration,
    WindSegment,
    WindSeries,
    WindTracker,
    calm_debiased,
    segment_wind,
)
from agent.science.wind_calibration import SelfCalibrator, observations_from_log
from agent.search.record import Record
from agent.vehicle.link import Attitude, AutopilotWind, Velocity


def wind_from_log(records: list[dict]) -> WindSeries | None:
    """The wind history the agent used in flight: each logged window's mean held over the
    window; a `wind_history` record (the history re-derived under a new tilt law) replaces
    the windows logged before it. None if the log has no wind windows."""
    windows = _windows_from_log(records)
    if not windows:
        return None
    return _series([(t_a, t_b, e, n) for t_a, t_b, e, n, _ in windows])


def _windows_from_log(records: list[dict]) -> list[tuple]:
    """[(t_start, t_end, east, north, wind record)] of the history in force at the log's end
    (the record None for a window only a `wind_history` record gives)."""
    out: list[tuple] = []
    for r in records:
        if r.get("type") == "wind":
            out.append((r["t_start_s"], r["t_end_s"], r["east_mps"], r["north_mps"], r))
        elif r.get("type") == "wind_history":
            old = {(a, b): rec for a, b, _, _, rec in out}
            out = [(a, b, e, n, old.get((a, b))) for a, b, e, n in r["windows"]]
    return out


def _series(windows: Iterable[tuple[float, float, float, float]]) -> WindSeries:
    """Each window (t_start, t_end, east, north) held over its span."""
    w = list(windows)
    return WindSeries.from_samples([x for a, b, _, _ in w for x in (a, b)],
                                   [e for _, _, e, _ in w for _ in (0, 1)],
                                   [n for _, _, _, n in w for _ in (0, 1)])


@dataclass
class _Window:
    """One window of the wind history: its span (s), what the tracker saw (None for a held
    window), the autopilot's mean wind over it, and the wind the model uses (m/s)."""

    t_start_s: float
    t_end_s: float
    segment: WindSegment | None
    autopilot: tuple[float, float] | None
    east_mps: float
    north_mps: float


class WindHistory:
    """The wind the model uses, window by window (`wind`, a WindSeries held over each
    window), from attitude and the autopilot's wind under `wc` (the `wind` settings). `cal`:
    the tilt law in force (from `wc` at the start)."""

    def __init__(self, wc: WindCfg):
        self.wc = wc
        self.cal = WindCalibration.from_config(wc)
        self.tracker = WindTracker(self.cal, wc.window_s, wc.max_accel_mps2,
                                   math.radians(wc.max_tilt_deg),
                                   settle_speed_mps=wc.settle_speed_mps,
                                   max_tilt_rate_rad_s=math.radians(wc.settle_tilt_rate_dps),
                                   settle_s=wc.settle_s)
        self.calib = SelfCalibrator(self.cal, apply=wc.self_calibrate,
                                    group_s=wc.calibration_group_s)
        self._mismatch_flagged = False
        self.wind = WindSeries.from_samples([], [], [])
        self._autopilot_wind: list[AutopilotWind] = []
        self._windows: list = []  # closed wind windows awaiting the history (close)
        self.history: list[_Window] = []  # every window of self.wind, in time order
        self._attitude_wind: tuple[float, float] | None = None  # the last window's, m/s

    @classmethod
    def from_log(cls, wc: WindCfg, records: list[dict]) -> WindHistory:
        """The wind history a flight log describes: its windows (the last `wind_history`
        record's in force) and the tilt law fitted so far."""
        h = cls(wc)
        h.wind = wind_from_log(records) or h.wind
        h.history = [_Window(a, b, WindSegment.from_dict(r["segment"])
                             if r is not None and isinstance(r.get("segment"), dict) else None,
                             tuple(r["autopilot"]) if r is not None and r.get("autopilot")
                             else None, e, n)
                     for a, b, e, n, r in _windows_from_log(records)]
        h.calib.add(*observations_from_log(records))  # the tilt law fitted so far
        h.calib.refit()
        h.tracker.cal = h.calib.calibration()
        return h

    # ---- read -------------------------------------------------------------------------
    def add_attitude(self, samples: list[tuple[Attitude, Velocity | None]]) -> None:
        """Attitude samples (with the nearest ground velocity) taken in the air."""
        for att, vel in samples:
            self.tracker.add(att.t_s, att.roll_rad, att.pitch_rad, att.yaw_rad,
                             None if vel is None else vel.east_mps,
                             None if vel is None else vel.north_mps)

    def add_autopilot_wind(self, winds: list[AutopilotWind]) -> None:
        self._autopilot_wind.extend(winds)

    # ---- close windows ----------------------------------------------------------------
    def close(self, t_now_s: float) -> tuple[list[Record], bool]:
        """Close the wind windows up to `t_now_s` into the history (the autopilot's estimate
        preferred or fused as `wind.autopilot` says). Returns the records to log and whether
        a refit re-derived the whole history first (a `wind_history` record: the windows
        moved by over `wind.rederive_mps`)."""
        wc = self.wc
        out = self._calibrate(t_now_s)
        rederived = self._rederive_history(t_now_s)
        out += rederived
        for t_a, t_b, w in self._windows:
            # an autopilot wind of exactly 0, 0 is an estimator not running (ArduCopter
            # without drag fusion), not a calm: no estimate (as in the tilt-law fit)
            ap = [x for x in self._autopilot_wind if t_a <= x.t_s < t_b
                  and math.hypot(x.east_mps, x.north_mps) > 1e-3]
            ap_en = (float(np.mean([x.east_mps for x in ap])),
                     float(np.mean([x.north_mps for x in ap]))) if ap else None
            # a held window holds the last window's wind under the law in force (the
            # tracker's own last value may predate the fit)
            if w.segment is not None or self._attitude_wind is None:
                self._attitude_wind = (w.east_mps, w.north_mps)
            (we, wn), src = self._model_wind(self._attitude_wind, ap_en), w.source
            if ap_en is not None and wc.autopilot != "record":
                src = "autopilot" if wc.autopilot == "prefer" else "fused"
            disagree = None
            if ap_en is not None and w.n_used > 0:
                disagree = math.hypot(w.east_mps - ap_en[0], w.north_mps - ap_en[1])
            flagged = disagree is not None and disagree > wc.max_disagreement_mps
            out.append(Record("wind", t_b, dict(
                t_start_s=t_a, t_end_s=t_b, east_mps=we, north_mps=wn, source=src,
                n_samples=w.n_used, n_rejected=w.n_rejected, attitude_east_mps=w.east_mps,
                attitude_north_mps=w.north_mps, autopilot=None if ap_en is None else list(ap_en),
                flagged=flagged, kind=w.kind,
                segment=None if w.segment is None else w.segment.to_dict())))
            if flagged:
                out.append(Record("event", t_b, dict(
                    kind="wind_disagrees", difference_mps=disagree,
                    attitude=[w.east_mps, w.north_mps], autopilot=list(ap_en))))
            # the window's mean holds over the window (same history online and offline)
            self.wind = self.wind.appended(t_a, we, wn).appended(t_b, we, wn)
            self.history.append(_Window(t_a, t_b, w.segment, ap_en, we, wn))
        self._autopilot_wind = [x for x in self._autopilot_wind if x.t_s >= t_now_s]
        return out, bool(rederived)

    def _model_wind(self, attitude: tuple[float, float], ap_en: tuple[float, float] | None
                    ) -> tuple[float, float]:
        """The wind the model uses for a window (m/s): attitude's, or the autopilot's
        preferred or fused as `wind.autopilot` says, its speed debiased for the noise
        `wind.noise_mps` (`calm_debiased`: a wind within its noise is calm)."""
        wc = self.wc
        w = attitude
        if ap_en is not None and wc.autopilot == "prefer":
            w = ap_en
        elif ap_en is not None and wc.autopilot == "fuse":
            w = (attitude[0] + ap_en[0]) / 2, (attitude[1] + ap_en[1]) / 2
        return calm_debiased(w[0], w[1], wc.noise_mps)

    def _rederive_history(self, t_now_s: float) -> list[Record]:
        """Every past window re-derived under the law in force; if one moves by over
        `wind.rederive_mps`, that becomes the history: returns its `wind_history` record
        (else nothing)."""
        if not self.history:
            return []
        cal = self.calib.calibration()
        new, att = [], (0.0, 0.0)
        for h in self.history:
            if h.segment is not None:  # else held: the attitude wind before it holds
                att = segment_wind(h.segment, cal)
            new.append(self._model_wind(att, h.autopilot))
        self._attitude_wind = att
        moved = max(math.hypot(e - h.east_mps, n - h.north_mps)
                    for (e, n), h in zip(new, self.history, strict=True))
        if moved <= self.wc.rederive_mps:
            return []
        for (e, n), h in zip(new, self.history, strict=True):
            h.east_mps, h.north_mps = e, n
        self.wind = _series((h.t_start_s, h.t_end_s, h.east_mps, h.north_mps)
                            for h in self.history)
        return [Record("wind_history", t_now_s, dict(
            k=cal.k, p=cal.p, roll_bias_deg=math.degrees(cal.roll_bias_rad),
            pitch_bias_deg=math.degrees(cal.pitch_bias_rad), max_change_mps=moved,
            windows=[[h.t_start_s, h.t_end_s, h.east_mps, h.north_mps]
                     for h in self.history]))]

    def _calibrate(self, t_now_s: float) -> list[Record]:
        """Close the tracker's windows and refit the tilt law (agent.science.wind_calibration)
        with them and the autopilot's wind; the windows, re-derived with the law flown from
        now on, wait in `_windows`. Returns the fit's records (and a mismatch flag, once)."""
        fit, self._windows = self.calib.update(
            self.tracker.close(t_now_s, partial=True),
            [(x.t_s, x.east_mps, x.north_mps) for x in self._autopilot_wind if x.t_s < t_now_s])
        self.tracker.cal = self.calib.calibration()
        if self.calib.error is not None:
            return [Record("event", t_now_s, dict(
                kind="wind_calibration_error", message=(
                    f"the tilt-law refit failed ({self.calib.error}); the law in force is "
                    "kept")))]
        if fit is None:
            return []
        out = [Record("wind_calibration", t_now_s, dict(
            applied=self.calib.best is fit and self.calib.apply, **fit.summary()))]
        if fit.mismatch and not self._mismatch_flagged:
            self._mismatch_flagged = True
            out.append(Record("event", t_now_s, dict(
                kind="wind_calibration_mismatch", speed_ratio=fit.speed_ratio,
                prior_rms_mps=fit.prior_rms_mps, rms_mps=fit.rms_mps, message=(
                    f"the ground speeds say the configured tilt law reads air speed "
                    f"{1 / fit.speed_ratio:.2f}x too {'high' if fit.speed_ratio < 1 else 'low'}"
                    f"; fitted k {fit.k:.3g} p {fit.p:.3g}"
                    + ("" if self.calib.apply else
                       " (not applied: wind.self_calibrate is false)")))))
        return out

    def calibration_summary(self) -> dict | None:
        """The tilt-law fit for result.json (None before any fit)."""
        fit = self.calib.fit
        if fit is None:
            return None
        return dict(fit.summary(), applied=self.calib.apply and self.calib.best is fit)

    def reading_records(self, t_s: np.ndarray, east_m, north_m, gas: np.ndarray,
                        alt_m: float, transit: bool = False) -> list[Record]:
        """One `reading` record per reading (s; east_m, north_m local m, one place for a
        hover or one per reading; alt_m m), each with the wind the model uses at its time
        (so a replay of the log reproduces the flight); `transit`: read on a leg."""
        out = []
        e, n = (np.broadcast_to(np.asarray(x, float), np.shape(t_s)) for x in (east_m, north_m))
        extra = {"transit": True} if transit else {}
        for t, g, ei, ni in zip(t_s, gas, e, n, strict=True):
            we, wn = self.wind(float(t))
            out.append(Record("reading", float(t), dict(
                east_m=float(ei), north_m=float(ni), alt_m=alt_m, gas=float(g),
                wind_east_mps=we, wind_north_mps=wn, **extra)))
        return out
