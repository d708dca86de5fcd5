"""The start-of-mission wind calibration pattern (`wind.calibration_pattern`): three short
legs 120 deg apart inside the fence, each ending in a short settled hover without gas
readings, so that the tilt law is fitted (agent.science.wind_calibration) before the first
hover's readings."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

from agent.flight import faults
from agent.flight.cockpit import Cockpit
from agent.flight.interrupts import Disturbance
from agent.science.wind_calibration import calibration_pattern


async def fly_calibration_pattern(
    cockpit: Cockpit, toward: tuple[float, float],
    fly_to: Callable[[tuple[float, float]], Awaitable[None]],
) -> None:
    """Fly the pattern from here, its first leg toward `toward` (local east/north m), with
    the mission's `fly_to`; a disturbance ends the pattern (the search starts)."""
    w = cockpit.cfg.wind
    if not w.calibration_pattern:
        return
    pts = calibration_pattern(cockpit.here(), toward, cockpit.fence.box, w.calibration_leg_m)
    cockpit.log.append("event", cockpit.now(), kind="calibration_pattern",
                       waypoints=[list(p) for p in pts])
    for p in pts:
        try:
            await fly_to(p)
        except Disturbance as d:
            await faults.recover(cockpit, d)
            return
        t_end = cockpit.now() + w.settle_s + w.window_s
        while cockpit.now() < t_end:
            await asyncio.sleep(cockpit.poll_s)
            await cockpit.guard()
            cockpit.skip_readings()
