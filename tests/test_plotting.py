"""Tests for agent.io.plotting: what plot_map and plot_plan draw (data, markers, legend,
layout) and that they write a valid PNG with all and with minimal inputs."""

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
    fig = plot_map(out, east_edges=ee, north_edges=ne, posterior=post, site_east=(0, 200),
                   site_north=(-50, 75), meas_east=me, meas_north=mn, meas_gas=gas, wind=wind,
                   map_en=(118.0, 11.0), truth_en=(120.0, 10.0), path_en=path,
                   waypoints_en=path[::10], credible95_mask=_mask95(post), title="all options")
    _check_png(out)
    ax = fig.axes[0]
    assert ax.get_title() == "all options"
    # the posterior, cell for cell, as the background
    (mesh,) = [c for c in ax.collections if type(c).__name__ == "QuadMesh"]
    assert np.allclose(np.asarray(mesh.get_array()).reshape(post.shape), post)
    # every reading where it was taken, the NaN reading among them (drawn unfilled)
    (readings,) = [c for c in ax.collections if c.get_label() == "_readings"]
    assert np.allclose(readings.get_offsets(), np.column_stack([me, mn]))
    # the flown path and the waypoints as given; MAP and truth at their positions
    assert any(ln.get_xydata().shape == path.shape and np.allclose(ln.get_xydata(), path)
               for ln in ax.lines)
    (squares,) = [ln for ln in ax.lines if ln.get_label() == "_waypoints"]
    assert np.allclose(squares.get_xydata(), path[::10])
    markers = {ln.get_marker(): tuple(ln.get_xydata()[0]) for ln in ax.lines
               if len(ln.get_xydata()) == 1}
    assert markers["X"] == (118.0, 11.0) and markers["*"] == (120.0, 10.0)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "most likely source (118.0, 11.0) m" in texts
    assert "true source (120.0, 10.0) m" in texts


def test_only_posterior(tmp_path: Path) -> None:
    ee, ne, post = _grid()
    out = tmp_path / "map.png"
    fig = plot_map(out, east_edges=ee, north_edges=ne, posterior=post, site_east=(0, 200),
                   site_north=(-50, 75))
    _check_png(out)
    ax = fig.axes[0]
    # the posterior and the site outline only: no readings, path, markers or wind
    assert not [c for c in ax.collections if c.get_label() == "_readings"]
    assert [c.get_label() for c in ax.child_axes] == ["inset_axes"]  # the colour bar
    (site,) = ax.lines
    assert site.get_xydata().min(axis=0).tolist() == [0.0, -50.0]
    assert site.get_xydata().max(axis=0).tolist() == [200.0, 75.0]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["site"]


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


# --- what is drawn: layout rules a reader relies on ------------------------------------------


def _site_grid():
    ee = np.linspace(0.0, 80.0, 41)
    ne = np.linspace(0.0, 80.0, 41)
    ce, cn = np.meshgrid(0.5 * (ee[:-1] + ee[1:]), 0.5 * (ne[:-1] + ne[1:]))
    post = np.exp(-((ce - 40.0) ** 2 + (cn - 30.0) ** 2) / (2 * 6.0**2))
    return ee, ne, post / post.sum()


def _flight_map(tmp_path: Path, wps: np.ndarray, per_reading_wind: bool = False):
    ee, ne, post = _site_grid()
    me, mn = np.repeat(wps[:, 0], 4), np.repeat(wps[:, 1], 4)
    k = me.size if per_reading_wind else 6
    wind = (np.linspace(0.0, 300.0, k), np.full(k, 2.0), np.linspace(-1.0, 1.0, k))
    return plot_map(tmp_path / "map.png", east_edges=ee, north_edges=ne, posterior=post,
                    site_east=(0, 80), site_north=(0, 80), meas_east=me, meas_north=mn,
                    meas_gas=np.linspace(420, 600, me.size), wind=wind, map_en=(40.0, 30.0),
                    path_en=wps, waypoints_en=wps, credible95_mask=_mask95(post))


def _inset(fig):
    ax = fig.axes[0]
    (ins,) = [c for c in ax.child_axes if c.get_label() == "wind inset"]
    return ax, ins


def _covered(fig, ins, pts: np.ndarray) -> np.ndarray:
    """Which data points (k, 2) fall inside the inset as drawn (title, colour bar included)."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    boxes = [ins.get_tightbbox(r)] + [c.get_tightbbox(r) for c in ins.child_axes]
    xy = fig.axes[0].transData.transform(pts)
    return np.array([any(b.contains(x, y) for b in boxes) for x, y in xy])


WPS = np.array([[20, 20], [60, 20], [75, 75], [40, 40], [30, 60]], dtype=float)


def test_readings_drawn_over_the_waypoint_squares(tmp_path: Path) -> None:
    fig = _flight_map(tmp_path, WPS)
    ax = fig.axes[0]
    (readings,) = [c for c in ax.collections if c.get_label() == "_readings"]
    (squares,) = [ln for ln in ax.lines if ln.get_label() == "_waypoints"]
    assert readings.get_zorder() > squares.get_zorder()
    assert np.allclose(readings.get_offsets()[::4], WPS)  # the readings sit on the squares


def test_wind_inset_leaves_every_data_point_visible(tmp_path: Path) -> None:
    """Waypoint 3 and its readings at (75, 75), where the inset used to be."""
    fig = _flight_map(tmp_path, WPS)
    ax, ins = _inset(fig)
    assert not _covered(fig, ins, np.vstack([WPS, [[40.0, 30.0]]])).any()
    # it was moved: not the top-right corner, which holds waypoint 3
    x0, y0 = ins.get_position().x0, ins.get_position().y0
    axb = ax.get_position()
    assert not (x0 > axb.x0 + 0.5 * axb.width and y0 > axb.y0 + 0.5 * axb.height)
    # and explained: arrow colours have a labelled colour bar
    (cbar,) = ins.child_axes
    assert "time" in cbar.get_xlabel()


def test_wind_inset_outside_the_axes_when_no_corner_is_free(tmp_path: Path) -> None:
    corners = np.array([[5, 5], [75, 5], [75, 75], [5, 75], [40, 40]], dtype=float)
    fig = _flight_map(tmp_path, corners)
    ax, ins = _inset(fig)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    assert ins.get_tightbbox(r).x0 > ax.get_window_extent(r).x1
    assert not _covered(fig, ins, corners).any()


def test_legend_lists_only_what_is_drawn(tmp_path: Path) -> None:
    def labels(fig) -> list[str]:
        return [t.get_text() for t in fig.axes[0].get_legend().get_texts()]

    base = ["site", "95% credible", "flown path", "waypoints (numbered)", "readings"]
    got = labels(_flight_map(tmp_path, WPS))
    assert got[:5] == base and got[5].startswith("most likely source") and len(got) == 6
    assert not any("wind" in t for t in got)  # no arrows on the map: none in the legend
    fig = _flight_map(tmp_path, WPS, per_reading_wind=True)
    assert any(t.startswith("wind at the reading") for t in labels(fig))
    assert any(type(c).__name__ == "Quiver" for c in fig.axes[0].collections)


def test_legend_below_the_axes_covers_nothing(tmp_path: Path) -> None:
    fig = _flight_map(tmp_path, WPS)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    ax = fig.axes[0]
    assert ax.get_legend().get_window_extent(r).y1 < ax.get_window_extent(r).y0


def test_plan_png_has_title_home_start_and_a_legend_off_the_fence(tmp_path: Path) -> None:
    from agent.io.config import config_from_dict
    from agent.io.plotting import plot_plan

    cfg = config_from_dict({"site": {"east_m": [0, 80], "north_m": [0, 45]},
                            "flight": {"start_waypoints": [[20, 20], [60, 20], [60, 40]]}})
    out = tmp_path / "plan.png"
    fig = plot_plan(out, cfg)
    _check_png(out)
    ax = fig.axes[0]
    assert "3 waypoints" in ax.get_title()
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    for want in ("search area", "geofence", "start (waypoint 1)", "waypoints (numbered)"):
        assert want in texts
    assert any(t.startswith("home") for t in texts)
    (start,) = [ln for ln in ax.lines if ln.get_label() == "start (waypoint 1)"]
    assert (start.get_xdata()[0], start.get_ydata()[0]) == (20.0, 20.0)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    assert ax.get_legend().get_window_extent(r).y1 < ax.get_window_extent(r).y0
    assert [a.get_text() for a in ax.texts] == ["1", "2", "3"]


# --- what a person reading the map needs (issue 24) -------------------------------------


def test_everything_drawn_is_inside_the_axes(tmp_path: Path) -> None:
    """Waypoints and readings in the fence margin (outside the 0-80 m site) are drawn and
    inside the axes."""
    wps = np.array([[-8.0, 20.0], [60.0, 88.0], [40.0, 40.0]])
    fig = _flight_map(tmp_path, wps)
    ax = fig.axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    (readings,) = [c for c in ax.collections if c.get_label() == "_readings"]
    for e, n in np.vstack([wps, readings.get_offsets()]):
        assert x0 < e < x1 and y0 < n < y1, (e, n)


def test_revisited_waypoints_share_one_label_and_readings_show_in_squares(tmp_path) -> None:
    from agent.io.plotting import waypoint_labels

    wps = np.array([[20.0, 20.0], [60.0, 20.0], [20.3, 19.8], [40.0, 40.0], [60.0, 20.0]])
    assert waypoint_labels(wps) == [((20.0, 20.0), "1, 3"), ((60.0, 20.0), "2, 5"),
                                    ((40.0, 40.0), "4")]
    fig = _flight_map(tmp_path, wps)
    ax = fig.axes[0]
    labels = sorted(t.get_text() for t in ax.texts)
    assert labels == ["1, 3", "2, 5", "4"]
    (squares,) = [ln for ln in ax.lines if ln.get_label() == "_waypoints"]
    assert squares.get_markerfacecolor() == "none"  # hollow: the reading dot shows


def test_a_small_95_region_is_outlined_above_the_estimate(tmp_path: Path) -> None:
    ee, ne, post = _site_grid()
    mask = np.zeros(post.shape, dtype=bool)
    mask[14:16, 19:21] = True  # 4 cells of 2 m: smaller than the marker
    fig = plot_map(tmp_path / "m.png", east_edges=ee, north_edges=ne, posterior=post,
                   site_east=(0, 80), site_north=(0, 80), map_en=(40.0, 30.0),
                   credible95_mask=mask)
    ax = fig.axes[0]
    (outline,) = [c for c in ax.collections if type(c).__name__ == "LineCollection"]
    (cross,) = [ln for ln in ax.lines if ln.get_label() == "_map"]
    assert outline.get_zorder() > cross.get_zorder()


def test_no_leak_map_has_no_estimate_cross_and_hatched_exclusion(tmp_path: Path) -> None:
    ee, ne, post = _site_grid()
    ex = np.clip(np.linspace(0, 1.2, post.shape[1])[None, :].repeat(post.shape[0], 0), 0, 1)
    fig = plot_map(tmp_path / "m.png", east_edges=ee, north_edges=ne, posterior=post,
                   site_east=(0, 80), site_north=(0, 80), map_en=(40.0, 30.0),
                   exclusion=ex, exclusion_label="55 ppm*m^2/s", detected=False)
    ax = fig.axes[0]
    (cell,) = [ln for ln in ax.lines if ln.get_label() == "_map"]
    assert cell.get_marker() == "o" and cell.get_markerfacecolor() == "none"
    assert not [ln for ln in ax.lines if ln.get_marker() == "X"]
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(t.startswith("most likely cell if there is a leak") for t in texts)
    assert any(t.startswith("ruled out") for t in texts)
    fills = [c for c in ax.collections if any(getattr(c, "hatches", None) or [])]
    assert fills and all(np.allclose(c.get_facecolor()[..., 3], 0) for c in fills)


def test_map_title_says_it_in_plain_words() -> None:
    from agent.localize import map_title

    t = map_title("gas-leak search", "leak_detected", 0.998,
                  {"k": 8.39, "k_std": 4.1, "p": 0.73, "p_fixed": True, "applied": False})
    assert t.startswith("gas-leak search: a leak was found (probability of a leak 100%)")
    assert "configured tilt-to-speed law" in t
    assert not any(w in t for w in ("p_leak", "+-", "k 8.39", "held"))
    assert map_title("x", "no_leak_detected", 0.2, None) == \
        "x: no leak found (probability of a leak 20%)"
