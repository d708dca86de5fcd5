"""PX4 offboard: the carrot along a leg (pure kinematics) and the streamer's behaviour on a
fake link driven by a lockstep vehicle clock (no sleeps on the vehicle's time)."""

from __future__ import annotations

import asyncio
import math

import pytest

from agent.io.geo import Origin
from agent.vehicle.link import Attitude, LinkError, Position, VehicleState
from agent.vehicle.px4_offboard import OFFBOARD, Px4Offboard, Setpoint, carrot_step


def _fly(start, end, speed, dt, brake=1.0, follow=True, max_steps=100_000):
    """Carrot trajectory; the vehicle sits on the carrot when follow, else at start."""
    c, v, out = start, 0.0, [start]
    vel = []
    for _ in range(max_steps):
        c, v, ff = carrot_step(c, v, end, c if follow else start, speed, dt, accel_mps2=brake)
        out.append(c)
        vel.append(ff)
        if c == end:
            break
    return out, vel


@pytest.mark.parametrize("speed", [2.0, 4.0, 7.5])
def test_carrot_ramps_up_cruises_at_the_speed_and_ramps_down_to_the_end(speed: float) -> None:
    start, end, dt, brake = (3.0, -2.0), (43.0, 28.0), 0.05, 1.0
    path, vel = _fly(start, end, speed, dt, brake)
    assert path[-1] == end
    steps = [math.dist(a, b) / dt for a, b in zip(path, path[1:], strict=False)]
    assert max(steps) <= speed + 1e-9  # never faster than commanded
    length = math.dist(start, end)  # 50 m
    # ramp up, cruise at speed, ramp down at a: t = L/v + v/a (one step of slack)
    t_expected = length / speed + speed / brake
    assert abs(len(steps) * dt - t_expected) <= 2 * dt + 0.02 * t_expected
    # between the ramps (v^2 / 2a each) the carrot cruises exactly at speed, along the leg
    ue, un = (end[0] - start[0]) / length, (end[1] - start[1]) / length
    ramp = speed**2 / (2 * brake)
    cruise = [i for i, p in enumerate(path[:-1])
              if math.dist(p, end) > ramp + speed * dt and math.dist(p, start) > ramp]
    assert len(cruise) * speed * dt >= length - 2 * ramp - 2 * speed * dt
    for i in cruise:
        assert steps[i] == pytest.approx(speed, rel=1e-9)
        assert vel[i] == pytest.approx((ue * speed, un * speed), rel=1e-9)
    assert vel[-1] == (0.0, 0.0)


def test_carrot_never_overshoots_and_is_monotone() -> None:
    end = (0.0, 10.0)
    path, _ = _fly((0.0, 0.0), end, 6.0, 0.3, brake=3.0)
    assert path[-1] == end
    dists = [math.dist(p, end) for p in path]
    assert all(b <= a + 1e-12 for a, b in zip(dists, dists[1:], strict=False))
    assert all(abs(p[0]) < 1e-12 and p[1] <= 10.0 for p in path)


def test_carrot_waits_for_a_lagging_vehicle() -> None:
    """With the vehicle stuck at the start, the carrot stops max_lead_m ahead."""
    c, v = (0.0, 0.0), 0.0
    for _ in range(1000):
        c, v, ff = carrot_step(c, v, (100.0, 0.0), (0.0, 0.0), 5.0, 0.1, max_lead_m=8.0)
    assert 8.0 <= c[0] <= 8.0 + 0.5 + 1e-9 and v == 0.0 and ff == (0.0, 0.0)


def test_carrot_rejects_a_bad_speed() -> None:
    with pytest.raises(ValueError, match="speed_mps"):
        carrot_step((0, 0), 0.0, (1, 1), (0, 0), 0.0, 0.1)


# ---------------------------------------------------------------- the streamer on a fake PX4
ORIGIN = Origin(55.9445, -3.1892)


class FakePx4:
    """Accepts OFFBOARD only after setpoints arrived; flies (kinematically) to the latest
    setpoint's position. Its clock advances 0.05 s per received setpoint (lockstep)."""

    def __init__(self) -> None:
        self.mode = "HOLD"
        self.t = 100.0
        self.e = self.n = 0.0
        self.setpoints: list[tuple[float, Setpoint]] = []
        self.mode_commands = 0

    def state(self) -> VehicleState:
        lat, lon = ORIGIN.to_wgs84(self.e, self.n)
        pos = Position(self.t, float(lat), float(lon), 54.0, 4.0)
        return VehicleState(True, True, True, self.mode, True, 0.9, pos, None,
                            Attitude(self.t, 0.0, 0.0, math.radians(30.0)), None, self.t)

    async def send(self, sp: Setpoint) -> None:
        self.setpoints.append((self.t, sp))
        self.t += 0.05
        self.e, self.n = (float(x) for x in ORIGIN.to_local(sp.lat_deg, sp.lon_deg))

    async def set_offboard(self) -> None:
        self.mode_commands += 1
        if not self.setpoints:
            raise LinkError("set mode OFFBOARD refused (MAV_RESULT 4)")
        self.mode = OFFBOARD


def test_streamer_enters_offboard_and_flies_the_leg_at_speed() -> None:
    async def run() -> None:
        px4 = FakePx4()
        ob = Px4Offboard(px4.send, px4.set_offboard, px4.state, rate_hz=50.0)
        goal = ORIGIN.to_wgs84(30.0, 40.0)
        await ob.goto(float(goal[0]), float(goal[1]), 54.0, 4.0)
        assert px4.mode == OFFBOARD and px4.mode_commands == 1
        before = len(px4.setpoints)
        assert before >= 5  # setpoints streamed before the mode switch
        while math.dist((px4.e, px4.n), (30.0, 40.0)) > 1e-6:
            await asyncio.sleep(0.001)
        times = [t for t, _ in px4.setpoints[before:]]
        speeds = [math.dist(ORIGIN.to_local(a.lat_deg, a.lon_deg),
                            ORIGIN.to_local(b.lat_deg, b.lon_deg)) / 0.05
                  for (_, a), (_, b) in zip(px4.setpoints[before:], px4.setpoints[before + 1:],
                                            strict=False)]
        assert max(speeds) <= 4.0 + 1e-6 and sorted(speeds)[len(speeds) // 2] == \
            pytest.approx(4.0, rel=1e-6)
        assert times[-1] - times[0] == pytest.approx(50.0 / 4.0 + 4.0 / 1.0, rel=0.03)
        sp = px4.setpoints[-1][1]
        assert sp.abs_alt_m == 54.0 and sp.yaw_deg == pytest.approx(30.0)
        ob.stop()

    asyncio.run(run())


def test_pilot_mode_ends_the_stream_and_refuses_to_take_back() -> None:
    async def run() -> None:
        px4 = FakePx4()
        ob = Px4Offboard(px4.send, px4.set_offboard, px4.state, rate_hz=50.0)
        goal = ORIGIN.to_wgs84(60.0, 0.0)
        await ob.goto(float(goal[0]), float(goal[1]), 54.0, 4.0)
        await asyncio.sleep(0.1)
        px4.mode = "HOLD"  # the pilot's Hold (AUTO.LOITER)
        n = len(px4.setpoints)
        for _ in range(50):
            await asyncio.sleep(0.01)
        assert len(px4.setpoints) <= n + 1  # at most the one already on its way
        assert not ob.streaming and ob.preempted_by == "HOLD"
        with pytest.raises(LinkError, match="left OFFBOARD for HOLD"):
            await ob.goto(float(goal[0]), float(goal[1]), 54.0, 4.0)
        assert px4.mode == "HOLD" and px4.mode_commands == 1

    asyncio.run(run())


def test_stop_sends_nothing_more() -> None:
    async def run() -> None:
        px4 = FakePx4()
        ob = Px4Offboard(px4.send, px4.set_offboard, px4.state, rate_hz=50.0)
        goal = ORIGIN.to_wgs84(10.0, 0.0)
        await ob.goto(float(goal[0]), float(goal[1]), 54.0, 4.0)
        ob.stop()
        n = len(px4.setpoints)
        await asyncio.sleep(0.2)
        assert len(px4.setpoints) == n and not ob.streaming

    asyncio.run(run())


def test_wind_cov_is_read_as_the_vector_the_air_moves_toward() -> None:
    """PX4 WIND_COV: wind_x north, wind_y east (the air's velocity); NaN = no estimate."""
    from agent.vehicle.mavsdk_link import MavsdkLink

    link = MavsdkLink("udpin://127.0.0.1:9", "CO2", bridge_mavsdk_log=False)
    link._on_wind_cov({"time_usec": 12_500_000, "wind_x": 1.5, "wind_y": -2.0, "wind_z": 0.1})
    link._on_wind_cov({"time_usec": 13_500_000, "wind_x": None, "wind_y": None})  # NaN
    (w,) = link.drain_autopilot_wind()
    assert (w.t_s, w.east_mps, w.north_mps) == (12.5, -2.0, 1.5)


def test_setpoint_is_placed_in_the_local_ned_frame_relative_to_the_vehicle() -> None:
    """A setpoint 10 m east and 5 m north of the vehicle's fix, 2 m above it, goes out at the
    vehicle's local NED position + (5, 10, -2), the local position carried to the fix's time
    by its velocity."""
    from agent.io.geo import Origin
    from agent.vehicle.link import Position
    from agent.vehicle.mavsdk_link import MavsdkLink
    from agent.vehicle.px4_offboard import Setpoint

    link = MavsdkLink("udpin://127.0.0.1:9", "CO2", bridge_mavsdk_log=False)
    here = (55.9445, -3.1892)
    link._local_ned = (9.9, 100.0, -50.0, -4.0, 1.0, 2.0, 0.0)  # 0.1 s before the fix
    link._position = Position(10.0, here[0], here[1], 60.0, 4.0)
    lat, lon = Origin(*here).to_wgs84(10.0, 5.0)
    n, e, d = link._to_local_ned(Setpoint(float(lat), float(lon), 62.0, 0.0, 0.0, 0.0))
    assert (n, e, d) == pytest.approx((100.1 + 5.0, -49.8 + 10.0, -6.0), abs=1e-3)
