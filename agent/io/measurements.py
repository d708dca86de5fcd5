"""The measurement table (gas readings with position, wind and attitude) and its CSV reader.

CSV format
----------
One header line, then one row per gas reading. Column order is free, whitespace around
cells is tolerated, blank lines and lines starting with ``#`` are skipped. Header names
are case-insensitive.

Canonical header::

    t_s,east_m,north_m,gas,wind_east_mps,wind_north_mps

* ``t_s`` -- time of the reading, s (vehicle clock); must be non-decreasing down the file
  (equal timestamps are allowed).
* ``east_m,north_m`` -- position in the local frame, m east/north of the site origin.
  Alternatively ``lat,lon`` (WGS84 degrees), converted with ``Origin.to_local``. If both
  pairs are present, ``east_m,north_m`` is used and ``lat,lon`` are ignored.
* ``gas`` -- the raw sensor reading, sensor units (negative values are allowed).
* ``wind_east_mps,wind_north_mps`` -- the wind vector the air moves *toward*, m/s.
  Alternatively (or as well) ``roll_rad,pitch_rad,yaw_rad`` -- vehicle attitude, rad, from
  which another module estimates the wind.

Any other column is ignored and listed in ``LoadReport.ignored_columns``.

Hard errors raise :class:`InputError` (one line, ``FILE:LINE: column COL: problem; fix``):
missing/unreadable/empty file, missing required column, a non-numeric cell, a wrong number
of cells, empty/non-finite time or position, time going backwards, a position outside the
site (1 m tolerance, plus ``margin_m``: the fence margin the agent may read in). Tolerable
problems skip the row and record it in ``LoadReport.skipped``: a NaN/inf/empty gas cell,
or no usable wind source (NaN/empty wind cell and no finite attitude). If more than
``max_skip_fraction`` of the rows are skipped, that is an :class:`InputError` too.
"""

from __future__ import annotations

import csv
import math
import os
from array import array
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from agent.io.geo import Origin

CANONICAL_COLUMNS = ("t_s", "east_m", "north_m", "gas", "wind_east_mps", "wind_north_mps")
ATTITUDE_COLUMNS = ("roll_rad", "pitch_rad", "yaw_rad")
WIND_COLUMNS = ("wind_east_mps", "wind_north_mps")
LOCAL_COLUMNS = ("east_m", "north_m")
LATLON_COLUMNS = ("lat", "lon")
SITE_TOLERANCE_M = 1.0

_FIELD_NAMES = (
    "t_s", "east_m", "north_m", "gas", "wind_east_mps", "wind_north_mps",
    "roll_rad", "pitch_rad", "yaw_rad",
)


class InputError(ValueError):
    """Bad input. str() is one line: 'FILE:LINE: column COL: what is wrong; how to fix'."""

    def __init__(self, path: str | os.PathLike, message: str, *, line: int | None = None,
                 column: str | None = None) -> None:
        self.path = str(path)
        self.line = line
        self.column = column
        self.message = " ".join(str(message).split())  # force a single line
        prefix = self.path
        if line is not None:
            prefix += f":{line}"
        if column is not None:
            prefix += f": column {column}"
        super().__init__(f"{prefix}: {self.message}")


def _as_1d(x, n: int | None = None) -> np.ndarray:
    if x is None:
        return np.full(0 if n is None else n, np.nan)
    return np.atleast_1d(np.array(x, dtype=float))


@dataclass(frozen=True, eq=False)  # arrays: no element-wise __eq__/__hash__
class Measurements:
    """k gas readings, sorted by time (non-decreasing ``t_s``).

    Positions are in the local frame, metres east/north of the site origin.
    ``t_s``: s (vehicle clock). ``gas``: raw sensor units.
    ``wind_east_mps/wind_north_mps``: the wind vector (air moves TOWARD), m/s, per reading,
    NaN where the reading had none. ``roll_rad/pitch_rad/yaw_rad``: attitude, rad, NaN when
    absent. Wind and attitude arrays may be omitted (``None``) and are then all-NaN.
    All arrays are float64, 1-D, the same length.
    """

    t_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    gas: np.ndarray
    wind_east_mps: np.ndarray = None  # type: ignore[assignment]
    wind_north_mps: np.ndarray = None  # type: ignore[assignment]
    roll_rad: np.ndarray = None  # type: ignore[assignment]
    pitch_rad: np.ndarray = None  # type: ignore[assignment]
    yaw_rad: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        t = _as_1d(self.t_s)
        n = t.shape[0]
        for name in _FIELD_NAMES:
            arr = _as_1d(getattr(self, name), n)
            if arr.ndim != 1 or arr.shape[0] != n:
                raise ValueError(f"Measurements.{name} has shape {arr.shape}, expected ({n},)")
            object.__setattr__(self, name, arr)
        if n and not np.all(np.isfinite(self.t_s)):
            raise ValueError("Measurements.t_s must be finite")
        if n > 1 and np.any(np.diff(self.t_s) < 0):
            raise ValueError("Measurements.t_s must be non-decreasing (sorted by time)")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @classmethod
    def empty(cls) -> Measurements:
        """A table with no readings."""
        return cls(t_s=np.zeros(0), east_m=np.zeros(0), north_m=np.zeros(0), gas=np.zeros(0))

    @property
    def has_wind(self) -> np.ndarray:
        """Boolean mask: the reading has a finite wind vector."""
        return np.isfinite(self.wind_east_mps) & np.isfinite(self.wind_north_mps)

    @property
    def has_attitude(self) -> np.ndarray:
        """Boolean mask: the reading has finite roll, pitch and yaw."""
        return np.isfinite(self.roll_rad) & np.isfinite(self.pitch_rad) & np.isfinite(self.yaw_rad)

    def select(self, mask_or_index) -> Measurements:
        """Subset by boolean mask, integer index(es) or slice. Rows stay in time order."""
        idx = np.atleast_1d(np.arange(len(self))[mask_or_index])
        idx = np.sort(idx, kind="stable")
        return Measurements(**{name: getattr(self, name)[idx] for name in _FIELD_NAMES})

    @classmethod
    def concat(cls, parts: Iterable[Measurements]) -> Measurements:
        """Concatenate tables and stably re-sort by time."""
        parts = list(parts)
        if not parts:
            return cls.empty()
        cols = {name: np.concatenate([getattr(p, name) for p in parts]) for name in _FIELD_NAMES}
        order = np.argsort(cols["t_s"], kind="stable")
        return cls(**{name: arr[order] for name, arr in cols.items()})

    def to_csv(self, path: str | os.PathLike) -> None:
        """Write the canonical CSV (plus attitude columns if any attitude is present).

        Values are written with full precision (``repr``); NaN as ``nan``.
        """
        columns = list(CANONICAL_COLUMNS)
        if np.any(np.isfinite(self.roll_rad) | np.isfinite(self.pitch_rad)
                  | np.isfinite(self.yaw_rad)):
            columns += list(ATTITUDE_COLUMNS)
        arrays = [getattr(self, c) for c in columns]
        with open(path, "w", newline="", encoding="utf-8") as fh:
            fh.write(",".join(columns) + "\n")
            for i in range(len(self)):
                fh.write(",".join(repr(float(a[i])) for a in arrays) + "\n")


@dataclass(frozen=True)
class LoadReport:
    """What read_measurements_csv did: data rows read, rows used, skipped (line, reason)."""

    rows_read: int
    rows_used: int
    skipped: list[tuple[int, str]]
    ignored_columns: list[str] = field(default_factory=list)
    position_columns: tuple[str, str] = LOCAL_COLUMNS
    wind_source: str = "wind"  # "wind", "attitude" or "wind+attitude"

    def summary(self) -> str:
        """One human-readable line."""
        s = f"{self.rows_used}/{self.rows_read} rows used"
        if self.skipped:
            reasons = Counter(r for _, r in self.skipped)
            s += f", {len(self.skipped)} skipped (" + "; ".join(
                f"{n}x {r}" for r, n in reasons.most_common()) + ")"
        if self.ignored_columns:
            s += f", ignored columns: {', '.join(self.ignored_columns)}"
        return s


def delimiter_problem(header: list[str], header_text: str) -> str | None:
    """Why a header that parsed as one cell is not comma-separated (semicolon, tab), or None:
    the real cause, instead of 'column t_s missing' quoting a header that has it."""
    if len(header) != 1:
        return None
    for sep, name in ((";", "semicolons"), ("\t", "tabs"), ("|", "bars")):
        if sep in header_text:
            return (f"the columns are separated by {name}, not commas; save the file as "
                    "comma-separated CSV (in a spreadsheet: CSV UTF-8, comma delimited)")
    return None


def _reason_key(reason: str) -> str:
    return reason.split(":", 1)[0]


def read_measurements_csv(
    path: str | os.PathLike,
    origin: Origin,
    east_range: tuple[float, float],
    north_range: tuple[float, float],
    max_skip_fraction: float = 0.1,
    margin_m: float = 0.0,
) -> tuple[Measurements, LoadReport]:
    """Read a measurement CSV (format in the module docstring).

    ``east_range``/``north_range``: the site bounds, m (local frame); positions may exceed
    them by at most ``margin_m`` + 1 m (the agent may read in the fence margin around the
    site: pass fence.margin_m for its flights). Raises InputError on bad input.
    """
    p = str(path)

    def fail_open(e: OSError | UnicodeDecodeError) -> InputError:
        if isinstance(e, FileNotFoundError):
            return InputError(p, "file not found; give the path of a measurement CSV")
        if isinstance(e, IsADirectoryError):
            return InputError(p, "is a directory, not a file; give a measurement CSV")
        if isinstance(e, UnicodeDecodeError):
            return InputError(p, f"not a UTF-8 text file ({e.reason}); expected a CSV")
        return InputError(p, f"cannot read file ({e.strerror or e}); check permissions")

    def content_lines():
        """(line number, text) of the content lines (blanks and comments skipped), streamed:
        a million-row file is never held as a list of lines."""
        with open(path, encoding="utf-8-sig", newline="") as fh:
            for i, s in enumerate(fh):
                s = s.rstrip("\r\n")
                if s.strip() and not s.lstrip().startswith("#"):
                    yield i + 1, s

    lines = content_lines()
    try:
        content_head = next(lines, None)
    except (OSError, UnicodeDecodeError) as e:
        raise fail_open(e) from None
    if content_head is None:
        raise InputError(p, "file is empty; expected a header line "
                         f"'{','.join(CANONICAL_COLUMNS)}' and data rows")

    header_line, header_text = content_head
    header = [h.strip().lower() for h in next(csv.reader([header_text]))]
    problem = delimiter_problem(header, header_text)
    if problem:
        raise InputError(p, problem, line=header_line)
    col_index: dict[str, int] = {}
    for j, name in enumerate(header):
        if not name:
            raise InputError(p, f"empty column name at position {j + 1} of the header; "
                             "every column needs a name", line=header_line)
        if name in col_index:
            raise InputError(p, "duplicate column in the header; each column may appear once",
                             line=header_line, column=name)
        col_index[name] = j

    def missing(cols: tuple[str, ...], what: str, accepted: str) -> InputError:
        absent = [c for c in cols if c not in col_index]
        return InputError(
            p, f"required {what} column(s) missing: {', '.join(absent)}; accepted: {accepted}; "
            f"header is: {','.join(header)}", line=header_line, column=absent[0])

    if "t_s" not in col_index:
        raise missing(("t_s",), "time", "t_s (s)")
    if "gas" not in col_index:
        raise missing(("gas",), "gas", "gas (raw sensor units)")
    if all(c in col_index for c in LOCAL_COLUMNS):
        pos_cols = LOCAL_COLUMNS
    elif all(c in col_index for c in LATLON_COLUMNS):
        pos_cols = LATLON_COLUMNS
    else:
        partial_latlon = any(c in col_index for c in LATLON_COLUMNS)
        partial_local = any(c in col_index for c in LOCAL_COLUMNS)
        pair = LATLON_COLUMNS if partial_latlon and not partial_local else LOCAL_COLUMNS
        raise missing(pair, "position", "east_m,north_m (local m) or lat,lon (WGS84 deg)")
    has_wind_cols = all(c in col_index for c in WIND_COLUMNS)
    has_att_cols = all(c in col_index for c in ATTITUDE_COLUMNS)
    if not has_wind_cols and not has_att_cols:
        partial_att = any(c in col_index for c in ATTITUDE_COLUMNS)
        partial_wind = any(c in col_index for c in WIND_COLUMNS)
        pair = ATTITUDE_COLUMNS if partial_att and not partial_wind else WIND_COLUMNS
        raise missing(pair, "wind", "wind_east_mps,wind_north_mps (m/s, toward) and/or "
                      "roll_rad,pitch_rad,yaw_rad (rad)")
    used = {"t_s", "gas", *pos_cols}
    if has_wind_cols:
        used.update(WIND_COLUMNS)
    if has_att_cols:
        used.update(ATTITUDE_COLUMNS)
    ignored = [h for h in header if h not in used]

    try:
        first_row = next(lines, None)
    except (OSError, UnicodeDecodeError) as e:
        raise fail_open(e) from None
    if first_row is None:
        raise InputError(p, "header only, no data rows; add one row per gas reading",
                         line=header_line)
    lines.close()

    n_cols = len(header)
    fast = _read_clean(path, header_line, col_index, n_cols, pos_cols, has_wind_cols,
                       has_att_cols, origin, east_range, north_range, margin_m)
    if fast is not None:
        meas, rows_read = fast
        wind_source = "+".join(s for s, ok in (("wind", has_wind_cols),
                                               ("attitude", has_att_cols)) if ok)
        return meas, LoadReport(rows_read=rows_read, rows_used=rows_read, skipped=[],
                                ignored_columns=ignored, position_columns=pos_cols,
                                wind_source=wind_source)

    def data_rows():
        it = content_lines()
        try:
            next(it)  # the header
            yield from it
        except (OSError, UnicodeDecodeError) as e:
            raise fail_open(e) from None

    rows = data_rows()
    out: dict[str, array] = {name: array("d") for name in _FIELD_NAMES}
    rows_read = 0
    skipped: list[tuple[int, str]] = []
    prev_t: float | None = None
    prev_line = 0
    e_lo, e_hi = float(min(east_range)), float(max(east_range))
    n_lo, n_hi = float(min(north_range)), float(max(north_range))
    tol = SITE_TOLERANCE_M + max(0.0, float(margin_m))
    bound = f"{tol:g} m tolerance" if not margin_m else f"{margin_m:g} m fence margin + 1 m"

    for line_no, text in rows:
        rows_read += 1
        cells = [c.strip() for c in next(csv.reader([text]))]
        if len(cells) != n_cols:
            raise InputError(p, f"row has {len(cells)} cells, the header has {n_cols} "
                             f"({','.join(header)}); fix the row", line=line_no)

        def num(col: str, *, required: bool, _cells=cells, _line=line_no) -> float:
            text_ = _cells[col_index[col]]
            if text_ == "":
                if required:
                    raise InputError(p, "empty cell; a finite number is required",
                                     line=_line, column=col)
                return math.nan
            try:
                v = float(text_)
            except ValueError:
                raise InputError(p, f"not a number: {text_!r}; expected a decimal number",
                                 line=_line, column=col) from None
            if required and not math.isfinite(v):
                raise InputError(p, f"non-finite value {text_!r}; a finite number is required",
                                 line=_line, column=col)
            return v

        # Parse every used cell first, so non-numeric text is always an error.
        t = num("t_s", required=True)
        a = num(pos_cols[0], required=True)
        b = num(pos_cols[1], required=True)
        gas_text = cells[col_index["gas"]]
        gas = num("gas", required=False)
        we = num("wind_east_mps", required=False) if has_wind_cols else math.nan
        wn = num("wind_north_mps", required=False) if has_wind_cols else math.nan
        att = ([num(c, required=False) for c in ATTITUDE_COLUMNS] if has_att_cols
               else [math.nan] * 3)

        if prev_t is not None and t < prev_t:
            raise InputError(p, f"time goes backwards: t_s={t} after t_s={prev_t} "
                             f"(line {prev_line}); rows must be sorted by t_s (non-decreasing)",
                             line=line_no, column="t_s")
        prev_t, prev_line = t, line_no

        if pos_cols == LATLON_COLUMNS:
            if not (-90.0 <= a <= 90.0):
                raise InputError(p, f"latitude {a:g} deg out of range; must be in [-90, 90]",
                                 line=line_no, column="lat")
            east, north = origin.to_local(a, b)
            e_col, n_col = "lon", "lat"
        else:
            east, north = a, b
            e_col, n_col = "east_m", "north_m"
        if not (e_lo - tol <= east <= e_hi + tol):
            raise InputError(p, f"position east={east:.2f} m is outside the site: east "
                             f"must lie in [{e_lo - tol:g}, {e_hi + tol:g}] m (the site's "
                             f"[{e_lo:g}, {e_hi:g}] m + {bound}); check the "
                             "position columns and the site origin/extent", line=line_no,
                             column=e_col)
        if not (n_lo - tol <= north <= n_hi + tol):
            raise InputError(p, f"position north={north:.2f} m is outside the site: north "
                             f"must lie in [{n_lo - tol:g}, {n_hi + tol:g}] m (the site's "
                             f"[{n_lo:g}, {n_hi:g}] m + {bound}); check the "
                             "position columns and the site origin/extent", line=line_no,
                             column=n_col)

        if not math.isfinite(gas):
            skipped.append((line_no, f"gas missing or non-finite: {gas_text or 'empty'!r}"))
            continue
        wind_ok = math.isfinite(we) and math.isfinite(wn)
        att_ok = all(math.isfinite(x) for x in att)
        if not wind_ok:
            we = wn = math.nan
        if not att_ok:
            att = [math.nan] * 3
        if not wind_ok and not att_ok:
            skipped.append((line_no, "no wind: wind cell missing or non-finite"
                            + (" and attitude incomplete" if has_att_cols else "")))
            continue
        for name, v in zip(_FIELD_NAMES, (t, east, north, gas, we, wn, *att), strict=True):
            out[name].append(float(v))

    n_skip = len(skipped)
    if n_skip and (n_skip > max_skip_fraction * rows_read or n_skip == rows_read):
        reasons = Counter(_reason_key(r) for _, r in skipped)
        why = "; ".join(f"{n}x {r}" for r, n in reasons.most_common())
        lines = ", ".join(str(ln) for ln, _ in skipped[:5]) + (", ..." if n_skip > 5 else "")
        raise InputError(
            p, f"{n_skip} of {rows_read} data rows skipped ({why}; lines {lines}), more than "
            f"the allowed {max_skip_fraction:.0%}; fix those gas/wind cells (a number in each) "
            "or delete those rows")

    meas = Measurements(**{name: np.frombuffer(v, dtype=float) if len(v) else np.zeros(0)
                           for name, v in out.items()})
    wind_source = "+".join(s for s, ok in (("wind", has_wind_cols), ("attitude", has_att_cols))
                           if ok)
    report = LoadReport(rows_read=rows_read, rows_used=len(meas), skipped=skipped,
                        ignored_columns=ignored, position_columns=pos_cols,
                        wind_source=wind_source)
    return meas, report


def _read_clean(path, header_line: int, col_index: dict[str, int], n_cols: int,
                pos_cols: tuple[str, str], has_wind: bool, has_att: bool, origin: Origin,
                east_range, north_range, margin_m: float) -> tuple[Measurements, int] | None:
    """The fast path of `read_measurements_csv`: the whole table parsed by numpy and checked
    column-wise. Returns (measurements, rows) only for a file the row-by-row reader would
    accept with no row skipped (every cell a number, times sorted, finite positions inside
    the site, every gas and wind usable); None otherwise, and the row-by-row reader then
    names the first problem."""
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an empty file part etc.: let the slow path say
            a = np.loadtxt(path, delimiter=",", skiprows=header_line, comments=None,
                           dtype=float, ndmin=2, encoding="utf-8-sig")
    except (ValueError, OSError, UnicodeDecodeError, Warning):
        return None
    if a.ndim != 2 or a.shape[1] != n_cols or a.shape[0] == 0:
        return None

    def col(name: str) -> np.ndarray:
        return np.ascontiguousarray(a[:, col_index[name]])

    t, pa, pb, gas = col("t_s"), col(pos_cols[0]), col(pos_cols[1]), col("gas")
    if not (np.isfinite(t).all() and np.isfinite(pa).all() and np.isfinite(pb).all()
            and np.isfinite(gas).all()) or np.any(np.diff(t) < 0):
        return None
    if pos_cols == LATLON_COLUMNS:
        if np.any(np.abs(pa) > 90.0):
            return None
        east, north = origin.to_local(pa, pb)
    else:
        east, north = pa, pb
    tol = SITE_TOLERANCE_M + max(0.0, float(margin_m))
    e_lo, e_hi = float(min(east_range)), float(max(east_range))
    n_lo, n_hi = float(min(north_range)), float(max(north_range))
    if not (np.all((e_lo - tol <= east) & (east <= e_hi + tol))
            and np.all((n_lo - tol <= north) & (north <= n_hi + tol))):
        return None
    nan = np.full(len(t), np.nan)
    we, wn = (col("wind_east_mps"), col("wind_north_mps")) if has_wind else (nan, nan)
    att = [col(c) for c in ATTITUDE_COLUMNS] if has_att else [nan, nan, nan]
    wind_ok = np.isfinite(we) & np.isfinite(wn)
    att_ok = np.isfinite(att[0]) & np.isfinite(att[1]) & np.isfinite(att[2])
    if not np.all(wind_ok | att_ok):
        return None  # rows to skip: the row-by-row reader lists them
    we, wn = np.where(wind_ok, we, np.nan), np.where(wind_ok, wn, np.nan)
    att = [np.where(att_ok, x, np.nan) for x in att]
    meas = Measurements(t_s=t, east_m=np.asarray(east, float), north_m=np.asarray(north, float),
                        gas=gas, wind_east_mps=we, wind_north_mps=wn, roll_rad=att[0],
                        pitch_rad=att[1], yaw_rad=att[2])
    return meas, len(t)


__all__ = [
    "InputError",
    "LoadReport",
    "Measurements",
    "read_measurements_csv",
    "CANONICAL_COLUMNS",
    "ATTITUDE_COLUMNS",
]
