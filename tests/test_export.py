"""Tests for agent/io/export.py and `agent export` / `agent plan --qgc`.

A synthetic flight over a hidden source in variable wind is written as the agent writes its
flight log (config, per-hover wind windows held over the window, readings with the wind of
their time), localized from that log, exported, and the exported readings.csv + site.yaml
localized again: the estimate must come back. The GeoJSON is checked against RFC 7946
(structure, [lon, lat] order, ring orientation, closed rings) and against the posterior it
came from (region areas and probability, the source point back in local metres).
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml

from agent.cli import main
from agent.io.config import config_from_dict
from agent.io.export import _signed_area, mask_polygons, qgc_plan
from agent.io.flightlog import FlightLog
from agent.io.geo import Origin
from agent.localize import hover_groups
from agent.science.ogs import credible_mask
from sim_harness.scenario import PlumeTruth, Scenario, SourceCfg, WindSchedule
from sim_harness.synth import lawnmower, synth_flight

ORIGIN = (47.3977, 8.5456)
SITE = (0.0, 40.0)
CONFIG = {"site": {"origin": {"lat": ORIGIN[0], "lon": ORIGIN[1]}, "east_m": list(SITE),
                   "north_m": list(SITE)},
          "model": {"cell_m": 1.0},
          "flight": {"start_waypoints": [[5.0, 5.0], [35.0, 5.0]], "hover_s": 10.0}}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A run directory as `agent fly` leaves it: flight.jsonl + result.json/posterior.npz."""
    d = tmp_path_factory.mktemp("run")
    sc = Scenario(seed=4, source=SourceCfg(east_m=23.0, north_m=17.0, release_rate=1000.0),
                  wind=WindSchedule(kind="variable", speed_mps=2.0, toward_deg=60.0,
                                    spread_deg=40.0, redraw_s=30.0),
                  plume=PlumeTruth(margin_m=15.0, spinup_s=60.0))
    meas, _ = synth_flight(sc, SITE, SITE, lawnmower(SITE, SITE, 4, 4), hover_s=10.0)
    cfg = config_from_dict(CONFIG)
    log = FlightLog(d / "flight.jsonl", fsync=False)
    log.append("config", None, config=cfg.to_dict())
    for g in hover_groups(meas):
        t0, t1 = float(meas.t_s[g[0]]), float(meas.t_s[g[-1]])
        we, wn = float(np.mean(meas.wind_east_mps[g])), float(np.mean(meas.wind_north_mps[g]))
        log.append("wind", t1, t_start_s=t0, t_end_s=t1, east_mps=we, north_mps=wn,
                   source="attitude", n_samples=len(g))
        for i in g:
            log.append("reading", float(meas.t_s[i]), east_m=float(meas.east_m[i]),
                       north_m=float(meas.north_m[i]), alt_m=4.0, gas=float(meas.gas[i]),
                       wind_east_mps=we, wind_north_mps=wn)
    log.close()
    assert main(["localize", "--measurements", str(d / "flight.jsonl"), "--out", str(d)]) == 0
    return d


@pytest.fixture(scope="module")
def exported(run_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export")
    assert main(["export", str(run_dir), "--out", str(out)]) == 0
    return out


def test_readings_csv_round_trips_to_the_same_estimate(run_dir, exported, tmp_path) -> None:
    again = tmp_path / "again"
    rc = main(["localize", "--config", str(exported / "site.yaml"), "--measurements",
               str(exported / "readings.csv"), "--out", str(again)])
    assert rc == 0
    a = json.loads((run_dir / "result.json").read_text())
    b = json.loads((again / "result.json").read_text())
    assert b["n_readings"] == a["n_readings"]
    # same readings, same wind at every reading: the same most probable cell; the wind between
    # hovers is interpolated from readings instead of held per window, hence the tolerances
    sa, sb = a["most_likely_if_leak"], b["most_likely_if_leak"]  # (`source` once detected)
    assert b["status"] == a["status"]
    assert math.hypot(sb["east_m"] - sa["east_m"], sb["north_m"] - sa["north_m"]) <= 1.0
    assert b["credible_area_m2"]["95"] == pytest.approx(a["credible_area_m2"]["95"], rel=0.25)
    assert b["release_rate"] == pytest.approx(a["release_rate"], rel=0.25)


def test_readings_csv_is_a_plain_spreadsheet_table(run_dir, exported) -> None:
    import csv

    with open(exported / "readings.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["t_s", "east_m", "north_m", "gas", "wind_east_mps",
                             "wind_north_mps"]
    recs = [json.loads(ln) for ln in (run_dir / "flight.jsonl").read_text().splitlines()]
    reads = [r for r in recs if r["type"] == "reading"]
    assert len(rows) == len(reads)
    for row, rec in zip(rows, reads, strict=True):
        for k in row:
            assert float(row[k]) == pytest.approx(rec[k], abs=1e-9)


def _rings(geom: dict) -> list[list[list[list[float]]]]:
    return [geom["coordinates"]] if geom["type"] == "Polygon" else geom["coordinates"]


def test_geojson_structure_and_content(run_dir, exported) -> None:
    gj = json.loads((exported / "estimate.geojson").read_text())
    res = json.loads((run_dir / "result.json").read_text())
    assert gj["type"] == "FeatureCollection"
    for f in gj["features"]:
        assert f["type"] == "Feature" and set(f) >= {"geometry", "properties"}
        assert isinstance(f["properties"]["name"], str)
    kinds = [f["geometry"]["type"] for f in gj["features"]]
    assert kinds.count("Point") == 1 and kinds.count("LineString") == 1
    origin = Origin(*ORIGIN)

    # the source Point, [lon, lat], back to the local estimate
    (pt,) = [f for f in gj["features"] if f["geometry"]["type"] == "Point"]
    lon, lat = pt["geometry"]["coordinates"]
    assert abs(lat - ORIGIN[0]) < 0.01 and abs(lon - ORIGIN[1]) < 0.01  # not swapped
    e, n = origin.to_local(lat, lon)
    src = res["source"] or res["most_likely_if_leak"]  # named so when no leak was detected
    assert (e, n) == pytest.approx((src["east_m"], src["north_m"]), abs=1e-3)

    # regions: 50% inside 95%, areas and probability match the posterior they came from
    with np.load(run_dir / "posterior.npz") as z:
        post = z["posterior"]
        cell = float(np.diff(z["east"]).mean() * np.diff(z["north"]).mean())
    regions = {f["properties"]["credible_level"]: f for f in gj["features"]
               if f["geometry"]["type"] in ("Polygon", "MultiPolygon")}
    assert sorted(regions) == [0.5, 0.95]
    for level, f in regions.items():
        mask = credible_mask(post, level)
        assert f["properties"]["area_m2"] == pytest.approx(mask.sum() * cell)
        assert f["properties"]["probability"] >= level
        area = 0.0
        for poly in _rings(f["geometry"]):
            for k, ring in enumerate(poly):
                assert ring[0] == ring[-1] and len(ring) >= 4  # closed linear ring
                local = [origin.to_local(la, lo) for lo, la in ring]
                a = _signed_area(local)
                assert (a > 0) == (k == 0)  # RFC 7946: exterior CCW, holes CW
                area += a
        assert area == pytest.approx(mask.sum() * cell, rel=1e-3)  # coordinates to 1e-9 deg
    assert regions[0.5]["properties"]["area_m2"] <= regions[0.95]["properties"]["area_m2"]
    assert "units" in gj["properties"]

    (line,) = [f for f in gj["features"] if f["geometry"]["type"] == "LineString"]
    assert len(line["geometry"]["coordinates"]) == 16  # the 16 hovers of the lawnmower


def test_kml_is_well_formed_with_the_same_features(exported) -> None:
    root = ET.parse(exported / "estimate.kml").getroot()
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    marks = root.findall(".//k:Placemark", ns)
    gj = json.loads((exported / "estimate.geojson").read_text())
    assert len(marks) == len(gj["features"])
    pt = root.find(".//k:Point/k:coordinates", ns).text.split(",")
    lon, lat = float(pt[0]), float(pt[1])
    (src,) = [f for f in gj["features"] if f["geometry"]["type"] == "Point"]
    assert [lon, lat] == pytest.approx(src["geometry"]["coordinates"])
    # the 50% and 95% regions in distinct styles, each defined
    style_of = {m.find("k:name", ns).text: m.find("k:styleUrl", ns).text for m in marks}
    s50, s95 = (style_of[f"{lv} credible region of the source"] for lv in ("50%", "95%"))
    assert s50 != s95
    defined = {"#" + st.get("id") for st in root.findall(".//k:Style", ns)}
    assert {s50, s95} <= defined


def test_mask_polygons_holes_and_separate_parts() -> None:
    ee = np.arange(8.0)
    ne = np.arange(7.0) * 2.0  # 2 m tall cells
    m = np.zeros((6, 7), dtype=bool)
    m[0:5, 0:4] = True
    m[2, 1] = False  # a hole
    m[5, 4] = True  # touches the block only at a corner: a second polygon
    m[0, 6] = True  # a separate cell
    polys = mask_polygons(m, ee, ne)
    assert len(polys) == 3
    holes = [p for p in polys if len(p) == 2]
    assert len(holes) == 1
    total = sum(_signed_area(r) for p in polys for r in p)
    assert total == pytest.approx(m.sum() * 2.0)
    # every ring is simple: no vertex repeated except the closing one
    for p in polys:
        for r in p:
            assert len(set(r[:-1])) == len(r) - 1


def test_export_bad_input_exit_2(run_dir, tmp_path, capsys) -> None:
    assert main(["export", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "not a directory" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["export", str(empty), "--out", str(tmp_path / "o")]) == 2
    assert "result.json" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["export", str(run_dir), "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and len(err.strip().splitlines()) == 1


def test_plan_qgc_writes_a_qgroundcontrol_plan(tmp_path, capsys) -> None:
    site = tmp_path / "site.yaml"
    site.write_text(yaml.safe_dump(CONFIG))
    out = tmp_path / "start.plan"
    assert main(["plan", "--config", str(site), "--qgc", str(out),
                 "--firmware", "ardupilot"]) == 0
    plan = json.loads(out.read_text())
    assert plan["fileType"] == "Plan" and isinstance(plan["version"], int)
    m = plan["mission"]
    assert m["firmwareType"] == 3 and m["plannedHomePosition"][:2] == list(ORIGIN)
    items = m["items"]
    # take-off first, the start waypoints, then the end: flight.end_action land (default)
    assert len(items) == 4 and [it["doJumpId"] for it in items] == [1, 2, 3, 4]
    assert items[0]["command"] == 22 and items[0]["params"][6] == 4.0  # NAV_TAKEOFF to 4 m
    assert items[-1]["command"] == 21  # NAV_LAND at the last waypoint
    assert items[-1]["params"][4:6] == items[-2]["params"][4:6]
    assert m["plannedHomePosition"][2] == 0.0  # site.origin.alt_m
    origin = Origin(*ORIGIN)
    for item, (e, n) in zip(items[1:-1], CONFIG["flight"]["start_waypoints"], strict=True):
        assert item["type"] == "SimpleItem" and item["command"] == 16  # MAV_CMD_NAV_WAYPOINT
        assert item["frame"] == 3  # MAV_FRAME_GLOBAL_RELATIVE_ALT: altitude above home
        lat, lon, alt = item["params"][4:7]
        assert alt == 4.0 and item["params"][0] == 10.0  # flight.altitude_m, hover_s
        assert origin.to_local(lat, lon) == pytest.approx((e, n), abs=1e-6)
    fence = plan["geoFence"]["polygons"][0]
    assert fence["inclusion"] and len(fence["polygon"]) == 4
    assert "wrote" in capsys.readouterr().out
    cfg = config_from_dict(CONFIG)
    assert qgc_plan(cfg)["mission"]["firmwareType"] == 12  # PX4 by default
    rtl = config_from_dict({**CONFIG, "site": {**CONFIG["site"], "origin": {
        **CONFIG["site"]["origin"], "alt_m": 488.0}},
        "flight": {**CONFIG["flight"], "end_action": "rtl"}})
    m = qgc_plan(rtl)["mission"]
    assert m["items"][-1]["command"] == 20  # RETURN_TO_LAUNCH
    assert m["plannedHomePosition"][2] == 488.0  # the home altitude from the site


def test_localize_into_a_flights_run_directory_needs_force(run_dir, tmp_path, capsys) -> None:
    """`agent localize --measurements RUN/flight.jsonl --out RUN` would overwrite the
    flight's result.json (iterations, end reason, waypoints, wind calibration) and map.png:
    refused with exit 2 and the files untouched, unless --force."""
    import shutil

    d = tmp_path / "run"
    shutil.copytree(run_dir, d)
    before = (d / "result.json").read_bytes()
    argv = ["localize", "--measurements", str(d / "flight.jsonl"), "--out", str(d)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "run directory" in err and "result.json" in err and "--force" in err
    assert (d / "result.json").read_bytes() == before
    assert main([*argv, "--force"]) == 0
    other = tmp_path / "elsewhere"
    assert main(["localize", "--measurements", str(d / "flight.jsonl"), "--out",
                 str(other)]) == 0  # a fresh directory needs nothing
