"""What the mission does when the vehicle is misplaced (see docs/SAFETY.md; a lost link is
`Cockpit.await_link`):

- a vehicle outside the fence or whose position jumped (`recover`): the hover in progress is
  discarded; outside the fence it is brought back inside (`fence.outside_action: return`) or
  the mission ends (`end`); too many faults without a completed hover end it too.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import TYPE_CHECKING

from agent.flight.interrupts import Disturbance, MissionEnd
from agent.safety import rules as safety

if TYPE_CHECKING:
    from agent.flight.cockpit import Cockpit, Tick


async def recover(cockpit: Cockpit, d: Disturbance) -> AsyncIterator[Tick]:
    """The hover in progress is discarded. Outside the fence: return (a tick each poll of
    the way back) or end."""
    fc = cockpit.cfg.fence
    disturbed = cockpit.note_disturbance()
    cockpit.log.append("event", cockpit.now(), kind=d.kind, message=str(d), **d.fields)
    if disturbed > fc.max_returns + 2:
        raise MissionEnd("position_unreliable", f"{disturbed} position faults "
                         "without completing a hover")
    here = cockpit.here()
    if safety.contains(cockpit.fence, here, tol_m=cockpit.cfg.flight.arrive_tol_m):
        return
    breaches = cockpit.note_breach()
    if fc.outside_action == "end" or breaches > fc.max_returns:
        why = ("fence.outside_action is 'end'" if fc.outside_action == "end"
               else f"more than fence.max_returns ({fc.max_returns}) breaches")
        raise MissionEnd("fence_breach", f"vehicle at ({here[0]:.1f}, {here[1]:.1f}) "
                         f"is outside the fence; {why}")
    back = safety.nearest_inside(cockpit.fence, here, fc.return_inset_m)
    cockpit.log.append("event", cockpit.now(), kind="fence_return", at=list(here),
                       to=list(back), breaches=breaches)
    with cockpit.returning_inside():
        await cockpit.send_goto(back, here, returning=True)
        async for tick in cockpit.arrive(back, "fence_breach", "could not return inside the "
                                         f"fence to ({back[0]:.1f}, {back[1]:.1f})"):
            yield tick
    cockpit.guards.forget_position()
