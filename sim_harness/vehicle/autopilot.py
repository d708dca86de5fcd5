"""The scripted vehicle's flight controller: modes, commands, failsafes and one physics step.
No I/O and no clock of its own: every call takes the vehicle time ``t`` (s), so it can be
driven in lockstep by tests and by the threaded MAVLink vehicle alike. Results are MAV_RESULT
codes. Positions are site-frame east/north metres; targets are kept in the frame of the
*reported* position (during a GPS jump the controller steers the wrong estimate).

What it learnt from the real autopilots (their SITL builds):
- ArduCopter: a goto (DO_REPOSITION, speed ignored) flies at the guided speed, WPNAV_SPEED
  (10 m/s) until MAV_CMD_DO_CHANGE_SPEED sets it; it then holds for every later goto, and
  entering GUIDED again (from any other mode) resets it to WPNAV_SPEED (measured: 3.05 m/s
  after DO_CHANGE_SPEED 3 over two gotos; 9.96 m/s after BRAKE -> GUIDED with 8 m/s set
  before). DO_CHANGE_SPEED outside GUIDED/AUTO/RTL is FAILED (Mode::set_speed_xy). Hold is
  BRAKE (7.5 m/s^2 deceleration, BRAKE_MODE_DECEL_RATE).
- PX4: a goto flies at param1 if > 0, else the cruise speed (MPC_XY_CRUISE 5 m/s, or the
  last DO_CHANGE_SPEED), and puts the vehicle in AUTO.LOITER (HOLD). OFFBOARD is entered
  only while setpoints arrive at >= 2 Hz; it flies to the latest (MPC_XY_VEL_MAX 12 m/s).
  No setpoint for COM_OF_LOSS_T (1 s): the failsafe, COM_OBL_RC_ACT (Position mode) with RC
  present, else Hold; RTL/Land actions after COM_FAIL_ACT_T (5 s) in Hold. PX4 defaults
  read from v1.15.2 SITL: COM_OF_LOSS_T 1.0, COM_OBL_RC_ACT 0, COM_FAIL_ACT_T 5.0.
"""

from __future__ import annotations

import math
from collections import deque

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import mode_tables as modes
from .battery import Battery
from .dynamics import G, PointMassQuad, wrap_pi
from .fault_schedule import FaultSchedule
from .spec import VehicleConfig

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
PX4_VEL_MAX_MPS = 12.0  # MPC_XY_VEL_MAX
PX4_FAIL_ACT_T_S = 5.0  # COM_FAIL_ACT_T
SPEED_MAX_MPS = 20.0  # WPNAV_SPEED's upper bound


class FlightController:
    """Mode, navigation phase and target of one vehicle, and its truth dynamics."""

    def __init__(self, cfg: VehicleConfig, faults: FaultSchedule, boot_s: float = 1.0) -> None:
        self.cfg = cfg
        self.px4 = cfg.flavour == "px4"
        self.faults = faults
        self.quad = PointMassQuad(cfg.airframe, cfg.limits(), cfg.start_east_m,
                                  cfg.start_north_m)
        self.battery = Battery(cfg.battery, cfg.battery_start_pct)
        self.t = boot_s  # physics time
        self.mode = "HOLD" if self.px4 else "STABILIZE"
        self.armed = False
        self.landed = True
        self.landed_since: float | None = None
        # idle | takeoff | track | brake | drift | land | rtl_climb | rtl_return
        self.nav = "idle"
        self.nav_accel: float | None = None  # deceleration override (BRAKE)
        self.target = (cfg.start_east_m, cfg.start_north_m, 0.0)
        self.yaw_target = 0.0
        self.home = (cfg.start_east_m, cfg.start_north_m, cfg.home_alt_amsl_m)
        self.ekf_origin = (cfg.start_east_m, cfg.start_north_m)
        self.wind = (0.0, 0.0)
        self.takeoff_alt = cfg.takeoff_alt_m
        self.rtl_alt = cfg.rtl_alt_m
        self.wpnav_speed = cfg.cruise_mps  # ArduCopter WPNAV_SPEED / PX4 MPC_XY_CRUISE
        self.set_speed = self.wpnav_speed  # guided speed (ArduCopter) / cruise (PX4)
        self.speed_limit = self.wpnav_speed  # the current leg's
        self.rc_available = cfg.rc_available
        self._setpoints: deque[float] = deque(maxlen=16)  # arrival times, vehicle s
        self._last_sp: tuple | None = None  # (e, n, up, yaw) of the latest setpoint
        self._failsafe_at: tuple[float, str] | None = None
        self.events: list[tuple[float, str]] = []  # (t, text): failsafes, refusals

    # ---- queries -------------------------------------------------------------------------
    def reported_en(self, t: float) -> tuple[float, float]:
        de, dn = self.faults.gps_offset(t)
        return self.quad.e + de, self.quad.n + dn

    def landed_state(self) -> int:
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.nav == "takeoff":
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.nav == "land":
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    # ---- commands ------------------------------------------------------------------------
    def arm(self, arm: bool, force: bool, t: float) -> int:
        if arm:
            if self.armed:
                return ACCEPTED
            if not self.landed:
                return DENIED
            if not self.px4 and modes.behaviour(self.mode, False) in ("land", "rtl"):
                return DENIED  # ArduCopter cannot arm in LAND/RTL
            self.armed = True
            self.landed_since = None
            self.home = (self.quad.e, self.quad.n, self.cfg.home_alt_amsl_m + self.quad.u)
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            return DENIED
        self._disarm()
        return ACCEPTED

    def _disarm(self) -> None:
        self.armed = False
        self.landed = True  # forced in the air: dropped to the ground (crudely)
        self.quad.rest_on_ground()
        self.nav = "idle"

    def takeoff(self, alt: float, t: float) -> int:
        """NAV_TAKEOFF; alt is AMSL for PX4 (0/NaN: MIS_TAKEOFF_ALT), relative for ArduCopter."""
        if not self.armed:
            return DENIED if self.px4 else FAILED
        if self.px4:
            rel = alt - self.cfg.home_alt_amsl_m if math.isfinite(alt) and alt != 0 else None
            if rel is None or rel <= 0.5:
                rel = self.takeoff_alt
            if not self.landed and self.nav != "takeoff":
                return DENIED
            self.mode = "TAKEOFF"
            self._begin_takeoff(rel, t)
            return ACCEPTED
        if self.mode != "GUIDED":
            return FAILED
        rel = alt if math.isfinite(alt) and alt > 0 else self.takeoff_alt
        if not self.landed:
            return ACCEPTED if self.nav == "takeoff" else FAILED
        self._begin_takeoff(rel, t)
        return ACCEPTED

    def _begin_takeoff(self, rel_alt: float, t: float) -> None:
        self.faults.mark_takeoff(t)
        self.nav = "takeoff"
        self.target = (*self.reported_en(t), rel_alt)
        self.speed_limit = self.wpnav_speed
        self.landed_since = None

    def set_mode(self, name: str, t: float, pilot: bool = False) -> int:
        """Enter a mode (native name or alias). A pilot (transmitter) may select any mode;
        a ground station is refused what the real autopilot refuses."""
        canon = modes.canonical(name, self.px4)
        if canon is None:
            return DENIED
        if pilot:
            self.rc_available = True
        elif canon in modes.NEEDS_MISSION:
            return DENIED
        elif self.px4 and canon in modes.PX4_MANUAL and not self.rc_available:
            self.events.append((t, f"{canon} refused: no manual control"))
            return DENIED
        elif canon == "OFFBOARD" and not self._setpoint_stream_ok(t):
            self.events.append((t, "OFFBOARD refused: no setpoint stream"))
            return TEMP_REJECTED
        if canon == "TAKEOFF":
            if not self.armed:
                return DENIED
            self.mode = canon
            self._begin_takeoff(self.takeoff_alt if self.landed else max(self.quad.u, 0.5), t)
            return ACCEPTED
        if canon == self.mode:
            return ACCEPTED  # both autopilots: the same mode again changes nothing
        self.mode = canon
        self._failsafe_at = None
        if not self.px4 and canon == "GUIDED":
            self.set_speed = self.wpnav_speed  # ArduCopter: GUIDED entry resets the speed
        if self.landed:
            if self.nav != "takeoff":
                self.nav = "idle"
            return ACCEPTED
        self._apply_behaviour(t)
        return ACCEPTED

    def _apply_behaviour(self, t: float) -> None:
        b = modes.behaviour(self.mode, self.px4)
        e, n = self.reported_en(t)
        self.nav_accel = None
        if b == "land":
            self.nav = "land"
            self.target = (e, n, 0.0)
        elif b == "rtl":
            self.nav = "rtl_climb"
            self.target = (e, n, max(self.quad.u, self.rtl_alt))
            self.speed_limit = self.wpnav_speed
        elif b == "drift":
            self.nav = "drift"
            self.target = (e, n, max(self.quad.u, 0.5))
        elif b == "guided" and self.mode == "OFFBOARD" and self._last_sp is not None:
            self.nav = "track"
            self.nav_accel = None
            self.speed_limit = PX4_VEL_MAX_MPS
            self._track_setpoint(*self._last_sp)
        elif b == "brake":  # zero velocity at BRAKE's deceleration, then hold where it ended
            self.nav = "brake"
            self.nav_accel = self.cfg.brake_accel_mps2
            self.target = (e, n, max(self.quad.u, 0.5))
        else:  # hold, guided: brake to the stopping point and hold it
            accel = self.cfg.accel_mps2
            se, sn = self.quad.stopping_point(accel)
            self.nav = "track"
            self.nav_accel = accel
            self.target = (e + se - self.quad.e, n + sn - self.quad.n, max(self.quad.u, 0.5))
            self.speed_limit = self.wpnav_speed

    def change_speed(self, speed_type: float, speed: float, t: float) -> int:
        """MAV_CMD_DO_CHANGE_SPEED (param1 type: 0 air, 1 ground; param2 m/s, -1 = no change)."""
        if not (math.isfinite(speed) and speed > 0):
            return ACCEPTED
        if int(speed_type) not in (0, 1):
            return DENIED
        if not self.px4 and modes.behaviour(self.mode, False) not in ("guided", "rtl") \
                and self.mode != "AUTO":
            return FAILED  # ArduCopter: Mode::set_speed_xy is false for LOITER, BRAKE, ...
        self.set_speed = min(float(speed), SPEED_MAX_MPS)
        if self.nav == "track" and self.mode in ("GUIDED", "HOLD"):
            self.speed_limit = self.set_speed  # the leg under way changes speed too
        return ACCEPTED

    def reposition(self, e: float | None, n: float | None, up: float | None, speed: float,
                   change_mode: bool, yaw_rad: float, t: float) -> int:
        """DO_REPOSITION to reported (e, n, up above home); None keeps that coordinate."""
        if not self.armed or self.landed:
            return DENIED
        if self.px4:
            self.mode = "HOLD"
            self._failsafe_at = None
            leg_speed = float(speed) if math.isfinite(speed) and speed > 0 else self.set_speed
        else:
            if self.mode != "GUIDED":
                if not change_mode:
                    return DENIED
                self.set_mode("GUIDED", t)
            leg_speed = self.set_speed  # ArduCopter ignores param1
        self.speed_limit = min(leg_speed, SPEED_MAX_MPS)
        if math.isfinite(yaw_rad):
            self.yaw_target = wrap_pi(yaw_rad)
        self.nav = "track"
        self.nav_accel = None
        self.target = (self.target[0] if e is None else e, self.target[1] if n is None else n,
                       max(self.quad.u if up is None else up, 0.5))
        self.faults.mark_goto(t)
        return ACCEPTED

    def loiter(self, t: float) -> int:
        """NAV_LOITER_UNLIM: PX4 AUTO.LOITER, ArduCopter LOITER."""
        return self.set_mode("HOLD" if self.px4 else "LOITER", t)

    def set_home(self, here: bool, e: float, n: float, alt_amsl: float) -> None:
        self.home = ((self.quad.e, self.quad.n, self.cfg.home_alt_amsl_m + self.quad.u)
                     if here else (e, n, alt_amsl))

    # ---- PX4 offboard ----------------------------------------------------------------------
    def setpoint(self, e: float | None, n: float | None, up: float | None, yaw_rad: float,
                 t: float) -> None:
        """A position setpoint (reported frame; None = that axis ignored) arrived at t."""
        self._setpoints.append(t)
        self._last_sp = (e, n, up, yaw_rad)
        if self.mode == "OFFBOARD" and not self.landed:
            self._track_setpoint(e, n, up, yaw_rad)

    def _track_setpoint(self, e, n, up, yaw_rad) -> None:
        te, tn, tu = self.target
        self.target = (te if e is None else e, tn if n is None else n,
                       tu if up is None else max(up, 0.5))
        if math.isfinite(yaw_rad):
            self.yaw_target = wrap_pi(yaw_rad)

    def _loss_timeout_s(self) -> float:
        """COM_OF_LOSS_T in vehicle seconds: scaled by the speed-up, as PX4's SITL start-up
        scales it by its speed factor (the agent streams setpoints on the wall clock)."""
        return self.cfg.offboard_loss_timeout_s * max(self.cfg.speedup, 1.0)

    def _setpoint_stream_ok(self, t: float) -> bool:
        span = max(self.cfg.speedup, 1.0)  # one wall second, in vehicle seconds
        recent = [s for s in self._setpoints if t - s <= span]
        return (len(recent) >= self.cfg.offboard_min_rate_hz
                and t - recent[-1] <= self._loss_timeout_s())

    def _check_offboard(self, t: float) -> None:
        if self.mode == "OFFBOARD" and self._setpoints and not self.landed \
                and t - self._setpoints[-1] > self._loss_timeout_s():
            action = self.cfg.offboard_loss_action if self.rc_available else "HOLD"
            self.events.append((t, f"failsafe: offboard setpoints lost -> {action}"))
            if action in ("RTL", "LAND"):
                self._enter("HOLD", t)
                self._failsafe_at = (t + PX4_FAIL_ACT_T_S, action)
            else:
                self._enter(action, t)
        if self._failsafe_at is not None and t >= self._failsafe_at[0]:
            action = self._failsafe_at[1]
            self._failsafe_at = None
            self._enter(action, t)

    def _enter(self, name: str, t: float) -> None:
        self.mode = name
        self._apply_behaviour(t)

    # ---- physics -----------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Advance the truth by dt s of vehicle time."""
        c, q = self.cfg, self.quad
        self.t += dt
        t = self.t
        thrust = math.sqrt(q.fe * q.fe + q.fn * q.fn + (G + q.au) ** 2) / G
        self.battery.step(dt, self.armed, not self.landed, thrust)
        if (self.armed and self.landed and self.landed_since is not None
                and t - self.landed_since >= c.auto_disarm_s):
            self._disarm()
        if self.landed and not (self.armed and self.nav == "takeoff"):
            q.rest_on_ground()
            return
        self.landed = False
        if self.px4:
            self._check_offboard(t)
        de, dn = self.faults.gps_offset(t)
        te, tn, tu = self.target[0] - de, self.target[1] - dn, self.target[2]
        vz = None
        if self.nav == "land":
            vz = -(c.land_speed_mps if q.u < 3.0 else c.descent_rate_mps)
        q.step(dt, self.wind, (te, tn, tu), self.speed_limit, accel=self.nav_accel, vz=vz,
               yaw_target=self.yaw_target, free=self.nav == "drift", stop=self.nav == "brake")
        self._transitions(t)

    def _transitions(self, t: float) -> None:
        q = self.quad
        if self.nav == "brake" and q.ground_speed() < 0.05:
            self.nav = "track"
            self.target = (*self.reported_en(t), self.target[2])
        if self.nav == "takeoff" and abs(q.u - self.target[2]) < 0.15:
            if self.px4:
                self.mode = "HOLD"
            self.nav = "track"
        elif self.nav == "rtl_climb" and q.u >= self.target[2] - 0.3:
            self.nav = "rtl_return"
            self.target = (self.home[0], self.home[1], self.target[2])
        elif self.nav == "rtl_return":
            d = math.hypot(self.home[0] - q.e, self.home[1] - q.n)
            if d < 0.5 and q.ground_speed() < 0.5:
                self.nav = "land"
                self.target = (self.home[0], self.home[1], 0.0)
        if q.u <= 0.0 and self.nav == "land":
            q.rest_on_ground()
            self.landed = True
            self.landed_since = t
            self.nav = "idle"
        elif q.u < 0.0:
            q.u = 0.0
            q.vu = max(q.vu, 0.0)
