"""Tests for agent.io.flightlog: round trip, torn writes, a real kill -9, measurements_from_log."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from agent.io.flightlog import FlightLog, measurements_from_log, read_flightlog

REPO = Path(__file__).resolve().parents[1]


def test_round_trip_numpy_and_nan(tmp_path: Path) -> None:
    p = tmp_path / "log" / "flight.jsonl"  # parent directory is created
    with FlightLog(p) as log:
        log.append("config", config={"origin": (47.1, 8.5), "n": np.int64(3)})
        log.append("wind", t_s=np.float64(12.5), east_mps=np.float32(1.5), north_mps=np.nan,
                   source="attitude", n_samples=np.int32(40))
        log.append("posterior", 13.0, iteration=1, map_east_m=np.array([1.0, np.inf]),
                   area50_m2=np.array([[1, 2], [3, 4]]), flag=np.bool_(True))
        log.append("event", kind="note", message="héllo\nworld")
    assert log.closed
    recs, bad = read_flightlog(p)
    assert bad == 0 and len(recs) == 4
    assert len(p.read_text(encoding="utf-8").splitlines()) == 4  # one record per line
    for r in recs:
        assert set(r) >= {"type", "t_s", "wall"} and isinstance(r["wall"], float)
    assert recs[0]["t_s"] is None and recs[0]["config"] == {"origin": [47.1, 8.5], "n": 3}
    assert recs[1] == {**recs[1], "type": "wind", "t_s": 12.5, "east_mps": 1.5,
                       "north_mps": None, "source": "attitude", "n_samples": 40}
    assert recs[2]["map_east_m"] == [1.0, None] and recs[2]["area50_m2"] == [[1, 2], [3, 4]]
    assert recs[2]["flag"] is True and recs[2]["t_s"] == 13.0
    assert recs[3]["message"] == "héllo\nworld"
    with pytest.raises(ValueError):
        log.append("event", kind="late")


def test_reserved_and_unserialisable_fields(tmp_path: Path) -> None:
    with FlightLog(tmp_path / "f.jsonl", fsync=False) as log:
        with pytest.raises(ValueError):
            log.append("event", wall=1.0)
        with pytest.raises(TypeError):
            log.append("event", obj=object())
    recs, bad = read_flightlog(tmp_path / "f.jsonl")
    assert recs == [] and bad == 0


def test_torn_last_line(tmp_path: Path) -> None:
    p = tmp_path / "f.jsonl"
    with FlightLog(p) as log:
        for i in range(5):
            log.append("reading", t_s=float(i), east_m=1.0, north_m=2.0, gas=0.1 * i)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 17])  # cut the last record mid-line
    recs, bad = read_flightlog(p)
    assert len(recs) == 4 and bad == 1
    assert [r["t_s"] for r in recs] == [0.0, 1.0, 2.0, 3.0]

    # Resuming after the crash: the new record must not be glued onto the torn line.
    with FlightLog(p) as log:
        log.append("event", t_s=9.0, kind="resume", message="restarted")
    recs, bad = read_flightlog(p)
    assert bad == 1 and [r["type"] for r in recs][-1] == "event" and len(recs) == 5


def test_corrupt_middle_line(tmp_path: Path) -> None:
    p = tmp_path / "f.jsonl"
    good = json.dumps({"type": "event", "t_s": 1.0, "wall": 0.0})
    p.write_text("\n".join([good, "{not json", "[1, 2]", '{"no_type": 1}', "", good, "\xff"]))
    recs, bad = read_flightlog(p)
    assert len(recs) == 2 and bad == 4


_WRITER = textwrap.dedent(
    """
    import sys
    from agent.io.flightlog import FlightLog
    log = FlightLog(sys.argv[1])
    i = 0
    while True:
        log.append("reading", t_s=i * 0.1, east_m=float(i), north_m=-float(i), alt_m=10.0,
                   gas=float(i % 7), wind_east_mps=None, wind_north_mps=1.0,
                   roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, pad="x" * 3000)
        i += 1
    """
)


@pytest.mark.timeout(60)
def test_kill_9_loses_at_most_the_last_record(tmp_path: Path) -> None:
    p = tmp_path / "crash.jsonl"
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(p)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30.0
        while True:
            if p.exists() and p.read_bytes().count(b"\n") >= 50:
                break
            if proc.poll() is not None:
                pytest.fail(f"writer exited early: {proc.stderr.read().decode()}")
            if time.monotonic() > deadline:
                pytest.fail("writer did not produce 50 lines in 30 s")
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        rc = proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stderr.close()
    assert rc == -signal.SIGKILL

    data = p.read_bytes()
    lines = data.split(b"\n")
    complete, tail = lines[:-1], lines[-1]
    assert len(complete) >= 50
    for raw in complete:  # every complete line is a valid record
        rec = json.loads(raw)
        assert rec["type"] == "reading" and rec["pad"] == "x" * 3000
    recs, bad = read_flightlog(p)
    assert bad <= 1 and bad == (1 if tail else 0)
    assert len(recs) == len(complete)
    assert [r["east_m"] for r in recs] == [float(i) for i in range(len(recs))]
    m = measurements_from_log(recs)
    assert len(m) == len(recs) and np.all(np.isnan(m.wind_east_mps))


def test_measurements_from_log(tmp_path: Path) -> None:
    p = tmp_path / "f.jsonl"
    with FlightLog(p, fsync=False) as log:
        log.append("config", config={"site": "x"})
        log.append("reading", t_s=2.0, east_m=3.0, north_m=4.0, alt_m=10.0, gas=np.float64(0.5),
                   wind_east_mps=1.0, wind_north_mps=-1.0, roll_rad=0.1, pitch_rad=0.2,
                   yaw_rad=0.3)
        log.append("wind", t_s=2.1, east_mps=1.0, north_mps=-1.0, source="autopilot",
                   n_samples=1)
        log.append("reading", t_s=1.0, east_m=-3.0, north_m=-4.0, alt_m=10.0, gas=-0.25,
                   wind_east_mps=np.nan, wind_north_mps=None, roll_rad=None, pitch_rad=None,
                   yaw_rad=None)
        log.append("reading", t_s=3.0, east_m=0.0, north_m=0.0, alt_m=10.0, gas=np.nan)
        log.append("reading", t_s=None, east_m=0.0, north_m=0.0, alt_m=10.0, gas=1.0)
        log.append("reading", t_s=4.0, east_m=5.0, north_m=6.0, alt_m=10.0, gas=2.0)
    recs, _ = read_flightlog(p)
    m = measurements_from_log(recs)
    np.testing.assert_array_equal(m.t_s, [1.0, 2.0, 4.0])  # sorted; unusable readings dropped
    np.testing.assert_array_equal(m.east_m, [-3.0, 3.0, 5.0])
    np.testing.assert_array_equal(m.north_m, [-4.0, 4.0, 6.0])
    np.testing.assert_array_equal(m.gas, [-0.25, 0.5, 2.0])
    np.testing.assert_array_equal(m.wind_east_mps, [np.nan, 1.0, np.nan])
    np.testing.assert_array_equal(m.wind_north_mps, [np.nan, -1.0, np.nan])
    np.testing.assert_array_equal(m.roll_rad, [np.nan, 0.1, np.nan])
    np.testing.assert_array_equal(m.yaw_rad, [np.nan, 0.3, np.nan])
    assert len(measurements_from_log([])) == 0
    assert math.isnan(float(measurements_from_log(recs).pitch_rad[0]))


def test_the_logged_config_is_the_first_config_record_and_resumes_read_it(tmp_path) -> None:
    """`agent fly --resume`, `localize`, `plan --log`, `replay`, `export` and
    `calibrate-wind --log` all read the config a log recorded through `config_from_log`:
    the first `config` record (a resumed run appends another), None without one, the
    validation's error for a bad one."""
    from agent.io.config import ConfigError
    from agent.io.flightlog import config_from_log, logged_config, mission_ended

    first = {"site": {"origin": {"lat": 47.0, "lon": 8.0}}, "flight": {"hover_s": 12.0}}
    second = {"site": {"origin": {"lat": 1.0, "lon": 2.0}}}
    p = tmp_path / "flight.jsonl"
    with FlightLog(p) as log:
        log.append("reading", 1.0, east_m=1.0, north_m=2.0, gas=3.0)
        log.append("config", config=first)
        log.append("config", config=second)
    records, _ = read_flightlog(p)
    assert logged_config(records) == first
    cfg = config_from_log(records)
    assert (cfg.site.origin.lat, cfg.site.origin.lon) == (47.0, 8.0)
    assert cfg.flight.hover_s == 12.0
    assert config_from_log(records[:1]) is None and logged_config([]) is None
    with pytest.raises(ConfigError, match="site"):
        config_from_log([{"type": "config", "config": {"site": {"east_m": "wide"}}}])
    assert mission_ended(p) is None  # not ended: no result, no end event
    assert mission_ended(tmp_path / "missing.jsonl") is None
    with FlightLog(p) as log:
        log.append("event", 9.0, kind="end", reason="converged")
    assert mission_ended(p) == "end reason converged"


def test_flight_path_from_log_is_the_path_records_in_time_order(tmp_path) -> None:
    from agent.io.flightlog import flight_path_from_log

    recs = [{"type": "path", "samples_t_s": [3.0, 4.0], "east_m": [1.0, 2.0],
             "north_m": [5.0, None]},
            {"type": "path", "samples_t_s": [1.0], "east_m": [0.5], "north_m": [0.25]}]
    fp = flight_path_from_log(recs)
    assert list(fp.t_s) == [1.0, 3.0] and list(fp.east_m) == [0.5, 1.0]
    assert list(fp.north_m) == [0.25, 5.0]  # the sample with a null north dropped
    assert flight_path_from_log([{"type": "reading"}]) is None
