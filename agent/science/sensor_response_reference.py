"""Plain-Python reference of `sensor_response_kernels` (same names, signatures and
arithmetic, one value at a time): the tests' oracle."""

from __future__ import annotations

import math

import numpy as np


def _regime(y0: float, u0: float, s: float, h: float, tau: float, u1: float
            ) -> float:
    """y(h) of dy/dt = (u - y) / tau, u(t) = u0 + s t (u1 = u(h)), from y(0) = y0 (tau 0:
    y = u)."""
    if tau <= 0.0:
        return u1
    return u1 - s * tau + (y0 - u0 + s * tau) * math.exp(-h / tau)


def advance(y0: float, u0: float, u1: float, h: float, rise: float, decay: float) -> float:
    """The asymmetric first-order response over one interval of h s with the input linear
    from u0 to u1: the reading rises toward the input with time constant `rise` while the
    input is above it, decays with `decay` while below; the regime switches at most once
    in the interval (where the error u - y crosses 0), handled exactly."""
    if h <= 0.0:
        return y0
    s = (u1 - u0) / h
    e0 = u0 - y0
    if e0 > 0.0 or (e0 == 0.0 and s > 0.0):
        tau, other, up = rise, decay, True
    elif e0 < 0.0 or s < 0.0:
        tau, other, up = decay, rise, False
    else:
        return u1  # on the input, which is constant
    opposite = (s < 0.0) if up else (s > 0.0)
    if not opposite:  # the error keeps its sign: one regime
        return _regime(y0, u0, s, h, tau, u1)
    # the error u - y = s tau + (e0 - s tau) exp(-t / tau) reaches 0 at t_x
    t_x = 0.0 if tau <= 0.0 else tau * math.log1p(abs(e0) / (abs(s) * tau))
    if t_x >= h:
        return _regime(y0, u0, s, h, tau, u1)
    u_x = u0 + s * t_x  # y = u there; then the other regime (the error follows s)
    return _regime(u_x, u_x, s, h - t_x, other, u1)


def respond_rows(t: np.ndarray, u: np.ndarray, y: np.ndarray, u_prev: np.ndarray,
                 t_prev: float, rise: float, decay: float, out: np.ndarray) -> float:
    """Advance the state y (m,) (the reading of each of m inputs, whose last input was
    u_prev (m,) at t_prev) through the inputs u (p, m) at the times t (p,), the input
    linear between samples; out (p, m) := the reading at each time; y and u_prev updated
    in place. Returns the last time."""
    for i in range(t.shape[0]):
        h = t[i] - t_prev
        for j in range(u.shape[1]):
            y[j] = advance(y[j], u_prev[j], u[i, j], h, rise, decay)
            u_prev[j] = u[i, j]
            out[i, j] = y[j]
        t_prev = t[i]
    return t_prev
