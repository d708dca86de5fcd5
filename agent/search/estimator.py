"""The estimate of one search: the OGS over every reading so far, the path flown between
hovers (for the lagged sensor model), the posterior after each update, the MAP history and
the out-of-sample test of each hover by the estimate before it.

Units and frames: local east/north metres about site.origin, vehicle-clock seconds, wind as
the vector (east, north) m/s the air moves toward.
"""

from __future__ import annotations

import math

import numpy as np

from agent.io.config import Config
from agent.io.flightlog import path_from_log
from agent.io.measurements import Measurements
from agent.io.model_params import model_params
from agent.science import convergence
from agent.science.coarse_to_fine import online_params
from agent.science.ogs import OneShotGridSearch, Posterior
from agent.science.sensor_response import FlightPath
from agent.science.wind import WindSeries
from agent.search.run import feed, start_ogs


class Estimator:
    """The OGS of a search over the flight's candidates (`online_params`), updated hover by
    hover; `post` the latest posterior, `map_history` its MAP after each update (local m),
    `tests` the out-of-sample hover checks."""

    def __init__(self, cfg: Config, backend: str = "numba"):
        self.cfg, self.backend = cfg, backend
        self.ogs: OneShotGridSearch | None = None
        self.post: Posterior | None = None
        self.map_history: list[tuple[float, float]] = []
        self.tests: list[convergence.PredictiveCheck] = []  # out-of-sample hover checks
        self._rerun = False  # the wind history changed under the estimate: re-run it
        # where the vehicle was between hovers (sensor.response set: the lagged model's path)
        self.path: list[tuple[float, float, float]] = []
        self._path_fed = 0  # path samples already in self.ogs

    @classmethod
    def from_log(cls, cfg: Config, records: list[dict], meas: Measurements, wind: WindSeries,
                 backend: str = "numba") -> Estimator:
        """The estimate a flight log describes: one run over its readings `meas` and path in
        the wind history `wind`; the MAP history from its `posterior` records."""
        est = cls(cfg, backend)
        est.path = [(float(t), float(e), float(n)) for t, e, n in path_from_log(records)]
        est._path_fed = len(est.path)
        if len(meas):
            est.ogs = est._start(wind, meas.t_s, meas.east_m, meas.north_m, meas.gas,
                                 est._path_since(0, None))
            est.post = est.ogs.posterior()
            est.map_history = [(float(r["map_east_m"]), float(r["map_north_m"]))
                               for r in records if r.get("type") == "posterior"
                               and "map_east_m" in r]
        return est

    def _start(self, wind: WindSeries, t_s, east_m, north_m, gas,
               path: FlightPath) -> OneShotGridSearch:
        """The one place a search starts a simulation: at the first of these readings (s,
        local m, sensor units; time-sorted) in `wind`, then fed them and `path`."""
        ogs = start_ogs(online_params(model_params(self.cfg)), float(t_s[0]), wind,
                        self.backend)
        feed(ogs, t_s, east_m, north_m, gas, wind, path)
        return ogs

    def wind_changed(self) -> None:
        """The wind history was re-derived: the next update re-runs every reading in it."""
        self._rerun = self.ogs is not None

    @property
    def response_ideal(self) -> bool:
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

    def update(self, wind: WindSeries, t_s: np.ndarray, east_m: np.ndarray,
               north_m: np.ndarray, gas: np.ndarray) -> Posterior:
        """Advance the simulation to the latest reading (s, local m, sensor units) in the
        wind history `wind` and score every candidate."""
        if self._rerun and self.ogs is not None:  # the same readings in the new history
            old = self.ogs
            self.ogs = self._start(wind, old.t, old.east, old.north, old.gas,
                                   self._path_since(0, None).select_before(float(old.t[-1])))
        self._rerun = False
        # the estimate this hover tests, and where its readings and windows start
        before = (self.post, 0, 0) if self.ogs is None else (
            self.post, self.ogs.n, self.ogs.n_observations)
        last = float(self.ogs.t[-1]) if self.ogs is not None and self.ogs.n else None
        # the path up to these readings' last (readings on a leg interleave with its samples)
        path = self._path_since(self._path_fed, last).select_before(float(t_s[-1]))
        self._path_fed = len(self.path)
        if self.ogs is None:
            self.ogs = self._start(wind, t_s, east_m, north_m, gas, path)
        else:
            feed(self.ogs, t_s, east_m, north_m, gas, wind, path)
        self.post = self.ogs.posterior()
        self.map_history.append((self.post.map_east_m, self.post.map_north_m))
        self._test_last_hover(before, wind)
        return self.post

    def detection(self) -> convergence.Detection:
        """Leak detected so far (agent.science.convergence.detect on every reading)."""
        gas = np.asarray(self.ogs.gas if self.ogs is not None else [])
        amb = self.post.ambient if self.post is not None else 0.0
        return convergence.detect(gas, amb, self.cfg.sensor.noise_floor)

    def _test_last_hover(self, before: tuple[Posterior | None, int, int],
                         wind: WindSeries) -> None:
        """Out-of-sample check of the last hover: what the estimate `before` it (posterior,
        readings, windows) predicted there (its fitted release, the wind actually flown)
        against what it saw; with the model's mean wind (m/s) over its readings."""
        o, post, (prev, k0, w0) = self.ogs, self.post, before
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
            informative_level=4.0 * floor,
            wind_en=tuple(np.mean([wind(float(t)) for t in o.t[k0:]], axis=0))))
