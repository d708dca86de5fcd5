"""The evaluation scoreboard: its figures from known trial rows, its input checks, and one
real (small) mission end to end through `sim-harness evaluate`."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import yaml

from sim_harness.evaluate import main, parse_seeds, score_rows


def _row(seed, err, conv, in95=True, n=100, detected=True, in50=False):
    return {"seed": seed, "rule": "info", "error_m": err, "converged": conv, "in95": in95,
            "in80": in95, "in50": in50, "n_readings": n, "detected": detected,
            "iterations": 5, "flight_s": 200.0}


def test_scores_follow_the_definitions():
    rows = [_row(0, 1.0, True, n=60, in50=True), _row(1, 4.9, True, n=80),
            _row(2, 7.0, True, False),
            _row(3, 30.0, False, False), _row(4, math.nan, False, False, detected=False),
            _row(5, 2.0, False, True, n=0)]
    s = score_rows(rows)["info"]
    assert s["trials"] == 6
    assert s["success_rate"] == pytest.approx(3 / 6)  # 1.0, 4.9, 2.0; no source = miss
    assert s["converged"] == 3 and s["false_convergences"] == 1
    assert s["false_convergence_rate"] == pytest.approx(1 / 3)  # of declared convergences
    assert s["coverage95"] == pytest.approx(2 / 5)  # trials with a posterior (n > 0)
    assert s["coverage50"] == pytest.approx(1 / 5) and s["coverage80"] == s["coverage95"]
    assert s["median_error_m"] == pytest.approx(4.9)  # over reported sources
    assert s["median_readings"] == pytest.approx(80)  # converged trials only
    assert s["detected"] == 5


def test_seed_lists_and_bad_input_exit_2(capsys):
    assert parse_seeds("0-3,9") == [0, 1, 2, 3, 9]
    with pytest.raises(ValueError, match="--seeds"):
        parse_seeds("a-b")
    for argv in (["--seeds", "x"], ["--truth", "smoke"], ["--rules", "greedy"],
                 ["--workers", "0"], ["--config", "/nonexistent.yaml"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--seeds 'x'" in err and "--truth" in err and "--rules" in err


@pytest.mark.timeout(300)
def test_one_small_mission_writes_the_scoreboard(tmp_path):
    cfg = {"site": {"east_m": [0, 30], "north_m": [0, 30]},
           "model": {"cell_m": 2.0, "candidate_spacing_m": 2.0},
           "flight": {"start_waypoints": [[10, 10], [20, 20]], "hover_s": 5.0,
                      "max_iterations": 2, "max_leg_m": 20.0},
           "fence": {"margin_m": 5.0}}
    path = tmp_path / "site.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "eval"
    assert main(["--seeds", "0", "--rules", "map", "--truth", "filament", "--workers", "1",
                 "--config", str(path), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    s = summary["map"]
    assert set(s) >= {"success_rate", "false_convergence_rate", "coverage95",
                      "median_error_m", "median_readings", "trials", "log_score_median",
                      "log_score_mean", "log_score_worst"}
    assert s["trials"] == 1 and 0.0 <= s["success_rate"] <= 1.0
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert len(rows) == 1 and rows[0]["truth"] == "filament"
    assert 10.0 <= float(rows[0]["src_east_m"]) <= 20.0
    assert int(rows[0]["n_readings"]) > 0 and rows[0]["end_reason"]
    assert s["log_score_worst"] == pytest.approx(float(rows[0]["log_score"]))  # one mission
    assert 0.0 <= float(rows[0]["p_leak"]) <= 1.0


def test_infotaxis_anchor_flies_the_same_mission(tmp_path):
    from sim_harness.evaluate import one_trial, source_for

    cfg = {"site": {"east_m": [0, 30], "north_m": [0, 30]},
           "model": {"cell_m": 2.0, "candidate_spacing_m": 2.0},
           "flight": {"start_waypoints": [[10, 10], [20, 20]], "hover_s": 5.0,
                      "max_iterations": 2, "max_leg_m": 20.0},
           "fence": {"margin_m": 5.0}}
    path = tmp_path / "site.yaml"
    path.write_text(yaml.safe_dump(cfg))
    r = one_trial(3, "infotaxis", str(path), str(tmp_path), truth="filament")
    assert (r["src_east_m"], r["src_north_m"]) == source_for(3, "filament", (0, 30), (0, 30))
    assert r["rule"] == "infotaxis" and r["iterations"] == 2 + 2
    assert r["n_readings"] == 4 * 5 * 2  # hovers x hover_s x 2 Hz
    assert r["p_leak"] == 1.0 and math.isfinite(r["log_score"])
    assert 0 <= r["est_east_m"] <= 30 and 0 <= r["est_north_m"] <= 30


def test_sources_differ_between_truths_and_repeat_per_seed():
    from sim_harness.evaluate import source_for

    a = source_for(5, "pompy", (0, 80), (0, 80))
    assert a == source_for(5, "pompy", (0, 80), (0, 80))
    assert a != source_for(5, "filament", (0, 80), (0, 80))
    pts = np.array([source_for(s, t, (0, 80), (0, 80)) for s in range(50)
                    for t in ("pompy", "filament")])
    assert pts.min() >= 10 and pts.max() <= 70 and len({tuple(p) for p in pts}) == 100
