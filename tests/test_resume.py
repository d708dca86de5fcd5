"""Agent restarts and signals, end to end: the scripted MAVLink vehicle (its own process) and
`agent fly` (its own process), started here and stopped by each test.

- SIGKILL mid-mission, then `agent fly --resume RUN_DIR`: the mission completes and every
  reading recorded before the kill is kept and used.
- SIGTERM during a mission: the signal action (hold by default) is sent, the log is
  complete, the exit code is non-zero with a clear message; a second SIGINT exits at once
  (the handler, tested directly).
"""

from __future__ import annotations

import contextlib
import io
import json
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from agent.io.flightlog import read_flightlog
from agent.io.signals import StopOnSignal
from sim_harness.sitl import (
    agent_command,
    child_env,
    free_udp_port,
    stop_process,
    vehicle_command,
    wait_ready,
)
from tests.helpers import FAULTS_SCENARIO, FAULTS_SITE

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]


@contextlib.contextmanager
def vehicle_process(tmp_path: Path, run_dir: Path, **site_flight):
    """Write site.yaml and scenario.yaml, start the vehicle, yield (config path, port);
    stop the vehicle on the way out."""
    site = json.loads(json.dumps(FAULTS_SITE))
    site["flight"].update(site_flight)
    cfg = tmp_path / "site.yaml"
    cfg.write_text(yaml.safe_dump(site))
    scen = tmp_path / "scenario.yaml"
    scen.write_text(yaml.safe_dump(dict(FAULTS_SCENARIO, faults=[])))
    run_dir.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    with open(tmp_path / "vehicle.log", "w") as vlog:
        proc = subprocess.Popen(vehicle_command(str(scen), str(cfg), port, run_dir),
                                stdout=vlog, stderr=subprocess.STDOUT, env=child_env())
        try:
            wait_ready(proc, tmp_path / "vehicle.log")
            yield cfg, port
        finally:
            stop_process(proc)


def start_agent(cfg: Path | None, port: int, run_dir: Path, resume: bool = False,
                stderr=subprocess.DEVNULL) -> subprocess.Popen:
    return subprocess.Popen(agent_command(None if cfg is None else str(cfg), port, run_dir,
                                          resume=resume),
                            env=child_env(), stdout=subprocess.DEVNULL, stderr=stderr)


def wait_for_log(run_dir: Path, cond, proc: subprocess.Popen, timeout_s: float = 120.0):
    path = run_dir / "flight.jsonl"
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        assert proc.poll() is None, f"agent exited early ({proc.returncode})"
        if path.exists():
            records = read_flightlog(path)[0]
            if cond(records):
                return records
        time.sleep(0.05)
    raise AssertionError("the flight log never reached the expected state")


def readings(records) -> list[tuple[float, float]]:
    return [(r["t_s"], r["gas"]) for r in records if r["type"] == "reading"]


def test_sigkill_mid_mission_then_resume_keeps_every_reading(tmp_path) -> None:
    run_dir = tmp_path / "run"
    with vehicle_process(tmp_path, run_dir, max_iterations=3, min_iterations=3) as (cfg, port):
        agent = start_agent(cfg, port, run_dir)
        try:
            # after the first hover is recorded, and while the mission is under way
            wait_for_log(run_dir, lambda rs: any(r["type"] == "posterior" for r in rs), agent)
        finally:
            agent.kill()  # SIGKILL: no handler, no flush, no end action
            agent.wait()
        assert agent.returncode == -signal.SIGKILL
        before = readings(read_flightlog(run_dir / "flight.jsonl")[0])
        assert before
        assert not (run_dir / "result.json").exists()
        resumed = start_agent(None, port, run_dir, resume=True)  # config from the log
        try:
            rc = resumed.wait(180)
        finally:
            stop_process(resumed)
    records, _ = read_flightlog(run_dir / "flight.jsonl")
    result = json.loads((run_dir / "result.json").read_text())
    assert rc == 0, result.get("end_message")
    assert result["end_reason"] in ("converged", "max_iterations")
    (res,) = [r for r in records if r["type"] == "event" and r["kind"] == "resumed"]
    assert res["n_readings"] == len(before)
    after = readings(records)
    # every reading from before the kill is still there, in order, and more were added
    assert after[:len(before)] == before
    assert len(after) > len(before)
    # and the estimate uses all of them
    assert result["n_readings"] == len(after)
    assert result["iterations"] >= 1
    assert [r for r in records if r["type"] == "config"][0]["config"]["flight"][
        "max_iterations"] == 3


def test_sigterm_sends_hold_flushes_and_exits_nonzero(tmp_path) -> None:
    run_dir = tmp_path / "run"
    with vehicle_process(tmp_path, run_dir) as (cfg, port):
        agent = start_agent(cfg, port, run_dir, stderr=subprocess.PIPE)
        try:
            wait_for_log(run_dir, lambda rs: any(r["type"] == "reading" for r in rs), agent)
            agent.send_signal(signal.SIGTERM)
            _, err = agent.communicate(timeout=60)
        finally:
            stop_process(agent)
    assert agent.returncode == 143
    err = err.decode()
    assert "SIGTERM" in err and "hold" in err and "flight.jsonl" in err
    records, torn = read_flightlog(run_dir / "flight.jsonl")
    assert torn == 0 and records[-1]["type"] == "result"
    result = json.loads((run_dir / "result.json").read_text())
    assert result["end_reason"] == "signal" and result["end_action"] == "hold"
    assert [r for r in records if r["type"] == "command"][-1]["kind"] == "hold"
    state = json.loads((run_dir / "vehicle_state.json").read_text())
    assert state["mode"] == "BRAKE" and state["up_m"] > 2.0  # ArduCopter's hold (MAVSDK hold())


def test_second_sigint_exits_at_once() -> None:
    """The handler itself (two SIGINTs cannot be delivered reliably between two event-loop
    turns of a child process): the first asks the mission to stop, the second exits 130."""
    asked, exits, out = [], [], io.StringIO()
    h = StopOnSignal(asked.append, "hold", "RUN/flight.jsonl", exit_now=exits.append, out=out)
    h("SIGINT")
    assert asked == ["SIGINT"] and exits == [] and "hold" in out.getvalue()
    h("SIGINT")
    assert exits == [130] and "second SIGINT" in out.getvalue()
    assert asked == ["SIGINT"] and h.exit_code == 130
    t = StopOnSignal(asked.append, "hold", "x", exit_now=exits.append, out=out)
    t("SIGTERM")
    assert t.exit_code == 143
