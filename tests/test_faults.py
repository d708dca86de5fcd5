"""Fault injection end to end: the scripted MAVLink vehicle (its own process, loopback UDP)
with a fault schedule in its scenario, and `agent fly` (its own process, MAVSDK), both
stopped by the runner (`sim_harness.sitl.run_sitl`). One test per fault, each asserting the
safe outcome: the end reason in result.json, the vehicle's final mode and true position
(inside the fence; written by the vehicle process when it stops), the events in the flight
log, and that every reading recorded before the fault is still there and used.

The missions are short (40 m x 40 m site, 2 m cells, 6 s hovers, 2 planned iterations,
vehicle clock 20x) so that the whole file runs in about a minute or two. Fault times count
from the second goto the vehicle accepted (`relative_to: goto:2`), in vehicle seconds: the
first hover (at the first start waypoint) is recorded by then; the leg to the second takes
about 5 s, its hover 6 s.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import yaml

from agent.io.config import load_config
from agent.io.flightlog import read_flightlog
from agent.safety.rules import contains, fence_from_config
from sim_harness.sitl import run_sitl
from tests.helpers import FAULTS_SCENARIO, FAULTS_SITE

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]

DO_REPOSITION = 192  # MAV_CMD_DO_REPOSITION: what MAVSDK's goto_location sends
NORMAL_ENDS = ("converged", "max_iterations")


def fly_with(tmp_path: Path, faults: list[dict], **site_overrides) -> dict:
    """One SITL mission with the fault schedule -> result (plus records, cfg, fault time)."""
    site = copy.deepcopy(FAULTS_SITE)
    for section, values in site_overrides.items():
        site.setdefault(section, {}).update(values)
    sc = dict(FAULTS_SCENARIO, faults=[dict(f, relative_to="goto:2") for f in faults])
    (tmp_path / "site.yaml").write_text(yaml.safe_dump(site))
    (tmp_path / "scenario.yaml").write_text(yaml.safe_dump(sc))
    run_dir = tmp_path / "run"
    r = run_sitl(str(tmp_path / "scenario.yaml"), str(tmp_path / "site.yaml"), run_dir,
                 quiet=True, timeout_s=240)
    records, torn = read_flightlog(run_dir / "flight.jsonl")
    assert torn == 0
    r["records"] = records
    r["cfg"] = load_config(tmp_path / "site.yaml")
    gotos = [x for x in records if x["type"] == "command" and x["kind"] == "goto"]
    assert len(gotos) >= 2, ("the mission ended before its second goto (the faults start "
                             "there)", r.get("end_reason"), r.get("end_message"))
    r["fault_t_s"] = gotos[1]["t_s"] + min(f["t_s"] for f in faults)
    return r


def events(r: dict, kind: str | None = None) -> list[dict]:
    return [x for x in r["records"] if x["type"] == "event"
            and (kind is None or x["kind"] == kind)]


def readings(r: dict) -> list[dict]:
    return [x for x in r["records"] if x["type"] == "reading"]


def assert_safe(r: dict, end_reason, mode=None) -> None:
    """The common safe outcome of every fault."""
    reasons = (end_reason,) if isinstance(end_reason, str) else end_reason
    assert r["end_reason"] in reasons, (r["end_reason"], r.get("end_message"))
    (end,) = events(r, "end")
    assert end["reason"] == r["end_reason"]
    vs = r["vehicle_state"]
    assert vs is not None
    # the vehicle itself (truth, not its report) is inside the fence
    assert contains(fence_from_config(r["cfg"]), (vs["east_m"], vs["north_m"]),
                    tol_m=r["cfg"].flight.arrive_tol_m), vs
    if mode is not None:
        assert vs["mode"] == mode, vs["mode"]
    # no reading recorded before the fault is lost: they are all in the log, and the
    # estimate uses every reading in the log
    before = [x for x in readings(r) if x["t_s"] < r["fault_t_s"]]
    assert before, "the fault came before any reading: the test proves nothing"
    if r.get("source") is not None:
        assert r["n_readings"] == len(readings(r))


def commands_after(r: dict, t_s: float) -> list[dict]:
    return [x for x in r["records"] if x["type"] == "command" and x["t_s"] > t_s]


# --- the link ------------------------------------------------------------------------------


def test_link_drop_then_back_resumes_the_mission(tmp_path) -> None:
    # 100 vehicle s = 5 s wall: longer than MAVSDK's 3 s heartbeat timeout, shorter than
    # link.reconnect_timeout_s (10 s)
    r = fly_with(tmp_path, [{"kind": "link_drop", "t_s": 6.0, "duration_s": 100.0}])
    assert_safe(r, NORMAL_ENDS, mode="LAND")
    lost, back = events(r, "link_lost"), events(r, "link_restored")
    assert len(lost) == 1 and len(back) == 1
    assert back[0]["mode"] == lost[0]["mode"] == "GUIDED"  # the agent's own
    assert back[0]["inside"] is True
    assert r["agent_exit_code"] == 0


def test_link_drop_too_long_ends_without_commands(tmp_path) -> None:
    r = fly_with(tmp_path, [{"kind": "link_drop", "t_s": 6.0}],
                 link={"reconnect_timeout_s": 2.0})
    assert_safe(r, "link_lost", mode="GUIDED")  # no GCS failsafe configured: it holds
    (lost,) = events(r, "link_lost")
    assert commands_after(r, lost["t_s"]) == []
    assert r["vehicle_state"]["up_m"] > 2.0  # still in the air, left to the autopilot
    assert r["agent_exit_code"] == 1


# --- commands ------------------------------------------------------------------------------


def test_denied_goto_is_retried_then_the_mission_ends_with_the_end_action(tmp_path) -> None:
    r = fly_with(tmp_path, [{"kind": "deny_command", "t_s": 5.0,
                             "params": {"command": DO_REPOSITION}}])
    assert_safe(r, "command_failed", mode="LAND")
    n = r["cfg"].link.command_retries + 1
    failed = events(r, "command_failed")
    assert [e["attempt"] for e in failed] == list(range(1, n + 1))
    assert {e["command"] for e in failed} == {"goto"}
    denied = [c for c in r["vehicle_state"]["commands"] if "(denied)" in c["command"]]
    assert len(denied) == n
    # backoff: the retries are spread out, not a busy loop (vehicle clock, 20x wall)
    gaps = [b["t_s"] - a["t_s"] for a, b in zip(failed, failed[1:], strict=False)]
    assert all(g >= 0.5 * 0.2 * 20 for g in gaps), gaps
    # the end action is the last command, or the disarm after it when the vehicle is down
    # before the agent ends (ending.disarm_if_grounded: a loaded machine's timing)
    kinds = [x["kind"] for x in r["records"] if x["type"] == "command"]
    assert kinds[-1] == "land" or kinds[-2:] == ["land", "disarm"], kinds[-3:]


def test_ignored_goto_is_retried_and_the_mission_goes_on(tmp_path) -> None:
    # 50 vehicle s = 2.5 s wall: MAVSDK's own resends (about 1.5 s wall) and our first retry
    # go unanswered, a later retry gets through
    r = fly_with(tmp_path, [{"kind": "ignore_command", "t_s": 5.0, "duration_s": 50.0,
                             "params": {"command": DO_REPOSITION}}])
    assert_safe(r, NORMAL_ENDS, mode="LAND")
    failed = events(r, "command_failed")
    assert failed and len(failed) <= r["cfg"].link.command_retries
    assert any("(ignored)" in c["command"] for c in r["vehicle_state"]["commands"])


# --- the pilot -----------------------------------------------------------------------------


def test_pilot_mode_switch_ends_agent_control(tmp_path) -> None:
    r = fly_with(tmp_path, [{"kind": "pilot_mode", "t_s": 6.0, "params": {"mode": "LOITER"}}])
    assert_safe(r, "pilot_override", mode="LOITER")
    (end,) = events(r, "end")
    assert commands_after(r, r["fault_t_s"]) == [] or all(
        c["t_s"] < end["t_s"] for c in commands_after(r, r["fault_t_s"]))
    assert commands_after(r, end["t_s"]) == []
    assert r["final_mode"] == "LOITER" and r["agent_exit_code"] == 1


# --- battery, GPS ----------------------------------------------------------------------------


def test_fast_battery_drain_returns_to_launch(tmp_path) -> None:
    r = fly_with(tmp_path, [{"kind": "battery_drain", "t_s": 5.0, "params": {"pct": 78.0}}])
    assert_safe(r, "battery", mode="RTL")
    assert r["end_action"] == "rtl"
    assert commands_after(r, r["fault_t_s"])[-1]["kind"] == "rtl"


def test_gps_jump_is_detected_and_the_vehicle_kept_inside(tmp_path) -> None:
    # 30 m east: from the start waypoints the reported position lands outside the fence
    r = fly_with(tmp_path, [{"kind": "gps_jump", "t_s": 5.0, "duration_s": 15.0,
                             "params": {"east_m": 30.0, "north_m": 0.0}}])
    assert_safe(r, NORMAL_ENDS + ("fence_breach", "position_unreliable"))
    jumps = events(r, "position_jump")
    assert jumps and any(j["jump_m"] > 25 for j in jumps)
    # no reading was stamped with a position outside the fence
    fence = fence_from_config(r["cfg"])
    assert all(contains(fence, (x["east_m"], x["north_m"])) for x in readings(r))


# --- the gas sensor ---------------------------------------------------------------------------


def _no_readings_in(r: dict, t0: float, t1: float, slack: int = 0) -> None:
    inside = [x for x in readings(r) if t0 <= x["t_s"] < t1]
    assert len(inside) <= slack, inside


def test_gas_freeze_readings_are_rejected_as_stuck(tmp_path) -> None:
    r = fly_with(tmp_path, [{"kind": "gas_freeze", "t_s": 5.0, "duration_s": 20.0}])
    assert_safe(r, NORMAL_ENDS + ("sensor_dead",))
    assert r["sensor"].get("stuck", 0) >= 10
    t0 = r["fault_t_s"]
    values = [x["gas"] for x in readings(r) if t0 <= x["t_s"] < t0 + 20.0]
    # at most the first stuck_count - 1 of a frozen run are kept (they look real)
    assert len(values) <= r["cfg"].sensor.stuck_count - 1


def test_gas_spike_readings_are_rejected_as_out_of_range(tmp_path) -> None:
    r = fly_with(tmp_path, [{"kind": "gas_spike", "t_s": 5.0, "duration_s": 10.0,
                             "params": {"value": 1e5}}])
    assert_safe(r, NORMAL_ENDS)
    assert r["sensor"].get("out_of_range", 0) >= 10
    assert max(x["gas"] for x in readings(r)) <= r["cfg"].sensor.max_value
    assert any(e["reasons"].get("out_of_range") for e in events(r, "readings_rejected"))


def test_gas_nan_readings_are_rejected(tmp_path) -> None:
    r = fly_with(tmp_path, [{"kind": "gas_nan", "t_s": 5.0, "duration_s": 10.0}])
    assert_safe(r, NORMAL_ENDS)
    assert r["sensor"].get("not_finite", 0) >= 10
    assert all(x["gas"] is not None and math.isfinite(x["gas"]) for x in readings(r))
    _no_readings_in(r, r["fault_t_s"] + 1.0, r["fault_t_s"] + 10.0)


def test_gas_stop_is_stale_then_dead_and_ends_the_mission(tmp_path) -> None:
    r = fly_with(tmp_path, [{"kind": "gas_stop", "t_s": 5.0}])
    assert_safe(r, "sensor_dead", mode="LAND")
    stale = events(r, "sensor_stale")
    # silent from the last reading before the fault (up to one 2 Hz period before it)
    assert stale and stale[0]["t_s"] >= r["fault_t_s"] + r["cfg"].sensor.stale_timeout_s - 0.5
    # the hover under way gets no reading: extended, still nothing = dead (before the
    # sensor.dead_timeout_s stale limit, which ends it in transit)
    ext = events(r, "hover_extended")
    assert len(ext) == r["cfg"].flight.max_short_hovers
    assert ext[-1]["valid"] < r["cfg"].flight.min_valid_readings
    assert r["end_action"] == "land"
