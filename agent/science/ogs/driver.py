"""The incremental simulation driver: `OneShotGridSearch`."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from agent.science.fluid import UniformWindPlume, choose_dt
from agent.science.ogs.grid import CandidateGrid, model_grid, spinup_s
from agent.science.ogs.likelihood import (
    DIRECTION_NODES,
    SHARP,
    SharpRegime,
    auto_min_release,
    direction_nodes,
    encounter_locates,
    exclusion_probability,
    plume_summary,
    release_levels,
    score_marginal,
)
from agent.science.ogs.observations import (
    CORRELATION_S,
    Observations,
    ambient_level,
    window_ids,
)
from agent.science.ogs.posterior import Posterior, posterior_from_scores
from agent.science.params import OGSParams
from agent.science.sensor_response import ResponseFilter, SensorResponse, fill_path

#: Simulations up to this many cells run on the whole grid; larger ones only on the plume's
#: footprint (LARGE_SITE_TOL, MERGE_PASSES; the default site has 34k cells, at 0.5 m 132k).
EXACT_MAX_CELLS = 150_000
#: Above EXACT_MAX_CELLS the footprint's diffusion runs in merged passes
#: (`UniformWindPlume(merge_passes=True)`: half the passes at the default a = 0.15; an
#: approximation, docs/DESIGN.md "Why the science's settings are what they are").
MERGE_PASSES = True
#: The footprint's tolerance above EXACT_MAX_CELLS (`UniformWindPlume(footprint_tol)`):
#: a dropped cell holds under 1e-9 of one step's unit emission, so at the largest release
#: searched (1e5 units m^2/s, dt 0.1 s, 1 m cells) it reads under 1e-5 sensor units, 5e-6
#: of the default noise floor.
LARGE_SITE_TOL = 1e-9

#: Candidates scored per block (`OneShotGridSearch.score`): 65536 x 16 levels x 3 error
#: scales = 25 MB of work arrays, whatever the grid.
SCORE_BLOCK = 65536


class _Column:
    """A float64 (or int64) array that grows by doubling: appends cost amortised O(1) and
    hold 8 bytes a value (a Python list of floats holds ~32)."""

    def __init__(self, dtype=float):
        self._a = np.zeros(16, dtype=dtype)
        self.size = 0

    def extend(self, x: np.ndarray) -> None:
        need = self.size + len(x)
        if need > len(self._a):
            grown = np.zeros(max(2 * len(self._a), need), dtype=self._a.dtype)
            grown[:self.size] = self._a[:self.size]
            self._a = grown
        self._a[self.size:need] = x
        self.size = need

    @property
    def values(self) -> np.ndarray:
        """The values so far (a read-only view, (size,))."""
        v = self._a[:self.size]
        v.flags.writeable = False
        return v


def step_index(t0_s: float, dt_s: float, n_now: int, t_s: np.ndarray) -> np.ndarray:
    """The simulation's step count after `advance_to(t)` from step n_now, for each t (s):
    the first n >= n_now with t0 + n dt + dt/2 > t + 1e-9 dt, evaluated with the very float
    expression `_Plume.advance_to` uses, so readings with equal values see the same field."""
    half = 0.5 * dt_s
    lim = np.asarray(t_s, float) + 1e-9 * dt_s
    n = np.maximum(np.floor((lim - half - t0_s) / dt_s).astype(np.int64) + 1, n_now)
    for _ in range(3):  # the estimate is off by at most one step of rounding either way
        back = (n > n_now) & (t0_s + (n - 1) * dt_s + half > lim)
        n = np.where(back, n - 1, n)
        n = np.where(t0_s + n * dt_s + half <= lim, n + 1, n)
    return n


class OneShotGridSearch:
    """Incremental OGS: the simulation only ever moves forward; each reading's predictions
    are added to its observation window's row of M when the simulation passes its time
    (memory: one row per window, not per reading). Readings of one window at one position
    that fall in the same simulation step see the same field: they are read once and
    counted (exact; a 100 Hz sensor at 0.1 s steps reads 10x less). `wind` is read at each
    step, so append new wind samples to the series before adding the readings they cover.

    Memory: M is (windows x candidates) in a doubling buffer; per reading 5 numbers (t,
    east, north, gas, window: 40 bytes), so a flight's cost is bounded by the site and the
    windows, not by the sensor rate.

    Public: params, grid, cand_east/cand_north (m,), sim, backend, t/east/north/gas (arrays,
    one entry per reading), n (readings), n_observations, add_readings, matrix() (mean
    unit-release prediction per window, (k, m)), observations(), hits() (readings over a
    level per window), ambient(), posterior(), predict()."""

    def __init__(self, params: OGSParams, t_first_s: float, first_wind_mps: float = 1.0,
                 backend: str = "numba", *,
                 points: tuple[np.ndarray, np.ndarray] | None = None,
                 merge_passes: bool = MERGE_PASSES, exact_max_cells: int = EXACT_MAX_CELLS,
                 sharp: SharpRegime = SHARP):
        """`points`: (east, north) candidates (m,) to score instead of the grid's cell
        centres (the passes of `coarse_to_fine`; `posterior()` then refuses: the caller
        assembles the answer from `score`). `merge_passes`, `exact_max_cells`: see
        MERGE_PASSES, EXACT_MAX_CELLS; `sharp`: the sharp error regime (`error_regimes`)."""
        self.sharp = sharp
        self.params = params
        self.grid = CandidateGrid.over(params.east_range, params.north_range,
                                    params.model.candidate_spacing_m)
        self.custom_points = points is not None
        self.cand_east, self.cand_north = (
            self.grid.points() if points is None else
            (np.ascontiguousarray(points[0], float), np.ascontiguousarray(points[1], float)))
        mg = model_grid(params)
        dt = (choose_dt(mg.cell_m, params.model.diffusivity_m2ps, params.model.max_wind_mps,
                        courant=params.model.courant)
              if params.model.dt_s == "auto" else float(params.model.dt_s))
        t0 = t_first_s - spinup_s(params, first_wind_mps)
        self.backend = backend
        # above exact_max_cells the simulation tracks only the plume's footprint
        big = mg.n_east * mg.n_north > exact_max_cells
        self.sim = UniformWindPlume(mg, 0.0, 0.0, 1.0, params.model.diffusivity_m2ps, dt,
                                    t0_s=t0, backend=backend,
                                    diffusion_tol=params.model.diffusion_tol,
                                    diffusion=params.model.diffusion,
                                    footprint_tol=LARGE_SITE_TOL if big else 0.0,
                                    merge_passes=big and merge_passes, smoothing_age=True)
        self.angles, self.angle_w = direction_nodes(params.model.direction_sd_deg,
                                                    DIRECTION_NODES)
        # above the threshold, grid candidates a whole number of cells apart are read by
        # `add_shifted_grid` straight into M: only where the footprint is, no (p, m) copy
        stride = self.grid.spacing_m / mg.cell_m
        self._grid_stride = (round(stride) if big and points is None and len(self.angles) == 1
                             and round(stride) >= 1 and abs(stride - round(stride)) < 1e-9
                             else 0)
        self.min_release_rate = auto_min_release(params, first_wind_mps)
        self.levels = release_levels(self.min_release_rate, params.model.max_release_rate,
                                     params.model.release_levels)
        # sum of the unit-release predictions of each window's readings; grows by doubling
        self._M = np.zeros((0, self.cand_east.size))
        self._cnt = np.zeros(0)  # readings per window
        self._tmp = np.zeros((0, self.cand_east.size))
        self._wstate: tuple | None = None
        self._cols = {k: _Column() for k in ("t", "east", "north", "gas")}
        self._win = _Column(np.int64)  # window id of each reading
        # sensor.response set: every candidate's prediction passed through the sensor's lag
        # along the path flown (`add_path`, readings, straight lines between)
        self.response = SensorResponse.from_config(params.sensor)
        self._lag = (None if self.response.ideal else
                     ResponseFilter(self.response, self.cand_east.size, backend))
        self._last_point: tuple[float, float, float] | None = None  # (t, east, north)

    @property
    def n(self) -> int:
        return self._win.size

    @property
    def n_observations(self) -> int:
        return int(self._win.values[-1]) + 1 if self._win.size else 0

    @property
    def t(self) -> np.ndarray:
        """Reading times (s), (n,)."""
        return self._cols["t"].values

    @property
    def east(self) -> np.ndarray:
        """Reading positions east (m), (n,)."""
        return self._cols["east"].values

    @property
    def north(self) -> np.ndarray:
        """Reading positions north (m), (n,)."""
        return self._cols["north"].values

    @property
    def gas(self) -> np.ndarray:
        """Raw readings (sensor units), (n,)."""
        return self._cols["gas"].values

    def add_readings(self, t_s, east_m, north_m, gas, wind: Callable[[float], tuple]) -> None:
        """Readings (arrays, sorted by time, not before the last one added)."""
        t_s, east_m, north_m, gas = (np.atleast_1d(np.asarray(a, dtype=float))
                                     for a in (t_s, east_m, north_m, gas))
        if len(t_s) and self.n and t_s[0] < self.t[-1]:
            raise ValueError(f"reading at t={t_s[0]} s is before the last one ({self.t[-1]} s)")
        ids, self._wstate = window_ids(t_s, east_m, north_m, self.params.model.window_s,
                                       start=self._wstate)
        if self._lag is not None:
            self._add_lagged(t_s, east_m, north_m, gas, ids, wind)
            return
        need = int(ids[-1]) + 1 if len(ids) else 0
        if need > len(self._M):  # amortised growth: no copy per update
            rows = max(2 * len(self._M), need, 16)
            grown = np.zeros((rows, self.cand_east.size))
            grown[:len(self._M)] = self._M
            self._M = grown
            self._cnt = np.concatenate([self._cnt, np.zeros(rows - len(self._cnt))])
        np.add.at(self._cnt, ids, 1.0)
        if len(t_s):
            sim = self.sim
            steps = step_index(sim.t0_s, sim.dt_s, sim.n_steps, t_s)
            # runs of readings that see one field at one point for one window: read once
            new = np.ones(len(t_s), dtype=bool)
            new[1:] = ((steps[1:] != steps[:-1]) | (ids[1:] != ids[:-1])
                       | (east_m[1:] != east_m[:-1]) | (north_m[1:] != north_m[:-1]))
            first = np.flatnonzero(new)
            count = np.diff(np.append(first, len(t_s))).astype(float)
            # the runs of one step are read together, after one advance
            step_new = np.ones(len(first), dtype=bool)
            step_new[1:] = steps[first[1:]] != steps[first[:-1]]
            bounds = np.append(np.flatnonzero(step_new), len(first))
            for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
                runs = first[lo:hi]
                sim.advance_to(float(t_s[runs[0]]), wind)
                if self._grid_stride:
                    for r in range(hi - lo):
                        sim.add_shifted_grid(
                            float(east_m[runs[r]]), float(north_m[runs[r]]),
                            float(self.grid.east[0]), float(self.grid.north[0]),
                            self._grid_stride, self.grid.shape, float(count[lo + r]),
                            self._M[ids[runs[r]]])
                    continue
                if hi - lo > len(self._tmp):
                    self._tmp = np.zeros((hi - lo, self.cand_east.size))
                pred = self.read(east_m[runs], north_m[runs], out=self._tmp[:hi - lo])
                for r in range(hi - lo):
                    c = count[lo + r]
                    if c == 1.0:
                        self._M[ids[runs[r]]] += pred[r]
                    else:
                        self._M[ids[runs[r]]] += c * pred[r]
        self._win.extend(ids)
        for k, v in (("t", t_s), ("east", east_m), ("north", north_m), ("gas", gas)):
            self._cols[k].extend(v)

    def _grow(self, ids: np.ndarray) -> None:
        need = int(ids[-1]) + 1 if len(ids) else 0
        if need > len(self._M):  # amortised growth: no copy per update
            rows = max(2 * len(self._M), need, 16)
            grown = np.zeros((rows, self.cand_east.size))
            grown[:len(self._M)] = self._M
            self._M = grown
            self._cnt = np.concatenate([self._cnt, np.zeros(rows - len(self._cnt))])

    def add_path(self, t_s, east_m, north_m, wind: Callable[[float], tuple]) -> None:
        """Positions of the vehicle without a reading (s, local m; the legs), sorted, not
        before the last reading or path sample: the lagged prediction is carried along
        them. Without sensor.response (an ideal sensor) they change nothing."""
        if self._lag is None:
            return
        t, e, n = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (t_s, east_m, north_m))
        keep = t >= self.sim.t0_s  # before the model's leak starts: nothing to carry
        if keep.any():
            self._lagged(t[keep], e[keep], n[keep], wind)

    def _lagged(self, t: np.ndarray, e: np.ndarray, n: np.ndarray,
                wind: Callable[[float], tuple]) -> np.ndarray:
        """Every candidate's lagged prediction (p, m) at the points (p,) (time-sorted, after
        the last one): the prediction read at those points and at fill points every
        sensor_response.MAX_STEP_S on straight lines between, each read after the
        simulation has advanced to its time, through the sensor's response."""
        last = self._last_point
        if last is not None and len(t) and t[0] < last[0]:
            raise ValueError(f"path sample at t={t[0]} s is before the last point "
                             f"({last[0]} s)")
        tt, ee, nn, idx = (fill_path(t, e, n) if last is None else
                           fill_path(t, e, n, t_last=last[0], e_last=last[1],
                                     n_last=last[2]))
        out = np.empty((len(t), self.cand_east.size))
        if not len(tt):
            return out
        sim = self.sim
        steps = step_index(sim.t0_s, sim.dt_s, sim.n_steps, tt)
        bounds = np.append(np.flatnonzero(np.diff(steps, prepend=-1)), len(tt))
        pos = np.full(len(tt), -1)
        pos[idx] = np.arange(len(t))
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
            sim.advance_to(float(tt[lo]), wind)
            if hi - lo > len(self._tmp):
                self._tmp = np.zeros((hi - lo, self.cand_east.size))
            u = self.read(ee[lo:hi], nn[lo:hi], out=self._tmp[:hi - lo])
            y = self._lag.step(tt[lo:hi], u, out=u)
            mine = pos[lo:hi] >= 0
            out[pos[lo:hi][mine]] = y[mine]
        self._last_point = (float(tt[-1]), float(ee[-1]), float(nn[-1]))
        return out

    def _add_lagged(self, t_s, east_m, north_m, gas, ids, wind) -> None:
        """`add_readings` with sensor.response: each reading's row of M gets the lagged
        prediction at its time (readings in chunks, bounding the (p, m) work array)."""
        self._grow(ids)
        np.add.at(self._cnt, ids, 1.0)
        for lo in range(0, len(t_s), 64):
            hi = min(lo + 64, len(t_s))
            y = self._lagged(t_s[lo:hi], east_m[lo:hi], north_m[lo:hi], wind)
            for r in range(hi - lo):
                self._M[ids[lo + r]] += y[r]
        self._win.extend(ids)
        for k, v in (("t", t_s), ("east", east_m), ("north", north_m), ("gas", gas)):
            self._cols[k].extend(v)

    def read(self, east_m: np.ndarray, north_m: np.ndarray, out: np.ndarray | None = None,
             candidates: np.ndarray | None = None) -> np.ndarray:
        """Unit-release prediction of every candidate (or of the flat indices `candidates`,
        (h,)) at points (p,) now, (p, m) (or (p, h)): the field read at the point's offset
        from the candidate, averaged over the rotations of `direction_nodes` about the
        source (a rotated offset = a rotated wind history: the model is isotropic, so every
        direction costs a read, not a simulation)."""
        e, n = np.asarray(east_m, float), np.asarray(north_m, float)
        ce, cn = ((self.cand_east, self.cand_north) if candidates is None else
                  (self.cand_east[candidates], self.cand_north[candidates]))
        if len(self.angles) == 1 and self.angles[0] == 0.0:
            return self.sim.sample_shifted(e, n, ce, cn, out=out)
        acc = np.zeros((e.size, ce.size)) if out is None else out
        acc[:] = 0.0
        tmp = np.empty_like(acc)
        for ang, w in zip(self.angles, self.angle_w, strict=True):
            c, s = math.cos(ang), math.sin(ang)
            # field at R(-ang)(x - l) = read at R(-ang) x, candidates R(-ang) l
            self.sim.sample_shifted(c * e + s * n, -s * e + c * n, c * ce + s * cn,
                                    -s * ce + c * cn, out=tmp)
            acc += w * tmp
        return acc

    def matrix(self) -> np.ndarray:
        """M, (k observations, n_candidates): mean unit-release prediction of each window."""
        k = self.n_observations
        return self._M[:k] / np.maximum(self._cnt[:k], 1.0)[:, None]

    def ambient(self) -> float:
        return ambient_level(self.gas, self.params.sensor)

    def observations(self, ambient: float | None = None) -> Observations:
        """The readings pooled per window, excess over `ambient` (default: self.ambient())."""
        amb = self.ambient() if ambient is None else ambient
        return Observations.pool(self._win.values, self.t, self.east,
                                 self.north, self.gas - amb,
                                 CORRELATION_S)

    def posterior(self) -> Posterior:
        if self.custom_points:
            raise ValueError("an OGS over custom candidate points has no grid posterior: "
                             "assemble it from score (see posterior_refined)")
        ambient = self.ambient()
        M = self.matrix()
        obs = self.observations(ambient)
        ll = self.score(M, obs)
        # an intermittent plume's windows weigh less for where the leak is, not for
        # whether there is one: gas far above the floor is no less there
        plume = plume_summary(obs, self.params, self.filament_s(ambient))
        evidence = self.score(M, obs, weigh=False) if plume["intermittent"] else None
        enc = None  # the encounter likelihood's scores (m, L), computed once if needed
        if self.params.model.encounter_evidence:
            # whether there is a leak, from the hits: a reading 4 floors over ambient is
            # near impossible without one, however a thin plume's mean is diluted
            evidence = enc = self._encounter(M, obs, ambient)
        if encounter_locates(self.params.model.encounter, plume):
            # where the leak is, from the hits and misses (agent.science.encounter);
            # whether there is one, from the concentrations, as above
            evidence = evidence if evidence is not None else self.score(M, obs, weigh=False)
            ll = enc if enc is not None else self._encounter(M, obs, ambient)
            plume = dict(plume, likelihood="encounter")
        rate, backend = self.min_release_rate, self.backend

        t_win = self.window_starts()

        def excl() -> np.ndarray:
            return exclusion_probability(M, obs, rate, self.params, backend, t_s=t_win)

        m = self.params.model
        return posterior_from_scores(self.grid, ll, self.levels, ambient, self.n,
                                     prior_leak=m.prior_leak, plume_missed=m.plume_missed,
                                     detect_p=m.detect_p,
                                     min_readings=m.min_readings, exclusion=excl,
                                     n_observations=self.n_observations,
                                     evidence_ja=evidence, extra={"plume": plume})

    def window_starts(self) -> np.ndarray:
        """The first reading's time (s) of each observation window, (k,)."""
        k = self.n_observations
        t0 = np.full(k, np.inf)
        np.minimum.at(t0, self._win.values, self.t)
        return t0

    def hits(self, level: float, ambient: float | None = None) -> np.ndarray:
        """Readings over `level` (sensor units above `ambient`, default self.ambient()) per
        observation window, (k,)."""
        from agent.science.encounter import window_hits

        amb = self.ambient() if ambient is None else ambient
        return window_hits(self._win.values, self.gas - amb, level, self.n_observations)

    def filament_s(self, ambient: float | None = None) -> float:
        """How long the plume's hits (model.encounter_level floors over `ambient`) last,
        s (`encounter.filament_s`; NaN without hits)."""
        from agent.science.encounter import filament_s

        amb = self.ambient() if ambient is None else ambient
        level = self.params.model.encounter_level * self.params.sensor.noise_floor
        return filament_s(self._win.values, self.t, self.gas - amb, level)

    def encounter_nodes(self, M: np.ndarray) -> tuple[list[np.ndarray] | None,
                                                       np.ndarray | None]:
        """The direction-bias nodes the encounter likelihood mixes per window, and their
        weights: none here (`meander.MeanderOGS` has them)."""
        return None, None

    def _encounter(self, M: np.ndarray, obs: Observations, ambient: float) -> np.ndarray:
        """The encounter likelihood's scores (m, L) (`agent.science.encounter`)."""
        from agent.science.encounter import encounter_scores, hit_looks, looks, near_field

        m, floor = self.params.model, self.params.sensor.noise_floor
        level = m.encounter_level * floor
        ne = looks(obs.n, obs.duration_s, m.encounter_time_s)
        h = hit_looks(self._win.values, self.gas - ambient, level, ne, obs.n)
        nodes, node_w = self.encounter_nodes(M)
        if m.encounter_near_m > 0 or m.encounter_far_m > 0:
            g = near_field(obs.east, obs.north, self.cand_east, self.cand_north,
                           m.encounter_near_m, m.encounter_far_m)
            M = M * g
            nodes = None if nodes is None else [N * g for N in nodes]
        # the looks are the encounter model's independent units; a window's weight on top
        # makes a leg's sub-second window (0.5 s: 1/30) a fraction of a look, its hit near nothing
        w = obs.w if m.encounter_weigh_windows else np.ones_like(obs.w)
        return encounter_scores(M, h, ne, w, self.levels, hit_level=level,
                                eps=m.encounter_false_rate, miss=m.encounter_miss,
                                backend=self.backend, nodes=nodes, node_w=node_w)

    def score(self, M: np.ndarray, obs: Observations, weigh: bool = True, *,
              block: int = SCORE_BLOCK) -> np.ndarray:
        """Log-likelihood ratios against no source of every candidate at every release
        level, (m, L), from the predictions M (k, m) and the observations (k windows):
        `score_marginal` over blocks of `block` candidates (each candidate's score is its
        own, so the same values), bounding the scoring's work arrays (error scales x
        candidates x release levels) on large grids. Not `weigh`: the windows' evidence for
        a leak (see `posterior`)."""
        m = M.shape[1]
        if m <= block:
            return score_marginal(M, obs, self.levels, self.params, self.backend, weigh,
                                  self.sharp)
        out = np.empty((m, len(self.levels)))
        for lo in range(0, m, block):
            hi = min(lo + block, m)
            out[lo:hi] = score_marginal(np.ascontiguousarray(M[:, lo:hi]), obs, self.levels,
                                        self.params, self.backend, weigh, self.sharp)
        return out

    def predict(self, east_m: np.ndarray, north_m: np.ndarray, post: Posterior,
                candidates: np.ndarray | None = None) -> np.ndarray:
        """Predicted excess reading at points (p,) now, under every candidate: (p, m); or
        under the flat candidate indices `candidates` (h,) only: (p, h), the same values."""
        cols = self.read(np.asarray(east_m, float), np.asarray(north_m, float),
                         candidates=candidates)
        scale = post.release_scale.ravel()
        return cols * (scale if candidates is None else scale[candidates])[None, :]
