"""The live map's server and data (agent.io.live), without a browser (that is
tests/test_live_browser.py): the address and token rules, read-only routes, the long poll,
the snapshot of a real mission, a frozen or vanished client costing the flight nothing (the
same lockstep mission gives the same result.json and log with and without them), and
`agent replay` reproducing each estimate update the flight logged.

Loopback only; every server gets a free port from the kernel (port 0) and is stopped.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import io
import json
import socket
import threading
import urllib.error
import urllib.request

import numpy as np
import pytest
import yaml

from agent.cli import main as cli_main
from agent.io.live import (
    FlightView,
    Latest,
    LiveAddress,
    LiveServer,
    Site,
    announce,
    build_snapshot,
    encode_posterior,
    parse_address,
    replay,
    replay_estimates,
    start_session,
)
from agent.mission import Mission
from sim_harness.sitl import agent_command
from sim_harness.sitl import main as sitl_main
from tests.helpers import fly, make_cfg, make_vehicle, of_type


def _get(url: str, **headers) -> tuple[int, bytes]:
    req = urllib.request.Request(url, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _send(url: str, method: str) -> int:
    req = urllib.request.Request(url, method=method, data=b"x" if method != "DELETE" else None)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


@contextlib.contextmanager
def serving(latest: Latest | None = None, **kw):
    server = LiveServer(latest or Latest(), LiveAddress("127.0.0.1", 0), **kw)
    server.start()
    try:
        yield server
    finally:
        server.stop()


# ---- address and token -------------------------------------------------------------------
def test_address_defaults_to_loopback_and_other_hosts_need_a_token() -> None:
    a = parse_address("8080")
    assert (a.host, a.port, a.token_required) == ("127.0.0.1", 8080, False)
    assert not parse_address("localhost:1").token_required
    assert not parse_address("[::1]:9000").token_required
    assert parse_address("[::1]:9000").host == "::1"
    for host in ("0.0.0.0:8080", "192.168.1.20:8080", "[::]:80", "crew-laptop:8080"):
        assert parse_address(host).token_required, host
    # a server on such an address makes its own token (not started here: loopback tests only)
    s = LiveServer(Latest(), parse_address("0.0.0.0:0"))
    assert s.token and len(s.token) >= 16
    assert LiveServer(Latest(), parse_address("0.0.0.0:0")).token != s.token
    assert LiveServer(Latest(), parse_address("0")).token is None
    for bad in ("", "x", "80:", "host:99999", "::1:80", "[::1]80", "-1"):
        with pytest.raises(ValueError, match="--live"):
            parse_address(bad)


def test_a_request_without_the_token_is_refused() -> None:
    latest = Latest()
    latest.publish(3, b'{"seq":3}')
    with serving(latest, token="s3cret-token-abc") as srv:
        base = f"http://127.0.0.1:{srv.port}"
        for path in ("/", "/state", "/state?token=wrong", "/?token=s3cret-token-ab"):
            status, body = _get(base + path)
            assert status == 401, path
            assert b"token" in body and b"seq" not in body
        assert _get(base + "/state", Authorization="Bearer nope")[0] == 401
        assert _get(base + "/state?token=s3cret-token-abc") == (200, b'{"seq":3}')
        assert _get(base + "/state", Authorization="Bearer s3cret-token-abc")[0] == 200
        status, page = _get(base + "/?token=s3cret-token-abc")
        assert status == 200 and b"<canvas" in page
        out = io.StringIO()
        announce(srv, out)
        assert srv.url in out.getvalue() and "token" in out.getvalue()
        assert srv.url.endswith("?token=s3cret-token-abc")


# ---- read-only, self-contained, the long poll ---------------------------------------------------
def test_read_only_routes_and_a_self_contained_page() -> None:
    with serving() as srv:
        base = f"http://127.0.0.1:{srv.port}"
        for path in ("/", "/state"):
            for method in ("POST", "PUT", "DELETE", "PATCH"):
                assert _send(base + path, method) == 405, (method, path)
        assert _get(base + "/command")[0] == 404
        # loopback without a token: a page naming another host (DNS rebinding) is refused
        assert _get(base + "/state", Host="evil.example")[0] == 403
        assert _get(base + "/state?after=5", Host=f"localhost:{srv.port}")[0] == 200
        status, page = _get(base + "/")
        assert status == 200
        text = page.decode()
        # nothing fetched from elsewhere: no absolute URL in any src/href/fetch, and the
        # browser is told so (connect-src 'self', no default source)
        assert "http://" not in text and "https://" not in text and "//cdn" not in text
        with urllib.request.urlopen(base + "/") as r:
            csp = r.headers["Content-Security-Policy"]
        assert "default-src 'none'" in csp and "connect-src 'self'" in csp
        assert "img-src 'self' data:" in csp
    # the server only knows the holder: its routes are GET (and HEAD) only
    app = LiveServer(Latest(), LiveAddress("127.0.0.1", 0))._app()
    assert {r.method for r in app.router.routes()} <= {"GET", "HEAD"}


def test_tiles_only_when_asked_for() -> None:
    url = "https://tile.example.org/{z}/{x}/{y}.png"
    with serving(tiles=url) as srv:
        with urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/") as r:
            page, csp = r.read().decode(), r.headers["Content-Security-Policy"]
    assert f"const TILES = {json.dumps(url)};" in page and "https://tile.example.org" in csp
    with serving() as srv:  # by default: none
        with urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/") as r:
            page, csp = r.read().decode(), r.headers["Content-Security-Policy"]
    assert "const TILES = /*TILES*/null;" in page and "tile.example" not in csp


def test_long_poll_answers_at_a_publish_and_publish_never_waits() -> None:
    latest = Latest()
    with serving(latest, poll_s=30.0) as srv:
        url = f"http://127.0.0.1:{srv.port}/state?after="
        latest.publish(1, b'{"seq":1}')
        assert _get(url + "-1") == (200, b'{"seq":1}')  # newer than asked: at once
        got: list = []
        t = threading.Thread(target=lambda: got.append(_get(url + "1")))
        t.start()
        t.join(0.5)
        assert t.is_alive() and not got  # waiting: nothing newer than 1 yet
        latest.publish(2, b'{"seq":2}')
        t.join(20.0)  # the poll (30 s) answers at the publish, not at its timeout
        assert got == [(200, b'{"seq":2}')]
        # a client that asks for a seq the server never had (a restarted server): at once
        assert _get(url + "99") == (200, b'{"seq":2}')
    # publishing to a stopped server's loop neither raises nor blocks
    latest.publish(3, b'{"seq":3}')
    assert latest.get() == (3, b'{"seq":3}')


# ---- the flight's view ------------------------------------------------------------------------
def test_flight_view_says_why_each_waypoint_and_flags_faults() -> None:
    v = FlightView()
    v.feed([
        {"type": "event", "t_s": 1.0, "kind": "preflight_ok", "east_m": 20.0, "north_m": 5.0},
        {"type": "event", "t_s": 2.0, "kind": "calibration_pattern", "waypoints": []},
        {"type": "command", "t_s": 3.0, "kind": "goto", "east_m": 25.0, "north_m": 5.0},
    ])
    assert v.next["rule"] == "calibration" and "calibration" in v.next["why"]
    v.feed([{"type": "reading", "t_s": 10.0 + i, "east_m": 30.0, "north_m": 14.0,
             "gas": g} for i, g in enumerate([420.0, 440.0, 460.0])])
    v.feed([{"type": "posterior", "t_s": 14.0, "iteration": 0, "map_east_m": 12.0,
             "map_north_m": 22.0, "area50_m2": 40.0, "area95_m2": 200.0, "p_leak": 0.9,
             "status": "leak_detected", "release_rate": 1.0, "n_readings": 3},
            {"type": "command", "t_s": 15.0, "kind": "goto", "east_m": 30.0, "north_m": 28.0}])
    assert v.next["rule"] == "start" and v.next["why"] == "start waypoint 1"
    v.feed([{"type": "plan", "t_s": 20.0, "rule": "info", "east_m": 20.0, "north_m": 40.0,
             "expected_gain_nats": 0.5}])
    assert v.hovers == [[30.0, 14.0, 440.0, 460.0, 3, 0]] and v.updates == 1
    assert v.track == [[20.0, 5.0], [30.0, 14.0]]
    assert v.next["rule"] == "info" and v.next["sent"] is False and "0.50 nats" in v.next["why"]
    v.feed([{"type": "command", "t_s": 21.0, "kind": "goto", "east_m": 20.0, "north_m": 35.0}])
    assert v.next["sent"] and "clipped" in v.next["why"] and v.next["north_m"] == 35.0
    v.feed([{"type": "event", "t_s": 30.0, "kind": "fence_return", "at": [0, 0], "to": [1, 1]},
            {"type": "command", "t_s": 31.0, "kind": "goto", "east_m": 1.0, "north_m": 1.0}])
    assert v.next["why"] == "back inside the fence"
    v.feed([{"type": "event", "t_s": 32.0, "kind": "link_lost", "mode": "OFFBOARD"},
            {"type": "event", "t_s": 40.0, "kind": "end", "reason": "link_error",
             "message": "gone"}])
    assert v.next is None
    faults = [e["text"] for e in v.events if e["fault"]]
    assert any("fence return" in t for t in faults) and any("link lost" in t for t in faults)
    assert any("link_error" in t for t in faults)
    assert not any(e["fault"] for e in v.events if "estimate" in e["text"])
    assert v.end["reason"] == "link_error" and v.end["fault"]


# ---- a real mission ----------------------------------------------------------------------------
def mission_cfg():  # the test mission: the start pattern and 4 planned hovers
    return make_cfg(flight={"max_iterations": 4})


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory) -> dict:
    """The lockstep test mission without the live map."""
    cfg = mission_cfg()
    run_dir = tmp_path_factory.mktemp("plain")
    result, records, _ = fly(cfg, make_vehicle(cfg), run_dir)
    return {"cfg": cfg, "dir": run_dir, "result": result, "records": records}


class Recording(Latest):
    """A holder that also keeps every snapshot published (for the test to read)."""

    def __init__(self) -> None:
        super().__init__()
        self.all: list[dict] = []

    def publish(self, seq: int, body: bytes) -> None:
        super().publish(seq, body)
        self.all.append(json.loads(body))


def _frozen_clients(port: int) -> list[socket.socket]:
    """Clients that never read (a pipeline of snapshot requests filling the socket), that
    stall half-way through a request, and that leave in the middle of a long poll."""
    socks = []
    s = socket.create_connection(("127.0.0.1", port))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
    s.sendall(b"GET /state HTTP/1.1\r\nHost: x\r\n\r\n" * 200 + b"GET / HTTP/1.1\r\n")
    socks.append(s)
    s = socket.create_connection(("127.0.0.1", port))
    s.sendall(b"GET /state?after=-1 HTTP/1.1\r\nHo")
    socks.append(s)
    for _ in range(3):  # a long poll, then gone
        s = socket.create_connection(("127.0.0.1", port))
        s.sendall(b"GET /state?after=100000 HTTP/1.1\r\nHost: x\r\n\r\n")
        s.close()
    return socks


@pytest.fixture(scope="module")
def live_run(tmp_path_factory) -> dict:
    """The same mission with the live map served, frozen and vanished clients on it."""
    cfg = mission_cfg()
    run_dir = tmp_path_factory.mktemp("live")
    latest = Recording()
    err = io.StringIO()
    srv = LiveServer(latest, LiveAddress("127.0.0.1", 0))
    srv.start()
    socks = _frozen_clients(srv.port)
    from agent.io.live import LiveFeed

    feed = LiveFeed(latest, Site.of(cfg), stream=err)
    try:
        mission = Mission(cfg, make_vehicle(cfg), run_dir, display=feed, poll_s=0.001)
        result = asyncio.run(mission.run())
        socks += _frozen_clients(srv.port)  # more of them at the end
        status, body = _get(f"http://127.0.0.1:{srv.port}/state")  # still serving
    finally:
        for s in socks:
            s.close()
        srv.stop()
    records = [json.loads(x) for x in (run_dir / "flight.jsonl").read_text().splitlines()]
    return {"cfg": cfg, "dir": run_dir, "result": result, "records": records,
            "snaps": latest.all, "final": (status, body), "err": err.getvalue(),
            "feed": feed}


def _comparable(records: list[dict]) -> list[dict]:
    """The log without its wall-clock fields (the record's `wall`, the JIT warm-up time)."""
    out = []
    for r in records:
        r = {k: v for k, v in r.items() if k != "wall"}
        if r.get("kind") == "warm_up":
            r.pop("seconds", None)
        out.append(r)
    return out


@pytest.mark.timeout(300)  # a mission that waited for its frozen clients would never end
def test_a_frozen_or_vanished_client_costs_the_flight_nothing(plain_run, live_run) -> None:
    assert live_run["feed"].errors == 0 and live_run["err"] == ""
    plain = json.loads((plain_run["dir"] / "result.json").read_text())
    live = json.loads((live_run["dir"] / "result.json").read_text())
    assert live == plain
    assert _comparable(live_run["records"]) == _comparable(plain_run["records"])
    # ... while the server kept serving the others: the end, as published last
    status, body = live_run["final"]
    final = json.loads(body)
    assert status == 200 and final == live_run["snaps"][-1]
    assert final["phase"] == "done" and final["end"]["reason"] == plain["end_reason"]


def test_snapshots_follow_every_estimate_update(live_run) -> None:
    snaps, records = live_run["snaps"], live_run["records"]
    assert [s["seq"] for s in snaps] == list(range(1, len(snaps) + 1))
    posts = of_type(records, "posterior")
    # every update is published, in order, with the posterior's own values
    firsts = {}
    for s in snaps:
        firsts.setdefault(s["updates"], s)
    assert sorted(firsts) == list(range(len(posts) + 1))
    for k, rec in enumerate(posts, start=1):
        est = firsts[k]["estimate"]
        for key in ("map_east_m", "map_north_m", "p_leak", "area95_m2", "area50_m2"):
            assert est[key] == pytest.approx(rec[key], rel=1e-9, abs=1e-12), key
        g = est["grid"]
        img = np.frombuffer(base64.b64decode(g["image"]), np.uint8).reshape(
            g["n_north"], g["n_east"])
        reg = np.frombuffer(base64.b64decode(g["regions"]), np.uint8).reshape(img.shape)
        # the MAP's cell is the brightest, and it is inside the 50% region
        j = round((rec["map_east_m"] - g["east0_m"]) / g["spacing_m"])
        i = round((rec["map_north_m"] - g["north0_m"]) / g["spacing_m"])
        assert img[i, j] == 255 and reg[i, j] == 2
        assert img.min() < 255
        # the regions' areas are the logged credible areas
        cell = g["spacing_m"] ** 2
        assert (reg >= 1).sum() * cell == pytest.approx(rec["area95_m2"])
        assert (reg == 2).sum() * cell == pytest.approx(rec["area50_m2"])
    last = snaps[-1]
    result = live_run["result"]
    assert last["end"]["reason"] == result["end_reason"]
    assert last["end"]["source"]["east_m"] == result["source"]["east_m"]
    readings = of_type(records, "reading")
    assert sum(h[4] for h in last["hovers"]) == len(readings)
    assert max(h[3] for h in last["hovers"]) == max(r["gas"] for r in readings)
    assert last["wind"]["east_mps"] == pytest.approx(of_type(records, "wind")[-1]["east_mps"])
    assert last["next"] is None  # the end: no next waypoint
    # after each plan, the next waypoint and why are the plan's
    plans = of_type(records, "plan")
    planned = [s["next"] for s in snaps if s["phase"] == "fly" and s["next"]
               and s["next"]["rule"] not in ("start", "calibration")]
    assert planned and {p["rule"] for p in planned} <= {p["rule"] for p in plans}
    assert all(p["why"] for p in planned)
    assert len(last["track"]) == 1 + len(posts)  # the take-off point and every hover


def test_encode_posterior_matches_the_credible_masks(live_run) -> None:
    cfg, records = live_run["cfg"], live_run["records"]
    (_, post), *_ = list(replay_estimates(cfg, records))[-1:]
    g = encode_posterior(post)
    reg = np.frombuffer(base64.b64decode(g["regions"]), np.uint8).reshape(post.grid.shape)
    assert np.array_equal(reg >= 1, post.credible_mask(0.95))
    assert np.array_equal(reg == 2, post.credible_mask(0.5))
    img = np.frombuffer(base64.b64decode(g["image"]), np.uint8).reshape(post.grid.shape)
    expect = np.round(255 * np.sqrt(post.posterior / post.posterior.max()))
    assert np.array_equal(img, expect.astype(np.uint8))
    # pure: the same inputs, the same snapshot
    v = FlightView()
    v.feed(records)
    a = build_snapshot(7, Site.of(cfg), v, post, published_wall=1.0)
    assert a == build_snapshot(7, Site.of(cfg), v, post, published_wall=1.0)
    assert a["estimate"]["grid"] == g


def test_replay_reproduces_each_estimate_update(live_run) -> None:
    cfg, records = live_run["cfg"], live_run["records"]
    latest = Recording()
    n = replay(records, cfg, latest, Site.of(cfg), interval_s=0.0)
    snaps = latest.all
    assert n == len(snaps) and all(s["mode"] == "replay" for s in snaps)
    posts = of_type(records, "posterior")
    firsts = {}
    for s in snaps:
        firsts.setdefault(s["updates"], s)
    assert sorted(k for k in firsts if k) == list(range(1, len(posts) + 1))
    for k, rec in enumerate(posts, start=1):
        est = firsts[k]["estimate"]  # re-derived from the readings, not copied
        for key in ("map_east_m", "map_north_m", "p_leak", "area95_m2"):
            assert est[key] == pytest.approx(rec[key], rel=1e-6, abs=1e-9), (k, key)
    # the end as the live page showed it
    live_end = live_run["snaps"][-1]
    assert snaps[-1]["end"] == live_end["end"] and snaps[-1]["phase"] == "done"
    assert snaps[-1]["estimate"]["grid"] == live_end["estimate"]["grid"]
    assert snaps[-1]["hovers"] == live_end["hovers"]


# ---- the command line ---------------------------------------------------------------------------
def test_agent_replay_command_serves_and_exits(live_run, capsys) -> None:
    rc = cli_main(["replay", str(live_run["dir"]), "--live", "127.0.0.1:0", "--interval", "0",
                   "--once"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "live map: http://127.0.0.1:" in err and "read-only" in err
    assert f"{len(of_type(live_run['records'], 'posterior'))} estimate update(s)" in err


def test_live_bad_input_exit_2(tmp_path, live_run, capsys) -> None:
    rc = cli_main(["replay", str(live_run["dir"]), "--live", "nope", "--once"])
    assert rc == 2 and "--live 'nope'" in capsys.readouterr().err
    rc = cli_main(["replay", str(tmp_path), "--live", "0", "--once"])
    assert rc == 2 and "flight.jsonl" in capsys.readouterr().err
    rc = cli_main(["replay", str(live_run["dir"]), "--live", "0", "--live-tiles", "x.png"])
    assert rc == 2 and "--live-tiles" in capsys.readouterr().err
    with socket.socket() as busy:  # a port already taken: said before anything is logged
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        site = tmp_path / "site.yaml"
        site.write_text(yaml.safe_dump(make_cfg().to_dict()))
        run = tmp_path / "run"
        rc = cli_main(["fly", "--config", str(site), "--url", "udpin://127.0.0.1:1",
                       "--run-dir", str(run), "--live", f"127.0.0.1:{port}", "--quiet"])
        err = capsys.readouterr().err
        assert rc == 2 and f"--live 127.0.0.1:{port}: cannot listen" in err
        assert not (run / "flight.jsonl").exists()
    rc = cli_main(["fly", "--config", str(site), "--url", "udpin://127.0.0.1:1",
                   "--run-dir", str(run), "--live-tiles", "https://t/{z}/{x}/{y}.png"])
    assert rc == 2 and "give --live" in capsys.readouterr().err
    assert sitl_main(["--live", "host:port"]) == 2
    assert "--live 'host:port'" in capsys.readouterr().err
    assert agent_command("s.yaml", 5, "d", live="0")[-3:] == ["--live", "0", "--quiet"]
    assert "--live" not in agent_command("s.yaml", 5, "d")


def test_start_session_announces_loopback_without_a_token() -> None:
    out = io.StringIO()
    sess = start_session("127.0.0.1:0", make_cfg(), stream=out)
    try:
        assert sess.server.token is None
        assert out.getvalue().startswith(f"live map: http://127.0.0.1:{sess.server.port}/ ")
        assert _get(f"http://127.0.0.1:{sess.server.port}/state?after=5")[0] == 200
    finally:
        sess.stop()


def test_agent_fly_live_serves_to_the_end_then_stops(tmp_path, monkeypatch, capsys) -> None:
    """`agent fly --live` on a link that never answers (a short connect timeout): the page's
    long poll gets every snapshot to the end (the mission ended, its reason), then the
    server stops: its port refuses, its thread is gone."""
    import agent.io.live as live_mod

    site = tmp_path / "site.yaml"
    site.write_text(yaml.safe_dump(make_cfg(link={"connect_timeout_s": 1.0}).to_dict()))
    seen: list[dict] = []
    servers: list[LiveServer] = []

    def watch(server: LiveServer) -> None:  # a page: long polls until the server is gone
        after = -1
        while True:
            try:
                status, body = _get(f"http://127.0.0.1:{server.port}/state?after={after}")
            except OSError:
                return
            snap = json.loads(body)
            if snap is not None and snap["seq"] != after:
                seen.append(snap)
                after = snap["seq"]

    watchers: list[threading.Thread] = []
    real_announce = live_mod.announce

    def announce_and_watch(server, stream=None):
        real_announce(server, stream)
        servers.append(server)
        watchers.append(threading.Thread(target=watch, args=(server,), daemon=True))
        watchers[-1].start()

    monkeypatch.setattr(live_mod, "announce", announce_and_watch)
    port = socket.socket()
    port.bind(("127.0.0.1", 0))
    udp = port.getsockname()[1]
    port.close()
    rc = cli_main(["fly", "--config", str(site), "--url", f"udpin://127.0.0.1:{udp}",
                   "--run-dir", str(tmp_path / "run"), "--live", "127.0.0.1:0", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1 and f"live map: http://127.0.0.1:{servers[0].port}/ " in err
    watchers[0].join(30.0)
    assert not watchers[0].is_alive()
    assert seen and seen[-1]["phase"] == "done"
    assert seen[-1]["end"]["reason"] == "link_error" and seen[-1]["end"]["fault"]
    assert [s["seq"] for s in seen] == sorted({s["seq"] for s in seen})
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", servers[0].port), timeout=5).close()
    assert not [t for t in threading.enumerate() if t.name == "live-map"]
