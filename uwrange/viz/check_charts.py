"""Charts of ``uwrange check`` and ``uwrange calib-diff``: the rows over the image, and two
calibrations' projection and depth difference (matplotlib Agg, :mod:`uwrange.viz.charts`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uwrange.viz.charts import PALETTE, new_figure, render

__all__ = ["row_residual_chart", "projection_diff_chart"]


def row_residual_chart(points: np.ndarray, image_size: tuple[int, int], *, title: str,
                       limit_px: float | None = None, size_wh: tuple[int, int] = (1200, 520)
                       ) -> np.ndarray:
    """Vertical residual of matched features: where they are (colour = ``dv``) and its histogram.

    Parameters
    ----------
    points : ndarray, shape (M, 3)
        ``(u, v, dv)`` in the rectified left image, px.
    image_size : tuple of int
        ``(width, height)``.
    title : str
        The figure's title (the verdict and its numbers).
    limit_px : float, optional
        Drawn as dashed lines on the histogram (the verdict's limit).

    Returns
    -------
    ndarray
        BGR (H, W, 3) of ``size_wh``.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    w, h = image_size
    fig = new_figure(size_wh)
    ax = fig.add_subplot(1, 2, 1)
    lim = max(float(np.percentile(np.abs(pts[:, 2]), 98)) if len(pts) else 1.0, 0.25)
    sc = ax.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=6, cmap="coolwarm", vmin=-lim, vmax=lim)
    ax.set(xlim=(0, w), ylim=(h, 0), aspect="equal", xlabel="u (px, rectified left)",
           ylabel="v (px)", title="v_right - v_left of each match")
    fig.colorbar(sc, ax=ax, label="dv (px)", shrink=0.8)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.hist(pts[:, 2], bins=60, range=(-2 * lim, 2 * lim), color=PALETTE[0])
    if limit_px is not None:
        for x in (-limit_px, limit_px):
            ax2.axvline(x, color=PALETTE[3], ls="--", lw=1)
    ax2.set(xlabel="dv (px)", ylabel="matches", title="vertical residual")
    ax2.grid(True, color="0.9")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return render(fig)


def projection_diff_chart(grid_px: np.ndarray, maps_px: dict, distance_m: float,
                          distances_m: Sequence[float], depth_median_percent: Sequence[float],
                          depth_max_percent: Sequence[float], *, title: str,
                          size_wh: tuple[int, int] = (1500, 480)) -> np.ndarray:
    """Two calibrations' projection difference over the image and depth difference vs distance.

    Parameters
    ----------
    grid_px : ndarray, shape (gh, gw, 2)
        The raw pixels compared.
    maps_px : dict
        ``{"left", "right"}`` -> (gh, gw) projection difference at ``distance_m``, px.
    distance_m : float
        The distance of the maps.
    distances_m, depth_median_percent, depth_max_percent : sequence of float
        Depth difference (median, signed; largest |.|) per working distance, %.
    title : str

    Returns
    -------
    ndarray
        BGR (H, W, 3) of ``size_wh``.
    """
    g = np.asarray(grid_px, float)
    extent = (g[0, 0, 0], g[0, -1, 0], g[-1, 0, 1], g[0, 0, 1])
    top = max(float(np.nanmax([np.nanmax(m) for m in maps_px.values()])), 1e-3)
    fig = new_figure(size_wh)
    for i, side in enumerate(("left", "right")):
        ax = fig.add_subplot(1, 3, i + 1)
        im = ax.imshow(maps_px[side], extent=extent, cmap="viridis", vmin=0, vmax=top,
                       interpolation="bilinear", aspect="equal")
        levels = [v for v in (0.1, 0.25, 0.5, 1, 2, 5, 10) if v < top]
        if levels:
            cs = ax.contour(g[..., 0], g[..., 1], maps_px[side], levels=levels, colors="white",
                            linewidths=0.6)
            ax.clabel(cs, fontsize=7, fmt="%g")
        ax.set(title=f"{side}: projection difference at {distance_m:g} m", xlabel="u (px)",
               ylabel="v (px)")
        fig.colorbar(im, ax=ax, label="px", shrink=0.8)
    ax = fig.add_subplot(1, 3, 3)
    ax.plot(distances_m, depth_median_percent, marker="o", color=PALETTE[0], label="median")
    ax.plot(distances_m, depth_max_percent, marker="s", color=PALETTE[3], label="largest |.|")
    ax.axhline(0.0, color="0.35", lw=1)
    ax.set(title="depth difference (B / A - 1)", xlabel="working distance (m)", ylabel="%")
    ax.grid(True, color="0.9")
    ax.legend(fontsize=9, frameon=False)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return render(fig)
