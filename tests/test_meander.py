"""The meandering plume's likelihood (agent.science.meander): the direction bias
marginalised per observation window, against brute force and against the physics of a
rotated plume."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agent.io.config import config_from_dict
from agent.io.model_params import model_params
from agent.science.meander import (
    MeanderOGS,
    direction_bias_nodes,
    score_windows,
    score_windows_reference,
)
from agent.science.ogs import Observations, score_marginal
from agent.science.wind import WindSeries
from tests.helpers import hidden_source_cfg


def _obs(g, n=30.0):
    g = np.asarray(g, float)
    k = g.size
    return Observations(g, np.full(k, n), np.ones(k), np.zeros(k), np.zeros(k),
                        np.full(k, 15.0), np.zeros(k))


def test_gauss_hermite_nodes_carry_the_bias_moments():
    th, w = direction_bias_nodes(20.0, 3)
    assert w.sum() == pytest.approx(1.0)
    assert float(w @ th) == pytest.approx(0.0, abs=1e-12)
    assert float(w @ th**2) == pytest.approx(math.radians(20.0) ** 2)
    assert float(w @ th**4) == pytest.approx(3 * math.radians(20.0) ** 4)  # normal kurtosis


@pytest.mark.parametrize("backend", ["numba", "reference"])
def test_per_window_mixture_equals_the_sum_over_every_bias_assignment(backend):
    """sum_o log sum_r pi_r p_r (the per-window mixture) = log of the sum over all R^k
    assignments of nodes to windows (each with its prior), per regime and error scale."""
    cfg = config_from_dict({})  # two error regimes (SHARP.prior 0.5)
    rng = np.random.default_rng(3)
    k, m, R = 3, 5, 3
    Ms = [rng.exponential(0.05, (k, m)) * (rng.random((k, m)) < 0.7) for _ in range(R)]
    obs = _obs([0.4, 25.0, 3.0])
    levels = np.geomspace(80.0, 3000.0, 4)
    pi = np.array([0.2, 0.5, 0.3])
    got = score_windows(Ms, pi, obs, levels, cfg, backend)
    ref = score_windows_reference(Ms, pi, obs, levels, cfg)
    assert np.abs(got - ref).max() < 2e-3  # the kernel's tabulated term, ~1e-4 a window


def test_one_node_is_the_plain_likelihood():
    cfg = config_from_dict({})
    rng = np.random.default_rng(4)
    M = rng.exponential(0.05, (4, 7))
    obs = _obs([0.0, 12.0, 40.0, 1.0])
    levels = np.geomspace(80.0, 3000.0, 5)
    a = score_windows([M], np.ones(1), obs, levels, cfg)
    b = score_marginal(M, obs, levels, cfg)
    assert np.abs(a - b).max() < 1e-9


def _flight_through_meander(seed: int, sd_deg: float, bias_sd_deg: float = 20.0):
    """A hidden source whose plume (the model's own law, a uniform 2 m/s wind toward east)
    is carried, during each 15 s hover, by a direction bias drawn anew N(0, bias_sd_deg)
    off the measured wind (a meander of eddies larger than the site); hovers on arcs 8 and
    16 m downwind. The readings are the rotated plume's mean plus 10% and 2-unit noise, so
    a hover the bias put off the plume reads nothing. Returns the posterior of a
    MeanderOGS with `sd_deg` (0: the plain likelihood) and the source (m)."""
    cfg = hidden_source_cfg(meander_sd_deg=sd_deg, meander_always=True)
    ws = WindSeries.from_samples([0.0, 1e4], [2.0, 2.0], [0.0, 0.0])
    rng = np.random.default_rng(seed)
    src = np.array([12.0 + rng.uniform(0, 4), 13.0 + rng.uniform(0, 4)])
    plain = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, meander_sd_deg=0.0))
    truth = MeanderOGS(plain, 1.0, 2.0)
    est = MeanderOGS(model_params(cfg), 1.0, 2.0)
    j = int(np.argmin(np.hypot(truth.cand_east - src[0], truth.cand_north - src[1])))
    hovers = [(r, a) for r in (8.0, 16.0) for a in np.radians(np.arange(-45, 46, 15))]
    for i, (r, a) in enumerate(hovers):
        e, n = src[0] + r * math.cos(a), src[1] + r * math.sin(a)
        t = 1.0 + 20.0 * i + np.arange(0.0, 15.0, 0.5)
        rot = math.radians(rng.normal(0.0, bias_sd_deg))
        # the plume rotated by `rot` about the source, read at the hover = the unrotated
        # plume read at the hover rotated back by `rot` about the source
        de, dn = e - src[0], n - src[1]
        re, rn = (src[0] + math.cos(rot) * de + math.sin(rot) * dn,
                  src[1] - math.sin(rot) * de + math.cos(rot) * dn)
        truth.add_readings(t, np.full(t.size, re), np.full(t.size, rn), np.zeros(t.size), ws)
        mean = 500.0 * truth.matrix()[-1, j]
        gas = mean * (1 + 0.1 * rng.standard_normal(t.size)) + 2.0 * rng.standard_normal(t.size)
        est.add_readings(t, np.full(t.size, e), np.full(t.size, n), gas, ws)
    return est.posterior(), src


def test_a_meandering_plume_is_traced_back_with_honest_regions():
    """Physics: each hover sees the plume carried by its own direction bias (sd 20 deg).
    With the bias marginalised per window (sd 20 deg) the source's cell is inside the 95%
    region in every flight, the median MAP error is under 5 m and the log score (bits
    over a flat prior in the source's 3 x 3 cells) stays positive in every flight. The
    plain likelihood on the same flights is over-confident (measured: the truth outside 3
    of 6 95% regions, log scores down to -0.4, MAPs up to 15.7 m off; with the bias
    marginalised 6/6, worst +1.8 bits, median error 4.0 m)."""
    rows, plain = [], []
    for seed in range(6):
        post, src = _flight_through_meander(seed, 20.0)
        p0, _ = _flight_through_meander(seed, 0.0)
        g = post.grid
        jn, ie = int(np.argmin(abs(g.north - src[1]))), int(np.argmin(abs(g.east - src[0])))
        p = post.posterior
        mass = p[max(jn - 1, 0):jn + 2, max(ie - 1, 0):ie + 2].sum()
        rows.append((math.hypot(post.map_east_m - src[0], post.map_north_m - src[1]),
                     bool(post.credible_mask(0.95)[jn, ie]), math.log2(mass / (9 / p.size))))
        plain.append(bool(p0.credible_mask(0.95)[jn, ie]))
    assert all(r[1] for r in rows), rows
    assert not all(plain), plain  # the flights do test the meander
    assert np.median([r[0] for r in rows]) <= 5.0, rows
    assert min(r[2] for r in rows) > 0.0, rows
