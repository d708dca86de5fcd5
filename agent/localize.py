"""Offline localization: measurements -> wind history -> one simulation -> posterior."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from agent.io.config import Config
from agent.io.geo import Origin
from agent.io.measurements import Measurements
from agent.io.model_params import check_cost, check_time, model_params
from agent.science.cost import Cost, TimeCost
from agent.science.ogs import (
    MAX_GAP_S,
    MAX_MOVE_M,
    OneShotGridSearch,
    Posterior,
    hover_indices,
    window_ids,
)
from agent.science.wind import WindCalibration, WindSeries, hover_wind


def hover_groups(meas: Measurements, max_move_m: float = MAX_MOVE_M, max_gap_s: float = MAX_GAP_S
                 ) -> list[np.ndarray]:
    """Split readings into hovers (`agent.science.ogs.hover_indices`): index arrays."""
    return hover_indices(meas.t_s, meas.east_m, meas.north_m, max_move_m, max_gap_s)


def wind_series(meas: Measurements, cfg: Config) -> WindSeries:
    """Dense wind from the readings: the wind columns where given, else one estimate per
    hover from attitude (bias removed, implausible tilts rejected)."""
    have_wind = np.isfinite(meas.wind_east_mps) & np.isfinite(meas.wind_north_mps)
    if have_wind.any():
        return WindSeries.from_samples(meas.t_s[have_wind], meas.wind_east_mps[have_wind],
                                       meas.wind_north_mps[have_wind])
    have_att = np.isfinite(meas.roll_rad) & np.isfinite(meas.pitch_rad) & np.isfinite(
        meas.yaw_rad)
    if not have_att.any():
        return WindSeries.from_samples([], [], [])
    cal = WindCalibration.from_config(cfg.wind)
    t, e, n = [], [], []
    for g in hover_groups(meas.select(have_att)):
        sub = meas.select(np.flatnonzero(have_att)[g])
        est = hover_wind(sub.t_s, sub.roll_rad, sub.pitch_rad, sub.yaw_rad, cal,
                         max_tilt_rad=np.radians(cfg.wind.max_tilt_deg))
        if est is not None:
            t.append(est.t_s)
            e.append(est.east_mps)
            n.append(est.north_mps)
    return WindSeries.from_samples(t, e, n)


def check_size(meas: Measurements, cfg: Config) -> Cost:
    """Refuse (ConfigError naming the fix) a localization whose memory would exceed
    model.memory_budget_mb, from the readings' own observation windows, before any work."""
    ids, _ = window_ids(meas.t_s, meas.east_m, meas.north_m, cfg.model.window_s)
    return check_cost(model_params(cfg), int(ids[-1]) + 1 if len(ids) else 0, refine=True)


def check_duration(meas: Measurements, cfg: Config, wind: WindSeries) -> TimeCost:
    """Refuse (ConfigError naming the fix) a localization whose modelled time
    (`agent.science.cost.time_cost`) exceeds model.time_budget_s, from the readings' own
    span, count and windows and the spin-up at the first reading's wind, before any work."""
    ids, _ = window_ids(meas.t_s, meas.east_m, meas.north_m, cfg.model.window_s)
    span = float(meas.t_s[-1] - meas.t_s[0]) if len(meas) else 0.0
    speed = float(np.hypot(*wind(float(meas.t_s[0])))) if len(meas) else 0.5
    return check_time(model_params(cfg), int(ids[-1]) + 1 if len(ids) else 0, span, len(meas),
                      refine=True, wind_speed_mps=speed)


def localize(meas: Measurements, cfg: Config, backend: str = "numba",
             wind: WindSeries | None = None,
             progress: Callable[[list[np.ndarray]], Iterable[np.ndarray]] | None = None,
             path=None) -> tuple[Posterior, WindSeries]:
    """One offline OGS run over all readings (sorted by time); above
    model.coarse_to_fine_candidates candidates coarse-to-fine (`agent.search.coarse_to_fine`).
    `wind` defaults to the one derived from the readings (`wind_series`). `progress` wraps
    the chunks of reading indices the simulation advances through (a progress bar, once per
    pass); the result does not depend on the chunking, since the simulation only moves
    forward. `path` (`sensor_response.FlightPath`): the legs flown, for sensor.response."""
    from agent.search import estimate

    check_size(meas, cfg)
    wind = wind if wind is not None else wind_series(meas, cfg)
    check_duration(meas, cfg, wind)
    return estimate(cfg, meas, wind, backend, progress=progress, refine=True,
                    path=path)[1], wind


def _warm_stamp() -> tuple[Path, str]:
    """Where `warm_up` records that it compiled the kernels (numba's cache directory for
    agent/science), and what it records: the kernel sources' sizes and mtimes, numba's and
    Python's versions (any change means a recompile)."""
    import sys

    import numba

    here = Path(__file__).resolve().parent / "science"
    cache = Path(numba.config.CACHE_DIR) if numba.config.CACHE_DIR else here / "__pycache__"
    srcs = sorted(here.glob("*_kernels.py"))
    sig = ";".join(f"{p.name}:{p.stat().st_size}:{p.stat().st_mtime_ns}" for p in srcs)
    return cache / "gasleak_warm_up.stamp", f"{numba.__version__};{sys.version_info[:2]};{sig}"


def kernels_cached() -> bool:
    """Whether `warm_up` already ran on these kernel sources (so numba's on-disk cache holds
    them and warming up only loads them; else it compiles: the first run after an install
    or an edit of a kernel)."""
    try:
        path, sig = _warm_stamp()
        return path.read_text() == sig
    except OSError:
        return False


def warm_up() -> float:
    """Load (or compile, on a fresh install) every numba kernel of the agent's path by a
    tiny localization and an 'info' plan with the same argument types as a flight's; call
    before take-off so the first update in the air does not pay for it. Returns seconds."""
    import time

    from agent.io.config import config_from_dict, fence_box
    from agent.science.planner import choose_next

    t0 = time.perf_counter()
    cfg = config_from_dict({"site": {"east_m": [0, 12], "north_m": [0, 12]},
                            "model": {"cell_m": 2.0, "candidate_spacing_m": 2.0},
                            "flight": {"start_waypoints": [[2, 2]]}})
    t = np.arange(1.0, 17.0)
    e = np.repeat([3.0, 9.0], 8)  # 16 readings: both OGS read kernels (serial under 8)
    meas = Measurements(t_s=t, east_m=e, north_m=e[::-1].copy(), gas=420.0 + t,
                        wind_east_mps=np.full(16, 1.0), wind_north_mps=np.zeros(16))
    wind = wind_series(meas, cfg)
    ogs = OneShotGridSearch(model_params(cfg), 1.0)
    ogs.add_readings(t[:4], e[:4], e[:4], 420.0 + t[:4], wind)
    ogs.add_readings(t[4:], e[4:], e[4:], 420.0 + t[4:], wind)
    post = ogs.posterior()
    post.excluded_fraction(0.9)  # the exclusion map: the ground station's "cleared" share
    choose_next("info", ogs, post, (6.0, 6.0), fence_box(cfg), 10.0)
    # and the large-site path: the footprint simulation and the grid reads
    ogs = OneShotGridSearch(model_params(cfg), 1.0, exact_max_cells=1)
    ogs.add_readings(t, e, e, 420.0 + t, wind)
    try:  # compiled and cached now: the next run need not say it compiles
        path, sig = _warm_stamp()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(sig)
    except OSError:
        pass
    return time.perf_counter() - t0


def result_dict(post: Posterior, cfg: Config, **extra) -> dict:
    """The `result.json` content: the answer (`status`: leak_detected, no_leak_detected or
    too_little_data; `detected`, `p_leak`), the estimate in local metres and WGS84 (`source`
    only with a detection; `most_likely_if_leak` whatever the status), credible areas, rate, and
    the exclusion summary (fraction of the area where a leak of `min_release_rate` would have
    been seen with probability >= 0.9)."""
    origin = Origin.of(cfg.site.origin)
    lat, lon = origin.to_wgs84(post.map_east_m, post.map_north_m)
    mlat, mlon = origin.to_wgs84(post.mean_east_m, post.mean_north_m)
    out = {
        "status": post.status,
        "message": {"leak_detected": "leak detected", "no_leak_detected": "no leak detected",
                    "too_little_data": "too little data"}.get(post.status, post.status),
        "detected": post.detected,
        "p_leak": post.p_leak,
        "detect_threshold": post.detect_p,
        "min_release_rate": post.min_release_rate,
        "excluded_area_fraction_90": post.excluded_fraction(0.9),
        "n_observations": post.n_observations,
        # no point estimate without a detection: the most likely place given a leak is kept
        # apart, for whoever wants it
        "source": ({"east_m": post.map_east_m, "north_m": post.map_north_m, "lat": lat,
                    "lon": lon} if post.detected else None),
        "most_likely_if_leak": {"east_m": post.map_east_m, "north_m": post.map_north_m,
                                "lat": lat, "lon": lon},
        "posterior_mean": {"east_m": post.mean_east_m, "north_m": post.mean_north_m,
                           "lat": mlat, "lon": mlon},
        "credible_area_m2": {"50": post.area50_m2, "95": post.area95_m2},
        "release_rate": post.release_rate,
        "release_rate_90": list(post.release_rate_90),
        "release_rate_units": f"{cfg.sensor.units}*m^2/s (2-D source at flight height)",
        "ambient": post.ambient,
        "n_readings": post.n_readings,
        "frame": "local east/north metres about site.origin; lat/lon WGS84",
    }
    for key in ("plume", "coarse_to_fine"):
        if key in post.extra:
            out[key] = post.extra[key]
    out.update(extra)
    return out


def write_posterior_npz(path: Path, post: Posterior) -> None:
    extra = {} if post.exclusion is None else {"exclusion": post.exclusion}
    np.savez_compressed(path, posterior=post.posterior, east=post.grid.east,
                        north=post.grid.north, log_likelihood=post.log_likelihood,
                        release_scale=post.release_scale, p_leak=post.p_leak,
                        min_release_rate=post.min_release_rate, **extra)


#: Above this many readings the map shows one point per position (see `plot_points`).
PLOT_MAX_POINTS = 20_000


def plot_points(east: np.ndarray, north: np.ndarray) -> np.ndarray:
    """Indices of the readings to draw: all of them, or above PLOT_MAX_POINTS the last
    reading at each position (the one drawn on top, so the map looks the same), in time
    order: a long log at a hover's position is one marker, not a million (matplotlib's time
    and memory)."""
    if len(east) <= PLOT_MAX_POINTS:
        return np.arange(len(east))
    pos = np.stack([east, north], axis=1)[::-1]
    _, first = np.unique(pos, axis=0, return_index=True)
    return np.sort(len(east) - 1 - first)


def plot_wind(wind: WindSeries, n_readings: int, keep: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The wind samples to draw: per reading, those of the readings drawn (`keep`); a long
    series otherwise thinned evenly to PLOT_MAX_POINTS arrows."""
    if not len(wind.t_s):
        return None
    arrs = (wind.t_s, wind.east_mps, wind.north_mps)
    if len(wind.t_s) == n_readings:
        return tuple(np.asarray(a)[keep] for a in arrs)
    step = max(1, -(-len(wind.t_s) // PLOT_MAX_POINTS))
    return tuple(np.asarray(a)[::step] for a in arrs)


def write_outputs(out_dir: str | Path, post: Posterior, wind: WindSeries, cfg: Config,
                  meas: Measurements | None = None, *, path_en=None, waypoints_en=None,
                  truth_en=None, title: str = "", **extra) -> dict:
    """Write result.json, posterior.npz and map.png into out_dir; return the result dict."""
    from agent.io.plotting import plot_map

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = result_dict(post, cfg, **extra)
    tmp = out / "result.json.tmp"
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(out / "result.json")
    write_posterior_npz(out / "posterior.npz", post)
    ee, ne = post.grid.edges()
    keep = (np.arange(len(wind.t_s)) if meas is None else
            plot_points(meas.east_m, meas.north_m))
    me, mn, mg = ((None, None, None) if meas is None else
                  (meas.east_m[keep], meas.north_m[keep], meas.gas[keep]))
    wind_arr = plot_wind(wind, -1 if meas is None else len(meas), keep)
    plot_map(out / "map.png", east_edges=ee, north_edges=ne, posterior=post.posterior,
             site_east=cfg.east_range, site_north=cfg.north_range,
             meas_east=me, meas_north=mn, meas_gas=mg, wind=wind_arr,
             map_en=(post.map_east_m, post.map_north_m), truth_en=truth_en, path_en=path_en,
             waypoints_en=waypoints_en,
             credible95_mask=post.credible_mask(0.95) if post.detected else None,
             exclusion=post.exclusion,
             exclusion_label=f"{post.min_release_rate:.3g} {cfg.sensor.units}*m^2/s",
             detected=bool(post.detected), title=map_title(title, post.status, post.p_leak,
                                                           extra.get("wind_calibration")))
    return result


def map_title(what: str, status: str, p_leak: float, calibration: dict | None) -> str:
    """The map's title in plain words: what ran, the answer and how sure, and how the
    wind was read (`result.json`'s wind_calibration, None: not fitted in flight)."""
    answer = {"leak_detected": "a leak was found",
              "no_leak_detected": "no leak found"}.get(status, status.replace("_", " "))
    head = f"{what}: {answer} (probability of a leak {p_leak:.0%})"
    if not calibration:
        return head
    if calibration.get("applied"):
        how = "with a tilt-to-speed law fitted in flight"
    else:
        how = "with the configured tilt-to-speed law (the in-flight fit was not sure enough)"
    if calibration.get("mismatch"):
        how += "; the flight says the configured law is off"
    return f"{head}\nwind read from the vehicle's tilt {how}"
