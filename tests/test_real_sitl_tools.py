"""The real-SITL harness's own parts, without SITL: the MAVLink tap relays bytes unchanged and
records what each side sent, the leg-speed analysis recovers a known speed profile, the gas
injector is paced by the vehicle clock, and the command line refuses a bad mode."""

from __future__ import annotations

import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from agent.io.geo import Origin  # noqa: E402
from sim_harness.real_sitl.gas_injector import GasInjector  # noqa: E402
from sim_harness.real_sitl.run import MavlinkTap, is_control, leg_speeds, main  # noqa: E402

ORIGIN = Origin(55.9445, -3.1892)


def _frame(msg, sysid: int, compid: int) -> bytes:
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return msg.pack(m)


def _recv_exactly(sock: socket.socket, n: int, timeout_s: float = 10.0) -> bytes:
    sock.settimeout(timeout_s)
    out = b""
    while len(out) < n:
        chunk = sock.recv(n - len(out))
        assert chunk, "connection closed"
        out += chunk
    return out


def _until(cond, timeout_s: float = 10.0) -> None:
    t_end = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < t_end, "condition not met"
        time.sleep(0.01)


def test_tap_relays_bytes_unchanged_and_records_both_sides():
    upstream = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    upstream.bind(("127.0.0.1", 0))
    upstream.listen(1)
    tap = MavlinkTap(0, upstream.getsockname()[1])
    tap.start()
    client = vehicle = None
    try:
        client = socket.create_connection(("127.0.0.1", tap.listen_port), timeout=10.0)
        upstream.settimeout(10.0)
        vehicle, _ = upstream.accept()
        # the vehicle: a position (its clock 12.345 s) and a GUIDED heartbeat
        down = (_frame(mavlink.MAVLink_global_position_int_message(12345, 0, 0, 0, 0, 0, 0, 0,
                                                                   0), 1, 1)
                + _frame(mavlink.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3), 1, 1))
        vehicle.sendall(down)
        assert _recv_exactly(client, len(down)) == down
        _until(lambda: tap.heartbeats)
        # the agent: a telemetry request and a mode command
        up = (_frame(mavlink.MAVLink_command_long_message(1, 1, 511, 0, 33, 2e5, 0, 0, 0, 0,
                                                          0), 245, 190)
              + _frame(mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 5, 0, 0, 0, 0,
                                                            0), 245, 190))
        client.sendall(up)
        assert _recv_exactly(vehicle, len(up)) == up
        _until(lambda: len(tap.agent_msgs) == 2)
    finally:
        for s in (client, vehicle, upstream):
            if s is not None:
                s.close()
        tap.stop()
    assert tap.heartbeats[0]["custom_mode"] == 4 and tap.heartbeats[0]["t_s"] == 12.345
    req, mode = tap.agent_msgs
    assert req["t_s"] == mode["t_s"] == 12.345
    assert not is_control(req) and is_control(mode) and mode["param2"] == 5.0


def test_leg_speeds_recover_a_trapezoid_profile():
    """40 m east at 4 m/s (2 m/s^2 up and down), then 8 m north: the first leg is steady
    with a 4 m/s cruise, the second too short to count."""
    dt, t, x, v = 0.1, 0.0, 0.0, 0.0
    rows = []
    while x < 40.0:  # accelerate, cruise, brake on the last 4 m
        v = min(4.0, v + 2.0 * dt) if 40.0 - x > 4.0 else max(0.4, v - 2.0 * dt)
        x = min(40.0, x + v * dt)
        t += dt
        lat, lon = ORIGIN.to_wgs84(x, 0.0)
        rows.append((t, lat, lon, 4.0, 0.0, v))
    t_second = t + 1.0
    for i in range(40):
        lat, lon = ORIGIN.to_wgs84(40.0, 0.2 * i)
        rows.append((t_second + 0.1 * i, lat, lon, 4.0, 2.0, 0.0))
    cmds = []
    for t0, (e, n) in ((0.0, (40.0, 0.0)), (t_second, (40.0, 8.0))):
        lat, lon = ORIGIN.to_wgs84(e, n)
        cmds.append({"type": "COMMAND_INT", "command": 192, "t_s": t0, "x": int(lat * 1e7),
                     "y": int(lon * 1e7)})
    legs = leg_speeds(cmds, rows, ORIGIN)
    assert len(legs) == 2
    assert legs[0]["steady"] and not legs[1]["steady"]
    assert legs[0]["cruise_median_mps"] == pytest.approx(4.0, abs=0.01)
    assert legs[0]["max_mps"] == pytest.approx(4.0, abs=0.01)
    assert leg_speeds([], rows, ORIGIN) == []


class _Env:
    def gas(self, t_s, east_m, north_m):
        return 420.0 + east_m


class _Conn:
    def __init__(self):
        self.sent = []
        self.mav = self

    def named_value_float_send(self, time_boot_ms, name, value):
        self.sent.append((time_boot_ms, name, value))


def test_injector_is_paced_by_the_vehicle_clock():
    """Positions at 10 Hz of vehicle clock for 10 s, readings at 2 Hz: 20 readings, each
    stamped with its position's time_boot_ms and the truth at that position; a clock that
    restarts (reboot) starts the pacing again."""
    inj = GasInjector("tcp:127.0.0.1:1", _Env(), ORIGIN, "CO2", rate_hz=2.0)
    inj._conn = _Conn()

    class Pos:
        def __init__(self, ms, east):
            self.time_boot_ms = ms
            self.lat, self.lon = (int(round(c * 1e7)) for c in ORIGIN.to_wgs84(east, 0.0))

    for k in range(100):
        inj._on_position(Pos(5000 + 100 * k, 3.0))
    sent = inj._conn.sent
    assert len(sent) == 20 and inj.stats.sent == 20
    assert [s[0] for s in sent] == list(range(5000, 15000, 500))
    assert all(s[1] == b"CO2" and s[2] == pytest.approx(423.0, abs=0.05) for s in sent)
    inj._on_position(Pos(100, 3.0))  # rebooted
    assert inj._conn.sent[-1][0] == 100


def test_cli_refuses_an_unknown_pilot_mode(capsys):
    assert main(["--pilot", "HOVER"]) == 2
    err = capsys.readouterr().err
    assert "--pilot HOVER" in err and "LOITER" in err


def test_threads_do_not_outlive_the_tap():
    before = threading.active_count()
    tap = MavlinkTap(0, 1)
    tap.start()
    tap.stop()
    assert threading.active_count() == before


def test_replay_tool_reproduces_the_flight_and_refuses_bad_input(tmp_path, capsys):
    """`python -m sim_harness.real_sitl.replay` on a mission's flight.jsonl: as flown it
    gives the flight's own estimate (result.json); in calm air the source moves downwind;
    a bad --truth or --set is exit 2 naming the fix."""
    import json

    from sim_harness.real_sitl import replay
    from tests.helpers import SOURCE, PlumeEnv, fly, make_cfg, make_vehicle

    cfg = make_cfg(flight={"max_iterations": 3})
    result, _, _ = fly(cfg, make_vehicle(cfg, env=PlumeEnv()), tmp_path / "run")
    log = str(tmp_path / "run" / "flight.jsonl")
    truth = f"{SOURCE[0]},{SOURCE[1]}"
    assert replay.main([log, "--truth", truth]) == 0
    flown = json.loads(capsys.readouterr().out)
    assert (flown["map_east_m"], flown["map_north_m"]) == (result["source"]["east_m"],
                                                           result["source"]["north_m"])
    assert flown["area95_m2"] == result["credible_area_m2"]["95"]
    assert replay.main([log, "--truth", truth, "--wind", "zero"]) == 0
    calm = json.loads(capsys.readouterr().out)
    # the wind blows toward east at 2 m/s: a calm model puts the source downwind, where the
    # gas was read
    assert calm["map_east_m"] > flown["map_east_m"] + 5.0
    assert replay.main([log, "--truth", "52"]) == 2
    assert "east,north" in capsys.readouterr().err
    assert replay.main([log, "--truth", truth, "--set", "spinup_s=60"]) == 2
    assert "SECTION.KEY=VALUE" in capsys.readouterr().err


def test_wind_errors_judge_a_reading_only_where_its_window_saw_one_truth(tmp_path):
    """A reading whose wind came from a window across a step of the truth's wind is not
    judged (`steady` false); one in a window the truth held for STEADY_S before is, and
    its error is the distance to the truth at its time."""
    import dataclasses
    import json
    import math
    from pathlib import Path

    from sim_harness.real_sitl.mission_report import STEADY_S, wind_errors
    from sim_harness.scenario import WindTruth, load_scenario

    root = Path(__file__).resolve().parents[1]
    sc = dataclasses.replace(load_scenario(root / "configs" / "scenario_ardupilot.yaml"), seed=1)
    truth = WindTruth(sc.wind, sc.seed, t0_s=-sc.plume.spinup_s)
    ts = [0.25 * k for k in range(4 * 400)]
    # where the truth leaves a value it held for 2 s or more: the start of each redraw's ramp
    steps = [t for k, t in enumerate(ts[8:], 8)
             if truth(t) != truth(ts[k - 1]) and truth(ts[k - 1]) == truth(ts[k - 8])]
    assert len(steps) >= 3, "the variable wind steps"
    s0, s1 = steps[1], steps[2]
    settled = s0 + sc.wind.ramp_s  # the ramp done: one wind until s1
    calm = (settled + STEADY_S + 1.0, settled + STEADY_S + 4.0)  # one truth throughout
    assert calm[1] < s1
    across = (s1 - 2.0, s1 + 2.0)  # a window over a step
    te, tn = truth(calm[0])
    lines = [dict(type="wind", t_s=b, t_start_s=a, t_end_s=b, east_mps=te, north_mps=tn)
             for a, b in (calm, across)]
    lines += [dict(type="reading", t_s=calm[0] + 0.5, wind_east_mps=te + 3.0, wind_north_mps=tn),
              dict(type="reading", t_s=across[0] + 0.5, wind_east_mps=te + 9.0,
                   wind_north_mps=tn)]
    log = tmp_path / "flight.jsonl"
    log.write_text("".join(json.dumps(x) + "\n" for x in lines))
    w = wind_errors(log, sc)
    assert w["readings"] == 2 and w["steady_readings"] == 1
    assert w["steady_over_1mps"] == 1.0  # the calm reading, 3 m/s off, is judged
    assert math.isclose(w["reading_median_mps"], 0.5 * (3.0 + math.hypot(
        te + 9.0 - truth(across[0] + 0.5)[0], tn - truth(across[0] + 0.5)[1])))
