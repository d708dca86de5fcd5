"""A gas sensor on the companion computer's serial port (`sensor.source: serial://...`),
through a pseudo-terminal pair: the line protocol, the reader thread, and whole missions
on the in-process vehicle whose sensor stops, garbles or is unplugged.

Lockstep: the test vehicle writes each reading of its own sensor to the pty master when
its clock ticks and waits until the reader thread has read that line, so each reading is
stamped at a known vehicle time and nothing depends on the machine's speed.
"""

from __future__ import annotations

import math
import os
import tty

import pytest

from agent.io.config import ConfigError, config_from_dict
from agent.vehicle.serial_sensor import (
    MAX_LINE,
    LineSplitter,
    SerialGasLink,
    SerialGasSensor,
    parse_line,
    parse_source,
)
from sim_harness.inprocess import InProcessVehicle
from tests.helpers import fly, make_cfg, make_vehicle, of_type


def test_line_protocol() -> None:
    assert parse_line(b"431.7\r") == 431.7
    assert parse_line(b"  -2.5e1 ") == -25.0
    assert parse_line(b".5") == 0.5 and parse_line(b"+7") == 7.0
    assert parse_line(b"") is None and parse_line(b" \r") is None  # empty: ignored
    for bad in (b"nan", b"inf", b"1e999", b"0x1A", b"12 ppm", b"1.2.3", b"\xff\xfe",
                b"4" * (MAX_LINE + 1), b"--1"):
        assert math.isnan(parse_line(bad)), bad


def test_lines_split_across_reads_and_overlong_lines_stay_bounded() -> None:
    s = LineSplitter()
    assert s.feed(b"43") == [] and s.feed(b"1.5\r\n44") == [b"431.5\r"]
    assert s.feed(b"2\n") == [b"442"]
    out = s.feed(b"9" * 10_000) + s.feed(b"9" * 10_000 + b"\n1\n")
    assert len(out) == 2 and math.isnan(parse_line(out[0])) and parse_line(out[1]) == 1.0
    assert len(s._buf) == 0


@pytest.mark.parametrize("url,why", [("serial:/dev/ttyUSB0", "expected 'mavlink'"),
                                     ("serial:///dev/ttyUSB0", "baud rate"),
                                     ("serial://ttyUSB0:9600", "absolute path"),
                                     ("serial:///dev/ttyUSB0:fast", "not a rate"),
                                     ("usb", "expected 'mavlink'")])
def test_bad_source_url_names_the_field(url, why) -> None:
    with pytest.raises(ConfigError, match=r"^sensor\.source: .*" + why):
        config_from_dict({"sensor": {"source": url}})
    assert parse_source("serial:///dev/ttyUSB0:9600") == ("/dev/ttyUSB0", 9600)
    assert parse_source("mavlink") is None


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)
    fds = {"master": master}
    yield fds, path
    for fd in (fds["master"], slave):
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass


def test_reader_stamps_on_the_vehicle_clock_and_survives_unplugging(pty_pair) -> None:
    fds, path = pty_pair
    clock = {"t": None}
    sensor = SerialGasSensor(path, 9600, "CO2", lambda: clock["t"], reopen_s=0.05)
    sensor.start()
    try:
        os.write(fds["master"], b"400\r\n")  # before the vehicle clock is known: dropped
        assert sensor.wait_lines(1, 10.0)
        clock["t"] = 12.5
        os.write(fds["master"], b"421.5\r\n\r\ngarbage\n42")
        assert sensor.wait_lines(3, 10.0)
        clock["t"] = 13.0
        os.write(fds["master"], b"3.25\n")
        assert sensor.wait_lines(4, 10.0)
        got = sensor.drain()
        assert [(g.t_s, g.name, g.source) for g in got] == [(12.5, "CO2", f"serial:{path}")] * 2 \
            + [(13.0, "CO2", f"serial:{path}")]
        assert got[0].value == 421.5 and math.isnan(got[1].value) and got[2].value == 423.25
        assert sensor.stats.unstamped == 1 and sensor.stats.garbled == 1
        os.write(fds["master"], b"430\n")
        assert sensor.wait_lines(5, 10.0)
        os.close(fds["master"])  # unplugged
        fds["master"] = None
        assert sensor.wait(lambda st: st.errors >= 1, 10.0)  # the port failed
        assert sensor.stats.last_error
        assert [g.value for g in sensor.drain()] == [430.0]  # read before: not lost
    finally:
        sensor.stop()


def test_unopenable_device_is_a_clear_error(tmp_path) -> None:
    from agent.vehicle.link import LinkError

    sensor = SerialGasSensor(str(tmp_path / "ttyUSB9"), 9600, "CO2", lambda: 0.0)
    with pytest.raises(LinkError, match=r"sensor\.source serial://.*ttyUSB9:9600: cannot open"):
        sensor.start()


class PtyVehicle(InProcessVehicle):
    """The in-process vehicle whose sensor is on a serial line: at every tick its readings
    are written to the pty master (as `feed` says) and read back before the clock moves."""

    feed = "ok"  # ok | garbage | silent | unplugged
    master: int | None = None
    sensor: SerialGasSensor | None = None
    written = 0

    def drain_gas(self):
        out = super().drain_gas()
        if not out or self.feed in ("silent", "unplugged"):
            return out
        lines = [f"{g.value:.4f}\r\n".encode() if self.feed == "ok" else b"\x07E#r!\r\n"
                 for g in out]
        os.write(self.master, b"".join(lines))
        self.written += len(lines)
        assert self.sensor.wait_lines(self.written, 30.0), "the reader thread never read it"
        return out


def _fly_pty(tmp_path, pty_pair, mode: str | None):
    fds, path = pty_pair
    cfg = make_cfg(sensor={"source": f"serial://{path}:9600"})
    vehicle = make_vehicle(cfg, cls=PtyVehicle)
    link = SerialGasLink(vehicle, *parse_source(cfg.sensor.source), cfg.sensor.name,
                         reopen_s=0.05)
    vehicle.master, vehicle.sensor = fds["master"], link.sensor
    seen: dict = {}

    def fault(_v) -> None:
        seen["lines"] = link.sensor.stats.lines
        vehicle.feed = mode
        if mode == "unplugged":
            os.close(fds["master"])
            fds["master"] = None

    try:
        result, records, _ = fly(cfg, link, tmp_path / "run", trigger=fault if mode else None)
    finally:
        link.sensor.stop()  # (its thread would reopen the next test's pty of the same name)
    return result, records, seen, link


def test_serial_sensor_mission_records_every_reading(tmp_path, pty_pair) -> None:
    result, records, _, link = _fly_pty(tmp_path, pty_pair, None)
    assert result["end_reason"] in ("converged", "max_iterations"), result["end_reason"]
    gas = of_type(records, "gas")
    source = f"serial:{pty_pair[1]}"
    assert len(gas) == link.sensor.stats.lines > 50
    assert {g["source"] for g in gas} == {source}
    readings = of_type(records, "reading")
    assert len(readings) > 30
    # every reading the model used is one the sensor sent, at the time it was stamped
    sent = {(g["t_s"], g["value"]) for g in gas}
    assert all((r["t_s"], r["gas"]) in sent for r in readings)
    assert result["source"] is not None


@pytest.mark.parametrize("mode", ["unplugged", "silent", "garbage"])
def test_serial_sensor_fault_is_the_dead_sensor(tmp_path, pty_pair, mode) -> None:
    """Unplugged, silent or garbling mid-mission: the mission ends sensor_dead with its end
    action (as for a MAVLink sensor), and every reading read before the fault is in the
    log: the gas records and the hover readings recorded so far."""
    result, records, seen, link = _fly_pty(tmp_path, pty_pair, mode)
    assert result["end_reason"] == "sensor_dead", result["end_reason"]
    events = [r["kind"] for r in of_type(records, "event")]
    gas = of_type(records, "gas")
    good = [g for g in gas if g["value"] is not None]
    assert len(good) >= seen["lines"] > 0  # nothing read before the fault is lost
    assert of_type(records, "reading")
    if mode == "garbage":  # readings keep coming, all refused: short hovers
        assert len(gas) > len(good) and "hover_extended" in events
        (end,) = [r for r in of_type(records, "event") if r["kind"] == "end"]
        assert end["sensor"]["not_finite"] > 0
    else:  # nothing comes: stale, then dead
        assert len(gas) == len(good) and "sensor_stale" in events
    if mode == "unplugged":
        assert link.sensor.stats.errors >= 1
    assert of_type(records, "command")[-1]["kind"] == "land"


def test_fly_refuses_a_missing_serial_sensor_before_connecting(tmp_path, capsys) -> None:
    from agent.cli import main

    site = tmp_path / "site.yaml"
    site.write_text(f"sensor: {{source: 'serial://{tmp_path}/ttyUSB7:9600'}}\n")
    rc = main(["fly", "--config", str(site), "--url", "tcpout://127.0.0.1:9", "--run-dir",
               str(tmp_path / "run"), "--quiet"])
    assert rc == 2
    assert f"sensor.source serial://{tmp_path}/ttyUSB7:9600: {tmp_path}/ttyUSB7 not found" \
        in capsys.readouterr().err
    assert not (tmp_path / "run").exists()  # nothing started
