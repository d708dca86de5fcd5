"""The sensor's first-order response (agent.science.sensor_response) against analytic
solutions, and its numba kernel against the plain-Python reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.io.config import ConfigError, config_from_dict
from agent.science.sensor_response import (
    ResponseFilter,
    SensorResponse,
    fill_path,
    respond,
)

MOX = SensorResponse(3.0, 16.0)
BACKENDS = ("numba", "python")


@pytest.mark.parametrize("backend", BACKENDS)
def test_step_up_rises_with_the_rise_time_constant(backend):
    t = np.linspace(0.0, 20.0, 81)
    y = respond(t, np.ones_like(t), MOX, y0=0.0, backend=backend)
    np.testing.assert_allclose(y, 1.0 - np.exp(-t / 3.0), rtol=0, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_step_down_decays_with_the_decay_time_constant(backend):
    t = np.linspace(0.0, 60.0, 31)
    y = respond(t, np.zeros_like(t), MOX, y0=1.0, backend=backend)
    np.testing.assert_allclose(y, np.exp(-t / 16.0), rtol=0, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_ramp_is_followed_exactly_even_at_coarse_samples(backend):
    """u = s t from y(0) = 0: y = s (t - tau (1 - exp(-t / tau))), exact for any step."""
    s, tau = 2.0, 3.0
    t = np.array([0.0, 0.7, 2.0, 5.0, 9.0, 20.0])  # uneven and coarse
    y = respond(t, s * t, MOX, y0=0.0, backend=backend)
    np.testing.assert_allclose(y, s * (t - tau * (1.0 - np.exp(-t / tau))), atol=1e-12)


def test_equal_time_constants_give_the_linear_filter_gain_and_phase():
    """rise = decay = tau: a linear first-order filter; a sinusoid of angular frequency w
    comes out with gain 1 / sqrt(1 + (w tau)^2) and phase lag atan(w tau)."""
    tau, w = 4.0, 2 * math.pi / 10.0
    t = np.arange(0.0, 120.0, 0.01)
    y = respond(t, np.sin(w * t), SensorResponse(tau, tau), y0=0.0)
    gain, lag = 1.0 / math.hypot(1.0, w * tau), math.atan(w * tau)
    late = t > 10 * tau  # the transient exp(-t / tau) has died
    np.testing.assert_allclose(y[late], gain * np.sin(w * t[late] - lag), atol=2e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_zero_time_constants_are_the_identity(backend):
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.0, 1.0, 50))
    u = rng.normal(size=(50, 7))
    np.testing.assert_array_equal(respond(t, u, SensorResponse(), backend=backend), u)


def test_an_instant_rise_follows_every_increase_and_decays_slowly():
    t = np.arange(0.0, 30.0, 1.0)
    u = np.where(t < 10, t, 0.0)  # rises, then drops to 0
    y = respond(t, u, SensorResponse(0.0, 5.0), y0=0.0)
    np.testing.assert_allclose(y[:10], u[:10], atol=1e-12)
    # from t = 9 the input falls linearly to 0 at t = 10 and stays: decay below it
    assert np.all(np.diff(y[10:]) < 0) and y[-1] > 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_piecewise_linear_input_gives_the_same_reading_however_it_is_subdivided(backend):
    """The regime switch inside an interval is exact: reading a linear input at its ends
    only equals reading it at 400 points in between."""
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.5, 4.0, 40))
    u = np.abs(rng.normal(0, 5, (40, 3)))
    coarse = respond(t, u, MOX, y0=0.0, backend=backend)
    tf = np.concatenate([np.linspace(a, b, 400, endpoint=False) for a, b in zip(t[:-1], t[1:],
                                                                                 strict=True)]
                        + [t[-1:]])
    uf = np.stack([np.interp(tf, t, u[:, j]) for j in range(3)], axis=1)
    fine = respond(tf, uf, MOX, y0=0.0, backend=backend)
    at = np.searchsorted(tf, t)
    np.testing.assert_allclose(coarse, fine[at], rtol=0, atol=1e-9)


def test_the_numba_kernel_matches_the_reference():
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.0, 2.0, 300))
    u = np.maximum(rng.normal(1, 3, (300, 64)), 0)
    a = respond(t, u, MOX, y0=0.5, backend="numba")
    b = respond(t, u, MOX, y0=0.5, backend="python")
    np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)


def test_the_filter_streamed_in_chunks_equals_one_pass():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.1, 1.0, 100))
    u = np.abs(rng.normal(0, 4, (100, 5)))
    f = ResponseFilter(MOX, 5)
    parts = [f.step(t[a:b], u[a:b]) for a, b in ((0, 1), (1, 37), (37, 37), (37, 100))]
    np.testing.assert_allclose(np.concatenate(parts), respond(t, u, MOX), atol=1e-14)
    with pytest.raises(ValueError, match="before the last"):
        f.step(t[:1], u[:1])


def test_fill_path_keeps_the_given_points_and_bounds_the_step():
    t = np.array([0.0, 0.1, 2.0, 2.0, 5.0])
    e = np.array([0.0, 0.0, 10.0, 10.0, 10.0])
    n = np.zeros(5)
    tt, ee, nn, idx = fill_path(t, e, n, max_step_s=0.25)
    np.testing.assert_array_equal(tt[idx], t)
    np.testing.assert_array_equal(ee[idx], e)
    assert np.diff(tt).max() <= 0.25 + 1e-12 and np.all(np.diff(tt) >= 0)
    leg = (tt > 0.1) & (tt < 2.0)  # straight line, constant speed
    np.testing.assert_allclose(ee[leg], 10.0 * (tt[leg] - 0.1) / 1.9, atol=1e-12)
    # continued from a last point
    tt2, ee2, _, idx2 = fill_path(t[2:], e[2:], n[2:], t_last=0.1, e_last=0.0, n_last=0.0,
                                  max_step_s=0.25)
    np.testing.assert_allclose(tt2, tt[tt > 0.1])
    np.testing.assert_array_equal(tt2[idx2], t[2:])


def test_validation_names_the_field():
    with pytest.raises(ValueError, match="sensor.response.decay_s"):
        SensorResponse(3.0, -1.0)
    with pytest.raises(ConfigError, match="sensor.response.rise_s"):
        config_from_dict({"sensor": {"response": {"rise_s": -3}}})
    with pytest.raises(ConfigError, match="sensor.response.*unknown"):
        config_from_dict({"sensor": {"response": {"tau_s": 3}}})
    cfg = config_from_dict({"sensor": {"response": {"rise_s": 3, "decay_s": 16}}})
    assert SensorResponse.from_config(cfg.sensor) == MOX and not MOX.ideal
    assert SensorResponse.from_config(config_from_dict({}).sensor).ideal
