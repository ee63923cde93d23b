"""Charts drawn with matplotlib (Agg backend, no display): bench plots and calibration report.

Every function takes plain arrays (no calibration objects: ``viz`` sits below ``calib``) and
returns the picture as a BGR uint8 array (H, W, 3), the layout :func:`uwrange.io.formats.write_png`
and OpenCV use, so that callers write it atomically and check the write.

Figures are built on :class:`matplotlib.figure.Figure` with an explicit
:class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`: no pyplot state machine, no GUI
backend, safe in threads and in headless CI.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping, Sequence

import cv2
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib import colormaps
from matplotlib.patches import Circle, Patch, Rectangle

from uwrange.errors import InputError

__all__ = [
    "PALETTE",
    "new_figure",
    "render",
    "line_chart",
    "bar_chart",
    "per_view_error_chart",
    "residual_chart",
    "coverage_chart",
    "board_poses_chart",
    "corners_chart",
    "rectified_pair_chart",
    "table_chart",
    "depth_error_chart",
]

#: Okabe-Ito colours (distinguishable with colour-vision deficiencies), as matplotlib hex.
PALETTE = ["#0072B2", "#E69F00", "#009E73", "#D55E00", "#CC79A7", "#56B4E9", "#F0E442",
           "#000000", "#808080", "#8C143C"]
_DPI = 100


def new_figure(size_wh: tuple[int, int]) -> Figure:
    """A white matplotlib figure of exactly ``size_wh = (width, height)`` px."""
    w, h = size_wh
    if w < 50 or h < 50:
        raise InputError(f"expected a chart of at least 50x50 px, got {w}x{h}")
    fig = Figure(figsize=(w / _DPI, h / _DPI), dpi=_DPI, facecolor="white")
    FigureCanvasAgg(fig)
    return fig


def render(fig: Figure) -> np.ndarray:
    """Draw ``fig`` with Agg and return it as a BGR uint8 array (H, W, 3)."""
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR)


def _finite(values) -> np.ndarray:
    arr = np.asarray(values, float)
    return arr[np.isfinite(arr)]


# ----------------------------------------------------------------------------- bench charts

def line_chart(series: Mapping[str, tuple[Sequence[float], Sequence[float]]], *, title: str,
               xlabel: str, ylabel: str, size_wh: tuple[int, int] = (900, 520),
               zero_line: bool = False) -> np.ndarray:
    """Line chart with markers; ``series`` maps a name to ``(x values, y values)``.

    NaN points are left out (the line is broken there). Returns BGR (H, W, 3) of ``size_wh``.
    """
    fig = new_figure(size_wh)
    ax = fig.add_subplot(1, 1, 1)
    for i, (name, (x, y)) in enumerate(series.items()):
        ax.plot(np.asarray(x, float), np.asarray(y, float), marker="o", ms=5, lw=2,
                color=PALETTE[i % len(PALETTE)], label=name)
    if zero_line:
        ax.axhline(0.0, color="0.35", lw=1)
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.grid(True, color="0.9")
    if series:
        ax.legend(loc="best", fontsize=9, frameon=False)
    fig.tight_layout()
    return render(fig)


def bar_chart(groups: Sequence[str], series: Mapping[str, Sequence[float]], *, title: str,
              ylabel: str, size_wh: tuple[int, int] = (900, 520)) -> np.ndarray:
    """Stacked bar chart: one bar per label in ``groups``, one segment per series.

    Stacked because the bench's series are stages of one run: the bar height is the total.
    NaN segments count as 0. Returns BGR (H, W, 3) of ``size_wh``.
    """
    fig = new_figure(size_wh)
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(groups))
    bottom = np.zeros(len(groups))
    for i, (name, vals) in enumerate(series.items()):
        v = np.nan_to_num(np.asarray(list(vals), float), nan=0.0)
        ax.bar(x, v, 0.7, bottom=bottom, color=PALETTE[i % len(PALETTE)], label=name)
        bottom += v
    ax.set_xticks(x, list(groups), rotation=20, ha="right", fontsize=9)
    ax.set(title=title, ylabel=ylabel)
    ax.grid(True, axis="y", color="0.9")
    ax.set_axisbelow(True)
    if series:
        ax.legend(loc="best", fontsize=9, frameon=False)
    fig.tight_layout()
    return render(fig)


# ------------------------------------------------------------------ calibration report charts

def per_view_error_chart(names: Sequence[str], errors_px: np.ndarray, pruned: Sequence[bool], *,
                         mean_stereo_px: float, size_wh: tuple[int, int] = (1000, 460)
                         ) -> np.ndarray:
    """Per-view RMS bars (left, right, stereo) with pruned views and the error that pruned them.

    Parameters
    ----------
    names : sequence of str
        View names, used views first.
    errors_px : ndarray, shape (V, 3)
        Left, right and stereo RMS per view (px).
    pruned : sequence of bool
        True for views dropped as outliers; drawn hatched, after a dashed separator, in red
        tick labels.
    mean_stereo_px : float
        Mean stereo RMS of the used views (dashed line).

    Notes
    -----
    The y scale shows every bar when the largest is at most 4 x the largest used-view error;
    otherwise it follows the used views (1.35 x their largest error) so that their bars stay
    readable, and a pruned view's bar that reaches above is clipped with its value written
    on it, so the chart shows why the view went (e.g. a 60 px stereo error from a wrong
    pairing beside 0.3 px views).
    """
    err = np.asarray(errors_px, float).reshape(-1, 3)
    flags = np.asarray(pruned, bool)
    if err.shape[0] != len(names) or flags.size != len(names):
        raise InputError(f"expected one error row and one pruned flag per view, got {len(names)} "
                         f"names, {err.shape[0]} rows, {flags.size} flags")
    fig = new_figure(size_wh)
    ax = fig.add_subplot(1, 1, 1)
    used = err[~flags]
    used_max = max(float(np.max(used)) if used.size else float(np.max(err, initial=0.0)),
                   mean_stereo_px if math.isfinite(mean_stereo_px) else 0.0, 1e-6)
    all_max = float(np.nanmax(err, initial=0.0))
    # Pruned views up to 4x the used ones fit on the scale; beyond, they are clipped.
    top = 1.15 * all_max if all_max <= 4 * used_max else 1.35 * used_max
    x = np.arange(len(names))
    width = 0.27
    labels = ("left camera", "right camera", "stereo (both cameras)")
    for j in range(3):
        xs = x + (j - 1) * width
        vals = np.minimum(err[:, j], top)
        ax.bar(xs[~flags], vals[~flags], width, color=PALETTE[j], label=labels[j])
        if flags.any():
            ax.bar(xs[flags], vals[flags], width, color="white", edgecolor=PALETTE[j],
                   hatch="///", linewidth=1.2)
        for k in np.flatnonzero(err[:, j] > top):
            ax.annotate(f"{err[k, j]:.3g} px", (xs[k], top), xytext=(0, -2),
                        textcoords="offset points", ha="center", va="top", rotation=90,
                        fontsize=8, color="black", weight="bold",
                        bbox={"fc": "white", "ec": "none", "pad": 0.5})
    if math.isfinite(mean_stereo_px):
        ax.axhline(mean_stereo_px, color="0.3", ls="--", lw=1,
                   label=f"mean stereo RMS of used views {mean_stereo_px:.3f} px")
    if flags.any():
        ax.axvline(np.flatnonzero(flags)[0] - 0.5, color=PALETTE[3], ls=":", lw=1.2)
        ax.bar([np.nan], [np.nan], color="white", edgecolor="0.2", hatch="///",
               label="pruned view (error when it was dropped)")
    ax.set_ylim(0, top)
    ax.set_xlim(-0.6, len(names) - 0.4)
    ax.set_xticks(x, list(names), rotation=60, ha="right", fontsize=8)
    for tick, bad in zip(ax.get_xticklabels(), flags):
        if bad:
            tick.set_color(PALETTE[3])
    ax.set(ylabel="reprojection RMS (px)", title="Per-view reprojection error")
    ax.grid(True, axis="y", color="0.9")
    ax.set_axisbelow(True)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    return render(fig)


def residual_chart(residuals_px: Mapping[str, tuple[np.ndarray, np.ndarray]],
                   image_size: tuple[int, int], *, vector_gain: float | None = None,
                   size_wh: tuple[int, int] = (1100, 900)) -> np.ndarray:
    """Residual scatter (top row) and residual vector field over the image (bottom row).

    Parameters
    ----------
    residuals_px : mapping
        Camera name -> ``(points (N, 2), residuals (N, 2))``: detected corner positions and
        ``detected - reprojected`` in px.
    image_size : tuple of int
        ``(width, height)``.
    vector_gain : float, optional
        Arrow magnification; default makes the 99th-percentile residual 4 % of the width.
    """
    w, h = image_size
    fig = new_figure(size_wh)
    cams = list(residuals_px)
    all_res = np.concatenate([np.asarray(r, float).reshape(-1, 2) for _, r in residuals_px.values()])
    lim = 1.1 * max(float(np.percentile(np.abs(all_res), 99.5)) if all_res.size else 1.0, 1e-3)
    if vector_gain is None:
        p99 = float(np.percentile(np.linalg.norm(all_res, axis=1), 99)) if all_res.size else 1.0
        vector_gain = 0.04 * w / max(p99, 1e-6)
    for i, cam in enumerate(cams):
        pts, res = (np.asarray(a, float).reshape(-1, 2) for a in residuals_px[cam])
        rms = float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))) if res.size else float("nan")
        ax = fig.add_subplot(2, len(cams), i + 1)
        ax.scatter(res[:, 0], res[:, 1], s=3, alpha=0.5, color=PALETTE[i])
        ax.add_patch(_rms_circle(rms))
        ax.set(xlim=(-lim, lim), ylim=(lim, -lim), aspect="equal", xlabel="du (px)",
               ylabel="dv (px)", title=f"{cam}: residuals, RMS {rms:.3f} px (circle)")
        ax.axhline(0, color="0.7", lw=0.8)
        ax.axvline(0, color="0.7", lw=0.8)
        ax2 = fig.add_subplot(2, len(cams), len(cams) + i + 1)
        ax2.quiver(pts[:, 0], pts[:, 1], res[:, 0] * vector_gain, res[:, 1] * vector_gain,
                   angles="xy", scale_units="xy", scale=1, width=0.002, color=PALETTE[i])
        ax2.set(xlim=(0, w), ylim=(h, 0), aspect="equal", xlabel="u (px)", ylabel="v (px)",
                title=f"{cam}: residual vectors x {vector_gain:.0f}")
        ax2.add_patch(Rectangle((0, 0), w, h, fill=False, ec="0.5"))
    fig.tight_layout()
    return render(fig)


def _rms_circle(radius: float) -> Circle:
    """A dashed circle of ``radius`` at the origin (the RMS ring of a residual scatter)."""
    return Circle((0, 0), radius if math.isfinite(radius) else 0.0, fill=False, ls="--",
                  ec="0.2", lw=1)


def coverage_chart(corner_sets: Sequence[np.ndarray], occupied: np.ndarray,
                   image_size: tuple[int, int], *, title: str, warnings: Sequence[str] = (),
                   size_wh: tuple[int, int] | None = None) -> np.ndarray:
    """Corners of all views over one camera's image, empty grid cells hatched, warnings below.

    Parameters
    ----------
    corner_sets : sequence of ndarray, shape (N, 2)
        Corners per view (px), coloured by view.
    occupied : ndarray, shape (rows, cols), bool
        Coverage grid cells holding at least one corner.
    image_size : tuple of int
        ``(width, height)``.
    title : str
    warnings : sequence of str
        Printed in red under the plot (e.g. a corner-free quarter of the image).
    size_wh : tuple of int, optional
        Default: 900 px wide, as tall as the image's aspect needs plus room for the legend
        and the warnings below.
    """
    w, h = image_size
    occ = np.asarray(occupied, bool)
    lines = [piece for text in warnings
             for piece in textwrap.wrap("warning: " + text, 120, subsequent_indent="    ")]
    fig_w = size_wh[0] if size_wh is not None else 900
    axes_w = 0.86 * fig_w
    axes_h = axes_w * h / w
    top_px, legend_px, warn_px = 40, 90, 20 * len(lines) + (10 if lines else 0)
    fig_h = size_wh[1] if size_wh is not None else int(top_px + axes_h + legend_px + warn_px)
    fig = new_figure((fig_w, fig_h))
    bottom = (legend_px + warn_px) / fig_h
    ax = fig.add_axes((0.1, bottom, 0.86, 1 - bottom - top_px / fig_h))
    gr, gc = occ.shape
    for r in range(gr):
        for c in range(gc):
            ax.add_patch(Rectangle((c * w / gc, r * h / gr), w / gc, h / gr,
                                   fc="#FBE3D6" if not occ[r, c] else "none",
                                   hatch="xx" if not occ[r, c] else None,
                                   ec="0.75", lw=0.6))
    n = max(len(corner_sets), 1)
    cmap = colormaps["viridis"]
    for k, pts in enumerate(corner_sets):
        p = np.asarray(pts, float).reshape(-1, 2)
        ax.scatter(p[:, 0], p[:, 1], s=4, color=cmap(k / max(n - 1, 1)), linewidths=0)
    for q in (0.25, 0.75):
        ax.axvline(q * w, color="0.45", ls=":", lw=0.8)
        ax.axhline(q * h, color="0.45", ls=":", lw=0.8)
    ax.set(xlim=(0, w), ylim=(h, 0), aspect="equal", xlabel="u (px)", ylabel="v (px)",
           title=title)
    handles = [
        ax.scatter([], [], s=16, color=cmap(0.0), label="corners, first view"),
        ax.scatter([], [], s=16, color=cmap(1.0), label="corners, last view"),
        Patch(fc="#FBE3D6", ec="0.75", hatch="xx", label=f"cell without corners ({gc}x{gr} grid)"),
        ax.plot([], [], color="0.45", ls=":", label="image quarters")[0],
    ]
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, (warn_px + 4) / fig_h),
               ncol=4, fontsize=8, frameon=False)
    for i, text in enumerate(lines):
        fig.text(0.02, (6 + 20 * (len(lines) - 1 - i)) / fig_h, text, color=PALETTE[3],
                 fontsize=9, weight="bold")
    return render(fig)


def board_poses_chart(boards_m: Sequence[np.ndarray], board_shape: tuple[int, int],
                      cameras: Mapping[str, tuple[np.ndarray, np.ndarray]], *,
                      labels: Sequence[str] = (), size_wh: tuple[int, int] = (1200, 560)
                      ) -> np.ndarray:
    """Board poses and both cameras in 3D (perspective and top view), camera-centric.

    Parameters
    ----------
    boards_m : sequence of ndarray, shape (N, 3)
        Board corners of each view in the reference (left camera) frame, metres.
    board_shape : tuple of int
        ``(cols, rows)`` of inner corners (the corner order of ``boards_m``: row-major).
    cameras : mapping
        Name -> ``(centre (3,), R_world_from_cam (3, 3))``; frames x right, y down, z forward.
    labels : sequence of str, optional
        One per board (drawn at its first corner).

    Notes
    -----
    Plotted as (x, z, -y): the optical axis runs into the picture and "down" is down.
    Frustums are drawn 0.3 x the median board distance deep.
    """
    cols, rows = board_shape
    boards = [np.asarray(b, float).reshape(-1, 3) for b in boards_m]
    fig = new_figure(size_wh)
    depth = 0.3 * float(np.median([b[:, 2].mean() for b in boards])) if boards else 1.0
    cmap = colormaps["tab20"]

    def xyz(p):
        p = np.asarray(p, float).reshape(-1, 3)
        return p[:, 0], p[:, 2], -p[:, 1]

    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    for k, b in enumerate(boards):
        grid = b.reshape(rows, cols, 3)
        outline = np.array([grid[0, 0], grid[0, -1], grid[-1, -1], grid[-1, 0]])
        colour = cmap(k % 20)
        x, y, z = xyz(outline)
        ax3.add_collection3d(Poly3DCollection([list(zip(x, y, z))], fc=colour, ec="0.2",
                                              alpha=0.55, lw=0.6))
        ax2.plot(*xyz(np.vstack([outline, outline[:1]]))[:2], color=colour, lw=1.5)
        if k < len(labels):
            ax3.text(x[0], y[0], z[0], labels[k], fontsize=6)
            ax2.text(x[0], y[0], labels[k], fontsize=6)
    half_w, half_h = 0.5 * depth, 0.375 * depth
    for i, (name, (centre, R)) in enumerate(cameras.items()):
        c = np.asarray(centre, float).reshape(3)
        R = np.asarray(R, float).reshape(3, 3)
        tips = [c + R @ np.array([sx * half_w, sy * half_h, depth])
                for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        colour = PALETTE[i % len(PALETTE)]
        for t in tips:
            ax3.plot(*xyz(np.vstack([c, t])), color=colour, lw=1.2)
        ax3.plot(*xyz(np.vstack(tips + tips[:1])), color=colour, lw=1.2, label=f"{name} camera")
        ax2.plot(*xyz(np.vstack([tips[0], c, tips[1]]))[:2], color=colour, lw=1.5,
                 label=f"{name} camera")
    pts = np.vstack(boards + [np.asarray(c, float).reshape(1, 3) for c, _ in cameras.values()])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, span = 0.5 * (lo + hi), float(np.max(hi - lo)) * 0.55
    ax3.set(xlim=(centre[0] - span, centre[0] + span), ylim=(centre[2] - span, centre[2] + span),
            zlim=(-centre[1] - span, -centre[1] + span), xlabel="x (m)", ylabel="z (m)",
            zlabel="-y (m)")
    ax3.set_box_aspect((1, 1, 1))
    ax3.view_init(elev=20, azim=-60)
    ax3.set_title("board poses and cameras (left camera frame)")
    ax3.legend(loc="upper left", fontsize=8)
    ax2.set(aspect="equal", xlabel="x (m, right)", ylabel="z (m, forward)",
            title="top view")
    ax2.grid(True, color="0.9")
    ax2.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return render(fig)


def corners_chart(images: Mapping[str, np.ndarray | None],
                  corners: Mapping[str, tuple[np.ndarray, np.ndarray]],
                  image_size: tuple[int, int], *, title: str, vector_gain: float = 10.0,
                  size_wh: tuple[int, int] = (1300, 560)) -> np.ndarray:
    """Detected vs reprojected corners over each camera's image of one view.

    Parameters
    ----------
    images : mapping
        Camera -> grey or BGR image (H, W[, 3]) of the view, or None (blank canvas).
    corners : mapping
        Camera -> ``(detected (N, 2), reprojected (N, 2))`` px.
    image_size : tuple of int
        ``(width, height)``.
    title : str
    vector_gain : float, optional
        Magnification of the detected - reprojected arrows.
    """
    w, h = image_size
    fig = new_figure(size_wh)
    cams = list(corners)
    for i, cam in enumerate(cams):
        ax = fig.add_subplot(1, len(cams), i + 1)
        img = images.get(cam)
        if img is not None:
            rgb = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
            ax.imshow(rgb, cmap="gray", vmin=0, vmax=255, extent=(0, w, h, 0))
        det, rep = (np.asarray(a, float).reshape(-1, 2) for a in corners[cam])
        rms = float(np.sqrt(np.mean(np.sum((det - rep) ** 2, axis=1))))
        ax.scatter(det[:, 0], det[:, 1], s=22, facecolors="none", edgecolors="#00FF66",
                   linewidths=0.9, label="detected")
        ax.scatter(rep[:, 0], rep[:, 1], s=18, marker="+", color="#FF2A2A", linewidths=0.9,
                   label="reprojected")
        d = (det - rep) * vector_gain
        ax.quiver(rep[:, 0], rep[:, 1], d[:, 0], d[:, 1], angles="xy", scale_units="xy",
                  scale=1, width=0.0025, color="#FFD400", label=f"error x {vector_gain:g}")
        ax.set(xlim=(0, w), ylim=(h, 0), aspect="equal", title=f"{cam}: RMS {rms:.3f} px")
        ax.set_xticks([])
        ax.set_yticks([])
        if i == 0:
            ax.legend(loc="lower left", fontsize=8, framealpha=0.8)
    fig.suptitle(title)
    fig.tight_layout()
    return render(fig)


def rectified_pair_chart(left: np.ndarray, right: np.ndarray, *, title: str,
                         points_left: np.ndarray | None = None,
                         points_right: np.ndarray | None = None, n_lines: int = 16,
                         size_wh: tuple[int, int] = (1400, 600)) -> np.ndarray:
    """A rectified pair side by side with horizontal epipolar lines and matched points.

    After rectification a scene point lies on the same row in both images; the lines let one
    check that by eye, the points (e.g. board corners) show it numerically.
    """
    h, w = left.shape[:2]
    pair = np.hstack([left, right])
    rgb = pair if pair.ndim == 2 else cv2.cvtColor(pair, cv2.COLOR_BGR2RGB)
    fig = new_figure(size_wh)
    ax = fig.add_axes((0.01, 0.02, 0.98, 0.88))
    ax.imshow(rgb, cmap="gray", vmin=0, vmax=255, extent=(0, 2 * w, h, 0))
    for k, y in enumerate(np.linspace(h / (n_lines + 1), h * n_lines / (n_lines + 1), n_lines)):
        ax.axhline(y, color=PALETTE[k % 3 + 1], lw=0.8, alpha=0.9)
    if points_left is not None and points_right is not None:
        pl = np.asarray(points_left, float).reshape(-1, 2)
        pr = np.asarray(points_right, float).reshape(-1, 2)
        ax.scatter(pl[:, 0], pl[:, 1], s=6, color="#00FF66")
        ax.scatter(pr[:, 0] + w, pr[:, 1], s=6, color="#00FF66")
    ax.axvline(w, color="white", lw=2)
    ax.set(xlim=(0, 2 * w), ylim=(h, 0))
    ax.set_axis_off()
    ax.set_title(title, fontsize=11)
    return render(fig)


def table_chart(header: Sequence[str], rows: Sequence[Sequence[str]], *, title: str,
                size_wh: tuple[int, int] | None = None) -> np.ndarray:
    """A table of strings as a picture (the HTML page shows the same table as text)."""
    if size_wh is None:
        size_wh = (max(700, 120 * len(header)), 70 + 21 * (len(rows) + 1))
    fig = new_figure(size_wh)
    ax = fig.add_axes((0.01, 0.01, 0.98, 1 - 50 / size_wh[1]))
    ax.set_axis_off()
    table = ax.table(cellText=[list(r) for r in rows], colLabels=list(header), loc="upper center",
                     cellLoc="left", colLoc="left")
    table.auto_set_font_size(False)
    table.set_fontsize(9)
    # Row height in axes units so that the rows fill the figure whatever their number.
    row_h = (1 - 50 / size_wh[1]) / (len(rows) + 1)
    for cell in table.get_celld().values():
        cell.set_height(row_h)
    for (r, _), cell in table.get_celld().items():
        if r == 0:
            cell.set_facecolor("#E8EEF5")
            cell.set_text_props(weight="bold")
    fig.suptitle(title, y=1 - 12 / size_wh[1], va="top")
    return render(fig)


def depth_error_chart(depth_m: np.ndarray, absolute_mm: Mapping[str, np.ndarray], *,
                      calibrated_range_m: tuple[float, float] | None = None, title: str,
                      size_wh: tuple[int, int] = (1100, 460)) -> np.ndarray:
    """Depth uncertainty vs distance: absolute (mm, log scale) and relative (%) panels.

    Parameters
    ----------
    depth_m : ndarray, shape (M,)
        Distances.
    absolute_mm : mapping
        Curve name -> one-sigma depth error in mm at ``depth_m``.
    calibrated_range_m : tuple of float, optional
        Distances of the calibration boards (shaded): outside it the numbers are extrapolated.
    """
    z = np.asarray(depth_m, float)
    fig = new_figure(size_wh)
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for i, (name, s_mm) in enumerate(absolute_mm.items()):
        s = np.asarray(s_mm, float)
        ax1.plot(z, s, color=PALETTE[i % len(PALETTE)], lw=2, label=name)
        ax2.plot(z, 100 * s / (1000 * z), color=PALETTE[i % len(PALETTE)], lw=2, label=name)
    for ax in (ax1, ax2):
        if calibrated_range_m is not None:
            ax.axvspan(*calibrated_range_m, color="0.9", label="board distances")
        ax.grid(True, color="0.9", which="both")
        ax.set_xlabel("depth Z (m)")
    ax1.set_yscale("log")
    ax1.set(ylabel="one-sigma depth error (mm)")
    ax2.set(ylabel="one-sigma depth error (% of Z)")
    ax2.legend(loc="upper left", fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return render(fig)
