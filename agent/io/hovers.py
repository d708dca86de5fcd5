"""The hovers CSV of `agent calibrate-wind --hovers`: one row per hover in known wind.

Columns (header names, any order, more allowed): roll_rad, pitch_rad, yaw_rad (the hover's
mean attitude, rad) and wind_east_mps, wind_north_mps (the known wind, air moving toward,
m/s).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from agent.io.measurements import InputError, delimiter_problem

HOVER_COLUMNS = ("roll_rad", "pitch_rad", "yaw_rad", "wind_east_mps", "wind_north_mps")


def read_hovers_csv(path: Path) -> dict[str, np.ndarray]:
    """The hovers CSV (one row per hover: mean attitude, rad; known wind, m/s toward) as
    columns; InputError naming the line/column and the fix. A UTF-8 BOM, blank lines and
    `#` comments are accepted, as in the measurement CSV."""
    if not path.is_file():
        raise InputError(path, "file not found; give a CSV with one row per hover "
                         f"({','.join(HOVER_COLUMNS)})")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(path, f"not a UTF-8 text file ({exc.reason}); expected a CSV") from None
    rows = [(i + 1, ln) for i, ln in enumerate(text.splitlines())
            if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise InputError(path, f"file is empty; expected a header line {','.join(HOVER_COLUMNS)} "
                         "and one row per hover")
    hline, htext = rows[0]
    header = [h.strip().lower() for h in next(csv.reader([htext]))]
    problem = delimiter_problem(header, htext)
    if problem:
        raise InputError(path, problem, line=hline)
    missing = [c for c in HOVER_COLUMNS if c not in header]
    if missing:
        raise InputError(path, f"missing column(s) {', '.join(missing)}; need "
                         f"{','.join(HOVER_COLUMNS)} (one row per hover: mean attitude, known "
                         f"wind); header is: {','.join(header)}", line=hline)
    if len(rows) < 2:
        raise InputError(path, "no data rows after the header; give one row per hover (calm "
                         "hovers fix the attitude bias, windy ones the law)")
    cols: dict[str, list[float]] = {c: [] for c in HOVER_COLUMNS}
    for line, ln in rows[1:]:
        cells = next(csv.reader([ln]))
        if len(cells) != len(header):
            raise InputError(path, f"{len(cells)} cells, the header has {len(header)}; every "
                             "row needs one cell per column", line=line)
        for c in HOVER_COLUMNS:
            cell = cells[header.index(c)].strip()
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise InputError(path, f"got {cell!r}; every cell must be a finite number",
                                 line=line, column=c)
            cols[c].append(v)
    return {c: np.asarray(v) for c, v in cols.items()}
