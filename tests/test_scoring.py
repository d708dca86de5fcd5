"""The log score (sim_harness.scoring) against analytic cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_harness.scoring import log_score, posterior_log_score, score_stats, square_mass

SITE = ((0.0, 80.0), (0.0, 45.0))
AREA = 80.0 * 45.0


def _edges(spacing: float):
    (e0, e1), (n0, n1) = SITE
    return (np.linspace(e0, e1, round((e1 - e0) / spacing) + 1),
            np.linspace(n0, n1, round((n1 - n0) / spacing) + 1))


def _density(fn, spacing: float, sub: int = 8) -> np.ndarray:
    """A posterior of cells of `spacing` from a density fn(east, north) (cell averages)."""
    ee, ne = _edges(spacing)
    off = (np.arange(sub) + 0.5) / sub
    e = (ee[:-1, None] + spacing * off).ravel()
    n = (ne[:-1, None] + spacing * off).ravel()
    d = fn(*np.meshgrid(e, n))
    return d.reshape(len(ne) - 1, sub, len(ee) - 1, sub).mean(axis=(1, 3))


@pytest.mark.parametrize("spacing", [0.5, 1.0, 2.5, 5.0])
def test_flat_posterior_scores_zero_at_any_spacing(spacing):
    ee, ne = _edges(spacing)
    flat = np.ones((len(ne) - 1, len(ee) - 1))
    for e, n in ((40.3, 20.1), (11.0, 33.7), (1.0, 1.0)):  # the last: square clipped by the edge
        assert log_score(flat, ee, ne, e, n) == pytest.approx(0.0, abs=1e-12)


def test_all_mass_in_the_square_scores_the_site_over_the_square():
    ee, ne = _edges(1.0)
    p = np.zeros((len(ne) - 1, len(ee) - 1))
    p[19:22, 39:42] = 1.0  # cells [39, 42] x [19, 22]: the 3 m square about (40.5, 20.5)
    assert log_score(p, ee, ne, 40.5, 20.5) == pytest.approx(math.log2(AREA / 9.0))
    # half of it in the square (the square shifted by 1.5 m) -> one bit less
    assert log_score(p, ee, ne, 42.0, 20.5) == pytest.approx(math.log2(AREA / 9.0) - 1)


def test_mass_elsewhere_and_confident_no_leak_score_very_negative():
    ee, ne = _edges(1.0)
    p = np.zeros((len(ne) - 1, len(ee) - 1))
    p[5, 70] = 1.0
    assert log_score(p, ee, ne, 20.0, 30.0) == pytest.approx(
        math.log2(1e-12 / (9.0 / AREA)))  # the floor, ~ -31 bits
    assert log_score(p, ee, ne, 20.0, 30.0) < -30
    flat = np.ones_like(p)
    assert log_score(flat, ee, ne, 20.0, 30.0, p_leak=0.5) == pytest.approx(-1.0)
    assert log_score(flat, ee, ne, 20.0, 30.0, p_leak=1e-6) == pytest.approx(math.log2(1e-6))
    with pytest.raises(ValueError, match="p_leak"):
        log_score(flat, ee, ne, 20.0, 30.0, p_leak=1.5)
    with pytest.raises(ValueError, match="off the posterior"):
        log_score(flat, ee, ne, 200.0, 30.0)


def test_a_gaussian_posterior_scores_the_same_at_any_grid_spacing():
    # an isotropic Gaussian of sd 2 m about (37, 22) m, the truth at (38, 21) m; its exact
    # mass in the square is a product of normal CDF differences
    s, me, mn, te, tn = 2.0, 37.0, 22.0, 38.0, 21.0

    def fn(e, n):
        return np.exp(-((e - me) ** 2 + (n - mn) ** 2) / (2 * s * s))

    def phi(x):
        return 0.5 * (1 + math.erf(x / math.sqrt(2)))

    exact = ((phi((te + 1.5 - me) / s) - phi((te - 1.5 - me) / s))
             * (phi((tn + 1.5 - mn) / s) - phi((tn - 1.5 - mn) / s)))
    want = math.log2(exact / (9.0 / AREA))
    got = [log_score(_density(fn, h), *_edges(h), te, tn) for h in (0.25, 0.5, 1.0)]
    assert got == pytest.approx([want] * 3, abs=0.1)  # 0.06 bits at 1 m: cells cut by the square
    # a coarse grid (cells wider than the square) still integrates the cells' mass evenly
    assert log_score(_density(fn, 5.0), *_edges(5.0), te, tn) == pytest.approx(want, abs=0.5)


def test_square_mass_and_stats_and_the_posterior_adapter():
    ee, ne = _edges(1.0)
    p = np.random.default_rng(0).random((len(ne) - 1, len(ee) - 1))
    # squares tiling [0, 78] x [0, 45] hold the mass of those cells; a big one holds all
    tot = sum(square_mass(p, ee, ne, e + 1.5, n + 1.5) for e in range(0, 78, 3)
              for n in range(0, 45, 3))
    assert tot == pytest.approx(p[:, :78].sum() / p.sum(), rel=1e-12)
    assert square_mass(p, ee, ne, 40.0, 22.5, 200.0) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="does not match"):
        square_mass(p[:, 1:], ee, ne, 3.0, 3.0)
    assert score_stats([1.0, "nan", -3.0, 2.0, None]) == {
        "median": 1.0, "mean": 0.0, "worst": -3.0}
    assert score_stats([]) == {"median": None, "mean": None, "worst": None}

    from agent.science.ogs import CandidateGrid

    class Post:
        grid = CandidateGrid.over(*SITE, 1.0)
        posterior = np.ones((45, 80)) / 3600.0
        p_leak = 0.25

    assert posterior_log_score(Post(), 30.0, 30.0) == pytest.approx(-2.0)
