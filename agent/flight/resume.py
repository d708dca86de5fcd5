"""Surviving an agent restart: the checkpoint written after every step of the loop, and
`--resume`, which continues the mission recorded in a run directory.

The checkpoint (agent.io.checkpoint) holds the counters and the plan; the estimator is
rebuilt by replaying every logged reading and wind window (`Search.replay`, the same as
`agent localize` on the log).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from agent.flight.interrupts import MissionEnd
from agent.io.checkpoint import read_checkpoint, write_checkpoint
from agent.io.flightlog import read_flightlog
from agent.search import Search

if TYPE_CHECKING:
    from agent.mission import Mission


def checkpoint(m: Mission) -> None:
    """Write the mission's counters and plan to RUN/checkpoint.json."""
    p, c = m.progress, m.cockpit
    write_checkpoint(m.run_dir, {
        "iteration": p.iteration, "distance_m": p.distance_m, "t_takeoff_s": p.t_takeoff_s,
        "path": [list(x) for x in p.path], "waypoints": [list(x) for x in p.waypoints],
        "map_history": [list(map(float, x)) for x in m.search.map_history],
        "queue": [list(x) for x in m.queue],
        "pending": None if m.pending is None else [list(m.pending[0]), m.pending[1]],
        "home_abs_alt_m": c.home_abs_alt,
        "home_en": None if c.home_en is None else list(c.home_en),
        "breaches": c.breaches,
        "n_readings": 0 if m.search.ogs is None else m.search.ogs.n,
        "own_modes": sorted(c.owner.own),
    })


def restore(m: Mission) -> None:
    """Resume: the vehicle must be airborne in the mode the agent itself left it in (as
    checkpointed); the counters and plan come from the checkpoint, the estimator from
    replaying every logged reading."""
    c = m.cockpit
    snap = c.snapshot()
    if not snap.state.in_air:
        raise MissionEnd("resume_refused", "the vehicle is not airborne; a mission is "
                         "resumed only in the air", command_end=False)
    cp = read_checkpoint(m.run_dir) or {}
    own = frozenset(cp.get("own_modes") or ())
    search = c.expect("search")
    mode = snap.mode
    if not own or mode not in own or mode not in search:
        raise MissionEnd("resume_refused", f"the vehicle is in {mode}, not in the mode the "
                         f"agent left it in ({'/'.join(sorted(own)) or 'none recorded'}); "
                         "the pilot or the autopilot has it", command_end=False)
    c.owner.own, c.owner.active = own, True
    records, torn = read_flightlog(m.run_dir / "flight.jsonl")
    p = m.progress
    p.iteration = int(cp.get("iteration", 0))
    p.distance_m = float(cp.get("distance_m", 0.0))
    p.t_takeoff_s = cp.get("t_takeoff_s", c.now())
    p.path = [tuple(x) for x in cp.get("path", [])] or [c.here()]
    p.waypoints = [tuple(x) for x in cp.get("waypoints", [])]
    if "queue" in cp:
        m.queue = [tuple(x) for x in cp["queue"]]
    pend = cp.get("pending")
    m.pending = None if pend is None else (tuple(pend[0]), bool(pend[1]))
    if cp.get("home_abs_alt_m") is not None:
        c.home_abs_alt = float(cp["home_abs_alt_m"])
        c.home_en = tuple(cp["home_en"])
    c.breaches = int(cp.get("breaches", 0))
    meas = replay(m, records)
    c.in_charge = True
    m.log.append("event", c.now(), kind="resumed", n_readings=len(meas),
                 torn_lines=torn, iteration=p.iteration, mode=mode,
                 pending=None if m.pending is None else list(m.pending[0]))
    checkpoint(m)


def replay(m: Mission, records: list[dict]):
    """The search rebuilt from every logged reading and wind window (resume, or a result
    for a run resumed without reaching the vehicle); returns the readings."""
    m.search, meas = Search.replay(m.cfg, records, m.backend)
    cp = read_checkpoint(m.run_dir) or {}
    if "map_history" in cp:
        m.search.map_history = [tuple(x) for x in cp["map_history"]]
    m.progress.post = m.search.post
    return meas
