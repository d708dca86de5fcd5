"""PX4 Offboard position control: the agent's own search mode on PX4.

Why: a PX4 goto (DO_REPOSITION) flies in AUTO.LOITER, the mode a pilot's Hold selects too,
so a pilot's Hold would be invisible. In OFFBOARD only a program streaming setpoints can
keep the vehicle; any other mode is someone else's. If the stream stops (agent killed),
PX4's offboard-loss failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT) takes the vehicle.

The streamer sends a position setpoint (plus velocity feed-forward) at `rate_hz` (PX4 needs
> 2 Hz): a carrot moving along the leg at the commanded speed (ramping up and down at
accel_mps2, stopping at the end), never more than `max_lead_m` ahead of the vehicle. The
carrot moves on the vehicle clock, so a faster-than-real-time simulator changes nothing.
Once the vehicle has been in OFFBOARD and reports any other mode, the streamer stops for
good (pre-empted): the pilot or the autopilot's failsafe has the vehicle, nothing more is
sent, and a later goto is refused with LinkError.

Frames: the carrot works in local east/north metres around the leg's start (flat earth);
setpoints go out as WGS84 lat/lon with altitude AMSL (m).
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from agent.io.geo import Origin
from agent.vehicle.link import LinkError, Position, VehicleState

log = logging.getLogger(__name__)

OFFBOARD = "OFFBOARD"  # PX4 main mode 6, in the HEARTBEAT's and in MAVSDK's names


def _mode(st: VehicleState) -> str | None:
    """The HEARTBEAT's own mode name, else MAVSDK's."""
    return st.mode.name if st.mode is not None else st.flight_mode


@dataclass(frozen=True)
class Setpoint:
    """One position setpoint: WGS84 (deg), altitude AMSL (m), yaw from north clockwise
    (deg), and the carrot's velocity and acceleration north/east (m/s, m/s^2) as
    feed-forward (MavsdkLink sends all three in PX4's local NED frame when it has
    LOCAL_POSITION_NED)."""

    lat_deg: float
    lon_deg: float
    abs_alt_m: float
    north_mps: float
    east_mps: float
    yaw_deg: float
    north_mps2: float = 0.0
    east_mps2: float = 0.0


def setpoint_local_ned(sp: Setpoint, fix: Position | None,
                       local: tuple[float, ...] | None) -> tuple[float, float, float] | None:
    """`sp` in PX4's local NED frame (north, east, down m), placed relative to the vehicle:
    its global `fix`, and its `local` position (t_s, n, e, d, vn, ve, vd: LOCAL_POSITION_NED)
    carried to the fix's time by its velocity (the two messages are not sent together). None
    without both or when they are over 1 s apart."""
    if fix is None or local is None or abs(fix.t_s - local[0]) > 1.0:
        return None
    t, n, e, d, vn, ve, vd = local
    dt = fix.t_s - t
    de, dn = Origin(fix.lat_deg, fix.lon_deg).to_local(sp.lat_deg, sp.lon_deg)
    return (n + vn * dt + float(dn), e + ve * dt + float(de),
            d + vd * dt - (sp.abs_alt_m - fix.abs_alt_m))


def carrot_step(carrot: tuple[float, float], v_mps: float, end: tuple[float, float],
                vehicle: tuple[float, float], speed_mps: float, dt_s: float, *,
                accel_mps2: float = 1.0, max_lead_m: float = 8.0,
                ) -> tuple[tuple[float, float], float, tuple[float, float]]:
    """Advance the carrot `dt_s` seconds toward `end` (local east/north m); v_mps is its
    speed before the step.

    Its speed ramps up at accel_mps2 to speed_mps, holds, and ramps down at the same rate
    into the end point (min(speed, v + a dt, sqrt(2 a remaining))), so the vehicle never has
    a lag to catch up by flying faster than speed_mps. It waits (speed 0) while it is more
    than `max_lead_m` ahead of the vehicle. Returns (new carrot (e, n), its speed (m/s),
    velocity feed-forward (ve, vn) m/s); speed and feed-forward are zero at the end.
    """
    if speed_mps <= 0 or dt_s < 0 or accel_mps2 <= 0:
        raise ValueError(f"carrot_step: speed_mps {speed_mps}, dt_s {dt_s} and accel_mps2 "
                         f"{accel_mps2} must be positive")
    de, dn = end[0] - carrot[0], end[1] - carrot[1]
    remaining = math.hypot(de, dn)
    if remaining < 1e-3:
        return (float(end[0]), float(end[1])), 0.0, (0.0, 0.0)
    ue, un = de / remaining, dn / remaining
    lead = math.hypot(carrot[0] - vehicle[0], carrot[1] - vehicle[1])
    if lead > max_lead_m:
        return carrot, 0.0, (0.0, 0.0)
    v = min(speed_mps, max(v_mps, 0.0) + accel_mps2 * dt_s,
            math.sqrt(2.0 * accel_mps2 * remaining))
    step = v * dt_s
    if step >= remaining - 0.02:  # the last few cm: arrive instead of creeping
        return (float(end[0]), float(end[1])), 0.0, (0.0, 0.0)
    return (carrot[0] + ue * step, carrot[1] + un * step), v, (ue * v, un * v)


class Px4Offboard:
    """Streams offboard position setpoints for one PX4 vehicle (asyncio; one event loop).

    send: sends one setpoint (non-blocking enough to call from the loop, or wrapped by the
    caller); set_offboard: commands PX4 into OFFBOARD, raising LinkError if refused;
    state: the link's latest VehicleState (mode, position, attitude, time_s); halt: stops
    whatever the link itself resends (called on stop and on pre-emption).
    """

    def __init__(self, send: Callable[[Setpoint], Awaitable[None]],
                 set_offboard: Callable[[], Awaitable[None]],
                 state: Callable[[], VehicleState], *,
                 halt: Callable[[], None] | None = None, rate_hz: float = 20.0,
                 accel_mps2: float = 1.0, max_lead_m: float = 8.0,
                 mode_timeout_s: float = 5.0) -> None:
        if rate_hz < 5.0:
            raise ValueError(f"rate_hz {rate_hz}: PX4 needs > 2 Hz; use at least 5")
        self._send = send
        self._set_offboard = set_offboard
        self._state = state
        self._halt = halt
        self.rate_hz = rate_hz
        self.accel_mps2 = accel_mps2
        self.max_lead_m = max_lead_m
        self.mode_timeout_s = mode_timeout_s
        self.max_dt_s = 3.0 / rate_hz  # vehicle s; allows a simulator up to 3x real time
        self._task: asyncio.Task[None] | None = None
        self._origin: Origin | None = None  # local frame of the current leg
        self._carrot = (0.0, 0.0)
        self._v = 0.0  # carrot speed, m/s
        self._end = (0.0, 0.0)
        self._alt = 0.0
        self._yaw_deg = 0.0
        self._speed = 1.0
        self._moving = False
        self._t_prev: float | None = None
        self._seen_offboard = False
        self.preempted_by: str | None = None  # the mode that took the vehicle from us
        self.sent = 0  # setpoints sent (for tests and the log)

    @property
    def streaming(self) -> bool:
        return self._task is not None and not self._task.done()

    def _vehicle_local(self, st: VehicleState) -> tuple[float, float]:
        assert self._origin is not None and st.position is not None
        e, n = self._origin.to_local(st.position.lat_deg, st.position.lon_deg)
        return float(e), float(n)

    def _here(self) -> VehicleState:
        st = self._state()
        if st.position is None:
            raise LinkError("offboard: no vehicle position yet")
        return st

    def _hold_at_vehicle(self, st: VehicleState, abs_alt_m: float | None = None) -> None:
        p = st.position
        assert p is not None
        self._origin = Origin(p.lat_deg, p.lon_deg)
        self._carrot = self._end = (0.0, 0.0)
        self._v = 0.0
        self._alt = p.abs_alt_m if abs_alt_m is None else abs_alt_m
        self._moving = False
        self._t_prev = st.time_s

    async def start(self) -> None:
        """Stream a setpoint at the current position, then command OFFBOARD and wait until
        the vehicle reports it. Raises LinkError if refused, or after a pre-emption."""
        self._refuse_if_preempted()
        if self.streaming and _mode(self._state()) == OFFBOARD:
            return
        st = self._here()
        self._hold_at_vehicle(st)
        if st.attitude is not None:
            self._yaw_deg = math.degrees(st.attitude.yaw_rad)
        self._seen_offboard = False
        if not self.streaming:
            self._task = asyncio.get_running_loop().create_task(self._run())
        await asyncio.sleep(5.0 / self.rate_hz)  # PX4 wants setpoints before the switch
        await self._set_offboard()
        loop = asyncio.get_running_loop()
        t_end = loop.time() + self.mode_timeout_s
        while _mode(self._state()) != OFFBOARD:
            if loop.time() > t_end or not self.streaming:
                self.stop()
                raise LinkError(f"offboard: vehicle did not enter OFFBOARD within "
                                f"{self.mode_timeout_s:.0f} s (mode {_mode(self._state())})")
            await asyncio.sleep(0.05)
        self._seen_offboard = True

    async def goto(self, lat_deg: float, lon_deg: float, abs_alt_m: float,
                   speed_mps: float, yaw_deg: float | None = None) -> None:
        """Fly a straight leg from here to the point at speed_mps and hold there, facing
        `yaw_deg` (clockwise from north; None keeps the heading). Returns once the leg is
        set (the carrot then moves on its own)."""
        if not speed_mps > 0:
            raise LinkError(f"offboard goto: speed_mps {speed_mps} must be > 0 "
                            "(set flight.speed_mps)")
        await self.start()
        st = self._here()
        # The new leg starts at the vehicle: its local frame is centred there.
        self._hold_at_vehicle(st, abs_alt_m)
        e, n = self._origin.to_local(lat_deg, lon_deg)  # type: ignore[union-attr]
        self._end = (float(e), float(n))
        self._speed = float(speed_mps)
        if yaw_deg is not None and math.isfinite(yaw_deg):
            self._yaw_deg = float(yaw_deg)
        self._moving = True

    def hold_here(self) -> None:
        """Hold at the vehicle's current position (keeps streaming)."""
        self._refuse_if_preempted()
        self._hold_at_vehicle(self._here())

    def stop(self) -> None:
        """Stop streaming now; nothing more is sent. Idempotent."""
        if self._task is not None and not self._task.done():
            self._task.cancel()
        self._task = None
        if self._halt is not None:
            self._halt()

    def _refuse_if_preempted(self) -> None:
        if self.preempted_by is not None:
            raise LinkError(f"offboard: the vehicle left OFFBOARD for {self.preempted_by} "
                            "(the pilot or the autopilot's failsafe); the agent does not "
                            "take it back")

    def _next_setpoint(self, st: VehicleState) -> Setpoint:
        assert self._origin is not None
        ve = vn = ae = an = 0.0
        if self._moving and st.position is not None:
            t = st.time_s
            # A stalled event loop (the mission computing) stalls the stream; PX4 holds the
            # last setpoint meanwhile. Letting the carrot jump by the whole stall afterwards
            # made the vehicle catch up at +18% (4.7 m/s for 4, measured on SIH): the carrot
            # advances at most max_dt_s per setpoint, so a stall costs time, not speed.
            dt = 0.0 if t is None or self._t_prev is None else min(max(t - self._t_prev, 0.0),
                                                                     self.max_dt_s)
            self._t_prev = t
            v_before = self._v
            self._carrot, self._v, (ve, vn) = carrot_step(
                self._carrot, self._v, self._end, self._vehicle_local(st), self._speed, dt,
                accel_mps2=self.accel_mps2, max_lead_m=self.max_lead_m)
            if dt > 0 and self._v > 0:
                # acceleration feed-forward on the ramps: without it PX4 lags the carrot
                # and overshoots the speed catching up (measured 4.7 m/s for 4 on SIH)
                a = max(-self.accel_mps2, min(self.accel_mps2, (self._v - v_before) / dt))
                ae, an = ve / self._v * a, vn / self._v * a
            if self._carrot == self._end:
                self._moving = False
        lat, lon = self._origin.to_wgs84(*self._carrot)
        return Setpoint(float(lat), float(lon), self._alt, vn, ve, self._yaw_deg, an, ae)

    async def _run(self) -> None:
        period = 1.0 / self.rate_hz
        loop = asyncio.get_running_loop()
        t_next = loop.time()
        while True:
            st = self._state()
            mode = _mode(st)
            if mode == OFFBOARD:
                self._seen_offboard = True
            elif self._seen_offboard:
                self.preempted_by = mode
                log.warning("vehicle left OFFBOARD for %s: offboard stream stopped", mode)
                if self._halt is not None:
                    self._halt()
                return
            try:
                await self._send(self._next_setpoint(st))
                self.sent += 1
            except LinkError as e:
                log.debug("offboard setpoint not sent: %s", e)
            t_next += period
            await asyncio.sleep(max(0.0, t_next - loop.time()))
