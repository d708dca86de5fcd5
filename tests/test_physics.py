"""Physics members (agent.science.physics): the likelihood averaged over plume widths
recovers which width a hidden plume of known law has, and its mixture is a proper one."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agent.io.model_params import model_params
from agent.science.ogs import OneShotGridSearch
from agent.science.physics import PhysicsEnsemble, member_weights, mix_members
from agent.science.wind import WindSeries
from tests.helpers import hidden_source_cfg


def test_mixture_is_the_mean_likelihood_and_weights_sum_to_one():
    a, b = np.log([[0.2, 1.0]]), np.log([[0.6, 3.0]])
    assert np.allclose(np.exp(mix_members([a, b])), [[0.4, 2.0]])
    w = member_weights([a, b])
    assert w.sum() == pytest.approx(1.0) and w[1] == pytest.approx(0.75)


def _flight(true_factor: float, seed: int = 0):
    """A hidden source at (12, 15), its plume the model's own law with diffusivity
    true_factor x 1.5 m^2/s (uniform 2 m/s wind toward east), 15 s hovers on a lattice
    downwind, 10% + 2-unit noise; scored by an ensemble of factors 1 and 4."""
    cfg = hidden_source_cfg(physics_members=[[1.0, 0.0], [4.0, 0.0]])
    ws = WindSeries.from_samples([0.0, 1e4], [2.0, 2.0], [0.0, 0.0])
    law = dataclasses.replace(cfg, model=dataclasses.replace(
        cfg.model, diffusivity_m2ps=1.5 * true_factor, physics_members=[[1.0, 0.0]]))
    truth = OneShotGridSearch(law, 1.0, 2.0)
    est = PhysicsEnsemble(model_params(cfg), 1.0, 2.0)
    rng = np.random.default_rng(seed)
    j = int(np.argmin(np.hypot(truth.cand_east - 12.0, truth.cand_north - 15.0)))
    pts = [(e, n) for e in (18.0, 26.0, 34.0) for n in (7.0, 11.0, 15.0, 19.0, 23.0)]
    for i, (e, n) in enumerate(pts):
        t = 1.0 + 20.0 * i + np.arange(0.0, 15.0, 0.5)
        truth.add_readings(t, np.full(t.size, e), np.full(t.size, n), np.zeros(t.size), ws)
        mean = 500.0 * truth.matrix()[-1, j]
        gas = mean * (1 + 0.1 * rng.standard_normal(t.size)) + 2.0 * rng.standard_normal(t.size)
        est.add_readings(t, np.full(t.size, e), np.full(t.size, n), gas, ws)
    return est.posterior()


@pytest.mark.parametrize("true_factor,member", [(1.0, 0), (4.0, 1)])
def test_the_hidden_plume_width_is_recovered(true_factor, member):
    post = _flight(true_factor)
    w = post.extra["physics"]["posterior"]
    assert w[member] > 0.9, w
    # the source inside the 95% region; within the success radius (the wide plume is
    # ambiguous along the wind from hovers 6-22 m downwind: measured 4.7 m, 0.0 narrow)
    g = post.grid
    assert post.credible_mask(0.95)[int(np.argmin(abs(g.north - 15.0))),
                                    int(np.argmin(abs(g.east - 12.0)))]
    assert math.hypot(post.map_east_m - 12.0, post.map_north_m - 15.0) < 5.0
