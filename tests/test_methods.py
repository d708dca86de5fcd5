"""Localization methods behind one interface (sim_harness.methods): each baseline on cases
with a known answer, the OGS adapter against agent.localize, and every method end to end
on one small synthetic flight through the turbulent truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.special import k0

from agent.io.config import Config, SensorCfg, config_from_dict
from agent.io.measurements import Measurements
from agent.localize import localize
from sim_harness.methods import (
    NAMES,
    GPMethod,
    Infotaxis,
    KernelDMV,
    OGSMethod,
    OGSObjective,
    Site,
    TDKernelDMVW,
    make,
    minimise,
    site_config,
)
from sim_harness.methods.infotaxis import encounter_rate, entropy

# ambient fixed at 0: the methods see the readings themselves as the excess
ZERO_AMBIENT = dataclasses.replace(Config(), sensor=SensorCfg(ambient=0.0))


def readings(pts, gas, wind=(0.0, 0.0), t=None) -> Measurements:
    pts = np.atleast_2d(np.asarray(pts, float))
    k = len(pts)
    t = np.arange(k, dtype=float) if t is None else np.asarray(t, float)
    return Measurements(t_s=t, east_m=pts[:, 0], north_m=pts[:, 1], gas=np.asarray(gas, float),
                        wind_east_mps=np.full(k, wind[0]), wind_north_mps=np.full(k, wind[1]))


def normal2(d2, sigma):
    return np.exp(-0.5 * d2 / sigma**2) / (2 * np.pi * sigma**2)


def cell_value(east, north, values, e, n):
    return values[int(np.argmin(abs(north - n))), int(np.argmin(abs(east - e)))]


# --- Kernel DM+V ---------------------------------------------------------------------------


def test_dmv_single_reading_is_the_kernel_and_the_confidence_squares_w():
    """One reading r at a cell centre, r0 = 0: mean = r * alpha with
    alpha = 1 - exp(-W^2/sigma_W^2), W = N(d; sigma), sigma_W = N(0; sigma), i.e.
    r * (1 - exp(-exp(-d^2/sigma^2))). Without the square it would be exp(-d^2/(2 sigma^2))."""
    site, sigma = Site((0, 20), (0, 20), 0.5), 2.0
    m = KernelDMV(kernel_size=sigma, evaluation_radius=0, cell_m=0.5, r0=0.0,
                  cfg=ZERO_AMBIENT).fit(readings([(10.25, 10.25)], [40.0]), site)
    e, n, mean = m.map()
    ee, nn = np.meshgrid(e, n)
    d2 = (ee - 10.25) ** 2 + (nn - 10.25) ** 2
    np.testing.assert_allclose(m.weight_map, normal2(d2, sigma), rtol=1e-12)
    np.testing.assert_allclose(m.confidence_map, 1 - np.exp(-np.exp(-d2 / sigma**2)), rtol=1e-12)
    np.testing.assert_allclose(mean, 40.0 * m.confidence_map, rtol=1e-12)
    assert cell_value(e, n, m.confidence_map, 10.25, 10.25) == pytest.approx(1 - np.exp(-1))
    assert m.source() == (10.25, 10.25)


def test_dmv_mean_and_variance_maps_follow_the_formulas_and_fall_to_r0_far_away():
    site, sigma = Site((0, 60), (0, 60), 1.0), 2.0
    pts, r = np.array([(8.5, 10.5), (12.5, 10.5)]), np.array([10.0, 30.0])
    m = KernelDMV(kernel_size=sigma, evaluation_radius=0, cell_m=1.0,
                  cfg=ZERO_AMBIENT).fit(readings(pts, r), site)
    e, n, mean = m.map()
    assert m.r0 == 20.0 and m.v0 == 100.0  # mean and variance of all readings
    sw = normal2(0.0, sigma)
    for ce, cn in [(10.5, 10.5), (9.5, 12.5), (14.5, 8.5)]:  # by hand, cell by cell
        w = normal2(((pts - (ce, cn)) ** 2).sum(axis=1), sigma)
        a = 1 - np.exp(-w.sum() ** 2 / sw**2)
        want = a * (w @ r) / w.sum() + (1 - a) * 20.0
        assert cell_value(e, n, mean, ce, cn) == pytest.approx(want, rel=1e-12)
        # variance: residuals against the mean map at each reading's own cell
        res = r - np.array([cell_value(e, n, mean, *p) for p in pts])
        want_v = a * (w @ res**2) / w.sum() + (1 - a) * 100.0
        assert cell_value(e, n, m.variance_map, ce, cn) == pytest.approx(want_v, rel=1e-12)
    assert mean[-1, -1] == pytest.approx(20.0, abs=1e-9)  # far away: r0
    assert m.variance_map[-1, -1] == pytest.approx(100.0, abs=1e-9)
    assert 10.5 < m.source()[0] <= 13.5  # toward the higher reading


def test_dmvw_kernel_is_stretched_along_the_wind_and_keeps_its_area():
    site, sigma, gamma, speed = Site((0, 40), (0, 40), 0.25), 2.0, 1.0, 3.0
    a, b = sigma + gamma * speed, sigma**2 / (sigma + gamma * speed)
    c = (20.125, 20.125)
    for wind, along in (((speed, 0.0), (1, 0)), ((0.0, -speed), (0, 1))):
        m = KernelDMV(kernel_size=sigma, evaluation_radius=0, cell_m=0.25, wind_scale=gamma,
                      cfg=ZERO_AMBIENT).fit(readings([c], [1.0], wind=wind), site)
        e, n, _ = m.map()
        W = m.weight_map
        d = 3.0
        across = (along[1], along[0])
        w_along = cell_value(e, n, W, c[0] + d * along[0], c[1] + d * along[1])
        w_across = cell_value(e, n, W, c[0] + d * across[0], c[1] + d * across[1])
        n0 = normal2(0.0, sigma)  # a*b = sigma^2: the peak is the round kernel's
        assert cell_value(e, n, W, *c) == pytest.approx(n0, rel=1e-12)
        assert w_along == pytest.approx(n0 * np.exp(-0.5 * d**2 / a**2), rel=1e-12)
        assert w_across == pytest.approx(n0 * np.exp(-0.5 * d**2 / b**2), rel=1e-12)
        assert W.sum() * 0.25**2 == pytest.approx(1.0, rel=1e-3)  # a normalised density
    m0 = KernelDMV(kernel_size=sigma, evaluation_radius=0, cell_m=0.25,
                   cfg=ZERO_AMBIENT).fit(readings([c], [1.0], wind=(speed, 0.0)), site)
    np.testing.assert_allclose(m0.weight_map, m0.weight_map.T, rtol=1e-12)  # gamma 0: round


def test_td_weights_decay_with_age():
    """Two readings at one spot, 10 s apart, beta 0.1/s: the older counts e^-1 as much."""
    site = Site((0, 20), (0, 20), 0.5)
    m = TDKernelDMVW(kernel_size=2.0, cell_m=0.5, time_scale=0.1, wind_scale=0.0,
                     cfg=ZERO_AMBIENT).fit(
        readings([(10.25, 10.25)] * 2, [10.0, 30.0], t=[0.0, 10.0]), site)
    e, n, mean = m.map()
    want = (10 * np.exp(-1) + 30) / (np.exp(-1) + 1)
    assert m.r0 == pytest.approx(want)
    assert cell_value(e, n, mean, 10.25, 10.25) == pytest.approx(want, rel=1e-12)
    assert m.name == "td-kernel-dmvw" and m.gamma == 0.0
    assert TDKernelDMVW().gamma == 0.001 and TDKernelDMVW().beta == 1.0  # the paper's


# --- GP ----------------------------------------------------------------------------------


def test_gp_posterior_interpolates_training_points_and_reverts_to_the_prior():
    site = Site((0, 40), (0, 40), 1.0)
    pts = np.array([(5.5, 5.5), (20.5, 10.5), (30.5, 30.5), (10.5, 25.5), (25.5, 20.5)])
    y = np.array([1.0, 12.0, 3.0, -2.0, 6.0])
    m = GPMethod(noise_var=1e-8, normalize="none", cfg=ZERO_AMBIENT).fit(readings(pts, y), site)
    mean, std = m.predict(pts)
    np.testing.assert_allclose(mean, y, atol=1e-4)
    assert np.all(std < 1e-3)
    far_mean, far_std = m.predict(np.array([[200.0, 200.0]]))
    assert abs(far_mean[0]) < 1e-6 and far_std[0] == pytest.approx(np.sqrt(15.0), rel=1e-6)
    assert np.hypot(*(np.array(m.source()) - (20.5, 10.5))) <= 2.0  # peak of the mean
    # UCB (mean + 3 std) prefers an unvisited point to a visited low one
    wp = m.next_waypoint((5.5, 5.5), ((-5, 45), (-5, 45)), 10.0)
    assert np.hypot(wp[0] - 5.5, wp[1] - 5.5) > 5.0


# --- Infotaxis ---------------------------------------------------------------------------


def test_encounter_rate_is_vergassolas_formula_and_larger_downwind():
    D, tau, a, R, v = 1.0, 100.0, 0.1, 2.0, (2.0, 0.0)
    lam = np.sqrt(D * tau / (1 + 4.0 * tau / (4 * D)))
    src = np.array([10.0]), np.array([10.0])
    sensor = np.array([14.0, 6.0, 10.0]), np.array([11.0, 11.0, 14.0])  # down, up, across
    mu = encounter_rate(*sensor, *src, np.full(3, v[0]), np.full(3, v[1]), emission_rate=R,
                        diffusivity=D, lifetime_s=tau, sensor_radius_m=a)[:, 0]
    d = np.hypot(sensor[0] - 10, sensor[1] - 10)
    want = R / np.log(lam / a) * np.exp((sensor[0] - 10) * v[0] / (2 * D)) * k0(d / lam)
    np.testing.assert_allclose(mu, want, rtol=1e-10)
    assert mu[0] > mu[2] > mu[1]


def test_infotaxis_belief_sums_to_one_and_moves_toward_a_detection():
    site = Site((0, 40), (0, 40), 1.0)
    kw = dict(diffusivity=1.0, lifetime_s=100.0, emission_rate=5.0, threshold=5.0,
              cfg=ZERO_AMBIENT)
    p = (20.5, 20.5)
    hit = Infotaxis(**kw).fit(readings([p], [50.0], wind=(2.0, 0.0)), site)
    miss = Infotaxis(**kw).fit(readings([p], [0.0], wind=(2.0, 0.0)), site)
    e, n, b = hit.map()
    ee, nn = np.meshgrid(e, n)
    upwind = (ee < p[0]) & (ee > p[0] - 10) & (abs(nn - p[1]) < 3)
    uniform = upwind.mean()
    assert b.sum() == pytest.approx(1.0) and miss.map()[2].sum() == pytest.approx(1.0)
    assert b[upwind].sum() > 5 * uniform  # a hit pulls the belief to just upwind of it
    assert miss.map()[2][upwind].sum() < uniform  # a miss pushes it away
    se, sn = hit.source()
    assert p[0] - 10 < se <= p[0] and abs(sn - p[1]) < 3
    # expected entropy after a hover never exceeds the entropy now (information does not
    # hurt on average); a hover where no hypothesis predicts gas teaches nothing
    s_now = entropy(b.ravel())
    moves = np.array([(30.5, 20.5), (40.5, 20.5), (20.5, 20.5), (30.5, 30.5), (30.5, 10.5)])
    es = hit.expected_entropy(moves)
    assert np.all(es <= s_now + 1e-12)
    assert s_now - hit.expected_entropy(np.array([[2.0, 2.0]]))[0] < 0.01
    assert s_now - es.min() > 0.2
    wp = hit.next_waypoint((30.5, 20.5), ((-5, 45), (-5, 45)), 10.0)
    assert wp == tuple(moves[int(np.argmin(es))])  # stay or a neighbour: the least E[S']


# --- Bayesian optimisation -------------------------------------------------------------


@pytest.mark.parametrize("kind", ["lcb", "ei", "pi"])
def test_bo_finds_the_minimum_of_a_quadratic(kind):
    grid = np.stack(np.meshgrid(np.arange(0.25, 10, 0.5), np.arange(0.25, 10, 0.5)), -1)
    calls = []

    def f(x):
        calls.append(x)
        return (x[0] - 3.1) ** 2 + 2 * (x[1] - 6.8) ** 2

    res = minimise(f, [(0, 10), (0, 10)], grid.reshape(-1, 2), budget=15, n_init=5,
                   kind=kind, alpha=2.0, n_restarts=0, seed=1)
    assert len(calls) == 15 == len(res.y)
    assert len({tuple(x) for x in res.x}) == 15  # never the same point twice
    assert np.hypot(*(res.best_x - (3.1, 6.8))) <= 0.8


# --- one small synthetic flight ------------------------------------------------------

SITE = Site((0, 30), (0, 30), 1.0)
SOURCE = (20.0, 14.0)
FENCE = ((-10.0, 40.0), (-10.0, 40.0))


@pytest.fixture(scope="module")
def flight():
    from sim_harness.scenario import PlumeTruth, Scenario, SourceCfg, WindSchedule
    from sim_harness.synth import lawnmower, synth_flight

    sc = Scenario(seed=3, source=SourceCfg(*SOURCE, release_rate=500.0),
                  wind=WindSchedule(kind="constant", speed_mps=2.0, toward_deg=270),
                  plume=PlumeTruth(margin_m=10.0, spinup_s=60.0))
    meas, _ = synth_flight(sc, SITE.east_range, SITE.north_range,
                           lawnmower(SITE.east_range, SITE.north_range, 3, 3), hover_s=6.0)
    cfg = config_from_dict({"site": {"east_m": [0, 30], "north_m": [0, 30]},
                            "model": {"cell_m": 2.0, "candidate_spacing_m": 1.0},
                            "flight": {"start_waypoints": [[5, 5]]}})
    return meas, cfg


def test_ogs_adapter_is_agent_localize(flight):
    meas, cfg = flight
    want, _ = localize(meas, cfg)
    for rule in ("map", "info"):
        m = OGSMethod(rule, cfg=cfg).fit(meas, Site.from_config(cfg))
        e, n, post = m.map()
        np.testing.assert_array_equal(post, want.posterior)
        np.testing.assert_array_equal(e, want.grid.east)
        assert m.source() == (want.map_east_m, want.map_north_m)
    # the estimate itself, a fixed target: only the hovers at (15, 15) and (5, 15) see the
    # plume (wind toward west), so the flight places the source between (15, 15) and the
    # clean (25, 15) upwind, within half the 10 m row spacing crosswind: east 15-25, north
    # 10-20, and within the project's 5 m success radius (measured 3.5 m; it was 5.5 with
    # the robust likelihood alone, and the bound was loosened to 7 then)
    e, n = m.source()
    assert 15.0 <= e <= 25.0 and 10.0 <= n <= 20.0, (e, n)
    assert np.hypot(e - SOURCE[0], n - SOURCE[1]) < 5.0


def test_bo_objective_is_ogs_likelihood_at_the_candidates(flight):
    """With OGS's own (shifted) domain, one simulation per location reproduces OGS's
    log-likelihood of that candidate: BO and OGS optimise the same objective."""
    meas, cfg = flight
    want, _ = localize(meas, cfg)
    obj = OGSObjective(meas, site_config(SITE, cfg), domain="ogs")
    for jn, ie in [(14, 20), (5, 5), (25, 12)]:
        ll = obj.log_likelihood(float(want.grid.east[ie]), float(want.grid.north[jn]))
        assert ll == pytest.approx(want.log_likelihood[jn, ie], rel=1e-6, abs=1e-6)
    assert obj.n_simulations == 3
    site_obj = OGSObjective(meas, site_config(SITE, cfg), domain="site")  # the cheap domain
    assert site_obj(np.array(SOURCE)) < site_obj(np.array([5.0, 25.0]))


SETTINGS = {"ogs": {}, "bo": {"budget": 5, "n_init": 3, "n_restarts": 0},
            "kernel-dmv": {"cell_m": 1.0}, "td-kernel-dmvw": {"cell_m": 1.0}}


@pytest.mark.parametrize("name", NAMES)
def test_every_method_fits_and_answers_inside_the_site(flight, name):
    meas, cfg = flight
    kw = dict(SETTINGS.get(name.split("-")[0], SETTINGS.get(name, {})))
    if name.startswith(("ogs", "bo")):
        kw["cfg"] = cfg
    m = make(name, **kw).fit(meas, SITE)
    assert m.name == name
    se, sn = m.source()
    assert np.isfinite([se, sn]).all() and SITE.contains(se, sn)
    e, n, v = m.map()
    assert v.shape == (len(n), len(e)) and np.isfinite(v).all()
    assert SITE.contains(e, SITE.north_range[0]).all() and SITE.contains(0, n).all()
    cur = (5.0, 5.0)
    wp = m.next_waypoint(cur, FENCE, 12.0)
    assert np.isfinite(wp).all()
    assert FENCE[0][0] <= wp[0] <= FENCE[0][1] and FENCE[1][0] <= wp[1] <= FENCE[1][1]
    assert np.hypot(wp[0] - cur[0], wp[1] - cur[1]) <= 12.0 + 1e-9


def test_make_rejects_unknown_names():
    with pytest.raises(ValueError, match="unknown method"):
        make("nope")
