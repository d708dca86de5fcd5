"""The vehicle-link interface the mission loop talks to.

Frames and units: positions are WGS84 (deg) plus altitude in metres (AMSL and relative
to home); attitude in radians (aerospace ZYX: roll, pitch, yaw; yaw from north, clockwise);
velocity north/east/down in m/s; times `t_s` are the *vehicle's* clock in seconds
(`time_boot_ms / 1000` of the message that carried the value), never the wall clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from agent.vehicle.modes import Mode


class LinkError(RuntimeError):
    """The vehicle did not do what was asked (no connection, command denied, timeout)."""


@dataclass(frozen=True)
class Position:
    t_s: float
    lat_deg: float
    lon_deg: float
    abs_alt_m: float  # AMSL
    rel_alt_m: float  # above home


@dataclass(frozen=True)
class Attitude:
    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True)
class Velocity:
    t_s: float
    north_mps: float
    east_mps: float
    down_mps: float


@dataclass(frozen=True)
class GasReading:
    t_s: float
    name: str
    value: float  # sensor units, raw (ambient included)
    source: str = ""  # the sender: "SYSID/COMPID" (NAMED_VALUE_FLOAT), "serial:/dev/..."


@dataclass(frozen=True)
class AutopilotWind:
    """The autopilot's own wind estimate (ArduPilot WIND, PX4 WIND_COV), converted to our
    convention: the vector the air moves *toward*, east/north m/s."""

    t_s: float
    east_mps: float
    north_mps: float


@dataclass(frozen=True)
class VehicleState:
    """Latest telemetry snapshot. Any field may be None until first received."""

    connected: bool
    armed: bool | None
    in_air: bool | None
    flight_mode: str | None  # MAVSDK FlightMode name, e.g. "HOLD", "OFFBOARD", "RTL", "POSCTL"
    healthy: bool | None  # global position + home position ok (armable)
    battery_remaining: float | None  # fraction 0..1
    position: Position | None
    home: Position | None
    attitude: Attitude | None
    velocity: Velocity | None
    time_s: float | None  # latest vehicle clock seen
    mode: Mode | None = None  # the autopilot HEARTBEAT's own mode (ownership is decided on it)
    heartbeats: int | None = None  # autopilot HEARTBEATs received so far (None: not counted)


class VehicleLink(Protocol):
    """What the mission loop needs from a vehicle. Implementations: MAVSDK (real and SITL),
    and an in-process fake for tests. All methods raise LinkError on failure."""

    async def connect(self, timeout_s: float) -> None: ...

    def state(self) -> VehicleState: ...

    def drain_gas(self) -> list[GasReading]:
        """Gas readings received since the last call, oldest first."""
        ...

    def drain_attitude(self) -> list[tuple[Attitude, Velocity | None]]:
        """Attitude samples (with the nearest velocity) since the last call, oldest first."""
        ...

    def drain_autopilot_wind(self) -> list[AutopilotWind]: ...

    async def arm(self) -> None: ...

    async def takeoff(self, rel_alt_m: float) -> None: ...

    async def goto(self, lat_deg: float, lon_deg: float, abs_alt_m: float,
                   speed_mps: float, yaw_deg: float = 0.0) -> None:
        """Fly to a point (WGS84, AMSL) at `speed_mps` ground speed and hold there facing
        `yaw_deg` (clockwise from north), in the agent's search mode
        (`modes_after("search")`)."""
        ...

    def modes_after(self, command: str) -> frozenset[str]:
        """`Mode.name`s the vehicle may report once `command` ("arm", "takeoff", "search",
        "hold", "land", "rtl") took effect; empty if the link reports no raw mode."""
        ...

    async def disarm(self) -> None: ...

    async def hold(self) -> None: ...

    async def land(self) -> None: ...

    async def return_to_launch(self) -> None: ...

    def send_status_text(self, text: str, severity: int) -> bool:
        """Queue a STATUSTEXT (`text` ASCII, <= 50 characters; `severity` MAV_SEVERITY) for
        the ground station and return at once: True if queued, False if it could not be
        (link down, queue full). Never raises, never waits for the vehicle."""
        ...

    async def close(self) -> None: ...
