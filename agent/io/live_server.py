"""The live map's HTTP server: where it listens (`parse_address`, `LiveAddress`), the
server itself (`LiveServer`: aiohttp in its own thread, GET routes only, a token off
loopback) and the line that says where it is (`announce`)."""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import secrets
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from agent.io.live_snapshot import Latest

PAGE = Path(__file__).with_name("live_page.html")
POLL_S = 20.0  # the longest a /state?after=SEQ request waits for news, s (wall)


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


