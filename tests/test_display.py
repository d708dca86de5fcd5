"""The live display during `agent fly`: event lines from the records the mission logs."""

from __future__ import annotations

import io
from pathlib import Path
from types import SimpleNamespace

from agent.io.display import TerminalDisplay
from agent.io.flightlog import FlightLog


def _mission(log: FlightLog) -> SimpleNamespace:
    return SimpleNamespace(log=log, progress=SimpleNamespace(phase="fly"))


def test_events_printed_as_the_mission_logs_them(tmp_path: Path) -> None:
    log = FlightLog(tmp_path / "flight.jsonl", fsync=False)
    log.append("config", None, config={})  # before the display attached: not shown
    out = io.StringIO()
    d = TerminalDisplay(stream=out, every_s=1e12)  # events only, no status lines
    m = _mission(log)
    d.update(m)
    assert out.getvalue() == ""
    log.append("plan", 12.5, rule="info", east_m=30.0, north_m=20.0,
               expected_gain_nats=0.42, clipped=False)
    log.append("event", 13.0, kind="clipped", asked=[95.0, 20.0], sent=[70.0, 20.0])
    log.append("reading", 14.0, east_m=1.0, north_m=2.0, gas=420.0)  # not an event
    d.update(m)
    lines = out.getvalue().splitlines()
    assert lines == [
        "[   12.5s] next waypoint (30.0, 20.0) m by rule info, expected gain 0.42 nats",
        "[   13.0s] target clipped: asked (95.0, 20.0) m, flying to (70.0, 20.0) m "
        "(fence / max leg)"]
    log.append("posterior", 40.0, iteration=3, map_east_m=41.0, map_north_m=22.5,
               area95_m2=18.0, n_readings=120)
    log.append("event", 41.0, kind="end", reason="converged",
               message="95% area 18 m^2 under 25 m^2")
    log.close()
    d.close()  # the end arrives after the last update: close() still shows it
    tail = out.getvalue().splitlines()[2:]
    assert tail == ["[   40.0s] estimate (41.0, 22.5) m, 95% area 18 m^2 (update 3, 120 "
                    "readings)",
                    "[   41.0s] CONVERGED: 95% area 18 m^2 under 25 m^2"]


def test_failure_reason_shown_and_torn_line_waits(tmp_path: Path) -> None:
    path = tmp_path / "flight.jsonl"
    log = FlightLog(path, fsync=False)
    out = io.StringIO()
    d = TerminalDisplay(stream=out, every_s=1e12)
    d.update(_mission(log))
    with open(path, "ab") as fh:  # a record half written
        fh.write(b'{"type":"event","t_s":5.0,"kind":"end","reason":"link_error",')
    d.update(_mission(log))
    assert out.getvalue() == ""
    with open(path, "ab") as fh:
        fh.write(b'"message":"no autopilot heartbeat on udpin://127.0.0.1:14999 within 30 s"}\n')
    d.update(_mission(log))
    assert out.getvalue() == ("[    5.0s] mission ended: link_error: no autopilot heartbeat on "
                              "udpin://127.0.0.1:14999 within 30 s\n")
    log.close()


def test_disabled_display_prints_nothing(tmp_path: Path) -> None:
    log = FlightLog(tmp_path / "flight.jsonl", fsync=False)
    out = io.StringIO()
    d = TerminalDisplay(enabled=False, stream=out)
    d.update(_mission(log))
    log.append("event", 1.0, kind="end", reason="converged", message="x")
    d.update(_mission(log))
    d.close()
    log.close()
    assert out.getvalue() == ""


def test_a_real_mission_shows_each_waypoint_update_and_the_end(tmp_path: Path) -> None:
    """A whole lockstep mission on the in-process vehicle with the display attached: one
    line per planned waypoint and per estimate update, the end with its reason last."""
    import asyncio

    from agent.io.flightlog import read_flightlog
    from agent.mission import Mission
    from tests.helpers import make_cfg, make_vehicle

    cfg = make_cfg(flight={"planner": "map"})
    vehicle = make_vehicle(cfg)
    out = io.StringIO()
    display = TerminalDisplay(stream=out, every_s=1e12)
    run_dir = tmp_path / "run"

    async def go() -> dict:
        return await Mission(cfg, vehicle, run_dir, display=display, poll_s=0.001).run()

    result = asyncio.run(go())
    display.close()
    lines = out.getvalue().splitlines()
    records, _ = read_flightlog(run_dir / "flight.jsonl")
    plans = [r for r in records if r["type"] == "plan"]
    posts = [r for r in records if r["type"] == "posterior"]
    assert plans and posts
    assert sum("next waypoint" in ln for ln in lines) == len(plans)
    assert sum(" estimate (" in ln for ln in lines) == len(posts)
    reason = result["end_reason"]
    assert lines[-1].split("] ", 1)[1].startswith(
        "CONVERGED" if reason == "converged" else f"mission ended: {reason}")
