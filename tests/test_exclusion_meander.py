"""The exclusion map's claim ("a leak of min_release_rate here would have been seen") must
be true on a thin, meandering plume (issue 20): flights through the pompy truth (Farrell et
al.'s filament model as implemented by others: a ~2 m thread that wanders), a 4x4
lawnmower over a 40 m site, 16 s hovers, the paper's variable wind; the source released 500
(far above the claimed level) and most hovers never met it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agent.io.config import config_from_dict
from agent.localize import localize
from sim_harness.scenario import PlumeTruth, Scenario, SourceCfg, WindSchedule
from sim_harness.synth import lawnmower, synth_flight

pytest.importorskip("pompy")

SITE = (0.0, 40.0)
SOURCE = (12.0, 22.0)
CONFIG = {"site": {"east_m": list(SITE), "north_m": list(SITE)},
          "model": {"cell_m": 1.0, "candidate_spacing_m": 1.0},
          "flight": {"start_waypoints": [[5.0, 5.0]]}}


@pytest.fixture(scope="module")
def flights():
    out = []
    for seed in (0, 1):
        sc = Scenario(seed=seed, source=SourceCfg(*SOURCE, release_rate=500.0),
                      wind=WindSchedule(kind="variable", speed_mps=2.5, toward_deg=80.0),
                      plume=PlumeTruth(kind="pompy", margin_m=15.0, spinup_s=60.0))
        out.append(synth_flight(sc, SITE, SITE, lawnmower(SITE, SITE, 4, 4), hover_s=16.0)[0])
    return out


def _at_source(meas, **model) -> float:
    cfg = config_from_dict(CONFIG)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **model))
    post, _ = localize(meas, cfg)
    g = post.grid
    return float(post.exclusion[int(np.argmin(abs(g.north - SOURCE[1]))),
                                int(np.argmin(abs(g.east - SOURCE[0])))])


def test_the_true_source_is_never_claimed_seen_on_a_meandering_thread(flights):
    """Measured: 0.55 and 0.61 at the source (the default: silent windows only, a miss
    chance of 0.8, looks within 30 s one look); the likelihood's own miss chance 0.3 with
    every silent window a look claimed it at 0.96 and 0.98: a smooth plume's 'would have
    been seen' is false on a thread."""
    for meas in flights:
        assert _at_source(meas) < 0.9
        assert _at_source(meas, exclusion_miss=0.3, exclusion_time_s=0.0) >= 0.9
