"""A finished flight played back through the live map: the posteriors re-derived from
its log (`replay_estimates`) and the snapshots at each plan and update (`replay`)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

from agent.io.config import Config
from agent.io.live_snapshot import (
    FlightView,
    Latest,
    Site,
    build_snapshot,
    encode_posterior,
    snapshot_bytes,
)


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
    from agent.science.coarse_to_fine import online_params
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
                ogs = start_ogs(online_params(model_params(cfg)), float(meas.t_s[0]), wind,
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


