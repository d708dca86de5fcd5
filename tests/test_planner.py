"""Waypoint rules: the expected-information-gain estimate against known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.io.model_params import model_params
from agent.science.planner import (
    acquire_weights,
    choose_next,
    constrain,
    expected_gain,
    filament_reach,
)


def _gain(pred, prior, sigma, backend="numba", n=400):
    return expected_gain(np.asarray(pred, float), np.asarray(prior, float),
                         np.asarray(sigma, float), np.random.default_rng(0), n, backend)


@pytest.mark.parametrize("backend", ["numba", "reference"])
def test_gain_is_the_prior_entropy_for_a_perfect_test_and_zero_for_a_useless_one(backend):
    prior = [0.5, 0.5]
    # point 0 tells the two hypotheses apart (100 sigma), point 1 cannot (same prediction)
    g = _gain([[0.0, 100.0], [5.0, 5.0]], prior, np.ones((2, 2)), backend)
    assert g[0] == pytest.approx(math.log(2), abs=1e-9)
    assert abs(g[1]) < 1e-12
    # three hypotheses, one point that singles out hypothesis 0 only: the gain is the
    # expected entropy drop, 1/3 * H(1) + 2/3 * (H - log 2) = log 3 - 2/3 log 2
    g3 = _gain([[50.0, 0.0, 0.0]], [1 / 3] * 3, np.ones((1, 3)), backend, n=3000)
    assert g3[0] == pytest.approx(math.log(3) - 2 / 3 * math.log(2), abs=0.02)


def test_gain_kernel_equals_reference_with_silent_hypotheses():
    """The numba kernel sums hypotheses that predict nothing at a point as one group; the
    reference keeps every hypothesis: same gains to 1e-9 nats."""
    rng = np.random.default_rng(5)
    p, h = 40, 300
    pred = rng.exponential(2.0, (p, h)) * (rng.random((p, h)) < 0.3)
    sigma = np.sqrt(0.3 + 0.36 * pred**2)
    prior = rng.dirichlet(np.full(h, 0.3))
    prior[:5] = 0.0  # zero-mass hypotheses are allowed
    prior /= prior.sum()
    gn = _gain(pred, prior, sigma, "numba", 48)
    gr = _gain(pred, prior, sigma, "reference", 48)
    assert np.abs(gn - gr).max() < 1e-9
    assert np.all(gn > -1e-9) and np.all(gn <= -np.sum(prior[prior > 0] *
                                                      np.log(prior[prior > 0])) + 1e-9)


def test_constrain_keeps_targets_in_the_fence_and_within_a_leg():
    box = ((0.0, 50.0), (0.0, 40.0))
    (e, n), changed = constrain((10.0, 10.0), (80.0, 10.0), box, 100.0)
    assert (e, n) == (50.0, 10.0) and changed
    (e, n), changed = constrain((10.0, 10.0), (40.0, 50.0), box, 20.0)
    assert math.hypot(e - 10, n - 10) == pytest.approx(20.0) and 0 <= n <= 40 and changed
    assert constrain((10.0, 10.0), (12.0, 11.0), box, 20.0) == ((12.0, 11.0), False)


def _ogs_with_silent_hovers(points, wind=(2.0, 0.0), gas=None, east_m=30.0):
    """OGS over a east_m x 30 m site (2 m cells), constant wind (east, north m/s toward),
    15 s hovers at `points` reading ambient (420) unless `gas` (per hover) is given."""
    from agent.io.config import config_from_dict
    from agent.science.ogs import OneShotGridSearch
    from agent.science.wind import WindSeries

    cfg = config_from_dict({"site": {"east_m": [0, east_m], "north_m": [0, 30]},
                            "sensor": {"ambient": 420.0},
                            "model": {"cell_m": 2.0, "candidate_spacing_m": 2.0},
                            "fence": {"margin_m": 5.0},
                            "flight": {"start_waypoints": [[5, 5]]}})
    ws = WindSeries.from_samples([0.0, 1e4], [wind[0]] * 2, [wind[1]] * 2)
    ogs = OneShotGridSearch(model_params(cfg), 1.0, first_wind_mps=float(np.hypot(*wind)))
    for k, (e, n) in enumerate(points):
        t = 1.0 + 20.0 * k + np.arange(0.0, 15.0, 0.5)
        g = np.full(t.size, 420.0 + (0.0 if gas is None else float(gas[k])))
        ogs.add_readings(t, np.full(t.size, e), np.full(t.size, n), g, ws)
    return cfg, ogs


def test_no_detection_excludes_the_sources_upwind_of_a_silent_hover():
    """Wind toward east: a hover at (20, 15) that saw nothing rules out sources a few
    metres west of it (their plume covered it), not those east (downwind) of it."""
    cfg, ogs = _ogs_with_silent_hovers([(20.0, 15.0)])
    e, n = ogs.cand_east, ogs.cand_north
    upwind = (np.abs(n - 15.0) < 2) & (e > 12) & (e < 19)
    downwind = (np.abs(n - 15.0) < 2) & (e > 24)
    # a bigger leak would have been seen further: excluded harder (clipped at e^-3)
    for release, most in ((100.0, 0.5), (500.0, 0.051)):
        w = acquire_weights(ogs.matrix(), ogs.east, ogs.north, release, 8.0)
        assert w[upwind].max() < most and w[downwind].min() > 0.9
        assert w.max() == pytest.approx(1.0)


def test_acquire_goes_downwind_and_confirm_goes_to_where_the_estimate_predicts_gas():
    from agent.io.config import fence_box

    cfg, ogs = _ogs_with_silent_hovers([(15.0, 5.0)])
    post = ogs.posterior()
    for wind_east in (2.0, -2.0):
        cfg, ogs = _ogs_with_silent_hovers([(15.0, 5.0)], wind=(wind_east, 0.0))
        post = ogs.posterior()
        c = choose_next("acquire", ogs, post, (15.0, 5.0), fence_box(cfg), 40.0)
        assert c.rule == "acquire" and 0 < c.p_see <= 1
        # every plume lies downwind of its source: the best place to meet one is downwind
        assert (c.east_m - 15.0) * np.sign(wind_east) > 5.0
    # a hover that saw gas 4 m east of (14, 15), wind toward east: confirm goes downwind of
    # the estimate, within 4 m of it
    cfg, ogs = _ogs_with_silent_hovers([(18.0, 15.0), (5.0, 5.0)], gas=[60.0, 0.0])
    post = ogs.posterior()
    c = choose_next("confirm", ogs, post, (5.0, 5.0), fence_box(cfg), 40.0)
    d = math.hypot(c.east_m - post.map_east_m, c.north_m - post.map_north_m)
    assert c.rule == "confirm" and d <= 4.0 + 1e-9 and c.east_m > post.map_east_m


def test_with_a_reach_the_cast_looks_near_the_sources_not_at_the_downwind_fence():
    """flight.acquire_reach_m: a filament far downwind is too dilute to read as a hit, so
    a candidate's plume is met near it. An 80 m site, wind toward east, one silent hover
    near the upwind edge: the mean plume alone sends the next look to the downwind fence
    (every candidate's plume passes there); with a 10 m reach it stays among the
    candidates, and the silent hover rules out the candidates just upwind of it, not
    those 30 m upwind of a point."""
    from agent.io.config import fence_box

    looked = [(10.0, 15.0)]
    cfg, ogs = _ogs_with_silent_hovers(looked, east_m=80.0)
    post, box = ogs.posterior(), fence_box(cfg)
    kw = dict(acquire_miss=0.5, cast_spacing_m=8.0)
    far = choose_next("acquire", ogs, post, looked[0], box, 100.0, **kw)
    near = choose_next("acquire", ogs, post, looked[0], box, 100.0, reach_m=10.0, **kw)
    # inside the search area (candidates to 80 m), not on the fence beyond it (82.5 m): the
    # reach's chance is flat from 30 m to 70 m (0.020-0.022, the fence 0.017), so where in
    # that span is the nearness preference's choice, not the reach's
    assert far.east_m > 80.0 and 15.0 < near.east_m < 80.0, (far, near)
    cfg, ogs = _ogs_with_silent_hovers([(40.0, 15.0)], east_m=80.0)
    e, n = ogs.cand_east, ogs.cand_north
    close = (np.abs(n - 15.0) < 2) & (e > 33) & (e < 38)  # 2-7 m upwind
    away = (np.abs(n - 15.0) < 2) & (e > 8) & (e < 12)  # ~30 m upwind
    reach = filament_reach(ogs.east, ogs.north, e, n, 10.0)
    w0 = acquire_weights(ogs.matrix(), ogs.east, ogs.north, 100.0, 8.0, math.log(2.0))
    w = acquire_weights(ogs.matrix(), ogs.east, ogs.north, 100.0, 8.0, math.log(2.0),
                        reach=reach)
    assert w0[away].max() < 0.75 and w[away].min() > 0.95  # the mean plume's exclusion gone
    assert w[close].max() < 0.6 and w0[close].max() < 0.6


def test_filament_reach_is_an_exponential_in_the_distance_and_off_at_zero():
    d = filament_reach([0.0, 3.0], [0.0, 4.0], np.array([0.0, 3.0]), np.array([0.0, 0.0]),
                       10.0)
    assert d == pytest.approx(np.exp(-np.array([[0.0, 3.0], [5.0, 4.0]]) / 10.0))
    assert np.all(filament_reach([1.0], [2.0], np.zeros(3), np.zeros(3), 0.0) == 1.0)


def test_acquire_casts_instead_of_repeating_a_silent_spot():
    """Before the plume is met: with flight.cast_spacing_m the next look is not where the
    search already looked (a cast across the plume's path), and with acquire_miss 0.5 a
    silent hover rules a candidate out by at most log 2 (a thin plume is easily missed)."""
    from agent.io.config import fence_box

    looked = [(30.0, 5.0), (30.0, 13.0), (30.0, 21.0)]  # the downwind edge, wind toward east
    cfg, ogs = _ogs_with_silent_hovers(looked)
    post = ogs.posterior()
    obs = ogs.observations()
    w = acquire_weights(ogs.matrix(), obs.east, obs.north, 100.0, 8.0,
                             max_penalty=math.log(2.0))
    assert w.min() >= 0.5 ** len(looked) - 1e-12  # log 2 per silent hover at most
    c = choose_next("acquire", ogs, post, looked[-1], fence_box(cfg), 40.0,
                    acquire_miss=0.5, cast_spacing_m=8.0)
    d = min(math.hypot(c.east_m - e, c.north_m - n) for e, n in looked)
    assert c.rule == "acquire" and d >= 6.0, (c, d)  # the old rule: 4.0 m (next door)


def test_acquire_prefers_nearer_points_relative_to_the_chance_not_absolutely():
    """Before the plume is met, a thin plume's chance to be seen is ~0.01 at every point
    (pompy, acquire_miss 0.5). The preference for nearer points is 1% of that chance per
    leg, so the point chosen does not depend on the chance's scale (here the detection
    level: p_see ~ q M / level while it is small), and the cast leaves a spot it looked at:
    an absolute 0.01 per leg outweighed chances that small, and a fresh-seed mission hovered
    at one silent spot six times (its discounted chance 0, the distance's cost 0)."""
    from agent.io.config import fence_box

    looked = [(30.0, 5.0), (30.0, 13.0), (30.0, 21.0)]
    cfg, ogs = _ogs_with_silent_hovers(looked)
    post, box = ogs.posterior(), fence_box(cfg)
    kw = dict(acquire_miss=0.5, cast_spacing_m=8.0)
    picks = [choose_next("acquire", ogs, post, looked[-1], box, 40.0, detection_level=lv,
                         **kw) for lv in (8e3, 8e4, 8e5)]
    assert all(0 < c.p_see for c in picks) and picks[0].p_see < 2e-3, picks
    assert len({(c.east_m, c.north_m) for c in picks}) == 1, picks
    d = min(math.hypot(picks[2].east_m - e, picks[2].north_m - n) for e, n in looked)
    assert d >= 6.0, (picks[2], d)


def test_acquire_surges_toward_the_sources_a_hit_points_to():
    """Before detection, a hover that met the plume (readings over the detection level)
    makes likely the sources whose plume covers it (upwind of it) instead of ruling them
    out as a silent hover would; with flight.surge_m the next look goes upwind of the hit,
    toward them. Wind toward east; silent hovers on the downwind edge, the hit at (22, 15)."""
    from agent.io.config import fence_box

    looked = [(28.0, 5.0), (28.0, 25.0), (22.0, 15.0)]
    cfg, ogs = _ogs_with_silent_hovers(looked, gas=[0.0, 0.0, 12.0])
    post = ogs.posterior()
    obs = ogs.observations()
    hits = ogs.hits(8.0)
    assert hits[:2].sum() == 0 and hits[2:].sum() > 0
    e, n = ogs.cand_east, ogs.cand_north
    upwind = (np.abs(n - 15.0) < 2) & (e > 12) & (e < 19)
    aside = (np.abs(n - 15.0) > 8) & (e > 12) & (e < 19)
    w = acquire_weights(ogs.matrix(), obs.east, obs.north, 100.0, 8.0, hits=hits)
    silent = acquire_weights(ogs.matrix(), obs.east, obs.north, 100.0, 8.0)
    assert w[upwind].mean() > 5.0 * w[aside].mean()  # the hit points upwind of itself
    assert silent[upwind].mean() < silent[aside].mean()  # as a silent hover it ruled them out
    # with flight.surge_m: 8 m upwind of the hover that met it; not after a silent hover
    kw = dict(acquire_miss=0.5, cast_spacing_m=8.0, surge_m=8.0, wind_mps=(2.0, 0.0))
    c = choose_next("acquire", ogs, post, looked[-1], fence_box(cfg), 40.0, **kw)
    assert c.rule == "surge" and (c.east_m, c.north_m) == pytest.approx((14.0, 15.0)), c
    cfg, ogs = _ogs_with_silent_hovers(looked)
    c = choose_next("acquire", ogs, ogs.posterior(), looked[-1], fence_box(cfg), 40.0, **kw)
    assert c.rule == "acquire", c


def test_confirm_upwind_looks_upwind_of_the_estimate():
    """'confirm_upwind' flies upwind_m against the wind from the MAP (where the estimate
    predicts clean air); without upwind_m or wind it is the plain 'confirm'."""
    from agent.io.config import fence_box

    cfg, ogs = _ogs_with_silent_hovers([(18.0, 15.0), (5.0, 5.0)], gas=[60.0, 0.0])
    post = ogs.posterior()
    for wind, step in (((2.0, 0.0), (-3.0, 0.0)), ((0.0, -1.5), (0.0, 3.0))):
        c = choose_next("confirm_upwind", ogs, post, (5.0, 5.0), fence_box(cfg), 40.0,
                        wind_mps=wind, upwind_m=3.0)
        assert c.rule == "confirm_upwind"
        assert (c.east_m, c.north_m) == pytest.approx((post.map_east_m + step[0],
                                                       post.map_north_m + step[1]))
    for kw in (dict(wind_mps=(2.0, 0.0)), dict(wind_mps=(0.1, 0.0), upwind_m=3.0)):
        c = choose_next("confirm_upwind", ogs, post, (5.0, 5.0), fence_box(cfg), 40.0, **kw)
        assert c.rule == "confirm"
