"""The in-flight guards run on every poll: battery reserve, speed, position jump, fence.

Pure over one vehicle-state snapshot (plus the little history the speed and jump checks
need); the mission acts on what they find. Units: m, s (vehicle clock), m/s; positions in
local east/north metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from agent.safety import rules
from agent.vehicle.link import VehicleState, Velocity

BATTERY_WINDOW_S = 60.0  # the drain is measured over this much vehicle time, s


@dataclass(frozen=True)
class Finding:
    """What a guard found. `end`: the mission ends (reason `kind`, end action `action`, or
    the configured one if None); otherwise a disturbance: the hover in progress is discarded
    and the fence rule decides (position_jump, fence_breach)."""

    kind: str
    message: str
    end: bool
    action: str | None = None
    fields: dict = field(default_factory=dict)


@dataclass
class Guards:
    """`flight`, `fence`: the FlightCfg and the `rules.Fence` in force."""

    flight: object
    fence: rules.Fence
    _fast: int = 0  # velocity samples in a row over the fence's limit
    _over_since: float | None = None  # start of an overspeed against flight.speed_mps
    _last_vel_t: float | None = None
    _last_fix: tuple[float, tuple[float, float]] | None = None
    _battery: list[tuple[float, float]] = field(default_factory=list)  # (t_s, fraction)

    def battery_use_per_min(self) -> float:
        """Fraction of the battery used per minute: the more of flight.battery_use_per_min
        and the drain measured over the last BATTERY_WINDOW_S of samples (once that long)."""
        f = self.flight
        if len(self._battery) < 2 or self._battery[-1][0] - self._battery[0][0] < \
                BATTERY_WINDOW_S:
            return f.battery_use_per_min
        (t0, b0), (t1, b1) = self._battery[0], self._battery[-1]
        return max(f.battery_use_per_min, (b0 - b1) / ((t1 - t0) / 60.0))

    def _sample_battery(self, st: VehicleState) -> None:
        t = st.time_s
        if t is None or (self._battery and t <= self._battery[-1][0]):
            return
        self._battery.append((t, st.battery_remaining))
        while len(self._battery) > 2 and t - self._battery[1][0] >= BATTERY_WINDOW_S:
            self._battery.pop(0)

    def forget_position(self) -> None:
        """After a return inside the fence or a link outage: the next fix starts afresh."""
        self._last_fix = None

    def check(self, st: VehicleState, here: tuple[float, float] | None, dist_home_m: float,
              returning: bool = False) -> Finding | None:
        """The first problem in `st` (position `here`, `dist_home_m` from home), or None."""
        f = self.flight
        if st.battery_remaining is not None:
            self._sample_battery(st)
            use = self.battery_use_per_min()
            need = rules.battery_reserve(dist_home_m, f.altitude_m, speed_mps=f.speed_mps,
                                         use_per_min=use,
                                         min_battery=f.min_battery, factor=f.reserve_factor)
            if st.battery_remaining < need:
                return Finding("battery", f"battery {st.battery_remaining:.0%} under the reserve "
                               f"{need:.0%} ({f.min_battery:.0%} + the way home, "
                               f"{dist_home_m:.0f} m at {use:.0%}/min)", end=True,
                               action=f.reserve_action, fields={"use_per_min": use})
        if here is None or st.position is None:
            return None
        v = st.velocity
        if v is not None and v.t_s != self._last_vel_t:
            self._last_vel_t = v.t_s
            found = self._speed(v)
            if found is not None:
                return found
        if returning:
            return None
        fix = (st.position.t_s, here)
        last, self._last_fix = self._last_fix, fix
        if last is not None and fix[0] != last[0]:
            jump = rules.position_jump(last, fix, self.fence.max_speed_mps)
            if jump is not None:
                return Finding("position_jump", f"position jumped {jump:.1f} m in "
                               f"{fix[0] - last[0]:.2f} s", end=False,
                               fields={"jump_m": jump, "at": list(here)})
        if not rules.contains(self.fence, here, tol_m=f.arrive_tol_m):
            return Finding("fence_breach", f"vehicle at ({here[0]:.1f}, {here[1]:.1f}) outside "
                           "the fence", end=False, fields={"at": list(here)})
        return None

    def _speed(self, v: Velocity) -> Finding | None:
        """The fence's limit (3 samples in a row), and the commanded speed: over it by
        flight.speed_tolerance (+0.5 m/s) for flight.overspeed_s = the autopilot ignores it."""
        f = self.flight
        speed = math.hypot(v.east_mps, v.north_mps)
        self._fast = self._fast + 1 if rules.overspeed(v.east_mps, v.north_mps,
                                                       self.fence.max_speed_mps) else 0
        if self._fast >= 3:
            return Finding("overspeed", f"ground speed {speed:.1f} m/s over "
                           f"fence.max_speed_mps {self.fence.max_speed_mps} m/s", end=True,
                           action="hold")
        if not rules.overspeed(v.east_mps, v.north_mps,
                               f.speed_mps * (1 + f.speed_tolerance) + 0.5):
            self._over_since = None
            return None
        if self._over_since is None:
            self._over_since = v.t_s
        elif v.t_s - self._over_since >= f.overspeed_s:
            return Finding("overspeed", f"ground speed {speed:.1f} m/s for "
                           f"{v.t_s - self._over_since:.1f} s, over flight.speed_mps "
                           f"{f.speed_mps} m/s + {f.speed_tolerance:.0%}: the vehicle does not "
                           "keep the commanded speed", end=True, action="hold")
        return None
