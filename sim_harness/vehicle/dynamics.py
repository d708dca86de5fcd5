"""Point-mass multirotor: a position controller with speed, acceleration and jerk limits, and
the attitude its thrust implies from an airframe model of its own.

Frames: east/north/up metres in the site frame, velocities m/s. Wind is the vector the air
moves TOWARD (east, north m/s).

Airframe (attitude): the air-relative velocity ``V_air = wind - v_ground`` drags the
vehicle along ``V_air`` with the force ``c_rotor |V| + 1/2 rho CdA |V|^2`` (rotor drag, linear
in speed, plus body drag). The thrust balances gravity, drag and the acceleration the
controller asks for, so the hover tilt in a steady wind ``V`` is
``atan((c_rotor V + 1/2 rho CdA V^2) / (m g))``, leaning upwind, and a braking vehicle leans
back by ``atan(a / g)`` on top. The defaults (1.5 kg, 0.369 N s/m, CdA 0.0847 m^2) put the
hover tilt at 6.2 deg in 3 m/s and 15.9 deg in 6 m/s, near ArduCopter SITL's ``+`` quad
(measured 6.1 and 15.5 deg); ``Airframe.px4_sih()`` tilts in ``V`` as that one does in
``2 V``, as PX4's SIH quad was measured to. The agent's wind calibration (a power law of
tan(tilt)) is a different function: the two agree only as closely as a calibration would.

Controller: the horizontal speed toward the target follows ArduPilot's square-root
controller (linear gain near the target, constant deceleration ``accel`` farther out),
capped by the speed limit; the velocity error becomes an acceleration (time constant
``vel_tau_s``), capped by ``accel`` and slewed at ``jerk``, which gives the braking
transient on arrival (a deceleration of ``accel`` with the tilt it implies, a short
settling tail). Vertical speed is a proportional climb/descent with its own limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

G = 9.80665


@dataclass(frozen=True)
class Airframe:
    """Mass and drag of the vehicle; the source of its tilt in wind (SI units)."""

    mass_kg: float = 1.5
    rotor_drag_ns_per_m: float = 0.369  # linear (induced/flapping) drag, N per m/s
    drag_area_m2: float = 0.0847  # body Cd * A, m^2
    air_density_kg_m3: float = 1.225
    attitude_tau_s: float = 0.1  # the attitude follows the thrust demand with this lag

    @classmethod
    def px4_sih(cls) -> Airframe:
        """PX4 SIH's quad: tilts in V as the default does in 2 V (linear x2, quadratic x4)."""
        d = cls()
        return cls(rotor_drag_ns_per_m=2 * d.rotor_drag_ns_per_m,
                   drag_area_m2=4 * d.drag_area_m2)

    def drag_force_n(self, speed_mps: float) -> float:
        """Drag magnitude, N, at this air-relative speed."""
        s = abs(speed_mps)
        body = 0.5 * self.air_density_kg_m3 * self.drag_area_m2
        return self.rotor_drag_ns_per_m * s + body * s * s

    def drag_accel(self, air_e: float, air_n: float) -> tuple[float, float]:
        """(east, north) m/s^2 the air pushes the vehicle with; V_air = wind - v_ground."""
        s = math.hypot(air_e, air_n)
        if s <= 0.0:
            return 0.0, 0.0
        a = self.drag_force_n(s) / self.mass_kg
        return a * air_e / s, a * air_n / s

    def hover_tilt_rad(self, air_speed_mps: float) -> float:
        """Steady-hover tilt, rad, in this air-relative speed."""
        return math.atan(self.drag_force_n(air_speed_mps) / (self.mass_kg * G))


@dataclass(frozen=True)
class Limits:
    """Position-controller limits. Defaults: ArduCopter's (WPNAV_ACCEL 2.5 m/s^2, PSC jerk
    5 m/s^3, BRAKE mode 7.5 m/s^2 deceleration)."""

    accel_mps2: float = 2.5
    brake_accel_mps2: float = 7.5
    jerk_mps3: float = 5.0
    pos_gain: float = 1.0  # 1/s: speed = gain * distance near the target
    vel_tau_s: float = 0.25
    climb_mps: float = 2.5
    descent_mps: float = 1.5
    land_mps: float = 0.7  # final descent below 3 m
    vert_accel_mps2: float = 4.0
    yaw_rate_dps: float = 90.0


def sqrt_controller(dist_m: float, gain: float, accel: float) -> float:
    """Speed toward a target dist_m away: gain*d near it, sqrt(2 a (d - a/(2 gain^2))) far."""
    linear = accel / (gain * gain)
    if dist_m <= linear:
        return gain * dist_m
    return math.sqrt(2.0 * accel * (dist_m - 0.5 * linear))


def stopping_distance(speed_mps: float, gain: float, accel: float) -> float:
    """Distance the square-root controller takes to stop from this speed (inverse of it)."""
    if speed_mps <= accel / gain:
        return speed_mps / gain
    return speed_mps * speed_mps / (2.0 * accel) + 0.5 * accel / (gain * gain)


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class PointMassQuad:
    """Truth state and its integration. Call ``step`` with a target, or with ``free=True``
    (level attitude, the wind carries the vehicle: ALT_HOLD without stick)."""

    def __init__(self, airframe: Airframe, limits: Limits, east_m: float = 0.0,
                 north_m: float = 0.0, up_m: float = 0.0) -> None:
        self.airframe = airframe
        self.limits = limits
        self.e, self.n, self.u = east_m, north_m, up_m
        self.ve = self.vn = self.vu = 0.0
        self.ae = self.an = self.au = 0.0
        self.yaw = 0.0
        self.fe = self.fn = 0.0  # horizontal specific thrust the attitude shows (lagged)
        self._fe_cmd = self._fn_cmd = 0.0

    # ---- integration -------------------------------------------------------------------
    def step(self, dt: float, wind: tuple[float, float], target: tuple[float, float, float],
             speed_limit: float, *, accel: float | None = None, vz: float | None = None,
             yaw_target: float | None = None, free: bool = False, stop: bool = False) -> None:
        """Advance dt s toward target (east, north, up); vz overrides the vertical speed
        demand (m/s, up positive); accel overrides the horizontal acceleration limit; stop
        demands zero horizontal velocity wherever that ends (ArduCopter BRAKE)."""
        lim = self.limits
        drag = self.airframe.drag_accel(wind[0] - self.ve, wind[1] - self.vn)
        if free:
            ae, an = drag
            self.ae, self.an = ae, an  # thrust level: only the drag accelerates it
        else:
            amax = lim.accel_mps2 if accel is None else accel
            ee, en = target[0] - self.e, target[1] - self.n
            d = math.hypot(ee, en)
            vmag = min(speed_limit, sqrt_controller(d, lim.pos_gain, amax)) if d > 0 else 0.0
            vde, vdn = (ee / d * vmag, en / d * vmag) if d > 0 and not stop else (0.0, 0.0)
            ae, an = (vde - self.ve) / lim.vel_tau_s, (vdn - self.vn) / lim.vel_tau_s
            a = math.hypot(ae, an)
            # braking may use more than the planned deceleration: the controller's reserve
            # for the lag of the velocity loop (no overshoot)
            cap = amax * (1.5 if ae * self.ve + an * self.vn < 0 and not stop else 1.0)
            if a > cap:
                ae, an = ae * cap / a, an * cap / a
            dae, dan = ae - self.ae, an - self.an
            da = math.hypot(dae, dan)
            # a stop unwinds its deceleration as fast as the velocity loop asks (no reversal)
            jerk = 2.0 * amax / lim.vel_tau_s if stop else lim.jerk_mps3
            step = jerk * dt * max(1.0, amax / lim.accel_mps2)
            if da > step:
                dae, dan = dae * step / da, dan * step / da
            self.ae += dae
            self.an += dan
        self.ve += self.ae * dt
        self.vn += self.an * dt
        self.e += self.ve * dt
        self.n += self.vn * dt
        # vertical
        if vz is None:
            vz = max(-lim.descent_mps, min(lim.climb_mps, 1.5 * (target[2] - self.u)))
        au = (vz - self.vu) / 0.2
        self.au = max(-lim.vert_accel_mps2, min(lim.vert_accel_mps2, au))
        self.vu += self.au * dt
        self.u += self.vu * dt
        # yaw
        if yaw_target is not None:
            dy = wrap_pi(yaw_target - self.yaw)
            ys = math.radians(lim.yaw_rate_dps) * dt
            self.yaw = wrap_pi(self.yaw + max(-ys, min(ys, dy)))
        # the thrust's horizontal part: the acceleration minus what the drag supplies
        fe, fn = (0.0, 0.0) if free else (self.ae - drag[0], self.an - drag[1])
        k = 1.0 - math.exp(-dt / self.airframe.attitude_tau_s)
        self.fe += k * (fe - self.fe)
        self.fn += k * (fn - self.fn)

    def rest_on_ground(self) -> None:
        """On the ground: no motion, level."""
        self.u = 0.0
        self.ve = self.vn = self.vu = 0.0
        self.ae = self.an = self.au = 0.0
        self.fe = self.fn = 0.0

    # ---- outputs ------------------------------------------------------------------------
    def roll_pitch(self) -> tuple[float, float]:
        """(roll, pitch) rad, aerospace ZYX at the current yaw: body z along minus thrust."""
        tz = G + self.au
        norm = math.sqrt(self.fe * self.fe + self.fn * self.fn + tz * tz)
        zn, ze, zd = -self.fn / norm, -self.fe / norm, tz / norm
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        xp = cy * zn + sy * ze
        yp = -sy * zn + cy * ze
        return math.asin(max(-1.0, min(1.0, -yp))), math.atan2(xp, zd)

    def tilt_rad(self) -> float:
        """Angle of the thrust from vertical, rad."""
        return math.atan2(math.hypot(self.fe, self.fn), G + self.au)

    def ground_speed(self) -> float:
        return math.hypot(self.ve, self.vn)

    def stopping_point(self, accel: float) -> tuple[float, float]:
        """Where braking at `accel` with the square-root controller ends, (east, north)."""
        s = self.ground_speed()
        if s <= 0.0:
            return self.e, self.n
        d = stopping_distance(s, self.limits.pos_gain, accel)
        return self.e + self.ve / s * d, self.n + self.vn / s * d
