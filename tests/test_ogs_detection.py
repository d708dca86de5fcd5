"""Detection as an answer: the no-source hypothesis, p_leak, the exclusion map, and what
`agent localize` says when a flight saw only ambient air or too few readings.

Flights: a 4x4 lawnmower over a 40 m x 40 m site through the filament truth plume
(sim_harness.puff, no code shared with the model), steady wind, 10% noise + 2 ppm floor,
ambient 420; the same flight with the release switched off is the no-leak flight.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from agent.cli import main
from agent.io.config import config_from_dict
from agent.io.measurements import Measurements
from agent.localize import localize
from sim_harness.scenario import PlumeTruth, Scenario, SourceCfg, WindSchedule
from sim_harness.synth import lawnmower, synth_flight

SITE = (0.0, 40.0)
SOURCE = (12.0, 22.0)
CONFIG = {"site": {"east_m": list(SITE), "north_m": list(SITE)},
          "model": {"cell_m": 1.0, "candidate_spacing_m": 1.0},
          "flight": {"start_waypoints": [[5.0, 5.0]]}}


def _flight(release: float, seed: int = 4) -> Measurements:
    sc = Scenario(seed=seed, source=SourceCfg(*SOURCE, release_rate=release),
                  wind=WindSchedule(kind="constant", speed_mps=2.0, toward_deg=80.0),
                  plume=PlumeTruth(kind="filament", margin_m=15.0, spinup_s=60.0))
    meas, _ = synth_flight(sc, SITE, SITE, lawnmower(SITE, SITE, 4, 4), hover_s=16.0)
    return meas


@pytest.fixture(scope="module")
def flights():
    return {"leak": _flight(500.0), "none": _flight(0.0)}


def test_source_flight_is_detected_near_the_source(flights):
    post, _ = localize(flights["leak"], config_from_dict(CONFIG))
    assert post.detected and post.status == "leak_detected"
    assert post.p_leak >= 0.95
    assert np.hypot(post.map_east_m - SOURCE[0], post.map_north_m - SOURCE[1]) < 6.0


def test_ambient_only_flight_is_not_detected_and_maps_what_it_excluded(flights):
    post, _ = localize(flights["none"], config_from_dict(CONFIG))
    assert not post.detected and post.status == "no_leak_detected"
    assert post.p_leak < 0.5  # the readings favour 'no source' over the prior's 0.5
    ex = post.exclusion
    assert ex.shape == post.posterior.shape and np.all((ex >= 0) & (ex <= 1))
    # upwind of every reading (the wind blows toward ~east) a leak would reach no reading;
    # just upwind of the 4x4 hovers it would have been seen
    g = post.grid
    ie_w = int(np.argmin(abs(g.east - 38.0)))  # downwind edge: plume leaves the site
    jn = int(np.argmin(abs(g.north - 15.0)))
    ie_up = int(np.argmin(abs(g.east - 10.0)))  # a few m upwind of the 2nd column of hovers
    assert ex[jn, ie_up] > 0.5 > ex[jn, ie_w]


def test_too_little_data_says_so():
    cfg = config_from_dict(CONFIG)
    one = Measurements(t_s=np.array([1.0]), east_m=np.array([20.0]), north_m=np.array([20.0]),
                       gas=np.array([480.0]), wind_east_mps=np.array([2.0]),
                       wind_north_mps=np.array([0.0]))
    post, _ = localize(one, cfg)
    assert post.status == "too_little_data" and not post.detected


def _write(meas: Measurements, path: Path) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "east_m", "north_m", "gas", "wind_east_mps", "wind_north_mps"])
        for i in range(len(meas)):
            w.writerow([meas.t_s[i], meas.east_m[i], meas.north_m[i], meas.gas[i],
                        meas.wind_east_mps[i], meas.wind_north_mps[i]])
    return path


def test_cli_prints_no_leak_detected_with_the_exclusion(flights, tmp_path, capsys):
    cfg_path = tmp_path / "site.yaml"
    cfg_path.write_text(yaml.safe_dump(CONFIG))
    csv_path = _write(flights["none"], tmp_path / "ambient.csv")
    rc = main(["localize", "--config", str(cfg_path), "--measurements", str(csv_path),
               "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert rc == 0
    assert "no leak detected" in out and "leak estimate" not in out
    assert "would have been seen" in out
    r = json.loads((tmp_path / "out" / "result.json").read_text())
    assert r["detected"] is False and r["status"] == "no_leak_detected"
    assert 0.0 <= r["p_leak"] < 0.5 and r["min_release_rate"] > 0
    z = np.load(tmp_path / "out" / "posterior.npz")
    assert z["exclusion"].shape == z["posterior"].shape
    assert (tmp_path / "out" / "map.png").stat().st_size > 0


def test_cli_one_reading_is_too_little_data(tmp_path, capsys):
    cfg_path = tmp_path / "site.yaml"
    cfg_path.write_text(yaml.safe_dump(CONFIG))
    one = Measurements(t_s=np.array([1.0]), east_m=np.array([20.0]), north_m=np.array([20.0]),
                       gas=np.array([480.0]), wind_east_mps=np.array([2.0]),
                       wind_north_mps=np.array([0.0]))
    rc = main(["localize", "--config", str(cfg_path), "--measurements",
               str(_write(one, tmp_path / "one.csv")), "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert rc == 0 and "too little data" in out and "leak estimate" not in out
    assert json.loads((tmp_path / "out" / "result.json").read_text())["detected"] is False
