"""Surviving an agent restart: the checkpoint written after every step of the loop, and
`--resume`, which continues the mission recorded in a run directory.

The checkpoint (agent.io.checkpoint) holds the mission's state (`MissionState`: the
counters and the plan) and the cockpit's (`CockpitState`: home, breaches, the modes the
agent owns); the estimator is rebuilt by replaying every logged reading and wind window
(`Search.replay`, the same as `agent localize` on the log).
"""

from __future__ import annotations

from pathlib import Path

from agent.flight.cockpit import Cockpit, CockpitState
from agent.flight.interrupts import MissionEnd
from agent.flight.state import MissionState
from agent.io.checkpoint import read_checkpoint, write_checkpoint
from agent.io.config import Config
from agent.io.flightlog import read_flightlog
from agent.search import Search


def checkpoint(run_dir: Path, state: MissionState, cockpit: Cockpit, search: Search) -> None:
    """Write the mission's state, the cockpit's and the search's MAP history to
    RUN/checkpoint.json."""
    cp = state.to_checkpoint()
    write_checkpoint(run_dir, {
        **cp, "map_history": [list(map(float, x)) for x in search.map_history],
        **cockpit.saved().to_checkpoint(),
        "n_readings": 0 if search.ogs is None else search.ogs.n,
    })


def restore(run_dir: Path, cfg: Config, backend: str, state: MissionState,
            cockpit: Cockpit) -> Search:
    """Resume: the vehicle must be airborne in the mode the agent itself left it in (as
    checkpointed); `state` and the cockpit's state come from the checkpoint, the estimator
    (returned) from replaying every logged reading."""
    snap = cockpit.snapshot()
    if not snap.state.in_air:
        raise MissionEnd("resume_refused", "the vehicle is not airborne; a mission is "
                         "resumed only in the air", command_end=False)
    cp = read_checkpoint(run_dir) or {}
    saved = CockpitState.from_checkpoint(cp)
    search_modes = cockpit.expect("search")
    mode = snap.mode
    if not saved.own or mode not in saved.own or mode not in search_modes:
        raise MissionEnd("resume_refused", f"the vehicle is in {mode}, not in the mode the "
                         f"agent left it in ({'/'.join(sorted(saved.own)) or 'none recorded'}"
                         "); the pilot or the autopilot has it", command_end=False)
    cockpit.restore(saved)
    records, torn = read_flightlog(run_dir / "flight.jsonl")
    state.restore(cp, cockpit.now(), cockpit.here)
    search, meas = replay(run_dir, cfg, backend, records, state)
    cockpit.take_charge()
    cockpit.log.append("event", cockpit.now(), kind="resumed", n_readings=len(meas),
                       torn_lines=torn, iteration=state.iteration, mode=mode,
                       pending=None if state.pending is None else list(state.pending[0]))
    checkpoint(run_dir, state, cockpit, search)
    return search


def replay(run_dir: Path, cfg: Config, backend: str, records: list[dict],
           state: MissionState) -> tuple[Search, list]:
    """The search rebuilt from every logged reading and wind window (resume, or a result
    for a run resumed without reaching the vehicle), its posterior into `state`; returns
    the search and the readings."""
    cp = read_checkpoint(run_dir) or {}
    search, meas = Search.replay(cfg, records, backend, map_history=cp.get("map_history"))
    state.post = search.post
    return search, meas
