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

from agent.io.config import Config
from agent.io.live_replay import replay, replay_estimates
from agent.io.live_server import LiveAddress, LiveServer, announce, parse_address
from agent.io.live_snapshot import (
    Displays,
    FlightView,
    Latest,
    LiveFeed,
    Site,
    build_snapshot,
    encode_posterior,
    snapshot_bytes,
)

# the live map's parts, importable from here as the commands and tests use them
__all__ = [
    "Displays", "FlightView", "Latest", "LiveAddress", "LiveFeed", "LiveServer", "LiveSession",
    "Site", "announce", "build_snapshot", "check_tiles", "encode_posterior", "parse_address",
    "replay", "replay_estimates", "snapshot_bytes", "start_session",
]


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
