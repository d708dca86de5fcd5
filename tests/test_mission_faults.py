"""Tests for the mission loop (`agent.mission.Mission`) when something goes wrong, on the
in-process vehicle (tests/helpers.py): a pilot's mode switch, link loss, a dead sensor,
pre-flight refusals, a bug mid-flight, an autopilot ignoring the commanded speed, a stop
request, a resume the agent must refuse, a used run directory.

Fault tests (pilot switch, link loss) act from a side task as soon as the log holds a
reading, i.e. while the mission is under way, and then check that no command was sent after.
"""

from __future__ import annotations

import asyncio
import json

import pytest

from agent.mission import Mission
from agent.search import Search
from tests.helpers import (
    HOME,
    DeadSensorEnv,
    fly,
    make_cfg,
    make_vehicle,
    of_type,
)

# --- the pilot, the link, the sensor ------------------------------------------------------------


@pytest.mark.parametrize("mode,raw", [("POSCTL", "POSCTL"), ("ALTCTL", "ALTCTL"),
                                      # a pilot's Hold: MAVSDK calls it HOLD, as it called the
                                      # agent's own reposition; the raw mode tells them apart
                                      ("HOLD", "AUTO.LOITER"),
                                      ("RETURN_TO_LAUNCH", "AUTO.RTL"), ("LAND", "AUTO.LAND")])
def test_pilot_mode_switch_ends_agent_control(tmp_path, mode, raw) -> None:
    cfg = make_cfg()
    vehicle = make_vehicle(cfg)
    result, records, info = fly(cfg, vehicle, tmp_path / "run",
                                trigger=lambda v: v.pilot_mode(mode))
    assert "n_commands" in info  # the switch happened mid-mission
    assert result["end_reason"] == "pilot_override"
    assert len(vehicle.commands) == info["n_commands"]  # nothing sent after the switch
    assert len(of_type(records, "command")) == info["n_commands"]
    (override,) = [r for r in of_type(records, "event") if r["kind"] == "pilot_override"]
    assert override["mode"] == raw
    # the readings so far still give an estimate (a `source` only once a leak is detected)
    assert result["most_likely_if_leak"] is not None
    if mode in ("POSCTL", "ALTCTL", "HOLD"):
        assert vehicle.mode == mode and vehicle.in_air is True


def test_link_loss_ends_the_mission_without_commands(tmp_path) -> None:
    cfg = make_cfg()
    vehicle = make_vehicle(cfg)

    def cut(v) -> None:
        v.link_up = False

    result, records, info = fly(cfg, vehicle, tmp_path / "run", trigger=cut)
    assert "n_commands" in info
    assert result["end_reason"] == "link_lost"
    assert len(vehicle.commands) == info["n_commands"]  # not even attempted
    assert len(of_type(records, "command")) == info["n_commands"]
    assert vehicle.in_air is True


def test_dead_sensor_ends_with_the_end_action(tmp_path) -> None:
    cfg = make_cfg()
    vehicle = make_vehicle(cfg, env=DeadSensorEnv(dies_s=1.0))  # alive at the pre-flight
    result, records, _ = fly(cfg, vehicle, tmp_path / "run")
    assert result["end_reason"] == "sensor_dead"
    assert [r["kind"] for r in of_type(records, "event")].count("hover_extended") == 2
    assert of_type(records, "reading") == [] and result["source"] is None
    assert vehicle.commands == ["arm", "takeoff", "goto", "land"]


@pytest.mark.parametrize("case", ["home_outside_fence", "battery_low", "no_battery"])
def test_preflight_refusal_never_arms(tmp_path, case) -> None:
    cfg = make_cfg()
    start = (20.0, -15.0) if case == "home_outside_fence" else HOME  # fence: 5 m margin
    vehicle = make_vehicle(cfg, start=start)
    if case == "battery_low":
        vehicle.battery = 0.3
    elif case == "no_battery":
        vehicle.battery = None
    result, records, _ = fly(cfg, vehicle, tmp_path / "run")
    assert result["end_reason"] == "preflight"
    check = {"home_outside_fence": "fence", "battery_low": "battery", "no_battery": "battery"}
    assert f"'{check[case]}'" in result["end_message"]
    assert vehicle.commands == [] and vehicle.armed is False and vehicle.in_air is False
    assert [r["check"] for r in of_type(records, "event")
            if r["kind"] == "preflight_refused"] == [check[case]]
    assert json.loads((tmp_path / "run" / "result.json").read_text())["end_reason"] == "preflight"


class _FlakySearch(Search):
    """A search whose second estimate update raises (a bug in the estimator)."""

    calls = 0

    def update(self, *args, **kwargs):
        self.calls += 1
        if self.calls == 2:
            raise RuntimeError("injected fault")
        return super().update(*args, **kwargs)


def test_unexpected_error_in_flight_still_lands_and_writes_the_result(tmp_path) -> None:
    """The top-level guard: a bug mid-mission (injected into the estimator update) ends the
    flight with the end action, a logged traceback and result.json."""
    cfg = make_cfg()
    vehicle = make_vehicle(cfg)
    result, records, _ = fly(cfg, vehicle, tmp_path / "run", search=_FlakySearch(cfg, "numba"))
    assert result["end_reason"] == "internal_error" and "injected fault" in result["end_message"]
    assert vehicle.commands[-1] == "land" and result["end_action"] == "land"
    (err,) = [r for r in of_type(records, "event") if r["kind"] == "internal_error"]
    assert "RuntimeError" in err["traceback"]
    assert (tmp_path / "run" / "result.json").exists()
    assert of_type(records, "reading")  # nothing already recorded is lost


def test_unexpected_error_on_the_ground_disarms(tmp_path) -> None:
    """Armed, then a bug before the take-off: the vehicle is disarmed, not left armed."""
    cfg = make_cfg()
    vehicle = make_vehicle(cfg)
    vehicle.fail["takeoff"] = ValueError("injected take-off fault")  # not a LinkError
    result, _, _ = fly(cfg, vehicle, tmp_path / "run")
    assert result["end_reason"] == "internal_error"
    assert vehicle.commands == ["arm", "takeoff", "disarm"] and vehicle.armed is False


def test_vehicle_ignoring_the_commanded_speed_is_stopped(tmp_path) -> None:
    """An autopilot that flies faster than flight.speed_mps (ArduCopter at WPNAV_SPEED when
    the speed command is lost): caught after flight.overspeed_s, mission ends with hold."""
    cfg = make_cfg(flight={"speed_mps": 2.0, "overspeed_s": 1.0})
    vehicle = make_vehicle(cfg)
    vehicle.ignore_speed = True  # flies at its 5 m/s
    result, records, _ = fly(cfg, vehicle, tmp_path / "run")
    assert result["end_reason"] == "overspeed" and "flight.speed_mps" in result["end_message"]
    assert vehicle.commands[-1] == "hold"


def test_commanded_speed_is_sent_and_kept(tmp_path) -> None:
    cfg = make_cfg(flight={"speed_mps": 2.5, "max_iterations": 2, "min_iterations": 3})
    vehicle = make_vehicle(cfg)
    result, records, _ = fly(cfg, vehicle, tmp_path / "run")
    assert result["end_reason"] == "max_iterations"
    sent = [r["speed_mps"] for r in of_type(records, "command") if r["kind"] == "goto"]
    assert sent and set(sent) == {2.5}
    assert vehicle.speed == 2.5


def test_stop_request_while_connecting_ends_at_once(tmp_path) -> None:
    """Ctrl-C while the link is still connecting: no waiting out the connect timeout."""
    cfg = make_cfg(link={"connect_timeout_s": 3600.0})
    vehicle = make_vehicle(cfg)
    never = asyncio.Event

    async def hang(timeout_s):
        await never().wait()

    vehicle.connect = hang

    async def go():
        mission = Mission(cfg, vehicle, tmp_path / "run")
        asyncio.get_running_loop().call_soon(mission.request_stop, "SIGINT")
        return await mission.run()

    result = asyncio.run(go())
    assert result["end_reason"] == "signal" and "connecting" in result["end_message"]
    assert vehicle.commands == []


def test_resume_refuses_a_vehicle_in_a_mode_the_agent_did_not_set(tmp_path) -> None:
    """After a pilot's Hold (MAVSDK: HOLD, like the agent's old reposition mode) the agent
    must not take the vehicle back on --resume."""
    cfg = make_cfg()
    vehicle = make_vehicle(cfg)
    fly(cfg, vehicle, tmp_path / "run", trigger=lambda v: v.pilot_mode("HOLD"))
    (tmp_path / "run" / "result.json").unlink()

    async def go():
        return await Mission(cfg, vehicle, tmp_path / "run", resume=True).run()

    n = len(vehicle.commands)
    result = asyncio.run(go())
    assert result["end_reason"] == "resume_refused" and "AUTO.LOITER" in result["end_message"]
    assert len(vehicle.commands) == n
    assert result["most_likely_if_leak"] is not None  # rebuilt from the log, not worse


def test_sensor_dead_before_take_off_is_refused_unarmed(tmp_path) -> None:
    cfg = make_cfg()
    vehicle = make_vehicle(cfg, env=DeadSensorEnv())
    result, records, _ = fly(cfg, vehicle, tmp_path / "run")
    assert result["end_reason"] == "preflight" and "'sensor'" in result["end_message"]
    assert vehicle.commands == [] and vehicle.armed is False
    assert (tmp_path / "run" / "result.json").exists()


# --- the run directory -----------------------------------------------------------------------


def test_existing_flight_log_is_refused(tmp_path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    old = b'{"type":"config","t_s":null,"wall":1.0,"config":{}}\n'
    (run_dir / "flight.jsonl").write_bytes(old)
    cfg = make_cfg()
    vehicle = make_vehicle(cfg)
    with pytest.raises(FileExistsError, match="flight.jsonl"):
        Mission(cfg, vehicle, run_dir)
    assert (run_dir / "flight.jsonl").read_bytes() == old
    assert sorted(p.name for p in run_dir.iterdir()) == ["flight.jsonl"]
    assert vehicle.commands == []
