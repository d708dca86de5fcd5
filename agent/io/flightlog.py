"""Crash-safe flight log: append-only JSON Lines, one record per line.

Every record is a JSON object ``{"type": str, "t_s": float | null, "wall": float, ...}``:
``t_s`` is the vehicle clock, s (null when not tied to a vehicle message); ``wall`` is the
unix time, s, at which the record was appended. Each ``append`` writes one complete line
with a single ``write`` call, then flushes and ``os.fsync``s (unless ``fsync=False``), so a
``kill -9`` or power loss loses at most the record being written (a torn last line).
NumPy scalars/arrays are converted to float/int/list; NaN and +/-inf are written as null.

Record types written by the agent (units in the field names; null = unknown):

``reading``  one gas reading: ``t_s, east_m, north_m, alt_m, gas`` (raw sensor units),
             ``wind_east_mps, wind_north_mps`` (the wind estimate attributed to this reading,
             air moving toward, m/s; may be null), ``roll_rad, pitch_rad, yaw_rad`` (may be
             null). Local east/north metres about the site origin.
``gas``      every gas reading received, as it came (hover or transit, valid or not):
             ``t_s, name, value`` (raw sensor units, null if not a number), ``source``
             (its sender: ``"SYSID/COMPID"`` or ``"serial:/dev/..."``).
``wind``     a wind estimate: ``t_s, east_mps, north_mps`` (toward), ``source``
             (``"attitude"`` | ``"autopilot"``), ``n_samples``.
``posterior`` after an estimator update: ``t_s, iteration, map_east_m, map_north_m,
             area50_m2, area95_m2`` (credible-region areas), ``release_rate``.
``command``  a command sent to the vehicle: ``t_s, kind`` plus target fields
             (e.g. ``east_m, north_m, alt_m``).
``path``     where the vehicle flew on one leg (written with sensor.response set):
             ``t_s`` (the leg's end), ``samples_t_s, east_m, north_m`` (lists: vehicle
             clock s, local m), for the model of the sensor's lag.
``event``    something notable: ``t_s, kind, message``.
``statustext`` a line for the ground station (STATUSTEXT): ``text`` (<= 49 characters),
             ``severity`` (MAV_SEVERITY), ``queued`` (false: the link could not take it).
``config``   the site configuration dict (``config`` field).
``result``   the final result dict (``result`` field).

Resuming an existing log is safe: if it ends in a torn line, a newline is written first so
the next record starts on a line of its own (the torn line is then counted as corrupt).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agent.io.config import Config, config_from_dict
from agent.io.measurements import Measurements

if TYPE_CHECKING:
    from agent.science.sensor_response import FlightPath

RESERVED_FIELDS = ("type", "t_s", "wall")


def to_jsonable(value: Any) -> Any:
    """Convert a value to plain JSON types: numpy -> python, NaN/inf -> None, tuples -> lists."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [to_jsonable(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_jsonable(dataclasses.asdict(value))
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if hasattr(value, "item"):  # other numpy-like scalars
        return to_jsonable(value.item())
    raise TypeError(f"cannot serialise {type(value).__name__} to JSON")


class FlightLog:
    """Append-only JSON Lines log: one record per line, each
    ``{"type": str, "t_s": float | None (vehicle clock, s), "wall": float (unix time, s),
    ...fields}``. Every append writes one complete line, flushes and ``os.fsync()``s, so a
    kill -9 loses at most the record being written. Thread-safe; usable as a context manager.
    """

    def __init__(self, path: str | os.PathLike, *, fsync: bool = True) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self._lock = threading.Lock()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        existed = self.path.exists()
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            size = os.fstat(self._fd).st_size
            if size:
                with open(self.path, "rb") as fh:
                    fh.seek(size - 1)
                    if fh.read(1) != b"\n":
                        self._write(b"\n")  # terminate a torn line left by a crash
            if not existed and fsync:
                self._fsync_dir()
        except BaseException:
            os.close(self._fd)
            self._fd = None
            raise

    def _fsync_dir(self) -> None:
        try:
            dfd = os.open(self.path.parent, os.O_RDONLY)
        except OSError:
            return
        try:
            os.fsync(dfd)
        except OSError:
            pass
        finally:
            os.close(dfd)

    def _write(self, data: bytes, sync: bool = True) -> None:
        assert self._fd is not None
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        if self.fsync and sync:
            os.fsync(self._fd)

    def append(self, type: str, t_s: float | None = None, *, sync: bool = True,
               **fields: Any) -> None:
        """Append one record (``type``, vehicle time ``t_s`` in s or None, extra fields).
        ``sync=False``: written (it survives a killed process) but not fsynced on its own;
        the next synced record makes it durable too (for high-rate records)."""
        bad = [k for k in fields if k in RESERVED_FIELDS]
        if bad:
            raise ValueError(f"field name(s) reserved by the log: {', '.join(bad)}")
        record = {"type": str(type), "t_s": to_jsonable(t_s), "wall": time.time()}
        record.update({k: to_jsonable(v) for k, v in fields.items()})
        line = json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n"
        data = line.encode("utf-8")
        with self._lock:
            if self._fd is None:
                raise ValueError(f"flight log {self.path} is closed")
            self._write(data, sync)

    @property
    def closed(self) -> bool:
        return self._fd is None

    def close(self) -> None:
        """Close the file (idempotent)."""
        with self._lock:
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        fd = getattr(self, "_fd", None)
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass


class LogTail:
    """The complete records appended to a JSON Lines file (a flight log being written) since
    the last `read()`; `from_end`: what the file holds already is not news."""

    def __init__(self, path: str | Path, from_end: bool = False) -> None:
        self.path = Path(path)
        self.offset = 0
        if from_end:
            try:
                self.offset = self.path.stat().st_size
            except OSError:
                self.offset = 0

    def read(self) -> list[dict]:
        try:
            size = self.path.stat().st_size
            if size <= self.offset:
                return []
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                data = fh.read(size - self.offset)
        except OSError:
            return []
        end = data.rfind(b"\n") + 1  # a line still being written waits for the next call
        self.offset += end
        out = []
        for raw in data[:end].splitlines():
            try:
                rec = json.loads(raw)
            except ValueError:
                continue
            if isinstance(rec, dict) and isinstance(rec.get("type"), str):
                out.append(rec)
        return out


def read_flightlog(path: str | os.PathLike) -> tuple[list[dict], int]:
    """Read a flight log -> (records in file order, number of torn/corrupt lines skipped).

    A torn last line (normal after a crash) and corrupt lines in the middle are skipped and
    counted; blank lines are ignored. A line is a valid record if it is a JSON object with a
    string ``type``. Raises OSError if the file cannot be read.
    """
    data = Path(path).read_bytes()
    records: list[dict] = []
    bad = 0
    for raw in data.split(b"\n"):
        if not raw.strip():
            continue
        try:
            rec = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            bad += 1
            continue
        if not isinstance(rec, dict) or not isinstance(rec.get("type"), str):
            bad += 1
            continue
        records.append(rec)
    return records, bad


def _num(value: Any) -> float:
    if value is None:
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


_READING_FIELDS = ("t_s", "east_m", "north_m", "gas", "wind_east_mps", "wind_north_mps",
                   "roll_rad", "pitch_rad", "yaw_rad")


def measurements_from_log(records: Iterable[Mapping]) -> Measurements:
    """Build Measurements from the ``"reading"`` records (local east/north m).

    Readings with a null/non-finite t_s, east_m, north_m or gas are dropped; null wind and
    attitude become NaN. The result is stably sorted by t_s.
    """
    cols: dict[str, list[float]] = {k: [] for k in _READING_FIELDS}
    for rec in records:
        if rec.get("type") != "reading":
            continue
        vals = [_num(rec.get(k)) for k in _READING_FIELDS]
        if not all(math.isfinite(v) for v in vals[:4]):
            continue
        for k, v in zip(_READING_FIELDS, vals, strict=True):
            cols[k].append(v)
    arrays = {k: np.asarray(v, dtype=float) for k, v in cols.items()}
    order = np.argsort(arrays["t_s"], kind="stable")
    return Measurements(**{k: a[order] for k, a in arrays.items()})


def path_from_log(records: Iterable[Mapping]) -> list[tuple[float, float, float]]:
    """The ``"path"`` records' samples [(t_s, east_m, north_m)] (vehicle clock s, local m),
    time-sorted; samples with a null or non-finite value dropped."""
    out = []
    for rec in records:
        if rec.get("type") != "path":
            continue
        cols = [rec.get(k) or [] for k in ("samples_t_s", "east_m", "north_m")]
        for t, e, n in zip(*cols, strict=False):
            v = (_num(t), _num(e), _num(n))
            if all(math.isfinite(x) for x in v):
                out.append(v)
    out.sort(key=lambda x: x[0])
    return out


def logged_config(records: Iterable[Mapping]) -> dict | None:
    """The site config a flight log recorded (its first ``"config"`` record's mapping), or
    None if it holds none."""
    for rec in records:
        if rec.get("type") == "config" and isinstance(rec.get("config"), dict):
            return rec["config"]
    return None


def config_from_log(records: Iterable[Mapping]) -> Config | None:
    """The validated Config a flight log recorded, or None (ConfigError if it is invalid)."""
    data = logged_config(records)
    return None if data is None else config_from_dict(data)


def flight_path_from_log(records: Iterable[Mapping]) -> FlightPath | None:
    """The legs a flight log holds (``"path"`` records, written with sensor.response set) as
    a FlightPath (vehicle clock s, local east/north m), or None if there are none."""
    from agent.science.sensor_response import FlightPath

    p = np.asarray(path_from_log(records), float).reshape(-1, 3)
    return FlightPath(p[:, 0], p[:, 1], p[:, 2]) if len(p) else None


def mission_ended(log_path: Path) -> str | None:
    """How the mission in `log_path` ended ("end reason X"), or None if it did not (or
    there is no log)."""
    if not log_path.exists():
        return None
    records, _ = read_flightlog(log_path)
    ends = [r for r in records if r.get("type") == "result"
            or (r.get("type") == "event" and r.get("kind") == "end")]
    if not ends:
        return None
    last = ends[-1]
    reason = last.get("reason") or (last.get("result") or {}).get("end_reason")
    return f"end reason {reason}"


__all__ = ["FlightLog", "read_flightlog", "measurements_from_log", "path_from_log",
           "to_jsonable", "logged_config", "config_from_log", "flight_path_from_log",
           "mission_ended"]
