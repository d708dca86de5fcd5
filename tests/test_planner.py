"""Waypoint rules: the expected-information-gain estimate against known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.science.planner import constrain, expected_gain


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
