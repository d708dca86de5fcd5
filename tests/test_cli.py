"""Tests for the `agent` command line, in process through `agent.cli.main` and once as a
subprocess (exit code and stderr of a bad input).

The localize tests recover a hidden source: a turbulent truth plume (sim_harness) is read
along a 4x4 lawnmower over a 40 m x 40 m site, the readings are written to CSV with the
standard library `csv` module only (as a file from outside the project would be), and the
CLI must find the source from that file.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import math
import os
import re
import subprocess
import sys
import typing
from pathlib import Path

import numpy as np
import pytest
import yaml

from agent.cli import main
from agent.io.config import Config, config_from_dict
from agent.science.wind import WindCalibration
from sim_harness.scenario import PlumeTruth, Scenario, SourceCfg, WindSchedule
from sim_harness.synth import lawnmower, synth_flight
from tests.helpers import calibration_hovers

REPO = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

ORIGIN_LAT, ORIGIN_LON = 47.3977, 8.5456
SITE = (0.0, 40.0)
SOURCE = (17.0, 13.0)  # hidden truth, local metres
RELEASE = 1000.0  # sensor units * m^2/s
# Bound on the localization error, m. The 4x4 pattern puts waypoints 10 m apart and a 2-D
# plume in steady wind constrains the source's along-wind range only weakly: over seeds
# 3..8 of this scenario the error was 0.7 m for five seeds and 7.9 m (along the wind line)
# for one. 10 m covers that spread while still excluding most of the 40 m x 40 m site.
BOUND_M = 10.0
EARTH_R = 6_378_137.0


def _to_latlon(east, north):
    """Equirectangular local -> WGS84 about the origin (written out here, not imported)."""
    lat = ORIGIN_LAT + np.degrees(np.asarray(north) / EARTH_R)
    lon = ORIGIN_LON + np.degrees(np.asarray(east) / (EARTH_R * math.cos(math.radians(
        ORIGIN_LAT))))
    return lat, lon


def _write_csv(path: Path, header: list[str], rows) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in rows:
            w.writerow(row)
    return path


CONFIG = {
    "site": {"origin": {"lat": ORIGIN_LAT, "lon": ORIGIN_LON}, "east_m": list(SITE),
             "north_m": list(SITE)},
    "model": {"cell_m": 1.0},
    "flight": {"start_waypoints": [[5.0, 5.0], [35.0, 5.0]], "hover_s": 10.0},
}


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """The synthetic flight, its config file and three CSV renderings of it."""
    d = tmp_path_factory.mktemp("flight")
    sc = Scenario(seed=3, source=SourceCfg(east_m=SOURCE[0], north_m=SOURCE[1],
                                           release_rate=RELEASE),
                  wind=WindSchedule(kind="constant", speed_mps=2.0, toward_deg=60.0),
                  plume=PlumeTruth(margin_m=15.0, spinup_s=60.0))
    wps = lawnmower(SITE, SITE, 4, 4)
    meas, _ = synth_flight(sc, SITE, SITE, wps, hover_s=10.0)
    assert meas.gas.max() - np.median(meas.gas) > 20  # the plume is detected
    cfg_path = d / "site.yaml"
    cfg_path.write_text(yaml.safe_dump(CONFIG))
    n = len(meas)
    battery = np.linspace(1.0, 0.8, n)
    # columns in a foreign order, upper-case names and an extra column
    local = _write_csv(
        d / "local.csv", ["GAS", "t_s", "north_m", "east_m", "wind_north_mps", "wind_east_mps",
                          "battery"],
        ([f"{meas.gas[i]:.4f}", f"{meas.t_s[i]:.3f}", f"{meas.north_m[i]:.3f}",
          f"{meas.east_m[i]:.3f}", f"{meas.wind_north_mps[i]:.4f}",
          f"{meas.wind_east_mps[i]:.4f}", f"{battery[i]:.3f}"] for i in range(n)))
    lat, lon = _to_latlon(meas.east_m, meas.north_m)
    latlon = _write_csv(
        d / "latlon.csv", ["t_s", "lat", "lon", "gas", "wind_east_mps", "wind_north_mps"],
        ([f"{meas.t_s[i]:.3f}", f"{lat[i]:.9f}", f"{lon[i]:.9f}", f"{meas.gas[i]:.4f}",
          f"{meas.wind_east_mps[i]:.4f}", f"{meas.wind_north_mps[i]:.4f}"] for i in range(n)))
    attitude = _write_csv(
        d / "attitude.csv", ["t_s", "east_m", "north_m", "gas", "roll_rad", "pitch_rad",
                             "yaw_rad"],
        ([f"{meas.t_s[i]:.3f}", f"{meas.east_m[i]:.3f}", f"{meas.north_m[i]:.3f}",
          f"{meas.gas[i]:.4f}", f"{meas.roll_rad[i]:.6f}", f"{meas.pitch_rad[i]:.6f}",
          f"{meas.yaw_rad[i]:.6f}"] for i in range(n)))
    return {"dir": d, "meas": meas, "config": cfg_path, "local": local, "latlon": latlon,
            "attitude": attitude}


def _localize(flight, csv_path: Path, out: Path, capsys) -> tuple[int, str, str]:
    rc = main(["localize", "--config", str(flight["config"]), "--measurements", str(csv_path),
               "--out", str(out)])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


@pytest.fixture(scope="module")
def local_run(flight, tmp_path_factory):
    """One localize run on the east/north CSV: (exit code, output dir, stdout)."""
    out = tmp_path_factory.mktemp("local_out")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["localize", "--config", str(flight["config"]), "--measurements",
                   str(flight["local"]), "--out", str(out)])
    return rc, out, buf.getvalue()


def _estimate(out: Path) -> tuple[float, float]:
    s = json.loads((out / "result.json").read_text())["source"]
    return s["east_m"], s["north_m"]


# --- localize ---------------------------------------------------------------------------


def test_localize_recovers_hidden_source(flight, local_run) -> None:
    rc, out, _ = local_run
    assert rc == 0
    r = json.loads((out / "result.json").read_text())
    s = r["source"]
    err = math.hypot(s["east_m"] - SOURCE[0], s["north_m"] - SOURCE[1])
    assert err <= BOUND_M, (s, err)
    # WGS84 of the estimate agrees with the local frame about the configured origin
    lat, lon = _to_latlon(s["east_m"], s["north_m"])
    assert s["lat"] == pytest.approx(float(lat), abs=1e-8)
    assert s["lon"] == pytest.approx(float(lon), abs=1e-8)
    a = r["credible_area_m2"]
    assert 0 < a["50"] <= a["95"] <= 40.0 * 40.0
    # a 2-D uniform-wind model of a turbulent 3-D-ish truth: the rate within a factor of 2
    assert RELEASE / 2 <= r["release_rate"] <= RELEASE * 2
    assert r["n_readings"] == len(flight["meas"])


def test_localize_writes_png_map(local_run) -> None:
    _, out, _ = local_run
    assert (out / "map.png").read_bytes()[:8] == PNG_MAGIC


def test_localize_summary_prints_estimate(flight, local_run) -> None:
    rc, out, stdout = local_run
    assert rc == 0
    r = json.loads((out / "result.json").read_text())
    s = r["source"]
    assert f"east {s['east_m']:.1f} m, north {s['north_m']:.1f} m" in stdout
    assert f"lat {s['lat']:.6f}, lon {s['lon']:.6f}" in stdout
    n = len(flight["meas"])
    assert f"rows read {n}, used {n}, skipped 0" in stdout
    assert f"{r['credible_area_m2']['95']:.0f} m^2" in stdout


def test_latlon_columns_give_same_estimate(flight, local_run, tmp_path, capsys) -> None:
    rc, _, _ = _localize(flight, flight["latlon"], tmp_path / "o", capsys)
    assert rc == 0
    e, n = _estimate(tmp_path / "o")
    e0, n0 = _estimate(local_run[1])
    assert math.hypot(e - e0, n - n0) <= 0.5


def test_attitude_columns_give_estimate(flight, local_run, tmp_path, capsys) -> None:
    """Wind from attitude (0.3 deg noise; made by the harness's airframe drag balance,
    read with the agent's default tilt law, a different function) instead of wind columns:
    the same BOUND_M about the truth, and within 3 m of the wind-column estimate."""
    rc, _, _ = _localize(flight, flight["attitude"], tmp_path / "o", capsys)
    assert rc == 0
    e, n = _estimate(tmp_path / "o")
    assert math.hypot(e - SOURCE[0], n - SOURCE[1]) <= BOUND_M
    e0, n0 = _estimate(local_run[1])
    assert math.hypot(e - e0, n - n0) <= 3.0


def test_few_nan_readings_skipped_and_reported(flight, tmp_path, capsys) -> None:
    rows = list(csv.reader(open(flight["local"], newline="")))
    header, data = rows[0], rows[1:]
    gas = header.index("GAS")
    nan_lines = [10, 50, 120, 200, 301]  # file line numbers (header is line 1)
    for ln in nan_lines:
        data[ln - 2][gas] = "nan" if ln % 2 else ""
    p = _write_csv(tmp_path / "some_nan.csv", header, data)
    rc, stdout, _ = _localize(flight, p, tmp_path / "o", capsys)
    assert rc == 0
    n = len(flight["meas"])
    assert f"rows read {n}, used {n - 5}, skipped 5" in stdout
    for ln in nan_lines:
        assert f"skipped line {ln}:" in stdout
    assert json.loads((tmp_path / "o" / "result.json").read_text())["n_readings"] == n - 5


# --- bad input -------------------------------------------------------------------------


@pytest.fixture()
def small_rows(flight):
    """Header and the first 30 data rows of the canonical CSV, as strings."""
    m = flight["meas"]
    header = ["t_s", "east_m", "north_m", "gas", "wind_east_mps", "wind_north_mps"]
    rows = [[f"{m.t_s[i]:.3f}", f"{m.east_m[i]:.3f}", f"{m.north_m[i]:.3f}", f"{m.gas[i]:.4f}",
             f"{m.wind_east_mps[i]:.4f}", f"{m.wind_north_mps[i]:.4f}"] for i in range(30)]
    return header, rows


def _bad_run(flight, path: Path, tmp_path: Path, capsys) -> str:
    out = tmp_path / "out"
    rc, stdout, stderr = _localize(flight, path, out, capsys)
    assert rc == 2
    assert not (out / "result.json").exists()
    assert stderr.startswith("error: ") and "Traceback" not in stderr
    assert len(stderr.strip().splitlines()) == 1
    return stderr


def test_missing_column_exit_2(flight, small_rows, tmp_path, capsys) -> None:
    header, rows = small_rows
    p = _write_csv(tmp_path / "nogas.csv", [h for h in header if h != "gas"],
                   [r[:3] + r[4:] for r in rows])
    err = _bad_run(flight, p, tmp_path, capsys)
    assert f"{p}:1: column gas:" in err and "missing" in err


def test_non_numeric_cell_exit_2(flight, small_rows, tmp_path, capsys) -> None:
    header, rows = small_rows
    rows[6][header.index("north_m")] = "12,5m"
    p = _write_csv(tmp_path / "text.csv", header, rows)
    err = _bad_run(flight, p, tmp_path, capsys)
    assert f"{p}:8: column north_m:" in err and "'12,5m'" in err


def test_time_backwards_exit_2(flight, small_rows, tmp_path, capsys) -> None:
    header, rows = small_rows
    rows[12][0], rows[13][0] = rows[13][0], rows[12][0]
    p = _write_csv(tmp_path / "backwards.csv", header, rows)
    err = _bad_run(flight, p, tmp_path, capsys)
    assert f"{p}:15: column t_s:" in err and "backwards" in err


def test_empty_file_exit_2(flight, tmp_path, capsys) -> None:
    p = tmp_path / "empty.csv"
    p.write_text("")
    err = _bad_run(flight, p, tmp_path, capsys)
    assert f"{p}:" in err and "empty" in err


def test_point_outside_site_exit_2(flight, small_rows, tmp_path, capsys) -> None:
    header, rows = small_rows
    rows[20][header.index("east_m")] = "55.0"  # site is [0, 40], 1 m tolerance
    p = _write_csv(tmp_path / "outside.csv", header, rows)
    err = _bad_run(flight, p, tmp_path, capsys)
    assert f"{p}:22: column east_m:" in err and "outside the site" in err


def test_too_many_nan_exit_2(flight, small_rows, tmp_path, capsys) -> None:
    header, rows = small_rows
    for r in rows[::3]:  # 10 of 30 rows
        r[header.index("gas")] = "nan"
    p = _write_csv(tmp_path / "many_nan.csv", header, rows)
    err = _bad_run(flight, p, tmp_path, capsys)
    assert str(p) in err and "10 of 30" in err and "skipped" in err


def test_bad_config_exit_2(flight, tmp_path, capsys) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**CONFIG, "model": {"cell_m": -1.0}}))
    rc = main(["localize", "--config", str(bad), "--measurements", str(flight["local"]),
               "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert str(bad) in err and "model.cell_m" in err and "-1.0" in err
    assert not (tmp_path / "out").exists()


def test_bad_input_subprocess_exit_code_and_stderr(small_rows, flight, tmp_path) -> None:
    header, rows = small_rows
    rows[3][0] = "soon"
    p = _write_csv(tmp_path / "bad.csv", header, rows)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-m", "agent.cli", "localize", "--config", str(flight["config"]),
         "--measurements", str(p), "--out", str(tmp_path / "out")],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.startswith(f"error: {p}:5: column t_s: not a number: 'soon'")
    assert "Traceback" not in proc.stderr


# --- plan ----------------------------------------------------------------------------------

PLAN_WPS = [[5.0, 5.0], [35.0, 9.0], [12.0, 30.0], [-4.0, 44.0]]


def _plan_config(tmp_path: Path, wps) -> Path:
    p = tmp_path / "plan.yaml"
    p.write_text(yaml.safe_dump({**CONFIG, "flight": {"start_waypoints": wps}}))
    return p


def test_plan_prints_waypoints_with_leg_lengths(tmp_path, capsys) -> None:
    rc = main(["plan", "--config", str(_plan_config(tmp_path, PLAN_WPS))])
    out = capsys.readouterr().out
    assert rc == 0
    pat = re.compile(r"^\s*(\d+)\s+(-?\d+\.\d)\s+(-?\d+\.\d)\s+(\d+\.\d)\s+ok$")
    got = [tuple(map(float, m.groups())) for m in map(pat.match, out.splitlines()) if m]
    assert len(got) == len(PLAN_WPS)
    prev = None
    total = 0.0
    for i, (row, (e, n)) in enumerate(zip(got, PLAN_WPS, strict=True)):
        leg = 0.0 if prev is None else math.hypot(e - prev[0], n - prev[1])
        total += leg
        assert row[0] == i + 1
        assert row[1:3] == pytest.approx((e, n), abs=0.05)
        assert row[3] == pytest.approx(leg, abs=0.05)
        prev = (e, n)
    assert f"start pattern: {total:.0f} m" in out
    from agent.flight import plan_time  # the time printed is the measured-overheads model

    legs = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(PLAN_WPS, PLAN_WPS[1:],
                                                               strict=False)]
    f = config_from_dict({**CONFIG, "flight": {"start_waypoints": PLAN_WPS}}).flight
    t = plan_time.pattern_s(legs, f.speed_mps, f.hover_s, len(PLAN_WPS))
    assert f"start pattern: {total:.0f} m, ~{t:.0f} s" in out


def test_plan_refuses_waypoint_outside_fence(tmp_path, capsys) -> None:
    cfg = _plan_config(tmp_path, [[5.0, 5.0], [70.0, 5.0]])  # fence east is [-10, 50]
    rc = main(["plan", "--config", str(cfg)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "flight.start_waypoints[1]" in err and "outside the geofence" in err
    assert "(70.0, 5.0)" in err


def test_plan_plot_writes_png(tmp_path, capsys) -> None:
    png = tmp_path / "plan.png"
    rc = main(["plan", "--config", str(_plan_config(tmp_path, PLAN_WPS)), "--plot", str(png)])
    assert rc == 0
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert f"wrote {png}" in capsys.readouterr().out


# --- calibrate-wind ----------------------------------------------------------------------


def _hover_csv(path: Path, true: WindCalibration, n_windy: int, n_calm: int, seed: int):
    r, p, yaw, we, wn = calibration_hovers(true, n_windy, n_calm, seed)
    return _write_csv(path, ["roll_rad", "pitch_rad", "yaw_rad", "wind_east_mps",
                             "wind_north_mps"],
                      ([repr(float(x)) for x in row] for row in zip(r, p, yaw, we, wn,
                                                                    strict=True)))


def test_calibrate_wind_recovers_known_law(tmp_path, capsys) -> None:
    true = WindCalibration(k=11.0, p=0.9, roll_bias_rad=math.radians(0.6),
                           pitch_bias_rad=math.radians(-0.35))
    p = _hover_csv(tmp_path / "hovers.csv", true, 16, 3, seed=9)
    rc = main(["calibrate-wind", "--hovers", str(p)])
    assert rc == 0
    w = yaml.safe_load(capsys.readouterr().out)["wind"]
    assert w["k"] == pytest.approx(11.0, abs=0.01)  # printed to 4 significant digits
    assert w["p"] == pytest.approx(0.9, abs=0.001)
    assert w["roll_bias_deg"] == pytest.approx(0.6, abs=0.001)
    assert w["pitch_bias_deg"] == pytest.approx(-0.35, abs=0.001)
    # the printed block is a valid config section
    assert config_from_dict({"wind": w}).wind.k == w["k"]


def test_calibrate_wind_bad_input_exit_2(tmp_path, capsys) -> None:
    assert main(["calibrate-wind", "--hovers", str(tmp_path / "none.csv")]) == 2
    assert "none.csv" in capsys.readouterr().err
    p = _write_csv(tmp_path / "short.csv", ["roll_rad", "pitch_rad", "yaw_rad"],
                   [["0", "0", "0"], ["0.1", "0", "0"]])
    assert main(["calibrate-wind", "--hovers", str(p)]) == 2
    assert "wind_east_mps" in capsys.readouterr().err
    true = WindCalibration()
    p = _hover_csv(tmp_path / "calm.csv", true, 1, 3, seed=1)  # one windy hover only
    assert main(["calibrate-wind", "--hovers", str(p)]) == 2
    assert "two hovers" in capsys.readouterr().err


# --- config --------------------------------------------------------------------------------


def _leaf_keys(cls=Config, prefix: str = "") -> list[str]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out.extend(_leaf_keys(hints[f.name], f"{prefix}{f.name}."))
        else:
            out.append(prefix + f.name)
    return out


def test_config_prints_a_commented_yaml_that_is_a_valid_config(tmp_path, capsys) -> None:
    """`agent config --all > site.yaml` starts a config: every leaf key once, each with a
    comment, and loading the file back gives exactly the defaults."""
    from agent.io.config import load_config

    assert main(["config", "--all"]) == 0
    text = capsys.readouterr().out
    site = tmp_path / "site.yaml"
    site.write_text(text)
    assert load_config(site) == Config()
    data = yaml.safe_load(text)

    def leaves(d: dict, prefix: str = "") -> list[str]:
        return [k for key, v in d.items() for k in (
            leaves(v, f"{prefix}{key}.") if isinstance(v, dict) else [prefix + key])]

    assert sorted(leaves(data)) == sorted(_leaf_keys())
    value_lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith(
        "#")]
    assert all("  # " in ln for ln in value_lines)  # every key and section explained
    # an edited copy is read as edited (the comments do not swallow values)
    site.write_text(text.replace("altitude_m: 4.0", "altitude_m: 6.5"))
    assert load_config(site).flight.altitude_m == 6.5


def test_sim_harness_command_dispatches_to_each_tool(capsys):
    from sim_harness.cli import main as harness

    assert harness([]) == 2 and "experiments" in capsys.readouterr().err
    assert harness(["nonsense"]) == 2
    for cmd, word in (("experiments", "offline"), ("bench", "--out"), ("evaluate", "--rules")):
        with pytest.raises(SystemExit) as exc:
            harness([cmd, "--help"])
        assert exc.value.code == 0 and word in capsys.readouterr().out


def test_resume_of_an_ended_run_is_refused(tmp_path, capsys) -> None:
    """--resume on a mission that already ended: exit 2 before any connection, and the
    result it wrote is kept as it was."""
    from agent.io.flightlog import FlightLog

    run = tmp_path / "run"
    run.mkdir()
    log = FlightLog(run / "flight.jsonl")
    log.append("config", None, config=Config().to_dict())
    log.append("event", 30.0, kind="end", reason="converged", message="stable")
    log.append("result", 31.0, result={"end_reason": "converged", "source": {"east_m": 1.0}})
    log.close()
    kept = '{"end_reason": "converged", "source": {"east_m": 1.0}}'
    (run / "result.json").write_text(kept)
    rc = main(["fly", "--resume", str(run), "--url", "udpin://127.0.0.1:9"])
    assert rc == 2
    assert "already ended (end reason converged)" in capsys.readouterr().err
    assert (run / "result.json").read_text() == kept


@pytest.mark.parametrize("url,says", [("", "empty"), ("udp://127.0.0.1:14540", "udpin://"),
                                      ("mavlink://x", "unknown scheme"),
                                      ("udpin://127.0.0.1", "HOST:PORT"),
                                      ("tcpout://127.0.0.1:99999", "HOST:PORT")])
def test_agent_fly_refuses_a_malformed_url_before_connecting(tmp_path, capsys, url, says):
    site = tmp_path / "site.yaml"
    site.write_text(yaml.safe_dump({"site": {"origin": {"lat": 55.9, "lon": -3.2},
                                             "east_m": [0, 80], "north_m": [0, 45]}}))
    rc = main(["fly", "--config", str(site), "--url", url, "--run-dir", str(tmp_path / "r")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--url" in err and says in err
    assert not (tmp_path / "r").exists()


def test_an_intermittent_plume_is_reported_and_widens_the_regions(flight, local_run,
                                                                   tmp_path, capsys) -> None:
    """The same flight with each reading's excess seen only 30% of the time (x 1/0.3 when
    seen: the same mean): result.json says the plume was intermittent (intensity well over
    1, the smooth flight's under it), the summary says so, the leak is still detected, and
    the 95% region is wider than the smooth flight's."""
    meas = flight["meas"]
    rng = np.random.default_rng(9)
    base = float(np.median(meas.gas))
    seen = rng.random(len(meas)) < 0.3
    gas = base + (meas.gas - base) * seen / 0.3
    path = _write_csv(tmp_path / "spiky.csv", ["t_s", "east_m", "north_m", "gas",
                                               "wind_east_mps", "wind_north_mps"],
                      ([f"{meas.t_s[i]:.3f}", f"{meas.east_m[i]:.3f}",
                        f"{meas.north_m[i]:.3f}", f"{gas[i]:.4f}",
                        f"{meas.wind_east_mps[i]:.4f}", f"{meas.wind_north_mps[i]:.4f}"]
                       for i in range(len(meas))))
    rc, stdout, _ = _localize(flight, path, tmp_path / "o", capsys)
    assert rc == 0
    r = json.loads((tmp_path / "o" / "result.json").read_text())
    smooth = json.loads((local_run[1] / "result.json").read_text())
    assert not smooth["plume"]["intermittent"] and smooth["plume"]["fluctuation_intensity"] < 1
    assert r["plume"]["intermittent"] and r["plume"]["fluctuation_intensity"] > 1.3
    assert "plume           intermittent" in stdout
    assert r["detected"]
    assert r["credible_area_m2"]["95"] > smooth["credible_area_m2"]["95"]
