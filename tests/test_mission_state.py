"""The mission's state as one object (`agent.flight.state.MissionState`, the cockpit's
`CockpitState`) and the cockpit's one poll (`Cockpit.poll`)."""

from __future__ import annotations

import asyncio
import json

from agent.flight.cockpit import Cockpit, CockpitState
from agent.flight.state import MissionState
from agent.io.flightlog import FlightLog
from agent.io.geo import Origin
from tests.helpers import make_cfg, make_vehicle

# a checkpoint.json as written before the state was one object (every key it held)
OLD_CHECKPOINT = {
    "version": 1, "iteration": 3, "distance_m": 41.5, "t_takeoff_s": 12.25,
    "path": [[20.0, 5.0], [30.0, 8.0]], "waypoints": [[30.0, 8.0]],
    "map_history": [[31.0, 9.5]], "queue": [[40.0, 10.0]], "pending": [[35.0, 12.0], True],
    "home_abs_alt_m": 488.0, "home_en": [20.0, 5.0], "breaches": 1, "n_readings": 57,
    "own_modes": ["OFFBOARD"],
}


def test_an_existing_checkpoint_restores_and_is_written_back_with_the_same_keys() -> None:
    cp = json.loads(json.dumps(OLD_CHECKPOINT))
    state = MissionState()
    state.restore(cp, now_s=99.0, here=lambda: (0.0, 0.0))
    cockpit = CockpitState.from_checkpoint(cp)
    assert state.pending == ((35.0, 12.0), True) and state.queue == [(40.0, 10.0)]
    assert cockpit.own == frozenset({"OFFBOARD"}) and cockpit.home_en == (20.0, 5.0)
    written = {**state.to_checkpoint(), **cockpit.to_checkpoint()}
    kept = {k: v for k, v in OLD_CHECKPOINT.items()
            if k not in ("version", "map_history", "n_readings")}  # the search's part
    assert written == kept


def test_a_checkpoint_without_a_path_or_home_falls_back_to_the_vehicle() -> None:
    state = MissionState(queue=[(1.0, 2.0)])
    state.restore({"iteration": 2}, now_s=7.5, here=lambda: (3.0, 4.0))
    assert state.t_takeoff_s == 7.5 and state.path == [(3.0, 4.0)]
    assert state.queue == [(1.0, 2.0)] and state.pending is None  # no queue key: kept
    assert CockpitState.from_checkpoint({}) == CockpitState()


def test_each_poll_round_drains_the_gas_once(tmp_path) -> None:
    """The poll checks `until` before every sleep and drains the gas once a round: on the
    lockstep vehicle (0.1 s per drain) 0.95 s of vehicle clock is exactly 10 rounds, and a poll
    whose end is already reached drains nothing."""
    cfg = make_cfg()
    vehicle = make_vehicle(cfg)
    cockpit = Cockpit(cfg, vehicle, FlightLog(tmp_path / "flight.jsonl"),
                      Origin(cfg.site.origin.lat, cfg.site.origin.lon), 0.0)

    async def go() -> tuple[int, int, float]:
        await vehicle.connect(1.0)
        t0 = cockpit.now()
        rounds = [t async for t in cockpit.poll(0.0, cockpit.clock_reached(t0 + 0.95),
                                                sense="keep", guard=None)]
        t1 = cockpit.now()
        none = [t async for t in cockpit.poll(0.0, cockpit.clock_reached(t1), sense="keep",
                                              guard=None)]
        return len(rounds), len(none), round(cockpit.now() - t0, 9)

    assert asyncio.run(go()) == (10, 0, 1.0)
