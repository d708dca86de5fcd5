"""The autopilot's own flight log as measurements: ArduPilot DataFlash (``.bin``, pymavlink's
DFReader) and PX4 ULog (``.ulg``, pyulog), for ``agent localize --measurements FLIGHT.bin``.

What is read (times: the autopilot's boot clock, s, the same as the MAVLink time_boot_ms the
agent stamps readings with in flight):

=============  ===========================================  ===============================
               DataFlash                                    ULog
=============  ===========================================  ===============================
attitude       ATT Roll, Pitch, Yaw (deg)                   vehicle_attitude q (w, x, y, z)
position       POS Lat, Lng (WGS84 deg), RelHomeAlt (m)     vehicle_global_position lat,
                                                            lon; vehicle_local_position z
velocity       XKF1 (core 0) VN, VE, VD (m/s)               vehicle_local_position vx,vy,vz
gas            GAS Val (contrib/ardupilot/gas_sensor.lua)   debug_key_value key == name
                                                            (a NAMED_VALUE_FLOAT PX4 got)
goto           GUIP (each guided position target set)       (not read: offboard setpoints
                                                            stream)
=============  ===========================================  ===============================

The readings used are those of each hover as the agent reads one in flight: the vehicle
still (in the air, over half the log's top height above home, the mean velocity over
+-`SMOOTH_S` under `HOVER_SPEED_MPS`, for `MIN_HOVER_S` or more), from its arrival (within
`flight.arrive_tol_m` of where it stayed) for `flight.hover_s`. A still run whose place moves
`MOVE_M` or more is split there (`moves`): a goto of a metre or two, near the estimate, may
never reach `HOVER_SPEED_MPS`, and each such hover is its own in flight. A still run is cut
at each new goto (DataFlash GUIP) too: a hover at the place the vehicle already holds (the
estimate's, again) never moves it, and its readings start with the goto.
Positions become local east/north metres about the site origin (`agent.io.geo.Origin`); the
wind is estimated from the tilt by the flight's own estimator (`agent.search.Search`: every
attitude sample in the air with the ground velocity nearest in time, a window history closed
at the end of each hover), and each reading carries its roll/pitch/yaw and that wind.
A log that lacks any of these is an `InputError` naming what is missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.io.config import Config
from agent.io.geo import Origin
from agent.io.measurements import InputError, Measurements
from agent.science.wind import WindSeries

HOVER_SPEED_MPS = 1.0  # a reading counts as hovering under this ground speed (3-D), m/s
MIN_HOVER_S = 5.0  # the shortest hover, s
MAX_GAP_S = 2.0  # a gap in the readings this long splits a hover, s
SMOOTH_S = 0.5  # the speed is that of the mean velocity over +-this, s
MOVE_M = 0.5  # a still run whose place moves this far is two hovers, m
MOVE_WINDOW_S = 2.0  # the place before / after a moment: its mean over this long, s
SUFFIXES = (".bin", ".ulg")


@dataclass(frozen=True, eq=False)
class AutopilotLog:
    """The streams of one log, each sorted by time (s, autopilot boot clock). Angles rad
    (yaw clockwise from north), lat/lon WGS84 deg, rel_alt m above home, velocity NED m/s,
    gas raw sensor units."""

    path: str
    kind: str  # "dataflash" | "ulog"
    t_att: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    t_pos: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    rel_alt: np.ndarray
    t_vel: np.ndarray
    vn: np.ndarray
    ve: np.ndarray
    vd: np.ndarray
    t_gas: np.ndarray
    gas: np.ndarray
    gas_from: str  # what the gas values came from, e.g. "GAS.Val"
    t_goto: np.ndarray = field(default_factory=lambda: np.zeros(0))  # new targets, s


def _sorted(t, *cols):
    t = np.asarray(t, float)
    order = np.argsort(t, kind="stable")
    return (t[order], *(np.asarray(c, float)[order] for c in cols))


def _require(path, what: str, n: int, fix: str) -> None:
    if n == 0:
        raise InputError(path, f"the log holds no {what}; {fix}")


def read_dataflash(path: str | Path, gas_name: str) -> AutopilotLog:
    """An ArduPilot DataFlash log (.bin). `gas_name` is the sensor's name (only reported:
    the Lua script's GAS message carries one sensor)."""
    from pymavlink import DFReader

    path = Path(path)
    try:
        if path.stat().st_size == 0:
            raise InputError(path, "the file is empty; give the autopilot's DataFlash log "
                             "(logs/NNNNNNNN.BIN)")
        reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - DFReader raises anything on a foreign file
        raise InputError(path, f"not a readable DataFlash log ({type(e).__name__}: {e})") \
            from None
    att: list[tuple] = []
    pos: list[tuple] = []
    vel: list[tuple] = []
    gas: list[tuple] = []
    goto: list[float] = []
    types = ["ATT", "POS", "XKF1", "GAS", "GUIP"]
    try:
        while True:
            m = reader.recv_match(type=types)
            if m is None:
                break
            k = m.get_type()
            t = m.TimeUS / 1e6
            if k == "ATT":
                att.append((t, math.radians(m.Roll), math.radians(m.Pitch),
                            math.radians(m.Yaw)))
            elif k == "POS":
                pos.append((t, m.Lat, m.Lng, m.RelHomeAlt))
            elif k == "XKF1" and getattr(m, "C", 0) == 0:
                vel.append((t, m.VN, m.VE, m.VD))
            elif k == "GAS":
                gas.append((t, m.Val))
            elif k == "GUIP":
                goto.append(t)
    except Exception as e:  # noqa: BLE001 - a torn log: keep what was read
        if not (att or pos or gas):
            raise InputError(path, f"not a readable DataFlash log ({type(e).__name__}: "
                             f"{e})") from None
    _require(path, "gas readings (no GAS message)", len(gas),
             f"fly with contrib/ardupilot/gas_sensor.lua (GAS_NAME {gas_name!r}), which logs "
             "each reading as GAS")
    _require(path, "attitude (no ATT message)", len(att), "log attitude (LOG_BITMASK bit "
             "ATTITUDE_MED or _FAST): the wind comes from the tilt")
    _require(path, "position (no POS message)", len(pos), "log the position (LOG_BITMASK "
             "GPS/POS) with a GPS fix")
    return _assemble(path, "dataflash", att, pos, vel, gas, "GAS.Val", goto)


def read_ulog(path: str | Path, gas_name: str) -> AutopilotLog:
    """A PX4 ULog (.ulg); gas from debug_key_value records whose key is `gas_name` (PX4
    publishes each NAMED_VALUE_FLOAT it receives there; log it with SDLOG_PROFILE's debug
    topics)."""
    from pyulog import ULog

    path = Path(path)
    try:
        ulog = ULog(str(path), ["vehicle_attitude", "vehicle_global_position",
                                "vehicle_local_position", "debug_key_value"])
    except Exception as e:  # noqa: BLE001 - pyulog raises anything on a foreign file
        raise InputError(path, f"not a readable ULog ({type(e).__name__}: {e}); give the "
                         "PX4 log (log/YYYY-MM-DD/HH_MM_SS.ulg)") from None
    topics = {d.name: d.data for d in ulog.data_list if d.multi_id == 0}

    def need(name: str, fix: str) -> dict:
        data = topics.get(name)
        _require(path, f"{name} records", 0 if data is None else len(data["timestamp"]), fix)
        return data

    dkv = topics.get("debug_key_value")
    gas: list[tuple] = []
    if dkv is not None:
        keys = [k for k in dkv if k.startswith("key[")]
        keys.sort(key=lambda k: int(k[4:-1]))
        chars = np.stack([np.asarray(dkv[k], dtype=np.uint8) for k in keys], axis=1) \
            if keys else np.zeros((len(dkv["timestamp"]), 0), np.uint8)
        names = [bytes(row).split(b"\x00", 1)[0].decode(errors="replace") for row in chars]
        gas = [(t / 1e6, v) for t, v, n in zip(dkv["timestamp"], dkv["value"], names,
                                               strict=True) if n == gas_name]
    _require(path, f"gas readings (no debug_key_value with key {gas_name!r})", len(gas),
             "PX4 logs the NAMED_VALUE_FLOATs it receives as debug_key_value with "
             "SDLOG_PROFILE's debug bit set; check sensor.name")
    a = need("vehicle_attitude", "the wind comes from the tilt")
    w, x, y, z = (np.asarray(a[f"q[{i}]"], float) for i in range(4))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    att = list(zip(np.asarray(a["timestamp"]) / 1e6, roll, pitch, yaw, strict=True))
    g = need("vehicle_global_position", "log the position with a GPS fix")
    lp = need("vehicle_local_position", "log the local position (velocity)")
    t_lp = np.asarray(lp["timestamp"]) / 1e6
    t_g = np.asarray(g["timestamp"]) / 1e6
    rel = np.interp(t_g, t_lp, -np.asarray(lp["z"], float))  # above the EKF origin ~ home
    pos = list(zip(t_g, g["lat"], g["lon"], rel, strict=True))
    vel = list(zip(t_lp, lp["vx"], lp["vy"], lp["vz"], strict=True))
    return _assemble(path, "ulog", att, pos, vel, gas, f"debug_key_value[{gas_name}]")


def _assemble(path, kind, att, pos, vel, gas, gas_from, goto=()) -> AutopilotLog:
    ta, r, p, y = _sorted(*zip(*att, strict=True))
    tp, lat, lon, alt = _sorted(*zip(*pos, strict=True))
    if vel:
        tv, vn, ve, vd = _sorted(*zip(*vel, strict=True))
    else:  # no EKF velocity: differentiate the position
        e, n = Origin(float(lat[0]), float(lon[0])).to_local(lat, lon)
        dt = np.gradient(tp) if len(tp) > 1 else np.ones(1)
        tv, vn, ve = tp, np.gradient(n) / dt, np.gradient(e) / dt
        vd = -np.gradient(alt) / dt
    tg, gv = _sorted(*zip(*gas, strict=True))
    return AutopilotLog(str(path), kind, ta, r, p, y, tp, lat, lon, alt, tv, vn, ve, vd, tg,
                        gv, gas_from, np.sort(np.asarray(goto, float)))


def read_autopilot_log(path: str | Path, gas_name: str) -> AutopilotLog:
    """By suffix: .bin DataFlash, .ulg ULog."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bin":
        return read_dataflash(path, gas_name)
    if suffix == ".ulg":
        return read_ulog(path, gas_name)
    raise InputError(path, f"not an autopilot log name ({', '.join(SUFFIXES)})")


@dataclass(frozen=True, eq=False)
class Hover:
    """One hover: `idx` its readings (indices into the log's gas readings), `t_still_s` and
    `t_end_s` the span (s) the vehicle was still (its position: the mean over it)."""

    idx: np.ndarray
    t_still_s: float
    t_end_s: float


def hovers(log: AutopilotLog, *, hover_s: float = math.inf, arrive_tol_m: float = 1.5,
           speed_mps: float = HOVER_SPEED_MPS, min_s: float = MIN_HOVER_S,
           gap_s: float = MAX_GAP_S) -> list[Hover]:
    """Each hover's readings (indices into the gas readings), read as the agent reads one: the
    vehicle still (in the air, over half the log's top height above home, under
    `speed_mps`, for `min_s` or more, gaps under `gap_s`), the hover starting where it
    arrived (came within `arrive_tol_m` of where it then stayed) and lasting `hover_s`
    (flight.hover_s; the time the vehicle stays on, e.g. while the agent computes, is not a
    hover reading in flight either)."""
    t = log.t_gas
    alt = np.interp(t, log.t_pos, log.rel_alt)
    speed = _mean_speed(log, t, SMOOTH_S)
    top = float(np.max(log.rel_alt)) if len(log.rel_alt) else 0.0
    ok = (alt > 0.5 * top) & (top > 0.5) & (speed < speed_mps)
    runs, run = [], []
    for i in np.flatnonzero(ok):
        if run and (i != run[-1] + 1 or t[i] - t[run[-1]] > gap_s):
            runs.append(run)
            run = []
        run.append(i)
    if run:
        runs.append(run)
    o = Origin(float(log.lat[0]), float(log.lon[0]))
    pe, pn = o.to_local(log.lat, log.lon)
    out = []
    pieces = [(r2, t_from, t_settle if t_go is None else t_go, t_go)
              for run in runs
              for r, t_from, t_settle in _split_at_moves(np.asarray(run), t, log.t_pos, pe, pn)
              for r2, t_go in _split_at_gotos(r, t, log.t_goto)]
    for r, t_from, t_settle, t_go in pieces:
        t0, t1 = float(t[r[0]]), float(t[r[-1]])
        if t1 - t0 < min_s:
            continue
        inside = (log.t_pos >= t_settle) & (log.t_pos <= t1)
        ae, an = (float(np.mean(x[inside])) if inside.any() else
                  float(np.interp(t0, log.t_pos, x)) for x in (pe, pn))
        k = int(np.searchsorted(log.t_pos, t0))  # back to where it came within reach
        while k > 0 and math.hypot(pe[k - 1] - ae, pn[k - 1] - an) <= arrive_tol_m \
                and log.t_pos[k - 1] > max(t0 - 60.0, t_from):
            k -= 1
        start = min(t0, float(log.t_pos[min(k, len(log.t_pos) - 1)])) if t_go is None \
            else t_go  # a goto to where it already was: the hover starts with it
        sel = np.flatnonzero((t >= start) & (t <= min(t1, start + hover_s)))
        if len(sel):
            out.append(Hover(sel, t_settle, t1))
    return out


def _split_at_gotos(run: np.ndarray, t: np.ndarray, t_goto: np.ndarray
                    ) -> list[tuple[np.ndarray, float | None]]:
    """A still run (indices into the gas times `t`) cut at the gotos `t_goto` (s) inside
    it: (indices, the goto that starts them, s, or None for the first piece)."""
    cuts = t_goto[(t_goto > t[run[0]]) & (t_goto <= t[run[-1]])]
    return [(r, None if i is None else float(cuts[i])) for r, i in _cut(run, t, cuts)]


def moves(t: np.ndarray, e: np.ndarray, n: np.ndarray, min_m: float = MOVE_M,
          window_s: float = MOVE_WINDOW_S) -> list[tuple[float, float]]:
    """The moves of `min_m` or more in a track (times s, sorted; east/north m): (start, peak)
    times, s. At the peak the mean place over the `window_s` after differs most (a local
    maximum over +-`window_s`) from the mean over the `window_s` before; the move starts at
    the last sample before the peak within a quarter of that distance of the place before.
    A hover's wobble has no net displacement and is not a move."""
    if len(t) < 3:
        return []
    ce, cn = (np.concatenate([[0.0], np.cumsum(x)]) for x in (e, n))
    i = np.arange(len(t))
    lo = np.searchsorted(t, t - window_s)
    hi = np.searchsorted(t, t + window_s, side="right")
    full = (t - window_s >= t[0]) & (t + window_s <= t[-1]) & (i > lo) & (hi > i)
    nb, na = np.maximum(i - lo, 1), np.maximum(hi - i, 1)
    be, bn = (ce[i] - ce[lo]) / nb, (cn[i] - cn[lo]) / nb
    d = np.where(full, np.hypot((ce[hi] - ce[i]) / na - be, (cn[hi] - cn[i]) / na - bn), 0.0)
    out = []
    for j in np.flatnonzero(d >= min_m):
        if d[j] < np.max(d[lo[j]:hi[j]]) or np.any(d[lo[j]:j] == d[j]):
            continue  # not the peak over +-window_s (on a tie, the first)
        k = j
        while k > lo[j] and math.hypot(e[k] - be[j], n[k] - bn[j]) > 0.25 * d[j]:
            k -= 1
        out.append((float(t[k]), float(t[j])))
    return out


def _split_at_moves(run: np.ndarray, t: np.ndarray, t_pos: np.ndarray, pe: np.ndarray,
                    pn: np.ndarray) -> list[tuple[np.ndarray, float, float]]:
    """A still run (indices into the gas times `t`) cut at its `moves`: (indices, the
    earliest its arrival may be, s, when it settled: its place is the mean from then, s)."""
    t0, t1 = float(t[run[0]]), float(t[run[-1]])
    span = (t_pos >= t0) & (t_pos <= t1)
    cuts = moves(t_pos[span], pe[span], pn[span])
    return [(r, -math.inf, t0) if i is None else (r, *cuts[i])
            for r, i in _cut(run, t, [start for start, _ in cuts])]


def _cut(run: np.ndarray, t: np.ndarray, times) -> list[tuple[np.ndarray, int | None]]:
    """A run (indices into the times `t`) cut at `times` (s, sorted): (indices, the index
    in `times` of the cut that starts them, None for the first piece), empty pieces left
    out."""
    out, lo, at = [], 0, None
    for i, tc in enumerate(times):
        k = int(np.searchsorted(t[run], tc))
        if k > lo:
            out.append((run[lo:k], at))
        lo, at = k, i
    if lo < len(run):
        out.append((run[lo:], at))
    return out


def _mean_speed(log: AutopilotLog, t: np.ndarray, half_s: float) -> np.ndarray:
    """|mean velocity| (3-D, m/s) over [t - half_s, t + half_s] at each time: a hover's
    wobble (PX4 SIH: 0.1-0.5 m/s) averages out, a leg (flight.speed_mps) does not."""
    tv = log.t_vel
    lo = np.searchsorted(tv, t - half_s)
    hi = np.maximum(np.searchsorted(tv, t + half_s, side="right"), lo + 1)
    hi = np.minimum(hi, len(tv))
    lo = np.minimum(lo, hi - 1)
    total = 0.0
    for v in (log.vn, log.ve, log.vd):
        c = np.concatenate([[0.0], np.cumsum(v)])
        total = total + ((c[hi] - c[lo]) / (hi - lo)) ** 2
    return np.sqrt(total)


def _nearest(t_from: np.ndarray, t_to: np.ndarray) -> np.ndarray:
    """For each time in t_to the index of the nearest time in t_from (sorted)."""
    i = np.clip(np.searchsorted(t_from, t_to), 1, len(t_from) - 1)
    left = t_to - t_from[i - 1] <= t_from[i] - t_to
    return np.where(left, i - 1, i)


def flight_wind(log: AutopilotLog, cfg: Config, groups: list[np.ndarray]) -> WindSeries:
    """The wind history as the flight would have made it (`agent.search.Search`): every
    attitude sample in the air with the nearest ground velocity, windows closed at each
    hover's end and at the log's end."""
    from agent.search import Search
    from agent.vehicle.link import Attitude, Velocity

    search = Search(cfg)
    top = float(np.max(log.rel_alt))
    air = np.interp(log.t_att, log.t_pos, log.rel_alt) > min(0.5, 0.25 * top)
    j = _nearest(log.t_vel, log.t_att)
    ends = sorted(float(log.t_gas[g[-1]]) for g in groups) + [float(log.t_att[-1])]
    k = 0
    batch: list = []
    for i in np.flatnonzero(air):
        t = float(log.t_att[i])
        while k < len(ends) and t > ends[k]:
            search.add_attitude(batch)
            batch = []
            search.close_wind(ends[k])
            k += 1
        batch.append((Attitude(t, float(log.roll[i]), float(log.pitch[i]), float(log.yaw[i])),
                      Velocity(float(log.t_vel[j[i]]), float(log.vn[j[i]]),
                               float(log.ve[j[i]]), float(log.vd[j[i]]))))
    search.add_attitude(batch)
    for t_end in ends[k:]:
        search.close_wind(t_end)
    return search.wind


def measurements_from_autopilot_log(path: str | Path, cfg: Config
                                    ) -> tuple[Measurements, WindSeries]:
    """The hover readings of an autopilot log as `Measurements` (local east/north m about
    cfg's site origin, attitude and the flight's wind per reading) and the wind history."""
    log = read_autopilot_log(path, cfg.sensor.name)
    groups = hovers(log, hover_s=cfg.flight.hover_s, arrive_tol_m=cfg.flight.arrive_tol_m)
    if not groups:
        raise InputError(path, f"{len(log.t_gas)} gas readings ({log.gas_from}) but none "
                         f"taken hovering (in the air, under {HOVER_SPEED_MPS} m/s for "
                         f"{MIN_HOVER_S:g} s or more)")
    idx = np.concatenate([h.idx for h in groups])
    t = log.t_gas[idx]
    origin = Origin.of(cfg.site.origin)
    pe, pn = origin.to_local(log.lat, log.lon)
    # each hover's readings at the place it hovered, as in flight (one point per hover)
    east, north = [], []
    for h in groups:
        still = (log.t_pos >= h.t_still_s) & (log.t_pos <= h.t_end_s)
        east += [float(np.mean(pe[still]))] * len(h.idx)
        north += [float(np.mean(pn[still]))] * len(h.idx)
    j = _nearest(log.t_att, t)
    wind = flight_wind(log, cfg, [h.idx for h in groups])
    we, wn = (np.array([wind(float(x))[c] for x in t]) for c in (0, 1))
    meas = Measurements(t_s=t, east_m=np.asarray(east), north_m=np.asarray(north),
                        gas=log.gas[idx],
                        wind_east_mps=we, wind_north_mps=wn, roll_rad=log.roll[j],
                        pitch_rad=log.pitch[j], yaw_rad=log.yaw[j])
    return meas, wind
