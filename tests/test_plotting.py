"""Tests for agent.io.plotting.plot_map: writes a valid PNG with all and with minimal inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.io.plotting import plot_map

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _grid(n_east: int = 40, n_north: int = 25):
    ee = np.linspace(0.0, 200.0, n_east + 1)
    ne = np.linspace(-50.0, 75.0, n_north + 1)
    ce, cn = np.meshgrid(0.5 * (ee[:-1] + ee[1:]), 0.5 * (ne[:-1] + ne[1:]))
    post = np.exp(-((ce - 120.0) ** 2 + (cn - 10.0) ** 2) / (2 * 15.0**2))
    post /= post.sum()
    return ee, ne, post


def _mask95(post: np.ndarray) -> np.ndarray:
    order = np.argsort(post, axis=None)[::-1]
    csum = np.cumsum(post.ravel()[order])
    mask = np.zeros(post.size, dtype=bool)
    mask[order[: int(np.searchsorted(csum, 0.95)) + 1]] = True
    return mask.reshape(post.shape)


def _check_png(p: Path) -> None:
    data = p.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > 10_000  # a real rendered figure, not an empty stub


def test_all_options(tmp_path: Path) -> None:
    ee, ne, post = _grid()
    rng = np.random.default_rng(1)
    path = np.column_stack([np.linspace(10, 190, 80), 30 * np.sin(np.linspace(0, 6, 80))])
    k = 60
    idx = np.linspace(0, 79, k).astype(int)
    me, mn = path[idx, 0], path[idx, 1]
    gas = rng.normal(0, 1, k)
    gas[5] = np.nan
    wind = (np.linspace(0, 300, k), rng.normal(2.0, 0.3, k), rng.normal(-1.0, 0.3, k))
    wind[1][3] = np.nan
    out = tmp_path / "sub" / "map.png"
    plot_map(out, east_edges=ee, north_edges=ne, posterior=post, site_east=(0, 200),
             site_north=(-50, 75), meas_east=me, meas_north=mn, meas_gas=gas, wind=wind,
             map_en=(118.0, 11.0), truth_en=(120.0, 10.0), path_en=path,
             waypoints_en=path[::10], credible95_mask=_mask95(post), title="all options")
    _check_png(out)


def test_only_posterior(tmp_path: Path) -> None:
    ee, ne, post = _grid()
    out = tmp_path / "map.png"
    plot_map(out, east_edges=ee, north_edges=ne, posterior=post, site_east=(0, 200),
             site_north=(-50, 75))
    _check_png(out)


def test_wind_series_not_per_reading_and_edge_cases(tmp_path: Path) -> None:
    ee, ne, post = _grid(10, 8)
    mask = np.zeros_like(post, dtype=bool)
    mask[:, :3] = True  # touches the grid edge
    out = tmp_path / "map.png"
    plot_map(out, east_edges=ee, north_edges=ne, posterior=np.zeros_like(post),
             site_east=(0, 200), site_north=(-50, 75), meas_east=[50.0, 60.0],
             meas_north=[0.0, 5.0], wind=([0.0, 1.0, 2.0], [1.0, 1.5, 2.0], [0.0, 0.1, 0.2]),
             credible95_mask=mask, waypoints_en=np.empty((0, 2)), path_en=np.empty((0, 2)))
    _check_png(out)
    plot_map(out, east_edges=ee, north_edges=ne, posterior=post, site_east=(0, 200),
             site_north=(-50, 75), wind=(np.array([]), np.array([]), np.array([])),
             credible95_mask=np.zeros_like(mask))
    _check_png(out)


def test_shape_mismatch_raises(tmp_path: Path) -> None:
    ee, ne, post = _grid()
    with pytest.raises(ValueError):
        plot_map(tmp_path / "x.png", east_edges=ee, north_edges=ne, posterior=post.T,
                 site_east=(0, 200), site_north=(-50, 75))
