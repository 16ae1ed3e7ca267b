"""An error report of a calibration, from the calibration file alone.

:func:`make_report` writes into a folder:

``residuals.csv``
    Every pair: id, u, v, robot x, y, z (the target's position, with a tool
    offset), mapped x, y, z, residual dx, dy, dz, its length ``error``, the
    predicted 1-sigma error of the mapping there, and whether the fit rejected
    it as an outlier.  The residuals are :meth:`Calibration.pair_residuals`:
    the training residuals, or for a smoother (``<base>+rbf``, which nearly
    interpolates its pairs) the leave-one-out ones, each pair "mapped" by the
    fit to the other pairs; ``report.md`` says which.
``residuals.png``
    The residual of every pair drawn at its pixel, as the pixel displacement
    that the residual corresponds to (the robot-space residual through the
    inverse of the local pixel-to-robot Jacobian of the model), scaled up,
    with a key arrow in robot units.
``predicted_error.png``
    The predicted 1-sigma error (:mod:`eyetohand.fitting.uncertainty`) over the image
    area as a colour map with contours, the calibration pixels and their
    convex hull.
``cv.csv``
    The candidates table of the model choice (from the file when the model was
    chosen with ``auto``, else recomputed from the stored pairs).
``report.md``
    The expected error on new points (:meth:`Calibration.expected_error`) first,
    then the training rms and max, the noise sigma, outliers, the condition
    number, the CV table and the figures.

The image area is the bounding box of the calibration pixels grown by 15 %
on each side (the file does not hold the image size).  For a multi-height
model the map is drawn at the mean height of the pairs.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration.record import Calibration, residual_metrics
from ..core.io import atomic_write_bytes, atomic_write_text
from ..fitting.choice import Selection, choose_model
from ..fitting.uncertainty import ExpectedError, fit_uncertainty
from ..plotting.report import plot_predicted_error, plot_residuals

FILES = ("residuals.csv", "residuals.png", "predicted_error.png", "cv.csv", "report.md")


def _z(cal: Calibration, z: np.ndarray | None = None) -> Any:
    return z if cal.model.multi_height else None


def residual_table(cal: Calibration) -> dict[str, np.ndarray | list[str]]:
    """Per-pair residuals of ``cal`` on its stored pairs (:meth:`Calibration.pair_residuals`, with
    their kind), the training residuals, and the predicted error."""
    p = cal.target_pairs()
    res = cal.pair_residuals()
    mapped = p.xyz + res
    err = np.linalg.norm(res, axis=1)
    pred = np.full(len(p), np.nan)
    try:
        unc = fit_uncertainty(cal.fitted_pairs(), cal.model)
        if math.isfinite(unc.sigma):
            pred = unc.predicted_error(p.uv, _z(cal, p.z))
    except Exception:  # a report without the predicted column rather than none
        pass
    return {"ids": list(p.ids), "uv": p.uv, "xyz": p.xyz, "mapped": mapped, "residual": res, "error": err,
            "predicted": pred, "outlier": ~cal.inliers, "kind": cal.residual_kind, "training": cal.residuals()}


def _csv_residuals(t: dict[str, Any]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["id", "u", "v", "x", "y", "z", "x_mapped", "y_mapped", "z_mapped", "dx", "dy", "dz",
                "error", "predicted_1sigma", "outlier"])
    for i, pid in enumerate(t["ids"]):
        row = [pid, *(repr(float(v)) for v in t["uv"][i]), *(repr(float(v)) for v in t["xyz"][i]),
               *(repr(float(v)) for v in t["mapped"][i]), *(repr(float(v)) for v in t["residual"][i]),
               repr(float(t["error"][i])),
               "" if not np.isfinite(t["predicted"][i]) else repr(float(t["predicted"][i])),
               "yes" if t["outlier"][i] else "no"]
        w.writerow(row)
    return buf.getvalue()


def selection_for(cal: Calibration) -> tuple[Selection, str]:
    """The model-choice table: from the file, or recomputed from its pairs."""
    if cal.selection is not None and cal.selection.rows:
        return cal.selection, "stored in the calibration file"
    outl = cal.outliers.mode if cal.outliers is not None else "none"
    s = choose_model(cal.pairs, optimizer=cal.optimizer.name or "none", seed=cal.optimizer.seed or 0, outliers=outl)
    return s, "recomputed from the stored pairs (the model was chosen by name)"


def _csv_cv(sel: Selection) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["model", "n_params", "dof", "cv_rms", "cv_se", "train_rms", "cv_max", "n_outliers", "chosen",
                "note"])
    for r in sel.rows:
        d = r.to_dict()
        w.writerow([d["model"], d["n_params"], "" if d.get("dof") is None else repr(d["dof"])]
                   + ["" if d[k] is None else repr(d[k]) for k in ("cv_rms", "cv_se", "train_rms", "max")]
                   + [d["n_outliers"], "yes" if r.model == sel.kind else "no", d["note"]])
    return buf.getvalue()


def _md_table(sel: Selection, units: str, fitted: str) -> str:
    lines = [f"| model | parameters | CV rms ({units}) | CV se | train rms | CV max | outliers |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in sel.rows:
        name = f"**{r.model}**" if r.model == sel.kind else r.model
        # a smoother's size is its effective number of parameters, as in the CLI's table
        size = f"{r.dof:.1f} effective" if math.isfinite(r.dof) else f"{r.n_params}"
        if not r.ok:
            lines.append(f"| {name} | {size} | skipped: {r.note} | | | | |")
            continue
        lines.append(f"| {name} | {size} | {r.cv_rms:.4g} | {r.cv_se:.2g} | {r.train_rms:.4g} | "
                     f"{r.max:.4g} | {r.n_outliers} |")
    return "\n".join(lines)


@dataclass
class _Numbers:
    """What ``report.md`` and :func:`make_report`'s answer are made of."""

    metrics_all: dict[str, float]       # training residuals, every pair
    metrics_in: dict[str, float]        # training residuals, the pairs fitted
    shown_in: dict[str, float]          # the residuals of residuals.csv (a smoother's leave-one-out), pairs fitted
    expected: ExpectedError
    sigma: float | None
    dof: int | None
    selection: Selection
    selection_source: str
    cond: Any
    rejected: list[tuple[str, float]]   # (id, residual) of the rejected pairs

    @property
    def cv(self) -> dict[str, Any] | None:
        e = self.expected
        return {"scheme": e.scheme, "rms": e.rms, "se": e.se, "max": e.max} if e.method == "cross-validation" else None


def _numbers(cal: Calibration, t: dict[str, Any]) -> _Numbers:
    inl = ~t["outlier"]
    metrics_all = residual_metrics(t["training"])
    metrics_in = residual_metrics(t["training"][inl]) if inl.any() else metrics_all
    shown_in = residual_metrics(t["residual"][inl]) if inl.any() else residual_metrics(t["residual"])
    expected = cal.expected_error(compute=True)
    try:
        unc = fit_uncertainty(cal.fitted_pairs(), cal.model)
        sigma = unc.sigma if math.isfinite(unc.sigma) else None
        dof = unc.dof
    except Exception:
        sigma, dof = None, None
    sel, sel_source = selection_for(cal)
    cond = cal.diagnostics.get("condition_number", cal.model.state.get("condition_number"))
    rejected = [(i, float(e)) for i, e, o in zip(t["ids"], t["error"], t["outlier"]) if o]
    return _Numbers(metrics_all, metrics_in, shown_in, expected, sigma, dof, sel, sel_source, cond, rejected)


def _md_quantities(cal: Calibration, t: dict[str, Any], k: _Numbers, err_stats: dict[str, float]) -> list[str]:
    """The report's first lines: what was fitted, and the table of its numbers."""
    u = cal.units
    expected = k.expected
    if expected.rms is not None:
        se = f", se {expected.se:.2g} {u}" if expected.se is not None else ""
        headline = f"| **expected error on new points** ({expected.how}) | **{expected.rms:.4g} {u}** rms{se} |"
    else:
        headline = (f"| expected error on new points | not available ({expected.how}"
                    f"{': ' + expected.note if expected.note else ''}) |")
    md = [f"# Calibration report: model {cal.model.kind}", "",
          f"{len(cal.pairs)} pairs, {cal.model.size_text()}, robot units {u}, optimizer "
          f"{cal.optimizer.name or 'none'}, eyetohand {cal.eyetohand_version}.", "",
          "| quantity | value |", "| --- | ---: |", headline,
          f"| training rms residual, all pairs | {k.metrics_all['rms']:.4g} {u} |",
          f"| training max residual, all pairs | {k.metrics_all['max']:.4g} {u} |"]
    if k.rejected:
        md += [f"| training rms residual, inliers ({int((~t['outlier']).sum())}) | {k.metrics_in['rms']:.4g} {u} |",
               f"| training max residual, inliers | {k.metrics_in['max']:.4g} {u} |"]
    if t["kind"] != "training":
        md.append(f"| {t['kind']} rms residual, pairs fitted (closed form, at the chosen smoothing) | "
                  f"{k.shown_in['rms']:.4g} {u} |")
    if cal.model.smoother and k.sigma is None:
        noise = (f"not available: the residual correction spends {cal.model.dof:.1f} of the "
                 f"{2 * len(cal.fitted_pairs())} degrees of freedom (its CV rms is its error estimate) |")
    else:
        noise = f"{k.sigma:.4g} {u}, {k.dof} degrees of freedom |" if k.sigma is not None else "not available |"
    md.append("| noise sigma per coordinate (SSR / (m - p)) | " + noise)
    if err_stats:
        md.append(f"| predicted 1-sigma error over the map | {err_stats['min']:.3g} to {err_stats['max']:.3g} {u} |")
    md.append(f"| condition number | {k.cond:.3g} |" if isinstance(k.cond, (int, float))
              else "| condition number | not stored |")
    md.append(f"| outliers rejected | {len(k.rejected)} |")
    md.append("")
    return md


def _md_sections(cal: Calibration, t: dict[str, Any], k: _Numbers) -> list[str]:
    """The report's sections after its table: warnings, rejected pairs, model choice, figures."""
    u = cal.units
    md: list[str] = []
    warns = [str(w) for w in cal.diagnostics.get("warnings", []) or []]
    if warns:
        md += ["## Warnings", ""] + [f"- {w}" for w in warns] + [""]
    if k.rejected:
        md += ["## Rejected pairs", "", "| id | residual |", "| --- | ---: |"]
        md += [f"| {i} | {e:.4g} {u} |" for i, e in k.rejected]
        md.append("")
    if t["kind"] == "training":
        kind_text = ("Training residuals: the fit's own, on the pairs it was fitted to (smaller than the "
                     "error on new points).")
    else:
        kind_text = ("Leave-one-out residuals: each pair as the fit to the other pairs maps it (a "
                     "residual-corrected model nearly interpolates its pairs: its training residuals, "
                     f"rms {k.metrics_in['rms']:.2g} {u}, say nothing about new points).")
    sel = k.selection
    md += ["## Model choice", "", f"Cross-validation table ({sel.scheme}), {k.selection_source}; "
           f"chosen: {sel.kind} ({sel.reason}).", "", _md_table(sel, u, cal.model.kind), "",
           "## Residuals", "", "![residuals](residuals.png)", "",
           f"{kind_text} Per pair: `residuals.csv`. Arrows: each pair's residual as the pixel displacement it "
           "corresponds to, magnified; the key arrow is in robot units.", "",
           "## Predicted error", "", "![predicted error](predicted_error.png)", "",
           "Measurement noise of the calibration pairs propagated through the fit (1 sigma, radial). "
           "It does not include model bias, the robot's repeatability at run time or the detection "
           "error of new points (see docs/errors.md). Outside the convex hull it grows quickly.", ""]
    return md


def make_report(cal: Calibration | str | Path, out_dir: str | Path) -> dict[str, Any]:
    """Write the report files (:data:`FILES`) for ``cal`` into ``out_dir``.

    Parameters
    ----------
    cal : Calibration or path
        A calibration, or the path of a calibration file (loaded and checked
        first: nothing is written when it is bad).
    out_dir : str or Path
        Folder to write (created if needed; the files in it are replaced
        atomically one by one).

    Returns
    -------
    dict
        The numbers in ``report.md``: ``expected`` (:meth:`Calibration.expected_error`, as a
        dict), the training residuals' ``rms``, ``max``, ``n`` (all pairs, rejected ones
        included), ``rms_inliers``, ``max_inliers``, ``n_inliers`` (the pairs fitted), ``cv``,
        ``residual_kind`` and ``rms_shown`` (the rms of the residuals in ``residuals.csv`` on the
        pairs fitted: a smoother's leave-one-out), ``noise_sigma``, ``dof``,
        ``condition_number``, ``outliers``, ``predicted_error`` (min/max over the map), ``files``.
    """
    if not isinstance(cal, Calibration):
        cal = Calibration.load(cal)
    out = Path(out_dir)
    t = residual_table(cal)
    k = _numbers(cal, t)
    res_png = plot_residuals(cal, t)
    err_png, err_stats = plot_predicted_error(cal)
    md = _md_quantities(cal, t, k, err_stats) + _md_sections(cal, t, k)

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "residuals.csv", _csv_residuals(t))
    atomic_write_bytes(out / "residuals.png", res_png)
    atomic_write_bytes(out / "predicted_error.png", err_png)
    atomic_write_text(out / "cv.csv", _csv_cv(k.selection))
    atomic_write_text(out / "report.md", "\n".join(md))
    return {"expected": k.expected.to_dict(), "rms": k.metrics_all["rms"], "max": k.metrics_all["max"],
            "n": k.metrics_all["n"], "rms_inliers": k.metrics_in["rms"], "max_inliers": k.metrics_in["max"],
            "n_inliers": int((~t["outlier"]).sum()), "residual_kind": t["kind"], "rms_shown": k.shown_in["rms"],
            "cv": k.cv, "noise_sigma": k.sigma, "dof": k.dof,
            "condition_number": k.cond, "outliers": [i for i, _ in k.rejected], "predicted_error": err_stats,
            "chosen": k.selection.kind, "files": [str(out / f) for f in FILES]}
