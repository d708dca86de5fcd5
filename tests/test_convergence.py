"""Detection and the convergence decision against hidden truths and known statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from agent.science.convergence import (
    HoverSummary,
    _chi2_sf,
    decide,
    detect,
    hover_summaries,
    predictive_check,
)


def test_detection_false_alarms_match_the_gaussian_tail_and_a_plume_is_seen():
    rng = np.random.default_rng(0)
    floor, amb = 2.0, 420.0
    # no source: 2000 missions of 600 readings; P(>= 2 hits above 4 sigma) ~ 2e-4 each
    null = amb + floor * rng.standard_normal((2000, 600))
    alarms = sum(detect(m, amb, floor).detected for m in null)
    expect = 2000 * stats.binom.sf(1, 600, stats.norm.sf(4.0))
    assert alarms <= max(3, 5 * expect)
    # one spike is a glitch, two plume readings are a leak
    quiet = amb + floor * rng.standard_normal(300)
    assert not detect(np.r_[quiet, amb + 500.0], amb, floor).detected
    d = detect(np.r_[quiet, amb + 30.0, amb + 25.0], amb, floor)
    assert d.detected and d.n_hits >= 2 and d.max_excess == pytest.approx(30.0, abs=8.0)


@pytest.mark.parametrize("k", [1, 3, 10, 40])
def test_chi2_survival_function_matches_scipy(k):
    for x in np.linspace(0.05, 4.0, 12) * k:
        assert _chi2_sf(x, k) == pytest.approx(stats.chi2.sf(x, k), abs=4e-3)


def test_hover_summaries_split_by_position_and_average():
    e = np.r_[np.zeros(4), np.full(3, 10.0)]
    n = np.zeros(7)
    g = np.r_[1, 2, 3, 4, 10, 10, 10.0]
    hs = hover_summaries(e, n, g, g * 0.5)
    assert [h.n for h in hs] == [4, 3]
    assert hs[0].observed == 2.5 and hs[1].predicted == 5.0 and hs[1].east_m == 10.0


def _hovers(pred, obs, at=(0.0, 0.0)):
    return [HoverSummary(at[0] + i, at[1], 30, float(o), float(p))
            for i, (p, o) in enumerate(zip(pred, obs, strict=True))]


def test_predictive_check_calibrated_under_the_model_and_rejects_a_wrong_hypothesis():
    """Hover means drawn from the check's own variance pass at ~1 - alpha; hovers near a
    wrong estimate (predicted plume, observed nothing) fail."""
    rng = np.random.default_rng(1)
    floor, rel, rps = 2.0, 0.5, 10.0
    kw = dict(radius_m=10.0, noise_floor=floor, rel_sigma=rel, readings_per_sample=rps,
              gas_threshold=8.0)
    passed = 0
    for _ in range(400):
        pred = rng.uniform(20, 200, 4)
        sd = np.sqrt(floor**2 / 3 + (rel * pred) ** 2)
        obs = pred + sd * rng.standard_normal(4)
        passed += predictive_check(_hovers(pred, obs), (1.0, 0.0), **kw).p_value >= 0.05
    assert 0.9 <= passed / 400 <= 0.99
    wrong = predictive_check(_hovers([80.0, 120.0, 60.0], [0.5, -0.3, 0.2]), (1.0, 0.0), **kw)
    assert not wrong.passed and wrong.p_value < 0.01
    # hovers that saw gas the estimate does not explain fail too
    unexplained = predictive_check(_hovers([0.0, 0.0], [40.0, 55.0]), (1.0, 0.0), **kw)
    assert not unexplained.passed
    # hovers far from the estimate are not its test
    far = predictive_check(_hovers([80.0], [0.0], at=(50.0, 0.0)), (0.0, 0.0), **kw)
    assert far.n_hovers == 0 and not far.passed


def test_decide_needs_a_detection_a_visit_and_a_passed_check():
    det = detect(np.r_[np.zeros(50), 40.0, 50.0], 0.0, 2.0)
    nodet = detect(np.zeros(50), 0.0, 2.0)
    good = predictive_check(_hovers([50.0], [48.0]), (0.0, 0.0), radius_m=10, noise_floor=2,
                            rel_sigma=0.5, readings_per_sample=10, gas_threshold=8)
    assert good.passed
    assert decide("small area", det, good, 2.0, 10.0).converged
    assert not decide(None, det, good, 2.0, 10.0).converged
    v = decide("small area", nodet, good, 2.0, 10.0)
    assert not v.converged and "no leak detected" in v.reason
    v = decide("small area", det, good, 25.0, 10.0)
    assert not v.converged and v.confirm
    silent = predictive_check(_hovers([0.0], [0.3]), (0.0, 0.0), radius_m=10, noise_floor=2,
                              rel_sigma=0.5, readings_per_sample=10, gas_threshold=8)
    v = decide("small area", det, silent, 2.0, 10.0)
    assert not v.converged and not silent.saw_gas and math.isfinite(silent.chi2)
