"""The start-of-mission wind calibration pattern (`wind.calibration_pattern`): three short
legs 120 deg apart inside the fence, each ending in a short settled hover without gas
readings, so that the tilt law is fitted (agent.science.wind_calibration) before the first
hover's readings. The mission flies it (`Mission._calibrate`)."""

from __future__ import annotations

from agent.flight.cockpit import Cockpit
from agent.science.wind_calibration import calibration_pattern


def pattern(cockpit: Cockpit, toward: tuple[float, float]) -> list[tuple[float, float]]:
    """The pattern's waypoints from here, its first leg toward `toward` (local east/north
    m), logged; none if wind.calibration_pattern is off."""
    w = cockpit.cfg.wind
    if not w.calibration_pattern:
        return []
    pts = calibration_pattern(cockpit.here(), toward, cockpit.fence.box, w.calibration_leg_m)
    cockpit.log.append("event", cockpit.now(), kind="calibration_pattern",
                       waypoints=[list(p) for p in pts])
    return pts

