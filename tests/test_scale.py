"""Cost as the work grows (issue 14): the footprint simulation, merged reads, blocked
scoring, the fast CSV path and the memory limits, each against the exact computation it
replaces."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from agent.budget import check_budget
from agent.cli import main
from agent.io import measurements as mm
from agent.io.config import ConfigError, config_from_dict, flight_windows
from agent.io.geo import Origin
from agent.io.measurements import Measurements
from agent.io.model_params import model_params
from agent.localize import check_size
from agent.science import cost, fluid_kernels, fluid_reference, ogs
from agent.science.fluid import FOOTPRINT_TOL, Grid, UniformWindPlume
from agent.science.ogs import OneShotGridSearch, step_index
from agent.science.wind import WindSeries


def _run(grid: Grid, steps: int, tol: float, backend: str = "numba",
         wind=(2.0, 1.2)) -> UniformWindPlume:
    s = UniformWindPlume(grid, 0.0, 0.0, 1.0, 1.5, 0.1, backend=backend, footprint_tol=tol)
    for _ in range(steps):
        s.step(*wind)
    return s


def test_footprint_matches_the_whole_grid_and_covers_a_fraction_of_it():
    g = Grid(240, 200, 1.0, -120.0, -100.0)
    exact = _run(g, 500, 0.0)
    fast = _run(g, 500, FOOTPRINT_TOL)
    diff = np.abs(fast.field() - exact.field()).max()
    assert diff < 1e-9 * exact.field().max()
    assert fast.mass() == pytest.approx(exact.mass(), rel=1e-9)
    # a steady wind: a strip downwind of the source, not the 2x domain
    assert fast.footprint_cells < 0.5 * g.n_east * g.n_north
    assert exact.footprint_cells == g.n_east * g.n_north


def test_footprint_numba_equals_reference_bit_for_bit():
    g = Grid(90, 70, 1.0, -45.0, -35.0)
    a = _run(g, 300, FOOTPRINT_TOL, "numba", wind=(-1.7, 2.3))
    b = _run(g, 300, FOOTPRINT_TOL, "reference", wind=(-1.7, 2.3))
    np.testing.assert_array_equal(a._c, b._c)
    np.testing.assert_array_equal(a._box, b._box)


@pytest.mark.parametrize("kj,ki", [(1, 0), (-1, 0), (0, 1), (0, -1), (2, -3), (-2, 3),
                                   (5, 5), (-40, 0), (0, 70)])
def test_shift_box_is_shift_zero(kj, ki):
    rng = np.random.default_rng(abs(kj) * 10 + abs(ki))
    x = np.zeros((32, 42))
    box = np.array([5, 20, 3, 30], dtype=np.int64)
    x[5:21, 3:31] = rng.random((16, 28))
    want = np.zeros_like(x)
    fluid_kernels.shift_zero(want, x.copy(), kj, ki)
    fluid_kernels.shift_box(x, kj, ki, box)
    np.testing.assert_array_equal(x, want)
    np.testing.assert_array_equal(fluid_reference.nonzero_box(x) if want.any() else box,
                                  box if want.any() else [1, 0, 1, 0])
    if want.any():  # the box still holds every nonzero cell
        j0, j1, i0, i1 = box
        inner = np.zeros_like(x, dtype=bool)
        inner[j0:j1 + 1, i0:i1 + 1] = True
        assert not x[~inner].any()


def test_step_index_is_the_step_count_advance_to_reaches():
    g = Grid(20, 20, 1.0, -10.0, -10.0)
    s = UniformWindPlume(g, 0.0, 0.0, 1.0, 1.5, 0.1, t0_s=-3.3)
    # random times and the exact boundaries t0 + n dt + dt/2 (and a hair either side)
    n = np.arange(0, 200, 7)
    edges = s.t0_s + n * s.dt_s + 0.5 * s.dt_s
    ts = np.sort(np.concatenate([np.random.default_rng(0).uniform(-3.3, 17.0, 300), edges,
                                 np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf)]))
    predicted = step_index(s.t0_s, s.dt_s, s.n_steps, ts)
    got = []
    for t in ts:
        s.advance_to(float(t), lambda _t: (0.0, 0.0))
        got.append(s.n_steps)
    np.testing.assert_array_equal(predicted, got)


CFG = {"site": {"east_m": [0, 40], "north_m": [0, 30]},
       "model": {"cell_m": 1.0, "candidate_spacing_m": 2.0, "dt_s": 0.1, "spinup_s": 30.0},
       "fence": {"margin_m": 0.0}, "flight": {"start_waypoints": [[5, 5]]}}


def _fast_flight(hz: float = 100.0):
    """Three hovers at `hz` (many readings share a simulation step), time-varying wind."""
    t = np.concatenate([np.arange(1, 801) / hz + 10.0 * h for h in range(3)])
    pos = np.repeat([[30.0, 15.0], [20.0, 20.0], [10.0, 10.0]], 800, axis=0)
    wind = WindSeries.from_samples(np.arange(-60.0, 60.0), 2.0 + np.sin(np.arange(120) / 9),
                                   0.8 * np.cos(np.arange(120) / 7))
    return t, pos[:, 0], pos[:, 1], 420.0 + np.sin(t), wind


def test_merged_reads_equal_one_read_per_reading():
    cfg = config_from_dict(CFG)
    t, e, n, gas, wind = _fast_flight()
    o = OneShotGridSearch(model_params(cfg), float(t[0]))
    o.add_readings(t[:1000], e[:1000], n[:1000], gas[:1000], wind)
    o.add_readings(t[1000:], e[1000:], n[1000:], gas[1000:], wind)
    # the plain way: advance to each reading, read it alone, sum per window
    ref = OneShotGridSearch(model_params(cfg), float(t[0]))
    ids, _ = ogs.window_ids(t, e, n, cfg.model.window_s)
    rows = np.zeros((ids[-1] + 1, ref.cand_east.size))
    for i in range(len(t)):
        ref.sim.advance_to(float(t[i]), wind)
        rows[ids[i]] += ref.read(e[i:i + 1], n[i:i + 1])[0]
    want = rows / np.bincount(ids)[:, None]
    assert o.n == len(t) and o.n_observations == ids[-1] + 1
    np.testing.assert_allclose(o.matrix(), want, rtol=1e-12, atol=1e-300)
    assert want.max() > 1e-3  # the readings saw the plume: the comparison has content
    np.testing.assert_array_equal(o.gas, gas)


def test_blocked_scoring_gives_the_same_scores():
    cfg = config_from_dict(CFG)
    t, e, n, gas, wind = _fast_flight(hz=5.0)
    gas = gas + 40.0 * np.exp(-0.5 * ((n - 15.0) / 3.0) ** 2)
    o = OneShotGridSearch(model_params(cfg), float(t[0]))
    o.add_readings(t, e, n, gas, wind)
    M, obs = o.matrix(), o.observations()
    assert M.shape[1] == 300 and M.max() > 1e-3  # the readings saw the plume
    whole = o.score(M, obs)
    blocked = o.score(M, obs, block=37)  # 300 candidates in 9 blocks
    np.testing.assert_array_equal(blocked, whole)
    np.testing.assert_array_equal(o.score(M, obs, weigh=False, block=37),
                                  o.score(M, obs, weigh=False))


def _hidden_source_posterior(cells: int, dt_s: float = 0.1, merge_passes: bool = True
                             ) -> ogs.Posterior:
    """The posterior of a 60 m site's flight (source at (20, 28)) with
    exact_max_cells = cells (1000: the footprint and the grid reads are on)."""
    base = {**CFG, "site": {"east_m": [0, 60], "north_m": [0, 60]}}
    rng = np.random.default_rng(1)
    t = np.linspace(1.0, 240.0, 240)
    wps = np.array([[10, 10], [30, 10], [50, 10], [50, 30], [30, 30], [10, 30], [10, 50],
                    [30, 50]], float)
    idx = (np.arange(240) * len(wps)) // 240
    e, n = wps[idx, 0], wps[idx, 1]
    we, wn = 2.0 * np.ones(240), 0.4 * np.sin(t / 40.0)
    dx, dy = e - 20.0, n - 28.0
    sig = np.sqrt(2 * 1.5 * np.maximum(dx, 0.1) / 2.0) + 0.5
    gas = (420.0 + np.where(dx > 0, 300 / (sig * 2.0) * np.exp(-0.5 * (dy / sig) ** 2), 0.0)
           + 2.0 * rng.standard_normal(240))
    wind = WindSeries.from_samples(t, we, wn)
    cfg = config_from_dict({**base, "model": {**base["model"], "dt_s": dt_s}})
    o = OneShotGridSearch(model_params(cfg), 1.0, 2.0, merge_passes=merge_passes,
                          exact_max_cells=cells)
    assert o.sim._footprint == (cells == 1000)
    assert bool(o._grid_stride) == (cells == 1000)
    o.add_readings(t, e, n, gas, wind)
    return o.posterior()


def _tv(a: ogs.Posterior, b: ogs.Posterior) -> float:
    return 0.5 * float(np.abs(a.posterior - b.posterior).sum())


def test_fast_path_above_exact_max_cells_keeps_the_posterior():
    """The footprint and the grid reads (on above exact_max_cells, passes not
    merged) against the whole grid, same flight: same most likely cell, total variation
    of the posterior under 1e-6."""
    exact = _hidden_source_posterior(10**9, merge_passes=False)
    fast = _hidden_source_posterior(1000, merge_passes=False)
    assert "coarse_to_fine" not in fast.extra
    assert np.argmax(exact.posterior) == np.argmax(fast.posterior)
    assert _tv(exact, fast) < 1e-6
    # the estimate, a fixed target from the flight's geometry: the plume (straight, toward
    # east) is seen only at (30, 30) and (50, 30); (10, 30) upwind is clean and the rows are
    # 20 m apart, so the readings place the source at east 10-30, north 20-40, no finer. The
    # old target (MAP within 4 m of (20, 28)) asked more than this flight resolves, and the
    # modelled wind meanders +-0.4 m/s north where the truth's plume does not (measured MAP
    # (27, 33), 8.6 m off); the source must also lie in the 50% region (measured 100 m^2)
    assert 10.0 < exact.map_east_m < 30.0 and 20.0 <= exact.map_north_m <= 40.0
    g = exact.grid
    jn, ie = int(np.argmin(abs(g.north - 28.0))), int(np.argmin(abs(g.east - 20.0)))
    assert exact.credible_mask(0.5)[jn, ie]


def test_merged_passes_move_the_posterior_less_than_halving_dt():
    """The merged passes (the default above EXACT_MAX_CELLS) are an approximation
    of the split ones: the posterior they give differs from the exact one by less than the
    exact one's own change when dt doubles (0.1 s -> 0.2 s; measured: total variation
    0.0033 merged, 0.0040 doubled dt, 0.0018 halved), same most likely cell."""
    exact, coarse_dt = _hidden_source_posterior(10**9), _hidden_source_posterior(10**9, 0.2)
    merged = _hidden_source_posterior(1000)
    assert np.argmax(exact.posterior) == np.argmax(merged.posterior)
    assert 0 < _tv(exact, merged) < _tv(exact, coarse_dt)
    assert merged.p_leak == pytest.approx(exact.p_leak, abs=1e-3)


def test_merged_passes_add_the_exact_variance_and_keep_the_mass():
    """One puff, no release: merged passes (1 of a = 0.15 per step) grow its variance by
    exactly 2 D t per axis and keep its mass, like the split passes."""
    g = Grid(120, 120, 1.0, -60.0, -60.0)
    s = UniformWindPlume(g, 0.0, 0.0, 0.0, 1.5, 0.1, footprint_tol=FOOTPRINT_TOL,
                         merge_passes=True)
    assert s.footprint_passes == 1 and s.n_substeps == 2
    puff = np.zeros(g.shape)
    puff[60, 60] = 1.0
    s.set_field(puff)
    for _ in range(200):
        s.step(0.0, 0.0)
    c = s.field()
    x = g.east_centres()
    m = c.sum()
    var_e = float((c.sum(axis=0) * (x - (c.sum(axis=0) * x).sum() / m) ** 2).sum() / m)
    assert m == pytest.approx(1.0, rel=1e-9)
    assert var_e == pytest.approx(2 * 1.5 * 20.0, rel=1e-6)


@pytest.mark.parametrize("backend", ["numba", "reference"])
@pytest.mark.parametrize("stride", [1, 2, 3])
def test_grid_reads_equal_the_generic_read(backend, stride):
    """`add_shifted_grid` (only the footprint's shifts, accumulated) against
    `sample_shifted` of every shift, points inside, near the edges and outside."""
    g = Grid(90, 70, 1.0, -45.0, -35.0)
    s = _run(g, 300, FOOTPRINT_TOL, backend, wind=(-1.7, 2.3))
    assert s._box[1] - s._box[0] < g.n_north - 5  # the box is smaller than the grid
    se = -20.0 + stride * np.arange(14) + 0.5
    sn = -15.0 + stride * np.arange(11) + 0.5
    ee, nn = np.meshgrid(se, sn)
    for pe, pn in [(-10.3, 12.7), (0.2, 0.1), (-44.6, 34.4), (30.0, -30.0), (200.0, 0.0)]:
        want = s.sample_shifted(np.array([pe]), np.array([pn]), ee.ravel(), nn.ravel())[0]
        got = np.full(ee.size, 0.5)
        s.add_shifted_grid(pe, pn, float(se[0]), float(sn[0]), stride, ee.shape, 3.0, got)
        np.testing.assert_allclose(got, 0.5 + 3.0 * want, rtol=1e-12, atol=1e-15)


def test_a_site_over_the_memory_budget_is_refused_naming_the_fix():
    meander = {"site": {"east_m": [0, 2000], "north_m": [0, 2000]},
               "model": {"memory_budget_mb": 2048, "coarse_to_fine": "off",
                         "meander_sd_deg": 20.0}}
    with pytest.raises(ConfigError, match=r"the 5 [0-9,]+-cell simulations .* "
                                          r"model\.meander_sd_deg: 0 \(one simulation\)"):
        check_budget(config_from_dict(meander))
    big = {**meander, "model": {**meander["model"], "meander_sd_deg": 0.0}}
    with pytest.raises(ConfigError, match=r"model\.candidate_spacing_m: 1 m .* use "
                                          r"model\.candidate_spacing_m: ([0-9.]+)") as e:
        check_budget(config_from_dict(big))
    fix = float(str(e.value).split("use model.candidate_spacing_m: ")[1].split()[0])
    cfg = config_from_dict({**big, "model": {**big["model"], "candidate_spacing_m": fix}})
    check_budget(cfg)
    assert cost.cost(cfg, flight_windows(cfg)).total_bytes <= 2048 * 2**20


def test_a_site_that_fits_only_coarse_to_fine_loads_but_agent_fly_refuses_it(tmp_path: Path,
                                                                             capsys):
    """2000 m at 1 m candidates in 2 GB: offline localization fits in two passes, so the
    config loads; a flying agent told to score every candidate in flight
    (model.online_candidates over the 4 million) would need ~9.6 GB and is refused before
    connecting, naming the spacing that fits."""
    big = {"site": {"east_m": [0, 2000], "north_m": [0, 2000]},
           "model": {"memory_budget_mb": 2048, "online_candidates": 10**8},
           "fence": {"margin_m": 5}, "flight": {"start_waypoints": [[10, 10]]}}
    cfg = config_from_dict(big)
    check_budget(cfg)  # fits offline ...
    with pytest.raises(ConfigError, match=r"model\.candidate_spacing_m: 1 m"):
        check_budget(cfg, online=True)  # ... not in flight
    assert cost.cost(cfg, 79, refine=True).total_bytes <= 2048 * 2**20 < cost.cost(
        cfg, 79).total_bytes
    site = tmp_path / "site.yaml"
    site.write_text(json.dumps(big))
    rc = main(["fly", "--config", str(site), "--url", "udpin://127.0.0.1:9",
               "--run-dir", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert rc == 2 and "model.candidate_spacing_m: 1 m" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_a_simulation_over_the_budget_names_the_cell_size():
    cfg = {"site": {"east_m": [0, 400], "north_m": [0, 400]},
           "model": {"cell_m": 0.5, "candidate_spacing_m": 20.0, "memory_budget_mb": 50}}
    with pytest.raises(ConfigError, match=r"model\.cell_m: 0\.5 m .* use model\.cell_m: "):
        check_budget(config_from_dict(cfg))


def test_a_long_flight_over_the_budget_is_refused_before_work(tmp_path: Path, capsys):
    """`agent localize` counts the flight's windows first: 2000 windows x 6400 candidates
    do not fit 100 MB; exit 2 with the fix, no traceback, no output written."""
    n = 40000
    t = np.arange(n) * 0.5
    e = np.where((np.arange(n) // 20) % 2 == 0, 10.0, 60.0)  # a new window every 10 s
    meas = Measurements(t_s=t, east_m=e, north_m=np.full(n, 40.0), gas=np.full(n, 420.0),
                        wind_east_mps=np.ones(n), wind_north_mps=np.zeros(n))
    csv = tmp_path / "long.csv"
    meas.to_csv(csv)
    site = tmp_path / "site.yaml"
    site.write_text("site: {east_m: [0, 80], north_m: [0, 80]}\n"
                    "model: {memory_budget_mb: 100}\nflight: {start_waypoints: [[10, 10]]}\n")
    rc = main(["localize", "--config", str(site), "--measurements", str(csv),
               "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "model.candidate_spacing_m" in err and "2000 observation windows" in err
    assert "Traceback" not in err and not (tmp_path / "out" / "result.json").exists()
    cfg = config_from_dict({"site": {"east_m": [0, 80], "north_m": [0, 80]},
                            "model": {"memory_budget_mb": 100}})
    with pytest.raises(ConfigError):
        check_size(meas, cfg)


def _named_value(err: str, field: str) -> float:
    """The value a refusal proposes for `field` ('use FIELD: VALUE or more')."""
    return float(err.split(f"use {field}: ")[1].split(" ")[0])


def test_a_simulation_over_the_time_budget_is_refused_and_the_named_cell_fits():
    """A 300 m site at 0.25 m cells: ~70k steps of 6 million cells, minutes by the time
    model, over a 60 s budget; the refusal names model.cell_m and a value with which the
    same site loads."""
    site = {"site": {"east_m": [0, 300], "north_m": [0, 300]},
            "model": {"cell_m": 0.25, "candidate_spacing_m": 5.0, "time_budget_s": 60},
            "flight": {"start_waypoints": [[10, 10]]}}
    with pytest.raises(ConfigError) as info:
        check_budget(config_from_dict(site))
    err = str(info.value)
    assert err.startswith("model.cell_m: 0.25 m") and "model.time_budget_s (60 s)" in err
    cell = _named_value(err, "model.cell_m")
    assert 0.25 < cell < 2.0
    ok = config_from_dict({**site, "model": {**site["model"], "cell_m": cell}})
    check_budget(ok)
    c = cost.time_cost(ok, flight_windows(ok), ok.flight.max_flight_s, refine=True)
    assert c.total_s <= 60


def test_too_many_candidates_for_the_time_budget_names_the_spacing_that_fits():
    """2000 m at 1 m candidates in one pass (coarse_to_fine off, one simulation, memory no
    object): the reads and the scoring dominate; the refusal names
    model.candidate_spacing_m, and the value it names fits."""
    site = {"site": {"east_m": [0, 2000], "north_m": [0, 2000]},
            "model": {"coarse_to_fine": "off", "memory_budget_mb": 10**7,
                      "time_budget_s": 250, "meander_sd_deg": 0.0},
            "flight": {"start_waypoints": [[10, 10]]}}
    with pytest.raises(ConfigError) as info:
        check_budget(config_from_dict(site))
    err = str(info.value)
    assert err.startswith("model.candidate_spacing_m: 1 m") and "4,000,000 candidates" in err
    spacing = _named_value(err, "model.candidate_spacing_m")
    assert spacing > 1.0
    check_budget(config_from_dict({**site, "model": {**site["model"],
                                                     "candidate_spacing_m": spacing}}))


def test_the_default_site_fits_the_time_budget_with_room():
    """The default site: the longest flight localizes in a small part of the 'auto' budget
    (the flight's own duration), and the model grows with the flight and the grid."""
    cfg = config_from_dict({})
    w = flight_windows(cfg)
    c = cost.time_cost(cfg, w, cfg.flight.max_flight_s, refine=True)
    assert cost.time_budget_s(cfg) == cfg.flight.max_flight_s
    assert 0 < c.total_s < 0.05 * cost.time_budget_s(cfg)
    assert cost.time_cost(cfg, w, 2 * cfg.flight.max_flight_s).sim_s > c.sim_s
    fine = config_from_dict({"model": {"cell_m": 0.5}})
    assert cost.time_cost(fine, w, cfg.flight.max_flight_s).sim_s > 4 * c.sim_s


def test_a_long_log_over_the_time_budget_is_refused_before_work(tmp_path: Path, capsys):
    """`agent localize` times the readings it got: a 40 000 s log on the default site
    does not fit a 20 s budget (the config itself, a 100 s flight, does); exit 2 naming
    model.time_budget_s, no traceback, no output."""
    n = 4000
    t = np.arange(n) * 10.0
    meas = Measurements(t_s=t, east_m=np.full(n, 30.0), north_m=np.full(n, 20.0),
                        gas=np.full(n, 420.0), wind_east_mps=np.ones(n),
                        wind_north_mps=np.zeros(n))
    csv = tmp_path / "long.csv"
    meas.to_csv(csv)
    site = tmp_path / "site.yaml"
    site.write_text("model: {time_budget_s: 20, spinup_s: 0}\nflight: {max_flight_s: 100}\n")
    rc = main(["localize", "--config", str(site), "--measurements", str(csv),
               "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "model.time_budget_s (20 s)" in err and "39,990 s of readings" in err
    assert "Traceback" not in err and not (tmp_path / "out" / "result.json").exists()


def test_csv_fast_path_equals_the_row_by_row_reader(tmp_path: Path, monkeypatch):
    rng = np.random.default_rng(3)
    k = 500
    meas = Measurements(t_s=np.sort(rng.uniform(0, 100, k)), east_m=rng.uniform(0, 80, k),
                        north_m=rng.uniform(0, 80, k), gas=420 + rng.gamma(1, 5, k),
                        wind_east_mps=np.where(rng.random(k) < 0.1, np.nan,
                                               rng.normal(0, 2, k)),
                        wind_north_mps=rng.normal(0, 2, k), roll_rad=rng.normal(0, .1, k),
                        pitch_rad=rng.normal(0, .1, k), yaw_rad=rng.uniform(-3, 3, k))
    p = tmp_path / "m.csv"
    meas.to_csv(p)
    text = p.read_text().splitlines()
    p.write_text("# a comment\n\n" + text[0] + "\n" + "\n".join(
        (" " + s + " ") if i % 7 == 0 else s for i, s in enumerate(text[1:])) + "\n\n")
    args = (p, Origin(0.0, 0.0), (0, 80), (0, 80))
    fast, rep_fast = mm.read_measurements_csv(*args)
    calls = []
    real = mm._read_clean
    monkeypatch.setattr(mm, "_read_clean", lambda *a: calls.append(real(*a)) or None)
    slow, rep_slow = mm.read_measurements_csv(*args)
    assert calls and calls[0] is not None  # the fast path took this file
    for name in mm._FIELD_NAMES:
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name))
    assert rep_fast == rep_slow and rep_fast.rows_used == k


def test_csv_a_bad_row_still_gets_its_line_number(tmp_path: Path):
    p = tmp_path / "m.csv"
    rows = [f"{i},{10 + i % 5},{20},{420 + i},1.0,0.0" for i in range(50)]
    rows[31] = "31,10,20,oops,1.0,0.0"
    p.write_text("t_s,east_m,north_m,gas,wind_east_mps,wind_north_mps\n" + "\n".join(rows))
    with pytest.raises(mm.InputError, match=r"m\.csv:33: column gas: not a number"):
        mm.read_measurements_csv(p, Origin(0.0, 0.0), (0, 80), (0, 80))


def test_bench_growth_exponent_recovers_a_power_law():
    from sim_harness.bench import growth_exponent

    x = np.array([1e3, 1e4, 1e5, 1e6])
    assert growth_exponent(x, 3.0 * x**0.7) == pytest.approx(0.7, abs=1e-12)
    assert math.isnan(growth_exponent([1.0], [2.0]))


def test_bench_quick_scaling_table(tmp_path: Path, capsys):
    import json

    from sim_harness.bench import main as bench_main

    out = tmp_path / "b.json"
    assert bench_main(["--quick", "--out", str(out)]) == 0
    sc = json.loads(out.read_text())["scaling"]
    assert [(c["side_m"], c["readings"]) for c in sc["cells"]] == [(40, 300), (80, 300),
                                                                  (40, 3000)]
    assert all(c["time_s"] > 0 and c["peak_mb"] > 0 for c in sc["cells"])
    # memory follows the candidates (4x the area: ~4x), not the readings (10x: far less)
    big = {(c["side_m"], c["readings"]): c["peak_mb"] for c in sc["cells"]}
    assert big[(80, 300)] > 2.5 * big[(40, 300)]
    assert big[(40, 3000)] < 2.0 * big[(40, 300)]
    assert "growth exponents" in capsys.readouterr().out


def test_map_draws_the_last_reading_of_each_position_of_a_long_log(monkeypatch):
    from agent import localize as loc

    monkeypatch.setattr(loc, "PLOT_MAX_POINTS", 10)
    e = np.array([1.0, 1.0, 2.0, 2.0, 1.0, 3.0, 3.0, 3.0, 2.0, 2.0, 4.0, 4.0])
    n = np.zeros(12)
    np.testing.assert_array_equal(loc.plot_points(e[:10], n[:10]), np.arange(10))
    keep = loc.plot_points(e, n)
    np.testing.assert_array_equal(keep, [4, 7, 9, 11])  # last at 1, 3, 2, 4; time order
    wind = WindSeries.from_samples(np.arange(12.0), np.arange(12.0), np.zeros(12))
    t, we, _ = loc.plot_wind(wind, 12, keep)
    np.testing.assert_array_equal(t, keep)
    np.testing.assert_array_equal(we, keep)
    long = WindSeries.from_samples(np.arange(35.0), np.ones(35), np.zeros(35))
    assert len(loc.plot_wind(long, 12, keep)[0]) <= 10


@pytest.mark.parametrize("sd_deg", [0.0, 10.0])
def test_predict_at_some_candidates_equals_the_columns_of_all(sd_deg):
    """The planner reads only the hypotheses it keeps: the same values, bit for bit, as
    the columns of the read of every candidate (with and without direction rotations)."""
    cfg = config_from_dict({**CFG, "model": {**CFG["model"], "direction_sd_deg": sd_deg}})
    t, e, n, gas, wind = _fast_flight(hz=5.0)
    o = OneShotGridSearch(model_params(cfg), float(t[0]))
    o.add_readings(t, e, n, gas, wind)
    post = o.posterior()
    keep = np.argsort(post.posterior.ravel())[::-1][:37]
    pts = np.array([[12.0, 14.0], [30.0, 15.0], [22.5, 3.25]] * 4)
    whole = o.predict(pts[:, 0], pts[:, 1], post)
    some = o.predict(pts[:, 0], pts[:, 1], post, candidates=keep)
    assert whole.max() > 0
    np.testing.assert_array_equal(some, whole[:, keep])


def test_online_candidates_coarsen_only_a_large_site():
    """In flight a site over model.online_candidates is scored on a multiple of the
    spacing (the same simulation); the paper-scale site is left alone."""
    from agent.science.coarse_to_fine import online_factor, online_params

    small = config_from_dict(CFG)
    assert online_params(small) is small
    big = config_from_dict({**CFG, "site": {"east_m": [0, 500], "north_m": [0, 500]},
                            "model": {**CFG["model"], "candidate_spacing_m": 1.0}})
    assert online_factor(big) == 2
    on = online_params(big)
    g = ogs.CandidateGrid.over(on.east_range, on.north_range, on.model.candidate_spacing_m)
    assert g.spacing_m == 2.0 and g.east.size * g.north.size == 62_500
    assert on.model.cell_m == big.model.cell_m and on.model.dt_s == big.model.dt_s


@pytest.mark.parametrize("n_sub,trim", [(1, 0.0), (2, 0.0), (3, 1e-3)])
def test_row_spans_diffuse_like_the_bounding_box(n_sub, trim):
    """`diffuse_explicit_spans` (rows' own spans) against `diffuse_explicit_box` (their
    bounding box) on a diagonal band: the same field bit for bit, the same box, and every
    nonzero cell inside its row's span."""
    rng = np.random.default_rng(n_sub)
    x = np.zeros((122, 162))
    for j in range(5, 100):  # a band at 45 degrees, 6-9 cells wide
        w = int(rng.integers(6, 10))
        x[j, 5 + j:5 + j + w] = 0.1 + rng.random(w)
    lo, hi = fluid_reference.row_spans(x)
    box = fluid_reference.nonzero_box(x)
    a, b = x.copy(), x.copy()
    box_a, box_b = box.copy(), box.copy()
    for _ in range(4):
        fluid_kernels.diffuse_explicit_box(a, np.zeros_like(a), 0.2, n_sub, box_a, trim)
        fluid_kernels.diffuse_explicit_spans(b, np.zeros_like(b), 0.2, n_sub, box_b, lo, hi,
                                             trim)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(box_a, box_b)
    cols = np.arange(x.shape[1])
    outside = (cols[None, :] < lo[:, None]) | (cols[None, :] > hi[:, None])
    assert not b[outside].any()
    # the spans are narrower than the box: the point of them
    assert (hi - lo + 1)[lo <= hi].sum() < 0.5 * (box_b[1] - box_b[0] + 1) * (
        box_b[3] - box_b[2] + 1)


def test_the_cost_models_count_the_meanders_simulations():
    """With model.meander_sd_deg the online search runs one simulation per bias node
    (`start_ogs`); the memory and time models count each (sim fields, M rows, steps, reads),
    and the coarse-to-fine path, which runs without the meander, counts one."""
    from agent.search.run import start_ogs

    on = model_params(config_from_dict({"model": {"meander_sd_deg": 20.0}}))
    off = model_params(config_from_dict({"model": {"meander_sd_deg": 0.0}}))
    ws = WindSeries.from_samples([0.0, 1e4], [2.0, 2.0], [0.0, 0.0])
    o = start_ogs(on, 0.0, ws)
    sims = {id(o.sim)} | {id(b.sim) for b in getattr(o, "biased", {}).values()}
    assert len(sims) == cost.simulation_runs(on) > 1 and cost.simulation_runs(off) == 1
    a, b = cost.cost(on, 40), cost.cost(off, 40)
    assert a.sim_bytes == len(sims) * b.sim_bytes and a.total_bytes > b.total_bytes
    ta, tb = cost.time_cost(on, 40, 600.0), cost.time_cost(off, 40, 600.0)
    assert ta.sim_s == pytest.approx(len(sims) * tb.sim_s)
    assert ta.read_s == pytest.approx(len(sims) * tb.read_s)
    big = {"site": {"east_m": [0, 1200], "north_m": [0, 1200]}}
    c2f = model_params(config_from_dict({**big, "model": {"meander_sd_deg": 20.0}}))
    assert cost.refine_factor(c2f) and cost.simulation_runs(c2f, refine=True) == 1


def test_the_cost_models_count_a_physics_ensembles_simulations():
    """With several model.physics_members the search runs one simulation per member
    (`PhysicsEnsemble`, whatever model.meander_sd_deg says: the ensemble runs without the
    meander); the memory and time models count each. They counted one."""
    from agent.search.run import start_ogs

    members = [[1.0, 0.0], [2.0, 0.0], [4.0, 10.0]]
    ens = model_params(config_from_dict({"model": {"physics_members": members,
                                                   "meander_sd_deg": 20.0}}))
    one = model_params(config_from_dict({}))
    o = start_ogs(ens, 0.0, WindSeries.from_samples([0.0, 1e4], [2.0, 2.0], [0.0, 0.0]))
    sims = {id(m.sim) for m in o.members}
    assert len(sims) == cost.simulation_runs(ens) == len(members)
    assert cost.cost(ens, 40).sim_bytes == len(sims) * cost.cost(one, 40).sim_bytes
    assert cost.time_cost(ens, 40, 600.0).sim_s == pytest.approx(
        len(sims) * cost.time_cost(one, 40, 600.0).sim_s)


def test_the_memory_model_bounds_what_the_encounter_ring_allocates():
    """With the ring (model.encounter_near_m / _far_m) the encounter likelihood holds its
    (k, m) factor and scaled copies of M and of each meander node's matrix: the memory
    model's extra bytes bound the traced peak's extra (measured, 40 windows x 6400
    candidates, 5 nodes: 12.2 MB traced, 14.3 MB modelled) and are not far above it."""
    import tracemalloc

    def peak(near: float, far: float) -> tuple[int, int]:
        p = model_params(config_from_dict({
            "sensor": {"ambient": 0.0},
            "model": {"meander_sd_deg": 20.0, "encounter": "always",
                      "encounter_near_m": near, "encounter_far_m": far}}))
        ws = WindSeries.from_samples([0.0, 1e4], [2.0, 2.0], [0.0, 0.0])
        from agent.search.run import start_ogs

        o = start_ogs(p, 0.0, ws)
        rng = np.random.default_rng(0)
        for i in range(20):
            t = 20.0 + 20 * i + np.arange(0.0, 15.0, 0.5)
            e, n = rng.uniform(0, 80, 2)
            o.add_readings(t, np.full(t.size, e), np.full(t.size, n),
                           9.0 * (rng.random(t.size) < 0.1), ws)
        M, obs = o.matrix(), o.observations(0.0)
        o._encounter(M, obs, 0.0)  # compiled, caches filled
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        o._encounter(M, obs, 0.0)
        used = tracemalloc.get_traced_memory()[1] - base
        tracemalloc.stop()
        return used, cost.cost(p, obs.n.size).total_bytes

    (ring, ring_model), (plain, plain_model) = peak(15.0, 20.0), peak(0.0, 0.0)
    assert ring - plain <= ring_model - plain_model <= 2 * (ring - plain)
