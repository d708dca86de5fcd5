"""The live map in a real browser: Debian's headless Chromium, driven through its
chromedriver by selenium, on the page of a running lockstep mission (the in-process
vehicle of tests/helpers.py).

Event-driven, not timed against the machine: the mission publishes each snapshot into a
holder that, at each estimate update and at the end, holds the mission (its vehicle clock
stands still in lockstep) until the page shows that snapshot's sequence number, and fails
the update if that takes over 2 s of wall time from the publish. The page reports its
render time (`window.liveRendered`); its delay from the server's publish time is checked
against the same 2 s. Then the end state on the page is checked against result.json.

Chromium and chromedriver come from Debian (`make browser`, which `make test` runs); without
them the test skips, except under CI (CI=true or GASLEAK_REQUIRE_SITL=1), where it fails.
Loopback only, a free port from the kernel; the browser and the server are stopped.
"""

from __future__ import annotations

import asyncio
import http.server
import json
import math
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

import pytest

from agent.io.live import (
    FlightView,
    Latest,
    LiveAddress,
    LiveFeed,
    LiveServer,
    Site,
    build_snapshot,
    snapshot_bytes,
)
from agent.mission import Mission
from tests.helpers import make_cfg, make_vehicle, of_type

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1300,1000")
LIMIT_S = 2.0  # an estimate update must be on the page within this (wall) of its publish


def _required() -> bool:
    return os.environ.get("CI") == "true" or os.environ.get("GASLEAK_REQUIRE_SITL") == "1"


@pytest.fixture(scope="module")
def browser():
    missing = [str(p) for p in (CHROMIUM, CHROMEDRIVER) if not p.exists()]
    if missing:
        msg = (f"{', '.join(missing)} missing: `make browser` installs Debian's chromium "
               "and chromium-driver")
        if _required():
            pytest.fail(msg + " (required under CI)")
        pytest.skip(msg)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="live-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for flag in FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--user-data-dir={profile}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    t0 = time.monotonic()
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=opts)
    print(f"\nchromium started in {time.monotonic() - t0:.1f} s")
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
        proc = driver.service.process
        assert proc is None or proc.poll() is not None  # chromedriver (and chromium) gone


class PageGate(Latest):
    """Publishes, then at each estimate update and at the end waits (holding the mission)
    until the page shows the snapshot; records what the page showed and how long it took."""

    def __init__(self, driver) -> None:
        super().__init__()
        self.driver = driver
        self.updates = 0
        self.shown: list[dict] = []
        self.late: list[str] = []

    def publish(self, seq: int, body: bytes) -> None:
        super().publish(seq, body)
        snap = json.loads(body)
        if snap["updates"] == self.updates and snap["end"] is None:
            return
        self.updates = snap["updates"]
        t0 = time.time()
        while True:
            got = self.driver.execute_script(
                "const r = window.liveRendered; return r ? [r.seq, r.rendered_wall, "
                "document.getElementById('update').textContent, "
                "document.getElementById('mapest').textContent, "
                "document.getElementById('pleak').textContent] : null;")
            if got is not None and got[0] == seq:
                break
            if time.time() - t0 > LIMIT_S:
                self.late.append(f"snapshot {seq} (update {snap['updates']}) not on the page "
                                 f"within {LIMIT_S} s; the page shows {got}")
                return
            time.sleep(0.01)
        waited = time.time() - t0
        self.shown.append({"seq": seq, "snap": snap, "waited_s": waited,
                           "delay_s": got[1] - snap["published_wall"], "update": got[2],
                           "map": got[3], "p_leak": got[4]})


def test_the_page_shows_every_estimate_update_and_the_end(browser, tmp_path) -> None:
    cfg = make_cfg(flight={"max_iterations": 2})  # 4 updates: the start pattern, 2 planned
    gate = PageGate(browser)
    server = LiveServer(gate, LiveAddress("127.0.0.1", 0))
    server.start()
    try:
        browser.get(server.url)
        assert browser.title == "gas-leak search: live map"
        feed = LiveFeed(gate, Site.of(cfg))
        mission = Mission(cfg, make_vehicle(cfg), tmp_path / "run", display=feed,
                          poll_s=0.001)
        result = asyncio.run(mission.run())
        end_text = browser.find_element("id", "end").text
        end_reason = browser.find_element("id", "end").get_attribute("data-reason")
        status_text = browser.find_element("id", "status").text
        events = [li.text for li in browser.find_elements("css selector", "#events li")]
        log = browser.get_log("browser")
        resources = browser.execute_script(
            "return performance.getEntriesByType('resource').map(e => e.name);")
    finally:
        server.stop()
    assert feed.errors == 0
    assert not gate.late, gate.late
    records = [json.loads(x) for x in (tmp_path / "run" / "flight.jsonl").read_text()
               .splitlines()]
    posts = of_type(records, "posterior")
    # every estimate update was shown, each within the limit of its publish
    shown = [s for s in gate.shown if s["snap"]["end"] is None]
    assert [s["snap"]["updates"] for s in shown] == list(range(1, len(posts) + 1))
    for s, rec in zip(shown, posts, strict=True):
        assert s["waited_s"] <= LIMIT_S and s["delay_s"] <= LIMIT_S
        assert s["update"] == str(s["snap"]["updates"])
        assert s["map"].startswith(f"({rec['map_east_m']:.1f}, {rec['map_north_m']:.1f}) m")
        assert s["p_leak"] == f"{rec['p_leak']:.3f}"
    # and the end
    assert gate.shown[-1]["snap"]["end"] is not None
    assert end_reason == result["end_reason"]
    assert f"mission ended: {result['end_reason']}" in end_text
    src = result["source"]
    assert f"leak at ({src['east_m']:.1f}, {src['north_m']:.1f}) m" in end_text
    assert status_text.startswith("leak detected: MAP")
    reason = result["end_reason"]
    assert ("CONVERGED" if reason == "converged" else f"mission ended: {reason}") in events[0]
    # no script error, nothing fetched from anywhere but this server
    assert not [e for e in log if e["level"] == "SEVERE"], log
    assert all(r.startswith(f"http://127.0.0.1:{server.port}/") for r in resources), resources
    assert len(shown) >= 4
    delays = [s["delay_s"] for s in gate.shown]
    print(f"\npublish -> render: max {max(delays):.3f} s, median "
          f"{sorted(delays)[len(delays) // 2]:.3f} s over {len(delays)} updates")


# a 1x1 PNG, the tile every request gets
PNG = bytes.fromhex("89504e470d0a1a0a0000000d49484452000000010000000108060000001f15c489"
                    "0000000d4944415478da63f8cfc0f01f0005000201f3b8a6a20000000049454e44ae426082")


def test_map_tiles_only_when_asked_for_and_where_the_site_is(browser) -> None:
    """--live-tiles: the page asks the tile server for the tiles under the site (web
    mercator z/x/y: the one holding the site's centre among them), and nothing else."""
    asked: list[str] = []

    class Tiles(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - http.server's name
            asked.append(self.path)
            self.send_response(200)
            self.send_header("Content-Type", "image/png")
            self.send_header("Content-Length", str(len(PNG)))
            self.end_headers()
            self.wfile.write(PNG)

        def log_message(self, *a):
            pass

    tiles = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Tiles)
    t = threading.Thread(target=tiles.serve_forever, daemon=True)
    t.start()
    cfg = make_cfg()
    url = f"http://127.0.0.1:{tiles.server_address[1]}/{{z}}/{{x}}/{{y}}.png"
    latest = Latest()
    site = Site.of(cfg, url)
    latest.publish(1, snapshot_bytes(build_snapshot(1, site, FlightView())))
    server = LiveServer(latest, LiveAddress("127.0.0.1", 0), tiles=url)
    server.start()
    try:
        browser.get(server.url)
        t0 = time.time()
        while not asked and time.time() - t0 < 10:
            time.sleep(0.05)
        seq = browser.execute_script("return document.body.dataset.seq;")
    finally:
        server.stop()
        tiles.shutdown()
        tiles.server_close()
    assert seq == "1" and asked
    zxy = [tuple(int(x) for x in p.strip("/").removesuffix(".png").split("/")) for p in asked]
    (z,) = {z for z, _, _ in zxy}
    assert 14 <= z <= 21  # a 50 m site on a ~900 px canvas: metres per pixel ~0.1
    lat = cfg.site.origin.lat + math.degrees(20.0 / 6378137.0)  # the site's centre (20, 20)
    lon = cfg.site.origin.lon + math.degrees(20.0 / (6378137.0 * math.cos(
        math.radians(cfg.site.origin.lat))))
    n = 2 ** z
    x = int((lon + 180) / 360 * n)
    r = math.radians(lat)
    y = int((1 - math.log(math.tan(r) + 1 / math.cos(r)) / math.pi) / 2 * n)
    assert (z, x, y) in zxy
    # only tiles near it (the view is the fence's box, 50 m across)
    assert all(abs(tx - x) <= 2 and abs(ty - y) <= 2 for _, tx, ty in zxy)


def test_the_page_passes_its_token_and_says_when_it_has_none(browser) -> None:
    """On an address that needs the token: the page opened with the URL printed at start
    (…/?token=…) sends it with every poll and shows each new state; opened without it,
    the server refuses the page (401), saying what to open."""
    latest = Latest()
    latest.publish(1, snapshot_bytes(build_snapshot(1, Site.of(make_cfg()), FlightView())))
    server = LiveServer(latest, LiveAddress("127.0.0.1", 0), token="crew-token-123")
    server.start()
    try:
        browser.get(server.url)
        assert server.url.endswith("/?token=crew-token-123")
        _wait(lambda: browser.execute_script("return document.body.dataset.seq;") == "1")
        latest.publish(2, snapshot_bytes(build_snapshot(2, Site.of(make_cfg()), FlightView())))
        _wait(lambda: browser.execute_script("return document.body.dataset.seq;") == "2")
        browser.get(f"http://127.0.0.1:{server.port}/")
        assert "401" in browser.page_source and "printed at start" in browser.page_source
    finally:
        server.stop()


def _wait(cond, timeout_s: float = LIMIT_S) -> None:
    t0 = time.time()
    while not cond():
        assert time.time() - t0 <= timeout_s, "not on the page in time"
        time.sleep(0.01)
