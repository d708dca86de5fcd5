"""map.png (the posterior over candidate source cells, the flight, readings and wind) and
plan.png (the start waypoints, fence, home).

Rendering uses matplotlib's Agg canvas directly (no pyplot, no display, no global backend
state), so it works headless and from any thread. Layout rules, so a map reads at a glance:
readings are drawn on top of the waypoint squares; the legend sits below the axes (it
covers nothing) and lists only what is drawn; the wind inset goes in a corner of the axes
that holds no data (readings, path, waypoints, estimate, probable cells), else outside the
axes, and its arrow colours (time) have their own labelled colour bar.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def plot_map(
    path: str | os.PathLike,
    *,
    east_edges: np.ndarray,
    north_edges: np.ndarray,
    posterior: np.ndarray,
    site_east: tuple[float, float],
    site_north: tuple[float, float],
    meas_east: np.ndarray | None = None,
    meas_north: np.ndarray | None = None,
    meas_gas: np.ndarray | None = None,
    wind: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    map_en: tuple[float, float] | None = None,
    truth_en: tuple[float, float] | None = None,
    path_en: np.ndarray | None = None,
    waypoints_en: np.ndarray | None = None,
    credible95_mask: np.ndarray | None = None,
    exclusion: np.ndarray | None = None,
    exclusion_label: str = "",
    title: str = "",
    detected: bool = True,
):
    """Render the source-location map to a PNG at ``path``; returns the matplotlib Figure.

    ``posterior``: (n_north, n_east) probabilities over candidate cells whose edges are
    ``east_edges`` (n_east+1) and ``north_edges`` (n_north+1), m in the local frame.
    ``site_east``/``site_north``: site bounds, m. ``meas_*``: reading positions (m) and raw
    values (colour). ``wind``: (t_s, east_mps, north_mps) arrays, the wind the air moves
    toward, m/s -- drawn in an inset (one arrow per estimate) and, when it has one entry per
    reading, as arrows at the reading positions. ``map_en``/``truth_en``: (east, north) m.
    ``path_en``: (p, 2) flown path, m. ``waypoints_en``: (w, 2), numbered from 1.
    ``credible95_mask``: (n_north, n_east) bool, outlined. ``exclusion``: (n_north, n_east)
    probability that a source of the stated size (``exclusion_label``) there would have been
    seen; contoured at 0.5 and 0.9 (drawn when no leak was detected, in place of the
    posterior). ``detected`` False ("no leak detected"): ``map_en`` is only the most likely
    cell if there is a leak, drawn as a small hollow marker, not the estimate's cross.
    Any optional input may be None. The axes hold everything drawn (waypoints and readings
    in the fence margin too). The wind inset is the axes child with label "wind inset".
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patheffects import withStroke

    ee = np.asarray(east_edges, dtype=float).ravel()
    ne = np.asarray(north_edges, dtype=float).ravel()
    post = np.asarray(posterior, dtype=float)
    if post.shape != (ne.size - 1, ee.size - 1):
        raise ValueError(f"posterior shape {post.shape} does not match edges: expected "
                         f"(n_north, n_east) = ({ne.size - 1}, {ee.size - 1})")

    (se0, se1), (sn0, sn1) = sorted(map(float, site_east)), sorted(map(float, site_north))
    aspect = max(sn1 - sn0, ne[-1] - ne[0], 1e-9) / max(se1 - se0, ee[-1] - ee[0], 1e-9)
    fig = Figure(figsize=(9.0, float(np.clip(6.5 * aspect + 1.0, 3.5, 11.0))), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    handles: list = []
    n_cbar = 0
    pad_e = 0.03 * max(se1 - se0, 1.0)
    pad_n = 0.03 * max(sn1 - sn0, 1.0)
    # everything drawn lies inside the axes: the site, the grid and the flight (waypoints,
    # path and readings may be in the fence margin, outside the site)
    drawn = [np.asarray(a, dtype=float).reshape(-1, 2) for a in (path_en, waypoints_en)
             if a is not None]
    if meas_east is not None and meas_north is not None:
        drawn.append(np.column_stack([np.asarray(meas_east, dtype=float).ravel(),
                                      np.asarray(meas_north, dtype=float).ravel()]))
    pts = np.concatenate([d for d in drawn if d.size] or [np.zeros((0, 2))])
    pts = pts[np.isfinite(pts).all(axis=1)]
    lo_e, hi_e = min(se0, ee[0]), max(se1, ee[-1])
    lo_n, hi_n = min(sn0, ne[0]), max(sn1, ne[-1])
    if pts.size:
        lo_e, hi_e = min(lo_e, pts[:, 0].min()), max(hi_e, pts[:, 0].max())
        lo_n, hi_n = min(lo_n, pts[:, 1].min()), max(hi_n, pts[:, 1].max())
    xlim = (lo_e - pad_e, hi_e + pad_e)
    ylim = (lo_n - pad_n, hi_n + pad_n)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box")  # keeps the limits: axes fraction is linear
    occupied: list[np.ndarray] = [  # (k, 2) data points the inset must not cover
        np.asarray([p], dtype=float) for p in (map_en, truth_en) if p is not None]

    def colorbar(mappable, label: str) -> None:
        # Colourbars as insets in axes coordinates, so they follow the equal-aspect box.
        nonlocal n_cbar
        cax = ax.inset_axes([1.02 + 0.15 * n_cbar, 0.0, 0.025, 1.0])
        fig.colorbar(mappable, cax=cax).set_label(label)
        n_cbar += 1

    finite = post[np.isfinite(post)]
    vmax = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    if finite.size and finite.max() > 0:  # the visibly probable cells
        ii, jj = np.nonzero(np.nan_to_num(post) >= 0.05 * vmax)
        occupied.append(np.column_stack([0.5 * (ee[jj] + ee[jj + 1]),
                                         0.5 * (ne[ii] + ne[ii + 1])]))
    mesh = ax.pcolormesh(ee, ne, np.ma.masked_invalid(post), cmap="Blues", shading="flat",
                         vmin=0.0, vmax=vmax, zorder=0)
    colorbar(mesh, "posterior probability per cell")

    ax.plot([se0, se1, se1, se0, se0], [sn0, sn0, sn1, sn1, sn0], color="0.4", lw=1.0,
            ls="--", zorder=1)
    handles.append(Line2D([], [], color="0.4", lw=1.0, ls="--", label="site"))

    if credible95_mask is not None:
        mask = np.asarray(credible95_mask, dtype=bool)
        if mask.shape != post.shape:
            raise ValueError(f"credible95_mask shape {mask.shape} != posterior {post.shape}")
        if mask.any():
            # Outline along cell edges where the mask changes (exact, works at grid edges).
            pad = np.pad(mask, 1)
            segs = []
            ii, jj = np.nonzero(pad[1:-1, 1:] != pad[1:-1, :-1])  # vertical edges at ee[j]
            segs += [((ee[j], ne[i]), (ee[j], ne[i + 1])) for i, j in zip(ii, jj, strict=True)]
            ii, jj = np.nonzero(pad[1:, 1:-1] != pad[:-1, 1:-1])  # horizontal edges at ne[i]
            segs += [((ee[j], ne[i]), (ee[j + 1], ne[i])) for i, j in zip(ii, jj, strict=True)]
            # above the MAP marker (zorder 8): a region of a few cells shows round it
            ax.add_collection(LineCollection(segs, colors="tab:green", linewidths=1.8,
                                             zorder=8.5))
            handles.append(Line2D([], [], color="tab:green", lw=1.8, label="95% credible"))

    if exclusion is not None:
        ex = np.asarray(exclusion, dtype=float)
        if ex.shape != post.shape:
            raise ValueError(f"exclusion shape {ex.shape} != posterior {post.shape}")
        ec = 0.5 * (ee[1:] + ee[:-1])
        nc = 0.5 * (ne[1:] + ne[:-1])
        if np.nanmax(ex) > 0.5 and ex.shape[0] > 1 and ex.shape[1] > 1:
            # hatched grey, no fill: ruled-out ground must not look like a plume
            cs = ax.contourf(ec, nc, ex, levels=[0.9, 1.01], colors="none", hatches=["//"],
                             zorder=2)
            cs.set_edgecolor("0.65")  # the hatch lines: light, the data stays readable
            cs.set_linewidth(0.0)
            ax.contour(ec, nc, ex, levels=[0.5, 0.9], colors="0.35",
                       linewidths=[0.8, 1.4], linestyles=["--", "-"], zorder=2)
        handles.append(Line2D([], [], color="0.35", lw=1.4, label=(
            f"ruled out: a leak of {exclusion_label} here would have been seen with p >= 0.9"
            " (hatched), 0.5 (dashed)" if exclusion_label else
            "ruled out: p >= 0.9 (hatched) / 0.5 (dashed)")))

    if path_en is not None:
        pe = np.asarray(path_en, dtype=float).reshape(-1, 2)
        if pe.size:
            occupied.append(pe)
            ax.plot(pe[:, 0], pe[:, 1], color="k", lw=1.0, alpha=0.8, zorder=4)
            handles.append(Line2D([], [], color="k", lw=1.0, label="flown path"))

    if waypoints_en is not None:
        wp = np.asarray(waypoints_en, dtype=float).reshape(-1, 2)
        if wp.size:
            occupied.append(wp)
            # hollow, under the readings (zorder 6 > 5): a hover's readings show inside
            # their waypoint's square
            ax.plot(wp[:, 0], wp[:, 1], ls="none", marker="s", ms=11, mfc="none", mec="k",
                    mew=1.1, zorder=5, label="_waypoints")
            near = 0.1 * max(xlim[1] - xlim[0], ylim[1] - ylim[0])  # labels that would touch
            placed: list[tuple[float, float, int]] = []
            corners = ((6, 6, "left"), (-6, 6, "right"), (6, -13, "left"), (-6, -13, "right"))
            for (we, wn), nums in waypoint_labels(wp):
                taken = {k for e0, n0, k in placed if np.hypot(we - e0, wn - n0) < near}
                k = next((i for i in range(len(corners)) if i not in taken), 0)
                placed.append((we, wn, k))
                dx, dy, ha = corners[k]
                ax.annotate(nums, (we, wn), xytext=(dx, dy), textcoords="offset points",
                            fontsize=8, fontweight="bold", zorder=7, ha=ha,
                            path_effects=[withStroke(linewidth=2.5, foreground="white")])
            handles.append(Line2D([], [], ls="none", marker="s", ms=8, mfc="none", mec="k",
                                  label="waypoints (numbered)"))

    mx = my = None
    if meas_east is not None and meas_north is not None:
        mx = np.asarray(meas_east, dtype=float).ravel()
        my = np.asarray(meas_north, dtype=float).ravel()
        if mx.shape != my.shape:
            raise ValueError(f"meas_east/meas_north length mismatch: {mx.shape} vs {my.shape}")
        if mx.size:
            occupied.append(np.column_stack([mx, my]))
            if meas_gas is not None:
                g = np.asarray(meas_gas, dtype=float).ravel()
                if g.shape != mx.shape:
                    raise ValueError(f"meas_gas length {g.size} != {mx.size} positions")
                sc = ax.scatter(mx, my, c=np.ma.masked_invalid(g), cmap="YlOrRd", s=18,
                                edgecolors="k", linewidths=0.3, zorder=6, label="_readings")
                colorbar(sc, "gas reading (raw)")
            else:
                ax.scatter(mx, my, color="tab:orange", s=14, edgecolors="k", linewidths=0.3,
                           zorder=6, label="_readings")
            handles.append(Line2D([], [], ls="none", marker="o", ms=5, mfc="tab:orange",
                                  mec="k", label="readings"))

    if wind is not None:
        wt, wx, wy = (np.asarray(a, dtype=float).ravel() for a in wind)
        if not (wt.shape == wx.shape == wy.shape):
            raise ValueError("wind arrays (t_s, east_mps, north_mps) must have equal lengths")
        ok = np.isfinite(wx) & np.isfinite(wy)
        if ok.any():
            speed_max = float(np.max(np.hypot(wx[ok], wy[ok])))
            ref = max(speed_max, 1e-3)
            # Arrows at the reading positions when the wind is given per reading.
            if mx is not None and mx.size == wx.size:
                sel = ok & np.isfinite(mx) & np.isfinite(my)
                step = max(1, int(np.ceil(sel.sum() / 60)))
                idx = np.flatnonzero(sel)[::step]
                if idx.size:
                    span = max(se1 - se0, sn1 - sn0, 1e-9)
                    ax.quiver(mx[idx], my[idx], wx[idx], wy[idx], color="tab:purple",
                              angles="xy", scale_units="xy", scale=ref / (0.06 * span),
                              width=0.003, zorder=6.5)
                    handles.append(Line2D([], [], color="tab:purple", marker=r"$\rightarrow$",
                                          ls="none", ms=10,
                                          label=f"wind at the reading (toward; {ref:.1f} m/s "
                                          f"= {0.06 * span:.0f} m)"))
            # Inset: every estimate as an arrow from the origin, coloured by time.
            frac = (np.concatenate(occupied) - [xlim[0], ylim[0]]) / [
                xlim[1] - xlim[0], ylim[1] - ylim[0]] if occupied else np.zeros((0, 2))
            x0, y0, w, h = inset_bounds(frac, 0.25, 0.36,
                                        outside_x=1.02 + 0.15 * n_cbar + 0.08)
            # the footprint holds the colour bar (bottom), the arrows and the title (top)
            ins = ax.inset_axes([x0, y0 + 0.2 * h, w, 0.62 * h])
            ins.set_label("wind inset")
            ins.set_facecolor((1, 1, 1, 0.85))
            tt = wt[ok]
            timed = bool(np.all(np.isfinite(tt)))
            cols = tt if timed else np.arange(tt.size, dtype=float)
            qi = ins.quiver(np.zeros(ok.sum()), np.zeros(ok.sum()), wx[ok], wy[ok], cols,
                            cmap="viridis", angles="xy", scale_units="xy", scale=1.0,
                            width=0.015)
            cb = fig.colorbar(qi, cax=ins.inset_axes([0.0, -0.2, 1.0, 0.06]),
                              orientation="horizontal")
            cb.set_label("arrow colour: time, s (vehicle clock)" if timed
                         else "arrow colour: estimate number", fontsize=6)
            cb.ax.tick_params(labelsize=5)
            lim = 1.15 * ref
            ins.set_xlim(-lim, lim)
            ins.set_ylim(-lim, lim)
            ins.set_aspect("equal")
            ins.axhline(0, color="0.7", lw=0.5)
            ins.axvline(0, color="0.7", lw=0.5)
            ins.tick_params(labelsize=6)
            mean_e, mean_n = float(np.mean(wx[ok])), float(np.mean(wy[ok]))
            ins.set_title(f"wind estimates (toward, m/s;\neast, north); mean "
                          f"({mean_e:.1f}, {mean_n:.1f})", fontsize=7)

    if map_en is not None and detected:
        ax.plot([map_en[0]], [map_en[1]], ls="none", marker="X", ms=10, mfc="red", mec="white",
                mew=1.0, zorder=8, label="_map")
        handles.append(Line2D([], [], ls="none", marker="X", ms=9, mfc="red", mec="white",
                              label=f"most likely source ({map_en[0]:.1f}, {map_en[1]:.1f}) m"))
    elif map_en is not None:  # no leak seen: where one would most likely be, no more
        ax.plot([map_en[0]], [map_en[1]], ls="none", marker="o", ms=7, mfc="none",
                mec="tab:red", mew=1.2, zorder=8, label="_map")
        handles.append(Line2D([], [], ls="none", marker="o", ms=7, mfc="none", mec="tab:red",
                              mew=1.2, label=f"most likely cell if there is a leak "
                              f"({map_en[0]:.1f}, {map_en[1]:.1f}) m"))
    if truth_en is not None:
        ax.plot([truth_en[0]], [truth_en[1]], ls="none", marker="*", ms=16, mfc="gold",
                mec="k", zorder=9)
        handles.append(Line2D([], [], ls="none", marker="*", ms=12, mfc="gold", mec="k",
                              label=f"true source ({truth_en[0]:.1f}, {truth_en[1]:.1f}) m"))

    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    if title:
        ax.set_title(title)
    _legend_below(ax, handles)

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png", bbox_inches="tight")
    return fig


def waypoint_labels(wp: np.ndarray, same_m: float = 1.0) -> list[tuple[tuple[float, float],
                                                                          str]]:
    """One label per visited place: the numbers (from 1) of the waypoints within `same_m`
    of its first visit, "3, 9" at a point flown twice, so revisits do not overprint."""
    out: list[tuple[tuple[float, float], list[int]]] = []
    for i, (e, n) in enumerate(np.asarray(wp, dtype=float).reshape(-1, 2), start=1):
        for (e0, n0), nums in out:
            if np.hypot(e - e0, n - n0) <= same_m:
                nums.append(i)
                break
        else:
            out.append(((float(e), float(n)), [i]))
    return [(pos, ", ".join(map(str, nums))) for pos, nums in out]


def _legend_below(ax, handles: list) -> None:
    """The legend under the axes (below the x label): it covers nothing that is drawn."""
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.12),
              ncol=min(3, max(1, len(handles))), fontsize=7, frameon=False)


def inset_bounds(points_frac: np.ndarray, width: float, height: float,
                 outside_x: float = 1.3) -> list[float]:
    """[x0, y0, w, h] in axes fractions for an inset footprint: the first of the corners
    top-right, top-left, bottom-right, bottom-left whose box (with a small margin) holds
    none of `points_frac` ((k, 2) axes fractions), else outside the axes at x = `outside_x`
    (right of the colour bars), top-aligned."""
    pts = np.asarray(points_frac, dtype=float).reshape(-1, 2)
    m = 0.03
    corners = ((0.98 - width, 0.98 - height), (0.02, 0.98 - height), (0.98 - width, 0.02),
               (0.02, 0.02))
    for x0, y0 in corners:
        inside = ((pts[:, 0] >= x0 - m) & (pts[:, 0] <= x0 + width + m)
                  & (pts[:, 1] >= y0 - m) & (pts[:, 1] <= y0 + height + m))
        if not inside.any():
            return [x0, y0, width, height]
    return [outside_x, 1.0 - height, width, height]


def plot_plan(path: str | os.PathLike, cfg, home_en: tuple[float, float] = (0.0, 0.0)):
    """plan.png (or .pdf/.svg by suffix): the search area, the geofence, home (local
    `home_en`, m; default the site origin) and the start waypoints in order from the start
    (waypoint 1), with a title and the legend outside the axes. Returns the Figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Polygon, Rectangle

    from agent.io.config import fence_box

    f = cfg.flight
    (e0, e1), (n0, n1) = cfg.east_range, cfg.north_range
    wps = np.asarray(f.start_waypoints, dtype=float).reshape(-1, 2)
    fig = Figure(figsize=(7.0, 6.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.add_patch(Rectangle((e0, n0), e1 - e0, n1 - n0, fill=False, ec="0.3", lw=1.2,
                           label="search area", zorder=1))
    if cfg.fence.polygon:
        ax.add_patch(Polygon(np.asarray(cfg.fence.polygon, dtype=float), closed=True,
                             fill=False, ls="--", ec="r", label="geofence", zorder=1))
    else:
        (fe0, fe1), (fn0, fn1) = fence_box(cfg)
        ax.add_patch(Rectangle((fe0, fn0), fe1 - fe0, fn1 - fn0, fill=False, ls="--", ec="r",
                               label="geofence", zorder=1))
    ax.plot([home_en[0], wps[0, 0]], [home_en[1], wps[0, 1]], ls=":", color="0.4", zorder=2,
            label="to the start")
    ax.plot(wps[:, 0], wps[:, 1], "-", color="tab:blue", zorder=3, label="start legs")
    ax.plot(wps[:, 0], wps[:, 1], ls="none", marker="s", ms=8, mfc="white", mec="tab:blue",
            zorder=4, label="waypoints (numbered)")
    for i, (e, n) in enumerate(wps, start=1):
        ax.annotate(str(i), (e, n), textcoords="offset points", xytext=(5, 5), fontsize=9,
                    fontweight="bold", zorder=6)
    ax.plot([wps[0, 0]], [wps[0, 1]], ls="none", marker="o", ms=13, mfc="none",
            mec="tab:green", mew=2.0, zorder=5, label="start (waypoint 1)")
    ax.plot([home_en[0]], [home_en[1]], ls="none", marker="^", ms=11, mfc="k", mec="white",
            zorder=5, label=f"home ({home_en[0]:g}, {home_en[1]:g}) m, assumed")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    total = float(np.hypot(*np.diff(wps, axis=0).T).sum()) if len(wps) > 1 else 0.0
    ax.set_title(f"start plan: {len(wps)} waypoints, {total:.0f} m at {f.altitude_m:g} m "
                 f"above home\norigin {cfg.site.origin.lat:.6f}, {cfg.site.origin.lon:.6f} "
                 "(WGS84)", fontsize=10)
    handles, labels = ax.get_legend_handles_labels()
    del labels
    _legend_below(ax, handles or [Line2D([], [])])
    out = Path(path)
    fig.savefig(out, bbox_inches="tight")
    return fig


__all__ = ["plot_map", "plot_plan", "inset_bounds"]
