"""Numba kernels of `agent.science.sensor_response`; `sensor_response_reference` holds
the plain-Python versions with the same names, signatures and arithmetic."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _regime(y0: float, u0: float, s: float, h: float, tau: float, u1: float
            ) -> float:
    if tau <= 0.0:
        return u1
    return u1 - s * tau + (y0 - u0 + s * tau) * math.exp(-h / tau)


@njit(cache=True)
def advance(y0: float, u0: float, u1: float, h: float, rise: float, decay: float) -> float:
    """`sensor_response_reference.advance`: one interval, the input linear u0 -> u1."""
    if h <= 0.0:
        return y0
    s = (u1 - u0) / h
    e0 = u0 - y0
    if e0 > 0.0 or (e0 == 0.0 and s > 0.0):
        tau, other, up = rise, decay, True
    elif e0 < 0.0 or s < 0.0:
        tau, other, up = decay, rise, False
    else:
        return u1
    opposite = (s < 0.0) if up else (s > 0.0)
    if not opposite:
        return _regime(y0, u0, s, h, tau, u1)
    t_x = 0.0 if tau <= 0.0 else tau * math.log1p(abs(e0) / (abs(s) * tau))
    if t_x >= h:
        return _regime(y0, u0, s, h, tau, u1)
    u_x = u0 + s * t_x
    return _regime(u_x, u_x, s, h - t_x, other, u1)


@njit(cache=True)
def respond_rows(t: np.ndarray, u: np.ndarray, y: np.ndarray, u_prev: np.ndarray,
                 t_prev: float, rise: float, decay: float, out: np.ndarray) -> float:
    """`sensor_response_reference.respond_rows`: the m inputs one after another (a
    thread pool costs more than it gains at these sizes on a loaded machine)."""
    p, m = u.shape
    for j in range(m):
        yj, uj, tp = y[j], u_prev[j], t_prev
        for i in range(p):
            yj = advance(yj, uj, u[i, j], t[i] - tp, rise, decay)
            uj = u[i, j]
            tp = t[i]
            out[i, j] = yj
        y[j], u_prev[j] = yj, uj
    return t[p - 1] if p else t_prev
