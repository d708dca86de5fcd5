"""Synthetic recorded flights: a vehicle flies a waypoint pattern through a scenario's truth
plume, hovering and reading the sensor; attitude comes from the wind through the harness's
own airframe (`sim_harness.vehicle.dynamics.Airframe`: rotor and body drag balanced by the
thrust), never the agent's tilt law, so a test localizing from these attitudes checks the
agent's wind estimate against physics it does not share. Used by tests (recovery of a
hidden source) and the evaluation."""

from __future__ import annotations

import math

import numpy as np

from agent.io.measurements import Measurements
from agent.science.sensor_response import FlightPath

from .scenario import Scenario, TruthEnvironment
from .vehicle.dynamics import Airframe, G
from .vehicle.gas import SensorLag


def hover_attitude(wind_east_mps: float, wind_north_mps: float, yaw_rad: float,
                   airframe: Airframe | None = None, roll_bias_rad: float = math.radians(0.15)
                   ) -> tuple[float, float]:
    """(roll, pitch) rad, aerospace ZYX, of a vehicle holding still in this wind (the
    vector the air moves toward, east/north m/s): its thrust balances gravity and the drag
    (`Airframe.drag_accel`), so it leans upwind; plus the AHRS roll bias the in-process
    vehicle also reports (+0.15 deg)."""
    de, dn = (airframe or Airframe()).drag_accel(wind_east_mps, wind_north_mps)
    fe, fn = -de, -dn  # the thrust's horizontal part, m/s^2
    norm = math.sqrt(fe * fe + fn * fn + G * G)
    zn, ze, zd = -fn / norm, -fe / norm, G / norm  # body z (down) in north/east/down
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    xp, yp = cy * zn + sy * ze, -sy * zn + cy * ze
    return math.asin(max(-1.0, min(1.0, -yp))) + roll_bias_rad, math.atan2(xp, zd)


def lawnmower(east_range, north_range, n_east: int = 4, n_north: int = 4,
              inset_m: float | None = None) -> np.ndarray:
    """A boustrophedon pattern of n_east x n_north waypoints over the area, (w, 2) metres."""
    (e0, e1), (n0, n1) = east_range, north_range
    ie = inset_m if inset_m is not None else (e1 - e0) / (2 * n_east)
    jn = inset_m if inset_m is not None else (n1 - n0) / (2 * n_north)
    es = np.linspace(e0 + ie, e1 - ie, n_east)
    pts = []
    for j, n in enumerate(np.linspace(n0 + jn, n1 - jn, n_north)):
        row = es if j % 2 == 0 else es[::-1]
        pts.extend((e, n) for e in row)
    return np.array(pts)


def synth_flight(sc: Scenario, east_range, north_range, waypoints: np.ndarray, *,
                 hover_s: float = 15.0, speed_mps: float = 3.0, t_start_s: float = 0.0,
                 attitude_noise_deg: float = 0.3, with_attitude: bool = True,
                 wind_error: tuple[float, float] = (1.0, 0.0),
                 env: TruthEnvironment | None = None) -> tuple[Measurements, TruthEnvironment]:
    """Fly `waypoints` (w, 2) in order; read at sensor.rate_hz while hovering.

    The recorded wind columns carry the true wind scaled by wind_error[0] and rotated by
    wind_error[1] radians (to study sensitivity); attitude columns come from the true wind
    through `hover_attitude` (the default airframe: 6.2 deg in 3 m/s).
    """
    env = env or TruthEnvironment(sc, east_range, north_range)
    rng = np.random.default_rng(sc.seed + 31337)
    dt_read = 1.0 / sc.sensor.rate_hz
    t = t_start_s
    pos = np.asarray(waypoints[0], dtype=float)
    rows = []
    for wp in np.asarray(waypoints, dtype=float):
        t += float(np.hypot(*(wp - pos))) / speed_mps
        pos = wp
        for _ in range(int(round(hover_s * sc.sensor.rate_hz))):
            t += dt_read
            we, wn = env.wind(t)
            g = env.gas(t, pos[0], pos[1])
            yaw = 0.0
            r, p = hover_attitude(we, wn, yaw)
            r += np.radians(attitude_noise_deg) * rng.standard_normal()
            p += np.radians(attitude_noise_deg) * rng.standard_normal()
            sc_, rot = wind_error
            c, s = np.cos(rot), np.sin(rot)
            rows.append((t, pos[0], pos[1], g, sc_ * (c * we + s * wn), sc_ * (-s * we + c * wn),
                         float(r), float(p), yaw))
    a = np.array(rows)
    nan = np.full(len(a), np.nan)
    meas = Measurements(t_s=a[:, 0], east_m=a[:, 1], north_m=a[:, 2], gas=a[:, 3],
                        wind_east_mps=a[:, 4], wind_north_mps=a[:, 5],
                        roll_rad=a[:, 6] if with_attitude else nan,
                        pitch_rad=a[:, 7] if with_attitude else nan,
                        yaw_rad=a[:, 8] if with_attitude else nan)
    return meas, env


def synth_flight_lagged(sc: Scenario, east_range, north_range, waypoints: np.ndarray, *,
                        hover_s: float = 15.0, speed_mps: float = 3.0, t_start_s: float = 0.0,
                        rise_s: float = 3.0, decay_s: float = 16.0, track_hz: float = 10.0,
                        path_hz: float = 5.0, attitude_noise_deg: float = 0.3,
                        env: TruthEnvironment | None = None, leg_readings: bool = False
                        ) -> tuple[Measurements, FlightPath, TruthEnvironment]:
    """`synth_flight`'s pattern flown through a lagged sensor (`vehicle.gas.SensorLag`,
    rise_s / decay_s s) whose element meets the true concentration along the whole path at
    track_hz: the straight legs at speed_mps too, not only the hovers. Readings (the
    element's value plus the scenario's noise and ambient) at sensor.rate_hz while
    hovering, as `synth_flight`, and with `leg_readings` on the legs too (where the vehicle
    was, its attitude that of cruising through the wind); the legs' positions at path_hz
    are returned as the FlightPath a flight log holds. The wind columns are the true
    wind."""
    env = env or TruthEnvironment(sc, east_range, north_range)
    rng = np.random.default_rng(sc.seed + 31337)
    lag = SensorLag(rise_s, decay_s, track_hz)
    dt_read, dt_track = 1.0 / sc.sensor.rate_hz, 1.0 / track_hz
    t = t_start_s
    pos = np.asarray(waypoints[0], dtype=float)
    rows, path = [], []
    next_path = -np.inf

    def meet(t_s: float, p: np.ndarray) -> None:
        lag.track(t_s, float(env.concentration(t_s, p[:1], p[1:])[0]))

    def read(t_s: float, p: np.ndarray, v_en: tuple[float, float]) -> None:
        we, wn = env.wind(t_s)
        r, p_ = hover_attitude(we - v_en[0], wn - v_en[1], 0.0)  # the air it moves through
        r += np.radians(attitude_noise_deg) * rng.standard_normal()
        p_ += np.radians(attitude_noise_deg) * rng.standard_normal()
        rows.append((t_s, p[0], p[1], env.noisy(lag.at(t_s)), we, wn, float(r), float(p_),
                     0.0))

    meet(t, pos)
    for wp in np.asarray(waypoints, dtype=float):
        leg_s = float(np.hypot(*(wp - pos))) / speed_mps
        v = tuple((wp - pos) / leg_s) if leg_s > 0 else (0.0, 0.0)
        n_track = int(round(dt_read / dt_track))
        for k in range(1, int(np.ceil(leg_s / dt_track - 1e-9)) + 1):
            f = min(k * dt_track / leg_s, 1.0)
            p = pos + f * (wp - pos)
            meet(t + f * leg_s, p)
            if t + f * leg_s >= next_path:
                path.append((t + f * leg_s, p[0], p[1]))
                next_path = t + f * leg_s + 1.0 / path_hz
            if leg_readings and k % n_track == 0 and f < 1.0:
                read(t + f * leg_s, p, v)
        t += leg_s
        pos = wp
        for _ in range(int(round(hover_s * sc.sensor.rate_hz))):
            for _ in range(n_track):
                t += dt_track
                meet(t, pos)
            read(t, pos, (0.0, 0.0))
    a = np.array(rows)
    meas = Measurements(t_s=a[:, 0], east_m=a[:, 1], north_m=a[:, 2], gas=a[:, 3],
                        wind_east_mps=a[:, 4], wind_north_mps=a[:, 5], roll_rad=a[:, 6],
                        pitch_rad=a[:, 7], yaw_rad=a[:, 8])
    pa = np.array(path).reshape(-1, 3)
    return meas, FlightPath(pa[:, 0], pa[:, 1], pa[:, 2]), env
