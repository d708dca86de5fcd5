"""What the mission does when the vehicle is lost or misplaced (see docs/SAFETY.md).

- link loss (`await_link`): no commands; the link back within `link.reconnect_timeout_s`
  in the mode it was left in = carry on, else the mission ends without commands;
- a vehicle outside the fence or whose position jumped (`recover`): the hover in progress is
  discarded; outside the fence it is brought back inside (`fence.outside_action: return`) or
  the mission ends (`end`); too many faults without a completed hover end it too.
"""

from __future__ import annotations

import asyncio
import time
from typing import TYPE_CHECKING

from agent.flight.interrupts import Disturbance, MissionEnd
from agent.safety import rules as safety

if TYPE_CHECKING:
    from agent.flight.cockpit import Cockpit


async def recover(cockpit: Cockpit, d: Disturbance) -> None:
    """The hover in progress is discarded. Outside the fence: return or end."""
    fc = cockpit.cfg.fence
    cockpit.disturbed += 1
    cockpit.log.append("event", cockpit.now(), kind=d.kind, message=str(d), **d.fields)
    if cockpit.disturbed > fc.max_returns + 2:
        raise MissionEnd("position_unreliable", f"{cockpit.disturbed} position faults "
                         "without completing a hover")
    here = cockpit.here()
    if safety.contains(cockpit.fence, here, tol_m=cockpit.cfg.flight.arrive_tol_m):
        return
    cockpit.breaches += 1
    if fc.outside_action == "end" or cockpit.breaches > fc.max_returns:
        why = ("fence.outside_action is 'end'" if fc.outside_action == "end"
               else f"more than fence.max_returns ({fc.max_returns}) breaches")
        raise MissionEnd("fence_breach", f"vehicle at ({here[0]:.1f}, {here[1]:.1f}) "
                         f"is outside the fence; {why}")
    back = safety.nearest_inside(cockpit.fence, here, fc.return_inset_m)
    cockpit.log.append("event", cockpit.now(), kind="fence_return", at=list(here),
                       to=list(back), breaches=cockpit.breaches)
    cockpit.returning = True
    try:
        await cockpit.send_goto(back, here, returning=True)
        await cockpit.arrive(back, "fence_breach", f"could not return inside the fence to "
                             f"({back[0]:.1f}, {back[1]:.1f})")
    finally:
        cockpit.returning = False
    cockpit.guards.forget_position()


async def await_link(cockpit: Cockpit) -> None:
    """Link lost: send nothing; wait (wall clock) for it to come back in the mode it was
    left in, else end the mission without commands."""
    lc = cockpit.cfg.link
    mode_before = cockpit.last_mode
    t_lost = time.monotonic()
    cockpit.log.append("event", cockpit.now(), kind="link_lost", mode=mode_before,
                       wait_s=lc.reconnect_timeout_s)
    while not cockpit.link.state().connected:
        if cockpit.stop_request is not None:
            raise MissionEnd("signal", f"stopped by {cockpit.stop_request} while the link "
                             "was down; nothing could be sent", command_end=False)
        if time.monotonic() - t_lost > lc.reconnect_timeout_s:
            raise MissionEnd("link_lost", f"vehicle link lost for over "
                             f"{lc.reconnect_timeout_s:.0f} s; the autopilot's own "
                             "failsafe is in charge", command_end=False)
        await asyncio.sleep(max(cockpit.poll_s, 0.05))
    # the link is back: let fresh telemetry arrive (bounded), then check it
    t_back = time.monotonic()
    while time.monotonic() - t_back < 1.0:
        await asyncio.sleep(max(cockpit.poll_s, 0.05))
    snap = cockpit.snapshot()
    out_s = time.monotonic() - t_lost
    mode = snap.mode
    if mode != mode_before:
        raise MissionEnd("link_lost", f"link back after {out_s:.1f} s but the vehicle is "
                         f"in {mode} (left in {mode_before}): the autopilot or "
                         "the pilot has it; the agent does not resume", command_end=False)
    here = cockpit.here()
    inside = safety.contains(cockpit.fence, here, tol_m=cockpit.cfg.flight.arrive_tol_m)
    cockpit.log.append("event", snap.t_s, kind="link_restored", outage_s=out_s,
                       mode=mode, east_m=here[0], north_m=here[1], inside=inside)
    cockpit.sensor.restart(snap.t_s)
    cockpit.guards.forget_position()
    cockpit.skip_readings()  # whatever arrived around the outage is not trusted
