"""The offline experiments (sim_harness.experiments): a small configuration through the same
code path as --quick/--full; every method answers for every trial, the files agree, a rerun
gives the same errors, and the Dask executor path runs on a loopback LocalCluster."""

from __future__ import annotations

import csv
import dataclasses
import math
from concurrent.futures import Executor, Future, ThreadPoolExecutor

import numpy as np
import pytest

from sim_harness import experiments as ex
from sim_harness.methods import NAMES
from sim_harness.scenario import PlumeTruth, Scenario, SourceCfg, WindSchedule
from sim_harness.synth import lawnmower, synth_flight

SMALL = dataclasses.replace(
    ex.QUICK, seeds=(0, 1), methods=NAMES, east_range=(0.0, 30.0), north_range=(0.0, 20.0),
    n_east=3, n_north=2, hover_s=6.0, edge_m=5.0,
    plume=PlumeTruth(margin_m=10.0, spinup_s=60.0), bo_budget=4, bo_n_init=3,
    sensitivity=(("wind_speed", 2.0), ("wind_dir", math.pi / 6), ("diffusivity", 0.5)))


class SerialExecutor(Executor):
    """Runs each submission at once, in this process."""

    def submit(self, fn, /, *args, **kwargs):
        f: Future = Future()
        f.set_result(fn(*args, **kwargs))
        return f


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp")
    rows = ex.run(SMALL, out, workers=2, log=lambda *_: None)
    return rows, out


def test_every_method_answers_for_every_trial(small_run):
    rows, _ = small_run
    plan = ex.trial_plan(SMALL)
    assert len(rows) == len(plan) * len(SMALL.seeds)
    assert {r["method"] for r in rows if r["experiment"] == 1} == set(NAMES)
    for r in rows:
        assert r["error"] == "", r
        assert np.isfinite([r["est_east_m"], r["est_north_m"], r["error_m"], r["fit_s"]]).all()
        assert r["error_m"] == pytest.approx(math.hypot(r["est_east_m"] - r["src_east_m"],
                                                        r["est_north_m"] - r["src_north_m"]))
        assert 0 <= r["src_east_m"] - 5 <= 20 and 0 <= r["src_north_m"] - 5 <= 10
    cond = {(r["condition"], r["factor"]) for r in rows if r["experiment"] == 4}
    assert cond == {("baseline", 1.0), *SMALL.sensitivity}


def test_csv_and_summary_are_written_and_agree(small_run):
    rows, out = small_run
    with open(out / "trials.csv", newline="") as fh:
        back = list(csv.DictReader(fh))
    assert len(back) == len(rows) and tuple(back[0]) == ex.FIELDS
    for r, b in zip(rows, back, strict=True):
        assert float(b["error_m"]) == pytest.approx(r["error_m"])
        assert b["method"] == r["method"] and int(b["seed"]) == r["seed"]
    summary = (out / "summary.md").read_text()
    table = [ln for ln in summary.splitlines() if ln.startswith("| 1 |") or
             ln.startswith("| 4 |")]
    assert len(table) == len(NAMES) + 1 + len(SMALL.sensitivity)
    for name in NAMES:  # the median in the table is the median of the CSV's errors
        line = next(ln for ln in table if ln.startswith(f"| 1 | {name} |"))
        cells = [c.strip() for c in line.strip("|").split("|")]
        med = np.median([float(b["error_m"]) for b in back
                         if b["method"] == name and b["experiment"] == "1"])
        assert cells[3] == str(len(SMALL.seeds)) and cells[4] == "0"
        assert float(cells[5]) == pytest.approx(med, abs=0.051)


def test_rerun_gives_the_same_errors_through_another_executor(small_run):
    rows, _ = small_run
    spec = dataclasses.replace(SMALL, seeds=(1,), methods=("ogs-map", "gp", "bo-lcb3"))
    again = ex.run(spec, None, executor=SerialExecutor(), log=lambda *_: None)
    want = {(r["experiment"], r["condition"], r["factor"], r["method"]): r["error_m"]
            for r in rows if r["seed"] == 1}
    for r in again:
        assert r["error_m"] == want[(r["experiment"], r["condition"], r["factor"],
                                     r["method"])]


def test_perturb_wind_is_synth_flights_wind_error():
    sc = Scenario(seed=2, source=SourceCfg(12.0, 8.0, 300.0),
                  wind=WindSchedule(kind="variable", speed_mps=2.0),
                  plume=PlumeTruth(margin_m=5.0, spinup_s=20.0))
    box = ((0.0, 20.0), (0.0, 15.0))
    wps = lawnmower(*box, 2, 2)
    base, _ = synth_flight(sc, *box, wps, hover_s=3.0)
    err, _ = synth_flight(sc, *box, wps, hover_s=3.0, wind_error=(1.7, math.pi / 7))
    mine = ex.perturb_wind(base, 1.7, math.pi / 7)
    for col in ("t_s", "gas", "roll_rad", "wind_east_mps", "wind_north_mps"):
        np.testing.assert_allclose(getattr(mine, col), getattr(err, col), rtol=1e-12,
                                   atol=1e-12)


def test_failures_become_rows_not_exceptions(small_run):
    rows, _ = small_run
    meas, src, _ = ex.make_flight(SMALL, 0)
    r = ex.run_trial(SMALL, 1, "baseline", 1.0, 0, "nope", meas, src)
    assert math.isnan(r["error_m"]) and "unknown method" in r["error"]


def test_threads_are_an_executor_too():
    spec = dataclasses.replace(SMALL, seeds=(0,), methods=("infotaxis",), experiments=(1,))
    with ThreadPoolExecutor(2) as pool:
        rows = ex.run(spec, None, executor=pool, log=lambda *_: None)
    assert len(rows) == 1 and math.isfinite(rows[0]["error_m"])


def test_dask_local_cluster_on_loopback(small_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    rows, _ = small_run
    spec = dataclasses.replace(SMALL, seeds=(0,), methods=("ogs-map", "kernel-dmv"),
                               sensitivity=(("wind_dir", math.pi / 6),))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        got = ex.run(spec, tmp_path, executor=client.get_executor(), log=lambda *_: None)
    want = {(r["experiment"], r["condition"], r["factor"], r["method"]): r["error_m"]
            for r in rows if r["seed"] == 0}
    assert len(got) == len(ex.trial_plan(spec))
    for r in got:
        assert r["error_m"] == want[(r["experiment"], r["condition"], r["factor"],
                                     r["method"])]
    assert (tmp_path / "trials.csv").exists() and (tmp_path / "summary.md").exists()


def test_cli_over_a_dask_scheduler_address(monkeypatch, tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    monkeypatch.setattr(ex, "QUICK", dataclasses.replace(SMALL, sensitivity=()))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        rc = ex.main(["offline", "--quick", "--out", str(tmp_path), "--seeds", "1",
                      "--methods", "ogs-info", "--scheduler", cluster.scheduler_address])
    assert rc == 0
    assert "| 1 | ogs-info | baseline | 1 | 0 |" in (tmp_path / "summary.md").read_text()
    assert "| 4 | ogs-map | baseline | 1 | 0 |" in capsys.readouterr().out
    with open(tmp_path / "trials.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 2
