"""Results in the tools crews use: a spreadsheet / pandas, a GIS, Google Earth, QGroundControl.

`agent export RUN_DIR --out DIR` writes, from a run directory (`agent fly`'s or
`agent localize`'s):

- `readings.csv`: the measurement CSV `agent localize` reads (local east/north m, gas in
  sensor units, the wind the estimator used at each reading, m/s toward), with `site.yaml`
  (the config the run used), so `agent localize --config DIR/site.yaml --measurements
  DIR/readings.csv` gives the estimate again;
- `estimate.geojson`: RFC 7946 FeatureCollection in WGS84 ([lon, lat] order): the source
  Point, the 50% and 95% credible regions as (Multi)Polygons (exact unions of posterior
  cells), the flight path as a LineString;
- `estimate.kml`: the same for Google Earth.

`agent plan --qgc FILE.plan` writes the start waypoints as a QGroundControl plan
(`qgc_plan`).
"""

from __future__ import annotations

import json
import math
import xml.sax.saxutils as xml
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from agent.io.config import Config, ConfigError, config_from_dict, fence_box
from agent.io.geo import Origin
from agent.io.measurements import InputError, Measurements

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
QGC_FIRMWARE = {"px4": 12, "ardupilot": 3}  # MAV_AUTOPILOT
MAV_TYPE_QUADROTOR = 2


@dataclass(frozen=True)
class Run:
    """What a run directory holds. Positions local east/north m about cfg.site.origin."""

    cfg: Config
    result: dict
    meas: Measurements  # empty when the run kept no readings
    posterior: np.ndarray | None  # (n_north, n_east), sums to 1
    east: np.ndarray | None  # (n_east,) cell centres, m
    north: np.ndarray | None  # (n_north,) cell centres, m
    path_en: np.ndarray  # (p, 2) the flight path (hover points in time order), m


def load_run(run_dir: str | Path) -> Run:
    """Read result.json, posterior.npz and flight.jsonl (if any) of a run directory; the
    config from the log, else from result.json's input log. Raises InputError."""
    from agent.io.flightlog import logged_config, measurements_from_log, read_flightlog

    d = Path(run_dir)
    if not d.is_dir():
        raise InputError(d, "not a directory; give the run directory of `agent fly` or the "
                         "--out directory of `agent localize`")
    res_path = d / "result.json"
    if not res_path.is_file():
        raise InputError(res_path, "not found; is this a run directory? (it holds "
                         "result.json, posterior.npz and, from `agent fly`, flight.jsonl)")
    try:
        result = json.loads(res_path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(res_path, f"not valid JSON ({exc}); rerun the mission or localize "
                         "to rewrite it") from None
    log = d / "flight.jsonl"
    if not log.is_file() and isinstance(result.get("input"), str) and result["input"].endswith(
            ".jsonl"):
        log = Path(result["input"])  # a localize run of a flight log
    records: list[dict] = []
    if log.is_file():
        records, _ = read_flightlog(log)
    data = logged_config(records)
    if data is None:
        raise InputError(d, "no flight.jsonl with the run's config here; export needs the "
                         "flight log of the run (agent fly's run directory)")
    try:
        cfg = config_from_dict(data)
    except ConfigError as exc:
        raise InputError(log, f"the recorded config is not valid: {exc}") from None
    meas = measurements_from_log(records)
    posterior = east = north = None
    npz = d / "posterior.npz"
    if npz.is_file():
        with np.load(npz) as z:
            posterior, east, north = z["posterior"], z["east"], z["north"]
    path = [(float(e), float(n)) for e, n in zip(meas.east_m, meas.north_m, strict=True)]
    path = [p for i, p in enumerate(path) if i == 0 or p != path[i - 1]]
    return Run(cfg, result, meas, posterior, east, north,
               np.asarray(path, dtype=float).reshape(-1, 2))


# --- credible regions as polygons -------------------------------------------------------------


def _edges(c: np.ndarray) -> np.ndarray:
    h = (c[1] - c[0]) / 2 if c.size > 1 else 0.5
    return np.concatenate([c - h, [c[-1] + h]])


def _signed_area(ring: list[tuple[float, float]]) -> float:
    a = np.asarray(ring)
    x, y = a[:, 0], a[:, 1]
    return 0.5 * float(np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1]))


def _inside(pt: tuple[float, float], ring: list[tuple[float, float]]) -> bool:
    x, y = pt
    inside = False
    for (x0, y0), (x1, y1) in zip(ring[:-1], ring[1:], strict=True):
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def mask_polygons(mask: np.ndarray, east_edges: np.ndarray, north_edges: np.ndarray
                  ) -> list[list[list[tuple[float, float]]]]:
    """The union of the True cells of `mask` (n_north, n_east) as polygons, exactly along
    the cell edges (m, local frame): a list of [exterior, hole, ...] rings, each closed
    (first point = last), exteriors counter-clockwise and holes clockwise (RFC 7946)."""
    m = np.asarray(mask, dtype=bool)
    edges: set[tuple[tuple[int, int], tuple[int, int]]] = set()
    for r, c in zip(*np.nonzero(m), strict=True):
        r, c = int(r), int(c)
        for a, b in (((c, r), (c + 1, r)), ((c + 1, r), (c + 1, r + 1)),
                     ((c + 1, r + 1), (c, r + 1)), ((c, r + 1), (c, r))):
            if (b, a) in edges:  # shared with a neighbour: interior
                edges.discard((b, a))
            else:
                edges.add((a, b))
    out: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for a, b in edges:
        out.setdefault(a, []).append(b)
    rings = []
    while out:
        start = next(iter(out))
        ring, v, d = [start], start, None
        while True:
            nxt = out[v]
            if d is None or len(nxt) == 1:
                b = nxt[0]
            else:  # a pinch (cells touching at a corner): the leftmost turn keeps rings simple
                left = (-d[1], d[0])
                b = max(nxt, key=lambda w: ((w[0] - v[0]) * left[0] + (w[1] - v[1]) * left[1],
                                            (w[0] - v[0]) * d[0] + (w[1] - v[1]) * d[1]))
            nxt.remove(b)
            if not nxt:
                del out[v]
            d = (b[0] - v[0], b[1] - v[1])
            v = b
            ring.append(v)
            if v == start:
                break
        # drop the corners of straight runs
        keep = [ring[0]]
        for i in range(1, len(ring) - 1):
            p, q, s = keep[-1], ring[i], ring[i + 1]
            if (q[0] - p[0]) * (s[1] - q[1]) != (q[1] - p[1]) * (s[0] - q[0]):
                keep.append(q)
        keep.append(ring[-1])
        rings.append([(float(east_edges[x]), float(north_edges[y])) for x, y in keep])
    shells = [[r] for r in rings if _signed_area(r) > 0]
    for hole in (r for r in rings if _signed_area(r) < 0):
        (x0, y0), (x1, y1) = hole[0], hole[1]
        # a point just left of a hole edge lies in the region, so inside exactly one shell
        dx, dy = x1 - x0, y1 - y0
        k = 0.25 / max(math.hypot(dx, dy), 1e-12) * min(np.diff(east_edges).min(),
                                                         np.diff(north_edges).min())
        probe = ((x0 + x1) / 2 - dy * k, (y0 + y1) / 2 + dx * k)
        for poly in shells:
            if _inside(probe, poly[0]):
                poly.append(hole)
                break
    return shells


def credible_mask(posterior: np.ndarray, level: float) -> np.ndarray:
    """Smallest set of cells holding at least `level` of the probability (as the estimator)."""
    from agent.science.ogs import credible_mask as cm

    return cm(np.asarray(posterior, dtype=float), level)


# --- GeoJSON / KML ------------------------------------------------------------------------------


def _lonlat(origin: Origin, pts) -> list[list[float]]:
    a = np.asarray(pts, dtype=float).reshape(-1, 2)
    lat, lon = origin.to_wgs84(a[:, 0], a[:, 1])
    return [[round(float(x), 9), round(float(y), 9)] for x, y in zip(np.atleast_1d(lon),
                                                                     np.atleast_1d(lat),
                                                                     strict=True)]


def estimate_geojson(run: Run) -> dict:
    """The run as an RFC 7946 FeatureCollection (WGS84 [lon, lat]; properties carry units)."""
    origin = Origin.of(run.cfg.site.origin)
    feats = []
    res = run.result
    # without a detection there is no estimate, but GIS users still see where a leak would
    # most likely be, named as such
    src = res.get("source") or res.get("most_likely_if_leak")
    name = ("leak estimate (most probable source cell)" if res.get("source") else
            "no leak detected: the most probable source cell if there is one")
    if src:
        feats.append({"type": "Feature", "geometry": {
            "type": "Point", "coordinates": _lonlat(origin, [(src["east_m"], src["north_m"])])[0]},
            "properties": {"name": name,
                           "east_m": src["east_m"], "north_m": src["north_m"],
                           "release_rate": res.get("release_rate"),
                           "release_rate_units": res.get("release_rate_units"),
                           "release_rate_90": res.get("release_rate_90"),
                           "detected": res.get("detected"), "p_leak": res.get("p_leak")}})
    if run.posterior is not None and src:
        ee, ne = _edges(run.east), _edges(run.north)
        cell_m2 = float(np.diff(ee).mean() * np.diff(ne).mean())
        for level in (0.5, 0.95):
            mask = credible_mask(run.posterior, level)
            polys = [[_lonlat(origin, ring) for ring in poly]
                     for poly in mask_polygons(mask, ee, ne)]
            geom = ({"type": "Polygon", "coordinates": polys[0]} if len(polys) == 1 else
                    {"type": "MultiPolygon", "coordinates": polys})
            feats.append({"type": "Feature", "geometry": geom, "properties": {
                "name": f"{level:.0%} credible region of the source",
                "credible_level": level, "area_m2": float(mask.sum()) * cell_m2,
                "probability": float(run.posterior[mask].sum())}})
    if len(run.path_en) >= 2:
        feats.append({"type": "Feature", "geometry": {
            "type": "LineString", "coordinates": _lonlat(origin, run.path_en)},
            "properties": {"name": "flight path (hover points in time order)",
                           "altitude_m_above_home": run.cfg.flight.altitude_m,
                           "n_readings": len(run.meas)}})
    return {"type": "FeatureCollection", "features": feats,
            "properties": {"crs": "WGS84 (EPSG:4326), [lon, lat] degrees",
                           "site_origin": [run.cfg.site.origin.lon, run.cfg.site.origin.lat],
                           "units": {"east_m": "m", "north_m": "m", "area_m2": "m^2",
                                     "release_rate": res.get("release_rate_units")}}}


def estimate_kml(gj: dict) -> str:
    """A KML document of `estimate_geojson`'s features (Google Earth)."""
    def coords(pts) -> str:
        return " ".join(f"{x},{y},0" for x, y in pts)

    def polygon(rings) -> str:
        inner = "".join(f"<innerBoundaryIs><LinearRing><coordinates>{coords(r)}</coordinates>"
                        "</LinearRing></innerBoundaryIs>" for r in rings[1:])
        return (f"<Polygon><outerBoundaryIs><LinearRing><coordinates>{coords(rings[0])}"
                f"</coordinates></LinearRing></outerBoundaryIs>{inner}</Polygon>")

    styles = {"Point": "#source", "LineString": "#path"}

    def style(f: dict) -> str:  # the 50% core and the 95% region look different
        level = f["properties"].get("credible_level")
        if level is not None:
            return "#region50" if level <= 0.5 else "#region95"
        return styles[f["geometry"]["type"]]

    marks = []
    for f in gj["features"]:
        g, p = f["geometry"], f["properties"]
        if g["type"] == "Point":
            body = f"<Point><coordinates>{coords([g['coordinates']])}</coordinates></Point>"
        elif g["type"] == "LineString":
            body = f"<LineString><coordinates>{coords(g['coordinates'])}</coordinates></LineString>"
        elif g["type"] == "Polygon":
            body = polygon(g["coordinates"])
        else:
            body = "<MultiGeometry>" + "".join(polygon(r) for r in g["coordinates"]) + \
                "</MultiGeometry>"
        desc = "; ".join(f"{k}: {v}" for k, v in p.items() if k != "name" and v is not None)
        marks.append(f"<Placemark><name>{xml.escape(p['name'])}</name><description>"
                     f"{xml.escape(desc)}</description><styleUrl>{style(f)}</styleUrl>"
                     f"{body}</Placemark>")
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="http://www.opengis.net/kml/2.2">'
            "<Document><name>gas-leak estimate</name>"
            '<Style id="source"><IconStyle><color>ff0000ff</color></IconStyle></Style>'
            # KML colours are aabbggrr: the 50% region solid orange, the 95% a thin green
            # outline over a faint fill
            '<Style id="region50"><LineStyle><color>ff0080ff</color><width>3</width>'
            "</LineStyle><PolyStyle><color>800080ff</color></PolyStyle></Style>"
            '<Style id="region95"><LineStyle><color>ff00aa00</color><width>1.5</width>'
            "</LineStyle><PolyStyle><color>2000aa00</color></PolyStyle></Style>"
            '<Style id="path"><LineStyle><color>ff000000</color><width>1.5</width></LineStyle>'
            "</Style>" + "".join(marks) + "</Document></kml>\n")


def export_run(run_dir: str | Path, out_dir: str | Path) -> list[Path]:
    """Write readings.csv, site.yaml, estimate.geojson and estimate.kml; return the paths."""
    run = load_run(run_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    if len(run.meas):
        run.meas.to_csv(out / "readings.csv")
        paths.append(out / "readings.csv")
    (out / "site.yaml").write_text(yaml.safe_dump(run.cfg.to_dict(), sort_keys=False))
    paths.append(out / "site.yaml")
    gj = estimate_geojson(run)
    (out / "estimate.geojson").write_text(json.dumps(gj, indent=1))
    (out / "estimate.kml").write_text(estimate_kml(gj))
    return paths + [out / "estimate.geojson", out / "estimate.kml"]


# --- QGroundControl -----------------------------------------------------------------------------


def qgc_plan(cfg: Config, firmware: str = "px4") -> dict:
    """The start waypoints as a QGroundControl plan (fileType "Plan"): a NAV_TAKEOFF to
    flight.altitude_m first, NAV_WAYPOINT items at flight.altitude_m relative to home
    (MAV_FRAME_GLOBAL_RELATIVE_ALT) each holding flight.hover_s, then the flight's end:
    NAV_LAND at the last waypoint for flight.end_action land, else RETURN_TO_LAUNCH; the
    planned home at the site origin at site.origin.alt_m (AMSL); the geofence as an
    inclusion polygon."""
    origin = Origin.of(cfg.site.origin)
    alt = float(cfg.flight.altitude_m)

    def item(cmd: int, params: list, altitude: float) -> dict:
        return {"type": "SimpleItem", "autoContinue": True, "command": cmd,
                "doJumpId": len(items) + 1, "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
                "params": params, "Altitude": altitude, "AltitudeMode": 1,
                "AMSLAltAboveTerrain": None}

    items: list[dict] = []
    items.append(item(MAV_CMD_NAV_TAKEOFF, [0, 0, 0, None, origin.lat_deg, origin.lon_deg,
                                            alt], alt))
    lat = lon = None
    for e, n in cfg.flight.start_waypoints:
        lat, lon = origin.to_wgs84(float(e), float(n))
        items.append(item(MAV_CMD_NAV_WAYPOINT,
                          [float(cfg.flight.hover_s), 0, 0, None, lat, lon, alt], alt))
    if cfg.flight.end_action == "land" and lat is not None:
        items.append(item(MAV_CMD_NAV_LAND, [0, 0, 0, None, lat, lon, 0.0], 0.0))
    else:  # rtl, or hold (a plan cannot hold for ever: home is the safe end)
        items.append(item(MAV_CMD_NAV_RETURN_TO_LAUNCH, [0, 0, 0, 0, 0, 0, 0], 0.0))
    if cfg.fence.polygon:
        fence = [(float(p[0]), float(p[1])) for p in cfg.fence.polygon]
    else:
        (e0, e1), (n0, n1) = fence_box(cfg)
        fence = [(e0, n0), (e1, n0), (e1, n1), (e0, n1)]
    fence_ll = [list(origin.to_wgs84(e, n)) for e, n in fence]
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "firmwareType": QGC_FIRMWARE[firmware],
                        "vehicleType": MAV_TYPE_QUADROTOR,
                        "cruiseSpeed": float(cfg.flight.speed_mps),
                        "hoverSpeed": float(cfg.flight.speed_mps),
                        "plannedHomePosition": [origin.lat_deg, origin.lon_deg,
                                                float(cfg.site.origin.alt_m)],
                        "items": items},
            "geoFence": {"version": 2, "circles": [],
                         "polygons": [{"version": 1, "inclusion": True, "polygon": fence_ll}]},
            "rallyPoints": {"version": 2, "points": []}}


__all__ = ["Run", "load_run", "mask_polygons", "estimate_geojson", "estimate_kml",
           "export_run", "qgc_plan"]
