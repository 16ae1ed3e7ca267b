"""The figures of a calibration's error report (:func:`eyetohand.analysis.report.make_report`):
its residual vectors (``residuals.png``) and its predicted-error map (``predicted_error.png``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..calibration.record import Calibration, residual_metrics
from ..fitting.uncertainty import error_map, fit_uncertainty, image_grid
from . import nice_number, png, pyplot


def _axes_image(ax: Any, U: np.ndarray, V: np.ndarray) -> None:
    ax.set_xlim(U.min(), U.max())
    ax.set_ylim(V.max(), V.min())          # v down, as in the image
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")


def plot_residuals(cal: Calibration, t: dict[str, Any]) -> bytes:
    """PNG of the residual vectors drawn over the image area (``t``: the report's
    :func:`~eyetohand.analysis.report.residual_table`)."""
    plt = pyplot()
    p = cal.pairs
    U, V = image_grid(p, shape=(2, 2))
    J = cal.model.pixel_jacobian(p.uv, p.z)[:, :2, :]
    duv = cal.pixel_residuals()                                         # pixel-equivalent residual
    dets = np.abs(np.linalg.det(J))
    robot_per_px = float(np.sqrt(np.median(dets))) if np.all(np.isfinite(dets)) else 1.0
    span = float(max(U.max() - U.min(), V.max() - V.min()))
    inl = ~t["outlier"]
    big = float(np.max(np.linalg.norm(duv[inl], axis=1))) if inl.any() else float(np.max(np.linalg.norm(duv, axis=1)))
    scale = 0.08 * span / big if big > 0 else 1.0           # longest inlier arrow: 8 % of the area
    key_robot = nice_number(big * robot_per_px * 0.5) if big > 0 else 1.0
    key_px = key_robot / robot_per_px

    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    ax.scatter(p.uv[:, 0], p.uv[:, 1], s=10, c="k", zorder=3)
    q = ax.quiver(p.uv[inl, 0], p.uv[inl, 1], duv[inl, 0] * scale, duv[inl, 1] * scale, angles="xy",
                  scale_units="xy", scale=1, color="tab:blue", width=0.004, zorder=4)
    if (~inl).any():
        _outlier_arrows(ax, cal, p.uv[~inl], duv[~inl], t["error"][~inl], span)
    # key arrow in robot units, above the plot on the right
    ax.quiverkey(q, X=0.72, Y=1.025, U=key_px * scale, coordinates="axes", labelpos="E",
                 label=f"{key_robot:g} {cal.units} (magnified {scale:.3g}x)", fontproperties={"size": 9})
    _axes_image(ax, U, V)
    m = residual_metrics(t["residual"][inl]) if inl.any() else cal.metrics
    which = f" of {int(inl.sum())} inliers ({int((~inl).sum())} rejected)" if (~inl).any() else ""
    ax.set_title(f"{t['kind']} residuals{which}, model {cal.model.kind}: rms {m['rms']:.4g} {cal.units}, "
                 f"max {m['max']:.4g} {cal.units}\ndrawn as the equivalent pixel displacement", fontsize=10,
                 loc="left", pad=14)
    fig.tight_layout()
    return png(fig)


def _outlier_arrows(ax: Any, cal: Calibration, uv: np.ndarray, duv: np.ndarray, errors: np.ndarray,
                    span: float) -> None:
    """The rejected pairs' residuals: they would leave the picture at the inliers'
    magnification, so their direction only, labelled with their size."""
    length = np.linalg.norm(duv, axis=1, keepdims=True)
    d = duv / np.where(length > 0, length, 1.0) * 0.12 * span
    ax.quiver(uv[:, 0], uv[:, 1], d[:, 0], d[:, 1], angles="xy", scale_units="xy", scale=1,
              color="tab:red", width=0.004, zorder=4, label="rejected as outlier (direction only)")
    for (uu, vv), e in zip(uv, errors):
        ax.text(uu, vv, f" {e:.3g} {cal.units}", color="tab:red", fontsize=8, zorder=5)
    ax.legend(loc="lower right", fontsize=8)


def plot_predicted_error(cal: Calibration) -> tuple[bytes, dict[str, float]]:
    """PNG of the predicted 1-sigma error map with the pixels and their convex hull, and the
    map's min and max (:func:`predicted_error_figure`)."""
    fig, stats = predicted_error_figure(cal)
    return png(fig), stats


def predicted_error_figure(cal: Calibration) -> tuple[Any, dict[str, float]]:
    """The figure of :func:`plot_predicted_error` (a pyplot ``Figure``: close it) and the map's
    min and max.  The legend is the figure's, below the axes, where it covers no contour label."""
    plt = pyplot()
    fp = cal.fitted_pairs()
    smoother = cal.model.smoother
    unc = fit_uncertainty(fp, cal.model)
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    stats: dict[str, float] = {}
    if math.isfinite(unc.sigma) and not smoother:
        U, V, stats, title = _error_contours(fig, ax, cal, unc)
    else:
        U, V = image_grid(cal.pairs, shape=(2, 2))
        title = ("predicted error: not available for a residual-corrected model (its CV rms is its error "
                 "estimate)" if smoother else "predicted error: not available (no degrees of freedom left)")
    ax.scatter(cal.pairs.uv[:, 0], cal.pairs.uv[:, 1], s=12, c="w", edgecolors="k", zorder=3,
               label="calibration pixels")
    _hull_outline(ax, cal)
    _axes_image(ax, U, V)
    ax.set_title(title + "\ncovers calibration noise only (not model bias)", fontsize=10)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(handles) or 1, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return fig, stats


def _error_contours(fig: Any, ax: Any, cal: Calibration, unc: Any
                    ) -> tuple[np.ndarray, np.ndarray, dict[str, float], str]:
    """The predicted error as filled contours on geometric levels, with its colour bar; returns
    the grid, the map's min and max and the title."""
    from matplotlib.colors import LogNorm
    U, V, E = error_map(unc, cal.pairs, shape=(90, 120))
    # geometric levels: the error grows fast outside the calibrated area, and the
    # interesting variation is inside it
    lo, hi = float(E.min()), float(E.max())
    levels = np.geomspace(lo, hi * (1 + 1e-9), 15) if hi > lo > 0 else 14
    cf = ax.contourf(U, V, E, levels=levels, cmap="viridis",
                     norm=LogNorm(lo, hi) if hi > lo > 0 else None)
    cs = ax.contour(U, V, E, levels=cf.levels[1::3], colors="w", linewidths=0.6)
    ax.clabel(cs, fmt=lambda x: f"{x:.2g}", fontsize=7, inline_spacing=2)
    cb = fig.colorbar(cf, ax=ax, label=f"predicted 1-sigma error ({cal.units})")
    cb.set_ticks(cf.levels[::2])
    cb.set_ticklabels([f"{x:.2g}" for x in cf.levels[::2]])
    at = f" at z = {float(np.mean(cal.pairs.z)):.4g}" if cal.model.multi_height else ""
    title = f"predicted error{at}, model {cal.model.kind} (noise sigma {unc.sigma:.3g} {cal.units})"
    return U, V, {"min": float(E.min()), "max": float(E.max())}, title


def _hull_outline(ax: Any, cal: Calibration) -> None:
    """The calibrated area kept in the file (the hull of the pixels fitted), else the hull of the
    pairs' pixels; nothing for collinear pixels (they have no hull)."""
    from scipy.spatial import ConvexHull
    stored = cal.diagnostics.get("hull")
    try:
        if stored:
            hv = np.asarray(stored, dtype=float).reshape(-1, 2)
        else:
            hv = cal.pairs.uv[ConvexHull(cal.pairs.uv).vertices]
        hv = np.vstack([hv, hv[:1]])
        ax.plot(hv[:, 0], hv[:, 1], "r--", lw=1.2, label="convex hull (calibrated area)")
    except Exception:  # collinear pixels have no hull
        pass


__all__ = ["plot_predicted_error", "plot_residuals", "predicted_error_figure"]
