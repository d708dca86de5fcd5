"""Experiment 2 (sim_harness.exp_online): the small TEST spec through the same code path as
--quick/--full; every method answers for every trial with a full error curve, the files
agree, the truth recording is the truth, OGS localizes an on-plume start in constant wind,
a rerun through another executor gives the same errors, and the Dask path runs."""

from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np
import pytest

from sim_harness import exp_online as eo
from sim_harness.executors import SerialExecutor
from sim_harness.scenario import TruthEnvironment

SPEC = eo.TEST


@pytest.fixture(scope="module")
def test_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp2")
    rows = eo.run(SPEC, out, workers=1, log=lambda *_: None)
    return rows, out


def test_every_method_has_a_finite_curve_for_every_trial(test_run):
    rows, _ = test_run
    plan = eo.trial_plan(SPEC)
    assert [(r["seed"], r["wind"], r["start"], r["method"]) for r in rows] == plan
    assert {r["method"] for r in rows} == set(SPEC.methods)
    for r in rows:
        assert r["error"] == "", r
        curve = [float(x) for x in r["errors_m"].split(";")]
        assert len(curve) == SPEC.readings == r["n_readings"]
        assert np.isfinite(curve).all() and curve[-1] == pytest.approx(r["final_error_m"],
                                                                       abs=0.006)
        assert math.hypot(r["est_east_m"] - r["src_east_m"], r["est_north_m"]
                          - r["src_north_m"]) == pytest.approx(r["final_error_m"])
        assert r["success"] == (r["final_error_m"] < eo.SUCCESS_M)
        # converged iff success; the metres are those flown before that reading
        assert math.isfinite(r["readings_to_converge"]) == r["success"]
        assert np.isfinite([r["update_s_mean"], r["flown_m"], r["mission_s"]]).all()
        assert r["start_class"] == ("on" if eo.START_OFFSETS[r["start"]][0] else "off")
        xy = np.array([[float(v) for v in p.split(":")] for p in r["path"].split(";")])
        assert len(xy) == SPEC.readings
        assert (xy >= -1e-6).all() and (xy <= 50.0 + 1e-6).all()  # inside the fence/site
        legs = np.hypot(*np.diff(xy, axis=0).T)
        assert (legs <= SPEC.max_leg_m + 0.1).all()
        # every hover lasts at least hover_s: the mission takes legs/speed + readings*hover
        assert r["mission_s"] >= SPEC.readings * SPEC.hover_s + legs.sum() / SPEC.speed_mps


def test_csv_summary_and_plots_are_written(test_run):
    rows, out = test_run
    with open(out / "trials.csv", newline="") as fh:
        back = list(csv.DictReader(fh))
    assert len(back) == len(rows) and tuple(back[0]) == eo.FIELDS
    for r, b in zip(rows, back, strict=True):
        assert float(b["final_error_m"]) == pytest.approx(r["final_error_m"])
        assert b["errors_m"] == r["errors_m"] and b["method"] == r["method"]
    summary = (out / "summary.md").read_text()
    for sec in ("## All starts", "## On-plume starts", "## Off-plume starts"):
        assert sec in summary
    for wind in SPEC.winds:
        for m in SPEC.methods:
            med = np.median([float(b["final_error_m"]) for b in back
                             if (b["wind"], b["method"]) == (wind, m)])
            line = next(ln for ln in summary.splitlines() if ln.startswith(f"| {wind} | {m} |"))
            cells = [c.strip() for c in line.strip("|").split("|")]
            assert cells[2] == str(len(SPEC.starts)) and cells[3] == "0"
            assert float(cells[4]) == pytest.approx(med, abs=0.051)
    for name in ["convergence.png"] + [f"trajectory_{w}.png" for w in SPEC.winds]:
        p = out / name
        assert p.exists() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_truth_recording_is_the_truth_environment():
    sc = eo.scenario(SPEC, 3, "variable")
    env = TruthEnvironment(sc, SPEC.east_range, SPEC.north_range)
    rec = eo.TruthFrames(sc, SPEC.east_range, SPEC.north_range)
    rng = np.random.default_rng(0)
    for t in (0, 7, 31, 64):
        pts = np.vstack([rng.uniform(0.0, 50.0, (6, 2)), [[0.0, 0.0], [50.0, 50.0],
                                                          [sc.source.east_m,
                                                           sc.source.north_m]]])
        want = env.concentration(float(t), pts[:, 0], pts[:, 1])
        got = np.array([rec.concentration(t, e, n) for e, n in pts])
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6 * want.max())
        assert rec.env.wind(float(t)) == env.wind(float(t))


def test_starts_on_and_off_the_plume():
    src = eo.hidden_source(eo.FULL, 1)
    assert sum(on for on, _, _ in eo.START_OFFSETS.values()) == 4 == len(eo.START_OFFSETS) - 4
    for name, (on, along, _) in eo.START_OFFSETS.items():
        e, n = eo.start_position(eo.FULL, src, name)
        assert 2.0 <= e <= 78.0 and 2.0 <= n <= 78.0
        if along:  # the mean wind blows toward the west: downwind = west of the source
            assert (e < src[0]) == on and (e - src[0]) == pytest.approx(-along)


def test_converged_at():
    assert eo.converged_at(np.array([9.0, 4.0, 6.0, 3.0, 2.0])) == 4
    assert eo.converged_at(np.array([1.0, 2.0])) == 1
    assert eo.converged_at(np.array([1.0, 7.0])) is None
    assert eo.converged_at(np.array([9.0, np.nan, 1.0])) == 3
    assert eo.converged_at(np.array([])) is None


def test_ogs_localizes_an_on_plume_start_in_constant_wind(test_run):
    """Could fail for a real reason: a plume flowing past the start and a model of it."""
    rows, _ = test_run
    ogs = [r for r in rows if r["method"].startswith("ogs") and r["wind"] == "constant"
           and r["start_class"] == "on"]
    assert ogs and all(r["final_error_m"] < 12.0 for r in ogs), [
        (r["method"], r["final_error_m"]) for r in ogs]


def test_rerun_gives_the_same_errors_through_another_executor(test_run):
    rows, _ = test_run
    spec = dataclasses.replace(SPEC, winds=("variable",), starts=("up20",),
                               methods=("ogs-info", "gp"))
    eo.truth_frames.cache_clear()
    again = eo.run(spec, None, executor=SerialExecutor(), log=lambda *_: None)
    want = {(r["wind"], r["start"], r["method"]): r["errors_m"] for r in rows}
    assert len(again) == 2
    for r in again:
        assert r["errors_m"] == want[(r["wind"], r["start"], r["method"])]


def test_cli_over_a_dask_scheduler_address(test_run, tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    rows, _ = test_run
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster:
        rc = eo.main(["--quick", "--out", str(tmp_path), "--winds", "constant",
                      "--starts", "down15", "--methods", "ogs-map,infotaxis",
                      "--scheduler", cluster.scheduler_address], quick=SPEC)
    assert rc == 0
    assert "| constant | ogs-map | 1 | 0 |" in capsys.readouterr().out
    with open(tmp_path / "trials.csv", newline="") as fh:
        back = list(csv.DictReader(fh))
    want = {(r["wind"], r["start"], r["method"]): r["errors_m"] for r in rows}
    assert [b["errors_m"] for b in back] == [want[("constant", "down15", m)]
                                             for m in ("ogs-map", "infotaxis")]
