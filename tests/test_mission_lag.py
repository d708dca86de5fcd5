"""A mission with a lagged sensor (the in-process vehicle's SensorLag, rise 3 s / decay
16 s) and an agent that models it (sensor.response): the legs are logged as `path` records
and fed to the model, and `agent localize` on the flight log reproduces the flight's
estimate from them."""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest

from agent.cli import main as cli_main
from agent.io.flightlog import path_from_log
from agent.search import Search
from tests.helpers import SOURCE, LagPlumeEnv, fly, make_cfg, make_vehicle, of_type

MOX = {"rise_s": 3.0, "decay_s": 16.0}


@pytest.fixture(scope="module")
def lag_run(tmp_path_factory) -> dict:
    cfg = make_cfg(sensor={"response": MOX})
    vehicle = make_vehicle(cfg, env=LagPlumeEnv(), gas_rise_s=3.0, gas_decay_s=16.0)
    run_dir = tmp_path_factory.mktemp("run_lag")
    result, records, _ = fly(cfg, vehicle, run_dir)
    return {"cfg": cfg, "dir": run_dir, "result": result, "records": records}


def test_the_legs_are_logged_as_path_records(lag_run) -> None:
    recs = lag_run["records"]
    paths = of_type(recs, "path")
    gotos = [r for r in of_type(recs, "command") if r["kind"] == "goto"]
    assert len(paths) >= len(gotos) - 1 >= 3  # a path per leg flown
    samples = np.asarray(path_from_log(recs))
    assert np.all(np.diff(samples[:, 0]) >= 0.2 - 1e-9)  # one every PATH_STEP_S at most
    steps = np.hypot(*np.diff(samples[:, 1:], axis=0).T)
    gaps = np.diff(samples[:, 0])
    assert np.percentile(steps[gaps < 0.3], 90) < 1.5  # the vehicle's flight, not jumps
    # the legs between hovers: no path sample inside a hover's readings
    reads = sorted(of_type(recs, "reading"), key=lambda r: r["t_s"])
    hovers: list[list[float]] = []
    for a, b in zip([None, *reads], reads, strict=False):
        if a is None or (a["east_m"], a["north_m"]) != (b["east_m"], b["north_m"]):
            hovers.append([])
        hovers[-1].append(b["t_s"])
    for ts in hovers:
        inside = (samples[:, 0] > ts[0] + 0.5) & (samples[:, 0] < ts[-1] - 0.5)
        assert not inside.any()
    assert lag_run["result"]["source"] is not None


def test_localize_and_replay_reproduce_the_lagged_estimate(lag_run, tmp_path) -> None:
    out = tmp_path / "offline"
    with contextlib.redirect_stdout(io.StringIO()):
        rc = cli_main(["localize", "--measurements", str(lag_run["dir"] / "flight.jsonl"),
                       "--out", str(out)])
    assert rc == 0
    offline = json.loads((out / "result.json").read_text())
    online = lag_run["result"]
    assert offline["source"] == online["source"]
    with np.load(lag_run["dir"] / "posterior.npz") as a, np.load(out / "posterior.npz") as b:
        np.testing.assert_allclose(a["posterior"], b["posterior"], rtol=1e-9, atol=1e-12)
    s, _ = Search.replay(lag_run["cfg"], lag_run["records"])
    assert (s.post.map_east_m, s.post.map_north_m) == (online["source"]["east_m"],
                                                      online["source"]["north_m"])
    # and without the path the model's estimate differs (the legs matter to it)
    no_path = [r for r in lag_run["records"] if r["type"] != "path"]
    s2, _ = Search.replay(lag_run["cfg"], no_path)
    assert not np.allclose(s2.post.posterior, s.post.posterior, rtol=1e-6, atol=1e-12)
    err = math.hypot(online["source"]["east_m"] - SOURCE[0],
                     online["source"]["north_m"] - SOURCE[1])
    assert err < 10.0
