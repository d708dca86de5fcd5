"""Tests for agent.io.measurements: CSV round trip, lat/lon input, errors, tolerated rows."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from agent.io.geo import Origin
from agent.io.measurements import InputError, LoadReport, Measurements, read_measurements_csv

ORIGIN = Origin(47.3977, 8.5456)
EAST = (-50.0, 150.0)
NORTH = (-20.0, 80.0)
HEADER = "t_s,east_m,north_m,gas,wind_east_mps,wind_north_mps"


def _meas(n: int = 20, attitude: bool = False, seed: int = 0) -> Measurements:
    rng = np.random.default_rng(seed)
    kw = {}
    if attitude:
        kw = dict(roll_rad=rng.normal(0, 0.05, n), pitch_rad=rng.normal(0, 0.05, n),
                  yaw_rad=rng.uniform(-math.pi, math.pi, n))
    return Measurements(
        t_s=np.sort(rng.uniform(0, 100, n)),
        east_m=rng.uniform(*EAST, n),
        north_m=rng.uniform(*NORTH, n),
        gas=rng.normal(0.5, 1.0, n),  # includes negative values
        wind_east_mps=rng.normal(2, 0.3, n),
        wind_north_mps=rng.normal(-1, 0.3, n),
        **kw,
    )


def _read(path: Path, **kw) -> tuple[Measurements, LoadReport]:
    return read_measurements_csv(path, ORIGIN, EAST, NORTH, **kw)


def _write(tmp_path: Path, text: str, name: str = "m.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _rows(n: int, start: int = 0) -> list[str]:
    return [f"{i}.0,{i % 10}.5,{i % 7}.25,{0.1 * i},1.5,-0.5" for i in range(start, start + n)]


def _assert_same(a: Measurements, b: Measurements) -> None:
    for name in ("t_s", "east_m", "north_m", "gas", "wind_east_mps", "wind_north_mps",
                 "roll_rad", "pitch_rad", "yaw_rad"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# --- Measurements -------------------------------------------------------------------------


def test_round_trip(tmp_path: Path) -> None:
    m = _meas()
    p = tmp_path / "rt.csv"
    m.to_csv(p)
    assert p.read_text().splitlines()[0] == HEADER
    back, rep = _read(p)
    _assert_same(m, back)
    assert rep.rows_read == rep.rows_used == len(m) and rep.skipped == []
    assert rep.ignored_columns == []


def test_round_trip_with_attitude(tmp_path: Path) -> None:
    m = _meas(attitude=True)
    p = tmp_path / "rt.csv"
    m.to_csv(p)
    assert p.read_text().splitlines()[0] == HEADER + ",roll_rad,pitch_rad,yaw_rad"
    back, rep = _read(p)
    _assert_same(m, back)
    assert rep.wind_source == "wind+attitude"


def test_defaults_select_concat() -> None:
    m = Measurements(t_s=[0.0, 1.0, 2.0], east_m=[1, 2, 3], north_m=[4, 5, 6], gas=[0, 1, 2])
    assert len(m) == 3
    assert np.all(np.isnan(m.wind_east_mps)) and np.all(np.isnan(m.yaw_rad))
    assert m.east_m.dtype == np.float64
    s = m.select(np.array([True, False, True]))
    np.testing.assert_array_equal(s.t_s, [0.0, 2.0])
    np.testing.assert_array_equal(m.select([2, 0]).t_s, [0.0, 2.0])  # time order kept
    np.testing.assert_array_equal(m.select(1).east_m, [2.0])
    np.testing.assert_array_equal(m.select(slice(1, None)).gas, [1.0, 2.0])
    other = Measurements(t_s=[0.5, 1.5], east_m=[9, 9], north_m=[9, 9], gas=[7, 8])
    c = Measurements.concat([m, other])
    np.testing.assert_array_equal(c.t_s, [0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_array_equal(c.gas, [0, 7, 1, 8, 2])
    assert len(Measurements.concat([])) == 0
    with pytest.raises(ValueError):
        Measurements(t_s=[1.0, 0.0], east_m=[0, 0], north_m=[0, 0], gas=[0, 0])
    with pytest.raises(ValueError):
        Measurements(t_s=[1.0, 2.0], east_m=[0], north_m=[0, 0], gas=[0, 0])


# --- reader: accepted variants ------------------------------------------------------------


def test_latlon_input_matches_local(tmp_path: Path) -> None:
    m = _meas(30)
    lat, lon = ORIGIN.to_wgs84(m.east_m, m.north_m)
    lines = ["gas,lon,wind_north_mps,t_s,lat,wind_east_mps"]  # free column order
    for i in range(len(m)):
        g, wn, t, we = (float(a[i]) for a in (m.gas, m.wind_north_mps, m.t_s, m.wind_east_mps))
        lines.append(f"{g!r},{lon[i]:.10f},{wn!r},{t!r},{lat[i]:.10f},{we!r}")
    back, rep = _read(_write(tmp_path, "\n".join(lines) + "\n"))
    assert rep.position_columns == ("lat", "lon")
    np.testing.assert_allclose(back.east_m, m.east_m, atol=0.01)
    np.testing.assert_allclose(back.north_m, m.north_m, atol=0.01)
    np.testing.assert_array_equal(back.gas, m.gas)


def test_attitude_only_whitespace_comments_extra_columns(tmp_path: Path) -> None:
    text = (
        "# flight 3, sensor A\n"
        "\n"
        " T_S , east_m , north_m , gas , roll_rad , pitch_rad , yaw_rad , sensor_temp\n"
        " 0.0 , 1.0 , 2.0 , -0.3 , 0.01 , -0.02 , 1.5 , 20.1\n"
        "\n"
        "# pause\n"
        "1.0,1.5,2.5,0.7,0.02,-0.01,1.6,20.2\n"
        "1.0,2.0,3.0,0.8,0.02,-0.01,1.6,20.3\n"  # duplicate timestamp is fine
    )
    m, rep = _read(_write(tmp_path, text))
    assert len(m) == 3 and rep.rows_read == 3
    assert rep.ignored_columns == ["sensor_temp"]
    assert rep.wind_source == "attitude"
    np.testing.assert_array_equal(m.gas, [-0.3, 0.7, 0.8])  # negative gas allowed
    np.testing.assert_array_equal(m.yaw_rad, [1.5, 1.6, 1.6])
    assert np.all(np.isnan(m.wind_east_mps))
    assert "sensor_temp" in rep.summary()


def test_position_within_tolerance(tmp_path: Path) -> None:
    text = HEADER + "\n0,-50.9,80.9,1,0,0\n1,150.5,-20.5,1,0,0\n"
    m, _ = _read(_write(tmp_path, text))
    assert len(m) == 2


# --- reader: tolerated rows ---------------------------------------------------------------


def test_nan_rows_skipped_and_counted(tmp_path: Path) -> None:
    rows = _rows(40)
    rows[3] = "3.0,1.0,1.0,nan,1.5,-0.5"
    rows[10] = "10.0,1.0,1.0,,1.5,-0.5"
    rows[20] = "20.0,1.0,1.0,inf,1.5,-0.5"
    rows[30] = "30.0,1.0,1.0,0.3,NaN,-0.5"
    m, rep = _read(_write(tmp_path, HEADER + "\n" + "\n".join(rows) + "\n"))
    assert rep.rows_read == 40 and rep.rows_used == 36 and len(m) == 36
    assert [ln for ln, _ in rep.skipped] == [5, 12, 22, 32]  # header is line 1
    assert "gas" in rep.skipped[0][1] and "wind" in rep.skipped[3][1]
    assert np.all(np.isfinite(m.gas)) and np.all(np.isfinite(m.wind_east_mps))
    assert "4 skipped" in rep.summary()


def test_nan_wind_with_attitude_is_kept(tmp_path: Path) -> None:
    text = (HEADER + ",roll_rad,pitch_rad,yaw_rad\n"
            "0,1,1,1,nan,nan,0.01,0.02,0.3\n"
            "1,1,1,1,2.0,1.0,,,\n")
    m, rep = _read(_write(tmp_path, text))
    assert len(m) == 2 and rep.skipped == []
    assert math.isnan(m.wind_east_mps[0]) and m.roll_rad[0] == 0.01
    assert m.wind_east_mps[1] == 2.0 and math.isnan(m.roll_rad[1])


def test_too_many_nan_rows_is_error(tmp_path: Path) -> None:
    rows = _rows(20)
    for i in (2, 5, 8):  # 3/20 = 15% > 10%
        rows[i] = f"{i}.0,1.0,1.0,nan,1.5,-0.5"
    p = _write(tmp_path, HEADER + "\n" + "\n".join(rows) + "\n")
    with pytest.raises(InputError) as ei:
        _read(p)
    msg = str(ei.value)
    assert str(p) in msg and "3 of 20" in msg and "gas" in msg and "\n" not in msg
    m, rep = _read(p, max_skip_fraction=0.2)  # allowed when the limit is raised
    assert len(m) == 17 and len(rep.skipped) == 3


# --- reader: errors -----------------------------------------------------------------------


def _err(path: Path) -> InputError:
    with pytest.raises(InputError) as ei:
        _read(path)
    e = ei.value
    msg = str(e)
    assert msg.startswith(str(path)) and "\n" not in msg
    return e


def _check(e: InputError, path: Path, line: int | None, column: str | None) -> None:
    msg = str(e)
    assert e.path == str(path) and e.line == line and e.column == column
    if line is not None:
        assert f"{path}:{line}:" in msg
    if column is not None:
        assert f"column {column}" in msg


def test_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "nope.csv"
    e = _err(p)
    assert "not found" in str(e)


def test_directory_is_error(tmp_path: Path) -> None:
    e = _err(tmp_path)
    assert "directory" in str(e)


def test_unreadable_binary(tmp_path: Path) -> None:
    p = tmp_path / "bin.csv"
    p.write_bytes(b"\xff\xfe\x00\x81garbage")
    _err(p)


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n"])
def test_empty_file(tmp_path: Path, text: str) -> None:
    p = _write(tmp_path, text)
    e = _err(p)
    assert "empty" in str(e)


def test_header_only(tmp_path: Path) -> None:
    p = _write(tmp_path, "# comment\n" + HEADER + "\n")
    e = _err(p)
    _check(e, p, 2, None)
    assert "no data rows" in str(e)


@pytest.mark.parametrize(
    "header, missing, accepted",
    [
        ("east_m,north_m,gas,wind_east_mps,wind_north_mps", "t_s", "t_s"),
        ("t_s,east_m,north_m,wind_east_mps,wind_north_mps", "gas", "gas"),
        ("t_s,east_m,gas,wind_east_mps,wind_north_mps", "north_m", "lat,lon"),
        ("t_s,lat,gas,wind_east_mps,wind_north_mps", "lon", "east_m,north_m"),
        ("t_s,gas,wind_east_mps,wind_north_mps", "east_m", "lat,lon"),
        ("t_s,east_m,north_m,gas", "wind_east_mps", "roll_rad,pitch_rad,yaw_rad"),
        ("t_s,east_m,north_m,gas,wind_east_mps", "wind_north_mps", "roll_rad"),
        ("t_s,east_m,north_m,gas,roll_rad,pitch_rad", "yaw_rad", "wind_east_mps"),
    ],
)
def test_missing_column(tmp_path: Path, header: str, missing: str, accepted: str) -> None:
    p = _write(tmp_path, header + "\n" + ",".join(["1"] * len(header.split(","))) + "\n")
    e = _err(p)
    _check(e, p, 1, missing)
    assert "missing" in str(e) and accepted in str(e)


def test_duplicate_column(tmp_path: Path) -> None:
    p = _write(tmp_path, HEADER + ",gas\n" + "0,0,0,0,0,0,0\n")
    e = _err(p)
    _check(e, p, 1, "gas")


@pytest.mark.parametrize("column, bad", [("t_s", "abc"), ("east_m", "1,5x"),
                                         ("gas", "high"), ("wind_north_mps", "--1")])
def test_non_numeric_cell(tmp_path: Path, column: str, bad: str) -> None:
    cols = HEADER.split(",")
    rows = _rows(5)
    cells = rows[2].split(",")
    cells[cols.index(column)] = f'"{bad}"' if "," in bad else bad
    rows[2] = ",".join(cells)
    p = _write(tmp_path, HEADER + "\n" + "\n".join(rows) + "\n")
    e = _err(p)
    _check(e, p, 4, column)
    assert repr(bad) in str(e)


def test_wrong_cell_count(tmp_path: Path) -> None:
    p = _write(tmp_path, HEADER + "\n0,0,0,0,0,0\n1,0,0,0,0\n")
    e = _err(p)
    _check(e, p, 3, None)
    assert "5 cells" in str(e)


def test_time_backwards(tmp_path: Path) -> None:
    rows = _rows(6)
    rows[4] = "2.5,1.0,1.0,0.1,1.5,-0.5"  # after t=3.0 on line 5
    p = _write(tmp_path, HEADER + "\n" + "\n".join(rows) + "\n")
    e = _err(p)
    _check(e, p, 6, "t_s")
    assert "backwards" in str(e) and "2.5" in str(e) and "3.0" in str(e) and "line 5" in str(e)


@pytest.mark.parametrize(
    "row, column, bounds",
    [
        ("2,151.5,0,1,0,0", "east_m", "[-50, 150]"),
        ("2,-52,0,1,0,0", "east_m", "[-50, 150]"),
        ("2,0,81.2,1,0,0", "north_m", "[-20, 80]"),
        ("2,0,-25,1,0,0", "north_m", "[-20, 80]"),
    ],
)
def test_position_outside_site(tmp_path: Path, row: str, column: str, bounds: str) -> None:
    p = _write(tmp_path, HEADER + "\n0,0,0,1,0,0\n1,0,0,1,0,0\n" + row + "\n")
    e = _err(p)
    _check(e, p, 4, column)
    assert "outside the site" in str(e) and bounds in str(e)


def test_latlon_outside_site(tmp_path: Path) -> None:
    lat, lon = ORIGIN.to_wgs84(500.0, 0.0)
    p = _write(tmp_path, f"t_s,lat,lon,gas,wind_east_mps,wind_north_mps\n0,{lat},{lon},1,0,0\n")
    e = _err(p)
    _check(e, p, 2, "lon")
    assert "500" in str(e)


@pytest.mark.parametrize("row, column", [("nan,0,0,1,0,0", "t_s"), ("1,inf,0,1,0,0", "east_m"),
                                         ("1,0,-inf,1,0,0", "north_m"), ("1,0,,1,0,0", "north_m"),
                                         (",0,0,1,0,0", "t_s")])
def test_non_finite_time_or_position(tmp_path: Path, row: str, column: str) -> None:
    p = _write(tmp_path, HEADER + "\n0,0,0,1,0,0\n" + row + "\n")
    e = _err(p)
    _check(e, p, 3, column)


def test_error_is_value_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        _read(tmp_path / "missing.csv")
