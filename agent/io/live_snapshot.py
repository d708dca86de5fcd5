"""What the live map shows: the flight as its log tells it so far (`FlightView`), the
snapshot the page draws (`build_snapshot`, a pure function, and its JSON bytes), the
one-slot holder it is published into (`Latest`) and the mission's side that publishes
(`LiveFeed`, `Displays`). Frames and units: see `agent.io.live`."""

from __future__ import annotations

import base64
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from agent.io.config import Config
from agent.io.display import event_text
from agent.io.flightlog import LogTail, to_jsonable
from agent.io.geo import Origin

MAX_EVENTS = 40  # event lines kept in a snapshot (newest last)

# event kinds shown as faults (red on the page)
FAULT_KINDS = frozenset({
    "link_lost", "sensor_stale", "fence_return", "fence_breach", "position_jump",
    "command_failed", "end_action_failed", "pilot_override", "internal_error",
    "hover_skipped", "wind_disagrees", "disarm_failed", "preflight_refused",
    "readings_rejected", "wind_calibration_mismatch", "wind_calibration_error"})
# end reasons that are an answer, not a fault
GOOD_ENDS = frozenset({"converged", "max_iterations", "flight_time"})
# why the planner chose a waypoint, per rule (agent.science.planner)
RULE_WHY = {
    "map": "the most likely leak position (rule map)",
    "info": "the hover expected to teach the most (rule info)",
    "acquire": "the point most likely to see the plume: not detected yet (rule acquire)",
    "confirm": "a test of the estimate, just downwind of it (rule confirm)",
    "surge": "upwind of the last hover, which met the plume (rule surge)",
    "confirm_upwind": "upwind of the estimate, where it predicts clean air (rule "
                      "confirm_upwind)",
}



# ---- the latest-value holder ---------------------------------------------------------------
class Latest:
    """One slot holding the latest snapshot (seq, JSON bytes); `publish` overwrites it and
    pokes the listeners (non-blocking callbacks). Thread-safe. Nothing is queued."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._value: tuple[int, bytes] = (-1, b"null")
        self._listeners: list[Callable[[], None]] = []

    def publish(self, seq: int, body: bytes) -> None:
        with self._lock:
            self._value = (int(seq), bytes(body))
            listeners = list(self._listeners)
        for poke in listeners:
            try:
                poke()
            except Exception:  # noqa: BLE001 - a listener's trouble is never the publisher's
                pass

    def get(self) -> tuple[int, bytes]:
        with self._lock:
            return self._value

    def listen(self, poke: Callable[[], None]) -> None:
        with self._lock:
            self._listeners.append(poke)

    def unlisten(self, poke: Callable[[], None]) -> None:
        with self._lock:
            if poke in self._listeners:
                self._listeners.remove(poke)


# ---- what the flight log says so far ------------------------------------------------------
@dataclass
class FlightView:
    """What the page shows besides the posterior, accumulated from flight-log records in
    order (`feed`): the track (take-off point and hover positions, local m), the hovers
    (east, north, mean, max, count of their readings), the latest wind, the next waypoint
    and why, the event lines, the latest posterior summary and the end."""

    track: list = field(default_factory=list)
    hovers: list = field(default_factory=list)
    wind: dict | None = None
    next: dict | None = None
    events: list = field(default_factory=list)
    estimate: dict | None = None  # the latest `posterior` record's summary
    updates: int = 0  # estimate updates so far (posterior records)
    end: dict | None = None
    result: dict | None = None
    t_s: float | None = None
    phase: str = "connect"
    _plan: dict | None = None
    _calibrating: bool = False
    _returning: bool = False
    _wp: int = 0

    def feed(self, records: Iterable[dict]) -> None:
        for r in records:
            self._one(r)

    def _one(self, r: dict) -> None:
        typ, kind = r.get("type"), r.get("kind")
        if isinstance(r.get("t_s"), int | float):
            self.t_s = float(r["t_s"])
        if typ == "reading":
            self._reading(r)
        elif typ == "wind":
            self.wind = {k: r.get(k) for k in ("east_mps", "north_mps", "source", "t_s")}
        elif typ == "posterior":
            self.updates += 1
            self.estimate = {k: r.get(k) for k in (
                "iteration", "map_east_m", "map_north_m", "area50_m2", "area95_m2",
                "p_leak", "status", "release_rate", "n_readings", "detected")}
            self._calibrating = False
            self.next = None  # the target was reached and hovered at: the plan comes next
        elif typ == "plan":
            self._plan = r
            self.next = {"east_m": r.get("east_m"), "north_m": r.get("north_m"),
                         "rule": r.get("rule"), "why": _plan_why(r), "sent": False}
        elif typ == "command" and kind == "goto":
            self._goto(r)
        elif typ == "result":
            self.result = r.get("result")
        if typ == "event":
            self._event(r)
        text = event_text(r) if typ in ("event", "plan", "posterior") else None
        if typ == "event" and text is None and kind in FAULT_KINDS:
            text = f"{kind.replace('_', ' ')}: {r.get('message') or r.get('error') or ''}"
        if text is not None:
            fault = (kind in FAULT_KINDS or (kind == "end" and r.get("reason") not in GOOD_ENDS))
            self.events.append({"t_s": r.get("t_s"), "text": text, "fault": bool(fault)})
            del self.events[:-MAX_EVENTS]

    def _reading(self, r: dict) -> None:
        e, n, g = r.get("east_m"), r.get("north_m"), r.get("gas")
        if not all(isinstance(x, int | float) for x in (e, n, g)):
            return
        last = self.hovers[-1] if self.hovers else None
        if last is not None and last[0] == e and last[1] == n and last[5] == self.updates:
            m, c = last[2], last[4]
            last[2] = (m * c + g) / (c + 1)
            last[3] = max(last[3], g)
            last[4] = c + 1
            return
        self.hovers.append([float(e), float(n), float(g), float(g), 1, self.updates])
        self.track.append([float(e), float(n)])

    def _goto(self, r: dict) -> None:
        target = [r.get("east_m"), r.get("north_m")]
        if self._plan is not None:
            why = _plan_why(self._plan)
            asked = [self._plan.get("east_m"), self._plan.get("north_m")]
            if any(a is None or abs(a - t) > 0.05 for a, t in zip(asked, target, strict=True)
                   if t is not None):
                why += "; clipped to the fence / leg limit"
            rule = self._plan.get("rule")
            self._plan = None
        elif self._returning:
            why, rule = "back inside the fence", "fence_return"
        elif self._calibrating:
            why, rule = "wind calibration pattern (fitting the tilt law)", "calibration"
        else:
            self._wp += 1
            why, rule = f"start waypoint {self._wp}", "start"
        self._returning = False
        self.next = {"east_m": target[0], "north_m": target[1], "rule": rule, "why": why,
                     "sent": True}

    def _event(self, r: dict) -> None:
        kind = r.get("kind")
        if kind == "calibration_pattern":
            self._calibrating = True
        elif kind == "fence_return":
            self._returning = True
        elif kind in ("preflight_ok", "link_restored", "resumed") and \
                isinstance(r.get("east_m"), int | float):
            self.track.append([float(r["east_m"]), float(r["north_m"])])
        elif kind == "end":
            self.next = None
            self.end = {"reason": r.get("reason"), "message": r.get("message"),
                        "t_s": r.get("t_s"), "fault": r.get("reason") not in GOOD_ENDS}


def _plan_why(r: dict) -> str:
    rule = r.get("rule")
    why = RULE_WHY.get(rule, f"rule {rule}")
    gain, p_see = r.get("expected_gain_nats"), r.get("p_see")
    if isinstance(gain, int | float):
        why += f", expected gain {gain:.2f} nats"
    if isinstance(p_see, int | float):
        why += f", p(see the plume) {p_see:.2f}"
    return why


# ---- the snapshot ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Site:
    """The static part of the page: the search area and fence (local m), the origin
    (WGS84), the sensor's units and the optional map-tile URL template."""

    east_m: tuple[float, float]
    north_m: tuple[float, float]
    fence: tuple[tuple[float, float], ...]
    origin_lat: float
    origin_lon: float
    units: str
    tiles: str | None = None

    @classmethod
    def of(cls, cfg: Config, tiles: str | None = None) -> Site:
        from agent.safety.rules import fence_vertices

        return cls(tuple(map(float, cfg.east_range)), tuple(map(float, cfg.north_range)),
                   tuple((float(e), float(n)) for e, n in fence_vertices(cfg)),
                   float(cfg.site.origin.lat), float(cfg.site.origin.lon),
                   str(cfg.sensor.units), tiles)

    def to_dict(self) -> dict:
        return {"east_m": list(self.east_m), "north_m": list(self.north_m),
                "fence": [list(v) for v in self.fence],
                "origin": {"lat": self.origin_lat, "lon": self.origin_lon},
                "units": self.units, "tiles": self.tiles}


def encode_posterior(post) -> dict:
    """The posterior (`agent.science.ogs.Posterior`) for the page: the grid's first cell
    centres (m), spacing (m) and shape; `image`: base64 of uint8 (n_north, n_east), row 0
    the southernmost, 255 * sqrt(p / max p) (the square root shows the tails); `regions`:
    base64 of uint8 (n_north, n_east), 2 inside the 50% credible region, 1 inside the 95%
    one only, 0 outside; the MAP (m and WGS84 from the caller), p_leak, areas."""
    p = np.asarray(post.posterior, dtype=float)
    g = post.grid
    peak = float(p.max()) if p.size else 0.0
    img = np.sqrt(np.clip(p / peak, 0.0, 1.0)) if peak > 0 else np.zeros_like(p)
    q = np.round(img * 255.0).astype(np.uint8)
    regions = (post.credible_mask(0.95).astype(np.uint8)
               + post.credible_mask(0.5).astype(np.uint8))
    return {"east0_m": float(g.east[0]), "north0_m": float(g.north[0]),
            "spacing_m": float(g.spacing_m), "n_east": int(g.east.size),
            "n_north": int(g.north.size),
            "image": base64.b64encode(q.tobytes()).decode("ascii"),
            "regions": base64.b64encode(regions.tobytes()).decode("ascii")}


def build_snapshot(seq: int, site: Site, view: FlightView, post=None, *,
                   grid: dict | None = None, vehicle: tuple[float, float] | None = None,
                   phase: str | None = None, mode: str = "live",
                   published_wall: float | None = None) -> dict:
    """The page's whole state at one moment (plain JSON types), from the flight log so far
    (`view`), the latest posterior `post` (or its encoded `grid`, `encode_posterior`) and
    the vehicle's position (local m). Pure: the same inputs (and `published_wall`, the
    unix time stamped on it, now by default) give the same dict."""
    origin = Origin(site.origin_lat, site.origin_lon)
    est = None
    if view.estimate is not None:
        est = dict(view.estimate)
        if post is not None:  # the posterior object's own values (the log's are the same)
            est.update(map_east_m=post.map_east_m, map_north_m=post.map_north_m,
                       p_leak=post.p_leak, status=post.status, area50_m2=post.area50_m2,
                       area95_m2=post.area95_m2, release_rate=post.release_rate,
                       n_readings=post.n_readings)
        if isinstance(est.get("map_east_m"), int | float):
            lat, lon = origin.to_wgs84(est["map_east_m"], est["map_north_m"])
            est.update(map_lat=lat, map_lon=lon)
        if grid is None and post is not None:
            grid = encode_posterior(post)
        est["grid"] = grid
    track = [list(p) for p in view.track]
    if vehicle is not None:
        vehicle = [float(vehicle[0]), float(vehicle[1])]
    elif track:
        vehicle = track[-1]
    end = None
    if view.end is not None:
        end = dict(view.end)
        res = view.result or {}
        for k in ("status", "p_leak", "iterations", "flight_time_s", "distance_flown_m",
                  "end_action"):
            if k in res:
                end[k] = res[k]
        if res.get("source"):
            end["source"] = {k: res["source"].get(k) for k in ("east_m", "north_m", "lat",
                                                               "lon")}
    snap = {
        "seq": int(seq), "mode": mode,
        "published_wall": time.time() if published_wall is None else float(published_wall),
        "t_s": view.t_s, "phase": phase or view.phase, "site": site.to_dict(),
        "vehicle": vehicle, "track": track,
        "hovers": [h[:5] for h in view.hovers],
        "wind": view.wind, "next": view.next, "updates": view.updates,
        "estimate": est, "events": list(view.events), "end": end,
    }
    return to_jsonable(snap)


def snapshot_bytes(snap: dict) -> bytes:
    return json.dumps(snap, allow_nan=False, separators=(",", ":")).encode("utf-8")


# ---- the mission's side: publish at each change ---------------------------------------------
class LiveFeed:
    """The mission's display hook for the live map (`Mission(display=...)`): at a new
    posterior, a phase change, the end, or at most every `position_every_s` (wall) for the
    vehicle's position, it reads the records the mission logged since the last time, builds
    the snapshot and publishes it into `latest`. Whatever goes wrong in here is reported
    once on stderr and never reaches the mission."""

    def __init__(self, latest: Latest, site: Site, *, position_every_s: float = 1.0,
                 stream=None) -> None:
        self.latest, self.site = latest, site
        self.every_s = position_every_s
        self.stream = stream or sys.stderr
        self.view = FlightView()
        self.seq = 0
        self._tail: LogTail | None = None
        self._key: tuple | None = None
        self._post = None
        self._grid: dict | None = None
        self._last = -math.inf
        self.errors = 0

    def update(self, mission) -> None:
        try:
            self._update(mission)
        except Exception as e:  # noqa: BLE001 - the map must never end a flight
            self.errors += 1
            if self.errors == 1:
                print(f"live map: not updated ({type(e).__name__}: {e}); the flight goes on",
                      file=self.stream)

    def _update(self, mission) -> None:
        p = mission.progress
        now = time.monotonic()
        key = (p.phase, p.iteration)
        if key == self._key and p.post is self._post and now - self._last < self.every_s:
            return
        if self._tail is None:
            self._tail = LogTail(mission.log.path)
        self.view.feed(self._tail.read())
        self.view.phase = p.phase
        if p.post is not self._post:
            self._post, self._grid = p.post, None
        if self._post is not None and self._grid is None:
            self._grid = encode_posterior(self._post)
        vehicle = None
        st = mission.link.state()
        if st.position is not None:
            vehicle = mission.origin.to_local(st.position.lat_deg, st.position.lon_deg)
        self._key, self._last = key, now
        self.seq += 1
        snap = build_snapshot(self.seq, self.site, self.view, self._post, grid=self._grid,
                              vehicle=vehicle, phase=p.phase)
        self.latest.publish(self.seq, snapshot_bytes(snap))

    def close(self) -> None:
        pass


class Displays:
    """Several mission displays as one (`update(mission)`, `close()`)."""

    def __init__(self, *displays) -> None:
        self.displays = [d for d in displays if d is not None]

    def update(self, mission) -> None:
        for d in self.displays:
            d.update(mission)

    def close(self) -> None:
        for d in self.displays:
            d.close()

