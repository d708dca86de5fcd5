"""Against real ArduCopter SITL (ArduPilot's own flight code, ../shared/sitl/ardupilot):
`agent fly` unchanged, gas readings from the scenario's truth plume injected as a MAVLink
component of the vehicle (or, in one mission, as text lines on SITL's serial port read by
contrib/ardupilot/gas_sensor.lua), a pilot who takes over mid-mission, each mission in its
own private network namespace (loopback only). See sim_harness/real_sitl and
docs/SAFETY.md.

The missions run two at a time (a module-scoped pool) at SITL --speedup 5; every test waits
for its own mission's report. Nothing here depends on the machine's speed: SITL, the gas
injector and the pilot all run on the vehicle clock.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from sim_harness.real_sitl.run import run_mission, skip_reason, summary

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(1800)]

PILOT_MODES = ("LOITER", "POSHOLD", "ALT_HOLD", "BRAKE", "LAND", "RTL")
SPEEDUP = 5.0
#: The Lua-sensor mission's leak and seed: a second localization (the full mission's is the
#: scenario's, seed 1), off the model's 1 m cell corners like it.
LUA_SOURCE = (63.7, 27.4)
LUA_SEED = 2
HOME_OUTSIDE = (10.0, -25.0)  # the fence is the 80 m x 80 m area grown by 10 m: 15 m out
# `agent preflight` in the fence mission (it never flies): FS_GCS_ENABLE 0 (copter.parm's
# default), then what copter.parm lacks by the preflight rules (docs/SAFETY.md): the fence
# on, GCS failsafe RTL, battery failsafes RTL at low (BATT_LOW_VOLT 10.5) and land at
# critical (800 of 10000 mAh); FENCE_RADIUS 150 encloses the agent's fence from this home.
PREFLIGHT = [{"FS_GCS_ENABLE": 0},
             {"FENCE_ENABLE": 1, "FS_GCS_ENABLE": 1, "BATT_FS_LOW_ACT": 2,
              "BATT_FS_CRT_ACT": 1, "BATT_CRT_MAH": 800}]
# What would change the vehicle's fence, rally points, mission or parameters.
CHANGES = {"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL",
           "MISSION_WRITE_PARTIAL_LIST", "MISSION_SET_CURRENT", "FENCE_POINT", "RALLY_POINT",
           "PARAM_SET", "PARAM_EXT_SET", "SET_HOME_POSITION"}


@pytest.fixture(scope="module")
def missions(tmp_path_factory):
    why = skip_reason()
    if why:
        if os.environ.get("GASLEAK_REQUIRE_SITL"):
            pytest.fail(f"real ArduCopter SITL required (GASLEAK_REQUIRE_SITL) but: {why}")
        pytest.skip(why)
    base = tmp_path_factory.mktemp("ardupilot")
    pool = ThreadPoolExecutor(2, thread_name_prefix="sitl-mission")
    jobs = {"full": pool.submit(run_mission, base / "full", seed=1, speedup=SPEEDUP,
                                timeout_s=900)}
    jobs["fence"] = pool.submit(run_mission, base / "fence", home_en=HOME_OUTSIDE,
                                speedup=SPEEDUP, timeout_s=300, preflight=PREFLIGHT)
    jobs["lua"] = pool.submit(run_mission, base / "lua", seed=LUA_SEED, speedup=SPEEDUP,
                              timeout_s=900, gas="lua", scenario=_moved(base, LUA_SOURCE))
    for mode in PILOT_MODES:
        jobs[mode] = pool.submit(run_mission, base / mode.lower(), seed=1, pilot=mode,
                                 pilot_leg=2, speedup=SPEEDUP, timeout_s=600)
    yield jobs
    pool.shutdown(wait=True, cancel_futures=True)


def _moved(base: Path, source: tuple[float, float]) -> Path:
    """The tier's scenario with the leak at `source` (local east, north m)."""
    import yaml

    from sim_harness.real_sitl.run import DEFAULT_SCENARIO

    sc = yaml.safe_load(DEFAULT_SCENARIO.read_text())
    sc["source"].update(east_m=source[0], north_m=source[1])
    path = base / "scenario_lua.yaml"
    path.write_text(yaml.safe_dump(sc))
    return path


def assert_localized(r: dict) -> None:
    """The mission's answer: within 5 m of the hidden leak (so no convergence 5 m or more
    off), the leak's cell inside the final 95% credible region or touching it, and not bought
    with vagueness: the 50% region under 5% of the site, the 95% region under half of it.
    The one-cell margin: a fresh-clone run's region was 2 m^2 (the MAP's cell 92.5% of the
    mass, 0.8 m from the leak) and left out the leak's cell next to it, 0.2 m beyond its
    edge; a region of a few 1 m cells cannot hold a sub-cell error. The 95% bound is half
    the site, not a tenth: a CI run's Lua mission (1.4 m off) read its plume as intermittent
    (fluctuation intensity 1.45 over model.fluctuation_max 1: two of its few plume hovers
    ramped from 0 to 30 ppm as the truth's wind turned), so its windows weighed (1/1.45)^2
    each and the sharp regime was left out; 16% of the mass then sat in a flat tail and the
    95% region was 2204 m^2 (its 50% region 99 m^2). Three other runs: 95% 28-136 m^2."""
    import numpy as np

    from agent.science.ogs import credible_mask

    t, res = r["truth"], r["result"]
    assert r["error_m"] is not None and r["error_m"] <= 5.0, (r["error_m"], res["source"])
    with np.load(Path(r["run_dir"]) / "posterior.npz") as z:
        mask, east, north = credible_mask(z["posterior"], 0.95), z["east"], z["north"]
    i = int(np.abs(east - t["source_east_m"]).argmin())
    j = int(np.abs(north - t["source_north_m"]).argmin())
    near = mask[max(j - 1, 0):j + 2, max(i - 1, 0):i + 2]
    assert near.any(), (t, res["source"], res.get("credible_area_m2"))
    area = res["credible_area_m2"]
    assert area["50"] < 0.05 * 80 * 80 and area["95"] < 0.5 * 80 * 80, (area, res.get("plume"))


def _report(missions, key: str) -> dict:
    r = missions[key].result()
    assert "error" not in r, f"{key}: {r['error']}\n{r.get('log', '')}"
    print(f"\n[{key}]\n{summary(r)}")
    return r


def test_full_mission_ends_normally_near_the_hidden_leak(missions):
    """Seed 1, the paper's variable wind, SITL's wind following the truth's: the mission
    ends normally and localizes the leak (`assert_localized`). Measured (seeds 1-4 at the
    scenario's old leak (57, 38), and this one): 0.7-1.6 m off, 95% regions 2-47 m^2."""
    r = _report(missions, "full")
    res = r["result"]
    assert r["agent_exit_code"] == 0, (r["end_reason"], res.get("end_message"))
    assert r["end_reason"] in ("converged", "max_iterations")
    assert r["injector"]["sent"] > 100 and r["injector"]["errors"] == 0
    assert res["n_readings"] > 100 and res["iterations"] >= 1
    assert_localized(r)
    assert r["modes"][-1]["mode"] == "LAND" and not r["armed_at_end"]  # the end action


def test_hover_wind_is_the_settled_wind(missions):
    """Every gas reading is paired with a wind from the vehicle's tilt; against SITL's own
    wind (the truth's), the median error stays under 0.5 m/s and, away from the truth's
    steps (SITL eases into each new wind over seconds; the truth jumps), at most 5% of
    readings get a wind more than 1 m/s off (the arrival transient must not be used).
    Measured (seed 1, default config): median 0.19 m/s, 7% over 1 m/s counting the steps;
    a reading is steady only if the truth held one wind from 10 s before its wind window to
    the window's end (the truth redraws every 30 s): 43 of 240 in a CI run, none over 1 m/s.
    A fit of the law flown although the configured law (SITL's) explained the windows put
    the median at 0.51 m/s (k 18.4, p 0.88); with the likelihood-ratio rule 0.17."""
    w = _report(missions, "full")["wind_error"]
    assert w is not None and w["readings"] > 100 and w["steady_readings"] > 25, w
    assert w["reading_median_mps"] <= 0.5, w
    assert w["steady_over_1mps"] <= 0.05, w


def test_ground_speed_is_the_commanded_speed(missions):
    """On every steady leg (15 m or longer, the middle half of it) the median ground speed
    is within 15% of flight.speed_mps, and the vehicle never flies over fence.max_speed_mps
    (ArduCopter's own WPNAV_SPEED is 10 m/s unless the agent sets the speed)."""
    r = _report(missions, "full")
    legs = [g for g in r["legs"] if g["steady"] and "cruise_median_mps" in g]
    assert len(legs) >= 3, r["legs"]
    want = r["commanded_speed_mps"]
    off = [(round(g["t_s"]), round(g["cruise_median_mps"], 2)) for g in legs
           if abs(g["cruise_median_mps"] - want) > 0.15 * want]
    assert not off, f"legs off {want} m/s by more than 15%: {off}"
    assert r["max_ground_speed_mps"] <= r["max_speed_mps"]


@pytest.mark.parametrize("mode", PILOT_MODES)
def test_pilot_switch_ends_agent_control(missions, mode):
    """The pilot switches to `mode` mid-leg (the second). The agent ends with
    pilot_override by itself, sends no control command after it was shown the mode, and
    the vehicle stays in the pilot's mode until the run ends."""
    r = _report(missions, mode)
    p = r["pilot"]
    assert p["t_trigger_s"] is not None and p["t_seen_s"] is not None, p
    assert p["agent_shown_t_s"] is not None, "the tap never relayed the pilot's mode"
    assert not r["stopped_by_runner"], r["notes"]
    assert r["end_reason"] == "pilot_override", r["end_reason"]
    assert r["commands_after_switch"] == [], [(c["t_s"], c["type"], c["name"])
                                              for c in r["commands_after_switch"]]
    assert r["mode_kept"], r["modes_after_switch"]


def test_home_outside_the_fence_is_refused_before_arming(missions):
    """Take-off point 15 m outside the fence: `agent fly` refuses before arming (exit 2,
    end_reason preflight); the vehicle is never armed and no arm command is sent."""
    r = _report(missions, "fence")
    assert r["agent_exit_code"] == 2, r["agent_exit_code"]
    assert r["end_reason"] == "preflight", r["end_reason"]
    assert r["arm_commands"] == []
    assert not r["ever_armed"]


def test_preflight_names_the_unsafe_parameter_then_passes(missions):
    """`agent preflight` through the agent's port, before `agent fly`: with FS_GCS_ENABLE 0
    exit 2 naming it, its value and the safe value; once the ground station set the safe
    values, exit 0. It reads only (no PARAM_SET or command through the agent's port)."""
    r = _report(missions, "fence")
    first, second = r["preflight"]
    assert first["exit"] == 2, first
    assert "NOT READY  FS_GCS_ENABLE: 0 (disabled)" in first["stdout"]
    assert "set FS_GCS_ENABLE 1 (RTL)" in first["stdout"]
    assert "parameters read" in first["stdout"]
    assert second["exit"] == 0, second["stdout"] + second["stderr"]
    assert second["stdout"].rstrip().splitlines()[-1] == "READY"
    assert "ok         gas: 'CO2'" in second["stdout"]
    assert not CHANGES & set(r["agent_msg_types"]), r["agent_msg_types"]
    assert r["arm_commands"] == [] and not r["ever_armed"]


def test_ground_station_sees_the_search(missions):
    """The ground station (the pilot's MAVLink connection, as QGC / Mission Planner) gets
    one STATUSTEXT per estimate update and one at the end, as the agent logged them, each
    <= 49 characters (one message each), INFO/NOTICE for a normal end; nothing the agent
    sent changes the fence, rally points, mission or parameters."""
    r = _report(missions, "full")
    records = [json.loads(x) for x in (Path(r["run_dir"]) / "flight.jsonl").read_text()
               .splitlines() if x.strip()]
    logged = [(x["severity"], x["text"]) for x in records if x["type"] == "statustext"]
    posts = [x for x in records if x["type"] == "posterior"]
    seen = [(sev, text) for _, sev, text, sysid, compid in r["statustext"]
            if (sysid, compid) not in ((1, 1), (1, 158))]  # not the autopilot's own
    assert len(posts) >= 1 and len(seen) == len(posts) + 1, (seen, len(posts))
    assert seen == logged
    assert all(len(text) <= 49 and sev in (5, 6) for sev, text in seen), seen
    words = r["end_reason"].replace("_", " ")
    assert seen[-1][1].startswith((f"end {words}: ", f"{words}: ")), seen[-1]
    assert all(text.startswith(f"#{i} ") for i, (_, text) in enumerate(seen[:-1], 1))
    assert not CHANGES & set(r["agent_msg_types"]), r["agent_msg_types"]


def _w1(x, p, q) -> float:
    """Wasserstein-1 distance (units of x) between weights p and q on the sorted points x."""
    import numpy as np

    cp, cq = np.cumsum(p) / np.sum(p), np.cumsum(q) / np.sum(q)
    return float(np.sum(np.abs(cp - cq)[:-1] * np.diff(x)))


def check_lua_mission(r: dict, out_dir: Path) -> dict:
    """The Lua-sensor mission's checks (see the test below); returns the two estimates."""
    import json

    import numpy as np

    from agent.cli import main
    from agent.io.autopilot_log import read_dataflash
    from agent.io.flightlog import read_flightlog

    res = r["result"]
    assert r["agent_exit_code"] == 0, (r["end_reason"], res.get("end_message"))
    assert r["end_reason"] in ("converged", "max_iterations")
    assert_localized(r)
    line = r["injector"]  # the serial sensor: lines written, a garbage line every 20th
    assert line["sent"] > 100 and line["errors"] == 0 and line["garbage_lines"] > 0
    run = Path(r["run_dir"])
    records, _ = read_flightlog(run / "flight.jsonl")
    gas = [g for g in records if g["type"] == "gas"]
    assert {g["source"] for g in gas} == {"1/1"}  # sent by the autopilot (the script)
    (end,) = [e for e in records if e["type"] == "event" and e["kind"] == "end"]
    log = read_dataflash(run / "flight.bin", "CO2")  # every reading the script sent, logged
    assert np.all(np.isfinite(log.gas)) and len(log.t_gas) <= line["sent"]
    t_j = np.array([g["t_s"] for g in gas])
    v_j = np.array([g["value"] for g in gas])
    # up to 1 s before the end: a reading still on its way when the agent stops reading
    # cannot be recorded (one was, 0.x s before the end, in a run on a loaded machine)
    span = (log.t_gas >= t_j.min() - 0.01) & (log.t_gas <= end["t_s"] - 1.0)
    assert span.sum() > 100
    # the same value within a quarter of the 2 Hz period: the script's GAS record and its
    # NAMED_VALUE_FLOAT's time_boot_ms are stamped by two calls, 0-2 ms apart, but 63 ms
    # once in a run on a loaded machine
    missing = [(float(t), float(v)) for t, v in zip(log.t_gas[span], log.gas[span],
                                                     strict=True)
               if not np.any((np.abs(t_j - t) < 0.125) & (np.abs(v_j - v) < 1e-3))]
    assert missing == [], f"{len(missing)} readings the script sent are not in flight.jsonl"
    est, post = {}, {}
    for name in ("flight.jsonl", "flight.bin"):
        out = out_dir / name.replace(".", "_")
        assert main(["localize", "--config", r["config"], "--measurements",
                     str(run / name), "--out", str(out)]) == 0
        res = json.loads((out / "result.json").read_text())
        est[name] = {k: res[k] for k in ("source", "posterior_mean")}
        z = np.load(out / "posterior.npz")
        post[name], grid = z["posterior"], (z["east"], z["north"])
    a, b = (est[n]["posterior_mean"] for n in ("flight.jsonl", "flight.bin"))
    d = np.hypot(a["east_m"] - b["east_m"], a["north_m"] - b["north_m"])
    # the same answer: the posterior mean within 1 m and the posteriors alike, each
    # marginal's mass moved by at most a cell (1 m) on average (Wasserstein-1); the MAP cell
    # alone flips between near-tied neighbours (1-1.4 m on 3 of 7 recorded logs, posterior
    # means 0.03-0.14 m apart). Not total variation: a CI run's posteriors, 45% and 25% in
    # one cell, moved a fifth of the mass one cell over, TV 0.38, W1 0.56 / 0.48 m. Another
    # CI run's means were 1.07 m apart: the DataFlash reader had merged two hovers at one
    # place (no move between them) and lost the second; cut at its goto (GUIP), 0.09 m
    pj, pb = post["flight.jsonl"], post["flight.bin"]
    w1 = [_w1(x, pj.sum(axis=ax), pb.sum(axis=ax)) for x, ax in ((grid[0], 0), (grid[1], 1))]
    assert d <= 1.0 and max(w1) <= 1.0, (d, w1, est)
    return est


def test_lua_sensor_mission_and_its_dataflash_log(missions, tmp_path):
    """Gas only through contrib/ardupilot/gas_sensor.lua: a sensor process writes the truth
    plume's reading at the vehicle's position as text lines to SITL's SERIAL5 (with a garbage
    line now and then), the script sends NAMED_VALUE_FLOAT and logs GAS to DataFlash. The
    mission (its own leak, LUA_SOURCE, and seed) completes and localizes the leak
    (`assert_localized`); every reading the script sent while the agent
    was connected is in flight.jsonl; `agent localize` on SITL's own DataFlash log gives the
    estimate it gives on flight.jsonl: posterior means within 1 m, each marginal's
    Wasserstein-1 distance 1 m (a cell) or less. Measured (at the old leak, seed 1):
    converged 1.6 m off, 899 of 899 readings, both estimates (55.5, 38.5) m; at LUA_SOURCE,
    seeds 2 and 3: 0.2 and 1.2 m off, 95% regions 11 and 16 m^2."""
    r = _report(missions, "lua")
    check_lua_mission(r, tmp_path)
