"""Tests for agent.science.wind: the tilt law, attitude <-> wind, hover averaging and rejection,
calibration fitting, the dense wind series and the meteorological convention.

Wind vectors are (east, north) m/s, the direction the air moves TOWARD.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.io.config import config_from_dict
from agent.science.wind import (
    WindCalibration,
    WindEstimate,
    WindSeries,
    attitude_for_wind,
    fit_calibration,
    from_direction_deg,
    hover_wind,
    thrust_tilt,
    wind_from_attitude,
)
from tests.helpers import calibration_hovers

DIRECTIONS_DEG = list(range(0, 361, 15))  # includes 0 and 360: the wrap
YAWS_DEG = [0.0, 37.0, 90.0, 200.0, -135.0]
SPEEDS = [0.0, 0.5, 1.0, 2.0, 4.0, 6.0, 8.0]


def _toward(speed: float, toward_deg: float) -> tuple[float, float]:
    d = math.radians(toward_deg)
    return speed * math.sin(d), speed * math.cos(d)


def _angle_diff_deg(a: float, b: float) -> float:
    return (a - b + 180.0) % 360.0 - 180.0


def _tilt_deg(roll, pitch) -> np.ndarray:
    return np.degrees(np.arccos(np.cos(roll) * np.cos(pitch)))


# --- frame conventions, checked against an independent rotation matrix ------------------


def _rotation_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                              math.sin(pitch), math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx  # body -> NED


@pytest.mark.parametrize("roll,pitch,yaw", [(0.1, -0.2, 0.3), (-0.3, 0.05, 2.5),
                                             (0.2, 0.2, -1.7), (0.0, -0.4, math.pi)])
def test_thrust_tilt_matches_rotation_matrix(roll, pitch, yaw) -> None:
    thrust_ned = -_rotation_zyx(roll, pitch, yaw)[:, 2]  # thrust along -z_body
    east, north = thrust_tilt(roll, pitch, yaw)
    assert east == pytest.approx(thrust_ned[1], abs=1e-12)
    assert north == pytest.approx(thrust_ned[0], abs=1e-12)


def test_lean_direction_signs() -> None:
    """Physical signs: nose down while facing north leans north, so the wind comes from the
    north (blows toward south); rolling right while facing north leans east (wind from the
    east). Facing east, nose down leans east."""
    cal = WindCalibration(roll_bias_rad=0.0, pitch_bias_rad=0.0)
    e, n = wind_from_attitude(0.0, math.radians(-5), 0.0, cal)
    assert n < 0 and abs(e) < 1e-12
    assert from_direction_deg(float(e), float(n)) == pytest.approx(0.0, abs=1e-9)
    e, n = wind_from_attitude(math.radians(5), 0.0, 0.0, cal)
    assert e < 0 and abs(n) < 1e-12
    assert from_direction_deg(float(e), float(n)) == pytest.approx(90.0, abs=1e-9)
    e, n = wind_from_attitude(0.0, math.radians(-5), math.radians(90), cal)
    assert e < 0 and abs(n) < 1e-12


# --- tilt law -------------------------------------------------------------------------------


@pytest.mark.parametrize("speed,tilt_deg", [(3.0, 6.1), (6.0, 15.5)])
def test_default_tilt_law_reproduces_sitl_points(speed, tilt_deg) -> None:
    """Measured in ArduCopter SITL: 6.1 deg tilt at 3 m/s, 15.5 deg at 6 m/s (+-0.3 deg)."""
    cal = WindCalibration()
    assert math.degrees(math.atan(float(cal.tan_tilt(speed)))) == pytest.approx(tilt_deg,
                                                                              abs=0.3)
    # ... and the same through a synthesised attitude, bias removed
    r, p = attitude_for_wind(speed, 0.0, 0.7, cal)
    assert float(_tilt_deg(r - cal.roll_bias_rad, p - cal.pitch_bias_rad)) == pytest.approx(
        tilt_deg, abs=0.3)
    # and the law read forward
    assert float(cal.speed(math.tan(math.radians(tilt_deg)))) == pytest.approx(speed, rel=0.06)


def test_attitude_carries_the_bias_at_zero_wind() -> None:
    cal = WindCalibration(roll_bias_rad=math.radians(0.4), pitch_bias_rad=math.radians(-0.3))
    r, p = attitude_for_wind(0.0, 0.0, 1.0, cal)
    assert float(r) == pytest.approx(cal.roll_bias_rad, abs=1e-12)
    assert float(p) == pytest.approx(cal.pitch_bias_rad, abs=1e-12)
    e, n = wind_from_attitude(r, p, 1.0, cal)
    assert float(e) == 0.0 and float(n) == 0.0


# --- round trip: wind -> attitude -> wind -----------------------------------------------


def test_exact_round_trip_all_directions_yaws_speeds() -> None:
    cal = WindCalibration(roll_bias_rad=math.radians(0.3), pitch_bias_rad=math.radians(-0.2))
    for d in DIRECTIONS_DEG:
        for yaw in np.radians(YAWS_DEG):
            for s in SPEEDS:
                we, wn = _toward(s, d)
                r, p = attitude_for_wind(we, wn, yaw, cal)
                e, n = wind_from_attitude(r, p, yaw, cal)
                assert float(e) == pytest.approx(we, abs=1e-9), (d, yaw, s)
                assert float(n) == pytest.approx(wn, abs=1e-9), (d, yaw, s)
                est = hover_wind([0.0, 1.0], [r, r], [p, p], [yaw, yaw], cal)
                assert est.east_mps == pytest.approx(we, abs=1e-9)
                assert est.north_mps == pytest.approx(wn, abs=1e-9)


def test_noisy_hover_round_trip_bounded() -> None:
    """40 samples with 0.2 deg (1 sigma) roll and pitch noise each. Bounds: for speeds >= 1
    m/s, speed within 10% + 0.2 m/s and direction within 5 deg; below 1 m/s the speed within
    0.3 m/s (the tilt law's exponent p < 1 amplifies tiny tilts, so residual noise of ~0.03
    deg reads as ~0.1-0.2 m/s near calm)."""
    cal = WindCalibration(roll_bias_rad=math.radians(0.3), pitch_bias_rad=math.radians(-0.2))
    rng = np.random.default_rng(20240601)
    m, noise = 40, math.radians(0.2)
    t = np.arange(m) * 0.5
    worst_dir = 0.0
    for d in DIRECTIONS_DEG:
        for yaw in np.radians(YAWS_DEG):
            yaws = np.full(m, yaw)
            for s in SPEEDS:
                we, wn = _toward(s, d)
                r, p = attitude_for_wind(np.full(m, we), np.full(m, wn), yaws, cal)
                r = r + noise * rng.standard_normal(m)
                p = p + noise * rng.standard_normal(m)
                est = hover_wind(t, r, p, yaws, cal)
                assert est is not None and est.n_used == m and est.n_rejected == 0
                assert est.t_s == pytest.approx(t.mean())
                if s >= 1.0:
                    assert abs(est.speed_mps - s) <= 0.1 * s + 0.2, (d, yaw, s, est)
                    toward = math.degrees(math.atan2(est.east_mps, est.north_mps))
                    err = abs(_angle_diff_deg(toward, d))
                    worst_dir = max(worst_dir, err)
                    assert err <= 5.0, (d, yaw, s, est)
                else:
                    assert abs(est.speed_mps - s) <= 0.3, (d, yaw, s, est)
    assert worst_dir > 0.0  # the noise did reach the estimate


def test_averaging_reduces_error() -> None:
    """The hover average's error shrinks roughly like 1/sqrt(n): 400 samples beat 4."""
    cal = WindCalibration()
    rng = np.random.default_rng(5)
    we, wn = _toward(2.0, 130.0)

    def rms_error(m: int) -> float:
        errs = []
        for _ in range(200):
            r, p = attitude_for_wind(np.full(m, we), np.full(m, wn), np.zeros(m), cal)
            r = r + math.radians(0.5) * rng.standard_normal(m)
            p = p + math.radians(0.5) * rng.standard_normal(m)
            est = hover_wind(np.arange(m), r, p, np.zeros(m), cal)
            errs.append(math.hypot(est.east_mps - we, est.north_mps - wn))
        return float(np.sqrt(np.mean(np.square(errs))))

    few, many = rms_error(4), rms_error(400)
    assert many < few / 5  # sqrt(100) = 10 expected; 5 leaves room for sampling spread


# --- rejection --------------------------------------------------------------------------


def _clean_hover(cal, we, wn, yaw, m, rng, noise_deg=0.2):
    r, p = attitude_for_wind(np.full(m, we), np.full(m, wn), np.full(m, yaw), cal)
    return (r + math.radians(noise_deg) * rng.standard_normal(m),
            p + math.radians(noise_deg) * rng.standard_normal(m))


def test_accelerating_samples_rejected() -> None:
    cal = WindCalibration()
    rng = np.random.default_rng(11)
    we, wn = _toward(3.0, 250.0)
    yaw = math.radians(30)
    r, p = _clean_hover(cal, we, wn, yaw, 40, rng)
    # 12 samples of a vehicle braking: ~22 deg of tilt (under max_tilt), the "wrong" way, at 2 m/s^2
    fr, fp = attitude_for_wind(*_toward(8.0, 70.0), yaw, cal)
    fr, fp = np.full(12, float(fr)), np.full(12, float(fp))
    assert float(_tilt_deg(fr[0], fp[0])) > 15
    rr, pp = np.concatenate([r, fr]), np.concatenate([p, fp])
    yaws = np.full(52, yaw)
    accel = np.concatenate([np.full(40, 0.1), np.full(12, 2.0)])
    t = np.arange(52) * 0.5
    clean = hover_wind(t[:40], r, p, yaws[:40], cal)
    est = hover_wind(t, rr, pp, yaws, cal, accel_mps2=accel, max_accel_mps2=0.5)
    assert est.n_used == 40 and est.n_rejected == 12
    assert est.east_mps == pytest.approx(clean.east_mps, abs=1e-12)
    assert est.north_mps == pytest.approx(clean.north_mps, abs=1e-12)
    assert math.hypot(est.east_mps - we, est.north_mps - wn) < 0.3
    # control: without the acceleration gate the same samples do bias the estimate
    biased = hover_wind(t, rr, pp, yaws, cal)
    assert biased.n_rejected == 0
    assert math.hypot(biased.east_mps - we, biased.north_mps - wn) > 1.0
    # an unknown (NaN) acceleration is not trusted
    accel_nan = accel.copy()
    accel_nan[:5] = np.nan
    assert hover_wind(t, rr, pp, yaws, cal, accel_mps2=accel_nan).n_rejected == 17


def test_implausible_tilts_and_nonfinite_rejected() -> None:
    cal = WindCalibration()
    rng = np.random.default_rng(12)
    we, wn = _toward(2.0, 10.0)
    r, p = _clean_hover(cal, we, wn, 0.0, 30, rng)
    bad_r = np.array([math.radians(50), math.radians(-45), np.nan, 0.0])
    bad_p = np.array([0.0, math.radians(10), 0.0, math.radians(60)])
    rr, pp = np.concatenate([r, bad_r]), np.concatenate([p, bad_p])
    yaws = np.zeros(34)
    est = hover_wind(np.arange(34), rr, pp, yaws, cal, max_tilt_rad=math.radians(35))
    clean = hover_wind(np.arange(30), r, p, yaws[:30], cal)
    assert est.n_used == 30 and est.n_rejected == 4
    assert (est.east_mps, est.north_mps) == pytest.approx((clean.east_mps, clean.north_mps))
    # a looser limit lets the 45 and 50 deg samples in (the 60 deg one still out)
    loose = hover_wind(np.arange(34), rr, pp, yaws, cal, max_tilt_rad=math.radians(55))
    assert loose.n_used == 32
    # nothing plausible at all -> None
    assert hover_wind(np.arange(4), bad_r, bad_p, np.zeros(4), cal,
                      max_tilt_rad=math.radians(35)) is None


# --- calibration fitting --------------------------------------------------------------------


TRUE_CAL = WindCalibration(k=12.0, p=0.85, roll_bias_rad=math.radians(0.37),
                           pitch_bias_rad=math.radians(-0.22))


def test_fit_calibration_with_calm_hovers_exact() -> None:
    cal = fit_calibration(*calibration_hovers(TRUE_CAL, 20, 3, seed=1))
    assert cal.k == pytest.approx(12.0, rel=1e-9)
    assert cal.p == pytest.approx(0.85, rel=1e-9)
    assert math.degrees(cal.roll_bias_rad) == pytest.approx(0.37, abs=1e-9)
    assert math.degrees(cal.pitch_bias_rad) == pytest.approx(-0.22, abs=1e-9)


def test_fit_calibration_with_calm_hovers_noisy() -> None:
    """0.02 deg noise on the hover means: bias within 0.03 deg, k within 2%, p within 0.01."""
    cal = fit_calibration(*calibration_hovers(TRUE_CAL, 20, 3, seed=2, noise_deg=0.02))
    assert cal.k == pytest.approx(12.0, rel=0.02)
    assert cal.p == pytest.approx(0.85, abs=0.01)
    assert math.degrees(cal.roll_bias_rad) == pytest.approx(0.37, abs=0.03)
    assert math.degrees(cal.pitch_bias_rad) == pytest.approx(-0.22, abs=0.03)


def test_fit_calibration_without_calm_hovers() -> None:
    """The bias is found by a 0.1 deg grid search: within half a step (0.05 deg) plus
    rounding; k within 2% and p within 0.01 follow from that small bias error."""
    cal = fit_calibration(*calibration_hovers(TRUE_CAL, 24, 0, seed=3))
    assert math.degrees(cal.roll_bias_rad) == pytest.approx(0.37, abs=0.051)
    assert math.degrees(cal.pitch_bias_rad) == pytest.approx(-0.22, abs=0.051)
    assert cal.k == pytest.approx(12.0, rel=0.02)
    assert cal.p == pytest.approx(0.85, abs=0.01)
    # the fitted law predicts the true speeds
    tans = np.tan(np.radians([2.0, 5.0, 10.0, 20.0]))
    np.testing.assert_allclose(cal.speed(tans), TRUE_CAL.speed(tans), rtol=0.03)


def test_fit_calibration_needs_two_windy_hovers() -> None:
    r, p, yaw, we, wn = calibration_hovers(TRUE_CAL, 1, 4, seed=4)
    with pytest.raises(ValueError, match="two hovers"):
        fit_calibration(r, p, yaw, we, wn)


# --- table calibration ----------------------------------------------------------------------


TABLE_TILT_DEG = [0.0, 3.0, 8.0, 15.0, 25.0]
TABLE_SPEED = [0.0, 1.5, 4.0, 6.5, 9.0]


def _table_cal() -> WindCalibration:
    cfg = config_from_dict({"wind": {"table_tilt_deg": TABLE_TILT_DEG,
                                     "table_speed_mps": TABLE_SPEED,
                                     "roll_bias_deg": 0.0}})
    return WindCalibration.from_config(cfg.wind)


def test_table_calibration_interpolates_monotonically() -> None:
    cal = _table_cal()
    np.testing.assert_allclose(cal.speed(np.tan(np.radians(TABLE_TILT_DEG))), TABLE_SPEED,
                               atol=1e-12)
    dense = np.tan(np.radians(np.linspace(0.0, 30.0, 3001)))
    s = cal.speed(dense)
    assert np.all(np.diff(s) >= 0)
    # linear in tan(tilt) between entries: the midpoint gives the mean speed
    mid = 0.5 * (math.tan(math.radians(3.0)) + math.tan(math.radians(8.0)))
    assert float(cal.speed(mid)) == pytest.approx(2.75, abs=1e-9)
    # held at the last entry beyond the table
    assert float(cal.speed(math.tan(math.radians(30.0)))) == pytest.approx(9.0)
    # the inverse undoes it
    for v in (0.7, 2.0, 5.2, 8.9):
        assert float(cal.speed(cal.tan_tilt(v))) == pytest.approx(v, abs=1e-9)


def test_table_calibration_round_trips_through_hover() -> None:
    cal = _table_cal()
    for d in (0.0, 95.0, 220.0, 345.0):
        we, wn = _toward(5.0, d)
        r, p = attitude_for_wind(np.full(3, we), np.full(3, wn), np.full(3, 0.4), cal)
        est = hover_wind(np.arange(3), r, p, np.full(3, 0.4), cal)
        assert (est.east_mps, est.north_mps) == pytest.approx((we, wn), abs=1e-9)


# --- WindSeries --------------------------------------------------------------------------


def _from(speed: float, from_deg: float) -> tuple[float, float]:
    """Wind vector (toward) of a wind blowing FROM from_deg."""
    return _toward(speed, from_deg + 180.0)


def test_series_turns_through_north_not_south() -> None:
    e0, n0 = _from(3.0, 350.0)
    e1, n1 = _from(3.0, 10.0)
    ws = WindSeries.from_samples([100.0, 200.0], [e0, e1], [n0, n1])
    e, n = ws(150.0)
    assert abs(_angle_diff_deg(from_direction_deg(e, n), 0.0)) < 1e-9
    # component interpolation: the midpoint's speed is 3 cos(10 deg), not 3 and not ~0
    assert math.hypot(e, n) == pytest.approx(3.0 * math.cos(math.radians(10.0)), rel=1e-9)
    for t in np.linspace(100.0, 200.0, 21):
        f = from_direction_deg(*ws(float(t)))
        assert abs(_angle_diff_deg(f, 0.0)) <= 10.0 + 1e-9


def test_series_holds_ends_and_sorts() -> None:
    ws = WindSeries.from_samples([30.0, 10.0, 20.0, np.nan], [3.0, 1.0, 2.0, 9.0],
                                 [-3.0, -1.0, -2.0, 9.0])
    np.testing.assert_array_equal(ws.t_s, [10.0, 20.0, 30.0])
    assert ws(-1000.0) == (1.0, -1.0)
    assert ws(10.0) == (1.0, -1.0)
    assert ws(15.0) == pytest.approx((1.5, -1.5))
    assert ws(1e6) == (3.0, -3.0)
    assert ws.max_speed() == pytest.approx(math.hypot(3.0, 3.0))
    later = ws.appended(5.0, 0.0, 4.0)
    assert later(0.0) == (0.0, 4.0) and later(7.5) == pytest.approx((0.5, 1.5))
    assert ws(0.0) == (1.0, -1.0)  # the original is unchanged


def test_empty_series_is_calm() -> None:
    ws = WindSeries.from_samples([], [], [])
    assert ws(12.0) == (0.0, 0.0) and ws.max_speed() == 0.0


# --- meteorological direction ----------------------------------------------------------


@pytest.mark.parametrize("east,north,from_deg", [
    (0.0, -2.0, 0.0),    # toward south = from north
    (-2.0, 0.0, 90.0),   # toward west = from east
    (0.0, 2.0, 180.0),   # toward north = from south
    (2.0, 0.0, 270.0),   # toward east = from west
    (1.0, 1.0, 225.0),   # toward north-east = from south-west
])
def test_from_direction_convention(east, north, from_deg) -> None:
    assert from_direction_deg(east, north) == pytest.approx(from_deg, abs=1e-9)
    est = WindEstimate(0.0, east, north, 1, 0)
    assert est.from_direction_deg == pytest.approx(from_deg, abs=1e-9)
    assert est.speed_mps == pytest.approx(math.hypot(east, north))


def test_from_direction_in_range_near_north() -> None:
    e, n = _from(1.0, 359.9)
    assert 359.0 < from_direction_deg(e, n) < 360.0
    e, n = _from(1.0, 0.1)
    assert 0.0 <= from_direction_deg(e, n) < 1.0


def test_tracker_windows_cover_time_and_hold_over_gaps():
    """Windows tile the clock with no gaps; the gap without a usable sample repeats the last
    value, marked 'held' (so a history replayed from the log is the one used in flight).
    The first 1.5 s are not usable: 0.5 s to measure the rates, then settle_s 1 s."""
    from agent.science.wind import WindTracker

    cal = WindCalibration()
    tr = WindTracker(cal, window_s=5.0, settle_s=1.0, baseline_s=0.5)
    r, p = attitude_for_wind(3.0, 0.0, 0.0, cal)
    for k in range(20):  # samples over [0, 10) s
        tr.add(0.5 * k, float(r), float(p), 0.0, 0.0, 0.0)
    out = tr.close(17.0, partial=True)  # [0,5) [5,10) data; [10,17) none
    assert [(a, b) for a, b, _ in out] == [(0.0, 5.0), (5.0, 10.0), (10.0, 17.0)]
    assert [w.source for _, _, w in out] == ["attitude", "attitude", "held"]
    assert [w.kind for _, _, w in out] == ["hover", "hover", "held"]
    # the window removes the 0.15 deg roll bias to first order: 1 mm/s at 3 m/s
    assert all(abs(w.east_mps - 3.0) < 2e-3 and abs(w.north_mps) < 1e-9 for _, _, w in out)
    assert [w.n_used for _, _, w in out] == [7, 10, 0]


def test_calm_debiased_speed_is_unbiased_for_noise_and_keeps_direction() -> None:
    """A measured 2-D wind with noise sd per component: the debiased speed squared is an
    unbiased estimate of |w|^2 (mean over draws), the direction is the measured one, a wind
    within its noise is 0 and a strong one barely changes."""
    from agent.science.wind import calm_debiased

    rng = np.random.default_rng(4)
    sd = 0.15
    for true in [(0.0, 0.0), (0.3, 0.0), (1.0, -1.0)]:
        m = np.asarray(true) + sd * rng.standard_normal((20000, 2))
        d = np.array([calm_debiased(e, n, sd) for e, n in m])
        # E|debiased|^2 = E max(0, |m|^2 - 2 sd^2): unbiased where the max is rarely active
        if math.hypot(*true) >= 1.0:
            assert np.mean(np.sum(d**2, axis=1)) == pytest.approx(np.hypot(*true) ** 2,
                                                                   rel=0.01)
        moved = np.hypot(*d.T) > 0
        cross = m[moved, 0] * d[moved, 1] - m[moved, 1] * d[moved, 0]
        assert np.allclose(cross, 0.0, atol=1e-12)  # same direction
    assert calm_debiased(0.2, 0.05, sd) == (0.0, 0.0)
    e, n = calm_debiased(2.5, 0.0, sd)
    assert n == 0.0 and e == pytest.approx(2.5 * math.sqrt(1 - 2 * sd**2 / 2.5**2))
    assert calm_debiased(0.2, 0.05, 0.0) == (0.2, 0.05)


def test_calm_air_plume_located_with_a_wind_within_its_noise() -> None:
    """Calm air, a continuous point source: the truth is 2-D diffusion, c(r, t) =
    Q / (4 pi D) E1(r^2 / (4 D t)) (t since the leak began). The attitude wind reads
    0.2 m/s toward north in every window (a bias left after the fit, within sqrt(2) of the
    0.2 m/s noise). Fed to the model as measured, it skews the modelled plume north and
    the estimate lands south of the source; debiased for the noise it is calm and the
    estimate is the source's cell."""
    from scipy.special import exp1

    from agent.io.measurements import Measurements
    from agent.science.wind import calm_debiased
    from agent.search import estimate
    from tests.helpers import make_cfg

    cfg = make_cfg(model={"spinup_s": 300.0, "cell_m": 1.0, "candidate_spacing_m": 1.0},
                   sensor={"ambient": 420.0})
    src, q, d = (20.5, 20.5), 800.0, cfg.model.diffusivity_m2ps
    rng = np.random.default_rng(0)
    hovers = [(e, n) for e in (8.0, 20.0, 32.0) for n in (8.0, 20.0, 32.0)]
    t, east, north = [], [], []
    for k, (e, n) in enumerate(hovers):
        ts = 20.0 * k + np.arange(0.0, 15.0, 0.5)
        t += list(ts)
        east += [e] * ts.size
        north += [n] * ts.size
    t, east, north = (np.asarray(x) for x in (t, east, north))
    r2 = np.maximum((east - src[0]) ** 2 + (north - src[1]) ** 2, 0.25)
    c = q / (4 * math.pi * d) * exp1(r2 / (4 * d * (t - t[0] + 300.0)))
    gas = 420.0 + c * (1 + 0.1 * rng.standard_normal(t.size)) + 2.0 * rng.standard_normal(t.size)
    meas = Measurements(t_s=t, east_m=east, north_m=north, gas=gas)
    edges = np.arange(t[0], t[-1] + 5.0, 5.0)

    def located(wind: tuple[float, float]) -> tuple[float, float]:
        series = WindSeries.from_samples(np.repeat(edges, 2)[1:-1],
                                         [wind[0]] * (2 * edges.size - 2),
                                         [wind[1]] * (2 * edges.size - 2))
        _, post = estimate(cfg, meas, series)
        return post.map_east_m - src[0], post.map_north_m - src[1]

    measured = (0.0, 0.2)
    de, dn = located(measured)
    assert dn < -2.0  # upwind of the source: the modelled plume was blown north
    de, dn = located(calm_debiased(*measured, cfg.wind.noise_mps))
    assert math.hypot(de, dn) <= 1.0
