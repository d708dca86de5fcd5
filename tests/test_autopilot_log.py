"""`agent localize --measurements FLIGHT.bin|FLIGHT.ulg`: the autopilot's own log as
measurements (agent.io.autopilot_log), on small DataFlash logs written here in the format's
own binary layout (FMT records, then messages), and the clear errors for what a log lacks.
The real thing (a log ArduCopter SITL wrote with contrib/ardupilot/gas_sensor.lua) is
tests/test_ardupilot_sitl.py::test_lua_sensor_mission_and_its_dataflash_log."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from agent.cli import main
from agent.io.autopilot_log import (
    HOVER_SPEED_MPS,
    SMOOTH_S,
    measurements_from_autopilot_log,
    moves,
    read_autopilot_log,
)
from agent.io.config import config_from_dict
from agent.io.geo import Origin
from agent.io.measurements import InputError
from agent.science.wind import WindCalibration, attitude_for_wind

ORIGIN = (55.9445, -3.1892)
SITE = {"site": {"origin": {"lat": ORIGIN[0], "lon": ORIGIN[1]}, "east_m": [0, 80],
                 "north_m": [0, 80]}}
# DataFlash message layouts (a subset of ArduPilot's fields, as DFReader reads them by name)
FORMATS = {"ATT": (129, "Qfff", "TimeUS,Roll,Pitch,Yaw"),
           "POS": (130, "QLLf", "TimeUS,Lat,Lng,RelHomeAlt"),
           "XKF1": (131, "QBfff", "TimeUS,C,VN,VE,VD"),
           "GAS": (132, "QfI", "TimeUS,Val,N"),
           "GUIP": (133, "Qfff", "TimeUS,pX,pY,pZ")}
_STRUCT = {"Q": "Q", "f": "f", "L": "i", "B": "B", "I": "I"}


class DataFlash:
    """A minimal DataFlash writer: each record is 0xA3 0x95, the type, the packed fields."""

    def __init__(self, kinds=tuple(FORMATS)) -> None:
        self.buf = bytearray()
        for name in kinds:
            t, fmt, cols = FORMATS[name]
            length = 3 + struct.calcsize("<" + "".join(_STRUCT[c] for c in fmt))
            self.buf += b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", t, length, name.encode(),
                                                       fmt.encode(), cols.encode())

    def add(self, name: str, *values) -> None:
        t, fmt, _ = FORMATS[name]
        vals = [int(round(v * 1e7)) if c == "L" else v for c, v in zip(fmt, values,
                                                                        strict=True)]
        self.buf += b"\xa3\x95" + bytes([t]) + struct.pack(
            "<" + "".join(_STRUCT[c] for c in fmt), *vals)

    def write(self, path: Path) -> Path:
        path.write_bytes(bytes(self.buf))
        return path


HOVERS = [((30.0, 20.0), 10.0, 25.0), ((50.0, 40.0), 35.0, 50.0)]  # (e, n), t0, t1 (s)
DESCENT_S, END_S = 50.0, 51.3  # the descent (3 m/s) after the last hover, the log's end
N_SAMPLES = int(round(END_S * 10))
WIND = (-2.0, 1.0)  # toward west-north-west, m/s


def flight_samples(hovers=HOVERS):
    """A flight at 10 Hz: take-off at (10, 10), `hovers` (two 15 s hovers) at 4 m in a
    steady wind (the tilt the configured law gives for it), legs between, a descent after.
    Yields
    (t_s, east, north, rel_alt, vn, ve, vd, roll, pitch, gas or None): gas at 2 Hz all along,
    a value that encodes where it was taken."""
    cal = WindCalibration.from_config(config_from_dict(SITE).wind)
    way = [(0.0, (10.0, 10.0))] + [p for (en, t0, t1) in hovers for p in ((t0, en), (t1, en))]
    for i in range(0, N_SAMPLES):
        t = 0.1 * i
        k = max(j for j, (tj, _) in enumerate(way) if tj <= t)
        (ta, a), (tb, b) = way[k], way[min(k + 1, len(way) - 1)]
        f = 1.0 if tb <= ta else min(1.0, (t - ta) / (tb - ta))
        e, nn = a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])
        moving = 0.0 < f < 1.0 and a != b
        ve = (b[0] - a[0]) / (tb - ta) if moving else 0.0
        vn = (b[1] - a[1]) / (tb - ta) if moving else 0.0
        alt = min(4.0, t, 4.0 - 3.0 * (t - DESCENT_S))  # climbs to 4 m, descends at the end
        vd = -1.0 if t < 4.0 else 3.0 if t > DESCENT_S else 0.0
        air = (WIND[0] - ve, WIND[1] - vn)  # the wind relative to the moving vehicle
        roll, pitch = attitude_for_wind(air[0], air[1], 0.0, cal) if alt > 1 else (0, 0)
        gas = 400.0 + e + 0.01 * nn if i % 5 == 0 else None
        yield t, e, nn, alt, vn, ve, vd, float(roll), float(pitch), gas


def arrivals(tol_m: float) -> list[float]:
    """When the vehicle came within tol_m of each hover point (s): the legs are straight
    at constant speed."""
    out, prev = [], ((10.0, 10.0), 0.0)
    for (en, t0, t1) in HOVERS:
        (a, ta) = prev
        v = math.hypot(en[0] - a[0], en[1] - a[1]) / (t0 - ta)
        out.append(t0 - tol_m / v)
        prev = (en, t1)
    return out


def expected_readings(t_from: float, t_to: float) -> int:
    """Gas readings of `flight_samples` (every 0.5 s from 0) in [t_from, t_to]."""
    return sum(1 for i in range(0, N_SAMPLES, 5) if t_from - 0.01 <= 0.1 * i <= t_to + 0.01)


def flight_log(kinds=tuple(FORMATS), hovers=HOVERS, gotos=()) -> DataFlash:
    """`flight_samples` as ArduPilot logs them (XKF1 of core 1 too, which is not read), with
    a GUIP (a guided target set) at each of `gotos` (s)."""
    origin = Origin(*ORIGIN)
    df = DataFlash(kinds)
    n = 0
    todo = sorted(gotos)
    for t, e, nn, alt, vn, ve, vd, roll, pitch, gas in flight_samples(hovers):
        us = int(t * 1e6) + 1
        while todo and todo[0] <= t:
            df.add("GUIP", int(todo.pop(0) * 1e6), 0.0, 0.0, -4.0)
        lat, lon = origin.to_wgs84(e, nn)
        if "ATT" in kinds:
            df.add("ATT", us, math.degrees(roll), math.degrees(pitch), 0.0)
        if "POS" in kinds:
            df.add("POS", us, lat, lon, alt)
        df.add("XKF1", us, 0, vn, ve, vd)
        df.add("XKF1", us, 1, 99.0, 99.0, 99.0)  # core 1: not read
        if gas is not None and "GAS" in kinds:
            n += 1
            df.add("GAS", us + 5, gas, n)
    return df


ULOG_TOPICS = {"vehicle_attitude": "uint64_t timestamp;float[4] q;",
               "vehicle_global_position": "uint64_t timestamp;double lat;double lon;float alt;",
               "vehicle_local_position": "uint64_t timestamp;float z;float vx;float vy;float vz;",
               "debug_key_value": "uint64_t timestamp;char[10] key;float value;"}


def ulog(gas_key: bytes = b"CO2", topics=tuple(ULOG_TOPICS)) -> bytes:
    """`flight_samples` as a PX4 ULog (header, formats, subscriptions, data messages)."""
    origin = Origin(*ORIGIN)
    out = bytearray(b"ULog\x01\x12\x35\x01" + struct.pack("<Q", 0))

    def msg(kind: bytes, body: bytes) -> None:
        out.extend(struct.pack("<HB", len(body), kind[0]) + body)

    msg(b"B", bytes(8) + bytes(8) + bytes(24))  # flag bits: none
    for name in topics:
        msg(b"F", f"{name}:{ULOG_TOPICS[name]}".encode())
    ids = {name: i for i, name in enumerate(topics)}
    for name, i in ids.items():
        msg(b"A", struct.pack("<BH", 0, i) + name.encode())
    for t, e, nn, alt, vn, ve, vd, roll, pitch, gas in flight_samples():
        us = int(t * 1e6) + 1
        lat, lon = origin.to_wgs84(e, nn)
        cr, sr, cp, sp = (math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2),
                          math.sin(pitch / 2))
        rows = {"vehicle_attitude": struct.pack("<Q4f", us, cr * cp, sr * cp, cr * sp,
                                                -sr * sp),
                "vehicle_global_position": struct.pack("<Qddf", us, lat, lon, 50.0 + alt),
                "vehicle_local_position": struct.pack("<Q4f", us, -alt, vn, ve, vd)}
        if gas is not None:
            rows["debug_key_value"] = struct.pack("<Q10sf", us + 5, gas_key, gas)
        for name, body in rows.items():
            if name in ids:
                msg(b"D", struct.pack("<H", ids[name]) + body)
    return bytes(out)


def test_dataflash_hovers_become_measurements(tmp_path) -> None:
    cfg = config_from_dict(SITE)
    path = flight_log().write(tmp_path / "flight.bin")
    log = read_autopilot_log(path, "CO2")
    assert log.kind == "dataflash" and log.gas_from == "GAS.Val"
    assert len(log.t_gas) == len(range(0, N_SAMPLES, 5))
    assert np.all(log.vn < 50)  # core 0 only
    meas, wind = measurements_from_autopilot_log(path, cfg)
    # only hover readings (not the take-off, not the legs), from the arrival within
    # flight.arrive_tol_m, at the hover's own place
    windows = arrivals(cfg.flight.arrive_tol_m)
    inside = np.zeros(len(meas), bool)
    for ((e, n), t0, t1), ta in zip(HOVERS, windows, strict=True):
        sel = (meas.t_s >= ta - 0.01) & (meas.t_s <= t1 + 0.01)
        inside |= sel
        # to the last reading before it leaves (its mean speed over +-SMOOTH_S still low)
        assert sel.sum() == expected_readings(ta, t1 - SMOOTH_S)
        assert np.allclose(meas.east_m[sel], e, atol=0.05)
        assert np.allclose(meas.north_m[sel], n, atol=0.05)
        still = sel & (meas.t_s >= t0)
        assert np.allclose(meas.gas[still], 400.0 + e + 0.01 * n, atol=0.01)  # its own
    assert inside.all()
    # the wind from the tilt, by the flight's estimator: the hidden wind, in every hover
    assert np.allclose(meas.wind_east_mps, WIND[0], atol=0.25)
    assert np.allclose(meas.wind_north_mps, WIND[1], atol=0.25)
    assert np.all(np.isfinite(meas.roll_rad)) and abs(float(np.mean(meas.roll_rad))) > 0.01


def test_localize_reads_a_dataflash_log(tmp_path, capsys) -> None:
    import yaml

    site = tmp_path / "site.yaml"
    site.write_text(yaml.safe_dump(SITE))
    path = flight_log().write(tmp_path / "FLIGHT.BIN")  # ArduPilot's own upper-case name
    rc = main(["localize", "--config", str(site), "--measurements", str(path), "--out",
               str(tmp_path / "out")])
    assert rc == 0, capsys.readouterr().err
    n = sum(expected_readings(ta, t1 - SMOOTH_S)
            for ta, (_, _, t1) in zip(arrivals(1.5), HOVERS, strict=True))
    assert f"readings used: {n}" in capsys.readouterr().out
    assert (tmp_path / "out" / "result.json").exists()


@pytest.mark.parametrize("drop,lacks", [("GAS", "no GAS message"), ("ATT", "no ATT message"),
                                        ("POS", "no POS message")])
def test_dataflash_lacking_a_stream_names_it(tmp_path, drop, lacks) -> None:
    kinds = tuple(k for k in FORMATS if k != drop)
    path = flight_log(kinds).write(tmp_path / "f.bin")
    with pytest.raises(InputError, match=lacks):
        read_autopilot_log(path, "CO2")


def test_broken_logs_exit_2_naming_the_file(tmp_path, capsys) -> None:
    import yaml

    site = tmp_path / "site.yaml"
    site.write_text(yaml.safe_dump(SITE))
    good = bytes(flight_log().buf)
    cases = {"empty.bin": b"", "noise.bin": bytes(range(256)) * 40,
             "torn.bin": good[:2000], "noise.ulg": b"ULog\x01\x12" + b"\x00" * 40,
             "text.ulg": b"not a log\n"}
    for name, data in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        rc = main(["localize", "--config", str(site), "--measurements", str(p), "--out",
                   str(tmp_path / "out")])
        err = capsys.readouterr().err
        assert rc == 2 and f"{p}:" in err, (name, err)
    rc = main(["localize", "--measurements", str(tmp_path / "torn.bin"), "--out",
               str(tmp_path / "out")])
    assert rc == 2 and "--config is required for an autopilot log" in capsys.readouterr().err


def test_ulog_hovers_become_the_same_measurements(tmp_path) -> None:
    """The same flight logged by PX4 (attitude as a quaternion, the NAMED_VALUE_FLOAT PX4
    received as debug_key_value) gives the DataFlash log's measurements."""
    cfg = config_from_dict(SITE)
    (tmp_path / "f.ulg").write_bytes(ulog())
    log = read_autopilot_log(tmp_path / "f.ulg", "CO2")
    assert log.kind == "ulog" and len(log.t_gas) == len(range(0, N_SAMPLES, 5))
    u, _ = measurements_from_autopilot_log(tmp_path / "f.ulg", cfg)
    d, _ = measurements_from_autopilot_log(flight_log().write(tmp_path / "f.bin"), cfg)
    assert len(u) == len(d)
    for col, tol in (("east_m", 0.02), ("north_m", 0.02), ("gas", 1e-3), ("roll_rad", 1e-4),
                     ("pitch_rad", 1e-4), ("wind_east_mps", 1e-2), ("wind_north_mps", 1e-2)):
        assert np.allclose(getattr(u, col), getattr(d, col), atol=tol), col  # DataFlash:
    # lat/lon in 1e-7 degrees (1 cm), ULog doubles


@pytest.mark.parametrize("case,lacks", [("other_key", "no debug_key_value with key 'CO2'"),
                                        ("no_attitude", "no vehicle_attitude records"),
                                        ("no_position", "no vehicle_global_position")])
def test_ulog_lacking_a_stream_names_it(tmp_path, case, lacks) -> None:
    topics = [t for t in ULOG_TOPICS if not (
        (case == "no_attitude" and t == "vehicle_attitude")
        or (case == "no_position" and t == "vehicle_global_position"))]
    data = ulog(gas_key=b"TVOC" if case == "other_key" else b"CO2", topics=topics)
    (tmp_path / "f.ulg").write_bytes(data)
    with pytest.raises(InputError, match=lacks):
        read_autopilot_log(tmp_path / "f.ulg", "CO2")


def test_a_hover_is_read_for_flight_hover_s_from_the_arrival(tmp_path) -> None:
    """As in flight: flight.hover_s from the arrival within flight.arrive_tol_m; the time the
    vehicle stays on (the agent computing) gives no hover readings."""
    cfg = config_from_dict({**SITE, "flight": {"hover_s": 6.0, "arrive_tol_m": 1.0}})
    meas, _ = measurements_from_autopilot_log(flight_log().write(tmp_path / "f.bin"), cfg)
    got = [int(((meas.t_s >= ta - 0.01) & (meas.t_s <= ta + 6.01)).sum()) for ta in arrivals(1.0)]
    assert got == [expected_readings(ta, ta + 6.0) for ta in arrivals(1.0)]
    assert sum(got) == len(meas)


def test_two_hovers_a_slow_metre_apart_are_two_hovers(tmp_path) -> None:
    """A goto of 1 m (the agent's hovers near its estimate) at 0.5 m/s never reaches
    HOVER_SPEED_MPS: the vehicle is still from the first hover to the descent. Each hover is
    read at its own place, the second from the goto (the target is within
    flight.arrive_tol_m, so in flight its readings start there) for flight.hover_s. Read as
    one still run, the second hover's readings were lost and both were placed at their
    mean (a DataFlash log of the ArduCopter tier: 60 readings lost, the estimate 3.6 m
    from its flight.jsonl's)."""
    legs = [((30.0, 20.0), 10.0, 25.0), ((31.0, 20.0), 27.0, 42.0)]
    assert 1.0 / (27.0 - 25.0) < HOVER_SPEED_MPS
    cfg = config_from_dict(SITE)
    meas, _ = measurements_from_autopilot_log(flight_log(hovers=legs).write(
        tmp_path / "f.bin"), cfg)
    second = meas.east_m > 30.5
    assert np.allclose(meas.east_m[~second], 30.0, atol=0.05)
    assert np.allclose(meas.east_m[second], 31.0, atol=0.05)
    assert np.allclose(meas.north_m, 20.0, atol=0.05)
    t2 = meas.t_s[second]
    # from the goto, to a reading (2 Hz): the move is found once 0.3 m of it is flown
    assert abs(t2[0] - 25.0) <= 0.6 and abs(t2[-1] - (t2[0] + cfg.flight.hover_s)) <= 0.5
    assert second.sum() == expected_readings(t2[0], t2[0] + cfg.flight.hover_s)
    first = arrivals(cfg.flight.arrive_tol_m)[0]
    assert (~second).sum() == expected_readings(first, 25.0)


def test_a_hover_where_the_vehicle_already_was_starts_with_its_goto(tmp_path) -> None:
    """Two hovers at one place, the agent computing 8 s between them (the vehicle never
    moves): the still run is cut at the second goto (DataFlash GUIP), whose hover is read
    from it for flight.hover_s. Read as one still run, the second hover was lost (a CI run
    of the ArduCopter tier: 30 readings at the estimate, the posterior means of flight.bin
    and flight.jsonl 1.07 m apart; with the cut 0.09 m)."""
    legs = [((30.0, 20.0), 10.0, 25.0), ((30.0, 20.0), 33.0, 48.0)]
    cfg = config_from_dict({**SITE, "flight": {"hover_s": 10.0}})
    hover_s, first = cfg.flight.hover_s, arrivals(cfg.flight.arrive_tol_m)[0]
    for gotos, want in (((0.5, 32.9), [(first, first + hover_s), (32.9, 32.9 + hover_s)]),
                        ((0.5,), [(first, first + hover_s)])):
        meas, _ = measurements_from_autopilot_log(
            flight_log(hovers=legs, gotos=gotos).write(tmp_path / "f.bin"), cfg)
        t = meas.t_s
        assert len(t) == sum(expected_readings(a, b) for a, b in want), (gotos, t)
        for a, b in want:
            assert ((t >= a - 0.01) & (t <= b + 0.01)).sum() == expected_readings(a, b)


def test_a_hovers_wobble_is_not_a_move() -> None:
    """`moves` on a 10 Hz track: a 0.3 m, 0.5 Hz wobble all along and a 1 m move over 2 s
    at 20 s: one move, found where it starts; the wobble alone: none."""
    t = np.arange(0.0, 40.0, 0.1)
    wob = 0.3 * np.sin(2 * np.pi * 0.5 * t)
    step = np.clip((t - 20.0) / 2.0, 0.0, 1.0)
    (found,) = moves(t, 5.0 + step + wob, 7.0 + wob[::-1])
    assert 19.5 <= found[0] <= 20.5 and 20.0 <= found[1] <= 22.0
    assert moves(t, 5.0 + wob, 7.0 + wob[::-1]) == []
