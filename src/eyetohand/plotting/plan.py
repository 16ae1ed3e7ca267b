"""The predicted-error map of a point plan (:func:`eyetohand.analysis.plan.plan`):
``eyetohand plan --error-map``."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import png, pyplot


def error_map_png(plan: Any, compare: tuple[str, np.ndarray, Any] | None = None) -> bytes:
    """PNG of the predicted error over the area of ``plan`` (a :class:`~eyetohand.analysis.plan.Plan`)
    with the planned positions; with ``compare`` (label, positions, its
    :class:`~eyetohand.analysis.plan.Prediction`), the other plan beside it on the same colour scale."""
    plt = pyplot()
    from matplotlib.colors import LogNorm

    panels = [("planned", plan.calibration_positions, plan.prediction)]
    if compare is not None:
        panels.append(compare)
    lo = min(float(p.error.min()) for _, _, p in panels)
    hi = max(float(p.error.max()) for _, _, p in panels)
    levels = np.geomspace(lo, hi * (1 + 1e-9), 15) if hi > lo > 0 else 14
    fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 6.0), squeeze=False,
                             layout="constrained")
    u = plan.units
    outline = np.vstack([plan.corners, plan.corners[:1]])
    for ax, (label, pos, pred) in zip(axes[0], panels):
        X, Y = pred.xyz[..., 0], pred.xyz[..., 1]
        cf = ax.contourf(X, Y, pred.error, levels=levels, cmap="viridis",
                         norm=LogNorm(lo, hi) if hi > lo > 0 else None)
        ax.plot(outline[:, 0], outline[:, 1], "k-", lw=1.0, label="area")
        ax.scatter(pos[:, 0], pos[:, 1], s=16, c="w", edgecolors="k", zorder=3, label="calibration positions")
        if label == "planned" and "rotation" in plan.kinds:
            r = plan.positions[np.array([k == "rotation" for k in plan.kinds])]
            ax.scatter(r[:1, 0], r[:1, 1], s=90, marker="*", c="tab:red", zorder=4, label="rotation poses")
        ax.set_aspect("equal")
        ax.set_xlabel(f"robot x ({u})")
        ax.set_ylabel(f"robot y ({u})")
        ax.set_title(f"{label}: {pred.n_pairs} positions, model {pred.model}\n"
                     f"predicted error rms {pred.rms:.3g} {u}, max {pred.max:.3g} {u}", fontsize=10)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, fontsize=7, frameon=False)
    cb = fig.colorbar(cf, ax=list(axes[0]), label=f"predicted 1-sigma error ({u})")
    ticks = cf.levels[::2]
    cb.set_ticks(ticks)
    cb.set_ticklabels([f"{x:.2g}" for x in ticks])
    return png(fig, dpi=100)


__all__ = ["error_map_png"]
