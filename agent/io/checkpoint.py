"""The mission checkpoint: `RUN/checkpoint.json`, rewritten atomically after every update.

It holds the mission's counters and plan (iteration, distance, take-off time, path,
waypoints, MAP history, start waypoints still to fly, the target being flown), not the
estimator: the OGS state is rebuilt on resume by replaying the logged readings and wind
windows (deterministic, the same as `agent localize` on the log). Written to a temporary
file, fsynced, renamed over the old one and the directory fsynced: a crash leaves either
the old or the new checkpoint, never a torn one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

NAME = "checkpoint.json"
VERSION = 1


def write_checkpoint(run_dir: str | os.PathLike, state: dict) -> Path:
    path = Path(run_dir) / NAME
    tmp = path.with_suffix(".json.tmp")
    data = json.dumps({"version": VERSION, **state}, allow_nan=False).encode()
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
    return path


def read_checkpoint(run_dir: str | os.PathLike) -> dict | None:
    """The checkpoint, or None if there is none (a mission killed before its first one)."""
    path = Path(run_dir) / NAME
    if not path.exists():
        return None
    data = json.loads(path.read_text())
    if data.get("version") != VERSION:
        raise ValueError(f"{path}: checkpoint version {data.get('version')!r}, expected "
                         f"{VERSION}")
    return data
