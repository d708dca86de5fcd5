"""Detection and the convergence decision against hidden truths and known statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from agent.science.convergence import (
    _chi2_sf,
    combined_check,
    decide,
    detect,
    predictive_check,
    upwind_check,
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


def _lognormal_hover(rng, pred, rel):
    """A hover mean whose model error is multiplicative (log-normal, sd rel)."""
    return pred * math.exp(rel * rng.standard_normal() - rel**2 / 2)


def test_predictive_check_calibrated_under_the_model_and_rejects_a_wrong_hypothesis():
    """Hovers drawn with the model's own multiplicative error pass at ~1 - alpha; a hover
    that sees a fifth of the prediction (the source is elsewhere) or none of it fails; a
    prediction too small to test anything is not informative."""
    rng = np.random.default_rng(1)
    kw = dict(noise_floor=2.0, rel_sigma=0.5, n=30, informative_level=8.0)
    passed = sum(predictive_check(_lognormal_hover(rng, p, 0.5), p, **kw).passed
                 for p in rng.uniform(20, 200, 400))
    assert 0.9 <= passed / 400 <= 0.99
    for obs in (0.3, 60.0 / 5):
        wrong = predictive_check(obs, 60.0, **kw)
        assert wrong.informative and not wrong.passed and wrong.p_value < 0.01
    # ten times more gas than predicted: the estimate does not explain it either
    assert not predictive_check(400.0, 40.0, **kw).passed
    weak = predictive_check(3.0, 2.0, **kw)
    assert not weak.informative and not weak.passed


def test_decide_needs_a_detection_a_visit_and_a_passed_check():
    det = detect(np.r_[np.zeros(50), 40.0, 50.0], 0.0, 2.0)
    nodet = detect(np.zeros(50), 0.0, 2.0)
    kw = dict(noise_floor=2.0, rel_sigma=0.5, n=30, informative_level=8.0)
    good = predictive_check(48.0, 50.0, **kw)
    assert good.passed
    assert decide("small area", det, good, 2.0, 10.0).converged
    assert not decide(None, det, good, 2.0, 10.0).converged
    v = decide("small area", nodet, good, 2.0, 10.0)
    assert not v.converged and "no leak detected" in v.reason
    v = decide("small area", det, good, 25.0, 10.0)
    assert not v.converged and v.confirm
    v = decide("small area", det, predictive_check(3.0, 1.0, **kw), 2.0, 10.0)
    assert not v.converged and v.confirm  # untested: fly where the estimate predicts gas
    v = decide("small area", det, predictive_check(2.0, 60.0, **kw), 2.0, 10.0)
    assert not v.converged and not v.confirm and "disagree" in v.reason
    # the estimator's own no-source hypothesis not yet ruled out: search on, no confirm
    v = decide("small area", det, good, 2.0, 10.0, p_leak=0.9, detect_p=0.95)
    assert not v.converged and not v.confirm and "p_leak" in v.reason
    assert decide("small area", det, good, 2.0, 10.0, p_leak=0.96, detect_p=0.95).converged


def test_combined_check_does_not_let_repeated_tests_pass_a_wrong_estimate():
    """Three hovers near a wrong estimate saw a fifth of the prediction; a fourth agreeing
    by chance must not rescue it. Hovers near another point do not count."""
    kw = dict(noise_floor=2.0, rel_sigma=0.5, n=30, informative_level=8.0)
    bad = [predictive_check(12.0, 60.0, at_en=(1.0, 0.0), **kw) for _ in range(3)]
    lucky = predictive_check(50.0, 55.0, at_en=(2.0, 0.0), **kw)
    assert lucky.passed
    assert not combined_check(bad + [lucky], (0.0, 0.0), radius_m=10.0).passed
    elsewhere = combined_check(bad + [lucky], (40.0, 0.0), radius_m=10.0)
    assert not elsewhere.informative and not elsewhere.passed
    good = [predictive_check(o, 50.0, at_en=(1.0, 0.0), **kw) for o in (40.0, 65.0, 52.0)]
    c = combined_check(good, (0.0, 0.0), radius_m=10.0)
    assert c.passed and c.p_value > 0.3


@pytest.mark.timeout(600)
def test_a_mission_over_clean_air_ends_with_no_leak_detected(tmp_path):
    """No source at all (release 0): the mission flies, acquires, never detects, and
    reports `detected: false` with no location; the plans before a detection are 'acquire'."""
    import json

    from tests.helpers import PlumeEnv, fly, make_cfg, make_vehicle

    cfg = make_cfg(flight={"max_iterations": 3})
    result, records, _ = fly(cfg, make_vehicle(cfg, env=PlumeEnv(rate=0.0)), tmp_path / "r")
    assert result["detected"] is False and result["source"] is None
    assert result["message"] == "no leak detected" and not result["converged"]
    assert result["n_readings"] > 0 and result["p_leak"] < result["detect_threshold"]
    assert result["most_likely_if_leak"] is not None  # kept apart from the answer
    assert json.loads((tmp_path / "r" / "result.json").read_text())["detected"] is False
    plans = [r for r in records if r["type"] == "plan"]
    assert plans and {p["rule"] for p in plans} == {"acquire"}


def test_upwind_check_finds_hovers_upwind_under_their_own_wind_and_judges_the_air():
    """A hover counts as upwind of the estimate (10, 10) when it lay against the wind it
    was flown in, u/2 .. 2u back and at most u across, predicted by the same estimate; it
    is clean under the level. decide() then asks for such a hover (confirm), refuses on gas
    upwind, and accepts on clean air."""
    kw = dict(noise_floor=2.0, rel_sigma=0.3, n=30, informative_level=8.0, from_en=(10, 10))

    def hover(at, wind, observed, from_en=(10, 10)):
        return predictive_check(observed, 0.0, **dict(kw, from_en=from_en), at_en=at,
                                wind_en=wind)

    east = (2.0, 0.0)  # toward east: upwind is west
    est, u = (10.0, 10.0), 3.0
    cases = {  # hover position and wind -> found?
        "3 m west, wind east": ((7.0, 10.0), east, True),
        "3 m east (downwind)": ((13.0, 10.0), east, False),
        "3 m north (across)": ((10.0, 13.0), east, False),
        "1 m west (too close)": ((9.0, 10.0), east, False),
        "3 m north, wind south": ((10.0, 13.0), (0.0, -2.0), True),
        "calm": ((7.0, 10.0), (0.0, 0.0), False),
    }
    for name, (at, wind, found) in cases.items():
        c = upwind_check([hover(at, wind, 0.5)], est, upwind_m=u, same_m=3.0,
                         clean_level=4.0)
        assert c.found is found, name
    other = hover((7.0, 10.0), east, 0.5, from_en=(20.0, 10.0))  # another estimate's
    assert not upwind_check([other], est, upwind_m=u, same_m=3.0, clean_level=4.0).found
    clean = upwind_check([hover((7.0, 10.0), east, 0.5)], est, upwind_m=u, same_m=3.0,
                         clean_level=4.0)
    dirty = upwind_check([hover((7.0, 10.0), east, 0.5), hover((6.0, 11.0), east, 25.0)],
                         est, upwind_m=u, same_m=3.0, clean_level=4.0)
    assert clean.clean and not dirty.clean and dirty.observed == 25.0
    assert dirty.distance_m == pytest.approx(4.0)
    # gas the estimate itself predicts there (a lagged sensor's tail) is not against it
    tail = predictive_check(25.0, 20.0, **kw, at_en=(6.0, 11.0), wind_en=east)
    assert upwind_check([tail], est, upwind_m=u, same_m=3.0, clean_level=4.0).clean
    # decide: the estimate's own check passed, the upwind look decides
    det = detect(np.r_[np.zeros(10), 30.0, 30.0], 0.0, 2.0)
    ok = predictive_check(50.0, 50.0, **kw)
    none = upwind_check([], est, upwind_m=u, same_m=3.0, clean_level=4.0)
    assert decide("stable", det, ok, 1.0, 10.0).converged  # not asked: as before
    v = decide("stable", det, ok, 1.0, 10.0, upwind=none)
    assert not v.converged and v.confirm
    v = decide("stable", det, ok, 1.0, 10.0, upwind=dirty)
    assert not v.converged and not v.confirm and "further up" in v.reason
    assert decide("stable", det, ok, 1.0, 10.0, upwind=clean).converged
