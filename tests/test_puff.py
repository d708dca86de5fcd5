"""Physics of the filament (puff) truth plume (sim_harness.puff.FilamentPlume): mass, mean
transport, spread, the meander's statistics, determinism, and its use as a scenario truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.science.fluid import Grid
from sim_harness.puff import FilamentPlume
from sim_harness.scenario import PlumeTruth, Scenario, SourceCfg, TruthEnvironment, WindSchedule
from sim_harness.truth.turbulent import TurbulentPlume
from tests.fields import moments

BIG = Grid(240, 240, 0.5, -60.0, -60.0)  # 120 m x 120 m, centred on the source (0, 0)


def test_mass_is_q_times_t_while_the_puffs_are_inside():
    q = 50.0
    p = FilamentPlume(BIG, 0.0, 0.0, q, t0_s=-3.0, seed=4)
    p.advance_to(17.0, lambda t: (1.5, -0.8))
    assert p.t_s == pytest.approx(17.0)
    assert p.puff_mass.size == round(20.0 * 4)
    assert p.mass() == pytest.approx(q * 20.0, rel=1e-12)
    # the field integrates to it too (cells of 0.5 m resolve sigma >= 0.5 m): observed -3e-9
    assert moments(p.field(), BIG)[0] == pytest.approx(q * 20.0, rel=1e-4)


def test_gas_that_leaves_the_domain_is_gone():
    small = Grid(40, 40, 0.5, -10.0, -10.0)
    p = FilamentPlume(small, 0.0, 0.0, 10.0, meander_mps=0.0, seed=1)
    p.advance_to(30.0, lambda t: (2.0, 0.0))  # 10 m to the edge: puffs older than ~5 s gone
    assert p.age_s.max() < 6.0
    assert p.mass() < 10.0 * 6.0
    assert p.sample(np.array([10.5, 0.0]), np.array([0.0, 10.5])).tolist() == [0.0, 0.0]


def test_centroid_moves_with_the_mean_wind():
    w = (2.0, -1.0)
    p = FilamentPlume(BIG, 0.0, 0.0, 1.0, t0_s=0.0, meander_mps=0.0, seed=3)
    p.advance_to(20.0, lambda t: w)
    _, ce, cn, _, _ = moments(p.field(), BIG)
    # continuous release: ages uniform over (0, 20 s], mean 10 s; the walk's scatter of the
    # centroid is sqrt(K t / n) = 0.27 m. observed offsets 0.24, -0.11 m
    assert ce == pytest.approx(w[0] * 10.0, abs=1.0)
    assert cn == pytest.approx(w[1] * 10.0, abs=1.0)


def test_each_puff_moves_with_the_integrated_wind_on_average_with_meander():
    def wind(t: float) -> tuple[float, float]:
        return 1.5 + 0.5 * math.sin(t / 3), 1.0 * math.cos(t / 5)

    res = []
    for seed in range(30):
        p = FilamentPlume(BIG, 0.0, 0.0, 1.0, t0_s=0.0, meander_mps=0.3, seed=seed)
        dt = p.dt_s
        mids = (np.arange(80) + 0.5) * dt
        we, wn = np.array([wind(t) for t in mids]).T
        p.advance_to(20.0, wind)
        # puff emitted in step k: source + W_k dt/2 + sum_{j > k} W_j dt
        k = np.round((20.0 - p.age_s) / dt - 0.5).astype(int)
        tail_e = np.cumsum(we[::-1])[::-1] * dt - we * dt / 2
        tail_n = np.cumsum(wn[::-1])[::-1] * dt - wn * dt / 2
        res.append([np.mean(p.east - tail_e[k]), np.mean(p.north - tail_n[k])])
    res = np.array(res)
    # the meander displaces each seed's plume (rms ~ 0.3 m/s * 10 s); its mean over seeds is
    # zero: within 4 standard errors
    se = res.std(axis=0, ddof=1) / math.sqrt(len(res))
    assert (np.abs(res.mean(axis=0)) < 4 * se + 0.05).all(), (res.mean(axis=0), se)
    assert (res.std(axis=0) > 0.3).all()  # and the meander did move them


def test_spread_grows_as_stated():
    sigma0, d, k = 0.5, 0.8, 0.3
    # one puff (release stops after the first step): its own variance, from the field
    p = FilamentPlume(BIG, 0.0, 0.0, 1.0, sigma0_m=sigma0, growth_m2ps=d, walk_m2ps=k,
                      meander_mps=0.0, stop_s=0.2, seed=0)
    p.advance_to(10.0, lambda t: (1.0, 0.5))
    assert p.age_s.tolist() == pytest.approx([10.0 - 0.125])
    m, _, _, ve, vn = moments(p.field(), BIG)
    want = sigma0**2 + 2 * d * (10.0 - 0.125)
    assert m == pytest.approx(p.dt_s, rel=1e-6)  # q dt
    assert ve == pytest.approx(want, rel=1e-6) and vn == pytest.approx(want, rel=1e-6)
    # the random walk of its centre, over 400 seeds: variance 2 K (age - dt/2) per axis
    pos = []
    for seed in range(400):
        p = FilamentPlume(BIG, 0.0, 0.0, 1.0, growth_m2ps=d, walk_m2ps=k, meander_mps=0.0,
                          stop_s=0.2, seed=seed)
        p.advance_to(10.0, lambda t: (1.0, 0.5))
        pos.append((p.east[0] - 1.0 * 10.0 + 0.125, p.north[0] - 0.5 * 10.0 + 0.0625))
    pos = np.array(pos)
    var = pos.var(axis=0, ddof=1)
    # sampling error of a variance from 400 draws: 7%; observed 0.95, 1.02 x expected
    np.testing.assert_allclose(var, 2 * k * (10.0 - 0.25), rtol=0.25)
    assert np.abs(pos.mean(axis=0)).max() < 4 * math.sqrt(2 * k * 10 / 400)


def test_meander_is_divergence_free_with_the_stated_rms():
    e, n = np.meshgrid(np.linspace(0, 300, 61), np.linspace(0, 300, 61))
    u2 = []
    for seed in range(40):
        p = FilamentPlume(BIG, 0.0, 0.0, 1.0, meander_mps=0.4, meander_length_m=50.0,
                          seed=seed)
        ue, un = p.meander(e, n)
        u2.append([np.mean(ue**2), np.mean(un**2)])
        h = 1e-3
        div = ((p.meander(e + h, n)[0] - p.meander(e - h, n)[0])
               + (p.meander(e, n + h)[1] - p.meander(e, n - h)[1])) / (2 * h)
        assert np.abs(div).max() < 1e-6
    # observed 0.42, 0.42 m/s (40 seeds' amplitudes: sampling error ~8%)
    np.testing.assert_allclose(np.sqrt(np.mean(u2, axis=0)), 0.4, rtol=0.15)


def test_deterministic_for_a_seed():
    def run(seed: int) -> FilamentPlume:
        p = FilamentPlume(BIG, 1.0, 2.0, 3.0, t0_s=-5.0, seed=seed)
        p.advance_to(5.0, lambda t: (1.0 + 0.1 * t, -0.5))
        return p

    a, b, c = run(7), run(7), run(8)
    for name in ("east", "north", "age_s", "puff_mass"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    pts = (np.array([5.0, 8.0, 12.0]), np.array([1.0, 0.0, -2.0]))
    np.testing.assert_array_equal(a.sample(*pts), b.sample(*pts))
    assert not np.array_equal(a.east, c.east)


def test_scenario_truth_kinds():
    box = ((0.0, 40.0), (0.0, 30.0))

    def env(kind: str) -> TruthEnvironment:
        sc = Scenario(seed=3, source=SourceCfg(10.0, 15.0, 200.0),
                      wind=WindSchedule(kind="constant", speed_mps=2.0, toward_deg=90.0),
                      plume=PlumeTruth(kind=kind, margin_m=5.0, spinup_s=30.0))
        return TruthEnvironment(sc, *box)

    default = TruthEnvironment(Scenario(plume=PlumeTruth(margin_m=5.0, spinup_s=30.0)), *box)
    assert isinstance(default.plume, TurbulentPlume)
    assert default.plume.density_advection == "bfecc"
    assert env("semi_lagrangian").plume.density_advection == "semi_lagrangian"
    fil = env("filament")
    assert isinstance(fil.plume, FilamentPlume)
    c = fil.concentration(10.0, np.array([20.0, 20.0, 10.0]), np.array([15.0, 29.0, 5.0]))
    assert c[0] > 10 * max(c[1], c[2], 1e-12)  # downwind (east) of the source, not beside
    # 35 m to the east edge at 2 m/s: puffs older than ~17.5 s have left
    assert fil.plume.mass() == pytest.approx(200.0 * 17.5, rel=0.1)
    assert np.isfinite(fil.gas(11.0, 20.0, 15.0))
    with pytest.raises(ValueError, match="plume.kind"):
        env("gaussian")
