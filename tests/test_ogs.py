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
from agent.io.model_params import model_params
from agent.localize import localize
from agent.science.fluid import Grid, UniformWindPlume
from agent.science.ogs import (
    CandidateGrid,
    Observations,
    OneShotGridSearch,
    credible_mask,
    detect_probability,
    estimate_ambient,
    hover_indices,
    log_marginal,
    model_grid,
    posterior_from_scores,
    release_levels,
    score,
    window_ids,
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


def test_mass_within_a_radius_of_the_map_is_the_gaussians():
    """A round Gaussian posterior (sd 3 m, 0.25 m cells): the mass within r of its peak is
    1 - exp(-r^2 / 2 sd^2)."""
    g = CandidateGrid.over((0, 40), (0, 40), 0.25)
    e, n = np.meshgrid(g.east, g.north)
    p = np.exp(-((e - 20.125) ** 2 + (n - 20.125) ** 2) / (2 * 3.0**2))
    post = posterior_from_scores(g, np.log(p / p.sum())[..., None].reshape(-1, 1),
                                 np.array([1.0]), 0.0, 10)
    for r in (2.0, 5.0, 8.0):
        assert post.mass_within(r) == pytest.approx(1 - np.exp(-r * r / 18.0), abs=0.01)


def test_release_scale_is_finite_where_the_likelihood_underflows():
    """A candidate 2000 nats below the best still gets its own release scale (the level
    its likelihood favours), not 0/0: the levels' weights are normalised per candidate."""
    g = CandidateGrid.over((0, 2), (0, 2), 1.0)
    levels = np.array([10.0, 100.0, 1000.0])
    ll = np.array([[0.0, 5.0, 0.0], [-2000.0, -2000.0, -1990.0]] * 2)
    post = posterior_from_scores(g, ll, levels, 0.0, 10)
    scale = post.release_scale.ravel()
    assert np.all(np.isfinite(scale))
    assert 90.0 < scale[0] < 110.0 and 950.0 < scale[1] <= 1000.0
    assert post.posterior.ravel()[1] == 0.0


def test_search_grid_covers_the_site_with_cell_centres():
    g = CandidateGrid.over((0, 80), (0, 45), 1.0)
    assert g.shape == (45, 80)
    assert g.east[0] == 0.5 and g.east[-1] == 79.5
    e, n = g.points()
    assert e.shape == (45 * 80,) and n[80] == 1.5  # row-major over (north, east)
    assert g.cell_area_m2 == pytest.approx(1.0)


def test_ambient_is_a_low_quantile_lifted_by_the_floor():
    rng = np.random.default_rng(0)
    gas = 420 + rng.normal(0, 1, 2000)
    gas[:300] += 50  # a few readings in the plume do not move a low quantile much
    assert abs(estimate_ambient(gas, 0.1) - 420) < 2.0
    # the floor-corrected quantile is unbiased for clean air of known noise (1 here)
    assert abs(estimate_ambient(gas[300:], 0.1, noise_floor=1.0) - 420) < 0.15


def test_hovers_split_on_move_and_pause_not_length():
    """The hovers are the windows' rule without a length limit: a 60 s hover is one."""
    t = np.concatenate([np.arange(0.0, 60.0, 0.5), [66.0, 66.5], [67.0, 67.5]])
    e = np.concatenate([np.zeros(120), [0.5, 0.4], [4.0, 4.1]])
    groups = hover_indices(t, e, np.zeros(len(t)))
    assert [len(g) for g in groups] == [120, 2, 2]  # a 6 s pause, then a 4 m move
    np.testing.assert_array_equal(np.concatenate(groups), np.arange(len(t)))
    assert hover_indices(t[:0], e[:0], e[:0]) == []


def test_windows_split_on_move_pause_and_length():
    t = np.array([0.0, 0.5, 1.0, 1.5, 8.0, 8.5, 9.0, 9.5, 10.0])
    e = np.array([0.0, 0.1, 0.0, 9.0, 9.0, 9.0, 9.0, 9.0, 9.0])
    ids, _ = window_ids(t, e, np.zeros(9), window_s=1.5)
    # moved 9 m at 1.5 s; paused 6.5 s at 8 s; 1.5 s long at 9.5 s
    np.testing.assert_array_equal(ids, [0, 0, 0, 1, 2, 2, 2, 3, 3])
    ids2, st = window_ids(t[:5], e[:5], np.zeros(5), window_s=1.5)
    ids3, _ = window_ids(t[5:], e[5:], np.zeros(4), window_s=1.5, start=st)
    np.testing.assert_array_equal(np.concatenate([ids2, ids3]), ids)  # chunking-invariant
    obs = Observations.pool(ids, t, e, np.zeros(9), np.arange(9.0), correlation_s=2.0)
    np.testing.assert_allclose(obs.g, [1.0, 3.0, 5.0, 7.5])
    np.testing.assert_allclose(obs.n, [3, 1, 3, 2])
    np.testing.assert_allclose(obs.w, [0.75, 0.25, 0.75, 0.5])  # (span + 0.5 s) / 2 s


NM = dict(floor=2.0, rho=0.1, c=2.0, sm2=0.5**2, nu=3.0, miss=0.3, b2=0.25**2)


def _obs(g, n=30.0, w=1.0):
    k = len(g)
    return Observations(np.asarray(g, float), np.full(k, n), np.full(k, w), np.zeros(k),
                        np.zeros(k), np.full(k, 15.0))


def test_score_prefers_the_true_column_and_release_and_is_robust():
    """Observations drawn from the model itself (column 12, release 400: each window misses
    the plume with the model's chance, else sees its conditional mean): that column wins and
    the release posterior peaks at the right level. A window that missed costs the true
    column at most about -log(miss), where a Gaussian would charge (z / s)^2 / 2."""
    rng = np.random.default_rng(1)
    M = rng.uniform(0, 0.05, (60, 30))
    levels = release_levels(25.0, 1e5, 16)
    hit = rng.random(60) > NM["miss"]
    g = np.where(hit, 400.0 * M[:, 12] / (1 - NM["miss"]), 0.0)
    ll = score(M, _obs(g), levels, **NM)
    assert int(np.argmax(log_marginal(ll))) == 12
    assert abs(np.log(levels[int(np.argmax(ll[12]))] / 400.0)) < np.log(levels[1] / levels[0])
    o = int(np.flatnonzero(hit)[np.argmax(M[hit, 12])])  # the window most in the plume
    g_miss = g.copy()
    g_miss[o] = 0.0
    ll2 = log_marginal(score(M, _obs(g_miss), levels, **NM))
    assert int(np.argmax(ll2)) == 12
    # the scores are relative to no source; back to absolute log densities of the data
    s0 = NM["b2"] + NM["floor"] ** 2 / (30.0 * NM["c"] ** 2)

    def l0(x):
        return -0.5 * (NM["nu"] + 1) * np.log1p(np.arcsinh(x / 2.0) ** 2 / (NM["nu"] * s0))

    cost = (log_marginal(ll)[12] + l0(g[o])) - (ll2[12] + l0(0.0))
    assert 0 < cost < -np.log(NM["miss"]) + 0.5
    z, s = np.arcsinh(g[o] / 2.0), 0.5
    assert 0.5 * (z / s) ** 2 > 3 * cost


def test_score_backends_agree_including_tiny_predictions():
    """numba kernel == numpy reference, with a plume-like M: most entries 0, some tiny,
    some large, some observations negative."""
    rng = np.random.default_rng(2)
    M = rng.exponential(1e-3, (60, 200)) * (rng.random((60, 200)) < 0.3)
    M[M > 0] += 1e-14
    g = 3e3 * M[:, 50] + rng.normal(0, 0.5, 60)
    obs = Observations(g, rng.integers(1, 40, 60).astype(float), rng.uniform(0.2, 1.0, 60),
                       np.zeros(60), np.zeros(60), np.ones(60))
    levels = release_levels(50.0, 1e5, 12)
    ll_n = score(M, obs, levels, **NM)
    ll_r = score(M, obs, levels, backend="reference", **NM)
    # the kernel interpolates a table of the per-observation term: ~1e-4 nats each
    assert np.allclose(ll_n, ll_r, rtol=0, atol=60 * 1e-3)
    assert np.abs(ll_n - ll_r).mean() < 1e-3
    assert int(np.argmax(log_marginal(ll_n))) == 50
    kw = {k: v for k, v in NM.items() if k != "nu"}
    p_n = detect_probability(M, obs, 500.0, **kw)
    p_r = detect_probability(M, obs, 500.0, backend="reference", **kw)
    assert np.allclose(p_n, p_r, rtol=1e-10, atol=1e-12)
    assert np.all((p_n >= 0) & (p_n <= 1)) and np.all(p_n[M.max(axis=0) == 0] == 0)


def test_detection_probability_grows_with_the_release_and_the_plume_seen():
    M = np.array([[0.0, 0.002, 0.02, 0.2]])
    kw = {k: v for k, v in NM.items() if k != "nu"}
    p_small = detect_probability(M, _obs([0.0]), 100.0, **kw)
    p_big = detect_probability(M, _obs([0.0]), 1000.0, **kw)
    assert p_small[0] == 0.0 and np.all(np.diff(p_small) >= 0) and np.all(p_big >= p_small)
    assert p_big[-1] == pytest.approx(1 - NM["miss"], abs=0.01)  # at most: an intermittent miss
    M2 = np.vstack([M, M])  # two independent looks: miss chance squared
    p_two = detect_probability(M2, _obs([0.0, 0.0]), 1000.0, **kw)
    assert p_two[-1] == pytest.approx(1 - NM["miss"] ** 2, abs=0.01)


def _model_readings(cfg, src, wind, times, pts):
    """Readings from the agent's own model with the source at `src`, on a grid where the
    source sits at a cell centre as the OGS source does (for the invariance test)."""
    mg = model_grid(cfg)
    grid = Grid(n_east=mg.n_east, n_north=mg.n_north, cell_m=mg.cell_m,
                west_m=mg.west_m + src[0], south_m=mg.south_m + src[1])
    ogs = OneShotGridSearch(model_params(cfg), float(times[0]))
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
    ogs = OneShotGridSearch(model_params(cfg), float(times[0]))
    ogs.add_readings(times, pts[:, 0], pts[:, 1], g, wind)
    post = ogs.posterior()
    assert (post.map_east_m, post.map_north_m) == src
    jn, ie = np.argmin(abs(post.grid.north - src[1])), np.argmin(abs(post.grid.east - src[0]))
    step = ogs.levels[1] / ogs.levels[0]  # the release is marginalised on a log grid
    assert 1 / step < post.release_scale[jn, ie] / 250.0 < step
    assert post.posterior.sum() == pytest.approx(1.0)
    assert post.detected and post.p_leak > 0.999


def test_incremental_updates_equal_one_batch():
    cfg = config_from_dict({**SITE, "model": {"cell_m": 2.0, "candidate_spacing_m": 2.0}})
    wind = WindSeries.from_samples([0, 100], [1.0, -1.0], [0.5, 1.0])
    rng = np.random.default_rng(4)
    t = np.sort(rng.uniform(0, 100, 40))
    e, n, g = rng.uniform(0, 50, 40), rng.uniform(0, 50, 40), 420 + rng.exponential(3, 40)
    a = OneShotGridSearch(model_params(cfg), float(t[0]))
    a.add_readings(t, e, n, g, wind)
    b = OneShotGridSearch(model_params(cfg), float(t[0]))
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
    assert not post.detected and post.p_leak < 0.5


def test_the_science_imports_nothing_from_the_edges():
    """Layering: no module under agent/science imports agent.io (type-only imports
    included); it takes the parameter objects `agent.io.model_params` builds."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "agent" / "science"
    bad = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            bad += [f"{path.name}: {n}" for n in names
                    if n == "agent.io" or n.startswith("agent.io.")]
    assert not bad, bad


def test_model_params_carry_the_configs_values_frozen():
    import dataclasses

    from agent.io.model_params import model_params

    cfg = config_from_dict({"site": {"east_m": [0, 50], "north_m": [10, 40]},
                            "model": {"cell_m": 0.5, "physics_members": [[1.0, 0.0],
                                                                         [2.0, 10.0]]},
                            "sensor": {"noise_floor": 3.0, "response": {"rise_s": 2.0}},
                            "fence": {"margin_m": 7.0},
                            "flight": {"start_waypoints": [[5, 15]]}})
    p = model_params(cfg)
    assert p.east_range == (0.0, 50.0) and p.north_range == (10.0, 40.0)
    assert p.model.cell_m == 0.5 and p.fence.margin_m == 7.0
    assert p.model.physics_members == ((1.0, 0.0), (2.0, 10.0))
    assert p.sensor.noise_floor == 3.0 and p.sensor.response.rise_s == 2.0
    assert p.flight.max_flight_s == cfg.flight.max_flight_s and p.memory_budget_mb > 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.model.cell_m = 1.0  # type: ignore[misc]
    # the estimator built from the params and from the same values agrees
    assert model_grid(p) == model_grid(cfg)
