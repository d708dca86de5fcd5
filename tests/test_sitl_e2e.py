"""End to end: the scripted MAVLink vehicle (its own process, loopback UDP, a hidden leak in
a turbulent truth plume, the paper's variable wind, 10% noise), `agent fly` (its own
process, MAVSDK), both stopped by the runner. The vehicle starts off the plume."""

from __future__ import annotations

import json
import math
import socket
from pathlib import Path

import numpy as np
import pytest
import yaml

from agent.cli import main as agent_main
from sim_harness.sitl import run_sitl

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "configs" / "scenario_default.yaml"
SITE = ROOT / "configs" / "site_default.yaml"

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(900)]


def _port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@pytest.fixture(scope="module")
def px4_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("sitl")
    return {seed: (base / f"s{seed}", run_sitl(str(SCENARIO), str(SITE), base / f"s{seed}",
                                               seed=seed, quiet=True, timeout_s=600))
            for seed in (1, 2, 3)}


def test_px4_missions_converge_near_the_hidden_leak(px4_runs):
    """Three seeds (wind, noise and turbulence differ). Measured with the default 4-point
    start pattern: errors of 0.7, 2.1, 1.6 (and 0.7 for seed 4) m in 3-7 iterations.
    Bound: every mission ends normally (the flight-time budget included: the robust
    likelihood converges later; seed 3 measured 14 iterations, p_leak 0.78, most likely cell
    1.6 m off) with an estimate -- the source, or the most likely cell when no leak was
    declared -- within 15 m, median within 8 m."""
    errors = []
    for seed, (_, r) in px4_runs.items():
        assert r["agent_exit_code"] == 0, (seed, r.get("end_reason"), r.get("end_message"))
        assert r["end_reason"] in ("converged", "max_iterations", "flight_time"), (
            seed, r["end_reason"])
        assert r["iterations"] >= 1 and r["distance_flown_m"] > 0
        s = r.get("source") or r.get("most_likely_if_leak")
        err = math.hypot(s["east_m"] - r["truth"]["source_east_m"],
                         s["north_m"] - r["truth"]["source_north_m"])
        assert err <= 15.0, (seed, err)
        errors.append(err)
    assert np.median(errors) <= 8.0, errors


def test_run_directory_is_complete_and_localize_reproduces_the_estimate(px4_runs, tmp_path):
    run_dir, r = px4_runs[1]
    for name in ("flight.jsonl", "result.json", "map.png", "posterior.npz", "truth.json"):
        assert (run_dir / name).stat().st_size > 0, name
    assert (run_dir / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    records = [json.loads(x) for x in (run_dir / "flight.jsonl").read_text().splitlines()]
    kinds = {x["type"] for x in records}
    assert {"config", "reading", "wind", "posterior", "command", "event", "result"} <= kinds
    # the ground station's view (the vehicle's): one STATUSTEXT per estimate update and one
    # at the end, as the agent logged them, each <= 49 characters, none alarming
    got = [(x["severity"], x["text"]) for x in r["vehicle_state"]["statustext"]]
    sent = [(x["severity"], x["text"]) for x in records if x["type"] == "statustext"]
    posts = [x for x in records if x["type"] == "posterior"]
    assert len(got) == len(posts) + 1 and got == sent, (got, sent)
    assert all(len(t) <= 49 and sev >= 5 for sev, t in got)  # INFO (6) / NOTICE (5)
    assert got[-1][1].startswith(("end ", r["end_reason"].replace("_", " ")))
    # the agent never saw the truth: it is not in the log
    assert not any("source_east_m" in json.dumps(x) for x in records)
    assert agent_main(["localize", "--measurements", str(run_dir / "flight.jsonl"),
                       "--out", str(tmp_path)]) == 0
    again = json.loads((tmp_path / "result.json").read_text())
    assert again["source"]["east_m"] == r["source"]["east_m"]
    assert again["source"]["north_m"] == r["source"]["north_m"]
    assert again["credible_area_m2"] == r["credible_area_m2"]


def test_ardupilot_flavour_flies_a_mission(tmp_path):
    sc = yaml.safe_load(SCENARIO.read_text())
    sc["vehicle"]["flavour"] = "ardupilot"
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(sc))
    r = run_sitl(str(path), str(SITE), tmp_path / "run", seed=1, quiet=True, timeout_s=600)
    assert r["agent_exit_code"] == 0, r.get("end_message")
    assert r["error_m"] <= 15.0
    records = [json.loads(x) for x in (tmp_path / "run" / "flight.jsonl").read_text()
               .splitlines()]
    winds = [x for x in records if x["type"] == "wind"]
    # the scripted ArduCopter sends WIND 0, 0 as ArduCopter SITL does without drag fusion:
    # not taken for an estimate (a calm the tilt contradicts), so nothing is flagged
    assert winds and all(w["autopilot"] is None for w in winds)
    assert not [x for x in records if x["type"] == "event" and x["kind"] == "wind_disagrees"]


def test_runner_stops_every_process_and_frees_its_port(px4_runs):
    for run_dir, r in px4_runs.values():
        assert _port_is_free(r["port"])
        alive = []
        for proc in Path("/proc").iterdir():
            try:
                cmd = (proc / "cmdline").read_bytes().decode(errors="replace")
            except OSError:
                continue
            if str(run_dir) in cmd or f"127.0.0.1:{r['port']}" in cmd:
                alive.append(cmd)
        assert not alive, alive
