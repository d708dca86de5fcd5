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
    c: Cockpit, toward: tuple[float, float],
    fly_to: Callable[[tuple[float, float]], Awaitable[None]],
) -> None:
    """Fly the pattern from here, its first leg toward `toward` (local east/north m), with
    the mission's `fly_to`; a disturbance ends the pattern (the search starts)."""
    w = c.cfg.wind
    if not w.calibration_pattern:
        return
    pts = calibration_pattern(c.here(), toward, c.fence.box, w.calibration_leg_m)
    c.log.append("event", c.now(), kind="calibration_pattern",
                 waypoints=[list(p) for p in pts])
    for p in pts:
        try:
            await fly_to(p)
        except Disturbance as d:
            await faults.recover(c, d)
            return
        t_end = c.now() + w.settle_s + w.window_s
        while c.now() < t_end:
            await asyncio.sleep(c.poll_s)
            await c.guard()
            c.skip_readings()
