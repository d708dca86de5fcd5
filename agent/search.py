"""The search core: wind, estimate, convergence and the next target, with no vehicle.

Synchronous and free of I/O: the mission loop feeds it attitude, the autopilot's wind and
each hover's readings, appends the records it returns to the flight log, and asks it
whether the search has converged and where to fly next. `Search.replay` rebuilds the same
state from a flight log, so `agent fly --resume`, `agent localize` on a flight.jsonl and
`agent plan --log` compute exactly what the flight computed.

Units and frames: local east/north metres about site.origin, vehicle-clock seconds, wind as
the vector (east, north) m/s the air moves toward.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from agent.io.config import Config
from agent.io.flightlog import measurements_from_log, path_from_log
from agent.io.measurements import Measurements
from agent.io.model_params import model_params
from agent.science import convergence
from agent.science.coarse_to_fine import (
    Blocks,
    coarse_config,
    online_config,
    posterior_refined,
    refine_factor,
)
from agent.science.meander import MeanderOGS
from agent.science.ogs import (
    OneShotGridSearch,
    Posterior,
    SearchGrid,
    exclusion_probability,
    log_marginal,
    plume_summary,
)
from agent.science.physics import PhysicsEnsemble, is_ensemble
from agent.science.planner import Choice, choose_next
from agent.science.sensor_response import FlightPath
from agent.science.wind import (
    WindCalibration,
    WindSegment,
    WindSeries,
    WindTracker,
    calm_debiased,
    segment_wind,
)
from agent.science.wind_calibration import SelfCalibrator, observations_from_log
from agent.vehicle.link import Attitude, AutopilotWind, Velocity


@dataclass(frozen=True)
class Record:
    """A flight-log record for the caller to append: `type`, vehicle time, fields."""

    type: str
    t_s: float
    fields: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Verdict:
    """After an update: `converged` (stop, with `reason`), or `confirm` (the rule holds but
    no reading is near the estimate: fly there first), or neither (search on)."""

    converged: bool = False
    confirm: bool = False
    reason: str = ""
    nearest_reading_m: float | None = None


def start_ogs(cfg: Config, t_first_s: float, wind: WindSeries,
              backend: str = "numba", *, points: tuple[np.ndarray, np.ndarray] | None = None
              ) -> OneShotGridSearch:
    """The one OGS bootstrap: the simulation starts at the first reading's time with the wind
    of that moment (its speed sets the spin-up). `points`: custom candidates (east, north)."""
    first = wind(float(t_first_s))
    if points is None and cfg.model.meander_sd_deg > 0 and not is_ensemble(cfg):
        return MeanderOGS(cfg, float(t_first_s), first_wind_mps=math.hypot(*first),
                          backend=backend)
    if points is None and is_ensemble(cfg):
        return PhysicsEnsemble(cfg, float(t_first_s), first_wind_mps=math.hypot(*first),
                               backend=backend)
    return OneShotGridSearch(cfg, float(t_first_s), first_wind_mps=math.hypot(*first),
                             backend=backend, points=points)


def estimate(cfg: Config, meas: Measurements, wind: WindSeries, backend: str = "numba",
             progress: Callable[[list[np.ndarray]], Iterable[np.ndarray]] | None = None,
             refine: bool = False, path: FlightPath | None = None
             ) -> tuple[OneShotGridSearch, Posterior]:
    """One OGS run over every reading of `meas` (time-sorted) in the wind history `wind`.
    `progress` wraps the chunks of reading indices the simulation advances through (a
    progress bar, once per pass); the result does not depend on the chunking, since the
    simulation only moves forward. `refine` (offline): above model.coarse_to_fine_candidates
    candidates, two passes (`coarse_to_fine`); the OGS returned is then the fine pass's,
    over the refined candidates only (its posterior() refuses). Without `refine` (what a
    flight computed: replay, plan --log, the harness) the candidates are the flight's,
    `online_config`. `path`: where the vehicle was between readings (the legs), carried
    by the lagged model when sensor.response is set (else unused)."""
    if len(meas) == 0:
        raise ValueError("no readings to localize from")
    f = refine_factor(model_params(cfg)) if refine else 0
    if f:
        return coarse_to_fine(cfg, meas, wind, f, backend, progress, path)
    params = model_params(cfg) if refine else online_config(model_params(cfg))
    ogs = start_ogs(params, float(meas.t_s[0]), wind, backend)
    _feed(ogs, meas, wind, progress, path)
    return ogs, ogs.posterior()


def _feed(ogs: OneShotGridSearch, meas: Measurements, wind: WindSeries,
          progress: Callable[[list[np.ndarray]], Iterable[np.ndarray]] | None,
          path: FlightPath | None = None) -> None:
    if progress is None:
        feed(ogs, meas.t_s, meas.east_m, meas.north_m, meas.gas, wind, path)
        return
    chunks = np.array_split(np.arange(len(meas)), min(len(meas), 40))
    bounds = [meas.t_s[c[0]] for c in chunks[1:]] + [math.inf]
    for idx, t_next in zip(progress(chunks), bounds, strict=True):
        # the path samples before this chunk's last reading (or the next chunk's first)
        part = None
        if path is not None and len(path):
            lo = 0 if idx[0] == 0 else np.searchsorted(path.t_s, meas.t_s[idx[0]], "left")
            hi = np.searchsorted(path.t_s, t_next, "left")
            part = FlightPath(path.t_s[lo:hi], path.east_m[lo:hi], path.north_m[lo:hi])
        feed(ogs, meas.t_s[idx], meas.east_m[idx], meas.north_m[idx], meas.gas[idx], wind,
             part)


def feed(ogs: OneShotGridSearch, t_s, east_m, north_m, gas, wind,
         path: FlightPath | None = None) -> None:
    """Readings (sorted) and the path samples among them into `ogs`, in time order (a path
    sample at a reading's time goes first). Without sensor.response the path is unused."""
    t_s, east_m, north_m, gas = (np.atleast_1d(np.asarray(a, float))
                                 for a in (t_s, east_m, north_m, gas))
    if path is None or not len(path) or ogs.response.ideal:
        ogs.add_readings(t_s, east_m, north_m, gas, wind)
        return
    at = np.searchsorted(t_s, path.t_s, side="left")  # path sample i goes before reading at[i]
    start = 0
    for k in np.unique(at):
        if k > start:
            ogs.add_readings(t_s[start:k], east_m[start:k], north_m[start:k], gas[start:k],
                             wind)
            start = int(k)
        sel = at == k
        ogs.add_path(path.t_s[sel], path.east_m[sel], path.north_m[sel], wind)
    if start < len(t_s):
        ogs.add_readings(t_s[start:], east_m[start:], north_m[start:], gas[start:], wind)


def coarse_to_fine(cfg: Config, meas: Measurements, wind: WindSeries, factor: int,
                   backend: str = "numba",
                   progress: Callable[[list[np.ndarray]], Iterable[np.ndarray]] | None = None,
                   path: FlightPath | None = None) -> tuple[OneShotGridSearch, Posterior]:
    """Two OGS passes over the same readings: pass 1 scores the centroids of `factor` x
    `factor` blocks of the fine candidates on a coarser simulation (`coarse_config`);
    pass 2, the full simulation, the fine candidates of the blocks holding REFINE_MASS of
    pass 1's posterior, dilated by REFINE_DILATE blocks (at most
    model.coarse_to_fine_candidates of them). Outside, each fine candidate keeps its
    block's coarse score (`posterior_refined`). Posterior.extra['coarse_to_fine'] says
    what was refined."""
    grid = SearchGrid.over(cfg.east_range, cfg.north_range, cfg.model.candidate_spacing_m)
    blocks = Blocks.of(grid, factor)
    t0 = float(meas.t_s[0])
    coarse = start_ogs(coarse_config(model_params(cfg), factor), t0, wind, backend,
                       points=(blocks.east, blocks.north))
    _feed(coarse, meas, wind, progress, path)
    ambient = coarse.ambient()
    obs = coarse.observations(ambient)  # the readings' windows: the same in both passes
    m_coarse = coarse.matrix()
    ll_coarse = coarse.score(m_coarse, obs)
    # as OneShotGridSearch.posterior: an intermittent plume's p_leak from unweighed scores
    plume = plume_summary(obs, model_params(cfg))
    intermittent = plume["intermittent"]
    ev_coarse = coarse.score(m_coarse, obs, weigh=False) if intermittent else None
    levels, rate, n_obs = coarse.levels, coarse.min_release_rate, coarse.n_observations
    t_win = coarse.window_starts()
    del coarse  # its simulation and buffers, before the second
    mask, mass_in, truncated = blocks.region(log_marginal(ll_coarse),
                                             max_fine=cfg.model.coarse_to_fine_candidates)
    refined = np.flatnonzero(mask[blocks.parent])
    ee, nn = grid.points()
    fine = start_ogs(model_params(cfg), t0, wind, backend, points=(ee[refined], nn[refined]))
    del ee, nn
    _feed(fine, meas, wind, progress, path)
    m_fine = fine.matrix()
    ll_fine = fine.score(m_fine, obs)
    evidence = (fine.score(m_fine, obs, weigh=False), ev_coarse) if intermittent else None

    def exclusion() -> np.ndarray:
        p = model_params(cfg)
        out = exclusion_probability(m_coarse, obs, rate, p, backend, t_s=t_win)[blocks.parent]
        out[refined] = exclusion_probability(m_fine, obs, rate, p, backend, t_s=t_win)
        return out

    m = cfg.model
    info = {"factor": factor, "coarse_spacing_m": blocks.spacing_m,
            "coarse_cell_m": coarse_config(model_params(cfg), factor).model.cell_m,
            "coarse_candidates": int(blocks.count.size), "refined_candidates": int(refined.size),
            "refined_fraction": refined.size / blocks.parent.size,
            "coarse_mass_refined": mass_in, "truncated": truncated,
            "outside": "each fine candidate holds its coarse block's score"}
    return fine, posterior_refined(blocks, refined, ll_fine, ll_coarse, levels, ambient,
                                   len(meas), prior_leak=m.prior_leak, detect_p=m.detect_p,
                                   min_readings=m.min_readings, exclusion=exclusion,
                                   n_observations=n_obs, evidence=evidence,
                                   extra={"coarse_to_fine": info, "plume": plume})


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


class Search:
    """The state of one search. `cal`: the tilt law in force (from `cfg.wind` by default)."""

    def __init__(self, cfg: Config, backend: str = "numba"):
        w = cfg.wind
        self.cfg, self.backend = cfg, backend
        self.cal = WindCalibration.from_config(w)
        self.tracker = WindTracker(self.cal, w.window_s, w.max_accel_mps2,
                                   math.radians(w.max_tilt_deg),
                                   settle_speed_mps=w.settle_speed_mps,
                                   max_tilt_rate_rad_s=math.radians(w.settle_tilt_rate_dps),
                                   settle_s=w.settle_s)
        self.calib = SelfCalibrator(self.cal, apply=w.self_calibrate,
                                    group_s=w.calibration_group_s)
        self._mismatch_flagged = False
        self.wind = WindSeries.from_samples([], [], [])
        self.ogs: OneShotGridSearch | None = None
        self.post: Posterior | None = None
        self.map_history: list[tuple[float, float]] = []
        self.confirm = False  # the next target tests the estimate (rule confirm)
        self._autopilot_wind: list[AutopilotWind] = []
        self._windows: list = []  # closed wind windows awaiting the history (close_wind)
        self.history: list[_Window] = []  # every window of self.wind, in time order
        self._attitude_wind: tuple[float, float] | None = None  # the last window's, m/s
        self._rerun = False  # the wind history changed under the estimate: re-run it
        self._before: tuple[Posterior | None, int, int] = (None, 0, 0)  # before the hover
        self.tests: list[convergence.PredictiveCheck] = []  # out-of-sample hover checks
        # where the vehicle was between hovers (sensor.response set: the lagged model's path)
        self.path: list[tuple[float, float, float]] = []
        self._path_fed = 0  # path samples already in self.ogs

    # ---- read -------------------------------------------------------------------------
    def add_attitude(self, samples: list[tuple[Attitude, Velocity | None]]) -> None:
        """Attitude samples (with the nearest ground velocity) taken in the air."""
        for att, vel in samples:
            self.tracker.add(att.t_s, att.roll_rad, att.pitch_rad, att.yaw_rad,
                             None if vel is None else vel.east_mps,
                             None if vel is None else vel.north_mps)

    def add_autopilot_wind(self, winds: list[AutopilotWind]) -> None:
        self._autopilot_wind.extend(winds)

    # ---- estimate the wind ------------------------------------------------------------
    def close_wind(self, t_now_s: float) -> list[Record]:
        """Close the wind windows up to `t_now_s` into the wind history (the autopilot's
        estimate preferred or fused as `wind.autopilot` says); the records to log. A refit
        that moves a past window by over `wind.rederive_mps` first re-derives the whole
        history with the new law (a `wind_history` record) and the next update re-runs the
        estimate over every reading."""
        wc = self.cfg.wind
        out = self._calibrate(t_now_s)
        out += self._rederive_history(t_now_s)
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
        return out

    def _model_wind(self, attitude: tuple[float, float], ap_en: tuple[float, float] | None
                    ) -> tuple[float, float]:
        """The wind the model uses for a window (m/s): attitude's, or the autopilot's
        preferred or fused as `wind.autopilot` says, its speed debiased for the noise
        `wind.noise_mps` (a wind within its noise is calm: PX4 SIH in zero wind read
        0.1-0.5 m/s after the fit, and advecting the model's plume with it put a source
        6-12 m off in replays)."""
        wc = self.cfg.wind
        w = attitude
        if ap_en is not None and wc.autopilot == "prefer":
            w = ap_en
        elif ap_en is not None and wc.autopilot == "fuse":
            w = (attitude[0] + ap_en[0]) / 2, (attitude[1] + ap_en[1]) / 2
        return calm_debiased(w[0], w[1], wc.noise_mps)

    def _rederive_history(self, t_now_s: float) -> list[Record]:
        """Every past window re-derived under the law in force; if one moves by over
        `wind.rederive_mps`, that becomes the history (and the estimate is re-run at the
        next update). Why: the windows before the first fit used the configured law, on
        another airframe 2x off (PX4 SIH: hovers 1-1.5 m/s, legs 4 m/s in zero wind), and a
        model advecting the plume with them misplaced the source by 13 m."""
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
        if moved <= self.cfg.wind.rederive_mps:
            return []
        for (e, n), h in zip(new, self.history, strict=True):
            h.east_mps, h.north_mps = e, n
        self.wind = _series((h.t_start_s, h.t_end_s, h.east_mps, h.north_mps)
                            for h in self.history)
        self._rerun = self.ogs is not None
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

    def reading_records(self, t_s: np.ndarray, east_m: float, north_m: float,
                        gas: np.ndarray) -> list[Record]:
        """One `reading` record per reading of a hover, each with the wind the model uses at
        its time (so a replay of the log reproduces the flight)."""
        alt = self.cfg.flight.altitude_m
        out = []
        for t, g in zip(t_s, gas, strict=True):
            we, wn = self.wind(float(t))
            out.append(Record("reading", float(t), dict(
                east_m=east_m, north_m=north_m, alt_m=alt, gas=float(g), wind_east_mps=we,
                wind_north_mps=wn)))
        return out

    # ---- simulate and score -----------------------------------------------------------
    @property
    def ogs_response_ideal(self) -> bool:
        """No sensor.response: the model needs no path between hovers."""
        r = self.cfg.sensor.response
        return r.rise_s == 0.0 and r.decay_s == 0.0

    def add_path(self, t_s, east_m, north_m) -> None:
        """Positions flown between hovers (s, local m; time-sorted, after the last hover's
        readings): the lagged model carries its prediction along them."""
        self.path.extend(zip(map(float, t_s), map(float, east_m), map(float, north_m),
                             strict=True))

    def _path_since(self, k: int, t_after: float | None) -> FlightPath:
        """The path samples from the k-th on, those before t_after dropped (s)."""
        p = np.asarray(self.path[k:], float).reshape(-1, 3)
        if t_after is not None:
            p = p[p[:, 0] >= t_after]
        return FlightPath(p[:, 0], p[:, 1], p[:, 2])

    def update(self, t_s: np.ndarray, east_m: np.ndarray, north_m: np.ndarray,
               gas: np.ndarray) -> Posterior:
        """Advance the simulation to the latest reading and score every candidate."""
        if self._rerun and self.ogs is not None:  # the same readings in the new history
            old = self.ogs
            self.ogs = start_ogs(online_config(model_params(self.cfg)), float(old.t[0]), self.wind,
                                 self.backend)
            feed(self.ogs, old.t, old.east, old.north, old.gas, self.wind,
                 self._path_since(0, None).select_before(float(old.t[-1])))
        self._rerun = False
        if self.ogs is None:
            self.ogs = start_ogs(online_config(model_params(self.cfg)), float(t_s[0]),
                                 self.wind,
                                 self.backend)
        # the estimate this hover tests, and where its readings and windows start
        self._before = (self.post, self.ogs.n, self.ogs.n_observations)
        last = float(self.ogs.t[-1]) if self.ogs.n else None
        path = self._path_since(self._path_fed, last).select_before(float(t_s[0]))
        self._path_fed = len(self.path)
        feed(self.ogs, t_s, east_m, north_m, gas, self.wind, path)
        self.post = self.ogs.posterior()
        self.map_history.append((self.post.map_east_m, self.post.map_north_m))
        self._test_last_hover()
        return self.post

    def detection(self) -> convergence.Detection:
        """Leak detected so far (agent.science.convergence.detect on every reading)."""
        gas = np.asarray(self.ogs.gas if self.ogs is not None else [])
        amb = self.post.ambient if self.post is not None else 0.0
        return convergence.detect(gas, amb, self.cfg.sensor.noise_floor)

    def _test_last_hover(self) -> None:
        """Out-of-sample check of the last hover: what the estimate before it predicted
        there (its fitted release, the wind actually flown) against what it saw."""
        o, post, (prev, k0, w0) = self.ogs, self.post, self._before
        if prev is None or o.n <= k0 or o.n_observations <= w0:
            return
        j = int(np.argmax(prev.posterior.ravel()))
        pred = float(prev.release_scale.ravel()[j] * o.matrix()[w0:, j].mean())
        obs = float(np.mean(o.gas[k0:]) - post.ambient)
        floor = self.cfg.sensor.noise_floor
        self.tests.append(convergence.predictive_check(
            obs, pred, noise_floor=floor, n=o.n - k0, at_en=(o.east[-1], o.north[-1]),
            from_en=(prev.map_east_m, prev.map_north_m),
            rel_sigma=math.hypot(self.cfg.sensor.noise_fraction, self.cfg.model.model_error),
            informative_level=4.0 * floor))

    # ---- converged? -------------------------------------------------------------------
    def verdict(self, iteration: int) -> Verdict:
        """The convergence rule after `iteration` planned hovers (flight.converge_*)."""
        f, post, hist = self.cfg.flight, self.post, self.map_history
        if post is None or iteration < f.min_iterations:
            return Verdict()
        why = None
        if post.area95_m2 <= f.converge_area95_m2:
            why = f"95% credible area {post.area95_m2:.0f} m^2 <= {f.converge_area95_m2:.0f} m^2"
        elif len(hist) > f.converge_updates:
            last = np.asarray(hist[-(f.converge_updates + 1):])
            stable = np.hypot(*(last - last[-1]).T).max() <= f.converge_tol_m
            if stable and post.area95_m2 <= f.converge_max_area95_m2:
                why = f"MAP stable within {f.converge_tol_m} m for {f.converge_updates} updates"
        if why is None:
            return Verdict()
        mass = post.mass_within(f.converge_radius_m)
        if mass < f.converge_mass:  # not yet sure to the stated accuracy
            return Verdict(reason=f"{why}, but only {mass:.0%} within "
                                  f"{f.converge_radius_m:g} m of the MAP")
        # the rule only proposes: agent.science.convergence decides (detection, a visit,
        # out-of-sample checks of the hovers near the estimate by the same hypothesis)
        o = self.ogs
        near = float(np.hypot(np.asarray(o.east) - post.map_east_m,
                              np.asarray(o.north) - post.map_north_m).min())
        last = math.hypot(o.east[-1] - post.map_east_m, o.north[-1] - post.map_north_m)
        check = convergence.combined_check(self.tests, (post.map_east_m, post.map_north_m),
                                           radius_m=f.converge_visit_m,
                                           same_m=max(f.converge_tol_m, 1.0))
        v = convergence.decide(why, self.detection(), check, last, f.converge_visit_m,
                               p_leak=post.p_leak, detect_p=self.cfg.model.detect_p)
        self.confirm = v.confirm
        return Verdict(converged=v.converged, confirm=v.confirm, reason=v.reason,
                       nearest_reading_m=near)

    # ---- plan -------------------------------------------------------------------------
    def next_target(self, here: tuple[float, float], fence_box, iteration: int,
                    rule: str | None = None) -> Choice:
        """The next waypoint from `here` by `rule` (flight.planner by default; 'confirm'
        after a verdict that asks for a test of the estimate; 'acquire' before the first
        detection)."""
        f = self.cfg.flight
        rule = "confirm" if self.confirm else (rule or f.planner)
        if not self.detection().detected:  # no plume seen yet: go where it likely is
            rule = "acquire"
        self.confirm = False
        visit = f.converge_visit_m if f.converge_visit_m > 0 else 4.0
        return choose_next(rule, self.ogs, self.post, here, fence_box, f.max_leg_m,
                           hover_readings=max(f.hover_s / 5.0, 1.0), seed=iteration,
                           confirm_radius_m=min(4.0, 0.8 * visit),
                           acquire_miss=f.acquire_miss, cast_spacing_m=f.cast_spacing_m)

    # ---- from a log -------------------------------------------------------------------
    @classmethod
    def replay(cls, cfg: Config, records: list[dict], backend: str = "numba"
               ) -> tuple[Search, Measurements]:
        """The search state a flight log describes (its wind windows and readings), and
        those readings."""
        s = cls(cfg, backend)
        meas = measurements_from_log(records)
        s.wind = wind_from_log(records) or s.wind
        s.history = [_Window(a, b, WindSegment.from_dict(r["segment"])
                             if r is not None and isinstance(r.get("segment"), dict) else None,
                             tuple(r["autopilot"]) if r is not None and r.get("autopilot")
                             else None, e, n)
                     for a, b, e, n, r in _windows_from_log(records)]
        s.calib.add(*observations_from_log(records))  # the tilt law fitted so far
        s.calib.refit()
        s.tracker.cal = s.calib.calibration()
        s.path = [(float(t), float(e), float(n)) for t, e, n in path_from_log(records)]
        s._path_fed = len(s.path)
        if len(meas):
            s.ogs, s.post = estimate(cfg, meas, s.wind, backend,
                                     path=s._path_since(0, None))
            s.map_history = [(float(r["map_east_m"]), float(r["map_north_m"]))
                             for r in records if r.get("type") == "posterior"
                             and "map_east_m" in r]
        return s, meas
