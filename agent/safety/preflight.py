"""Checks before arming (pure): where the vehicle stands, the altitude band, the battery,
the link. The gas sensor's check needs time to pass, so the mission waits for it itself."""

from __future__ import annotations

from agent.safety import rules
from agent.vehicle.link import VehicleState


def preflight_problem(cfg, fence: rules.Fence, st: VehicleState,
                      here: tuple[float, float]) -> tuple[str, str] | None:
    """(check, message naming the fix) for the first failed check, or None. `here`: the
    vehicle's local east/north metres."""
    f = cfg.flight
    if not rules.contains(fence, here, tol_m=0.0):
        d = rules.distance_outside(fence, here)
        return "fence", (f"the vehicle at east {here[0]:.1f} m, north {here[1]:.1f} m is "
                         f"{d:.1f} m outside the geofence (search area grown by fence.margin_m "
                         f"{cfg.fence.margin_m:g} m); take off inside it, or widen "
                         "fence.margin_m / site.east_m / site.north_m")
    if not cfg.fence.min_alt_m <= f.altitude_m <= cfg.fence.max_alt_m:
        return "altitude", (f"flight.altitude_m {f.altitude_m} m is outside [fence.min_alt_m, "
                            f"fence.max_alt_m] = [{cfg.fence.min_alt_m}, {cfg.fence.max_alt_m}] m")
    if st.battery_remaining is None:
        return "battery", ("the vehicle reports no battery level (BATTERY_STATUS / SYS_STATUS); "
                           "the reserve could not be kept")
    if st.battery_remaining < f.min_takeoff_battery:
        return "battery", (f"battery {st.battery_remaining:.0%} is under "
                           f"flight.min_takeoff_battery {f.min_takeoff_battery:.0%}; charge or "
                           "swap it")
    if not st.connected or not st.healthy:
        return "link", "the vehicle is not connected and healthy (GPS, home, pre-arm checks)"
    return None
