"""map.png: the posterior over candidate source cells, the flight, readings and wind.

Rendering uses matplotlib's Agg canvas directly (no pyplot, no display, no global backend
state), so it works headless and from any thread.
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
) -> None:
    """Render the source-location map to a PNG at ``path``.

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
    posterior). Any optional input may be None.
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

    def colorbar(mappable, label: str) -> None:
        # Colourbars as insets in axes coordinates, so they follow the equal-aspect box.
        nonlocal n_cbar
        cax = ax.inset_axes([1.02 + 0.15 * n_cbar, 0.0, 0.025, 1.0])
        fig.colorbar(mappable, cax=cax).set_label(label)
        n_cbar += 1

    finite = post[np.isfinite(post)]
    vmax = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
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
            ax.add_collection(LineCollection(segs, colors="tab:green", linewidths=1.8,
                                             zorder=3))
            handles.append(Line2D([], [], color="tab:green", lw=1.8, label="95% credible"))

    if exclusion is not None:
        ex = np.asarray(exclusion, dtype=float)
        if ex.shape != post.shape:
            raise ValueError(f"exclusion shape {ex.shape} != posterior {post.shape}")
        ec = 0.5 * (ee[1:] + ee[:-1])
        nc = 0.5 * (ne[1:] + ne[:-1])
        if np.nanmax(ex) > 0.5 and ex.shape[0] > 1 and ex.shape[1] > 1:
            ax.contourf(ec, nc, ex, levels=[0.9, 1.01], colors=["tab:purple"], alpha=0.18,
                        zorder=2)
            ax.contour(ec, nc, ex, levels=[0.5, 0.9], colors="tab:purple",
                       linewidths=[0.8, 1.6], linestyles=["--", "-"], zorder=2)
        handles.append(Line2D([], [], color="tab:purple", lw=1.6, label=(
            f"a leak of {exclusion_label} here would have been seen: p >= 0.9 (shaded), "
            "0.5 (dashed)" if exclusion_label else "exclusion p >= 0.9 / 0.5")))

    if path_en is not None:
        pe = np.asarray(path_en, dtype=float).reshape(-1, 2)
        if pe.size:
            ax.plot(pe[:, 0], pe[:, 1], color="k", lw=1.0, alpha=0.8, zorder=4)
            handles.append(Line2D([], [], color="k", lw=1.0, label="flown path"))

    if waypoints_en is not None:
        wp = np.asarray(waypoints_en, dtype=float).reshape(-1, 2)
        if wp.size:
            ax.plot(wp[:, 0], wp[:, 1], ls="none", marker="s", ms=5, mfc="white", mec="k",
                    zorder=6)
            for i, (we, wn) in enumerate(wp, start=1):
                ax.annotate(str(i), (we, wn), xytext=(4, 4), textcoords="offset points",
                            fontsize=8, fontweight="bold", zorder=7,
                            path_effects=[withStroke(linewidth=2.5, foreground="white")])
            handles.append(Line2D([], [], ls="none", marker="s", ms=5, mfc="white", mec="k",
                                  label="waypoints (numbered)"))

    mx = my = None
    if meas_east is not None and meas_north is not None:
        mx = np.asarray(meas_east, dtype=float).ravel()
        my = np.asarray(meas_north, dtype=float).ravel()
        if mx.shape != my.shape:
            raise ValueError(f"meas_east/meas_north length mismatch: {mx.shape} vs {my.shape}")
        if mx.size:
            if meas_gas is not None:
                g = np.asarray(meas_gas, dtype=float).ravel()
                if g.shape != mx.shape:
                    raise ValueError(f"meas_gas length {g.size} != {mx.size} positions")
                sc = ax.scatter(mx, my, c=np.ma.masked_invalid(g), cmap="YlOrRd", s=18,
                                edgecolors="k", linewidths=0.3, zorder=5)
                colorbar(sc, "gas reading (raw)")
            else:
                ax.scatter(mx, my, color="tab:orange", s=14, edgecolors="k", linewidths=0.3,
                           zorder=5)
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
                    q = ax.quiver(mx[idx], my[idx], wx[idx], wy[idx], color="tab:purple",
                                  angles="xy", scale_units="xy", scale=ref / (0.06 * span),
                                  width=0.003, zorder=6)
                    ax.quiverkey(q, 0.86, 0.04, ref, f"wind toward, {ref:.1f} m/s",
                                 labelpos="W", coordinates="axes", fontproperties={"size": 7})
            # Inset: every estimate as an arrow from the origin, coloured by time.
            ins = ax.inset_axes([0.73, 0.73, 0.25, 0.25])
            ins.set_facecolor((1, 1, 1, 0.85))
            tt = wt[ok]
            cols = tt if np.all(np.isfinite(tt)) else np.arange(tt.size, dtype=float)
            ins.quiver(np.zeros(ok.sum()), np.zeros(ok.sum()), wx[ok], wy[ok], cols,
                       cmap="viridis", angles="xy", scale_units="xy", scale=1.0, width=0.015)
            lim = 1.15 * ref
            ins.set_xlim(-lim, lim)
            ins.set_ylim(-lim, lim)
            ins.set_aspect("equal")
            ins.axhline(0, color="0.7", lw=0.5)
            ins.axvline(0, color="0.7", lw=0.5)
            ins.tick_params(labelsize=6)
            mean_e, mean_n = float(np.mean(wx[ok])), float(np.mean(wy[ok]))
            ins.set_title(f"wind toward, m/s\nmean ({mean_e:.1f}, {mean_n:.1f})", fontsize=7)
            handles.append(Line2D([], [], color="tab:purple", marker=r"$\rightarrow$", ls="none",
                                  ms=10, label="wind toward, m/s"))

    if map_en is not None:
        ax.plot([map_en[0]], [map_en[1]], ls="none", marker="X", ms=13, mfc="red", mec="white",
                mew=1.2, zorder=8)
        handles.append(Line2D([], [], ls="none", marker="X", ms=10, mfc="red", mec="white",
                              label=f"MAP ({map_en[0]:.1f}, {map_en[1]:.1f}) m"))
    if truth_en is not None:
        ax.plot([truth_en[0]], [truth_en[1]], ls="none", marker="*", ms=16, mfc="gold",
                mec="k", zorder=9)
        handles.append(Line2D([], [], ls="none", marker="*", ms=12, mfc="gold", mec="k",
                              label=f"true source ({truth_en[0]:.1f}, {truth_en[1]:.1f}) m"))

    pad_e = 0.03 * max(se1 - se0, 1.0)
    pad_n = 0.03 * max(sn1 - sn0, 1.0)
    ax.set_xlim(min(se0, ee[0]) - pad_e, max(se1, ee[-1]) + pad_e)
    ax.set_ylim(min(sn0, ne[0]) - pad_n, max(sn1, ne[-1]) + pad_n)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    if title:
        ax.set_title(title)
    ax.legend(handles=handles, loc="lower left", fontsize=7, framealpha=0.85)

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png", bbox_inches="tight")


__all__ = ["plot_map"]
