"""The scripted MAVLink vehicle and the MAVSDK link together, over loopback UDP."""

from __future__ import annotations

import asyncio
import math
import socket
import statistics
import time
from collections.abc import Callable, Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from agent.io.geo import Origin
from agent.vehicle.link import LinkError, VehicleState
from agent.vehicle.mavsdk_link import MavsdkLink
from sim_harness.vehicle import ConstantWindBlobEnv, Fault, ScriptedVehicle, VehicleConfig
from tests.helpers import free_port

pytestmark = pytest.mark.e2e

SPEEDUP = 20.0
WIND_EN = (4.0, 0.0)  # toward east: the vehicle must lean west
GAS = "CO2"


VehicleFactory = Callable[..., tuple[ScriptedVehicle, int]]


@pytest.fixture
def make_vehicle() -> Iterator[VehicleFactory]:
    """Start scripted vehicles on fresh ports; all are stopped at teardown."""
    started: list[ScriptedVehicle] = []

    def make(port: int | None = None, **kw) -> tuple[ScriptedVehicle, int]:
        port = port or free_port()
        kw.setdefault("speedup", SPEEDUP)
        kw.setdefault("gas_name", GAS)
        v = ScriptedVehicle(VehicleConfig(port=port, **kw), ConstantWindBlobEnv(wind_en=WIND_EN))
        started.append(v)
        return v.start(), port

    yield make
    for v in started:
        v.stop()


async def wait_until(link: MavsdkLink, pred: Callable[[VehicleState], bool], timeout_s: float,
                     what: str, vehicle: ScriptedVehicle | None = None) -> VehicleState:
    deadline = time.monotonic() + timeout_s
    while True:
        s = link.state()
        if pred(s):
            return s
        if time.monotonic() > deadline:
            truth = vehicle.truth_state() if vehicle else None
            raise AssertionError(f"timed out waiting for {what}: {s}\ntruth: {truth}")
        await asyncio.sleep(0.02)


def thrust_azimuth_tilt(roll: float, pitch: float, yaw: float) -> tuple[float, float]:
    """Azimuth (deg from north, clockwise) and tilt (deg) of the thrust vector (-body z)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    zn = cy * sp * cr + sy * sr
    ze = sy * sp * cr - cy * sr
    zd = cp * cr
    return math.degrees(math.atan2(-ze, -zn)) % 360.0, math.degrees(math.acos(zd))


def circ_mean_deg(angles: list[float]) -> float:
    s = sum(math.sin(math.radians(a)) for a in angles)
    c = sum(math.cos(math.radians(a)) for a in angles)
    return math.degrees(math.atan2(s, c)) % 360.0


def ang_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


async def fly_mission(vehicle: ScriptedVehicle, port: int, flavour: str) -> None:
    cfg = vehicle.cfg
    origin: Origin = cfg.origin
    link = MavsdkLink(f"udpin://127.0.0.1:{port}", GAS)
    try:
        wall0 = time.monotonic()
        await link.connect(timeout_s=10.0)
        assert link.autopilot == ("PX4" if flavour == "px4" else "ARDUPILOT")
        s = await wait_until(link, lambda s: bool(s.healthy), 5.0, "healthy", vehicle)
        assert s.connected and s.armed is False and s.in_air is False
        assert s.home is not None and abs(s.home.abs_alt_m - cfg.home_alt_amsl_m) < 0.1
        assert link.home_from_autopilot()  # ArduPilot: came from our one-shot request
        assert s.battery_remaining is not None and 0.9 < s.battery_remaining <= 1.0
        assert s.flight_mode == ("HOLD" if flavour == "px4" else "STABILIZED")

        await link.arm()
        await wait_until(link, lambda s: s.armed is True, 3.0, "armed", vehicle)
        await link.takeoff(4.0)
        s = await wait_until(
            link, lambda s: s.in_air is True and s.position is not None
            and abs(s.position.rel_alt_m - 4.0) < 0.2, 5.0, "takeoff to 4 m", vehicle)
        # PX4 drops back to HOLD after TAKEOFF; ArduCopter stays in GUIDED (= OFFBOARD).
        await wait_until(link, lambda s: s.flight_mode == ("HOLD" if flavour == "px4"
                                                           else "OFFBOARD"), 3.0, "mode")

        # Goto a point ~30 m away, yaw 45 deg, and hold there.
        goal_en = (20.0, 22.0)
        lat, lon = origin.to_wgs84(*goal_en)
        alt = cfg.home_alt_amsl_m + 4.0
        await link.goto(lat, lon, alt, 4.0, yaw_deg=45.0)

        def at_goal(s: VehicleState) -> bool:
            if s.position is None or s.velocity is None:
                return False
            e, n = origin.to_local(s.position.lat_deg, s.position.lon_deg)
            v = math.hypot(s.velocity.north_mps, s.velocity.east_mps)
            return math.hypot(e - goal_en[0], n - goal_en[1]) < 0.5 and v < 0.2

        await wait_until(link, at_goal, 8.0, "arrival at goal", vehicle)
        link.drain_attitude()  # discard the transit
        t_wall, t_veh = time.monotonic(), link.state().time_s
        await asyncio.sleep(1.0)  # hover: 20 s of vehicle time
        s = link.state()
        assert at_goal(s), f"did not hold at the goal: {s}"
        assert abs(s.position.abs_alt_m - alt) < 0.3
        ratio = (s.time_s - t_veh) / (time.monotonic() - t_wall)
        assert 0.8 * SPEEDUP < ratio < 1.2 * SPEEDUP, f"vehicle clock x{ratio:.1f}"

        # Attitude: thrust leans upwind (wind toward east -> west), tilt per the drag model.
        samples = link.drain_attitude()
        assert len(samples) > 50
        assert all(v is not None for _, v in samples)
        ts = [a.t_s for a, _ in samples]
        assert all(b > a for a, b in zip(ts, ts[1:], strict=False))
        az_tilt = [thrust_azimuth_tilt(a.roll_rad, a.pitch_rad, a.yaw_rad) for a, _ in samples]
        azimuth = circ_mean_deg([az for az, _ in az_tilt])
        tilt = statistics.mean(t for _, t in az_tilt)
        expected_tilt = math.degrees(cfg.airframe.hover_tilt_rad(math.hypot(*WIND_EN)))
        assert ang_diff(azimuth, 270.0) < 5.0, f"thrust azimuth {azimuth:.1f}"
        assert abs(tilt - expected_tilt) < 0.5, f"tilt {tilt:.2f} vs {expected_tilt:.2f}"
        yaw = statistics.mean(a.yaw_rad for a, _ in samples)
        assert abs(math.degrees(yaw) - 45.0) < 1.0

        # ArduPilot's own wind estimate (WIND), converted to "toward" east/north: the truth
        # with drag fusion (cfg.wind_estimate), else 0, 0 as ArduCopter SITL; PX4: none.
        winds = link.drain_autopilot_wind()
        if flavour == "ardupilot":
            assert winds, "no WIND from ArduPilot"
            want = WIND_EN if cfg.wind_estimate else (0.0, 0.0)
            assert abs(winds[-1].east_mps - want[0]) < 0.05
            assert abs(winds[-1].north_mps - want[1]) < 0.05
        else:
            assert winds == []

        await link.hold()  # MAVSDK's hold: PX4 AUTO.LOITER, ArduCopter BRAKE
        assert vehicle.truth_state().mode == ("HOLD" if flavour == "px4" else "BRAKE")
        await link.return_to_launch()
        await wait_until(link, lambda s: s.flight_mode == "RETURN_TO_LAUNCH", 3.0, "RTL mode")
        await wait_until(link, lambda s: s.in_air is False and s.armed is False, 10.0,
                         "RTL landed and disarmed", vehicle)
        truth = vehicle.truth_state()
        assert math.hypot(truth.east_m - cfg.start_east_m,
                          truth.north_m - cfg.start_north_m) < 0.5
        assert truth.landed and truth.up_m == 0.0

        # Second flight: take off and land where we are.
        await link.arm()
        await link.takeoff(3.0)
        await wait_until(link, lambda s: s.in_air is True and s.position.rel_alt_m > 2.8, 5.0,
                         "second takeoff", vehicle)
        await link.land()
        await wait_until(link, lambda s: s.flight_mode == "LAND", 3.0, "LAND mode")
        await wait_until(link, lambda s: s.in_air is False and s.armed is False, 10.0,
                         "landed and disarmed", vehicle)

        # Gas: every reading, stamped by the vehicle clock, strictly increasing, 2 Hz.
        gas = link.drain_gas()
        assert gas and all(g.name == GAS for g in gas)
        gt = [g.t_s for g in gas]
        assert all(b > a for a, b in zip(gt, gt[1:], strict=False))
        assert abs(statistics.median(b - a for a, b in zip(gt, gt[1:], strict=False)) - 0.5) \
            < 0.05
        span = gt[-1] - gt[0]
        # every reading over the span arrived, but for those the vehicle itself skipped (a
        # stall of its sim thread on a loaded machine: not the link's loss)
        assert len(gas) + vehicle.gas_dropped >= 0.9 * span * cfg.gas_rate_hz
        wall = time.monotonic() - wall0
        assert span > 0.5 * SPEEDUP * wall  # vehicle time outpaces the wall clock
        assert all(420.0 - 20 < g.value < 420.0 + 600 for g in gas)
    finally:
        await link.close()


@pytest.mark.timeout(45)
@pytest.mark.parametrize("flavour,wind_estimate", [("px4", False), ("ardupilot", False),
                                                   ("ardupilot", True)])
def test_mission_over_mavsdk(make_vehicle: VehicleFactory, flavour: str,
                             wind_estimate: bool, caplog) -> None:
    vehicle, port = make_vehicle(flavour=flavour, start_east_m=-5.0, start_north_m=3.0,
                                 wind_estimate=wind_estimate)
    with caplog.at_level("INFO", logger="agent.vehicle.mavsdk_link"):
        asyncio.run(fly_mission(vehicle, port, flavour))
    # every stream the agent needs was accepted; PX4's missing WIND_COV is a note, not a
    # warning (`make sitl` warned "message interval requests not accepted for ids [231]")
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"
              and "not accepted" in r.getMessage()]
    assert warned == []
    if flavour == "px4":
        assert any("no wind estimate" in r.getMessage() for r in caplog.records)


@pytest.mark.timeout(15)
def test_connect_times_out_without_vehicle() -> None:
    async def run() -> None:
        link = MavsdkLink(f"udpin://127.0.0.1:{free_port()}", GAS)
        t0 = time.monotonic()
        with pytest.raises(LinkError, match="no autopilot heartbeat"):
            await link.connect(timeout_s=1.0)
        assert time.monotonic() - t0 < 3.0
        with pytest.raises(LinkError, match="not connected"):
            await link.arm()

    asyncio.run(run())


@pytest.mark.timeout(60)
def test_status_text_reaches_the_vehicle_and_never_raises(make_vehicle: VehicleFactory) -> None:
    """STATUSTEXT through MAVSDK's ServerUtility: text and MAV_SEVERITY as given, from the
    agent's own system; refused (False, no exception) before connect and after close; a
    burst of lines either queued (and then received, in order) or refused at once."""
    vehicle, port = make_vehicle()

    async def run() -> list[str]:
        link = MavsdkLink(f"udpin://127.0.0.1:{port}", GAS)
        assert link.send_status_text("before connect", 6) is False
        try:
            await link.connect(timeout_s=10.0)
            assert link.send_status_text("#1 leak 23.5E 41.0N +-3.2 m p0.97", 5) is True
            assert link.send_status_text("end link lost: no estimate yet", 4) is True
            burst = [f"burst {i}" for i in range(30)]
            queued = [t for t in burst if link.send_status_text(t, 6)]
            deadline = time.monotonic() + 20.0
            while len(vehicle.statustext_log) < 2 + len(queued) \
                    and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
        finally:
            await link.close()
        assert link.send_status_text("after close", 6) is False
        return queued

    queued = asyncio.run(run())
    got = [(sev, text) for _, sev, text, _, _ in vehicle.statustext_log]
    assert got[:2] == [(5, "#1 leak 23.5E 41.0N +-3.2 m p0.97"),
                       (4, "end link lost: no estimate yet")]
    assert [t for _, t in got[2:]] == queued and len(queued) >= 1
    assert {sy for *_, sy, _ in vehicle.statustext_log} != {vehicle.cfg.system_id}


@pytest.mark.timeout(30)
def test_ignored_command_times_out(make_vehicle: VehicleFactory) -> None:
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    vehicle, port = make_vehicle(faults=[Fault("ignore_command", 0.0, params={"command": arm})])

    async def run() -> None:
        link = MavsdkLink(f"udpin://127.0.0.1:{port}", GAS)
        try:
            await link.connect(timeout_s=10.0)
            t0 = time.monotonic()
            with pytest.raises(LinkError, match="arm failed: TIMEOUT"):
                await link.arm()
            assert time.monotonic() - t0 < 8.0
        finally:
            await link.close()

    asyncio.run(run())
    assert not vehicle.truth_state().armed


@pytest.mark.timeout(30)
def test_pilot_mode_switch_and_link_drop(make_vehicle: VehicleFactory) -> None:
    vehicle, port = make_vehicle(speedup=2.0)

    async def run() -> None:
        link = MavsdkLink(f"udpin://127.0.0.1:{port}", GAS)
        try:
            await link.connect(timeout_s=10.0)
            await wait_until(link, lambda s: s.flight_mode == "HOLD", 3.0, "HOLD")
            vehicle.pilot_set_mode("POSCTL")
            await wait_until(link, lambda s: s.flight_mode == "POSCTL", 3.0, "pilot POSCTL")
            t = vehicle.vehicle_time()
            vehicle.add_fault(Fault("link_drop", t, duration_s=2.0 * 5.0))  # 5 s wall
            await wait_until(link, lambda s: not s.connected, 5.0, "link loss detected")
            with pytest.raises(LinkError, match="link lost"):
                await link.hold()
            await wait_until(link, lambda s: s.connected, 8.0, "link back")
            await link.hold()
            await wait_until(link, lambda s: s.flight_mode == "HOLD", 3.0, "HOLD again")
        finally:
            await link.close()

    asyncio.run(run())


@pytest.mark.timeout(15)
def test_ardupilot_streams_only_on_request(make_vehicle: VehicleFactory) -> None:
    """Raw pymavlink GCS: ArduPilot flavour sends HEARTBEAT (and the gas sensor) until asked."""
    port = free_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.1)
    try:
        make_vehicle(port=port, flavour="ardupilot", speedup=10.0)
        rx = mavlink.MAVLink(None)
        rx.robust_parsing = True

        def collect(seconds: float) -> tuple[set[str], tuple[str, int] | None]:
            seen: set[str] = set()
            addr = None
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                try:
                    data, addr = sock.recvfrom(65535)
                except TimeoutError:
                    continue
                for m in rx.parse_buffer(data) or []:
                    seen.add(m.get_type())
            return seen, addr

        seen, addr = collect(1.0)
        assert "HEARTBEAT" in seen and "NAMED_VALUE_FLOAT" in seen
        assert not seen & {"GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS", "HOME_POSITION"}
        assert addr is not None
        tx = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        req = tx.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 4, 1)
        sock.sendto(req.pack(tx), addr)
        seen, _ = collect(1.0)
        assert "GLOBAL_POSITION_INT" in seen and "ATTITUDE" not in seen
    finally:
        sock.close()


@pytest.mark.timeout(30)
def test_home_falls_back_to_first_position(make_vehicle: VehicleFactory) -> None:
    """ArduPilot that never answers REQUEST_MESSAGE: connect does not block, home = first fix."""
    req = mavlink.MAV_CMD_REQUEST_MESSAGE
    vehicle, port = make_vehicle(flavour="ardupilot", start_east_m=12.0, start_north_m=-7.0,
                                 faults=[Fault("ignore_command", 0.0, params={"command": req})])

    async def run() -> None:
        link = MavsdkLink(f"udpin://127.0.0.1:{port}", GAS)
        try:
            t0 = time.monotonic()
            await link.connect(timeout_s=10.0)
            assert time.monotonic() - t0 < 3.0
            s = await wait_until(link, lambda s: bool(s.healthy), 5.0, "healthy", vehicle)
            assert not link.home_from_autopilot()
            e, n = vehicle.cfg.origin.to_local(s.home.lat_deg, s.home.lon_deg)
            assert math.hypot(e - 12.0, n + 7.0) < 0.05
            assert abs(s.home.abs_alt_m - vehicle.cfg.home_alt_amsl_m) < 0.05
        finally:
            await link.close()

    asyncio.run(run())


class _SlowGasEnv(ConstantWindBlobEnv):
    def gas(self, t_s: float, east_m: float, north_m: float) -> float:
        time.sleep(0.05)  # 20 samples/s wall at most, 40/s needed at 2 Hz x20
        return super().gas(t_s, east_m, north_m)


@pytest.mark.timeout(15)
def test_slow_environment_drops_gas_samples_not_time() -> None:
    v = ScriptedVehicle(VehicleConfig(port=free_port(), speedup=SPEEDUP), _SlowGasEnv())
    v.start()
    try:
        time.sleep(1.5)
        truth_t, now = v.truth_state().t_s, v.vehicle_time()
        assert now - truth_t < 0.1 * SPEEDUP  # physics keeps up with the vehicle clock
        assert v.gas_dropped > 0
        assert 10 <= v.gas_sent <= 40
    finally:
        v.stop()
