"""NAMED_VALUE_FLOAT senders: which readings the agent takes, how they are stamped, and what
happens to a second sender of the same name (the first one seen is the sensor; the other's
readings are refused and reported once)."""

from __future__ import annotations

import asyncio
import os
import time

import pytest

from agent.flight.cockpit import Cockpit
from agent.io.flightlog import FlightLog, read_flightlog
from agent.io.geo import Origin
from agent.safety.sensor_check import SensorCheck
from agent.vehicle.link import GasReading
from agent.vehicle.mavsdk_link import MavsdkLink
from sim_harness.vehicle import ConstantWindBlobEnv, ScriptedVehicle, VehicleConfig
from tests.helpers import free_port, make_cfg


def test_first_sender_is_the_sensor_and_a_second_is_refused() -> None:
    s = SensorCheck("CO2", 0.0, 1e9, 10, 5.0, 30.0)
    assert s.check(1.0, "CO2", 420.0, "1/158") is None
    assert s.check(1.5, "CO2", 421.0, "1/1") == "other_sender"
    # reported once per other sender; the sensor itself never
    assert s.note_source("CO2", "1/1") is True and s.note_source("CO2", "1/1") is False
    assert s.note_source("CO2", "1/158") is False and s.note_source("TVOC", "1/9") is False
    s.seen(40.0, "CO2", "1/1")  # the other sender does not keep the sensor alive
    assert s.dead(40.0)
    s.seen(40.0, "CO2", "1/158")
    assert not s.stale(40.0)
    assert s.counts() == {"accepted": 1, "other_sender": 1}


class _Link:
    def __init__(self, readings):
        self.readings = readings

    def drain_gas(self):
        out, self.readings = self.readings, []
        return out


def test_cockpit_records_every_reading_and_warns_once(tmp_path) -> None:
    cfg = make_cfg()
    readings = [GasReading(1.0 + 0.5 * i, "CO2", 420.0 + i, "1/1" if i % 2 else "1/158")
                for i in range(6)]
    log = FlightLog(tmp_path / "flight.jsonl")
    c = Cockpit(cfg, _Link(readings), log, Origin(0.0, 0.0), 0.01)
    assert c.drain_gas() == readings
    recs, _ = read_flightlog(tmp_path / "flight.jsonl")
    gas = [r for r in recs if r["type"] == "gas"]
    assert [(g["t_s"], g["value"], g["source"]) for g in gas] == [
        (r.t_s, r.value, r.source) for r in readings]
    (warn,) = [r for r in recs if r["type"] == "event"]
    assert warn["kind"] == "gas_sender_ignored" and warn["source"] == "1/1" \
        and warn["used"] == "1/158"


@pytest.mark.e2e
@pytest.mark.timeout(60)
def test_mavsdk_link_takes_any_component_on_the_vehicle_clock() -> None:
    """The scripted vehicle's autopilot sends CO2 at 2 Hz; a loopback component 158 of the
    same system sends CO2 with its own clock (time_boot_ms far off) and a component of
    another system too. The link takes both of system 1, each with its sender; the
    component's readings are stamped with the vehicle clock, and never move it."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    port = free_port()
    v = ScriptedVehicle(VehicleConfig(port=port, speedup=20.0, gas_name="CO2"),
                        ConstantWindBlobEnv(wind_en=(1.0, 0.0)))
    v.start()
    own = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                     source_component=158)
    other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=7,
                                       source_component=1)

    async def run() -> list[GasReading]:
        link = MavsdkLink(f"udpin://127.0.0.1:{port}", "CO2")
        got: list[GasReading] = []
        try:
            await link.connect(timeout_s=20.0)
            t_end = time.monotonic() + 30.0
            while time.monotonic() < t_end:
                own.mav.named_value_float_send(9_000_000, b"CO2", 555.0)
                other.mav.named_value_float_send(1_000, b"CO2", 777.0)
                await asyncio.sleep(0.05)
                got += link.drain_gas()
                sources = {g.source for g in got}
                if "1/158" in sources and sum(g.source == "1/1" for g in got) >= 5:
                    break
            t_vehicle = link.state().time_s
            assert t_vehicle is not None and t_vehicle < 1000.0  # not the component's clock
            return got
        finally:
            await link.close()

    try:
        got = asyncio.run(run())
    finally:
        own.close()
        other.close()
        v.stop()
    assert {g.source for g in got} == {"1/1", "1/158"}  # system 7 is not the vehicle
    mine = [g for g in got if g.source == "1/158"]
    assert all(g.value == 555.0 and g.t_s < 1000.0 for g in mine)
    ap = [g.t_s for g in got if g.source == "1/1"]
    # stamped on arrival with the vehicle time: within the autopilot readings' span
    assert min(ap) - 2.0 <= mine[-1].t_s <= max(ap) + 2.0
