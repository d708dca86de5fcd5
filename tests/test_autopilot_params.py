"""`agent preflight`'s rules (agent.safety.autopilot_params), one by one, on dicts of
parameters: a safe set passes, and each unsafe value is named with the parameter, its value
and the safe value. Plus `agent preflight` against the scripted vehicle (its own thread,
loopback): exit 2 naming what is missing, and a bad --url refused."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from agent.io.config import config_from_dict
from agent.safety import autopilot_params as ap
from tests.helpers import free_port

ROOT = Path(__file__).resolve().parents[1]
LIM = ap.SiteLimits(reach_m=120.0, altitude_m=4.0, max_alt_m=30.0, min_battery=0.25)

# ArduCopter: copter.parm's values plus the safe settings (FENCE_ALT_MAX / RADIUS enclose
# LIM, battery failsafes act at 15% / 8% of 10000 mAh)
AP_SAFE = {"FENCE_ENABLE": 1, "FENCE_ACTION": 1, "FENCE_TYPE": 3, "FENCE_ALT_MAX": 40,
           "FENCE_RADIUS": 150, "FENCE_MARGIN": 2, "RTL_ALT": 1500, "FS_GCS_ENABLE": 1,
           "FS_THR_ENABLE": 1, "BATT_MONITOR": 4, "BATT_FS_LOW_ACT": 2, "BATT_FS_CRT_ACT": 1,
           "BATT_CAPACITY": 10000, "BATT_LOW_MAH": 1500, "BATT_CRT_MAH": 800,
           "BATT_LOW_VOLT": 10.5, "BATT_CRT_VOLT": 0}
PX4_SAFE = {"COM_OBL_RC_ACT": 0, "COM_OF_LOSS_T": 1.0, "NAV_DLL_ACT": 2, "GF_ACTION": 3,
            "GF_MAX_HOR_DIST": 150, "GF_MAX_VER_DIST": 35, "COM_RC_IN_MODE": 0,
            "RTL_RETURN_ALT": 25, "COM_LOW_BAT_ACT": 3, "BAT_LOW_THR": 0.15}


def blocking(findings) -> dict[str, str]:
    return {f.check: f.message for f in findings if f.blocking}


def test_the_safe_sets_are_ready() -> None:
    assert blocking(ap.check_ardupilot(AP_SAFE, LIM)) == {}
    assert blocking(ap.check_px4(PX4_SAFE, LIM)) == {}
    assert not [f for f in ap.check_ardupilot(AP_SAFE, LIM) if not f.ok]  # no advice either
    assert not [f for f in ap.check_px4(PX4_SAFE, LIM) if not f.ok]


@pytest.mark.parametrize("name, value, safe", [
    ("FS_GCS_ENABLE", 0, "FS_GCS_ENABLE 1"),
    ("FS_THR_ENABLE", 0, "FS_THR_ENABLE 1"),
    ("FENCE_ENABLE", 0, "FENCE_ENABLE 1"),
    ("FENCE_ACTION", 0, "FENCE_ACTION 1"),
    ("BATT_FS_LOW_ACT", 0, "BATT_FS_LOW_ACT 2"),
    ("BATT_FS_LOW_ACT", 5, "BATT_FS_LOW_ACT 2"),  # terminate: motors off in the air
    ("BATT_FS_CRT_ACT", 0, "BATT_FS_CRT_ACT 1"),
])
def test_ardupilot_failsafe_actions(name, value, safe) -> None:
    got = blocking(ap.check_ardupilot({**AP_SAFE, name: value}, LIM))
    assert set(got) == {name}, got
    assert got[name].startswith(f"{value} (") and safe in got[name]


def test_ardupilot_fence_must_enclose_the_agents() -> None:
    # the circle about home must reach the agent's farthest fence point plus the margin
    got = blocking(ap.ap_fence({**AP_SAFE, "FENCE_RADIUS": 121}, LIM))
    assert set(got) == {"FENCE_RADIUS"} and "132" in got["FENCE_RADIUS"]  # 120 + 2 + 10
    assert blocking(ap.ap_fence({**AP_SAFE, "FENCE_RADIUS": 122}, LIM)) == {}
    # the ceiling over the site's (30 m) by more than the margin
    got = blocking(ap.ap_fence({**AP_SAFE, "FENCE_ALT_MAX": 31}, LIM))
    assert set(got) == {"FENCE_ALT_MAX"} and "FENCE_ALT_MAX 37" in got["FENCE_ALT_MAX"]
    # no ceiling bit, no horizontal bit
    assert "FENCE_TYPE 3" in blocking(ap.ap_fence({**AP_SAFE, "FENCE_TYPE": 2}, LIM))[
        "FENCE_TYPE"]
    assert "FENCE_TYPE 3" in blocking(ap.ap_fence({**AP_SAFE, "FENCE_TYPE": 1}, LIM))[
        "FENCE_TYPE"]
    # loose fences and a polygon are advice, not blocking
    loose = ap.ap_fence({**AP_SAFE, "FENCE_RADIUS": 1000, "FENCE_ALT_MAX": 120,
                         "FENCE_TYPE": 7, "FENCE_TOTAL": 5}, LIM)
    assert blocking(loose) == {} and {f.check for f in loose} == {"FENCE_RADIUS",
                                                                    "FENCE_ALT_MAX",
                                                                    "FENCE_TYPE"}
    assert ap.ap_fence({**AP_SAFE, "FENCE_TYPE": 7, "FENCE_TOTAL": 0}, LIM) == []  # none loaded


def test_rtl_altitude_against_the_ceilings() -> None:
    got = blocking(ap.ap_rtl_alt({**AP_SAFE, "RTL_ALT": 3500}, LIM))
    assert "over the site's ceiling" in got["RTL_ALT"] and "RTL_ALT 3000" in got["RTL_ALT"]
    # under the site's ceiling but into the autopilot's own fence ceiling (25 - 2 m)
    got = blocking(ap.ap_rtl_alt({**AP_SAFE, "RTL_ALT": 2400, "FENCE_ALT_MAX": 25}, LIM))
    assert "breaches its own fence" in got["RTL_ALT"] and "RTL_ALT 2300" in got["RTL_ALT"]
    assert blocking(ap.ap_rtl_alt({**AP_SAFE, "RTL_ALT": 3000}, LIM)) == {}


def test_ardupilot_battery_levels_against_the_agents_reserve() -> None:
    got = blocking(ap.ap_battery({**AP_SAFE, "BATT_LOW_VOLT": 0, "BATT_LOW_MAH": 0}, LIM))
    assert set(got) == {"BATT_LOW_VOLT/MAH"} and "BATT_LOW_MAH 1500" in got["BATT_LOW_VOLT/MAH"]
    got = blocking(ap.ap_battery({**AP_SAFE, "BATT_CRT_MAH": 0}, LIM))
    assert set(got) == {"BATT_CRT_VOLT/MAH"} and "BATT_CRT_MAH 800" in got["BATT_CRT_VOLT/MAH"]
    # the autopilot's low level at or over the agent's floor (25%): advice
    early = ap.ap_battery({**AP_SAFE, "BATT_LOW_MAH": 2500}, LIM)
    assert blocking(early) == {} and [f.check for f in early] == ["BATT_LOW_MAH"]
    assert "25%" in early[0].message
    assert ap.ap_battery({**AP_SAFE, "BATT_LOW_MAH": 2499}, LIM) == []
    # no monitor: nothing else matters
    got = ap.ap_battery({**AP_SAFE, "BATT_MONITOR": 0}, LIM)
    assert [f.check for f in got] == ["BATT_MONITOR"] and got[0].blocking


def test_missing_parameters_are_named() -> None:
    got = blocking(ap.check_ardupilot({k: v for k, v in AP_SAFE.items()
                                       if k != "FS_GCS_ENABLE"}, LIM))
    assert set(got) == {"FS_GCS_ENABLE"} and "not found" in got["FS_GCS_ENABLE"]


@pytest.mark.parametrize("value, unsafe", [(0, False), (1, True), (2, True), (3, False),
                                           (4, False), (5, False), (6, True), (7, True)])
def test_px4_offboard_loss(value, unsafe) -> None:
    got = blocking(ap.px4_offboard_loss({**PX4_SAFE, "COM_OBL_RC_ACT": value}, LIM))
    assert (set(got) == {"COM_OBL_RC_ACT"}) == unsafe, got
    if unsafe:
        assert got["COM_OBL_RC_ACT"].startswith(f"{value} ({ap.PX4_OBL[value]})")
        assert "COM_OBL_RC_ACT 3 (Return)" in got["COM_OBL_RC_ACT"]


def test_px4_offboard_loss_under_its_older_name() -> None:
    p = {k: v for k, v in PX4_SAFE.items() if k != "COM_OBL_RC_ACT"}
    assert ap.offboard_loss_param({**p, "COM_OBL_ACT": 6}) == "COM_OBL_ACT"
    assert "COM_OBL_ACT" in blocking(ap.px4_offboard_loss({**p, "COM_OBL_ACT": 6}, LIM))
    assert "COM_OBL_RC_ACT" in blocking(ap.px4_offboard_loss(p, LIM))  # neither: missing


@pytest.mark.parametrize("name, value, safe", [
    ("NAV_DLL_ACT", 0, "NAV_DLL_ACT 2"), ("NAV_DLL_ACT", 5, "NAV_DLL_ACT 2"),
    ("GF_ACTION", 0, "GF_ACTION 3"), ("GF_ACTION", 1, "GF_ACTION 3"),
    ("GF_ACTION", 4, "GF_ACTION 3"),
    ("COM_RC_IN_MODE", 4, "COM_RC_IN_MODE 0"),
    ("COM_LOW_BAT_ACT", 0, "COM_LOW_BAT_ACT 3"),
    ("GF_MAX_HOR_DIST", 0, "GF_MAX_HOR_DIST 130"), ("GF_MAX_HOR_DIST", 100, "GF_MAX_HOR_DIST 130"),
    ("GF_MAX_VER_DIST", 0, "GF_MAX_VER_DIST 35"), ("GF_MAX_VER_DIST", 20, "GF_MAX_VER_DIST 35"),
    ("RTL_RETURN_ALT", 60, "RTL_RETURN_ALT 30"),
])
def test_px4_rules(name, value, safe) -> None:
    got = blocking(ap.check_px4({**PX4_SAFE, name: value}, LIM))
    assert name in got and safe in got[name], got
    assert set(got) <= {name, "RTL_RETURN_ALT"}  # a lower ceiling also judges the RTL


def test_px4_joystick_only_is_advice() -> None:
    got = ap.px4_link_and_rc({**PX4_SAFE, "COM_RC_IN_MODE": 1}, LIM)
    assert [(f.check, f.blocking) for f in got] == [("COM_RC_IN_MODE", False)]


def test_site_limits_from_the_config() -> None:
    cfg = config_from_dict({"site": {"east_m": [0, 80], "north_m": [0, 60]},
                            "fence": {"margin_m": 10, "max_alt_m": 25},
                            "flight": {"min_battery": 0.3}})
    lim = ap.site_limits(cfg, (0.0, 0.0))
    assert lim.reach_m == pytest.approx(math.hypot(90, 70))  # the fence's far corner
    assert (lim.max_alt_m, lim.min_battery) == (25, 0.3)
    assert ap.site_limits(cfg, (40.0, 30.0)).reach_m == pytest.approx(math.hypot(50, 40))


GAS = dict(hover_s=15.0, min_valid_readings=5, min_value=0.0, max_value=1e9, stuck_count=10)


def sample(times, values, others=None, listened=10.0) -> ap.GasSample:
    return ap.GasSample("CO2", list(times), list(values), others or {}, listened)


def test_gas_arriving_at_a_rate_that_fills_a_hover() -> None:
    ok = ap.check_gas(sample([0.5 * i for i in range(20)], [420 + i for i in range(20)]),
                      **GAS)
    assert [(f.blocking, f.ok) for f in ok] == [(False, True)] and "2.00 Hz" in ok[0].message
    # 0.25 Hz: ~4 readings a 15 s hover, under 5
    slow = ap.check_gas(sample([0, 4, 8], [420, 421, 422]), **GAS)
    assert blocking(slow) and "flight.min_valid_readings 5" in blocking(slow)["gas"]


def test_gas_absent_names_what_arrived_instead() -> None:
    got = blocking(ap.check_gas(sample([], [], {"CH4": 20}), **GAS))
    assert "'CH4' x20" in got["gas"] and "sensor.name" in got["gas"]


def test_gas_values_the_agent_would_reject() -> None:
    t = [0.5 * i for i in range(12)]
    stuck = ap.check_gas(sample(t, [420.0] * 12), **GAS)
    assert "stuck" in blocking(stuck)["gas"]
    nan = ap.check_gas(sample(t, [math.nan] * 12), **GAS)
    assert "NaN or outside" in blocking(nan)["gas"]
    some = ap.check_gas(sample(t, [math.nan] + [420.0 + i for i in range(11)]), **GAS)
    assert blocking(some) == {} and any("1 of 12" in f.message for f in some)


# ---- the command, against the scripted vehicle ----------------------------------------


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_preflight_command_on_the_scripted_vehicle() -> None:
    """The scripted PX4 holds only a few of PX4's parameters: exit 2, the missing ones
    named; its gas sensor (2 Hz) passes. Nothing is commanded (its command log stays
    empty)."""
    from sim_harness.vehicle import ConstantWindBlobEnv, ScriptedVehicle, VehicleConfig

    port = free_port()
    v = ScriptedVehicle(VehicleConfig(port=port, speedup=5.0, gas_name="CO2"),
                        ConstantWindBlobEnv(wind_en=(1.0, 0.0))).start()
    try:
        r = subprocess.run([sys.executable, "-m", "agent.cli", "preflight", "--url",
                            f"udpin://127.0.0.1:{port}", "--config",
                            str(ROOT / "configs" / "site_default.yaml"), "--listen", "5"],
                           capture_output=True, text=True, timeout=100, cwd=ROOT)
    finally:
        v.stop()
    assert r.returncode == 2, r.stdout + r.stderr
    assert "NOT READY  NAV_DLL_ACT: not found" in r.stdout
    assert "ok         gas: 'CO2'" in r.stdout
    assert r.stdout.rstrip().splitlines()[-1].startswith("NOT READY: ")
    assert [c for c in v.command_log if "SET_MESSAGE_INTERVAL" not in c[1]
            and "REQUEST_MESSAGE" not in c[1]] == []


def test_preflight_refuses_a_bad_url() -> None:
    r = subprocess.run([sys.executable, "-m", "agent.cli", "preflight", "--url",
                        "udp://127.0.0.1:14540", "--config",
                        str(ROOT / "configs" / "site_default.yaml")],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "udpin://" in r.stderr
