"""The encounter likelihood (agent.science.encounter): kernel against its reference, and the
recovery of a hidden source from hits and misses of a plume of known encounter law."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agent.io.config import config_from_dict
from agent.io.model_params import model_params
from agent.science.encounter import (
    encounter_scores,
    filament_s,
    hit_looks,
    looks,
    near_field,
    window_hits,
)
from agent.science.ogs import OneShotGridSearch
from agent.science.wind import WindSeries
from tests.helpers import hidden_source_cfg


@pytest.mark.parametrize("eps,miss", [(1e-3, 0.3), (1e-2, 0.05)])
def test_kernel_equals_reference(eps, miss):
    rng = np.random.default_rng(1)
    k, m = 6, 40
    M = rng.exponential(0.02, (k, m)) * (rng.random((k, m)) < 0.6)
    n = np.full(k, 30.0)
    ne = looks(n, np.full(k, 15.0), 2.0)
    h = np.minimum(rng.integers(0, 12, k).astype(float), ne)
    w = rng.uniform(0.3, 1.0, k)
    lv = np.geomspace(50.0, 5000.0, 8)
    kw = dict(hit_level=8.0, eps=eps, miss=miss)
    a = encounter_scores(M, h, ne, w, lv, backend="numba", **kw)
    b = encounter_scores(M, h, ne, w, lv, backend="reference", **kw)
    assert np.abs(a - b).max() < 1e-9


def test_hits_and_looks():
    ids = np.array([0, 0, 0, 1, 1, 2])
    assert window_hits(ids, np.array([9.0, 1, 20, 0, 8.5, 3]), 8.0, 3).tolist() == [2, 1, 0]
    assert looks(np.array([30.0, 4.0]), np.array([15.0, 15.0]), 2.0).tolist() == [7.5, 4.0]


def test_a_lone_spike_is_one_look_that_hit():
    """30 readings in 7.5 looks (2 Hz, 15 s, 2 s looks): one lone reading over the level
    is one look that hit (a thin plume's filament passing), not 7.5/30 of one; a run of
    8 consecutive hits is 2 looks; two runs in a window add; a window holds at most its
    looks, and runs do not join across windows."""
    ne, n = np.array([7.5, 7.5, 7.5, 2.0]), np.array([30.0, 30.0, 30.0, 4.0])
    ids = np.repeat(np.arange(4), [30, 30, 30, 4])
    ex = np.zeros(94)
    ex[5] = 20.0  # window 0: a lone spike
    ex[30 + 3:30 + 11] = 12.0  # window 1: a run of 8
    ex[30 + 20] = 9.0  # and a lone spike
    ex[60:90] = 30.0  # window 2: every reading
    ex[90:94] = 30.0  # window 3: every reading, right after window 2's
    assert hit_looks(ids, ex, 8.0, ne, n).tolist() == [1.0, 3.0, 7.5, 2.0]
    assert hit_looks(ids, np.zeros(94), 8.0, ne, n).tolist() == [0.0] * 4


def test_a_silent_window_costs_a_candidate_at_most_minus_log_miss():
    M = np.array([[1.0, 0.0]])  # candidate 0's plume covers the window, candidate 1's not
    ll = encounter_scores(M, np.zeros(1), np.full(1, 7.5), np.ones(1), np.array([1e4]),
                          hit_level=8.0, eps=1e-3, miss=0.3)
    assert ll[0, 0] == pytest.approx(math.log(0.3), abs=1e-6) and ll[1, 0] == 0.0


def _hidden_source(seed: int, **cfg_kw):
    """The hidden-source site (40 m x 30 m, wind 2 m/s toward east, a source drawn at
    east 6-20, north 8-22 m; `cfg_kw` to `hidden_source_cfg`): (wind, rng, source, law,
    estimator, the source's candidate, the hit level in sensor units); `law` gives the
    model's plume at the readings, from which the hits are drawn."""
    cfg = hidden_source_cfg(encounter="always", **cfg_kw)
    ws = WindSeries.from_samples([0.0, 1e4], [2.0, 2.0], [0.0, 0.0])
    rng = np.random.default_rng(seed)
    src = (rng.uniform(6, 20), rng.uniform(8, 22))
    law = OneShotGridSearch(model_params(cfg), 1.0, 2.0)
    est = OneShotGridSearch(model_params(cfg), 1.0, 2.0)
    j = int(np.argmin(np.hypot(law.cand_east - src[0], law.cand_north - src[1])))
    return ws, rng, src, law, est, j, cfg.model.encounter_level * cfg.sensor.noise_floor


def _hits_flight(seed: int, release: float = 400.0, miss: float = 0.0, near_m: float = 0.0,
                 est_near_m: float = 0.0):
    """A hidden source in a 40 m x 30 m site, wind 2 m/s toward east; 20 hovers of 15 s at
    2 Hz on a lattice. Each 2 s look at a hover hits with the encounter law's chance
    1 - exp(-release M / level) (M the model's mean plume: the known law), and with chance
    `miss` the whole hover meets no filament (the estimator's model.encounter_miss is set to
    it); a hit reads a spike of 5-60 units, a miss noise of 2 units: the magnitude says
    nothing, the hits do. `near_m`: the law's chance times `near_field` at that scale (a
    look near the source rarely meets its thin plume); `est_near_m`: the estimator's."""
    ws, rng, src, law, est, j, level = _hidden_source(
        seed, encounter_time_s=2.0, encounter_miss=max(miss, 0.3), encounter_near_m=est_near_m)
    pts = [(e, n) for e in (12.0, 20.0, 28.0, 36.0) for n in (5.0, 10.0, 15.0, 20.0, 25.0)]
    for i, (e, n) in enumerate(pts):
        t = 1.0 + 20.0 * i + np.arange(0.0, 15.0, 0.5)
        law.add_readings(t, np.full(t.size, e), np.full(t.size, n), np.zeros(t.size), ws)
        g = near_field(np.array([e]), np.array([n]), np.array([src[0]]), np.array([src[1]]),
                       near_m)[0, 0]
        p = 1.0 - math.exp(-release * g * law.matrix()[-1, j] / level)
        hit = np.repeat(rng.random(t.size // 4 + 1) < p, 4)[:t.size]  # 2 s looks
        hit &= rng.random() >= miss  # the meander kept the filaments off the whole hover
        gas = np.where(hit, rng.uniform(5.0, 60.0, t.size) + level,
                       2.0 * rng.standard_normal(t.size))
        est.add_readings(t, np.full(t.size, e), np.full(t.size, n), gas, ws)
    return est.posterior(), src


def test_hidden_source_recovered_from_hits_and_misses():
    """Over 6 flights the source's cell lies in the 95% region of at least 5 posteriors
    and the MAP is within 4 m of it in at least 5."""
    rows = []
    for seed in range(6):
        post, src = _hits_flight(seed)
        g = post.grid
        jn, ie = int(np.argmin(abs(g.north - src[1]))), int(np.argmin(abs(g.east - src[0])))
        rows.append((math.hypot(post.map_east_m - src[0], post.map_north_m - src[1]),
                     bool(post.credible_mask(0.95)[jn, ie]), post.area95_m2,
                     post.extra["plume"].get("likelihood")))
    assert all(r[3] == "encounter" for r in rows)
    assert sum(r[1] for r in rows) >= 5, rows
    assert sum(r[0] <= 4.0 for r in rows) >= 5, rows


def test_hidden_source_recovered_where_whole_hovers_miss_the_plume():
    """The same law, but 6 in 10 hovers meet no filament at all (pompy's 16 s hovers within
    10 m of its source hit 4-6 times in 10), and model.encounter_miss 0.6: over 6 flights
    the source's cell lies in the 95% region of at least 5 posteriors and the MAP is
    within 5 m of it in at least 4."""
    rows = []
    for seed in range(6):
        post, src = _hits_flight(seed, release=800.0, miss=0.6)
        g = post.grid
        jn, ie = int(np.argmin(abs(g.north - src[1]))), int(np.argmin(abs(g.east - src[0])))
        rows.append((math.hypot(post.map_east_m - src[0], post.map_north_m - src[1]),
                     bool(post.credible_mask(0.95)[jn, ie]), post.area95_m2))
    assert sum(r[1] for r in rows) >= 5, rows
    assert sum(r[0] <= 5.0 for r in rows) >= 4, rows


def test_near_field_is_zero_at_the_source_and_rises_to_one_or_a_far_decay():
    d = np.array([0.0, 5.0, 10.0, 40.0])
    g = near_field(d, np.zeros(4), np.zeros(1), np.zeros(1), 10.0)[:, 0]
    assert g[0] == 0.0 and g[2] == pytest.approx(1.0 - math.exp(-1.0))
    assert np.all(np.diff(g) > 0) and g[-1] == pytest.approx(1.0, abs=1e-6)
    assert np.all(near_field(d, np.zeros(4), np.zeros(2), np.ones(2), 0.0) == 1.0)
    far = near_field(d, np.zeros(4), np.zeros(1), np.zeros(1), 10.0, far_m=20.0)[:, 0]
    assert far == pytest.approx(g * np.exp(-d / 20.0))  # a ring: rises, then dilutes
    assert far.argmax() in (1, 2) and far[-1] < far[2]


def _along_errors(near_m: float, est_near_m: float) -> list[tuple[float, float]]:
    out = []
    for seed in range(6):
        post, src = _hits_flight(seed, release=2000.0, near_m=near_m, est_near_m=est_near_m)
        out.append((post.map_east_m - src[0], math.hypot(post.map_east_m - src[0],
                                                         post.map_north_m - src[1])))
    return out


def test_a_plume_that_is_rarely_met_near_its_source_needs_the_near_field():
    """The law's looks near the source rarely hit (`near_field` at 12 m: pompy's thin plume
    is met mostly 5-20 m downwind). Without the near field the estimate is drawn downwind
    onto the hits (wind toward east; measured: east errors +2.3 to +7.2 m, mean +4.1, every
    flight over 2 m off); with the law's near field the source is recovered (measured: east
    errors -0.7 to +1.2 m, every flight within 1.7 m)."""
    plain = _along_errors(12.0, 0.0)
    near = _along_errors(12.0, 12.0)
    assert np.mean([a for a, _ in plain]) > 2.5, plain
    assert sum(d > 2.0 for _, d in plain) >= 5, plain
    assert abs(np.mean([a for a, _ in near])) < 1.0, near
    assert all(d <= 2.5 for _, d in near), near


@pytest.mark.parametrize("miss", [0.3, 0.6])
def test_a_silent_hover_costs_minus_log_encounter_miss(miss):
    """In the OGS: a silent hover 4 m downwind of a candidate (its plume there at the top
    release level: a hit all but certain) costs it log(model.encounter_miss); a candidate
    whose plume barely reaches the hover (downwind of it) pays a twentieth of that or less."""
    cfg = config_from_dict({"site": {"east_m": [0, 20], "north_m": [0, 20]},
                            "sensor": {"ambient": 0.0},
                            "model": {"cell_m": 1.0, "candidate_spacing_m": 1.0,
                                      "encounter": "always", "encounter_miss": miss},
                            "flight": {"start_waypoints": [[5, 5]]}})
    ws = WindSeries.from_samples([0.0, 1e4], [2.0, 2.0], [0.0, 0.0])
    o = OneShotGridSearch(model_params(cfg), 1.0, 2.0)
    t = 30.0 + np.arange(0.0, 15.0, 0.5)
    o.add_readings(t, np.full(t.size, 12.0), np.full(t.size, 10.0), np.zeros(t.size), ws)
    M = o.matrix()
    ll = o._encounter(M, o.observations(0.0), 0.0)
    up = int(np.argmin(np.hypot(o.cand_east - 8.5, o.cand_north - 10.5)))
    assert ll[up, -1] == pytest.approx(math.log(miss), abs=1e-3)
    far = int(np.argmin(M[0]))  # downwind of the hover
    assert o.cand_east[far] > 12.0 and ll[far, -1] > 0.05 * math.log(miss)


def test_encounter_off_keeps_the_concentration_likelihood():
    cfg = config_from_dict({"site": {"east_m": [0, 20], "north_m": [0, 20]},
                            "model": {"cell_m": 2.0, "candidate_spacing_m": 2.0},
                            "flight": {"start_waypoints": [[5, 5]]}})
    ws = WindSeries.from_samples([0.0, 1e4], [2.0, 2.0], [0.0, 0.0])
    posts = []
    for enc in ("off", "always"):
        c = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, encounter=enc))
        o = OneShotGridSearch(c, 1.0, 2.0)
        t = 1.0 + np.arange(0.0, 15.0, 0.5)
        o.add_readings(t, np.full(t.size, 12.0), np.full(t.size, 10.0),
                       420 + 30 * (np.arange(t.size) % 3 == 0), ws)
        posts.append(o.posterior())
    assert "likelihood" not in posts[0].extra["plume"]
    assert posts[1].extra["plume"]["likelihood"] == "encounter"
    assert posts[0].p_leak == pytest.approx(posts[1].p_leak)  # p_leak: the concentrations


@pytest.mark.parametrize("R", [1, 3])
def test_meander_kernel_equals_reference(R):
    rng = np.random.default_rng(2)
    k, m = 5, 30
    M = rng.exponential(0.02, (R, k, m)) * (rng.random((R, k, m)) < 0.6)
    lpi = np.log(rng.dirichlet(np.ones(R)))
    ne = np.full(k, 7.5)
    h = np.minimum(rng.integers(0, 6, k).astype(float), ne)
    w = rng.uniform(0.3, 1.0, k)
    lv = np.geomspace(50.0, 5000.0, 6)
    a, b = np.zeros((m, 6)), np.zeros((m, 6))
    from agent.science import encounter_kernels
    from agent.science.encounter import encounter_scores_reference
    encounter_kernels.encounter_scores(M, lpi, h, ne, w, lv, 8.0, 1e-3, 0.6, a)
    encounter_scores_reference(M, lpi, h, ne, w, lv, 8.0, 1e-3, 0.6, b)
    assert np.abs(a - b).max() < 1e-9


def test_meander_mixture_is_per_window():
    """Two windows, two bias nodes of weight 1/2: window 0's hits only node 0's plume
    explains, window 1's only node 1's. Per window the mixture keeps half of each window's
    evidence (log 1/2 each); one bias for the whole flight would explain one window only.
    Identical nodes give the plain likelihood."""
    M0 = np.array([[1.0], [0.0]])
    M1 = np.array([[0.0], [1.0]])
    h, ne, w, lv = np.array([4.0, 4.0]), np.array([7.5, 7.5]), np.ones(2), np.array([40.0])
    kw = dict(hit_level=8.0, eps=1e-3, miss=0.3)
    one = encounter_scores(M0[:1], h[:1], ne[:1], w[:1], lv, **kw)[0, 0]  # a window, hit
    mixed = encounter_scores(M0, h, ne, w, lv, nodes=[M0, M1], node_w=np.array([0.5, 0.5]),
                             **kw)[0, 0]
    r = math.log((math.exp(one) - 0.3) / 0.7)  # the hit window's binomial ratio
    # per window: the node that carries the plume there (ratio r), or the other (ratio 0)
    assert mixed == pytest.approx(2 * math.log(0.3 + 0.7 * (0.5 * math.exp(r) + 0.5)),
                                  abs=1e-9)
    flight_wide = encounter_scores(M0, h, ne, w, lv, **kw)[0, 0]  # node 0 throughout
    assert mixed > flight_wide + 5.0
    same = encounter_scores(M0, h, ne, w, lv, nodes=[M0, M0], node_w=np.array([0.3, 0.7]),
                            **kw)
    assert same == pytest.approx(flight_wide, abs=1e-9)


def test_filament_duration():
    """Runs of 1 and 3 readings 0.5 s apart: a hit reading is on average in a run of
    (1 + 9) / 4 readings, 1.25 s; runs do not join across windows; NaN without hits."""
    ids = np.array([0] * 8 + [1] * 4)
    t = 0.5 * np.arange(12)
    ex = np.zeros(12)
    ex[1] = 9.0
    ex[4:7] = 10.0
    assert filament_s(ids, t, ex, 8.0) == pytest.approx(1.25)
    ex2 = np.zeros(12)
    ex2[6:10] = 10.0  # 2 readings at the end of window 0, 2 at the start of window 1
    assert filament_s(ids, t, ex2, 8.0) == pytest.approx(1.0)
    assert math.isnan(filament_s(ids, t, np.zeros(12), 8.0))


def _filaments_through_meander(seed: int, sd_deg: float, bias_sd_deg: float = 20.0):
    """A hidden source whose plume comes as filaments: each 2 s look (the estimator's
    model.encounter_time_s) at a hover meets one with the encounter law's chance
    1 - exp(-release M / level), M the model's mean plume carried, during each 15 s hover,
    by a direction bias drawn anew N(0, bias_sd_deg) off the measured wind (2 m/s toward
    east); a look that met one reads a single spike of 5-60 units over the level, every
    other reading 2-unit noise. Hovers on arcs 8 and 16 m downwind. Returns the posterior
    of a MeanderOGS with `sd_deg` (0: no meander) and the source (m)."""
    from agent.science.meander import MeanderOGS

    cfg = hidden_source_cfg(meander_sd_deg=sd_deg, encounter_time_s=2.0,
                            encounter="filaments")
    ws = WindSeries.from_samples([0.0, 1e4], [2.0, 2.0], [0.0, 0.0])
    rng = np.random.default_rng(seed)
    src = np.array([12.0 + rng.uniform(0, 4), 13.0 + rng.uniform(0, 4)])
    plain = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, meander_sd_deg=0.0))
    law = OneShotGridSearch(model_params(plain), 1.0, 2.0)
    est = MeanderOGS(model_params(cfg), 1.0, 2.0)
    j = int(np.argmin(np.hypot(law.cand_east - src[0], law.cand_north - src[1])))
    level = cfg.model.encounter_level * cfg.sensor.noise_floor
    per_look = max(1, round(cfg.model.encounter_time_s / 0.5))
    hovers = [(r, a) for r in (8.0, 16.0) for a in np.radians(np.arange(-45, 46, 15))]
    for i, (r, a) in enumerate(hovers):
        e, n = src[0] + r * math.cos(a), src[1] + r * math.sin(a)
        t = 1.0 + 20.0 * i + np.arange(0.0, 15.0, 0.5)
        rot = math.radians(rng.normal(0.0, bias_sd_deg))
        de, dn = e - src[0], n - src[1]  # the plume rotated by rot = the hover rotated back
        re, rn = (src[0] + math.cos(rot) * de + math.sin(rot) * dn,
                  src[1] - math.sin(rot) * de + math.cos(rot) * dn)
        law.add_readings(t, np.full(t.size, re), np.full(t.size, rn), np.zeros(t.size), ws)
        p = 1.0 - math.exp(-400.0 * law.matrix()[-1, j] / level)
        gas = 2.0 * rng.standard_normal(t.size)
        for lo in range(0, t.size, per_look):
            if rng.random() < p:
                gas[lo + rng.integers(0, min(per_look, t.size - lo))] = (
                    level + rng.uniform(5.0, 60.0))
        est.add_readings(t, np.full(t.size, e), np.full(t.size, n), gas, ws)
    return est.posterior(), src


def test_filaments_in_a_meander_are_traced_back_with_honest_regions():
    """Physics: a plume of lone spikes (filaments), carried during each hover by its own
    direction bias (sd 20 deg). The plume is read as filaments, so the encounter likelihood
    places the leak; with the bias marginalised per window (sd 20 deg) the source's cell is
    inside the 95% region of every flight and the log score (bits over a flat prior in
    its 3 x 3 cells) is positive in every flight; without the meander the same flights'
    regions miss it at least once."""
    rows, plain = [], []  # measured: 6/6, +2.8 to +5.4 bits; without the meander 2/6
    for seed in range(6):
        post, src = _filaments_through_meander(seed, 20.0)
        p0, _ = _filaments_through_meander(seed, 0.0)
        assert post.extra["plume"]["filaments"] and post.extra["plume"]["likelihood"] == \
            "encounter"
        g = post.grid
        jn, ie = int(np.argmin(abs(g.north - src[1]))), int(np.argmin(abs(g.east - src[0])))
        p = post.posterior
        mass = p[max(jn - 1, 0):jn + 2, max(ie - 1, 0):ie + 2].sum()
        rows.append((round(math.hypot(post.map_east_m - src[0], post.map_north_m - src[1]),
                           1), bool(post.credible_mask(0.95)[jn, ie]),
                     round(math.log2(mass / (9 / p.size)), 2)))
        m0 = p0.posterior[max(jn - 1, 0):jn + 2, max(ie - 1, 0):ie + 2].sum()
        plain.append((bool(p0.credible_mask(0.95)[jn, ie]),
                      round(math.log2(m0 / (9 / p.size)), 2)))
    assert all(r[1] for r in rows), rows
    assert min(r[2] for r in rows) > 0.0, rows
    assert not all(x[0] for x in plain), plain


def _legs_flight(seed: int, weigh: bool, release: float):
    """A hidden source in the 40 m x 30 m site, wind 2 m/s toward east; five north-south
    legs at 4 m/s with readings at 2 Hz, so a new window every two readings (3 m: a leg's
    sub-second windows, as `flight.transit_readings` scores them). Each window is one look
    of the encounter law: it hits with chance 1 - exp(-release M / level), M the model's
    mean plume there (release 0: no source). `weigh`: model.encounter_weigh_windows."""
    ws, rng, src, law, est, j, level = _hidden_source(
        seed, encounter_time_s=10.0, encounter_weigh_windows=weigh)
    t0 = 1.0
    for i, e in enumerate((12.0, 18.0, 24.0, 30.0, 36.0)):
        n = np.arange(2.0, 28.01, 2.0)[::1 if i % 2 == 0 else -1]
        t = t0 + 0.5 * np.arange(n.size)
        t0 = t[-1] + 1.0
        law.add_readings(t, np.full(t.size, e), n, np.zeros(t.size), ws)
    p = 1.0 - np.exp(-release * law.matrix()[:, j] / level)
    hit = rng.random(p.size) < p  # per window
    ids = np.concatenate([np.full(c, o) for o, c in enumerate(law.observations().n.astype(int))])
    gas = np.where(hit[ids], rng.uniform(5.0, 60.0, ids.size) + level,
                   2.0 * rng.standard_normal(ids.size))
    est.add_readings(law.t, law.east, law.north, gas, ws)
    post = est.posterior()
    g = post.grid
    e, n = np.meshgrid(g.east, g.north)
    cells = (abs(e - src[0]) <= 1.5) & (abs(n - src[1]) <= 1.5)
    log_score = math.log2(post.posterior[cells].sum() / (cells.sum() / cells.size))
    jn, ie = int(np.argmin(abs(g.north - src[1]))), int(np.argmin(abs(g.east - src[0])))
    return post.p_leak, bool(post.credible_mask(0.95)[jn, ie]), log_score, int(hit.sum())


def test_a_hit_on_a_leg_is_a_look_that_hit():
    """Hits read on legs, drawn from the encounter law one look per sub-second window: when
    a window counts its looks alone (encounter_weigh_windows false) 10 flights with 4-12
    such hits detect the leak (p_leak >= 0.95: measured 10 of 10), hold it in the 95%
    region (10) and score a median +3.2 bits; weighed by min(1, duration / 15 s) each hit
    counted 1/30 of a look: detected in 1, +1.0 bits, honest but vague. With no source
    (no hits) neither claims a leak (p_leak 0.10 counting looks, 0.41 weighed)."""
    for weigh, det_ok, ls_ok in ((False, lambda d: d >= 9, lambda s: s >= 2.5),
                                 (True, lambda d: d <= 3, lambda s: s <= 1.5)):
        rows = [_legs_flight(seed, weigh, 150.0) for seed in range(10)]
        assert all(r[3] >= 1 for r in rows), rows
        assert det_ok(sum(r[0] >= 0.95 for r in rows)), rows
        assert sum(r[1] for r in rows) >= 9, rows
        assert ls_ok(float(np.median([r[2] for r in rows]))), rows
        assert all(_legs_flight(seed, weigh, 0.0)[0] < 0.5 for seed in range(3))
