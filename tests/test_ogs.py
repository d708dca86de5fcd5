"""One-shot Grid Search: the posterior machinery, and recovery of a hidden source.

The statistical test flies a 4x4 pattern through a ground-truth plume made by a different
model (Stam's full velocity step with turbulence, semi-Lagrangian advection), with 10%
multiplicative noise, a sensor floor, ambient 420 ppm and the paper's variable wind, and
checks error, credible-region calibration and the release-rate estimate over seeds.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from agent.io.config import config_from_dict
from agent.io.measurements import Measurements
from agent.localize import localize
from agent.science.fluid import Grid, UniformWindPlume
from agent.science.ogs import (
    OneShotGridSearch,
    SearchGrid,
    correlation_weights,
    credible_mask,
    estimate_ambient,
    model_grid,
    score,
)
from agent.science.wind import WindSeries

SITE = {"site": {"east_m": [0, 50], "north_m": [0, 50]}}


def test_credible_mask_is_the_smallest_set_holding_the_mass():
    p = np.array([[0.5, 0.2], [0.2, 0.1]])
    assert credible_mask(p, 0.5).sum() == 1
    assert credible_mask(p, 0.69).sum() == 2
    assert credible_mask(p, 0.95).sum() == 4
    m = credible_mask(p, 0.85)
    assert m.sum() == 3 and not m[1, 1]


def test_search_grid_covers_the_site_with_cell_centres():
    g = SearchGrid.over((0, 80), (0, 45), 1.0)
    assert g.shape == (45, 80)
    assert g.east[0] == 0.5 and g.east[-1] == 79.5
    e, n = g.points()
    assert e.shape == (45 * 80,) and n[80] == 1.5  # row-major over (north, east)
    assert g.cell_area_m2 == pytest.approx(1.0)


def test_ambient_and_weights():
    rng = np.random.default_rng(0)
    gas = 420 + rng.normal(0, 1, 200)
    gas[:30] += 50  # a few readings in the plume do not move a low quantile much
    assert abs(estimate_ambient(gas, 0.1) - 420) < 2.0
    w = correlation_weights(np.array([0.0, 0.5, 1.0, 11.0, 100.0]), 10.0)
    np.testing.assert_allclose(w, [1.0, 0.05, 0.05, 1.0, 1.0])


def test_score_fits_the_release_scale_and_prefers_the_true_column():
    rng = np.random.default_rng(1)
    M = rng.uniform(0, 1, (50, 30))
    g = 7.0 * M[:, 12]
    ll, a = score(M, g, np.ones(50), floor=0.01, rho=0.1, eps=0.1)
    assert int(np.argmax(ll)) == 12
    assert a[12] == pytest.approx(7.0, rel=1e-9)
    ll2, a2 = score(M, -g, np.ones(50), floor=0.01, rho=0.1, eps=0.1)
    assert np.all(a2 == 0.0)  # release rates are never negative
    _, a3 = score(M * 1e-9, g, np.ones(50), floor=0.01, rho=0.1, eps=0.1, a_max=100.0)
    assert a3.max() <= 100.0


def test_score_backends_agree_including_tiny_predictions():
    """numba kernel == numpy reference, with a plume-like M: most entries 0 or tiny (the
    kernel's log1p shortcut), some large, some readings negative."""
    rng = np.random.default_rng(2)
    M = rng.exponential(1e-3, (60, 200)) * (rng.random((60, 200)) < 0.3)
    M += 1e-14 * rng.random(M.shape)
    g = 3e3 * M[:, 50] + rng.normal(0, 0.5, 60)
    w = rng.uniform(0.2, 1.0, 60)
    kw = dict(floor=0.5, rho=0.1, eps=0.5, a_max=1e5)
    ll_n, a_n = score(M, g, w, **kw)
    ll_r, a_r = score(M, g, w, backend="reference", **kw)
    assert np.allclose(a_n, a_r, rtol=1e-12, atol=0)
    assert np.allclose(ll_n, ll_r, rtol=1e-12, atol=1e-9)
    assert int(np.argmax(ll_n)) == 50


def _model_readings(cfg, src, wind, times, pts):
    """Readings from the agent's own model with the source at `src`, on a grid where the
    source sits at a cell centre as the OGS source does (for the invariance test)."""
    mg = model_grid(cfg)
    grid = Grid(n_east=mg.n_east, n_north=mg.n_north, cell_m=mg.cell_m,
                west_m=mg.west_m + src[0], south_m=mg.south_m + src[1])
    ogs = OneShotGridSearch(cfg, float(times[0]))
    sim = UniformWindPlume(grid, src[0], src[1], 250.0, cfg.model.diffusivity_m2ps,
                           ogs.sim.dt_s, t0_s=ogs.sim.t_s)
    out = []
    for t, (e, n) in zip(times, pts, strict=True):
        sim.advance_to(t, wind)
        out.append(float(sim.sample(np.array([e]), np.array([n]))[0]))
    return np.array(out)


def test_noise_free_readings_of_the_model_recover_source_and_rate_exactly():
    """Shift invariance end to end: readings made by simulating a source at a candidate
    location are explained best by that candidate, at the simulated release rate."""
    cfg = config_from_dict({**SITE, "model": {"cell_m": 1.0, "candidate_spacing_m": 1.0},
                            "sensor": {"ambient": 0.0, "noise_floor": 0.01}})
    wind = WindSeries.from_samples([0, 60, 120, 180], [2.0, 0.5, -1.5, 1.0],
                                   [-0.5, 1.5, 0.5, -1.2])
    rng = np.random.default_rng(3)
    pts = rng.uniform(2, 48, (60, 2))
    times = np.sort(rng.uniform(10, 200, 60))
    src = (30.5, 20.5)  # a candidate cell centre
    g = _model_readings(cfg, src, wind, times, pts)
    assert (g > 0.05).sum() > 10  # the flight saw the plume
    ogs = OneShotGridSearch(cfg, float(times[0]))
    ogs.add_readings(times, pts[:, 0], pts[:, 1], g, wind)
    post = ogs.posterior()
    assert (post.map_east_m, post.map_north_m) == src
    jn, ie = np.argmin(abs(post.grid.north - src[1])), np.argmin(abs(post.grid.east - src[0]))
    assert post.release_scale[jn, ie] == pytest.approx(250.0, rel=0.02)
    assert post.posterior.sum() == pytest.approx(1.0)


def test_incremental_updates_equal_one_batch():
    cfg = config_from_dict({**SITE, "model": {"cell_m": 2.0, "candidate_spacing_m": 2.0}})
    wind = WindSeries.from_samples([0, 100], [1.0, -1.0], [0.5, 1.0])
    rng = np.random.default_rng(4)
    t = np.sort(rng.uniform(0, 100, 40))
    e, n, g = rng.uniform(0, 50, 40), rng.uniform(0, 50, 40), 420 + rng.exponential(3, 40)
    a = OneShotGridSearch(cfg, float(t[0]))
    a.add_readings(t, e, n, g, wind)
    b = OneShotGridSearch(cfg, float(t[0]))
    for k in range(0, 40, 7):
        b.add_readings(t[k:k + 7], e[k:k + 7], n[k:k + 7], g[k:k + 7], wind)
    np.testing.assert_array_equal(a.matrix(), b.matrix())
    with pytest.raises(ValueError, match="before the last"):
        b.add_readings([t[0]], [1.0], [1.0], [420.0], wind)


def _trial(seed: int):
    from sim_harness.scenario import PlumeTruth, Scenario, SourceCfg, WindSchedule
    from sim_harness.synth import lawnmower, synth_flight

    cfg = config_from_dict(SITE)
    rng = np.random.default_rng(seed)
    src = SourceCfg(east_m=float(rng.uniform(8, 42)), north_m=float(rng.uniform(8, 42)),
                    release_rate=500.0)
    sc = Scenario(seed=seed, source=src, wind=WindSchedule(kind="variable", speed_mps=2.5),
                  plume=PlumeTruth(margin_m=20.0, spinup_s=120.0))
    meas, _ = synth_flight(sc, cfg.east_range, cfg.north_range,
                           lawnmower(cfg.east_range, cfg.north_range), hover_s=10.0)
    post, _ = localize(meas, cfg)
    err = float(np.hypot(post.map_east_m - src.east_m, post.map_north_m - src.north_m))
    jn = int(np.argmin(abs(post.grid.north - src.north_m)))
    ie = int(np.argmin(abs(post.grid.east - src.east_m)))
    return err, bool(post.credible_mask(0.95)[jn, ie]), post.release_rate / 500.0


@pytest.mark.slow
def test_recovers_hidden_sources_from_a_different_model_and_is_calibrated():
    """20 seeded flights. Measured when written: median 2.7 m, p90 9.4 m, coverage 20/20,
    release ratio 0.48..1.42. Bounds: median <= 5 m, p90 <= 15 m, truth inside the 95%
    credible region in >= 90% of trials, release within a factor 2.5 in >= 90%."""
    with ProcessPoolExecutor(2) as ex:
        res = list(ex.map(_trial, range(20)))
    err = np.array([r[0] for r in res])
    inside = np.array([r[1] for r in res])
    ratio = np.array([r[2] for r in res])
    assert np.median(err) <= 5.0, err
    assert np.percentile(err, 90) <= 15.0, err
    assert inside.mean() >= 0.9, inside
    assert np.mean((ratio > 1 / 2.5) & (ratio < 2.5)) >= 0.9, ratio


def test_no_detection_spreads_the_posterior():
    """Readings at ambient everywhere: no location is singled out (large credible area)."""
    cfg = config_from_dict({**SITE, "model": {"cell_m": 2.0, "candidate_spacing_m": 2.0}})
    rng = np.random.default_rng(5)
    t = np.arange(0, 100, 2.0)
    meas = Measurements(t_s=t, east_m=np.full(t.size, 25.0), north_m=np.full(t.size, 25.0),
                        gas=420 + rng.normal(0, 1, t.size), wind_east_mps=np.full(t.size, 2.0),
                        wind_north_mps=np.zeros(t.size))
    post, _ = localize(meas, cfg)
    assert post.area95_m2 > 0.5 * 50 * 50
