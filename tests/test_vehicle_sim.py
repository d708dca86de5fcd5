"""The scripted vehicle's flight controller and dynamics, driven in lockstep (a test clock and
`ScriptedVehicle.step_to`, MAVLink messages fed to `handle`): what the real autopilots' SITL
builds do and the vehicle must do too. Also the in-process vehicle's attitude model.

Measured on the real SITL (see sim_harness/vehicle/autopilot.py): ArduCopter flies a goto at
WPNAV_SPEED 10 m/s (9.78-9.79 m/s), at 3.05 m/s after DO_CHANGE_SPEED 3 for every later goto,
and at 9.96 m/s after BRAKE -> GUIDED; its hover tilt is 6.1 deg in 3 m/s and 15.5 in 6 m/s;
PX4 v1.15.2: MPC_XY_CRUISE 5, COM_OF_LOSS_T 1.0, COM_OBL_RC_ACT 0 (Position mode).
"""

from __future__ import annotations

import asyncio
import math
import socket
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from agent.io.geo import Origin
from agent.science.wind import WindCalibration, wind_from_attitude
from sim_harness.inprocess import InProcessVehicle
from sim_harness.vehicle import ConstantWindBlobEnv, ScriptedVehicle, VehicleConfig
from sim_harness.vehicle.dynamics import Airframe, G
from tests.helpers import free_port

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
GCS = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
_RX = mavlink.MAVLink(None)


class Clock:
    def __init__(self) -> None:
        self.t = 1.0

    def __call__(self) -> float:
        return self.t


class Sim:
    """A scripted vehicle on a test clock: send() feeds it a message, run() steps the clock."""

    def __init__(self, wind=(0.0, 0.0), **kw) -> None:
        self.clock = Clock()
        kw.setdefault("port", free_port())  # ACKs go here; nobody needs to listen
        self.cfg = VehicleConfig(**kw)
        self.v = ScriptedVehicle(self.cfg, ConstantWindBlobEnv(wind_en=wind), clock=self.clock)
        self.fc = self.v.fc

    def send(self, msg) -> int | None:
        """Deliver one message; for a command, its MAV_RESULT (from the command log)."""
        n = len(self.v.command_log)
        (m,) = _RX.parse_buffer(msg.pack(GCS))
        self.v.handle(m)
        return self.v.command_log[-1][2] if len(self.v.command_log) > n else None

    def command(self, cmd: int, *p: float) -> int | None:
        p = (list(p) + [0.0] * 7)[:7]
        return self.send(GCS.command_long_encode(1, 1, cmd, 0, *p))

    def set_mode(self, name: str) -> int | None:
        from sim_harness.vehicle.mode_tables import APM_MODES, PX4_MODES

        if self.fc.px4:
            main, sub = PX4_MODES[name]
            return self.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, main, sub)
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, APM_MODES[name])

    def goto(self, e: float, n: float, up: float, speed: float = -1.0) -> int | None:
        lat, lon = self.cfg.origin.to_wgs84(e, n)
        return self.send(GCS.command_int_encode(
            1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
            speed, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, math.nan,
            int(round(lat * 1e7)), int(round(lon * 1e7)), up))

    def run(self, seconds: float, dt: float = 0.05,
            each: Callable[[Sim], None] | None = None) -> list[tuple]:
        """Step the clock; returns per step (t, e, n, up, ground speed, along-track accel)."""
        out = []
        q = self.fc.quad
        for _ in range(int(round(seconds / dt))):
            if each is not None:
                each(self)
            self.clock.t += dt
            self.v.step_to(self.clock.t)
            s = q.ground_speed()
            along = (q.ae * q.ve + q.an * q.vn) / s if s > 1e-9 else 0.0
            out.append((self.clock.t, q.e, q.n, q.u, s, along))
        return out

    def take_off(self, alt: float = 10.0) -> None:
        if self.fc.px4:
            assert self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
            hold_alt = self.cfg.home_alt_amsl_m + alt
            assert self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan,
                                math.nan, hold_alt) == ACCEPTED
        else:
            assert self.set_mode("GUIDED") == ACCEPTED
            assert self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
            assert self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == ACCEPTED
        self.run(alt / 2.0 + 6.0)
        assert abs(self.fc.quad.u - alt) < 0.1 and not self.fc.landed


@pytest.fixture
def sim() -> Iterator[Callable[..., Sim]]:
    made: list[Sim] = []

    def make(**kw) -> Sim:
        s = Sim(**kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.v.stop()


def max_speed(rows) -> float:
    return max(r[4] for r in rows)


# --- ArduCopter: speed, hold, arrival -------------------------------------------------------


def test_ardupilot_goto_speed_is_wpnav_until_changed_and_reset_by_a_mode_change(sim) -> None:
    s = sim(flavour="ardupilot")
    s.take_off()
    assert s.goto(0.0, 80.0, 10.0) == ACCEPTED
    assert 9.7 < max_speed(s.run(20.0)) <= 10.0 + 1e-6  # WPNAV_SPEED, nothing commanded
    assert s.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0, -1) == ACCEPTED
    s.goto(0.0, 0.0, 10.0)
    assert abs(max_speed(s.run(35.0)) - 3.0) < 0.02
    s.goto(0.0, 40.0, 10.0)  # the guided speed holds for later gotos
    assert abs(max_speed(s.run(20.0)) - 3.0) < 0.02
    # hold as MAVSDK sends it (BRAKE); a speed is refused there; the next goto re-enters
    # GUIDED, which resets the speed to WPNAV_SPEED
    assert s.set_mode("BRAKE") == ACCEPTED and s.fc.mode == "BRAKE"
    assert s.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 4.0, -1) == FAILED
    s.run(5.0)
    assert s.goto(0.0, 120.0, 10.0) == ACCEPTED and s.fc.mode == "GUIDED"
    assert 9.7 < max_speed(s.run(15.0)) <= 10.0 + 1e-6
    # a goto outside GUIDED without the change-mode flag is refused, as ArduCopter does
    s.set_mode("LOITER")
    lat, lon = s.cfg.origin.to_wgs84(0.0, 0.0)
    assert s.send(GCS.command_int_encode(
        1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
        -1, 0, 0, math.nan, int(lat * 1e7), int(lon * 1e7), 10.0)) == DENIED


def test_brake_stops_hard_with_the_tilt_it_implies(sim) -> None:
    s = sim(flavour="ardupilot")
    s.take_off()
    s.goto(0.0, 200.0, 10.0)
    s.run(10.0)
    q = s.fc.quad
    v0, n0 = q.ground_speed(), q.n
    assert v0 > 9.5
    s.set_mode("BRAKE")
    rows = s.run(6.0)
    t_stop = next(r[0] for r in rows if r[4] < 0.05) - rows[0][0] + 0.05
    # BRAKE's 7.5 m/s^2 (drag helps): stopped in under v/7.5 + settling, a short way on
    assert t_stop < v0 / 7.5 + 1.0
    assert v0**2 / (2 * 11.0) < q.n - n0 < v0**2 / (2 * 5.0) + 1.5
    assert min(r[5] for r in rows) < -6.0  # the deceleration itself
    # and the vehicle stays where it stopped
    rest = s.run(5.0)
    assert max(r[4] for r in rest) < 0.05 and s.fc.mode == "BRAKE"


def test_arrival_brakes_at_about_2_5_mps2_leaning_back_then_settles(sim) -> None:
    s = sim(flavour="ardupilot")
    s.take_off()
    s.goto(0.0, 60.0, 10.0)
    tilts, pitches, rows = [], [], []

    def watch(sim_: Sim) -> None:
        q = sim_.fc.quad
        back = -(q.fe * q.ve + q.fn * q.vn) / max(q.ground_speed(), 1e-9)
        tilts.append(math.degrees(math.atan2(back, G + q.au)))  # thrust tilted against v
        pitches.append(math.degrees(sim_.v._msgs.attitude()[1]))

    rows = s.run(25.0, each=watch)
    decel = [r for r in rows if r[2] > 30.0]
    peak = min(r[5] for r in decel)
    assert -3.8 < peak < -2.0, peak  # WPNAV_ACCEL 2.5 planned, some catch-up at the end
    # flying north at yaw 0 and braking: thrust leans back (south), the nose up
    assert 8.0 < max(tilts) < 20.0
    assert max(pitches) > 8.0
    assert max(r[2] for r in rows) < 60.0 + 0.05  # no overshoot
    e, n, up, speed = rows[-1][1:5]
    assert math.hypot(e, n - 60.0) < 0.01 and speed < 0.01 and abs(up - 10.0) < 0.05


# --- the airframe: tilt in wind ---------------------------------------------------------------


def test_airframe_tilt_matches_arducopter_sitl_and_px4_sih_reads_twice() -> None:
    a = Airframe()
    assert abs(math.degrees(a.hover_tilt_rad(3.0)) - 6.1) < 0.3
    assert abs(math.degrees(a.hover_tilt_rad(6.0)) - 15.5) < 0.5
    assert a.hover_tilt_rad(0.0) == 0.0
    sih = Airframe.px4_sih()
    for v in (0.5, 1.0, 2.0, 4.0):
        assert sih.hover_tilt_rad(v) == pytest.approx(a.hover_tilt_rad(2 * v), rel=1e-12)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_hover_attitude_leans_upwind_by_the_airframe_tilt(sim, flavour) -> None:
    wind = (-2.0, 3.0)  # toward north-west: lean south-east
    s = sim(flavour=flavour, wind=wind, attitude_noise_deg=0.0, roll_bias_deg=0.0)
    s.take_off(5.0)
    s.run(10.0)
    roll, pitch, yaw = s.v._msgs.attitude()
    we, wn = wind_from_attitude(roll, pitch, yaw, WindCalibration(roll_bias_rad=0.0))
    # the calibration is a different law: direction exact, speed within its fit
    assert math.degrees(abs(math.atan2(float(we), float(wn)) - math.atan2(*wind))) < 0.5
    assert abs(math.hypot(we, wn) - math.hypot(*wind)) < 0.15
    tilt = math.acos(math.cos(roll) * math.cos(pitch))
    assert tilt == pytest.approx(Airframe().hover_tilt_rad(math.hypot(*wind)), abs=1e-4)


@pytest.mark.parametrize("yaw", [0.0, 1.1, -2.5])
def test_synthetic_flights_attitude_is_the_airframes_not_the_agents_law(yaw) -> None:
    """`sim_harness.synth.hover_attitude` (recorded-flight attitude) is the harness's own
    drag balance: its tilt is Airframe.hover_tilt_rad, it leans upwind at any yaw, and it
    is the attitude the point-mass vehicle settles to in that wind."""
    from sim_harness.synth import hover_attitude
    from sim_harness.vehicle.dynamics import Limits, PointMassQuad

    wind = (-2.0, 3.0)
    roll, pitch = hover_attitude(*wind, yaw, roll_bias_rad=0.0)
    tilt = math.acos(math.cos(roll) * math.cos(pitch))
    assert tilt == pytest.approx(Airframe().hover_tilt_rad(math.hypot(*wind)), rel=1e-9)
    we, wn = wind_from_attitude(roll, pitch, yaw, WindCalibration(roll_bias_rad=0.0))
    assert math.degrees(abs(math.atan2(float(we), float(wn)) - math.atan2(*wind))) < 1e-6
    q = PointMassQuad(Airframe(), Limits(), up_m=5.0)
    q.yaw = yaw
    for _ in range(2000):  # 20 s at 10 ms holding the origin
        q.step(0.01, wind, (0.0, 0.0, 5.0), 5.0)
    assert q.roll_pitch() == pytest.approx((roll, pitch), abs=1e-6)
    assert hover_attitude(*wind, yaw)[0] == pytest.approx(roll + math.radians(0.15))


# --- battery -----------------------------------------------------------------------------------


def test_default_battery_is_a_quarter_after_five_minutes_and_empty_before_ten(sim) -> None:
    s = sim(flavour="ardupilot")
    s.take_off(5.0)
    t0 = s.clock.t
    s.run(300.0 - (s.clock.t - 1.0), dt=0.1)
    assert 20.0 < s.fc.battery.remaining_pct < 30.0
    hover_amps = s.fc.battery.current_a
    s.goto(0.0, 150.0, 5.0)  # 10 m/s: tilted, more thrust, more current
    s.run(5.0, dt=0.1)
    assert s.fc.battery.current_a > 1.2 * hover_amps
    while s.fc.battery.remaining_pct > 0.0:
        s.run(10.0, dt=0.1)
    assert 5 * 60 < s.clock.t - t0 < 10 * 60
    assert s.fc.battery.voltage_v() < 3 * 3.6


# --- PX4: reposition, offboard and its failsafe ---------------------------------------------


def test_px4_reposition_is_hold_at_cruise_or_the_given_speed(sim) -> None:
    s = sim(flavour="px4")
    s.take_off(5.0)
    assert s.fc.mode == "HOLD"
    assert s.goto(0.0, 60.0, 5.0) == ACCEPTED and s.fc.mode == "HOLD"
    assert 4.9 < max_speed(s.run(20.0)) <= 5.0 + 1e-6  # MPC_XY_CRUISE
    s.goto(0.0, 0.0, 5.0, speed=3.0)  # param1
    assert abs(max_speed(s.run(25.0)) - 3.0) < 0.02
    # no RC: a ground station cannot select a manual mode; the pilot (a transmitter) can
    assert s.set_mode("POSCTL") == DENIED and s.fc.mode == "HOLD"
    assert s.v.pilot_set_mode("POSCTL") == ACCEPTED and s.fc.mode == "POSCTL"


def _local_setpoint(n: float, e: float, up: float):
    mask = 0b110111111000  # position only
    return GCS.set_position_target_local_ned_encode(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                    n, e, -up, 0, 0, 0, 0, 0, 0, 0, 0)


def _global_setpoint(cfg: VehicleConfig, e: float, n: float, up: float):
    lat, lon = cfg.origin.to_wgs84(e, n)
    mask = 0b110111111000 | 1024  # position only, yaw ignored
    return GCS.set_position_target_global_int_encode(
        0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask, int(round(lat * 1e7)),
        int(round(lon * 1e7)), up, 0, 0, 0, 0, 0, 0, 0, 0)


class stream:  # noqa: N801 - used as a function
    """A per-step callback sending msg_of() every period_s; .last = when it last sent."""

    def __init__(self, msg_of: Callable[[], object], period_s: float) -> None:
        self.msg_of, self.period_s, self.last = msg_of, period_s, -math.inf

    def __call__(self, s: Sim) -> None:
        if s.clock.t - self.last >= self.period_s - 1e-9:
            self.last = s.clock.t
            s.send(self.msg_of())


def test_px4_offboard_needs_a_setpoint_stream_and_flies_to_the_latest(sim) -> None:
    s = sim(flavour="px4", start_east_m=3.0, start_north_m=-2.0)
    s.take_off(5.0)
    assert s.set_mode("OFFBOARD") == TEMP_REJECTED and s.fc.mode == "HOLD"
    s.run(1.5, each=stream(lambda: _local_setpoint(20.0, 10.0, 6.0), 1.0))  # 1 Hz: too slow
    assert s.set_mode("OFFBOARD") == TEMP_REJECTED
    local = stream(lambda: _local_setpoint(20.0, 10.0, 6.0), 0.2)  # 5 Hz, about the EKF origin
    s.run(1.0, each=local)
    assert s.set_mode("OFFBOARD") == ACCEPTED and s.fc.mode == "OFFBOARD"
    s.run(15.0, each=local)
    q = s.fc.quad
    assert math.hypot(q.e - 13.0, q.n - 18.0) < 0.05 and abs(q.u - 6.0) < 0.05
    # global setpoints (relative altitude), in the site frame
    s.run(20.0, each=stream(lambda: _global_setpoint(s.cfg, -10.0, 5.0, 4.0), 0.1))
    assert math.hypot(q.e + 10.0, q.n - 5.0) < 0.05 and abs(q.u - 4.0) < 0.05
    assert s.fc.mode == "OFFBOARD" and not s.fc.events[2:]


@pytest.mark.parametrize("rc, action, first, final", [
    (False, "POSCTL", "HOLD", "HOLD"),  # no RC: Hold, whatever COM_OBL_RC_ACT says
    (True, "POSCTL", "POSCTL", "POSCTL"),  # COM_OBL_RC_ACT 0, the default
    (True, "RTL", "HOLD", "RTL"),  # Hold for COM_FAIL_ACT_T (5 s), then the action
])
def test_px4_offboard_loss_failsafe(sim, rc, action, first, final) -> None:
    s = sim(flavour="px4", rc_available=rc, offboard_loss_action=action)
    s.take_off(5.0)
    target = stream(lambda: _local_setpoint(200.0, 0.0, 5.0), 0.1)  # far: MPC_XY_VEL_MAX
    s.run(1.0, each=target)
    assert s.set_mode("OFFBOARD") == ACCEPTED
    s.run(4.0, each=target)  # under way north
    t_last = target.last
    s.run(0.95 - (s.clock.t - t_last))  # < COM_OF_LOSS_T after the last setpoint
    assert s.fc.mode == "OFFBOARD"
    s.run(0.1)
    assert s.fc.mode == first
    ((t_fs, text),) = [e for e in s.fc.events if "failsafe" in e[1]]
    assert 1.0 < t_fs - t_last <= 1.0 + 0.06 and (first in text or action in text)
    n_lost = s.fc.quad.n
    s.run(5.0)
    assert s.fc.mode == final
    if final in ("HOLD", "POSCTL"):  # braked (from 12 m/s) and holding, not flying on
        rows = s.run(10.0)
        assert rows[-1][4] < 0.01 and s.fc.quad.n < n_lost + 12.0**2 / (2 * 2.5) + 15.0


# --- pilot switches -------------------------------------------------------------------------------


@pytest.mark.parametrize("flavour, mode, kind", [
    ("ardupilot", "LOITER", "hold"), ("ardupilot", "POSHOLD", "hold"),
    ("ardupilot", "BRAKE", "hold"), ("ardupilot", "ALT_HOLD", "drift"),
    ("ardupilot", "LAND", "land"), ("ardupilot", "RTL", "rtl"),
    ("px4", "POSCTL", "hold"), ("px4", "AUTO.LOITER", "hold"), ("px4", "ALTCTL", "drift"),
    ("px4", "LAND", "land"), ("px4", "RTL", "rtl"),
])
def test_pilot_switch_mid_leg_is_kept_and_flown(sim, flavour, mode, kind) -> None:
    wind = (3.0, 0.0)
    s = sim(flavour=flavour, wind=wind, start_east_m=-20.0, start_north_m=0.0)
    s.take_off(6.0)
    s.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 4.0, -1)
    if mode == "AUTO.LOITER":  # a goto is AUTO.LOITER already: fly this leg offboard
        t0 = s.clock.t
        carrot = stream(lambda: _global_setpoint(s.cfg, -20.0, (s.clock.t - t0) * 4.0, 6.0),
                        0.1)
        s.run(1.0, each=carrot)
        assert s.set_mode("OFFBOARD") == ACCEPTED
        s.run(7.0, each=carrot)
    else:
        s.goto(-20.0, 60.0, 6.0)
        s.run(8.0)
    q = s.fc.quad
    e0, n0 = q.e, q.n
    assert s.v.pilot_set_mode(mode) == ACCEPTED
    native = "HOLD" if mode == "AUTO.LOITER" else mode
    rows = s.run(40.0)
    assert s.fc.mode == native  # nothing switches it back
    if kind == "hold":
        assert math.hypot(q.e - e0, q.n - n0) < 6.0 and rows[-1][4] < 0.05
        assert abs(q.u - 6.0) < 0.1
    elif kind == "drift":  # level attitude: carried downwind at the wind's speed
        assert q.e - e0 > 40.0 and abs(q.ve - wind[0]) < 0.3 and abs(q.u - 6.0) < 0.1
    elif kind == "land":
        assert s.fc.landed and math.hypot(q.e - e0, q.n - n0) < 6.0
    else:
        assert s.fc.landed and math.hypot(q.e + 20.0, q.n) < 0.6


# --- over loopback: heartbeats, gas component ---------------------------------------------------


def _listen(port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.1)
    return sock


def _recv_until(sock: socket.socket, pred, timeout_s: float = 5.0):
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            data, _ = sock.recvfrom(65535)
        except TimeoutError:
            continue
        for m in rx.parse_buffer(data) or []:
            if pred(m):
                return m
    raise AssertionError("no such message")


@pytest.mark.timeout(60)
def test_heartbeat_custom_mode_numbers_and_a_gas_sensor_component() -> None:
    port = free_port()
    sock = _listen(port)
    v = ScriptedVehicle(VehicleConfig(port=port, flavour="ardupilot", speedup=5.0,
                                      gas_component_id=158), ConstantWindBlobEnv())
    try:
        v.start()
        expected = {"STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5,
                    "RTL": 6, "LAND": 9, "POSHOLD": 16, "BRAKE": 17, "SMART_RTL": 21}
        for name, number in expected.items():
            assert v.pilot_set_mode(name) == ACCEPTED
            hb = _recv_until(sock, lambda m, k=number: m.get_type() == "HEARTBEAT"
                             and m.custom_mode == k)
            assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
            assert hb.get_srcComponent() == 1
        gas = _recv_until(sock, lambda m: m.get_type() == "NAMED_VALUE_FLOAT")
        assert gas.get_srcComponent() == 158 and gas.get_srcSystem() == 1
    finally:
        v.stop()
        sock.close()


# --- the in-process vehicle ---------------------------------------------------------------------


class _Wind:
    def __init__(self, w) -> None:
        self.w = w

    def wind(self, t_s: float):
        return self.w

    def gas(self, t_s: float, e: float, n: float) -> float:
        return 420.0


def _inprocess_hover(airframe: Airframe | None, wind=(0.0, 3.0)) -> tuple[float, float]:
    """(tilt rad, thrust azimuth deg) of an in-process vehicle hovering in wind, lockstep."""
    veh = InProcessVehicle(_Wind(wind), Origin(47.0, 8.0), attitude_noise_deg=0.0,
                           roll_bias_deg=0.0, airframe=airframe, lockstep_s=0.1)

    async def go() -> None:
        await veh.connect(1.0)
        await veh.arm()
        await veh.takeoff(4.0)

    asyncio.run(go())
    for _ in range(200):
        veh.drain_gas()
    att = veh.drain_attitude()[-1][0]
    tilt = math.acos(math.cos(att.roll_rad) * math.cos(att.pitch_rad))
    return tilt, float(np.degrees(np.arctan2(-math.sin(att.roll_rad), math.sin(att.pitch_rad))))


def test_inprocess_attitude_comes_from_its_airframe_not_the_calibration() -> None:
    tilt, _ = _inprocess_hover(None)
    assert tilt == pytest.approx(Airframe().hover_tilt_rad(3.0), abs=1e-4)
    cal_tilt = math.atan(float(WindCalibration().tan_tilt(3.0)))
    assert abs(tilt - cal_tilt) > 1e-4  # a different law: not the agent's own inverse
    stiff = Airframe(rotor_drag_ns_per_m=0.1, drag_area_m2=0.02)
    tilt_stiff, _ = _inprocess_hover(stiff)
    assert tilt_stiff == pytest.approx(stiff.hover_tilt_rad(3.0), abs=1e-4)
    assert tilt_stiff < 0.5 * tilt


def test_inprocess_goto_flies_at_the_commanded_speed() -> None:
    origin = Origin(47.0, 8.0)
    veh = InProcessVehicle(_Wind((0.0, 0.0)), origin, lockstep_s=0.1)
    speeds = []

    async def go(speed: float) -> None:
        lat, lon = origin.to_wgs84(0.0, 60.0 if speed != 3.0 else 0.0)
        await veh.goto(lat, lon, 54.0, speed)
        for _ in range(300):
            veh.drain_gas()
            speeds.append(veh.quad.ground_speed())

    async def fly() -> None:
        await veh.connect(1.0)
        await veh.arm()
        await veh.takeoff(4.0)
        await go(8.0)  # over max_speed_mps (5): capped
        top = max(speeds)
        speeds.clear()
        await go(3.0)
        assert 4.9 < top <= 5.0 + 1e-9 and abs(max(speeds) - 3.0) < 0.02

    asyncio.run(fly())


def test_vehicle_clock_slows_down_instead_of_jumping_after_a_stall(monkeypatch) -> None:
    """Like SITL, a starved sim thread runs slower than `speedup`: a 3 s wall stall (a
    loaded machine) advances the vehicle clock by speedup x MAX_TICK_WALL_S, not 3 x speedup
    (60 vehicle s at 20x, which the agent read as a dead gas sensor)."""
    from sim_harness.vehicle import protocol

    cfg = VehicleConfig(speedup=20.0)
    v = ScriptedVehicle(cfg, ConstantWindBlobEnv(wind_en=(1.0, 0.0)))
    wall = [100.0]
    monkeypatch.setattr(protocol.time, "monotonic", lambda: wall[0])
    v._vt_wall = wall[0]
    t0 = v.vehicle_time()
    for _ in range(10):  # normal ticks of 2.5 ms keep the speed-up exactly
        wall[0] += 0.0025
        v._tick_clock()
    assert v.vehicle_time() - t0 == pytest.approx(10 * 0.0025 * 20.0)
    t1 = v.vehicle_time()
    wall[0] += 3.0  # the stall
    v._tick_clock()
    assert v.vehicle_time() - t1 == pytest.approx(20.0 * protocol.MAX_TICK_WALL_S)
    assert v.vehicle_time() - t1 < cfg.speedup * 3.0 / 10
