"""The live map: a read-only web page showing the search as it flies (or a finished flight
played back), with no internet.

`agent fly --live [HOST:]PORT`, `sim-harness sitl --live [HOST:]PORT` and
`agent replay RUN_DIR --live [HOST:]PORT` serve `live_page.html`, which draws the local
east/north frame itself (canvas; no CDN, no map tiles unless `--live-tiles URL` is given)
and updates at each estimate update without a reload: the posterior, its 50% and 95%
credible regions, the MAP and p_leak, the track, the hovers coloured by their readings,
the wind, the next waypoint and why, faults and the end.

How it stays out of the flight's way:
- the mission only *publishes*: at each change worth showing (`LiveFeed.update`, the
  mission's display hook) it builds an immutable snapshot (JSON bytes, `build_snapshot`, a
  pure function over the posterior and what the flight log recorded) and puts it into a
  latest-value holder (`Latest`): one slot, overwritten, no queue, nothing awaited;
- the server (aiohttp) runs its own event loop in its own thread and only reads the
  holder; a slow, frozen or vanished browser only ever holds up its own request;
- read-only by construction: the server is given the holder and nothing else (no link, no
  mission), and it has only GET routes (`/` the page, `/state` the latest snapshot, as a
  long poll: `/state?after=SEQ` answers when a snapshot newer than SEQ is published, or
  after `POLL_S` with the current one);
- it binds 127.0.0.1 unless a host is given; on any address that is not loopback every
  request must carry the token printed at start (`?token=`, or `Authorization: Bearer`),
  else 401.

Units and frames: local east/north metres about site.origin (WGS84 where said), vehicle-
clock seconds, wind as the vector (east, north) m/s the air moves toward.
"""

from __future__ import annotations

import asyncio
import base64
import hmac
import ipaddress
import json
import math
import secrets
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.io.config import Config
from agent.io.display import event_text
from agent.io.flightlog import to_jsonable
from agent.io.geo import Origin

PAGE = Path(__file__).with_name("live_page.html")
POLL_S = 20.0  # the longest a /state?after=SEQ request waits for news, s (wall)
MAX_EVENTS = 40  # event lines kept in a snapshot (newest last)

# event kinds shown as faults (red on the page)
FAULT_KINDS = frozenset({
    "link_lost", "sensor_stale", "fence_return", "fence_breach", "position_jump",
    "command_failed", "end_action_failed", "pilot_override", "internal_error",
    "hover_skipped", "wind_disagrees", "disarm_failed", "preflight_refused",
    "readings_rejected", "wind_calibration_mismatch"})
# end reasons that are an answer, not a fault
GOOD_ENDS = frozenset({"converged", "max_iterations", "flight_time"})
# why the planner chose a waypoint, per rule (agent.science.planner)
RULE_WHY = {
    "map": "the most likely leak position (rule map)",
    "info": "the hover expected to teach the most (rule info)",
    "acquire": "the point most likely to see the plume: no gas seen yet (rule acquire)",
    "confirm": "a test of the estimate, just downwind of it (rule confirm)",
}


# ---- the address ---------------------------------------------------------------------------
@dataclass(frozen=True)
class LiveAddress:
    """Where the live map listens: `host` (an IP address or name) and `port` (0: any free
    one); `token_required` unless the host is loopback."""

    host: str
    port: int

    @property
    def token_required(self) -> bool:
        return not is_loopback(self.host)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a name other than localhost: may resolve to anything


def parse_address(text: str, flag: str = "--live") -> LiveAddress:
    """`PORT`, `HOST:PORT` or `[IPv6]:PORT` -> LiveAddress (host 127.0.0.1 by default).
    ValueError naming the flag and the fix."""
    s = str(text).strip()
    host, port = "127.0.0.1", s
    if s.startswith("["):
        h, sep, rest = s[1:].partition("]")
        if not sep or not rest.startswith(":"):
            raise ValueError(f"{flag} {text!r}: give [IPv6]:PORT, e.g. [::1]:8080")
        host, port = h, rest[1:]
    elif ":" in s:
        host, _, port = s.rpartition(":")
        if ":" in host:
            raise ValueError(f"{flag} {text!r}: put an IPv6 host in brackets, e.g. [::1]:8080")
    if not host:
        raise ValueError(f"{flag} {text!r}: empty host; give PORT (127.0.0.1) or HOST:PORT")
    if not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"{flag} {text!r}: the port must be a number 0..65535 (0: any free "
                         "port); e.g. --live 8080 or --live 0.0.0.0:8080")
    return LiveAddress(host, int(port))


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
class LogTail:
    """The complete records appended to a JSON Lines file since the last `read()`."""

    def __init__(self, path: str | Path, from_end: bool = False) -> None:
        self.path = Path(path)
        self.offset = 0
        if from_end:
            try:
                self.offset = self.path.stat().st_size
            except OSError:
                self.offset = 0

    def read(self) -> list[dict]:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                data = fh.read()
        except OSError:
            return []
        end = data.rfind(b"\n") + 1  # a line still being written waits for the next call
        self.offset += end
        out = []
        for raw in data[:end].splitlines():
            try:
                rec = json.loads(raw)
            except ValueError:
                continue
            if isinstance(rec, dict) and isinstance(rec.get("type"), str):
                out.append(rec)
        return out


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


# ---- a finished flight, played back ---------------------------------------------------------
def replay_estimates(cfg: Config, records: list[dict], backend: str = "numba"
                     ) -> Iterator[tuple[int, object]]:
    """(index of each `posterior` record, the posterior the flight had then), re-derived
    from the log as the flight computed it (`agent.search.Search.update`): each hover's
    readings added to one simulation in the wind history logged up to then; a
    `wind_history` record (the history re-derived under a new tilt law) restarts it over
    every reading so far."""
    from agent.io.flightlog import measurements_from_log
    from agent.io.model_params import model_params
    from agent.science.coarse_to_fine import online_config
    from agent.search import start_ogs, wind_from_log

    ogs, hover, rerun = None, [], False
    for i, r in enumerate(records):
        typ = r.get("type")
        if typ == "reading":
            hover.append(r)
        elif typ == "wind_history":
            rerun = ogs is not None
        elif typ == "posterior":
            meas = measurements_from_log(hover)
            hover = []
            if len(meas) == 0:
                continue
            wind = wind_from_log(records[:i])
            if rerun and ogs is not None:  # as Search.update: the same readings, new wind
                old = ogs
                ogs = start_ogs(model_params(cfg), float(old.t[0]), wind, backend)
                ogs.add_readings(old.t, old.east, old.north, old.gas, wind)
            rerun = False
            if ogs is None:
                ogs = start_ogs(online_config(model_params(cfg)), float(meas.t_s[0]), wind,
                                backend)
            ogs.add_readings(meas.t_s, meas.east_m, meas.north_m, meas.gas, wind)
            yield i, ogs.posterior()


def replay(records: list[dict], cfg: Config, latest: Latest, site: Site, *,
           interval_s: float = 1.0, backend: str = "numba",
           sleep: Callable[[float], None] = time.sleep) -> int:
    """Play a flight log back through the live map: a snapshot at each plan and each
    estimate update (then `interval_s` wall seconds of pause) and at the end. Returns the
    number of snapshots published."""
    view = FlightView()
    posts = replay_estimates(cfg, records, backend)  # lazily: the first update shows at once
    ahead = next(posts, None)
    seq, post, grid, start = 0, None, None, 0

    def publish() -> None:
        nonlocal seq
        seq += 1
        latest.publish(seq, snapshot_bytes(build_snapshot(seq, site, view, post, grid=grid,
                                                          mode="replay")))

    for i, r in enumerate(records):
        typ = r.get("type")
        if typ not in ("posterior", "plan"):
            continue
        view.feed(records[start:i + 1])
        start = i + 1
        if typ == "posterior" and ahead is not None and ahead[0] == i:
            post, grid = ahead[1], encode_posterior(ahead[1])
            ahead = next(posts, None)
        view.phase = "update" if typ == "posterior" else "plan"
        publish()
        if typ == "posterior" and interval_s > 0:
            sleep(interval_s)
    view.feed(records[start:])
    view.phase = "done" if view.end is not None else "stopped (the log ends here)"
    publish()
    return seq


# ---- the server -----------------------------------------------------------------------------
class LiveServer:
    """The live map's HTTP server (aiohttp, its own thread and event loop): GET `/` the
    page, GET `/state[?after=SEQ]` the latest snapshot (a long poll: it waits up to
    `poll_s` for one newer than SEQ). Holds `latest` and nothing else. `start()` binds
    (OSError if it cannot) and returns the URL to open; `stop()` ends it."""

    def __init__(self, latest: Latest, address: LiveAddress, *, token: str | None = None,
                 poll_s: float = POLL_S, tiles: str | None = None) -> None:
        self.latest, self.address, self.poll_s = latest, address, poll_s
        self.token = token if token is not None else (
            secrets.token_urlsafe(16) if address.token_required else None)
        self.tiles = tiles
        self.port: int | None = None
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._news: asyncio.Event | None = None
        self._served = threading.Condition()
        self._served_seq: int | None = None  # the newest seq a /state request answered with

    @property
    def url(self) -> str:
        host = self.address.host
        host = f"[{host}]" if ":" in host else host
        q = f"?token={self.token}" if self.token else ""
        return f"http://{host}:{self.port}/{q}"

    def start(self) -> str:
        self._thread = threading.Thread(target=self._run, name="live-map", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            self._thread.join()
            raise self._error
        return self.url

    def wait_served(self, seq: int, timeout_s: float) -> bool:
        """Wait (up to `timeout_s`, wall) until some page has fetched snapshot `seq`; at
        once False if no page ever asked for one."""
        with self._served:
            return self._served.wait_for(
                lambda: self._served_seq is None or self._served_seq >= seq, timeout_s
            ) and self._served_seq is not None

    def stop(self) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and self._thread is not None:
            try:
                loop.call_soon_threadsafe(stop.set)
            except RuntimeError:  # loop already closed
                pass
            self._thread.join(10.0)

    def __enter__(self) -> LiveServer:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- the thread ---------------------------------------------------------------------
    def _run(self) -> None:
        from aiohttp import web

        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        self._loop = loop
        runner = web.AppRunner(self._app(), access_log=None, handle_signals=False,
                               shutdown_timeout=1.0)
        try:
            loop.run_until_complete(runner.setup())
            self._stop, self._news = asyncio.Event(), asyncio.Event()
            site = web.TCPSite(runner, self.address.host, self.address.port)
            loop.run_until_complete(site.start())
            self.port = int(runner.addresses[0][1])
        except BaseException as e:  # noqa: BLE001 - handed to start()'s caller
            self._error = e
            loop.run_until_complete(runner.cleanup())
            loop.close()
            self._ready.set()
            return
        self.latest.listen(self._poke)
        self._ready.set()
        try:
            loop.run_until_complete(self._stop.wait())
        finally:
            self.latest.unlisten(self._poke)
            self._wake()  # the long polls answer now
            loop.run_until_complete(runner.cleanup())
            rest = asyncio.all_tasks(loop)  # connections still open (a frozen client)
            for task in rest:
                task.cancel()
            loop.run_until_complete(asyncio.gather(*rest, return_exceptions=True))
            loop.close()

    def _poke(self) -> None:
        """From the publisher's thread: wake the long polls (never blocks)."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._wake)

    def _wake(self) -> None:
        news, self._news = self._news, asyncio.Event()
        if news is not None:
            news.set()

    def _app(self):
        from aiohttp import web

        headers = {"Cache-Control": "no-store", "X-Content-Type-Options": "nosniff",
                   "Referrer-Policy": "no-referrer"}
        img = "'self' data:"
        if self.tiles:
            from urllib.parse import urlsplit

            u = urlsplit(self.tiles.replace("{", "").replace("}", ""))
            img += f" {u.scheme}://{u.netloc}"
        csp = ("default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; "
               f"img-src {img}; connect-src 'self'; base-uri 'none'; form-action 'none'; "
               "frame-ancestors 'none'")

        @web.middleware
        async def guard(request, handler):
            if self.token is not None and not self._authorised(request):
                return web.Response(status=401, text="401: this live map needs its token: "
                                    "open the URL the agent printed at start (…/?token=…)\n",
                                    headers=headers)
            if self.token is None and not is_loopback(_hostname(request.host)):
                # loopback without a token: only pages that name a loopback host (no web
                # page elsewhere reading it through a rebound DNS name)
                return web.Response(status=403, text="403: open this live map as "
                                    f"http://127.0.0.1:{self.port}/\n", headers=headers)
            resp = await handler(request)
            resp.headers.update(headers)
            return resp

        page = PAGE.read_bytes()
        if self.tiles:
            page = page.replace(b"/*TILES*/null", json.dumps(self.tiles).encode())

        async def index(request):
            return web.Response(body=page, content_type="text/html", charset="utf-8",
                                headers={"Content-Security-Policy": csp})

        async def state(request):
            try:
                after = int(request.query.get("after", "-1"))
            except ValueError:
                return web.Response(status=400, text="after: give the last SEQ seen\n")
            news = self._news
            seq, body = self.latest.get()
            if seq == after and news is not None:  # nothing newer yet: wait for it
                try:
                    await asyncio.wait_for(news.wait(), self.poll_s)
                except TimeoutError:
                    pass
                seq, body = self.latest.get()
            with self._served:
                self._served_seq = max(seq, -1 if self._served_seq is None
                                       else self._served_seq)
                self._served.notify_all()
            return web.Response(body=body, content_type="application/json")

        app = web.Application(middlewares=[guard])
        app.router.add_get("/", index)
        app.router.add_get("/state", state)
        return app

    def _authorised(self, request) -> bool:
        given = request.query.get("token")
        auth = request.headers.get("Authorization", "")
        if given is None and auth.startswith("Bearer "):
            given = auth[len("Bearer "):]
        return given is not None and hmac.compare_digest(given.encode(), self.token.encode())


def _hostname(host: str) -> str:
    """The host of a Host header ('127.0.0.1:8080', '[::1]:80', 'localhost')."""
    if host.startswith("["):
        return host[1:].partition("]")[0]
    return host.rpartition(":")[0] if host.count(":") == 1 else host


def announce(server: LiveServer, stream=None) -> None:
    """Say where the live map is, and its rules, on stderr."""
    stream = stream or sys.stderr
    if server.token is None:
        print(f"live map: {server.url}  (read-only; this machine only)", file=stream)
    else:
        anywhere = server.address.host in ("0.0.0.0", "::")
        print(f"live map: {server.url}  (read-only; the page and its data need this token: "
              "give the URL only to the crew"
              + ("; open it with this machine's address in place of "
                 f"{server.address.host}" if anywhere else "") + ")", file=stream)
    stream.flush()


# ---- for the command line -------------------------------------------------------------------
def check_tiles(url: str | None, flag: str = "--live-tiles") -> str | None:
    """A map-tile URL template (http(s), with {z}, {x} and {y}) or None; ValueError else."""
    if url is None:
        return None
    if not url.startswith(("http://", "https://")) or not all(
            k in url for k in ("{z}", "{x}", "{y}")):
        raise ValueError(f"{flag} {url!r}: give an http(s) tile URL template with {{z}}, "
                         "{x} and {y}, e.g. https://tile.openstreetmap.org/{z}/{x}/{y}.png "
                         "(the map needs none: without it the page draws the local frame)")
    return url


class LiveSession:
    """A started live map for a command: its server (bound, announced) and the site it
    draws. `display(inner)`: the mission's display with the live feed added."""

    def __init__(self, server: LiveServer, site: Site) -> None:
        self.server, self.site = server, site

    @property
    def latest(self) -> Latest:
        return self.server.latest

    def display(self, inner=None) -> Displays:
        return Displays(inner, LiveFeed(self.latest, self.site))

    def stop(self, linger_s: float = 5.0) -> None:
        """Stop serving, once the pages that were watching have the last snapshot (the
        end), waiting at most `linger_s` (wall) for them."""
        if linger_s > 0:
            self.server.wait_served(self.latest.get()[0], linger_s)
        self.server.stop()


def start_session(spec: str, cfg: Config, tiles: str | None = None, *, flag: str = "--live",
                  stream=None) -> LiveSession:
    """Parse `spec` ([HOST:]PORT), bind the server and say where it is. ValueError (a bad
    address or tile URL) or OSError (cannot listen there), each naming the flag."""
    address = parse_address(spec, flag)
    tiles = check_tiles(tiles)
    server = LiveServer(Latest(), address, tiles=tiles)
    try:
        server.start()
    except OSError as e:
        raise OSError(f"{flag} {spec}: cannot listen on {address.host}:{address.port} "
                      f"({e.strerror or e}); choose another port (0: any free one) or "
                      "host") from None
    announce(server, stream)
    return LiveSession(server, Site.of(cfg, tiles))
