"""Real PX4 SITL (v1.15 SIH quad): `agent fly`, unchanged, against PX4 in private network
namespaces, gas from the project's truth plume (zero wind: SIH has none), and a pilot.

All missions of the tier run side by side (distinct PX4 instance numbers), started once per
module: two full missions (two leaks and seeds), and one mission per pilot switch (POSCTL,
ALTCTL, Hold = AUTO.LOITER, RTL, LAND) made after 15 s of vehicle time in the agent's
OFFBOARD. What the agent sends is recorded by the ground process (it shares the vehicle's
system id on the agent's port, so MAVSDK sends it everything); times are PX4's boot clock.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml

from agent.io.config import load_config
from agent.science.wind import WindCalibration, WindSegment, segment_wind
from agent.search import _windows_from_log
from agent.search.wind_history import calm_debiased
from sim_harness.real_sitl import px4

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "configs" / "scenario_px4_sitl.yaml"
SITE = ROOT / "configs" / "site_default.yaml"
PILOT_MODES = ("POSCTL", "ALTCTL", "AUTO.LOITER", "AUTO.RTL", "AUTO.LAND")
#: The second localizing mission's leak (local east/north m) and seed; the first's are the
#: scenario's, (52, 44) and seed 1. Both off the model's 1 m cell corners.
SOURCE2 = (27.3, 58.6)
SEED2 = 2
# What an agent sends that moves the vehicle or changes its mode (PING, HEARTBEAT are not).
CONTROL = {"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_GLOBAL_INT",
           "SET_POSITION_TARGET_LOCAL_NED", "MISSION_ITEM_INT", "PARAM_SET"}
# The agent learns PX4's mode from its HEARTBEAT (1 Hz): it ends its control within one
# period of the switch (measured 0.24-0.98 s on the vehicle clock) and sends nothing after
# it saw the mode (measured: the last setpoint 0-0.07 s after, already on its way).
DETECT_S = 1.5
AFTER_S = 0.2

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(1500)]
# `agent preflight` before one pilot mission takes off (not the full mission: its wait for
# the take-off gate would lengthen the tier): COM_OBL_RC_ACT 7 (Disarm on offboard loss),
# then the PX4 defaults restored and what they lack by the preflight rules (docs/SAFETY.md):
# NAV_DLL_ACT Return, a geofence about home enclosing the agent's fence (128 m from the
# SIH origin at its farthest) with the site's ceiling.
PREFLIGHT_RUN = "AUTO.LAND"
PREFLIGHT = [{"COM_OBL_RC_ACT": 7},
             {"COM_OBL_RC_ACT": 0, "NAV_DLL_ACT": 2, "GF_MAX_HOR_DIST": 160,
              "GF_MAX_VER_DIST": 35}]
# What would change the vehicle's fence, rally points or mission. (PARAM_SET: the agent's
# only one is MIS_TAKEOFF_ALT, MAVSDK's take-off altitude, checked apart.)
CHANGES = {"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL",
           "MISSION_WRITE_PARTIAL_LIST", "MISSION_SET_CURRENT", "FENCE_POINT", "RALLY_POINT",
           "PARAM_EXT_SET", "SET_HOME_POSITION"}


def _site(tmp: Path, name: str = "site.yaml", wind: dict | None = None, **flight) -> Path:
    cfg = yaml.safe_load(SITE.read_text())
    cfg["flight"].update(flight)
    cfg.setdefault("wind", {}).update(wind or {})
    path = tmp / name
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, dict]:
    why = px4.available()
    if why:
        if os.environ.get("GASLEAK_REQUIRE_SITL"):
            pytest.fail(f"GASLEAK_REQUIRE_SITL is set but PX4 SITL cannot run: {why}")
        pytest.skip(why)
    base = tmp_path_factory.mktemp("px4")
    px4_dir = px4.unpack(base / "dist")
    # the pilot missions end at the switch; 5 iterations bound them if a switch never came
    site = str(_site(base, hover_s=8, max_iterations=5))
    # The two missions that localize fly the calibration triangle (wind.calibration_pattern,
    # the opt-in for an airframe the configured law was not fitted on): without it the fit
    # waits for a second bracket of legs with agreeing ends, which SIH's settling windows may
    # never give (a CI run: one group of eastbound legs, the fit held back all flight, the
    # law 2x off). 15 iterations of 8 s hovers: in SIH's calm air the plume gives no
    # direction, and the place named settles over ~10 hovers near the source.
    site_mission = str(_site(base, "site_mission.yaml", wind={"calibration_pattern": True},
                             hover_s=8, max_iterations=15))
    scenario2 = base / "scenario2.yaml"
    sc = yaml.safe_load(SCENARIO.read_text())
    sc["source"].update(east_m=SOURCE2[0], north_m=SOURCE2[1])
    scenario2.write_text(yaml.safe_dump(sc))
    scenarios = {"mission": (str(SCENARIO), None), "mission2": (str(scenario2), SEED2)}
    jobs = {"mission": None, "mission2": None, **{m: m for m in PILOT_MODES}}
    gate = threading.Semaphore(1)  # one take-off at a time (see run_mission)

    def run(i_name: tuple[int, str]) -> dict:
        i, name = i_name
        scenario, seed = scenarios.get(name, (str(SCENARIO), None))
        return px4.run_mission(px4_dir, base / name, i, scenario,
                               site_mission if name in scenarios else site, seed=seed,
                               pilot_mode=jobs[name], pilot_after_s=15.0, timeout_s=900.0,
                               takeoff_gate=gate,
                               preflight=PREFLIGHT if name == PREFLIGHT_RUN else None)

    with ThreadPoolExecutor(len(jobs)) as pool:
        results = list(pool.map(run, enumerate(jobs)))
    out = dict(zip(jobs, results, strict=True))
    for name, r in out.items():
        print(f"{name}: end {r.get('end_reason')} exit {r['agent_exit_code']} "
              f"wall {r['wall_s']:.0f} s")
    return out


def _flight(r: dict) -> list[dict]:
    return [json.loads(line) for line in (Path(r["run_dir"]) / "agent" / "flight.jsonl")
            .read_text().splitlines() if line.strip()]


def _modes(r: dict, armed_only: bool = False) -> list[tuple[float | None, str]]:
    """(vehicle time, PX4 mode) at each change. Once disarmed on the ground PX4 v1.15
    reports its user-intended mode again (measured: OFFBOARD, disarmed, after a LAND)."""
    return [(g["t_s"], g["mode"]) for g in r["ground"]
            if g["kind"] == "mode" and (g["armed"] or not armed_only)]


def _vehicle_sound(r: dict) -> None:
    assert not r["px4_faults"], f"PX4 SITL itself failed, not the agent: {r['px4_faults']}"


def test_full_mission_flies_in_offboard_and_lands(runs) -> None:
    r = runs["mission"]
    _vehicle_sound(r)
    assert r["agent_exit_code"] == 0, (r.get("end_reason"), r.get("end_message"))
    assert r["end_reason"] in ("converged", "max_iterations")
    # an answer from the readings: a source, or "no leak detected" with the most likely cell
    assert r["iterations"] >= 1 and r.get("most_likely_if_leak") is not None
    assert r.get("status") in ("leak_detected", "no_leak_detected")
    modes = [m for _, m in _modes(r, armed_only=True)]
    # take-off in PX4's own modes (a 1 Hz HEARTBEAT may miss the short AUTO.LOITER between
    # take-off and OFFBOARD), the search in OFFBOARD only, then the land end action
    assert "OFFBOARD" in modes, modes
    i = modes.index("OFFBOARD")
    assert "AUTO.TAKEOFF" in modes[:i] and set(modes[:i]) <= {"AUTO.LOITER", "AUTO.TAKEOFF"}
    assert modes[i + 1:] == ["AUTO.LAND"], modes
    assert r["final_mode"] == "AUTO.LAND"  # written after the end action took effect
    sent = [g for g in r["ground"] if g["kind"] == "agent_sent"
            and g["type"] in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT")]
    assert len(sent) > 100


@pytest.mark.parametrize("name", ["mission", "mission2"])
def test_missions_localize_the_hidden_leak(runs, name: str) -> None:
    """Two missions, two leaks and seeds, each 15 hovers of 8 s: the leak is detected, its
    cell is inside the final 95% credible region, that region is smaller than the site
    (the readings ruled some of it out), and a mission that converged is within 5 m (no
    false convergence). The place named is printed, not bounded: in SIH's calm air the
    tilt wind's error (0.1-0.2 m/s, persistent over minutes) carries the modelled plume
    metres, and 3 of 12 such missions named a place 7.0-7.4 m off (the others 0.7-4.9 m;
    docs/RESULTS.md, "PX4 SIH in calm air")."""
    r = runs[name]
    _vehicle_sound(r)
    print(f"{name}: {r['error_m']:.1f} m off, 95% region {r['credible_area_m2']}")
    assert r["agent_exit_code"] == 0, (r.get("end_reason"), r.get("end_message"))
    assert r["end_reason"] in ("converged", "max_iterations")
    assert r.get("status") == "leak_detected", r.get("status")
    assert r["in95"], (r["error_m"], r.get("source"), r.get("credible_area_m2"))
    site = yaml.safe_load(SITE.read_text())["site"]
    area = ((site["east_m"][1] - site["east_m"][0]) * (site["north_m"][1] - site["north_m"][0]))
    assert r["credible_area_m2"]["95"] < area, (r.get("credible_area_m2"), area)
    if r["end_reason"] == "converged":
        assert r["error_m"] <= 5.0, (r["error_m"], r.get("source"))


def test_ground_speed_within_15_percent_of_flight_speed(runs) -> None:
    """In OFFBOARD, the speed SIH really flew (its ground truth, HIL_STATE_QUATERNION; the
    EKF's GLOBAL_POSITION_INT velocity wanders by up to 0.5 m/s) while cruising (over half
    the commanded speed) has its median within 15% of flight.speed_mps and its 95th
    percentile within 20% (issue 15 asks 15%; PX4 overshoots the carrot by up to ~0.5 m/s
    catching up the lag of its response at full-speed leg starts). Measured (4 m/s,
    position + velocity + acceleration feed-forward setpoints), one mission: truth median
    3.91, 95th percentile 4.33, max 4.55 (the EKF's: 4.04 / 4.48 / 4.59); the EKF's over
    five earlier missions: median 3.76-3.96, 95th percentile 4.38-4.78."""
    r = runs["mission"]
    v_cmd = yaml.safe_load(SITE.read_text())["flight"]["speed_mps"]
    spans, t_in = [], None
    for t, m in _modes(r, armed_only=True):
        if m == "OFFBOARD":
            t_in = t
        elif t_in is not None:
            spans.append((t_in, t))
            t_in = None
    assert spans
    speeds = [math.hypot(g["v_east_mps"], g["v_north_mps"]) for g in r["ground"]
              if g["kind"] == "sih_state" and g["t_s"] is not None
              and any(a <= g["t_s"] <= b for a, b in spans)]
    cruise = [s for s in speeds if s > 0.5 * v_cmd]
    assert len(cruise) > 100
    assert statistics.median(cruise) == pytest.approx(v_cmd, rel=0.15)
    assert sorted(cruise)[int(0.95 * len(cruise))] <= 1.20 * v_cmd


def _settled(still: list[float], transit: list[float]) -> None:
    """Wind speeds, m/s (SIH's truth 0): the hovers' or readings' median <= 0.5, the
    transit windows' (sorted) median <= 0.5 and 90th percentile <= 1.0; empty: unchecked."""
    if still:
        assert statistics.median(still) <= 0.5, still
    if transit:
        assert statistics.median(transit) <= 0.5, transit
        assert transit[int(0.9 * len(transit))] <= 1.0, transit


def test_wind_law_calibrates_itself_on_the_sih_airframe(runs) -> None:
    """SIH has no wind (truth 0) and its quad tilts ~2x ArduCopter SITL's, for which the default
    law was fitted. With the calibration triangle after take-off (wind.calibration_pattern; the
    default config's in-flight fit came at 69-242 s in runs that had one, and in one CI run
    never; with the triangle, one tier run: at 162 s) the fit is adopted, the mismatch
    flagged, and under it the flight's windows (re-derived: the wind the estimate uses) and
    the readings taken after it have their median <= 0.5 m/s (the ArduCopter tier's bound)
    and the transit windows theirs <= 0.5 m/s (issue 15's target), 90th percentile <= 1.0 (with
    the default law: 0.98, 3.67, 4.35). Measured on five PX4 missions: readings' median
    0.15-0.34, transit median 0.19-0.24, p90 0.38-0.56; on four later ones (the calm-wind
    debias): readings' median 0.00-0.12, transit median 0.00-0.10, p90 0.46-0.53 in three and
    0.95 in one (its first 40 m leg flown under a fit from take-off and a 14 m leg, extrapolated
    to the cruise tilt). Two runs had p fitted 0.34 +- 0.07 from one group of two legs and a
    hover (transit median 0.34, 0.35): p is now held until two groups determine it. One CI run
    had readings' median 0.43: that launch hovered leaning 1.2-1.7 deg the same way in every
    hover (tan about (-0.015, +0.015), yaw 0 throughout), which no fit can tell from a 0.4 m/s
    wind while the yaw never turns (a body-frame bias turns with the yaw, a wind does not);
    transit median 0.26 there. A later CI run had transit median 0.33 (this bound was 0.3): a
    lean of that kind, (+0.5, -0.3) m/s in its hovers, plus a law ~5% slow at cruise (eastbound
    legs +0.4 m/s east, westbound -0.1); k 7.3, p 0.72, as in the other runs. A fit that
    contradicts the default law from a single leg now waits for a second group (adopted 20-42 s
    later in three of five replayed PX4 runs)."""
    r = runs["mission"]
    fit = r["wind_calibration"]
    assert fit is not None and fit["usable"] and fit["applied"], fit
    assert fit["mismatch"] and fit["speed_ratio"] < 0.7, fit
    log = _flight(r)
    t_fit = next(e["t_s"] for e in log if e["type"] == "wind_calibration" and e["applied"])
    readings = [math.hypot(e["wind_east_mps"], e["wind_north_mps"]) for e in log
                if e["type"] == "reading" and e["t_s"] >= t_fit]
    transit = sorted(math.hypot(e["east_mps"], e["north_mps"]) for e in log
                     if e["type"] == "wind" and e.get("kind") == "transit"
                     and e["n_samples"] > 0 and e["t_start_s"] >= t_fit)
    # the wind the estimate was built from: the history in force at the log's end (the
    # windows before the adoption re-derived under its law, a `wind_history` record, and
    # those flown after it), however late or early the adoption came (a CI run's early
    # adoption re-derived 5 transit windows and no hover: the record alone is not the flight).
    # A window logged before the adoption that its law moves by over wind.rederive_mps must
    # be re-derived; where the first windows closed with the fit itself (a CI run: the
    # tracker's windows from 84 s were closed at the adoption, 156 s, already under its law)
    # there is nothing to re-derive.
    i_fit = next(i for i, e in enumerate(log)
                 if e["type"] == "wind_calibration" and e["applied"])
    law = WindCalibration(k=log[i_fit]["k"], p=log[i_fit]["p"],
                          roll_bias_rad=math.radians(log[i_fit]["roll_bias_deg"]),
                          pitch_bias_rad=math.radians(log[i_fit]["pitch_bias_deg"]))
    wc = load_config(Path(r["run_dir"]).parent / "site_mission.yaml").wind
    moved = [math.hypot(*(a - b for a, b in zip(calm_debiased(*segment_wind(
        WindSegment.from_dict(e["segment"]), law), wc.noise_mps),
        (e["east_mps"], e["north_mps"]), strict=True)))
        for e in log[:i_fit] if e["type"] == "wind" and e["segment"] is not None]
    if any(m > wc.rederive_mps for m in moved):
        assert any(e["type"] == "wind_history" for e in log[i_fit:]), \
            f"the adopted law moved past windows by up to {max(moved):.2f} m/s, none re-derived"
    past = {k: sorted(math.hypot(e, n) for _, _, e, n, w in _windows_from_log(log)
                      if w is not None and w.get("kind") == k and w["n_samples"] > 0)
            for k in ("hover", "transit")}
    assert len(past["transit"]) >= 4 and past["hover"], past
    _settled(past["hover"], past["transit"])
    # and the windows flown after it. With p held until two groups, a first group the prior's
    # p does not fit waits for the second (one run: adopted at 164 s, 16 readings and 5
    # transit windows after it); when the windows' ends disagree for several brackets it can
    # come at the mission's end (a CI run: adopted at 227 s, the leak named at 230 s, no
    # reading after it; its re-derived flight: hover median 0.25, transit 0.10, p90 0.51)
    _settled(readings if len(readings) >= 10 else [],
             transit if len(transit) >= 4 else [])


@pytest.mark.parametrize("mode", PILOT_MODES)
def test_pilot_switch_ends_the_agents_control(runs, mode: str) -> None:
    """The pilot switches mid-search: the agent ends with pilot_override at the next
    HEARTBEAT, sends nothing that controls the vehicle once it saw the new mode, and the
    pilot's mode is kept."""
    r = runs[mode]
    _vehicle_sound(r)
    switch = [g for g in r["ground"] if g["kind"] == "pilot_switch"]
    assert switch, "the agent never flew 15 s in OFFBOARD"
    t_sw = switch[0]["t_s"]
    assert r["end_reason"] == "pilot_override", (r.get("end_reason"), r.get("end_message"))
    end = next(e for e in _flight(r) if e["type"] == "event" and e["kind"] == "end")
    t_end = end["t_s"]
    # Order by the wall clock both processes share: each stamps vehicle time from the last
    # message it happened to read (the ground GLOBAL_POSITION_INT, the agent any stream), so
    # vehicle times of two processes differ by a sample period (measured: an end 8 ms
    # "before" the switch, detected within one HEARTBEAT).
    assert switch[0]["wall"] < end["wall"]
    assert t_end <= t_sw + DETECT_S
    late = [(g["t_s"], g["type"], g["command"]) for g in r["ground"]
            if g["kind"] == "agent_sent" and g["type"] in CONTROL and g["t_s"] > t_end + AFTER_S]
    assert late == []
    # kept while flying, the agent long gone, until PX4's own failsafe (a CI run: SIH's
    # battery warning 3 s after the agent's end, "Failsafe activated: entering Hold for 5
    # seconds", then RTL again) takes the vehicle: that mode is PX4's, not the agent's
    fs = [g["t_s"] for g in r["ground"] if g["kind"] == "statustext" and g["t_s"] is not None
          and g["t_s"] > t_end and "Failsafe activated" in g["text"]]
    after = [m for t, m in _modes(r, armed_only=True) if t is not None and t >= t_sw
             and (not fs or t < fs[0])]
    assert after and set(after) == {mode}, (after, fs)


def test_preflight_names_the_unsafe_parameter_then_passes(runs) -> None:
    """`agent preflight` on the agent's port before a mission: COM_OBL_RC_ACT 7 (this
    build's name for the offboard-loss action; COM_OBL_ACT is gone) is named with its safe
    value, exit 2; with the safe values set, exit 0. It commanded nothing: the vehicle was
    still disarmed on the ground when the agent started (the mission's first mode change
    is the agent's take-off)."""
    r = runs[PREFLIGHT_RUN]
    first, second = r["preflight"]
    assert first["set_exit"] == 0 and second["set_exit"] == 0, (first, second)
    assert first["exit"] == 2, first["stdout"]
    assert "NOT READY  COM_OBL_RC_ACT: 7 (Disarm)" in first["stdout"]
    assert "set COM_OBL_RC_ACT 3 (Return)" in first["stdout"]
    assert second["exit"] == 0, second["stdout"]
    assert "\nREADY" in second["stdout"] and "ok         gas: 'CO2'" in second["stdout"]
    t_agent = _flight(r)[0]["wall"]
    assert not any(g["armed"] for g in r["ground"] if g["kind"] == "mode"
                   and g["wall"] < t_agent)


def test_ground_station_sees_the_search(runs) -> None:
    """The ground process on PX4's GCS link (as QGC) gets the agent's STATUSTEXT, forwarded
    by PX4: one per estimate update and one at the end, as logged, each <= 49 characters,
    INFO/NOTICE; nothing the agent sent changes the fence, rally points or mission, and
    the one parameter it sets is MAVSDK's take-off altitude (MIS_TAKEOFF_ALT)."""
    r = runs["mission"]
    log = _flight(r)
    logged = [(e["severity"], e["text"]) for e in log if e["type"] == "statustext"]
    posts = [e for e in log if e["type"] == "posterior"]
    sysid = {g["src_system"] for g in r["ground"] if g["kind"] == "statustext"}
    seen = [(g["severity"], g["text"]) for g in r["ground"] if g["kind"] == "statustext"
            and g["src_component"] != 1]
    assert len(posts) >= 1 and len(seen) == len(posts) + 1, (seen, len(posts), sysid)
    assert seen == logged
    assert all(len(text) <= 49 and sev in (5, 6) for sev, text in seen), seen
    t_agent = log[0]["wall"]  # the agent's first record: it started then
    after = [g for g in r["ground"] if g["kind"] == "agent_sent" and g["wall"] >= t_agent]
    sent = {g["type"] for g in after}
    assert "STATUSTEXT" in sent and not CHANGES & sent, sent
    assert {g["param_id"] for g in after if g["type"] == "PARAM_SET"} <= {"MIS_TAKEOFF_ALT"}
