"""OGS runs over readings: the one bootstrap (`start_ogs`), readings and path samples
fed in time order (`feed`), one run over a whole set of readings (`estimate`) and its
offline two-pass form (`coarse_to_fine`).

Units and frames: local east/north metres about site.origin, vehicle-clock seconds, wind as
the vector (east, north) m/s the air moves toward.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np

from agent.io.config import Config
from agent.io.measurements import Measurements
from agent.io.model_params import model_params
from agent.science.coarse_to_fine import (
    Blocks,
    coarse_params,
    online_params,
    posterior_refined,
    refine_factor,
)
from agent.science.meander import MeanderOGS
from agent.science.ogs import (
    CandidateGrid,
    OneShotGridSearch,
    Posterior,
    exclusion_probability,
    log_marginal,
    plume_summary,
)
from agent.science.params import OGSParams
from agent.science.physics import PhysicsEnsemble, is_ensemble
from agent.science.sensor_response import FlightPath
from agent.science.wind import WindSeries


def start_ogs(params: OGSParams, t_first_s: float, wind: WindSeries,
              backend: str = "numba", *, points: tuple[np.ndarray, np.ndarray] | None = None
              ) -> OneShotGridSearch:
    """The one OGS bootstrap: the simulation starts at the first reading's time with the wind
    of that moment (its speed sets the spin-up); `params` from `agent.io.model_params`.
    `points`: custom candidates (east, north)."""
    first = wind(float(t_first_s))
    if points is None and params.model.meander_sd_deg > 0 and not is_ensemble(params):
        return MeanderOGS(params, float(t_first_s), first_wind_mps=math.hypot(*first),
                          backend=backend)
    if points is None and is_ensemble(params):
        return PhysicsEnsemble(params, float(t_first_s), first_wind_mps=math.hypot(*first),
                               backend=backend)
    return OneShotGridSearch(params, float(t_first_s), first_wind_mps=math.hypot(*first),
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
    `online_params`. `path`: where the vehicle was between readings (the legs), carried
    by the lagged model when sensor.response is set (else unused)."""
    if len(meas) == 0:
        raise ValueError("no readings to localize from")
    f = refine_factor(model_params(cfg)) if refine else 0
    if f:
        return coarse_to_fine(cfg, meas, wind, f, backend, progress, path)
    params = model_params(cfg) if refine else online_params(model_params(cfg))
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
    `factor` blocks of the fine candidates on a coarser simulation (`coarse_params`);
    pass 2, the full simulation, the fine candidates of the blocks holding REFINE_MASS of
    pass 1's posterior, dilated by REFINE_DILATE blocks (at most
    model.coarse_to_fine_candidates of them). Outside, each fine candidate keeps its
    block's coarse score (`posterior_refined`). Posterior.extra['coarse_to_fine'] says
    what was refined."""
    grid = CandidateGrid.over(cfg.east_range, cfg.north_range, cfg.model.candidate_spacing_m)
    blocks = Blocks.of(grid, factor)
    t0 = float(meas.t_s[0])
    coarse = start_ogs(coarse_params(model_params(cfg), factor), t0, wind, backend,
                       points=(blocks.east, blocks.north))
    _feed(coarse, meas, wind, progress, path)
    ambient = coarse.ambient()
    obs = coarse.observations(ambient)  # the readings' windows: the same in both passes
    m_coarse = coarse.matrix()
    ll_coarse = coarse.score(m_coarse, obs)
    # as OneShotGridSearch.posterior: an intermittent plume's p_leak from unweighed scores
    plume = plume_summary(obs, model_params(cfg), coarse.filament_s(ambient))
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
            "coarse_cell_m": coarse_params(model_params(cfg), factor).model.cell_m,
            "coarse_candidates": int(blocks.count.size), "refined_candidates": int(refined.size),
            "refined_fraction": refined.size / blocks.parent.size,
            "coarse_mass_refined": mass_in, "truncated": truncated,
            "outside": "each fine candidate holds its coarse block's score"}
    return fine, posterior_refined(blocks, refined, ll_fine, ll_coarse, levels, ambient,
                                   len(meas), prior_leak=m.prior_leak,
                                   plume_missed=m.plume_missed, detect_p=m.detect_p,
                                   min_readings=m.min_readings, exclusion=exclusion,
                                   n_observations=n_obs, evidence=evidence,
                                   extra={"coarse_to_fine": info, "plume": plume})
