"""The simulated vehicles' lagged gas sensor (sim_harness.vehicle.gas.SensorLag): the truth's
own code, sampled along the path (legs included), against the analytic first-order
response."""

from __future__ import annotations

import asyncio
import math
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from agent.io.geo import Origin
from sim_harness.inprocess import InProcessVehicle
from sim_harness.vehicle import ScriptedVehicle, VehicleConfig
from sim_harness.vehicle.gas import SensorLag
from tests.helpers import free_port


def test_sensor_lag_step_rise_and_decay_are_the_exponentials():
    lag = SensorLag(3.0, 16.0, rate_hz=10.0)
    lag.track(0.0, 0.0)  # settled in clean air
    t = np.arange(0.0, 15.0, 0.1)
    ys = [lag.track(float(x), 100.0) for x in t[1:]]  # gas from t = 0 on (held)
    np.testing.assert_allclose(ys, 100 * (1 - np.exp(-(t[1:] - 0.1) / 3.0)), atol=1e-9)
    top = lag.value
    t_off = float(t[-1])
    lag.track(t_off + 0.1, 0.0)  # the gas ends at t_off + 0.1
    down = [lag.track(t_off + 0.1 + k * 0.1, 0.0) for k in range(1, 100)]
    # the first interval still held the gas (rose); from t_off + 0.1 on it decays
    y1 = 100 + (top - 100) * math.exp(-0.1 / 3.0)
    np.testing.assert_allclose(down, y1 * np.exp(-np.arange(1, 100) * 0.1 / 16.0), rtol=1e-9)
    ideal = SensorLag(0.0, 0.0)
    assert ideal.track(0.0, 5.0) == 5.0 and ideal.track(0.1, 7.0) == 5.0  # the held sample
    assert ideal.track(0.2, 1.0) == 7.0 and ideal.at(0.3) == 1.0


class _Strip:
    """Gas 100 west of east = 10 m, none east of it; no noise, no ambient, no wind."""

    def wind(self, t_s):
        return (0.0, 0.0)

    def concentration(self, t_s, east_m, north_m):
        return np.where(np.asarray(east_m, float) < 10.0, 100.0, 0.0)

    def noisy(self, c):
        return float(c)

    def gas(self, t_s, e, n):
        return self.noisy(float(self.concentration(t_s, [e], [n])[0]))


def _fly_out(rise, decay):
    """Hover 20 s in the gas at east 0, fly to east 40 and hover: (t, east, reading) of
    every reading, and the time the vehicle left the gas (crossed east 10)."""
    origin = Origin(47.0, 8.0)
    veh = InProcessVehicle(_Strip(), origin, lockstep_s=0.1, gas_rise_s=rise,
                           gas_decay_s=decay)
    rows, t_exit = [], None

    async def go():
        nonlocal t_exit
        await veh.connect(1.0)
        await veh.arm()
        await veh.takeoff(4.0)
        for _ in range(200):
            rows.extend((r.t_s, veh.quad.e, r.value) for r in veh.drain_gas())
        lat, lon = origin.to_wgs84(40.0, 0.0)
        await veh.goto(lat, lon, 54.0, 3.0)
        for _ in range(500):
            rows.extend((r.t_s, veh.quad.e, r.value) for r in veh.drain_gas())
            if t_exit is None and veh.quad.e >= 10.0:
                t_exit = veh.t

    asyncio.run(go())
    return np.array(rows), t_exit


def test_inprocess_lagged_sensor_carries_the_leg_into_the_hover():
    """After leaving the gas on the leg, the lagged sensor decays as exp(-(t - t_exit) /
    decay) (to the 0.1 s of the path sampling), still reading at the hover 40 m away; the
    ideal one reads 0 from the moment it left."""
    lagged, t_exit = _fly_out(3.0, 16.0)
    ideal, _ = _fly_out(0.0, 0.0)
    t, e, g = lagged.T
    assert g[t < 15].max() == pytest.approx(100.0)  # settled in the gas
    after = t > t_exit + 0.3
    expect = 100 * np.exp(-(t[after] - t_exit) / 16.0)
    np.testing.assert_allclose(g[after], expect, rtol=0.02)
    at_hover = after & (e > 39.0)
    assert at_hover.sum() > 10 and g[at_hover].max() > 40.0  # on arrival, 30 m from the gas
    ti, ei, gi = ideal.T
    assert np.all(gi[ei > 10.5] == 0.0) and np.all(gi[ei < 9.5] == 100.0)


class _Puff(_Strip):
    """Gas 100 everywhere until vehicle time 4 s, none after."""

    def concentration(self, t_s, east_m, north_m):
        return np.full(np.shape(east_m), 100.0 if t_s < 4.0 else 0.0)


@pytest.mark.timeout(60)
def test_scripted_vehicle_lagged_sensor_decays_with_its_time_constant():
    """Each NAMED_VALUE_FLOAT, at its own vehicle timestamp, is the decay from the moment
    the gas stopped (the lag sampled on a 20 Hz schedule of vehicle time, whatever the
    wall clock does)."""
    port = free_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.1)
    v = ScriptedVehicle(VehicleConfig(port=port, speedup=5.0, gas_rate_hz=5.0,
                                      gas_rise_s=1.0, gas_decay_s=4.0, gas_lag_rate_hz=20.0),
                        _Puff())
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    got = []
    try:
        v.start()
        end = time.monotonic() + 30.0
        while time.monotonic() < end and (not got or got[-1][0] < 10.0):
            try:
                data, _ = sock.recvfrom(65535)
            except TimeoutError:
                continue
            got += [(m.time_boot_ms / 1000.0, m.value) for m in rx.parse_buffer(data) or []
                    if m.get_type() == "NAMED_VALUE_FLOAT"]
    finally:
        v.stop()
        sock.close()
    t, g = np.array(got).T
    late = t > 4.2
    assert late.sum() >= 10
    # the element held 100 up to its last sample before t = 4 (within 1/20 s)
    lo = 100 * np.exp(-(t[late] - 4.0) / 4.0)
    hi = 100 * np.exp(-(t[late] - 4.0 - 0.05) / 4.0)
    assert np.all(g[late] >= lo * 0.99) and np.all(g[late] <= hi * 1.01)
    assert np.all(g[(t > 1.5) & (t < 3.9)] > 99.0)


def test_a_scenario_gives_the_scripted_vehicle_its_sensor_lag():
    from agent.io.config import Config
    from sim_harness.scenario import Scenario, SensorTruth
    from sim_harness.sitl import vehicle_config
    from sim_harness.vehicle.protocol import ScriptedVehicle as Vehicle

    sc = Scenario(sensor=SensorTruth(response_rise_s=3.0, response_decay_s=16.0))
    vc = vehicle_config(sc, Config(), 14540)
    assert (vc.gas_rise_s, vc.gas_decay_s, vc.gas_lag_rate_hz) == (3.0, 16.0, 10.0)
    proto = Vehicle(vc, _Strip())
    assert proto.gas.lag is not None and proto.gas.lag.decay_s == 16.0
    assert Vehicle(vehicle_config(Scenario(), Config(), 14540), _Strip()).gas.lag is None


def test_the_exact_truth_is_the_models_own_plume():
    """Plume kind 'exact' (Gaussian puffs in the wind, the model's diffusivity) against the
    agent's UniformWindPlume at 0.5 m cells, a steady wind: equal to 1% from 5 to 40 m
    downwind and across."""
    from agent.science.fluid import Grid, UniformWindPlume, choose_dt
    from sim_harness.scenario import PlumeTruth, Scenario, SourceCfg, TruthEnvironment, WindSchedule

    sc = Scenario(seed=1, source=SourceCfg(20.0, 40.0, 100.0),
                  wind=WindSchedule(kind="constant", speed_mps=2.0, toward_deg=90.0),
                  plume=PlumeTruth(kind="exact", spinup_s=60.0, margin_m=10.0))
    env = TruthEnvironment(sc, (0, 80), (0, 80))
    e = np.array([25.0, 30.0, 40.0, 50.0, 60.0, 40.0, 40.0])
    n = np.array([40.0, 40.0, 40.0, 40.0, 40.0, 43.0, 37.0])
    exact = env.concentration(0.0, e, n)
    sim = UniformWindPlume(Grid(n_east=200, n_north=160, cell_m=0.5, west_m=-20, south_m=0),
                           20.0, 40.0, 100.0, 1.5, choose_dt(0.5, 1.5, 2.5), t0_s=-60.0)
    sim.advance_to(0.0, lambda t: (2.0, 0.0))
    np.testing.assert_allclose(sim.sample(e, n), exact, rtol=0.01)


def test_the_offline_log_score_is_bits_over_a_flat_prior():
    from agent.science.ogs import CandidateGrid, posterior_from_scores
    from sim_harness.exp_lag import log_score

    g = CandidateGrid.over((0, 30), (0, 20), 1.0)  # 600 cells
    flat = posterior_from_scores(g, np.zeros((600, 1)), np.array([1.0]), 0.0, 10)
    assert log_score(flat, (10.5, 10.5)) == pytest.approx(0.0, abs=1e-12)
    ll = np.full((20, 30), -1e3)
    ll[9:12, 9:12] = 0.0  # all the mass on the 3 x 3 cells about (10.5, 10.5)
    sharp = posterior_from_scores(g, ll.reshape(-1, 1), np.array([1.0]), 0.0, 10)
    assert log_score(sharp, (10.5, 10.5)) == pytest.approx(math.log2(600 / 9), abs=1e-9)
    assert log_score(sharp, (25.5, 5.5)) < -100  # an over-confident miss


def test_a_synthetic_flight_reads_its_legs_only_when_asked():
    """`synth_flight_lagged(leg_readings=True)`: the hovers' readings are those of the flight
    without (same times, places and values), and the extra readings lie on the legs
    between their waypoints at the sensor's rate, each the truth's concentration where
    and when the vehicle was one track step (0.1 s) before (an ideal, noiseless sensor
    holds its element's last sample)."""
    from sim_harness.scenario import PlumeTruth, Scenario, SensorTruth, SourceCfg, WindSchedule
    from sim_harness.synth import synth_flight_lagged

    sc = Scenario(seed=3, source=SourceCfg(20.0, 40.0, 100.0),
                  wind=WindSchedule(kind="constant", speed_mps=2.0, toward_deg=90.0),
                  sensor=SensorTruth(noise_fraction=0.0, noise_floor=0.0, ambient=0.0),
                  plume=PlumeTruth(kind="exact", spinup_s=60.0, margin_m=10.0))
    wps = np.array([[30.0, 35.0], [50.0, 35.0], [50.0, 45.0]])
    kw = dict(hover_s=4.0, speed_mps=2.0, rise_s=0.0, decay_s=0.0)
    hov, _, _ = synth_flight_lagged(sc, (0, 80), (0, 80), wps, **kw)
    both, _, env = synth_flight_lagged(sc, (0, 80), (0, 80), wps, leg_readings=True, **kw)
    at_wp = np.zeros(len(both), bool)
    for e, n in wps:
        at_wp |= (both.east_m == e) & (both.north_m == n)
    np.testing.assert_array_equal(both.t_s[at_wp], hov.t_s)
    np.testing.assert_array_equal(both.gas[at_wp], hov.gas)
    legs = ~at_wp
    # legs of 20 m and 10 m at 2 m/s, read at 2 Hz, the ends excluded: 19 + 9
    assert legs.sum() == 28 and np.all(np.diff(both.t_s) > 0)
    on_first = (np.abs(both.north_m - 35.0) < 1e-9) & (both.east_m > 30) & (both.east_m < 50)
    on_second = (np.abs(both.east_m - 50.0) < 1e-9) & (both.north_m > 35) & (both.north_m < 45)
    assert np.all(on_first[legs] | on_second[legs])
    back = np.where(on_first[legs], 0.2, 0.0), np.where(on_second[legs], 0.2, 0.0)  # 2 m/s
    truth = [env.concentration(float(t) - 0.1, np.array([e]), np.array([n]))[0]
             for t, e, n in zip(both.t_s[legs], both.east_m[legs] - back[0],
                                both.north_m[legs] - back[1], strict=True)]
    np.testing.assert_allclose(both.gas[legs], truth, rtol=1e-9, atol=1e-12)
    assert max(truth) > 1.0  # the legs cross the plume
