"""The offline experiments (sim_harness.experiments): a small configuration through the same
code path as --quick/--full; every method answers for every trial (experiments 1, 3, 4, 5),
the files agree, a rerun gives the same errors, shared trials are fitted once, the plots are
written, and the Dask executor path runs on a loopback LocalCluster."""

from __future__ import annotations

import csv
import dataclasses
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from sim_harness import experiments as ex
from sim_harness.executors import SerialExecutor
from sim_harness.methods import NAMES
from sim_harness.scenario import PLUME_KINDS, PlumeTruth, Scenario, SourceCfg, WindSchedule
from sim_harness.synth import lawnmower, synth_flight

SMALL = dataclasses.replace(
    ex.QUICK, seeds=(0, 1), methods=NAMES, east_range=(0.0, 30.0), north_range=(0.0, 20.0),
    n_east=3, n_north=2, hover_s=6.0, edge_m=5.0,
    plume=PlumeTruth(margin_m=10.0, spinup_s=60.0), bo_budget=4, bo_n_init=3,
    sensitivity=(("wind_speed", 2.0), ("wind_dir", math.pi / 6), ("diffusivity", 0.5)),
    experiments=(1, 4))
# experiments 3, 4 (the other kinds) and 5 on the same tiny flights: every BO variant
SMALL_NEW = dataclasses.replace(
    SMALL, experiments=(3, 4, 5), exp3_cells=(2.0, 1.0), exp3_bo=ex.BO_NAMES, exp3_budget=5,
    sensitivity=(("release", 2.0), ("release_bound", 0.5), ("grid", 2.0), ("grid", 4.0)))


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
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster, \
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


def test_cli_over_a_dask_scheduler_address(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster:
        rc = ex.main(["offline", "--quick", "--out", str(tmp_path), "--seeds", "1",
                      "--methods", "ogs-info", "--scheduler", cluster.scheduler_address],
                     quick=dataclasses.replace(SMALL, sensitivity=()))
    assert rc == 0
    assert "| 1 | ogs-info | baseline | 1 | 0 |" in (tmp_path / "summary.md").read_text()
    assert "| 4 | ogs-map | baseline | 1 | 0 |" in capsys.readouterr().out
    with open(tmp_path / "trials.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 2


@pytest.fixture(scope="module")
def new_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp345")
    rows = ex.run(SMALL_NEW, out, workers=2, log=lambda *_: None)
    return rows, out


def test_experiments_3_4_5_answer_for_every_trial(new_run):
    rows, _ = new_run
    plan = ex.trial_plan(SMALL_NEW)
    assert len(rows) == len(plan) * len(SMALL_NEW.seeds)
    for r in rows:
        assert r["error"] == "", r
        assert np.isfinite([r["est_east_m"], r["est_north_m"], r["error_m"], r["fit_s"]]).all()
    for s in SMALL_NEW.seeds:  # every (method, cell) of experiment 3, every (method, truth) of 5
        got3 = {(r["method"], r["factor"]) for r in rows if r["experiment"] == 3
                and r["seed"] == s}
        assert got3 == {(m, c) for c in (2.0, 1.0) for m in ("ogs-map", *ex.BO_NAMES)}
        got5 = {(r["method"], r["condition"]) for r in rows if r["experiment"] == 5
                and r["seed"] == s}
        assert got5 == {(m, t) for t in PLUME_KINDS for m in NAMES}
        assert {r["truth"] for r in rows if r["experiment"] == 5 and r["seed"] == s} == set(
            PLUME_KINDS)


def test_experiment_3_states_samples_and_simulations(new_run):
    rows, out = new_run
    for r in (r for r in rows if r["experiment"] == 3):
        cell = r["factor"]
        assert r["cell_m"] == cell
        if r["method"] == "ogs-map":  # the whole candidate grid from one simulation
            assert r["n_locations"] == round(30 / cell) * round(20 / cell)
            assert r["n_simulations"] == 1
        else:  # one simulation per evaluated location
            assert r["n_locations"] == r["n_simulations"] == SMALL_NEW.exp3_budget
    text = (out / "summary.md").read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("| 3 | bo-ei | 1 |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[3:5] == ["5", "5"] and cells[-1].endswith("x")
    assert "| 3 | ogs-map | 2 | 150 | 1 |" in text and "| 3 | ogs-map | 1 | 600 | 1 |" in text


def test_summary_has_a_section_per_experiment_and_the_plots(new_run, small_run):
    for (_, out), exps in ((new_run, (3, 4, 5)), (small_run, (1, 4))):
        text = (out / "summary.md").read_text()
        heads = [ln for ln in text.splitlines() if ln.startswith("## Experiment ")]
        assert [int(h.split()[2].rstrip(":")) for h in heads] == list(exps)
        png = (out / "sensitivity.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert (new_run[1] / "bo_vs_ogs.png").exists()
    assert not (small_run[1] / "bo_vs_ogs.png").exists()


def test_shared_trials_are_fitted_once(new_run):
    rows, _ = new_run
    key = ("seed", "method", "est_east_m", "est_north_m", "fit_s")
    # experiment 4's cell-2 m grid trial is its baseline; experiment 3's OGS at 2 m likewise
    for s in SMALL_NEW.seeds:
        base = next(r for r in rows if (r["experiment"], r["condition"], r["seed"])
                    == (4, "baseline", s))
        for r in rows:
            if r["seed"] == s and r["method"] == "ogs-map" and (
                    (r["experiment"], r["condition"], r["factor"]) in
                    ((4, "grid", 2.0), (3, "cell", 2.0))):
                assert [r[k] for k in key] == [base[k] for k in key]


def test_sensitivity_release_and_bound(new_run):
    rows, _ = new_run
    r4 = {(r["condition"], r["seed"]): r for r in rows if r["experiment"] == 4}
    for s in SMALL_NEW.seeds:
        assert r4[("release", s)]["release_true"] == 2 * SMALL_NEW.release_rate
        assert r4[("release_bound", s)]["release_true"] == SMALL_NEW.release_rate
        # a bound at half the truth caps OGS's release estimate (the posterior median of the
        # fitted scale) at that bound
        assert r4[("release_bound", s)]["release_est"] <= 0.5 * SMALL_NEW.release_rate + 1e-6
    # the x2 flight: same seed, same turbulence and noise draws, twice the gas. Readings are
    # ambient + f c (1 + 0.1 n1) + 2 n2 with the truth c linear in the release, so
    # x2 - 2 x1 = -2 n2: the floor noise only (observed std 1.88 ppm; excess std 7.1 ppm)
    m1, _, _ = ex.make_flight(SMALL_NEW, 0)
    m2, _, _ = ex.make_flight(SMALL_NEW, 0, release_factor=2.0)
    x1, x2 = m1.gas - 420.0, m2.gas - 420.0
    assert x1.max() > 20.0 and x1.std() > 5.0
    assert 1.5 < np.std(x2 - 2 * x1) < 2.5 and abs(np.mean(x2 - 2 * x1)) < 1.0


def test_setup_of_each_condition():
    s = ex.QUICK
    assert ex.setup_for(s, 1, "baseline", 1.0) == ex.setup_for(s, 5, "turbulent", 1.0)
    assert ex.setup_for(s, 3, "cell", 0.5).cell_m == 0.5
    assert ex.setup_for(s, 3, "cell", 0.5, "bo-ei").bo_budget == s.exp3_budget
    assert ex.setup_for(s, 4, "grid", 4.0).cell_m == 4.0
    assert ex.setup_for(s, 4, "release", 2.0).flight == ("turbulent", 2.0)
    assert ex.setup_for(s, 5, "filament", 1.0).flight == ("filament", 1.0)
    with pytest.raises(ValueError):
        ex.setup_for(s, 4, "humidity", 2.0)
    assert ex.FULL.methods == NAMES and set(ex.BO_NAMES) <= set(ex.FULL.methods)
    assert {k for k, _ in ex.FULL.sensitivity} == set(ex.SENSITIVITY_KINDS)
    cfg = ex.model_config(s, 2.0, cell_m=4.0, max_release_rate=250.0)
    assert (cfg.model.cell_m, cfg.model.candidate_spacing_m) == (4.0, 4.0)
    assert cfg.model.max_release_rate == 250.0
