"""Hover wind from settled attitude only (issue 10, item 4).

A synthetic vehicle (tests/wind_flight.py: its own drag/thrust airframe and position
controller, not the agent's tilt law) brakes with tilt on arrival and overshoots before it
settles. Readings start at arrival (within the arrival tolerance, still braking), as in the
mission. The wind paired with each reading is the mission's: each tracker window's value
held over the window. Truth: the constant wind the vehicle flew in.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.io.config import ConfigError, config_from_dict
from agent.science.wind import WindCalibration, WindTracker
from tests.wind_flight import Airframe, fly, reading_winds, run_tracker

WAYPOINTS = [(30, 0), (30, 30), (0, 10), (20, -20), (-10, -5)]
WIND = (3.0, 1.0)
# the agent's law equals the airframe's steady-state law: the only error left is the transient
CAL = WindCalibration(k=15.3, p=0.73, roll_bias_rad=0.0)
UNGATED = dict(settle_speed_mps=0.0, max_tilt_rate_rad_s=math.inf, settle_s=0.0,
               baseline_s=0.1)  # acceleration between successive samples only, as before


def _errors(flight, tracker) -> list[np.ndarray]:
    wins = run_tracker(flight, tracker)
    return [np.hypot(*(reading_winds(wins, t) - np.asarray(flight.wind)).T)
            for t in flight.readings(1.0)]


@pytest.mark.parametrize("seed", [0, 1])
def test_hover_readings_get_the_settled_wind_not_the_braking_transient(seed) -> None:
    """Before (no settle gate): the first readings of a hover are paired with windows that
    hold braking samples (tilt = deceleration / g on top of the drag): over 1 m/s wrong at
    the start of most hovers, ~13-19% of all readings (SITL showed 12-14%). After: every
    reading within 0.2 m/s (measured <= 0.06 m/s), with 0.2 deg attitude noise."""
    flight = fly(WAYPOINTS, wind=WIND, airframe=Airframe(K=15.3, P=0.73), speed=5.0,
                 att_noise_deg=0.2, seed=seed)
    before = _errors(flight, WindTracker(CAL, **UNGATED))
    first = [float(e[:3].max()) for e in before]
    assert sum(f > 1.0 for f in first) >= 3, first
    allb = np.concatenate(before)
    assert np.mean(allb > 1.0) >= 0.1
    after = _errors(flight, WindTracker(CAL))  # the defaults of the wind: config section
    worst = float(np.concatenate(after).max())
    assert worst <= 0.2, [np.round(e, 2) for e in after]


def test_readings_are_paired_with_hover_windows_sampled_after_the_stop() -> None:
    """Every window a hover's readings fall in is a hover window whose samples were taken
    after the vehicle stopped and settled (their mean time is past the stop + settle_s), or
    a held one (a noise-rejected tail) repeating such a window's value."""
    flight = fly(WAYPOINTS, wind=WIND, speed=5.0, seed=2)
    wins = run_tracker(flight, WindTracker(CAL, settle_s=1.0))
    for (t_arr, t_stop, _, _), times in zip(flight.hovers, flight.readings(), strict=True):
        assert t_arr < t_stop  # readings do start while braking
        used = [w for a, b, w in wins if a < times[-1] and b > times[0]]
        hover = [w for w in used if w.kind == "hover"]
        assert hover and all(w.t_s > t_stop + 1.0 for w in hover)
        values = {(w.east_mps, w.north_mps) for w in hover}
        assert all(w.kind == "held" and (w.east_mps, w.north_mps) in values
                   for w in used if w.kind != "hover")
    # and the legs gave transit windows (steady cruise) with the right wind too
    legs = [w for _, _, w in wins if w.kind == "transit"]
    assert len(legs) >= len(WAYPOINTS)
    assert all(math.hypot(w.east_mps - WIND[0], w.north_mps - WIND[1]) < 0.3 for w in legs)


def test_an_unsettled_hover_holds_the_last_wind() -> None:
    """A vehicle that never settles (overshoot oscillating for the whole hover) gives no
    hover sample: its readings get the last steady wind, marked held, not a transient one."""
    flight = fly([(30, 0)], wind=WIND, speed=5.0, overshoot_mps=1.0, settle_tau_s=1e6,
                 hover_s=8.0, seed=3)
    wins = run_tracker(flight, WindTracker(CAL))
    _, t_stop, _, _ = flight.hovers[0]
    after_stop = [w for a, b, w in wins if b > t_stop + 0.5]
    assert after_stop and all(w.kind == "held" for w in after_stop)
    assert all(math.hypot(w.east_mps - WIND[0], w.north_mps - WIND[1]) < 0.3
               for w in after_stop)


@pytest.mark.parametrize("key,value,needle", [
    ("settle_speed_mps", 0.0, "> 0"), ("settle_tilt_rate_dps", -1.0, "> 0"),
    ("settle_s", 31.0, "<= 30"), ("self_calibrate", "yes", "true or false"),
    ("calibration_leg_m", 1.0, ">= 3")])
def test_settle_and_calibration_keys_are_validated(key, value, needle) -> None:
    with pytest.raises(ConfigError) as e:
        config_from_dict({"wind": {key: value}})
    assert f"wind.{key}" in str(e.value) and needle in str(e.value)


def test_settle_keys_defaults() -> None:
    w = config_from_dict({}).wind
    assert (w.settle_speed_mps, w.settle_tilt_rate_dps, w.settle_s) == (0.3, 3.0, 1.0)
    # the in-flight fit is flown with by default (issue 15); the start pattern is opt-in
    assert w.self_calibrate is True and w.calibration_pattern is False
