"""The likelihood's error regimes (robust, sharp) and the intermittency weighting.

Checked against statistics, not earlier output: the no-source density against scipy's
Student-t, the regime mixture against its invariances, and the whole posterior's credible
sets against their nominal coverage when the data are drawn from the model's own prior
(a Bayesian posterior is calibrated on average over its prior; an error in mixing the
regimes, whose no-source densities differ, makes it over- or under-confident).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import stats

from agent.io.config import config_from_dict
from agent.science.ogs import (
    CandidateGrid,
    Observations,
    SharpRegime,
    credible_mask,
    error_regimes,
    for_intermittency,
    log_no_source,
    noise_model,
    posterior_from_scores,
    release_levels,
    score,
    score_marginal,
)

SITE = {"site": {"east_m": [0, 40], "north_m": [0, 10]},
        "flight": {"start_waypoints": [[5, 5]]}}


def _cfg(**model):
    return config_from_dict(SITE | {"model": model})


def _obs(g, n, w, sd=None):
    k = len(g)
    return Observations(np.asarray(g, float), np.asarray(n, float), np.asarray(w, float),
                        np.zeros(k), np.zeros(k), np.full(k, 15.0),
                        None if sd is None else np.asarray(sd, float))


def test_no_source_density_is_the_weighted_student_t():
    rng = np.random.default_rng(3)
    g = rng.normal(0, 5, 20)
    n = rng.integers(5, 60, 20)
    w = rng.uniform(0.2, 1.0, 20)
    floor, b2, nu = 2.0, 0.25**2, 3.0
    s0 = b2 + floor**2 / (n * floor**2)
    want = np.sum(w * stats.t.logpdf(np.arcsinh(g / floor), nu, scale=np.sqrt(s0)))
    # the density of z = asinh(g / c): the scores never need the Jacobian (same data)
    got = log_no_source(_obs(g, n, w), floor=floor, c=floor, b2=b2, nu=nu)
    assert got == pytest.approx(want, rel=1e-10)


def test_one_regime_is_the_plain_marginal_and_identical_regimes_change_nothing():
    rng = np.random.default_rng(4)
    M = rng.exponential(2e-3, (25, 40)) * (rng.random((25, 40)) < 0.5)
    g = 300.0 * M[:, 7] + rng.normal(0, 2.0, 25)
    obs = _obs(g, np.full(25, 30.0), np.ones(25))
    levels = release_levels(50.0, 1e4, 8)
    robust, none = _cfg(), SharpRegime(prior=0.0)
    ll = score(M, obs, levels, **dict(noise_model(robust),
                                      sm2=error_regimes(robust, sharp=none)[0].sm2))
    mx = ll.max(axis=0)
    plain = mx + np.log(np.mean(np.exp(ll - mx), axis=0))
    np.testing.assert_allclose(score_marginal(M, obs, levels, robust, sharp=none), plain,
                               atol=1e-12)
    m = robust.model
    twin = SharpRegime(prior=0.3, model_error=m.model_error,
                       model_error_max=m.model_error_max,
                       miss_probability=m.miss_probability, tail_dof=m.tail_dof)
    assert len(error_regimes(robust, sharp=twin)) == 2
    np.testing.assert_allclose(score_marginal(M, obs, levels, robust, sharp=twin), plain,
                               atol=1e-9)


def test_regime_mixture_kernel_is_the_log_mean_of_the_weighted_likelihoods():
    """mix_regimes (numba) == the numpy reference == log(sum_r w_r mean_e exp(ll)) /
    sum_r w_r computed directly in extended range, for scores hundreds of nats apart."""
    from agent.science import ogs_kernels, ogs_reference

    rng = np.random.default_rng(7)
    ll = rng.normal(0, 50, (2, 3, 40, 5))
    logw = np.array([-310.0, -305.5])
    got = np.empty((40, 5))
    ref = np.empty((40, 5))
    ogs_kernels.mix_regimes(ll, logw, got)
    ogs_reference.mix_regimes(ll, logw, ref)
    t = ll + logw[:, None, None, None]
    want = (np.logaddexp.reduce(t.reshape(6, 40, 5), axis=0) - np.log(3)
            - np.logaddexp.reduce(logw))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref, want, rtol=0, atol=1e-9)


def _draw(rng, M, levels, cfg, n_read, leak: bool = True, sharp=None):
    """Observations from the model's prior: a candidate, a regime, a discrepancy scale and
    a release level; each window misses the plume with the regime's chance. Without a
    `leak`, every window reads background."""
    nm = noise_model(cfg)
    c, floor, rho, b2 = nm["c"], nm["floor"], nm["rho"], nm["b2"]
    regimes = error_regimes(cfg) if sharp is None else error_regimes(cfg, sharp=sharp)
    j = int(rng.integers(M.shape[1]))
    r = regimes[rng.choice(len(regimes), p=[x.prior for x in regimes])]
    sm2 = float(rng.choice(r.sm2))
    a = float(rng.choice(levels))
    mu = a * M[:, j] / (1.0 - r.miss)
    s2 = b2 + (sm2 * n_read * mu**2 + floor**2 + rho**2 * mu**2) / (n_read * (c**2 + mu**2))
    s0 = b2 + floor**2 / (n_read * c**2)
    miss = (rng.random(len(mu)) < r.miss) | (not leak)
    centre = np.where(miss, 0.0, np.arcsinh(mu / c))
    scale = np.sqrt(np.where(miss, s0, s2))
    z = centre + scale * rng.standard_t(r.nu, len(mu))
    return j, _obs(c * np.sinh(z), np.full(len(mu), n_read), np.ones(len(mu)))


def test_credible_sets_hold_the_truth_as_often_as_their_mass_says():
    """400 data sets drawn from the two-regime model's own prior over 80 candidates (a
    plume each, 12 windows): a calibrated posterior holds the truth in a credible set as
    often as the set's posterior mass says on average (the sets of discrete cells hold a
    little more than their nominal level). Checked for the 50% and 80% sets, within 3.5
    standard errors."""
    rng = np.random.default_rng(11)
    cfg, sharp = _cfg(release_levels=6), SharpRegime(prior=0.3)
    grid = CandidateGrid.over((0, 40), (0, 2), 1.0)  # 2 rows x 40
    x_obs = np.linspace(2, 38, 12)
    # candidate j's plume: downwind (+x) of it, 6 m long on the first row, 3 m on the other
    dx = x_obs[:, None] - grid.east[None, :]
    M = np.hstack([np.where(dx > 0, np.exp(-0.5 * (dx / ln) ** 2) * 0.02, 0.0)
                   for ln in (6.0, 3.0)])
    levels = release_levels(200.0, 2000.0, 6)
    n_trials = 400
    held = {0.5: [], 0.8: []}
    mass = {0.5: [], 0.8: []}
    for _ in range(n_trials):
        j, obs = _draw(rng, M, levels, cfg, 30.0, sharp=sharp)
        ll = score_marginal(M, obs, levels, cfg, sharp=sharp)
        post = posterior_from_scores(grid, ll, levels, 0.0, 12).posterior.ravel()
        for lv in held:
            s = credible_mask(post.reshape(grid.shape), lv).ravel()
            held[lv].append(bool(s[j]))
            mass[lv].append(float(post[s].sum()))
    for lv in held:
        p = float(np.mean(mass[lv]))
        se = math.sqrt(p * (1 - p) / n_trials)
        assert abs(np.mean(held[lv]) - p) < 3.5 * se, (lv, np.mean(held[lv]), p)


def test_leak_probability_is_calibrated_under_the_models_own_prior():
    """Half the data sets with no source: p_leak is calibrated when the regimes' no-source
    densities are mixed right, i.e. E[leak - p_leak] = 0 and E[(leak - p_leak) p_leak] = 0
    (within 3.5 standard errors), and it separates the two."""
    rng = np.random.default_rng(12)
    cfg, sharp = _cfg(release_levels=6), SharpRegime(prior=0.3)
    grid = CandidateGrid.over((0, 40), (0, 2), 1.0)
    dx = np.linspace(2, 38, 12)[:, None] - grid.east[None, :]
    M = np.hstack([np.where(dx > 0, np.exp(-0.5 * (dx / ln) ** 2) * 0.01, 0.0)
                   for ln in (6.0, 3.0)])
    levels = release_levels(100.0, 1000.0, 6)
    leak, p = [], []
    for i in range(400):
        _, obs = _draw(rng, M, levels, cfg, 30.0, leak=bool(i % 2), sharp=sharp)
        ll = score_marginal(M, obs, levels, cfg, sharp=sharp)
        leak.append(i % 2)
        p.append(posterior_from_scores(grid, ll, levels, 0.0, 12, prior_leak=0.5).p_leak)
    leak, p = np.array(leak, float), np.array(p)
    for r in (leak - p, (leak - p) * p):
        assert abs(r.mean()) < 3.5 * r.std() / math.sqrt(len(r)), r.mean()
    assert p[leak == 1].mean() > p[leak == 0].mean() + 0.2  # measured 0.64 vs 0.31


def test_fluctuation_intensity_recovers_the_plumes_and_not_the_sensors():
    """Plume concentrations gamma-distributed with std/mean i (never negative), read with
    sensor noise (floor 2, 10%): the noise-corrected intensity is i, not the larger raw
    std/mean; windows under 2 floors do not count."""
    rng = np.random.default_rng(5)
    floor, rho = 2.0, 0.1
    for i_true in (0.3, 1.5):
        g, sd = [], []
        for mean in (8.0, 25.0, 60.0, 1.0):
            c = rng.gamma(1.0 / i_true**2, mean * i_true**2, 20000)
            x = c * (1 + rho * rng.standard_normal(c.size)) + floor * rng.standard_normal(
                c.size)
            g.append(x.mean())
            sd.append(x.std())
        obs = _obs(g, np.full(4, 20000), np.ones(4), sd)
        assert obs.fluctuation_intensity(floor, rho) == pytest.approx(i_true, rel=0.05)
        raw = np.median(np.array(sd[:3]) / np.array(g[:3]))
        assert raw > i_true * 1.02
    assert math.isnan(_obs([1.0], [30], [1.0], [5.0]).fluctuation_intensity(floor, rho))


def test_an_intermittent_plume_keeps_the_robust_regime_and_weighs_less():
    cfg = _cfg(fluctuation_max=1.0)  # the sharp regime's prior 0.5 (SHARP)
    calm = _obs([20.0, 0.5], [30, 30], [1.0, 1.0], [8.0, 2.0])
    same, intermittent = for_intermittency(calm, cfg)
    assert not intermittent and same is calm
    assert len(error_regimes(cfg, intermittent)) == 2
    spiky = dataclasses.replace(calm, sd=np.array([40.0, 2.0]))  # intensity ~2
    i = spiky.fluctuation_intensity(2.0, 0.1)
    weighed, intermittent = for_intermittency(spiky, cfg)
    assert intermittent and 1.9 < i < 2.0
    np.testing.assert_allclose(weighed.w, np.array([1.0, 1.0]) / i**2)
    assert [r.nu for r in error_regimes(cfg, intermittent)] == [cfg.model.tail_dof]


def test_pooled_windows_carry_the_readings_spread():
    rng = np.random.default_rng(6)
    ids = np.repeat([0, 1, 2], [10, 25, 7])
    x = rng.normal(5, 3, ids.size)
    t = np.arange(ids.size, dtype=float)
    obs = Observations.pool(ids, t, np.zeros(ids.size), np.zeros(ids.size), x, 15.0)
    np.testing.assert_allclose(obs.sd, [np.std(x[ids == k]) for k in range(3)], rtol=1e-9)


def test_an_intermittent_plume_is_no_less_a_leak():
    """The window weights of an intermittent plume widen where the leak is, not whether
    there is one: p_leak comes from the unweighed scores, the location from the weighed."""
    rng = np.random.default_rng(8)
    cfg = _cfg(fluctuation_max=1.0)
    grid = CandidateGrid.over((0, 40), (0, 2), 1.0)
    dx = np.linspace(2, 38, 12)[:, None] - grid.east[None, :]
    M = np.hstack([np.where(dx > 0, np.exp(-0.5 * (dx / ln) ** 2) * 0.02, 0.0)
                   for ln in (6.0, 3.0)])
    levels = release_levels(200.0, 2000.0, 6)
    g = 600.0 * M[:, 10] * (rng.random(12) < 0.6)
    spiky = _obs(g, np.full(12, 30), np.ones(12), sd=2.5 * g + 2.0)
    assert for_intermittency(spiky, cfg)[1]
    ll = score_marginal(M, spiky, levels, cfg)
    ev = score_marginal(M, spiky, levels, cfg, weigh=False)
    post = posterior_from_scores(grid, ll, levels, 0.0, 12, evidence_ja=ev)
    weighed_only = posterior_from_scores(grid, ll, levels, 0.0, 12)
    # the weighed windows alone would call this no leak (log Bayes factor -0.13)
    assert post.log_bayes_factor > weighed_only.log_bayes_factor + 1.0  # measured 1.61
    assert weighed_only.log_bayes_factor < 0.0
    assert post.area95_m2 == weighed_only.area95_m2  # the location is the weighed one's
    assert post.area95_m2 > posterior_from_scores(grid, ev, levels, 0.0, 12).area95_m2


def test_a_plume_missed_by_the_whole_flight_leaves_the_credible_sets_calibrated():
    """As above, but in a fifth of the data sets the plume reached none of the windows (a
    thin plume the meander kept off every hover): they read as with no source, the source
    still there. With model.plume_missed 0.2 (the floor of `missed_floor`) the 50% and
    80% sets hold the truth as often as their mass says; without it the truths of the
    missed flights are ruled out where the flight passed: the 80% set holds them in under
    half of those flights (measured 0.38 of 69, against 0.64 with the floor)."""
    rng = np.random.default_rng(13)
    pm = 0.2
    cfg, sharp = _cfg(release_levels=6, plume_missed=pm), SharpRegime(prior=0.3)
    assert cfg.model.plume_missed == pm
    grid = CandidateGrid.over((0, 40), (0, 2), 1.0)
    dx = np.linspace(2, 38, 12)[:, None] - grid.east[None, :]
    M = np.hstack([np.where(dx > 0, np.exp(-0.5 * (dx / ln) ** 2) * 0.02, 0.0)
                   for ln in (6.0, 3.0)])
    levels = release_levels(200.0, 2000.0, 6)
    held = {p: {0.5: [], 0.8: []} for p in (pm, 0.0)}
    mass = {p: {0.5: [], 0.8: []} for p in (pm, 0.0)}
    missed = []
    for _ in range(400):
        missed.append(bool(rng.random() < pm))
        j, obs = _draw(rng, M, levels, cfg, 30.0, leak=not missed[-1], sharp=sharp)
        ll = score_marginal(M, obs, levels, cfg, sharp=sharp)
        for p in held:
            post = posterior_from_scores(grid, ll, levels, 0.0, 12, plume_missed=p).posterior
            for lv in held[p]:
                s = credible_mask(post, lv).ravel()
                held[p][lv].append(bool(s[j]))
                mass[p][lv].append(float(post.ravel()[s].sum()))
    for lv in (0.5, 0.8):
        m, h = float(np.mean(mass[pm][lv])), float(np.mean(held[pm][lv]))
        assert abs(h - m) < 3.5 * math.sqrt(m * (1 - m) / 400), (lv, h, m)
    missed = np.array(missed)
    h80 = {p: float(np.mean(np.array(held[p][0.8])[missed])) for p in held}
    assert h80[0.0] < 0.5 < h80[pm], (h80, int(missed.sum()))
