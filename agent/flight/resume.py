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


def checkpoint(mission: Mission) -> None:
    """Write the mission's counters and plan to RUN/checkpoint.json."""
    progress, cockpit = mission.progress, mission.cockpit
    write_checkpoint(mission.run_dir, {
        "iteration": progress.iteration, "distance_m": progress.distance_m,
        "t_takeoff_s": progress.t_takeoff_s, "path": [list(x) for x in progress.path],
        "waypoints": [list(x) for x in progress.waypoints],
        "map_history": [list(map(float, x)) for x in mission.search.map_history],
        "queue": [list(x) for x in mission.queue],
        "pending": (None if mission.pending is None
                    else [list(mission.pending[0]), mission.pending[1]]),
        "home_abs_alt_m": cockpit.home_abs_alt,
        "home_en": None if cockpit.home_en is None else list(cockpit.home_en),
        "breaches": cockpit.breaches,
        "n_readings": 0 if mission.search.ogs is None else mission.search.ogs.n,
        "own_modes": sorted(cockpit.owner.own),
    })


def restore(mission: Mission) -> None:
    """Resume: the vehicle must be airborne in the mode the agent itself left it in (as
    checkpointed); the counters and plan come from the checkpoint, the estimator from
    replaying every logged reading."""
    cockpit = mission.cockpit
    snap = cockpit.snapshot()
    if not snap.state.in_air:
        raise MissionEnd("resume_refused", "the vehicle is not airborne; a mission is "
                         "resumed only in the air", command_end=False)
    cp = read_checkpoint(mission.run_dir) or {}
    own = frozenset(cp.get("own_modes") or ())
    search = cockpit.expect("search")
    mode = snap.mode
    if not own or mode not in own or mode not in search:
        raise MissionEnd("resume_refused", f"the vehicle is in {mode}, not in the mode the "
                         f"agent left it in ({'/'.join(sorted(own)) or 'none recorded'}); "
                         "the pilot or the autopilot has it", command_end=False)
    cockpit.owner.own, cockpit.owner.active = own, True
    records, torn = read_flightlog(mission.run_dir / "flight.jsonl")
    progress = mission.progress
    progress.iteration = int(cp.get("iteration", 0))
    progress.distance_m = float(cp.get("distance_m", 0.0))
    progress.t_takeoff_s = cp.get("t_takeoff_s", cockpit.now())
    progress.path = [tuple(x) for x in cp.get("path", [])] or [cockpit.here()]
    progress.waypoints = [tuple(x) for x in cp.get("waypoints", [])]
    if "queue" in cp:
        mission.queue = [tuple(x) for x in cp["queue"]]
    pend = cp.get("pending")
    mission.pending = None if pend is None else (tuple(pend[0]), bool(pend[1]))
    if cp.get("home_abs_alt_m") is not None:
        cockpit.home_abs_alt = float(cp["home_abs_alt_m"])
        cockpit.home_en = tuple(cp["home_en"])
    cockpit.breaches = int(cp.get("breaches", 0))
    meas = replay(mission, records)
    cockpit.in_charge = True
    mission.log.append("event", cockpit.now(), kind="resumed", n_readings=len(meas),
                       torn_lines=torn, iteration=progress.iteration, mode=mode,
                       pending=None if mission.pending is None else list(mission.pending[0]))
    checkpoint(mission)


def replay(mission: Mission, records: list[dict]):
    """The search rebuilt from every logged reading and wind window (resume, or a result
    for a run resumed without reaching the vehicle); returns the readings."""
    cp = read_checkpoint(mission.run_dir) or {}
    mission.search, meas = Search.replay(mission.cfg, records, mission.backend,
                                         map_history=cp.get("map_history"))
    mission.progress.post = mission.search.post
    return meas
