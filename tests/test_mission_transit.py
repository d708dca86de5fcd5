"""Readings on the legs (flight.transit_readings): a mission on the in-process vehicle over
the analytic plume of tests.helpers keeps the valid gas readings taken between hovers, each
logged where the vehicle was at its time, and scores them with the next hover's."""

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
from tests.helpers import LagPlumeEnv, PlumeEnv, fly, gotos, make_cfg, make_vehicle, of_type


@pytest.fixture(scope="module")
def transit_run(tmp_path_factory) -> dict:
    cfg = make_cfg(flight={"transit_readings": True, "max_iterations": 6})
    env = PlumeEnv()
    run_dir = tmp_path_factory.mktemp("run_transit")
    result, records, _ = fly(cfg, make_vehicle(cfg, env=env), run_dir)
    return {"cfg": cfg, "env": env, "dir": run_dir, "result": result, "records": records}


def _legs(records) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """(from, to) of each goto leg, from the hover point before it (home for the first)."""
    reads = [r for r in of_type(records, "reading") if not r.get("transit")]
    points = [(20.0, 5.0)] + [(r["east_m"], r["north_m"]) for r in reads]
    starts = list(dict.fromkeys(points))  # the hover points in order, home first
    return list(zip(starts, gotos(records), strict=False))


def _off_segment(p, a, b) -> float:
    """Distance (m) from point p to the segment a-b."""
    pa, ba = np.subtract(p, a), np.subtract(b, a)
    s = float(np.clip(pa @ ba / max(ba @ ba, 1e-12), 0.0, 1.0))
    return float(np.hypot(*(pa - s * ba)))


def test_leg_readings_are_logged_on_the_legs_between_hovers(transit_run) -> None:
    recs = transit_run["records"]
    transit = of_type(recs, "reading")
    on_leg = [r for r in transit if r.get("transit")]
    hover = [r for r in transit if not r.get("transit")]
    assert len(on_leg) >= 20 and len(hover) >= 20
    # each on a leg flown (within the arrival tolerance and the vehicle's overshoot)
    legs = _legs(recs)
    for r in on_leg:
        off = min(_off_segment((r["east_m"], r["north_m"]), a, b) for a, b in legs)
        assert off <= 1.5, (r, off)
    # spread along the legs (14-20 m here), not at the hover points
    hover_points = {(r["east_m"], r["north_m"]) for r in hover}
    far = np.array([min(math.dist((r["east_m"], r["north_m"]), h) for h in hover_points)
                    for r in on_leg])
    assert np.mean(far >= 2.0) >= 0.5 and far.max() >= 6.0, np.percentile(far, [10, 50, 90])


def test_leg_readings_read_the_plume_where_they_are_logged(transit_run) -> None:
    """The analytic truth at each logged place explains the reading (10% + 2 units of
    noise): the median excess error is within the noise, and a place shifted by one leg's
    worth (the next hover's) explains the readings far worse."""
    env = transit_run["env"]
    on_leg = [r for r in of_type(transit_run["records"], "reading") if r.get("transit")]
    g = np.array([r["gas"] for r in on_leg]) - 420.0
    c = np.array([env.concentration(r["east_m"], r["north_m"]) for r in on_leg])
    assert c.max() > 50.0  # the legs crossed the plume
    rel = np.abs(g - c) / (0.1 * c + 2.0)
    assert np.median(rel) <= 1.5
    hovers = [r for r in of_type(transit_run["records"], "reading") if not r.get("transit")]
    nxt = [next(h for h in hovers if h["t_s"] > r["t_s"]) for r in on_leg
           if any(h["t_s"] > r["t_s"] for h in hovers)]
    c_next = np.array([env.concentration(h["east_m"], h["north_m"]) for h in nxt])
    rel_next = np.abs(g[:len(nxt)] - c_next) / (0.1 * c_next + 2.0)
    assert np.median(rel_next) > 2 * np.median(rel)


def test_the_estimate_scores_the_leg_readings_and_localize_reproduces_it(
        transit_run, tmp_path) -> None:
    """The flight's posterior came from every reading (legs and hovers), so `agent localize`
    on its log (one run over every reading record) gives the same answer."""
    recs = transit_run["records"]
    post = of_type(recs, "posterior")[-1]
    assert post["n_readings"] == len(of_type(recs, "reading"))
    out = tmp_path / "offline"
    with contextlib.redirect_stdout(io.StringIO()):
        rc = cli_main(["localize", "--measurements", str(transit_run["dir"] / "flight.jsonl"),
                       "--out", str(out)])
    assert rc == 0
    offline = json.loads((out / "result.json").read_text())
    assert offline["source"] == transit_run["result"]["source"]
    assert transit_run["result"]["source"] is not None


def test_with_a_lagged_sensor_the_leg_readings_and_path_replay_alike(tmp_path) -> None:
    """sensor.response set and readings on the legs: the path samples interleave with the
    leg's readings in time; the flight's posterior equals the replay of its log (one run
    over every path sample and reading), which it would not if the flight dropped the path
    after a leg's first reading."""
    cfg = make_cfg(sensor={"response": {"rise_s": 3.0, "decay_s": 16.0}},
                   flight={"transit_readings": True, "max_iterations": 4})
    vehicle = make_vehicle(cfg, env=LagPlumeEnv(), gas_rise_s=3.0, gas_decay_s=16.0)
    result, records, _ = fly(cfg, vehicle, tmp_path)
    leg = [r for r in of_type(records, "reading") if r.get("transit")]
    path_t = np.asarray(path_from_log(records))[:, 0]
    assert leg and np.any((path_t > leg[0]["t_s"]) & (path_t < leg[-1]["t_s"]))
    s, _ = Search.replay(cfg, records)
    with np.load(tmp_path / "posterior.npz") as a:
        np.testing.assert_allclose(a["posterior"], s.post.posterior, rtol=1e-9, atol=1e-12)
    assert result["source"] is not None
