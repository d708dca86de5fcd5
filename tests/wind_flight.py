"""A synthetic multirotor flight for the wind tests, independent of the agent's tilt law
and attitude code (its own airframe, controller and rotation).

Airframe: the horizontal thrust both accelerates the vehicle and balances drag,
    tan(tilt) vector = a / g + (|v_air| / K) ** (1 / P) * unit(v_air),  v_air = v - wind,
so in steady flight |v_air| = K * |tan(tilt)| ** P with hidden K, P. The attitude leads the
acceleration by `lead_s` (the attitude loop acts before the velocity follows). Roll and pitch
come from the thrust direction through an explicit ZYX rotation, plus a body-frame bias and
noise. Controller: each leg accelerates, cruises, brakes to a stop at the waypoint, then
overshoots and settles (a decaying oscillation along the leg); yaw faces the leg and holds
in the hover. Attitude is sampled at `att_hz`, velocity at `vel_hz`, each attitude sample
paired with the nearest velocity sample (as the MAVLink link does).

Units: s, m, m/s, rad; east/north local metres; wind = vector the air moves toward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

G = 9.80665


@dataclass
class Airframe:
    K: float = 15.3  # hidden truth: |v_air| = K tan^P in steady flight
    P: float = 0.73
    roll_bias_deg: float = 0.0
    pitch_bias_deg: float = 0.0


@dataclass
class Flight:
    t: np.ndarray  # attitude sample times, s
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    v_east: np.ndarray  # the velocity paired with each attitude sample
    v_north: np.ndarray
    wind: tuple[float, float]
    hovers: list = field(default_factory=list)  # (t_arrive, t_stop, t_end, (e, n))

    def readings(self, rate_hz: float = 1.0) -> list[np.ndarray]:
        """Reading times per hover: from arrival (within the arrival tolerance, still
        braking) to the hover's end."""
        return [np.arange(a, b, 1.0 / rate_hz) for a, _, b, _ in self.hovers]


def attitude_from_thrust(tan_east, tan_north, yaw, roll_bias=0.0, pitch_bias=0.0):
    """Roll, pitch (rad) whose thrust (-z body) points along (tan_e, tan_n, -1) in ENU-up,
    by R = Rz(yaw) Ry(pitch) Rx(roll) (body -> NED), biases added."""
    f = np.stack([tan_north, tan_east, -np.ones_like(tan_east)])  # NED thrust direction
    f = f / np.linalg.norm(f, axis=0)
    z = -f  # body z in NED
    cy, sy = np.cos(yaw), np.sin(yaw)
    ux = cy * z[0] + sy * z[1]  # Rz(-yaw) z
    uy = -sy * z[0] + cy * z[1]
    uz = z[2]
    roll = np.arcsin(np.clip(-uy, -1, 1))
    pitch = np.arctan2(ux, uz)
    return roll + roll_bias, pitch + pitch_bias


def _leg(L, V, acc, brk, A, tau, omega, hover_s, dt):
    """Along-leg position, velocity, acceleration from start to the hover's end."""
    V = min(V, math.sqrt(2 * L / (1 / acc + 1 / brk)))
    t1 = V / acc
    t3 = V / brk
    t2 = (L - 0.5 * V * t1 - 0.5 * V * t3) / V
    t_stop = t1 + t2 + t3
    t = np.arange(0.0, t_stop + hover_s, dt)
    v = np.where(t < t1, acc * t, np.where(t < t1 + t2, V, np.maximum(V - brk * (t - t1 - t2),
                                                                      0.0)))
    a = np.where(t < t1, acc, np.where(t < t1 + t2, 0.0, np.where(t < t_stop, -brk, 0.0)))
    ts = np.maximum(t - t_stop, 0.0)
    osc = (t >= t_stop) * A * np.exp(-ts / tau) * np.sin(omega * ts)
    dosc = (t >= t_stop) * A * np.exp(-ts / tau) * (omega * np.cos(omega * ts)
                                                     - np.sin(omega * ts) / tau)
    v, a = v + osc, a + dosc
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    return t, s, v, a, t_stop


def _ou(rng, n: int, dt: float, tau: float) -> np.ndarray:
    """Unit-variance Ornstein-Uhlenbeck series (gusts with correlation time tau, s)."""
    a = math.exp(-dt / tau)
    x = np.empty(n)
    x[0] = rng.standard_normal()
    w = rng.standard_normal(n) * math.sqrt(1 - a * a)
    for i in range(1, n):
        x[i] = a * x[i - 1] + w[i]
    return x


def fly(waypoints, wind=(3.0, 0.0), airframe: Airframe | None = None, *, start=(0.0, 0.0),
        speed=4.0, accel=2.0, brake=2.5, overshoot_mps=0.4, settle_tau_s=1.0,
        settle_period_s=2.5, hover_s=12.0, lead_s=0.15, att_hz=10.0, vel_hz=5.0,
        att_noise_deg=0.15, vel_noise_mps=0.02, gust_mps=0.0, gust_tau_s=2.0,
        arrive_tol_m=1.5,
        seed=0, dt=0.01) -> Flight:
    """Fly the waypoints (east, north m) from `start` and return the sampled telemetry.
    `gust_mps`: 1-sigma gusts on each wind component, correlated over `gust_tau_s`."""
    af = airframe or Airframe()
    rng = np.random.default_rng(seed)
    pos = np.asarray(start, float)
    T, E, N, VE, VN, AE, AN, YAW = ([] for _ in range(8))
    hovers = []
    t0, yaw = 0.0, 0.0
    for wp in waypoints:
        d = np.asarray(wp, float) - pos
        L = float(np.hypot(*d))
        u = d / L
        yaw = math.atan2(u[0], u[1])
        t, s, v, a, t_stop = _leg(L, speed, accel, brake, overshoot_mps, settle_tau_s,
                                  2 * math.pi / settle_period_s, hover_s, dt)
        T.append(t0 + t)
        E.append(pos[0] + u[0] * s)
        N.append(pos[1] + u[1] * s)
        VE.append(u[0] * v)
        VN.append(u[1] * v)
        AE.append(u[0] * a)
        AN.append(u[1] * a)
        YAW.append(np.full(t.size, yaw))
        i_arr = int(np.argmax(L - s <= arrive_tol_m))
        hovers.append((t0 + t[i_arr], t0 + t_stop, t0 + t[-1], tuple(map(float, wp))))
        pos = np.array([E[-1][-1], N[-1][-1]])
        t0 += t[-1] + dt
    t, ve, vn, ae, an, yaw = (np.concatenate(x) for x in (T, VE, VN, AE, AN, YAW))
    we = wind[0] + gust_mps * _ou(rng, t.size, dt, gust_tau_s)
    wn = wind[1] + gust_mps * _ou(rng, t.size, dt, gust_tau_s)
    lead = int(round(lead_s / dt))
    ae_l = np.concatenate([ae[lead:], np.zeros(lead)])
    an_l = np.concatenate([an[lead:], np.zeros(lead)])
    air_e, air_n = ve - we, vn - wn
    air = np.hypot(air_e, air_n)
    drag = (air / af.K) ** (1.0 / af.P)
    with np.errstate(invalid="ignore", divide="ignore"):
        te = ae_l / G + np.where(air > 0, drag * air_e / air, 0.0)
        tn = an_l / G + np.where(air > 0, drag * air_n / air, 0.0)
    roll, pitch = attitude_from_thrust(te, tn, yaw, math.radians(af.roll_bias_deg),
                                       math.radians(af.pitch_bias_deg))
    ia = np.arange(0, t.size, int(round(1 / (att_hz * dt))))
    iv = np.arange(0, t.size, int(round(1 / (vel_hz * dt))))
    nearest = iv[np.clip(np.searchsorted(iv, ia), 0, iv.size - 1)]
    alt = np.clip(np.searchsorted(iv, ia) - 1, 0, iv.size - 1)
    closer = np.abs(iv[alt] - ia) < np.abs(nearest - ia)
    nearest = np.where(closer, iv[alt], nearest)
    noise = math.radians(att_noise_deg)
    vnoise_e = vel_noise_mps * rng.standard_normal(t.size)
    vnoise_n = vel_noise_mps * rng.standard_normal(t.size)
    return Flight(t[ia], roll[ia] + noise * rng.standard_normal(ia.size),
                  pitch[ia] + noise * rng.standard_normal(ia.size), yaw[ia],
                  (ve + vnoise_e)[nearest], (vn + vnoise_n)[nearest], tuple(wind), hovers)


def run_tracker(flight: Flight, tracker) -> list:
    """Feed the flight to a WindTracker the way the mission does: samples as they come, the
    windows closed (partial) at each hover's end. Returns every (t_a, t_b, estimate)."""
    out = []
    ends = iter(sorted(h[2] for h in flight.hovers))
    t_close = next(ends, None)
    for i in range(flight.t.size):
        while t_close is not None and flight.t[i] > t_close:
            out += tracker.close(t_close, partial=True)
            t_close = next(ends, None)
        tracker.add(float(flight.t[i]), float(flight.roll[i]), float(flight.pitch[i]),
                    float(flight.yaw[i]), float(flight.v_east[i]), float(flight.v_north[i]))
    if t_close is not None:
        out += tracker.close(t_close, partial=True)
    return out


def reading_winds(windows, times: np.ndarray) -> np.ndarray:
    """The wind the mission pairs with readings at these times: each window's value held
    over the window (agent.mission.Mission._record), as (n, 2) east/north m/s."""
    from agent.science.wind import WindSeries

    series = WindSeries.from_samples([], [], [])
    for a, b, w in windows:
        series = series.appended(a, w.east_mps, w.north_mps).appended(b, w.east_mps, w.north_mps)
    return np.array([series(float(t)) for t in times]).reshape(-1, 2)


def figures() -> None:
    """Print the figures quoted in docs/DESIGN.md (Wind): `python -m tests.wind_flight`."""
    from agent.science.wind import WindCalibration, WindTracker, segment_wind
    from agent.science.wind_calibration import fit_wind_calibration

    wps = [(30, 0), (30, 30), (0, 10), (20, -20), (-10, -5)]
    wind = (3.0, 1.0)
    cal = WindCalibration(k=15.3, p=0.73, roll_bias_rad=0.0)
    ungated = dict(settle_speed_mps=0.0, max_tilt_rate_rad_s=math.inf, settle_s=0.0,
                   baseline_s=0.1)
    print("settled hover wind: per-reading error vs truth, m/s")
    for seed in range(6):
        fl = fly(wps, wind=wind, speed=5.0, att_noise_deg=0.2, seed=seed)
        row = []
        for kw in (ungated, {}):
            wins = run_tracker(fl, WindTracker(cal, **kw))
            err = np.concatenate([np.hypot(*(reading_winds(wins, t) - wind).T)
                                  for t in fl.readings()])
            row.append(f"max {err.max():.2f} >1m/s {np.mean(err > 1):.0%}")
        print(f"  seed {seed}: before {row[0]}  after {row[1]}")
    af = Airframe(K=7.8, P=0.8, roll_bias_deg=0.3, pitch_bias_deg=-0.2)
    legs = [(30, 0), (30, 30), (0, 10), (20, -20), (-10, -5), (10, 25)]
    prior = WindCalibration(k=2 * 7.8, p=0.73)
    print("self-calibration: hidden K 7.8 P 0.8 bias 0.3/-0.2 deg, start k 15.6 p 0.73")
    for gust in (0.0, 0.3):
        for seed in range(4):
            fl = fly(legs, wind=(2.0, -1.5), airframe=af, att_noise_deg=0.2, seed=seed,
                     gust_mps=gust)
            wins = run_tracker(fl, WindTracker(prior))
            segs = [w.segment for _, _, w in wins if w.segment]
            fit = fit_wind_calibration(segs, (), prior)
            c = fit.calibration()
            hov = [math.hypot(*np.subtract(segment_wind(s, c), (2.0, -1.5)))
                   for s in segs if s.kind == "hover"]
            print(f"  gust {gust} seed {seed}: k {fit.k:.2f}+-{fit.k_std:.2f} "
                  f"p {fit.p:.3f}+-{fit.p_std:.3f} bias {math.degrees(fit.roll_bias_rad):.2f}/"
                  f"{math.degrees(fit.pitch_bias_rad):.2f} deg, hover wind error max "
                  f"{max(hov):.2f} m/s, speed ratio {fit.speed_ratio:.2f}")


if __name__ == "__main__":
    figures()
