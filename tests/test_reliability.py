"""Reliability of OGS's credible regions on truths the model does not share, against a
binomial bound (sim_harness.reliability).

Experiment 1's flights (16-waypoint lawnmower, 80 m x 45 m, 32 s hovers, variable wind)
through the two filament truths (Farrell-style puffs with meander, and the strongly
intermittent one with random releases and a 150 m eddy scale), seeds 200-209 (disjoint from
the seeds the likelihood was tuned on, 100-111, and those reported, 0-9), 2 m model cell.
If the 95% region held the truth with probability >= 0.9 (the issue's target), seeing fewer
than k_min of n covered would happen with probability under 1%; likewise the 50% region
against a rate of 0.5 (not overconfident at the core either). Coverage alone passes an
arbitrarily wide region, so the same trials are also held to a sharpness floor: the log
score at the truth (`sim_harness.scoring`, bits over a flat prior in the 3 m x 3 m square
there, p_leak included).
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import ProcessPoolExecutor
from math import comb

import numpy as np
import pytest

from sim_harness.reliability import SPEC, binomial_interval, summarise, trial

SEEDS = range(200, 210)
TRUTHS = ("filament", "intermittent")


def k_min(n: int, p: float, alpha: float = 0.01) -> int:
    """Smallest k with P(K < k) <= alpha for K ~ Binomial(n, p)."""
    cdf, k = 0.0, 0
    while k <= n:
        nxt = cdf + comb(n, k) * p**k * (1 - p) ** (n - k)
        if nxt > alpha:
            return k
        cdf, k = nxt, k + 1
    return n


def test_k_min_and_interval_are_binomial_quantiles():
    assert k_min(20, 0.9) == 14  # P(K <= 13) = 0.0024 <= 0.01 < P(K <= 14) = 0.011
    assert k_min(20, 0.9, 0.002) == 13
    lo, hi = binomial_interval(100, 0.5)
    assert lo == pytest.approx(0.42) and hi == pytest.approx(0.58)


def _one(args):
    truth, seed = args
    spec = dataclasses.replace(SPEC, cell_m=2.0)
    return trial(spec, truth, seed, None)


@pytest.mark.slow
def test_credible_regions_hold_the_truth_at_their_nominal_rate():
    jobs = [(t, s) for t in TRUTHS for s in SEEDS]
    with ProcessPoolExecutor(2) as ex:
        rows = list(ex.map(_one, jobs))
    n = len(rows)
    k95 = sum(bool(r["in95"]) for r in rows)
    k50 = sum(bool(r["in50"]) for r in rows)
    assert k95 >= k_min(n, 0.9), summarise(rows)
    assert k50 >= k_min(n, 0.5), summarise(rows)
    for t in TRUTHS:  # and no truth on its own is far off
        rr = [r for r in rows if r["truth"] == t]
        assert sum(bool(r["in95"]) for r in rr) >= k_min(len(rr), 0.9), summarise(rows)
    # sharpness: the median log score at the truth. A region as wide as the site scores 0.
    # Filament (smooth): >= 3 bits, the truth's square holding >= 8x a flat prior's mass,
    # as a flat 450 m^2 region would (an eighth of the 80 m x 45 m site); intermittent
    # (regions widened by design, its meander unrecorded): >= 0.5 bits. Measured on these
    # seeds (2 m cell): filament median 5.0 (3.0-7.9), intermittent 1.4 (-1.0-1.9).
    floor = {"filament": 3.0, "intermittent": 0.5}
    for t in TRUTHS:
        score = float(np.median([r["log_score"] for r in rows if r["truth"] == t]))
        assert score >= floor[t], (t, score)


def test_model_keys_set_the_config_and_a_bad_key_is_named():
    """`sim-harness reliability --model`: YAML values onto the config's model section (what
    a trial localizes with); an unknown key or a part without '=' is refused by name."""
    from sim_harness.experiments import model_config
    from sim_harness.reliability import main, model_keys

    keys = model_keys("encounter=filaments, meander_sd_deg=20,encounter_time_s=10")
    assert keys == {"encounter": "filaments", "meander_sd_deg": 20, "encounter_time_s": 10}
    cfg = model_config(SPEC, model=keys)
    assert (cfg.model.encounter, cfg.model.meander_sd_deg) == ("filaments", 20.0)
    assert cfg.model.cell_m == SPEC.cell_m  # the spec's keys stay
    for bad in ("meander=20", "encounter"):
        with pytest.raises(ValueError, match=rf"--model: '{bad}'.*meander_sd_deg"):
            model_keys(bad)
    with pytest.raises(SystemExit) as e:
        main(["--model", "nonsense=1", "--seeds", "0"])
    assert e.value.code == 2


def test_a_flight_reads_its_legs_only_when_asked_and_is_cached_apart(tmp_path):
    """`--leg-readings` (OfflineSpec.leg_readings): the hovers read as before (the same
    count at the same waypoints) and the legs add readings strictly between consecutive
    waypoints, on the straight line joining them; the cache keeps the two flights apart."""
    from sim_harness.experiments import make_flight
    from sim_harness.reliability import _key, flight
    from sim_harness.scenario import PlumeTruth, SensorTruth
    from sim_harness.synth import lawnmower

    spec = dataclasses.replace(SPEC, east_range=(0.0, 30.0), north_range=(0.0, 20.0),
                               n_east=3, n_north=2, hover_s=6.0, edge_m=5.0,
                               plume=PlumeTruth(margin_m=10.0, spinup_s=60.0))
    legs = dataclasses.replace(spec, leg_readings=True)
    assert _key(spec, "exact", 0) != _key(legs, "exact", 0)
    wps = lawnmower(spec.east_range, spec.north_range, spec.n_east, spec.n_north)
    hov, _, _ = make_flight(spec, 0, "exact")
    both, _, _ = make_flight(legs, 0, "exact")
    at = lambda m: np.min(np.hypot(m.east_m[:, None] - wps[None, :, 0],  # noqa: E731
                                   m.north_m[:, None] - wps[None, :, 1]), axis=1) < 1e-9
    assert at(hov).all() and at(both).sum() == len(hov)
    off = ~at(both)
    assert off.sum() >= len(wps) - 1  # every leg read at least once
    i = np.flatnonzero(off)
    per_hover = round(spec.hover_s * SensorTruth().rate_hz)
    seg = np.searchsorted(np.flatnonzero(at(both)), i) // per_hover
    a, b = wps[seg - 1], wps[seg]  # the leg from the waypoint before to the one after
    d = np.stack([both.east_m[i], both.north_m[i]], axis=1) - a
    ab = b - a
    cross = d[:, 0] * ab[:, 1] - d[:, 1] * ab[:, 0]
    f = (d * ab).sum(axis=1) / (ab * ab).sum(axis=1)
    np.testing.assert_allclose(cross, 0.0, atol=1e-9)
    assert ((f > 0) & (f < 1)).all()
    assert np.all(np.diff(both.t_s) > 0)
    m1, _ = flight(legs, "exact", 0, tmp_path)
    m2, _ = flight(legs, "exact", 0, tmp_path)  # from the cache
    np.testing.assert_array_equal(m1.gas, m2.gas)
    assert len(list(tmp_path.glob("*.npz"))) == 1 and len(m1) == len(both)
