"""The end of a mission: the end action, never an armed vehicle left on the ground, and the
answer (result.json and, with readings, the outputs of `agent.localize.write_outputs`)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from agent.flight.cockpit import Cockpit
from agent.flight.interrupts import LinkDown, MissionEnd
from agent.flight.state import MissionState
from agent.io.config import Config
from agent.io.flightlog import measurements_from_log
from agent.localize import write_outputs
from agent.search import Search
from agent.vehicle.link import LinkError


async def end_action(cockpit: Cockpit, action: str, announce: Callable[[str], None]) -> None:
    """land, rtl or hold, if the vehicle is not known to be on the ground (`announce` gets
    the phase 'end:<action>'); then wait (5 s at most) for the mode it leads to. A failure
    is logged, not raised."""
    st = cockpit.link.state()
    if st.in_air is False:
        return
    cockpit.begin_ending()
    announce(f"end:{action}")
    try:
        if action == "land":
            await cockpit.command("land", cockpit.link.land)
        elif action == "rtl":
            await cockpit.command("rtl", cockpit.link.return_to_launch)
        else:
            await cockpit.command("hold", cockpit.link.hold)
        cockpit.end_action_done(action)
        await _await_mode(cockpit, cockpit.expect(action), timeout_s=5.0)
    except (LinkError, MissionEnd, LinkDown) as e:
        cockpit.log.append("event", cockpit.now(), kind="end_action_failed", action=action,
                           message=str(e))


async def _await_mode(cockpit: Cockpit, modes: frozenset[str], timeout_s: float) -> None:
    """Wait (wall clock, bounded) until the vehicle reports one of `modes`."""
    t_end = time.monotonic() + timeout_s

    def over() -> bool:
        if not (modes and cockpit.snapshot().mode not in modes):
            return True
        return time.monotonic() > t_end or not cockpit.link.state().connected

    async for _ in cockpit.poll(max(cockpit.poll_s, 0.02), over, sense="discard", guard=None,
                                wind=False):
        pass


async def disarm_if_grounded(cockpit: Cockpit) -> None:
    """Never leave a vehicle the agent armed sitting armed on the ground."""
    st = cockpit.link.state()
    if not (cockpit.in_charge and st.connected and st.armed and st.in_air is False):
        return
    try:
        await cockpit.link.disarm()
        cockpit.log.append("command", cockpit.now(), kind="disarm")
    except LinkError as e:
        cockpit.log.append("event", cockpit.now(), kind="disarm_failed", message=str(e))


def write_result(run_dir: Path, cfg: Config, search: Search, progress: MissionState,
                 records: list[dict], end: MissionEnd, cockpit: Cockpit) -> dict:
    """The answer: result.json (and map, exports) from the search's posterior and the
    readings in the flight log `records`; without a posterior, status too_little_data."""
    post = progress.post
    now = cockpit.now()
    flight_s = (now - progress.t_takeoff_s) if progress.t_takeoff_s is not None else 0.0
    extra = dict(iterations=progress.iteration, distance_flown_m=progress.distance_m,
                 flight_time_s=flight_s, converged=end.reason == "converged",
                 end_reason=end.reason, end_message=str(end),
                 end_action=cockpit.end_action_sent, final_mode=cockpit.snapshot().mode,
                 sensor=cockpit.sensor.counts(),
                 waypoints=[list(w) for w in progress.waypoints],
                 wind_calibration=search.calibration_summary())
    if post is None:  # not one reading: nothing to answer with
        result = {"source": None, "status": "too_little_data", "detected": False,
                  "message": "no readings", **extra}
        (run_dir / "result.json").write_text(json.dumps(result, indent=2))
        return result
    meas = measurements_from_log(records)
    return write_outputs(run_dir, post, search.wind, cfg, meas,
                         path_en=np.asarray(progress.path),
                         waypoints_en=np.asarray(progress.waypoints),
                         title="gas-leak search", **extra)
