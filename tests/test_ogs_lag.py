"""The sensor's lag in the model (sensor.response): recovery of a hidden source from lagged
readings of the model's own plume, legs included."""

from __future__ import annotations

import math

import numpy as np

from agent.io.config import config_from_dict
from agent.io.model_params import model_params
from agent.science.fluid import Grid, UniformWindPlume
from agent.science.ogs import OneShotGridSearch, model_grid
from agent.science.wind import WindSeries

SITE = {"site": {"east_m": [0, 50], "north_m": [0, 40]},
        "model": {"cell_m": 1.0, "candidate_spacing_m": 1.0},
        "sensor": {"ambient": 0.0, "noise_floor": 0.05},
        "flight": {"start_waypoints": [[10, 10]]}}
MOX = {"rise_s": 3.0, "decay_s": 16.0}


def _flight(hovers, speed=3.0, hover_s=20.0, dt=0.05, t0=10.0):
    """The path of a flight (t, east, north) at dt s: straight legs at `speed` m/s between
    hovers of hover_s s; and a mask of the hover samples."""
    t, e, n, hov = [], [], [], []
    now, here = t0, np.asarray(hovers[0], float)
    for wp in np.asarray(hovers, float):
        leg = float(np.hypot(*(wp - here)))
        for f in np.arange(0.0, leg / speed, dt):
            p = here + (wp - here) * f * speed / max(leg, 1e-9)
            t.append(now + f), e.append(p[0]), n.append(p[1]), hov.append(False)
        now += leg / speed
        here = wp
        for f in np.arange(0.0, hover_s, dt):
            t.append(now + f), e.append(wp[0]), n.append(wp[1]), hov.append(True)
        now += hover_s
    return np.array(t), np.array(e), np.array(n), np.array(hov)


def _lagged_truth(cfg, src, wind, t, e, n, rise, decay):
    """The model's own plume of a source at `src` read along the path and passed through a
    first-order sensor integrated here at the path's step (independent of the agent's
    sensor_response: the input held over each step)."""
    mg = model_grid(cfg)
    grid = Grid(n_east=mg.n_east, n_north=mg.n_north, cell_m=mg.cell_m,
                west_m=mg.west_m + src[0], south_m=mg.south_m + src[1])
    ogs = OneShotGridSearch(model_params(cfg), float(t[0]), first_wind_mps=2.0)
    sim = UniformWindPlume(grid, src[0], src[1], 250.0, cfg.model.diffusivity_m2ps,
                           ogs.sim.dt_s, t0_s=ogs.sim.t_s)
    c = np.empty(len(t))
    for i in range(len(t)):
        sim.advance_to(float(t[i]), wind)
        c[i] = float(sim.sample(np.array([e[i]]), np.array([n[i]]))[0])
    y = np.empty(len(t))
    y[0] = c[0]
    for i in range(1, len(t)):
        tau = rise if c[i - 1] > y[i - 1] else decay
        y[i] = c[i - 1] + (y[i - 1] - c[i - 1]) * math.exp(-(t[i] - t[i - 1]) / tau)
    return c, y


def _fit(cfg, wind, t, e, n, g, hov, rate=2, path=True):
    """OGS over the hover readings at `rate` Hz (every 1/(rate dt)-th hover sample), the
    leg positions at 5 Hz as path samples."""
    ogs = OneShotGridSearch(model_params(cfg), float(t[0]), first_wind_mps=2.0)
    idx = np.arange(len(t))
    read = hov & (idx % int(round(1 / (rate * 0.05))) == 0)
    leg = ~hov & (idx % 4 == 0)
    # feed in time order: runs of path samples, then runs of readings
    kind = np.where(read, 1, np.where(leg & path, 2, 0))
    sel = np.flatnonzero(kind)
    starts = np.flatnonzero(np.diff(kind[sel], prepend=-1))
    for a, b in zip(starts, np.append(starts[1:], len(sel)), strict=True):
        j = sel[a:b]
        if kind[j[0]] == 1:
            ogs.add_readings(t[j], e[j], n[j], g[j], wind)
        else:
            ogs.add_path(t[j], e[j], n[j], wind)
    return ogs.posterior(), ogs


WIND = WindSeries.from_samples([0, 60, 120, 180, 240, 300], [2.0, 1.5, 2.0, 1.0, 2.0, 1.5],
                              [-0.5, 1.5, 0.5, -1.2, 0.0, 1.0])
SRC = (15.5, 20.5)  # a candidate cell centre
HOVERS = [(22, 8), (22, 20), (22, 32), (32, 30), (32, 20), (32, 10), (42, 12), (42, 22),
          (42, 34)]


def _near(post, r=1.5):
    ee, nn = np.meshgrid(post.grid.east, post.grid.north)
    return float(post.posterior[np.hypot(ee - SRC[0], nn - SRC[1]) <= r].sum())


def test_the_lagged_prediction_at_the_source_is_the_lagged_truth_and_recovers_it():
    """A MOX-like sensor (rise 3 s, decay 16 s) flown across the model's own plume, legs
    included: at the hidden source the model's lagged prediction of each window equals the
    truth's lagged readings (integrated by other code at another step) to 1%; the model
    that knows the lag puts the MAP next to the source, most of the posterior within
    1.5 m; the one that does not explains the readings worse and spreads it out."""
    cfg_lag = config_from_dict({**SITE, "sensor": {**SITE["sensor"], "response": MOX}})
    cfg_ideal = config_from_dict(SITE)
    t, e, n, hov = _flight(HOVERS, hover_s=16.0)
    c, g = _lagged_truth(cfg_lag, SRC, WIND, t, e, n, 3.0, 16.0)
    assert np.abs(g - c)[hov].max() > 0.3 * c.max()  # the lag matters at the hovers
    lag, ogs = _fit(cfg_lag, WIND, t, e, n, g, hov)
    j = int(np.flatnonzero((ogs.cand_east == SRC[0]) & (ogs.cand_north == SRC[1]))[0])
    obs = ogs.observations(0.0)
    seen = obs.g > 0.5
    assert seen.sum() >= 5
    np.testing.assert_allclose(250.0 * ogs.matrix()[seen, j], obs.g[seen], rtol=0.01)
    ideal, _ = _fit(cfg_ideal, WIND, t, e, n, g, hov)
    assert math.hypot(lag.map_east_m - SRC[0], lag.map_north_m - SRC[1]) <= 1.5
    assert _near(lag) > 0.5 and _near(ideal) < 0.5 * _near(lag)
    assert lag.log_likelihood.max() > ideal.log_likelihood.max() + 10.0


def test_without_a_response_path_samples_change_nothing():
    """sensor.response at 0: add_path is a no-op, the matrix that of the readings alone."""
    cfg = config_from_dict(SITE)
    t, e, n, hov = _flight(HOVERS[:4], hover_s=8.0)
    c, _ = _lagged_truth(cfg, SRC, WIND, t, e, n, 3.0, 16.0)
    a, oa = _fit(cfg, WIND, t, e, n, c, hov, path=True)
    b, ob = _fit(cfg, WIND, t, e, n, c, hov, path=False)
    np.testing.assert_array_equal(oa.matrix(), ob.matrix())
    np.testing.assert_array_equal(a.posterior, b.posterior)


def test_estimate_with_a_path_does_not_depend_on_the_chunking():
    """`agent.search.estimate` feeds readings and path samples in time order, whole or in
    the 40 chunks of a progress bar: the same matrix."""
    from agent.io.measurements import Measurements
    from agent.science.sensor_response import FlightPath
    from agent.search import estimate

    cfg = config_from_dict({**SITE, "sensor": {**SITE["sensor"], "response": MOX}})
    t, e, n, hov = _flight(HOVERS[:5], hover_s=8.0)
    _, g = _lagged_truth(cfg, SRC, WIND, t, e, n, 3.0, 16.0)
    idx = np.arange(len(t))
    read, leg = hov & (idx % 10 == 0), ~hov & (idx % 4 == 0)
    meas = Measurements(t_s=t[read], east_m=e[read], north_m=n[read], gas=g[read])
    path = FlightPath(t[leg], e[leg], n[leg])
    a, _ = estimate(cfg, meas, WIND, path=path)
    b, _ = estimate(cfg, meas, WIND, path=path, progress=lambda chunks: chunks)
    np.testing.assert_allclose(a.matrix(), b.matrix(), rtol=1e-12, atol=1e-15)
    c, _ = estimate(cfg, meas, WIND)  # without the legs: straight lines between hovers
    assert not np.allclose(a.matrix(), c.matrix(), rtol=1e-6, atol=1e-12)
