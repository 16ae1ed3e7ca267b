"""Figures of a verification (:class:`eyetohand.analysis.verify.Verification`) and of a history
of them: ``eyetohand verify --plot`` and ``eyetohand history --plot``."""

from __future__ import annotations

import datetime as _dt
from typing import Any

import numpy as np

from ..core.errors import InputError
from . import nice_number, png, pyplot, wrap


def plot_verification(v: Any) -> bytes:
    """PNG: the fresh residuals of the verification ``v`` over the image (as pixel shifts,
    magnified, with the fitted pattern) and every pair's error beside its expected size and the
    tolerance."""
    plt = pyplot()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5.4), gridspec_kw={"width_ratios": [1.15, 1]})
    _residual_panel(ax, v)
    _error_panel(bx, v)
    fig.tight_layout()
    return png(fig)


def _residual_panel(ax: Any, v: Any) -> None:
    """The fresh pairs' residuals as magnified pixel shifts, the calibrated area and its centre."""
    u = v.units
    uv, d = v.uv, v.duv
    ok = np.all(np.isfinite(d), axis=1)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    span = float(max(np.max(hi - lo), 1.0))
    big = float(np.max(np.linalg.norm(d[ok], axis=1), initial=0.0))
    scale = 0.12 * span / big if big > 0 else 1.0
    colours = np.where(v.inside, "tab:blue", "tab:purple")
    ax.scatter(uv[:, 0], uv[:, 1], s=10, c="k", zorder=3)
    q = ax.quiver(uv[ok, 0], uv[ok, 1], d[ok, 0] * scale, d[ok, 1] * scale, angles="xy", scale_units="xy",
                  scale=1, color=list(colours[ok]), width=0.004, zorder=4)
    if big > 0:
        err_per_px = float(np.median(v.errors[ok] / np.maximum(np.linalg.norm(d[ok], axis=1), 1e-300)))
        key = nice_number(0.5 * big * err_per_px)
        ax.quiverkey(q, X=0.70, Y=1.03, U=key / err_per_px * scale, coordinates="axes", labelpos="E",
                     label=f"{key:g} {u} (magnified {scale:.3g}x)", fontproperties={"size": 9})
    ax.plot(*v.pattern.centre_uv, "+", color="tab:gray", ms=12, zorder=2)
    hull = np.asarray(v.calibration.get("hull") or [], dtype=float).reshape(-1, 2)
    if len(hull) >= 3:
        hv = np.vstack([hull, hull[:1]])
        ax.plot(hv[:, 0], hv[:, 1], "--", color="tab:gray", lw=1.0, label="calibrated area")
        lo, hi = np.minimum(lo, hull.min(axis=0)), np.maximum(hi, hull.max(axis=0))
        span = float(max(np.max(hi - lo), 1.0))
    if (~v.inside).any():
        ax.plot([], [], color="tab:purple", label="outside the calibrated area")
    if len(hull) >= 3 or (~v.inside).any():
        ax.legend(fontsize=8, loc="lower right")
    pad = 0.12 * span
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(hi[1] + pad, lo[1] - pad)             # v down, as in the image
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(f"fresh residuals ({v.n} pairs): rms {v.rms:.3g} {u}, max {v.max:.3g} {u}\n"
                 + wrap(v.pattern.text, 70), fontsize=9, loc="left", pad=16)


def _error_panel(bx: Any, v: Any) -> None:
    """Every fresh pair's error as a bar, its expected size, the tolerance and the rms."""
    u = v.units
    x = np.arange(v.n)
    bx.bar(x, v.errors, color=np.where(v.errors > v.tolerance, "tab:red", "tab:blue"), width=0.7,
           label="error (red: above the tolerance)")
    if np.isfinite(v.expected).any():
        bx.plot(x, v.expected, "k_", ms=14, mew=2, label="expected (1 sigma)")
    bx.axhline(v.tolerance, color="tab:red", ls="--", lw=1.2, label=f"tolerance (rms) {v.tolerance:.3g} {u}")
    bx.axhline(v.rms, color="tab:green", lw=1.2, label=f"rms {v.rms:.3g} {u}")
    bx.set_xticks(x)
    bx.set_xticklabels(v.ids, rotation=90 if v.n > 12 else 0, fontsize=7 if v.n > 12 else 9)
    bx.set_xlabel("fresh pair")
    bx.set_ylabel(f"error ({u})")
    bx.legend(fontsize=8, loc="best")
    bx.set_title(f"{v.verdict.upper()} (rms against the tolerance: {v.tolerance_rule})", fontsize=9, loc="left")


def plot_history(records: list[Any]) -> bytes:
    """PNG: rms and max error of every verification of ``records`` over time, with the
    tolerance; a vertical line where the calibration changes."""
    if not records:
        raise InputError("the history is empty: nothing to plot")
    plt = pyplot()
    t = [_dt.datetime.fromisoformat(r.verified) for r in records]
    rms = np.array([r.rms for r in records])
    mx = np.array([r.max for r in records])
    tol = np.array([r.tolerance for r in records])
    passed = np.array([r.passed for r in records])
    u = records[-1].units
    fig, ax = plt.subplots(figsize=(9, 4.6))
    keys = [r.calibration.get("key") for r in records]
    # one line per calibration: a refit starts a new one
    starts = [0] + [i for i in range(1, len(records)) if keys[i] != keys[i - 1]] + [len(records)]
    for j, (a, b) in enumerate(zip(starts[:-1], starts[1:])):
        ax.plot(t[a:b], rms[a:b], "-", color="tab:blue", lw=1.2, label="rms" if j == 0 else None)
        ax.plot(t[a:b], mx[a:b], ".-", color="tab:orange", lw=1.0, alpha=0.8, label="max" if j == 0 else None)
        ax.step(t[a:b], tol[a:b], where="post", color="tab:red", ls="--", lw=1.2, marker="_", ms=12,
                label="tolerance (on the rms)" if j == 0 else None)
        if a:
            ax.axvline(t[a], color="tab:gray", lw=0.8, ls=":")
    ax.scatter([ti for ti, p in zip(t, passed) if p], rms[passed], c="tab:blue", zorder=3, s=22, label="pass")
    ax.scatter([ti for ti, p in zip(t, passed) if not p], rms[~passed], c="tab:red", marker="x", zorder=3, s=40,
               label="fail")
    top = float(max(mx.max(), tol.max())) * 1.25
    for a in starts[1:-1]:
        ax.text(t[a], top, f" calibration {keys[a][:8]}", fontsize=7, color="tab:gray", va="top", rotation=90)
    ax.set_ylim(0, top)
    ax.set_ylabel(f"error on fresh pairs ({u})")
    ax.set_title(f"verification history: {len(records)} verifications, "
                 f"{len(set(keys))} calibration{'s' if len(set(keys)) > 1 else ''}", fontsize=10, loc="left")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.autofmt_xdate()
    fig.tight_layout()
    return png(fig)


__all__ = ["plot_history", "plot_verification"]
