"""Coarse-to-fine candidates (offline localization of large sites): the two-pass answer
against the exact one on a hidden-source flight, the block geometry, the region refined,
and that below the threshold nothing changes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agent.io.config import ConfigError, config_from_dict
from agent.localize import check_size, localize
from agent.science.coarse_to_fine import Blocks, posterior_refined, refine_factor
from agent.science.cost import cost
from agent.science.ogs import CandidateGrid, posterior_from_scores
from sim_harness.bench import paper_scale_config, paper_scale_flight, scaling_config

#: scaling_flight's hidden source, as a fraction of the site side (east, north)
SOURCE = (0.625, 0.5)


def _cfg(mode: str, threshold: int, side: float = 80.0):
    c = scaling_config(side)
    return dataclasses.replace(c, model=dataclasses.replace(
        c.model, coarse_to_fine=mode, coarse_to_fine_candidates=threshold))


@pytest.fixture(scope="module")
def both():
    """The paper-scale flight (6400 candidates) exactly and coarse-to-fine in 3 x 3 blocks
    (threshold 1000: 729 blocks, at most 1000 fine candidates refined)."""
    meas = paper_scale_flight()
    exact, _ = localize(meas, _cfg("off", 1000))
    c2f, _ = localize(meas, _cfg("auto", 1000))
    return exact, c2f


def test_two_passes_match_the_exact_posterior_on_a_hidden_source_flight(both):
    exact, c2f = both
    info = c2f.extra["coarse_to_fine"]
    assert info["factor"] == 3 and info["coarse_candidates"] == 27 * 27
    assert info["refined_candidates"] <= 1000
    assert "coarse_to_fine" not in exact.extra
    assert c2f.posterior.shape == exact.posterior.shape == (80, 80)
    assert c2f.posterior.sum() == pytest.approx(1.0)
    spacing = exact.grid.spacing_m
    assert abs(c2f.map_east_m - exact.map_east_m) <= spacing
    assert abs(c2f.map_north_m - exact.map_north_m) <= spacing
    assert 0.5 * np.abs(c2f.posterior - exact.posterior).sum() < 0.02
    assert c2f.p_leak == pytest.approx(exact.p_leak, abs=0.01)
    assert c2f.area95_m2 == pytest.approx(exact.area95_m2, rel=0.05)
    assert c2f.release_rate == pytest.approx(exact.release_rate, rel=0.05)
    # the hidden source lies in both 95% regions
    grid = c2f.grid
    jn = int(np.argmin(np.abs(grid.north - SOURCE[1] * 80)))
    ie = int(np.argmin(np.abs(grid.east - SOURCE[0] * 80)))
    assert exact.credible_mask(0.95)[jn, ie] and c2f.credible_mask(0.95)[jn, ie]
    assert c2f.exclusion.shape == exact.exclusion.shape
    assert abs(c2f.excluded_fraction() - exact.excluded_fraction()) < 0.01
    # the same readings, so the same plume verdict (the windows are shared by both passes)
    assert c2f.extra["plume"] == exact.extra["plume"]


def test_outside_the_refined_blocks_the_fine_cells_hold_their_coarse_block_value(both):
    _, c2f = both
    grid = c2f.grid
    blocks = Blocks.of(grid, 3)
    ll = c2f.log_likelihood.ravel()
    per_block = np.full(blocks.count.size, -np.inf)
    np.maximum.at(per_block, blocks.parent, ll)
    low = np.full(blocks.count.size, np.inf)
    np.minimum.at(low, blocks.parent, ll)
    const = per_block == low  # blocks whose 9 cells share one value: not refined
    n_refined = c2f.extra["coarse_to_fine"]["refined_candidates"]
    assert blocks.count[~const].sum() <= n_refined
    assert 0 < const.sum() < blocks.count.size


def test_refining_every_block_is_the_exact_posterior():
    """posterior_refined with every fine candidate refined has no coarse part left: it
    must be posterior_from_scores of the same scores."""
    rng = np.random.default_rng(3)
    grid = CandidateGrid.over((0, 20), (0, 14), 1.0)
    levels = np.geomspace(1.0, 100.0, 5)
    ll = rng.normal(0, 3, (grid.east.size * grid.north.size, len(levels)))
    blocks = Blocks.of(grid, 3)
    ll_c = rng.normal(0, 3, (blocks.count.size, len(levels)))  # must not matter
    a = posterior_refined(blocks, np.arange(ll.shape[0]), ll, ll_c, levels, 1.0, 50)
    b = posterior_from_scores(grid, ll, levels, 1.0, 50)
    np.testing.assert_allclose(a.posterior, b.posterior, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(a.release_scale, b.release_scale, rtol=1e-9)
    assert (a.map_east_m, a.map_north_m) == (b.map_east_m, b.map_north_m)
    for k in ("mean_east_m", "mean_north_m", "area50_m2", "area95_m2", "release_rate",
              "p_leak", "log_bayes_factor"):
        assert getattr(a, k) == pytest.approx(getattr(b, k), rel=1e-9), k


def test_refined_p_leak_comes_from_the_evidence_scores_where_given():
    """An intermittent plume's p_leak is taken from its unweighed scores in both paths:
    with every candidate refined, posterior_refined with `evidence` must agree with
    posterior_from_scores with evidence_ja, while the location keeps the weighed scores."""
    rng = np.random.default_rng(4)
    grid = CandidateGrid.over((0, 20), (0, 14), 1.0)
    levels = np.geomspace(1.0, 100.0, 5)
    m = grid.east.size * grid.north.size
    ll = rng.normal(0, 3, (m, len(levels)))
    ev = ll + rng.normal(2, 3, ll.shape)  # stronger evidence than the weighed scores
    blocks = Blocks.of(grid, 3)
    ll_c = rng.normal(0, 3, (blocks.count.size, len(levels)))
    ev_c = rng.normal(0, 3, ll_c.shape)
    a = posterior_refined(blocks, np.arange(m), ll, ll_c, levels, 1.0, 50,
                          evidence=(ev, ev_c))
    b = posterior_from_scores(grid, ll, levels, 1.0, 50, evidence_ja=ev)
    plain = posterior_refined(blocks, np.arange(m), ll, ll_c, levels, 1.0, 50)
    assert a.p_leak == pytest.approx(b.p_leak, rel=1e-9)
    assert a.p_leak != pytest.approx(plain.p_leak, rel=1e-3)
    np.testing.assert_allclose(a.posterior, plain.posterior, rtol=1e-12, atol=1e-300)


def test_blocks_partition_the_grid_with_centroids_of_their_cells():
    grid = CandidateGrid.over((0, 10), (0, 7), 1.0)  # 7 x 10: the last blocks are narrower
    b = Blocks.of(grid, 3)
    assert b.shape == (3, 4) and b.count.sum() == 70
    assert sorted(set(b.count)) == [1.0, 3.0, 9.0]
    ee, nn = grid.points()
    np.testing.assert_allclose(np.bincount(b.parent, ee) / b.count, b.east)
    np.testing.assert_allclose(np.bincount(b.parent, nn) / b.count, b.north)
    assert b.spacing_m == pytest.approx(3.0)


def test_region_is_the_mass_dilated_and_capped():
    grid = CandidateGrid.over((0, 60), (0, 60), 1.0)
    b = Blocks.of(grid, 3)  # 20 x 20 blocks
    ll = np.full(b.count.size, -50.0)
    ll[10 * 20 + 7] = 0.0  # all the mass in one block
    mask, mass, truncated = b.region(ll, mass=0.999, dilate=2)
    grid2 = mask.reshape(b.shape)
    assert grid2.sum() == 25 and grid2[8:13, 5:10].all() and not truncated
    assert mass == pytest.approx(1.0)
    mask, mass, truncated = b.region(ll, dilate=2, max_fine=9 * 4)
    assert truncated and mask.sum() == 4 and mask[10 * 20 + 7] and mass == pytest.approx(1.0)
    # two separated modes of 60% and 40%: both kept at 99.9%, the weaker alone dropped at 50%
    ll[3 * 20 + 15] = np.log(0.4 / 0.6)
    mask, mass, _ = b.region(ll, mass=0.999, dilate=0)
    assert mask.sum() == 2 and mass == pytest.approx(1.0)
    mask, mass, _ = b.region(ll, mass=0.5, dilate=0)
    assert mask.sum() == 1 and mass == pytest.approx(0.6)


def test_below_the_threshold_nothing_changes():
    """The paper-scale bench and the default site have far fewer candidates than the
    threshold: one pass over the whole grid, as before."""
    assert refine_factor(paper_scale_config()) == 0
    assert refine_factor(scaling_config(500.0)) == 0  # 250 000 candidates: at the threshold
    assert refine_factor(_cfg("off", 16, 2000.0)) == 0
    assert refine_factor(scaling_config(2000.0)) == 4  # 4 million: 500 x 500 blocks
    post, _ = localize(paper_scale_flight(), paper_scale_config())
    assert "coarse_to_fine" not in post.extra


def test_the_memory_model_is_bounded_by_the_passes_not_the_fine_grid():
    """At 2000 m and 1 m candidates the one-pass run holds ~9.6 GB; coarse-to-fine scores
    250k candidates a pass and keeps a dozen maps of the 4 million."""
    cfg = scaling_config(2000.0)
    one, two = cost(cfg, 79), cost(cfg, 79, refine=True)
    assert one.candidate_bytes / 2**20 > 7000
    assert two.candidate_bytes / 2**20 < 1300
    small = paper_scale_config()  # below the threshold: the one-pass model
    assert check_size(paper_scale_flight(), small).total_bytes == cost(
        small, check_size(paper_scale_flight(), small).windows).total_bytes


def test_the_config_keys_are_checked():
    with pytest.raises(ConfigError, match=r"model\.coarse_to_fine"):
        config_from_dict({"model": {"coarse_to_fine": "always"}})
    with pytest.raises(ConfigError, match=r"model\.coarse_to_fine_candidates"):
        config_from_dict({"model": {"coarse_to_fine_candidates": 3}})
    assert config_from_dict({"model": {"coarse_to_fine": "off"}}).model.coarse_to_fine == "off"


def test_agent_localize_reports_the_refinement(tmp_path, capsys):
    import json

    import yaml

    from agent.cli import main

    cfg = {"site": {"east_m": [0, 80], "north_m": [0, 80]},
           "model": {"cell_m": 1.0, "candidate_spacing_m": 1.0, "dt_s": 0.1, "spinup_s": 0.0,
                     "coarse_to_fine_candidates": 1000},
           "fence": {"margin_m": 0.0}, "flight": {"start_waypoints": [[10, 10], [70, 70]]}}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    paper_scale_flight().to_csv(tmp_path / "m.csv")
    rc = main(["localize", "--config", str(tmp_path / "c.yaml"), "--measurements",
               str(tmp_path / "m.csv"), "--out", str(tmp_path / "out")])
    assert rc == 0
    assert "coarse-to-fine    3 m blocks first" in capsys.readouterr().out
    res = json.loads((tmp_path / "out" / "result.json").read_text())
    assert res["coarse_to_fine"]["factor"] == 3
    with np.load(tmp_path / "out" / "posterior.npz") as z:
        assert z["posterior"].shape == (80, 80)
