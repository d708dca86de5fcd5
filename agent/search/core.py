"""The search of one flight: its wind history and its estimate composed, the convergence
rule over them and the next target.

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
from dataclasses import dataclass

import numpy as np

from agent.io.config import Config
from agent.io.flightlog import measurements_from_log
from agent.io.measurements import Measurements
from agent.science import convergence
from agent.science.ogs import OneShotGridSearch, Posterior
from agent.science.planner import Choice, choose_next
from agent.science.wind import WindSeries
from agent.search.estimator import Estimator
from agent.search.record import Record
from agent.search.wind_history import WindHistory
from agent.vehicle.link import Attitude, AutopilotWind, Velocity

#: flight.converge_upwind_m: an upwind hover saw clean air if its mean excess beyond the
#: estimate's prediction there is under this many sensor noise floors (a hover 2 m
#: downwind of a 500 ppm*m^2/s leak reads tens).
UPWIND_CLEAN_FLOORS = 2.0

#: The planner `Search.next_target` asks: `agent.science.planner.choose_next`'s signature.
Planner = Callable[..., Choice]


@dataclass(frozen=True)
class Assessment:
    """The search's assessment after an update: `converged` (stop, with `reason`), or
    `confirm` (the rule holds but no reading is near the estimate: the next target, by rule
    'confirm', tests it), or neither (search on; `reason` says why a proposal was refused).
    `nearest_reading_m`: the reading nearest the MAP (m), when the rule proposed."""

    converged: bool = False
    confirm: bool = False
    reason: str = ""
    nearest_reading_m: float | None = None


class Search:
    """The state of one search: `winds` (the wind history) and `estimator` (the OGS and its
    posteriors). `planner`: the next-target rule, `choose_next` unless given."""

    def __init__(self, cfg: Config, backend: str = "numba", *,
                 planner: Planner = choose_next, winds: WindHistory | None = None,
                 estimator: Estimator | None = None):
        self.cfg, self.backend = cfg, backend
        self.planner = planner
        self.winds = winds if winds is not None else WindHistory(cfg.wind)
        self.estimator = estimator if estimator is not None else Estimator(cfg, backend)

    # ---- what the mission, the ending, resume and the display read ---------------------
    @property
    def wind(self) -> WindSeries:
        """The wind history the model uses (m/s, held over each window)."""
        return self.winds.wind

    @property
    def ogs(self) -> OneShotGridSearch | None:
        return self.estimator.ogs

    @property
    def post(self) -> Posterior | None:
        return self.estimator.post

    @property
    def map_history(self) -> list[tuple[float, float]]:
        """The MAP after each update (local m)."""
        return self.estimator.map_history

    # ---- read -------------------------------------------------------------------------
    def add_attitude(self, samples: list[tuple[Attitude, Velocity | None]]) -> None:
        """Attitude samples (with the nearest ground velocity) taken in the air."""
        self.winds.add_attitude(samples)

    def add_autopilot_wind(self, winds: list[AutopilotWind]) -> None:
        self.winds.add_autopilot_wind(winds)

    # ---- estimate the wind ------------------------------------------------------------
    def close_wind(self, t_now_s: float) -> list[Record]:
        """Close the wind windows up to `t_now_s` into the wind history (the autopilot's
        estimate preferred or fused as `wind.autopilot` says); the records to log. A refit
        that moves a past window by over `wind.rederive_mps` first re-derives the whole
        history with the new law (a `wind_history` record) and the next update re-runs the
        estimate over every reading."""
        out, rederived = self.winds.close(t_now_s)
        if rederived:
            self.estimator.wind_changed()
        return out

    def calibration_summary(self) -> dict | None:
        """The tilt-law fit for result.json (None before any fit)."""
        return self.winds.calibration_summary()

    def reading_records(self, t_s: np.ndarray, east_m, north_m, gas: np.ndarray,
                        transit: bool = False) -> list[Record]:
        """One `reading` record per reading (of a hover, or of a leg: `transit`), each with
        the wind the model uses at its time (so a replay of the log reproduces the flight)."""
        return self.winds.reading_records(t_s, east_m, north_m, gas, self.cfg.flight.altitude_m,
                                          transit)

    # ---- simulate and score -----------------------------------------------------------
    @property
    def ogs_response_ideal(self) -> bool:
        """No sensor.response: the model needs no path between hovers."""
        return self.estimator.response_ideal

    def add_path(self, t_s, east_m, north_m) -> None:
        """Positions flown between hovers (s, local m; time-sorted, after the last hover's
        readings): the lagged model carries its prediction along them."""
        self.estimator.add_path(t_s, east_m, north_m)

    def update(self, t_s: np.ndarray, east_m: np.ndarray, north_m: np.ndarray,
               gas: np.ndarray) -> Posterior:
        """Advance the simulation to the latest reading and score every candidate."""
        return self.estimator.update(self.winds.wind, t_s, east_m, north_m, gas)

    def detection(self) -> convergence.Detection:
        """Leak detected so far (agent.science.convergence.detect on every reading)."""
        return self.estimator.detection()

    # ---- converged? -------------------------------------------------------------------
    def verdict(self, iteration: int) -> Assessment:
        """The convergence rule after `iteration` planned hovers (flight.converge_*); no
        state changes (a `confirm` is for the caller to pass on to `next_target`)."""
        f, post, hist = self.cfg.flight, self.post, self.map_history
        if post is None or iteration < f.min_iterations:
            return Assessment()
        why = None
        if post.area95_m2 <= f.converge_area95_m2:
            why = f"95% credible area {post.area95_m2:.0f} m^2 <= {f.converge_area95_m2:.0f} m^2"
        elif len(hist) > f.converge_updates:
            last = np.asarray(hist[-(f.converge_updates + 1):])
            stable = np.hypot(*(last - last[-1]).T).max() <= f.converge_tol_m
            if stable and post.area95_m2 <= f.converge_max_area95_m2:
                why = f"MAP stable within {f.converge_tol_m} m for {f.converge_updates} updates"
        if why is None:
            return Assessment()
        mass = post.mass_within(f.converge_radius_m)
        if mass < f.converge_mass:  # not yet sure to the stated accuracy
            return Assessment(reason=f"{why}, but only {mass:.0%} within "
                                     f"{f.converge_radius_m:g} m of the MAP")
        # the rule only proposes: agent.science.convergence decides (detection, a visit,
        # out-of-sample checks of the hovers near the estimate by the same hypothesis)
        o = self.ogs
        near = float(np.hypot(np.asarray(o.east) - post.map_east_m,
                              np.asarray(o.north) - post.map_north_m).min())
        last = math.hypot(o.east[-1] - post.map_east_m, o.north[-1] - post.map_north_m)
        check = self._near_check()
        v = convergence.decide(why, self.detection(), check, last, f.converge_visit_m,
                               p_leak=post.p_leak, detect_p=self.cfg.model.detect_p,
                               upwind=self._upwind_check())
        return Assessment(converged=v.converged, confirm=v.confirm, reason=v.reason,
                          nearest_reading_m=near)

    def _near_check(self) -> convergence.PredictiveCheck:
        """The out-of-sample checks of the hovers near the current estimate, together
        (`convergence.combined_check`)."""
        f, post = self.cfg.flight, self.post
        return convergence.combined_check(self.estimator.tests,
                                          (post.map_east_m, post.map_north_m),
                                          radius_m=f.converge_visit_m,
                                          same_m=max(f.converge_tol_m, 1.0))

    def _upwind_check(self) -> convergence.UpwindCheck | None:
        """flight.converge_upwind_m's check of the current estimate (None when off)."""
        f, post = self.cfg.flight, self.post
        if f.converge_upwind_m <= 0 or post is None:
            return None
        return convergence.upwind_check(self.estimator.tests,
                                        (post.map_east_m, post.map_north_m),
                                        upwind_m=f.converge_upwind_m,
                                        same_m=max(f.converge_tol_m, 1.0),
                                        clean_level=UPWIND_CLEAN_FLOORS
                                        * self.cfg.sensor.noise_floor)

    # ---- plan -------------------------------------------------------------------------
    def next_target(self, here: tuple[float, float], fence_box, iteration: int,
                    rule: str | None = None) -> Choice:
        """The next waypoint from `here` (local m) by `rule` (flight.planner by default;
        'confirm' after an assessment that asks for a test of the estimate; 'acquire',
        whatever is asked, before the first detection)."""
        f = self.cfg.flight
        rule = rule or f.planner
        if not self.detection().detected:  # no plume seen yet: go where it likely is
            rule = "acquire"
        up = self._upwind_check() if rule == "confirm" else None
        if up is not None and not up.found and self._downwind_agrees():
            rule = "confirm_upwind"  # the estimate's own test passed: look upwind of it
        visit = f.converge_visit_m if f.converge_visit_m > 0 else 4.0
        return self.planner(rule, self.ogs, self.post, here, fence_box, f.max_leg_m,
                            hover_readings=max(f.hover_s / 5.0, 1.0), seed=iteration,
                            confirm_radius_m=min(4.0, 0.8 * visit),
                            acquire_miss=f.acquire_miss, cast_spacing_m=f.cast_spacing_m,
                            surge_m=f.surge_m, wind_mps=self._wind_now(),
                            upwind_m=f.converge_upwind_m, reach_m=f.acquire_reach_m)

    def _downwind_agrees(self) -> bool:
        """The hovers near the estimate test it and agree (`_near_check`)."""
        c = self._near_check()
        return c.informative and c.passed

    def _wind_now(self) -> tuple[float, float] | None:
        """The model's wind (east, north m/s, toward) at the last reading; None before one."""
        o = self.ogs
        if o is None or not len(o.t):
            return None
        we, wn = self.wind(float(o.t[-1]))
        return float(we), float(wn)

    # ---- from a log -------------------------------------------------------------------
    @classmethod
    def replay(cls, cfg: Config, records: list[dict], backend: str = "numba", *,
               map_history: Iterable[Iterable[float]] | None = None
               ) -> tuple[Search, Measurements]:
        """The search state a flight log describes (its wind windows and readings), and
        those readings. `map_history` (local m; e.g. a checkpoint's) replaces the MAP
        history the log's `posterior` records give."""
        meas = measurements_from_log(records)
        winds = WindHistory.from_log(cfg.wind, records)
        est = Estimator.from_log(cfg, records, meas, winds.wind, backend)
        if map_history is not None:
            est.map_history = [tuple(x) for x in map_history]
        return cls(cfg, backend, winds=winds, estimator=est), meas
