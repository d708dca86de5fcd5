"""The settings grid search (sim_harness.exp_tuning): a tiny grid on two short flights
through a process pool gives a finite result for every setting and flight, the selection is
the argmin of its own table (and of an injected fake one), and best_settings.json loads
into kwargs that `methods.make` accepts."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from sim_harness import exp_tuning as tu
from sim_harness.experiments import QUICK as EXP_QUICK
from sim_harness.methods import make
from sim_harness.scenario import PlumeTruth

SHORT = dataclasses.replace(
    EXP_QUICK, east_range=(0.0, 30.0), north_range=(0.0, 20.0), n_east=3, n_north=2,
    hover_s=6.0, edge_m=5.0, plume=PlumeTruth(margin_m=10.0, spinup_s=60.0))
TINY = tu.TuningSpec(
    train_seeds=(100, 101), heldout_seeds=(0,), flight=SHORT, cell_m=2.0, chunk=3,
    grids={"kernel-dmv": {"kernel_size": (2.0, 5.0), "evaluation_radius": (3.0,)},
           "td-kernel-dmvw": {"kernel_size": (3.0,), "evaluation_radius": (10.0,),
                              "time_scale": (0.0, 1e-2), "wind_scale": (1.0,)},
           "gp": {"variance": (15.0,), "lengthscale_m": (4.0, 7.0)}})


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tuning")
    t0 = time.perf_counter()
    rows, best = tu.run(TINY, out, workers=1, log=lambda *_: None)
    return rows, best, out, time.perf_counter() - t0


def test_tiny_grid_finishes_with_a_finite_result_for_every_setting_and_flight(tiny_run):
    rows, best, out, wall = tiny_run
    assert wall < 60
    for m in TINY.methods:
        grid = tu.settings_grid(m, TINY.grids[m])
        assert tu.PAPER[m] in grid  # the paper's settings are always scored
        train = [r for r in rows if r["method"] == m and r["phase"] == "train"]
        assert len(train) == len(grid) * len(TINY.train_seeds)
        assert {(r["setting"], r["seed"]) for r in train} == {
            (tu.label(st), s) for st in grid for s in TINY.train_seeds}
        held = {r["setting"] for r in rows if r["method"] == m and r["phase"] == "heldout"}
        assert held == {tu.label(best[m]), tu.label(tu.PAPER[m])}
    for r in rows:
        assert r["error"] == "", r
        assert np.isfinite([r["error_m"], r["est_east_m"], r["fit_s"]]).all()
        assert r["error_m"] == pytest.approx(math.hypot(r["est_east_m"] - r["src_east_m"],
                                                        r["est_north_m"] - r["src_north_m"]))
    assert {p.name for p in out.iterdir()} == {"tuning.csv", "tuning.md", "best_settings.json"}
    md = (out / "tuning.md").read_text()
    assert all(m in md for m in TINY.methods) and "Held-out" in md


def test_the_run_selects_the_argmin_of_its_own_table(tiny_run):
    rows, best, _, _ = tiny_run
    for m in TINY.methods:
        tab = tu.table(rows, m, "train")
        meds = {lab: float(np.median(e)) for lab, (_, e) in tab.items()}
        assert meds[tu.label(best[m])] == min(meds.values())


def fake_rows(method: str, errors: dict[str, list[float]]) -> list[dict]:
    """Training rows with the given errors (m) per kernel size."""
    rows = []
    for k, errs in errors.items():
        st = {"kernel_size": float(k)}
        rows += [{"phase": "train", "method": method, "setting": tu.label(st),
                  "settings": json.dumps(st), "seed": i, "error_m": e}
                 for i, e in enumerate(errs)]
    return rows


def test_selection_is_the_argmin_of_an_injected_table():
    # medians 5, 3, 4 (the first and the minimum mean differ from the minimum median)
    rows = fake_rows("kernel-dmv", {"1": [5, 5, 5], "2": [1, 3, 30], "3": [4, 4, 4]})
    assert tu.select_best(rows, "kernel-dmv") == {"kernel_size": 2.0}
    # a failed fit (NaN) counts as infinite: [nan, 1, 1] has median 1 < 2, [nan, nan, 0] inf
    rows = fake_rows("gp", {"1": [math.nan, 1, 1], "2": [2, 2, 2], "3": [math.nan, math.nan, 0]})
    assert tu.select_best(rows, "gp") == {"kernel_size": 1.0}
    # equal medians: the lower p90 wins, then the first listed
    rows = fake_rows("gp", {"1": [1, 2, 9], "2": [1, 2, 3], "3": [1, 2, 3]})
    assert tu.select_best(rows, "gp") == {"kernel_size": 2.0}
    # other methods' and held-out rows are ignored
    rows += [dict(r, phase="heldout", error_m=0.0) for r in rows]
    rows += fake_rows("kernel-dmv", {"7": [0, 0, 0]})
    assert tu.select_best(rows, "gp") == {"kernel_size": 2.0}
    with pytest.raises(ValueError):
        tu.select_best(rows, "td-kernel-dmvw")


def test_best_settings_json_loads_into_kwargs_that_make_accepts(tiny_run):
    _, best, out, _ = tiny_run
    loaded = tu.load_best_settings(out / "best_settings.json")
    assert loaded == tu.load_best_settings(out) == best
    for name, kw in loaded.items():
        m = make(name, **kw)
        for k, v in kw.items():  # the settings reach the method
            attr = {"kernel_size": "sigma", "evaluation_radius": "radius",
                    "time_scale": "beta", "wind_scale": "gamma"}.get(k, k)
            assert getattr(m, attr) == v


def test_paper_settings_are_the_method_defaults():
    for name, kw in tu.PAPER.items():
        default, paper = make(name), make(name, **kw)
        assert {k: getattr(default, a) for k, a in _attrs(kw)} == {
            k: getattr(paper, a) for k, a in _attrs(kw)}


def _attrs(kw):
    names = {"kernel_size": "sigma", "evaluation_radius": "radius", "time_scale": "beta",
             "wind_scale": "gamma"}
    return [(k, names.get(k, k)) for k in kw]


def test_a_given_executor_gives_the_same_table(tiny_run):
    rows, best, _, _ = tiny_run
    with ThreadPoolExecutor(1) as ex:
        again, best2 = tu.run(TINY, executor=ex, log=lambda *_: None)
    assert best2 == best
    def errors(rs):
        return {(r["phase"], r["method"], r["setting"], r["seed"]): r["error_m"] for r in rs}

    assert errors(again) == errors(rows)
