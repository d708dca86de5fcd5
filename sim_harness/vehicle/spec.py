"""What defines a scripted vehicle (VehicleConfig), its ground truth (TruthState) and the
world it flies in (Environment; ConstantWindBlobEnv, a trivial one)."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Protocol

from agent.io.geo import Origin

from .battery import BatterySpec
from .dynamics import Airframe, Limits
from .fault_schedule import Fault

# Cruise speed of a goto when none was commanded: PX4 MPC_XY_CRUISE 5 m/s, ArduCopter
# WPNAV_SPEED 10 m/s (both measured on their SITL).
DEFAULT_CRUISE_MPS = {"px4": 5.0, "ardupilot": 10.0}
DEFAULT_ACCEL_MPS2 = {"px4": 3.0, "ardupilot": 2.5}  # MPC_ACC_HOR (read on SITL), WPNAV_ACCEL
# PX4 v1.15 COM_OBL_RC_ACT values (offboard loss with RC available).
PX4_OBL_ACTIONS = ("POSCTL", "ALTCTL", "MANUAL", "RTL", "LAND", "HOLD")


class Environment(Protocol):
    """The world the vehicle flies in. ``t_s`` is vehicle time; east/north in the site frame."""

    def wind(self, t_s: float) -> tuple[float, float]:
        """(east, north) m/s, the direction the air moves TOWARD."""
        ...

    def gas(self, t_s: float, east_m: float, north_m: float) -> float:
        """The raw sensor reading at that place and time (noise and ambient included)."""
        ...


@dataclass
class VehicleConfig:
    """Everything that defines a scripted vehicle. Times are vehicle seconds unless noted."""

    port: int = 14540  # where the agent listens (udpin); the vehicle sends there
    host: str = "127.0.0.1"
    flavour: str = "px4"  # "px4" | "ardupilot"
    speedup: float = 1.0  # vehicle clock rate / wall clock rate
    # Site: agent.io.geo.Origin of local (0, 0), the start position on the ground, home AMSL.
    origin_lat_deg: float = 47.397742
    origin_lon_deg: float = 8.545594
    start_east_m: float = 0.0
    start_north_m: float = 0.0
    home_alt_amsl_m: float = 488.0
    system_id: int = 1
    component_id: int = 1
    # Dynamics. cruise_speed_mps None: the flavour's default (DEFAULT_CRUISE_MPS).
    cruise_speed_mps: float | None = None
    # leg acceleration/braking; None: the flavour's (PX4 MPC_ACC_HOR 3, ArduCopter WPNAV_ACCEL
    # 2.5 m/s^2)
    max_accel_mps2: float | None = None
    brake_accel_mps2: float = 7.5  # ArduCopter BRAKE mode
    climb_rate_mps: float = 2.5
    descent_rate_mps: float = 1.5
    land_speed_mps: float = 0.7  # final descent below 3 m
    yaw_rate_dps: float = 90.0
    takeoff_alt_m: float = 2.5  # MIS_TAKEOFF_ALT default
    rtl_alt_m: float = 10.0  # RTL climbs to at least this above home
    auto_disarm_s: float = 2.0  # disarm this long after touchdown
    physics_dt_s: float = 0.02
    airframe: Airframe = field(default_factory=Airframe)
    # ArduPilot's WIND message: the true wind only with `wind_estimate` (ArduCopter's EKF
    # drag fusion configured, EK3_DRAG_BCOEF_*); else 0, 0 as ArduCopter SITL sends by
    # default. PX4 sends no WIND either way (SIH has no wind estimate).
    wind_estimate: bool = False
    # Attitude estimate: a fixed roll offset (trim / IMU misalignment) and seeded noise.
    roll_bias_deg: float = 0.15
    attitude_noise_deg: float = 0.05
    seed: int = 0
    # Battery.
    battery_start_pct: float = 100.0
    battery: BatterySpec = field(default_factory=BatterySpec)
    # PX4 offboard: setpoints must arrive at >= offboard_min_rate_hz to enter OFFBOARD; none
    # for offboard_loss_timeout_s (COM_OF_LOSS_T, 1 s) -> the failsafe: COM_OBL_RC_ACT
    # (Position mode, 0) when an RC link is present, else Hold.
    offboard_min_rate_hz: float = 2.0
    offboard_loss_timeout_s: float = 1.0
    offboard_loss_action: str = "POSCTL"
    rc_available: bool = False
    # Gas sensor (NAMED_VALUE_FLOAT, sent regardless of stream requests).
    gas_name: str = "CO2"
    gas_rate_hz: float = 2.0
    # the sensor's own lag (gas.SensorLag; both 0 = ideal), fed the environment's
    # concentration() along the path at gas_lag_rate_hz (vehicle time)
    gas_rise_s: float = 0.0
    gas_decay_s: float = 0.0
    gas_lag_rate_hz: float = 10.0
    gas_component_id: int | None = None  # None: the autopilot's; e.g. 158 for a companion
    # Link.
    heartbeat_hz: float = 4.0  # wall clock
    max_stream_wall_hz: float = 400.0  # cap per stream, wall clock (protects high speedups)
    faults: list[Fault] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.flavour not in DEFAULT_CRUISE_MPS:
            raise ValueError(f"unknown flavour {self.flavour!r}: use px4 or ardupilot")
        if self.offboard_loss_action not in PX4_OBL_ACTIONS:
            raise ValueError(f"offboard_loss_action {self.offboard_loss_action!r}: use one of "
                             f"{', '.join(PX4_OBL_ACTIONS)}")

    @property
    def origin(self) -> Origin:
        return Origin(self.origin_lat_deg, self.origin_lon_deg)

    @property
    def cruise_mps(self) -> float:
        """The speed of a goto nobody set a speed for, m/s."""
        if self.cruise_speed_mps is not None:
            return self.cruise_speed_mps
        return DEFAULT_CRUISE_MPS[self.flavour]

    @property
    def accel_mps2(self) -> float:
        if self.max_accel_mps2 is not None:
            return self.max_accel_mps2
        return DEFAULT_ACCEL_MPS2[self.flavour]

    def limits(self) -> Limits:
        return Limits(accel_mps2=self.accel_mps2, brake_accel_mps2=self.brake_accel_mps2,
                      climb_mps=self.climb_rate_mps, descent_mps=self.descent_rate_mps,
                      land_mps=self.land_speed_mps, yaw_rate_dps=self.yaw_rate_dps)


@dataclass(frozen=True)
class TruthState:
    """Ground truth, for tests. Position in the site frame, up above home altitude."""

    t_s: float
    east_m: float
    north_m: float
    up_m: float
    v_east_mps: float
    v_north_mps: float
    v_up_mps: float
    yaw_rad: float
    mode: str  # native mode name of the flavour (PX4 "HOLD", ArduCopter "GUIDED", ...)
    armed: bool
    landed: bool
    battery_pct: float
    tilt_deg: float = 0.0  # thrust from vertical (the attitude without bias or noise)
    speed_limit_mps: float = 0.0  # what the controller flies the current leg at


class ConstantWindBlobEnv:
    """Trivial environment: constant wind and a Gaussian gas blob over an ambient level."""

    def __init__(
        self,
        wind_en: tuple[float, float] = (3.0, 0.0),
        source_en: tuple[float, float] = (40.0, 20.0),
        peak: float = 500.0,
        sigma_m: float = 15.0,
        ambient: float = 420.0,
        noise_sd: float = 2.0,
        seed: int = 0,
    ) -> None:
        self.wind_en = wind_en
        self.source_en = source_en
        self.peak = peak
        self.sigma_m = sigma_m
        self.ambient = ambient
        self.noise_sd = noise_sd
        self._rng = random.Random(seed)

    def wind(self, t_s: float) -> tuple[float, float]:
        return self.wind_en

    def gas(self, t_s: float, east_m: float, north_m: float) -> float:
        d2 = (east_m - self.source_en[0]) ** 2 + (north_m - self.source_en[1]) ** 2
        blob = self.peak * math.exp(-0.5 * d2 / self.sigma_m**2)
        return self.ambient + blob + self._rng.gauss(0.0, self.noise_sd)
