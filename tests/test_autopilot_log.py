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
from agent.io.autopilot_log import measurements_from_autopilot_log, read_autopilot_log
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
           "GAS": (132, "QfI", "TimeUS,Val,N")}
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


HOVERS = [((30.0, 20.0), 30.0, 45.0), ((50.0, 40.0), 60.0, 75.0)]  # (e, n), t0, t1 (s)
WIND = (-2.0, 1.0)  # toward west-north-west, m/s


def flight_log(kinds=tuple(FORMATS)) -> DataFlash:
    """A flight: take-off at (10, 10), two 15 s hovers at 4 m in a steady wind (the tilt the
    configured law gives for it), legs between, a descent after; gas at 2 Hz all along (a
    value that encodes where it was taken), attitude and EKF velocity at 10 Hz."""
    cal = WindCalibration.from_config(config_from_dict(SITE).wind)
    origin = Origin(*ORIGIN)
    df = DataFlash(kinds)
    way = [(0.0, (10.0, 10.0))] + [p for (en, t0, t1) in HOVERS for p in ((t0, en), (t1, en))]
    n = 0
    for i in range(0, 790):
        t = 0.1 * i
        k = max(j for j, (tj, _) in enumerate(way) if tj <= t)
        (ta, a), (tb, b) = way[k], way[min(k + 1, len(way) - 1)]
        f = 1.0 if tb <= ta else min(1.0, (t - ta) / (tb - ta))
        e, nn = a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])
        moving = 0.0 < f < 1.0 and a != b
        ve = (b[0] - a[0]) / (tb - ta) if moving else 0.0
        vn = (b[1] - a[1]) / (tb - ta) if moving else 0.0
        alt = min(4.0, t, 4.0 - (t - 75.0))  # climbs to 4 m, descends from 75 s
        vd = -1.0 if t < 4.0 else 1.0 if t > 75.0 else 0.0
        air = (WIND[0] - ve, WIND[1] - vn)  # the wind relative to the moving vehicle
        roll, pitch = attitude_for_wind(air[0], air[1], 0.0, cal) if alt > 1 else (0, 0)
        us = int(t * 1e6) + 1
        lat, lon = origin.to_wgs84(e, nn)
        if "ATT" in kinds:
            df.add("ATT", us, math.degrees(roll), math.degrees(pitch), 0.0)
        if "POS" in kinds:
            df.add("POS", us, lat, lon, alt)
        df.add("XKF1", us, 0, vn, ve, vd)
        df.add("XKF1", us, 1, 99.0, 99.0, 99.0)  # core 1: not read
        if i % 5 == 0 and "GAS" in kinds:
            n += 1
            df.add("GAS", us + 5, 400.0 + e + 0.01 * nn, n)
    return df


def test_dataflash_hovers_become_measurements(tmp_path) -> None:
    cfg = config_from_dict(SITE)
    path = flight_log().write(tmp_path / "flight.bin")
    log = read_autopilot_log(path, "CO2")
    assert log.kind == "dataflash" and log.gas_from == "GAS.Val" and len(log.t_gas) == 158
    assert np.all(log.vn < 50)  # core 0 only
    meas, wind = measurements_from_autopilot_log(path, cfg)
    # only hover readings (not the take-off, not the legs), at the hover's own place
    for (e, n), t0, t1 in HOVERS:
        sel = (meas.t_s >= t0) & (meas.t_s <= t1)
        assert sel.sum() >= 2 * (t1 - t0 - 2)
        assert np.allclose(meas.east_m[sel], e, atol=0.05)
        assert np.allclose(meas.north_m[sel], n, atol=0.05)
        assert np.allclose(meas.gas[sel], 400.0 + e + 0.01 * n, atol=0.01)  # its own reading
    inside = np.zeros(len(meas), bool)
    for _, t0, t1 in HOVERS:
        inside |= (meas.t_s >= t0) & (meas.t_s <= t1 + 0.1)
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
    assert "readings used: 62" in capsys.readouterr().out  # 2 hovers x 15 s x 2 Hz + 1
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
