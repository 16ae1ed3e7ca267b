"""Reproduction of the paper's section V from the bundled data.

Fit on Table 1 (16 pairs), check on Table 2's 9 points, for each method:

* ``linear``: model ``paper``, optimizer ``none`` (the linear solution of
  eq. (8)-(13), section III);
* ``hybrid PSO``: model ``paper``, optimizer ``pso`` with a preset (section IV);
* ``least squares``: model ``paper``, optimizer ``lsq`` (exact minimum of
  eq. (16)), for reference, when that optimizer is registered;
* ``eyetohand default``: :func:`eyetohand.calibrate` with its defaults;
* ``reference19``: the conventional method of the paper's reference [19]
  (camera calibration with OpenCV's ``calibrateCamera`` on the plane, then
  ray-plane intersection, :mod:`eyetohand.analysis.baseline`), run here on Table 1.

Beside them, the paper's own printed predictions of the check points
(``datasets.paper().printed``: Table 2 for ref. [19], Table 3 linear, Table 4
hybrid PSO), compared with the same actual coordinates.  These are the paper's
printed figures, not computed here, and are labelled so everywhere.

:func:`reproduce` returns a :class:`PaperReproduction`; with ``out_dir`` it
also writes ``report.md``, per-point CSV tables like Tables 3 and 4,
``summary.csv``, ``results.json``, Fig. 4 (``fig4_fitness.png``) and Fig. 5
(``fig5_errors.png``).  The web service calls ``reproduce(...).to_dict()``:
its keys are stable (``schema_version`` changes when they do).
"""

from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..version import __version__
from . import baseline
from ..data.datasets import paper as paper_data
from ..core.errors import InputError
from ..core.io import atomic_write_bytes, atomic_write_text
from ..models.paper import PaperModel
from ..fitting.pipeline import fit_model
from ..core.formatting import format_lengths
from ..core.numerics import dlt_system
from ..data.pairs import PointPairs
from ..fitting.uncertainty import ExpectedError, describe, expected_error
from ..optimize.pso import PRESETS
from ..calibration.calibrate import calibrate
from ..plotting.paper import figure_errors, figure_fitness

SCHEMA = "eyetohand.paper_reproduction"
#: 2: the computed reference [19] method (key ``reference19``) among the methods
SCHEMA_VERSION = 2
#: label of the reference [19] method as computed here (the printed Table 2 keeps its own label)
REFERENCE19_LABEL = "reference [19] method, computed by this package (OpenCV calibrateCamera + plane intersection)"

#: the paper's printed tables: key in ``datasets.paper().printed`` -> (method key, label)
PRINTED = {
    "reference19": ("paper_table2_reference19", "paper's Table 2 (method of ref. [19]), printed"),
    "linear": ("paper_table3_linear", "paper's Table 3 (linear, unoptimised), printed"),
    "hybrid_pso": ("paper_table4_hybrid_pso", "paper's Table 4 (hybrid PSO), printed"),
}


def error_summary(norm: np.ndarray) -> dict[str, float]:
    """rms, mean and max of per-point 2-norm errors ``norm`` (M,)."""
    return {"rms": float(np.sqrt(np.mean(norm ** 2))), "mean": float(np.mean(norm)),
            "max": float(np.max(norm)), "n": int(norm.size)}


@dataclass
class MethodResult:
    """One method's predictions of the check points.

    Attributes
    ----------
    key, label : str
        Short key (``linear``, ``hybrid_pso``, ``lsq``, ``paper_table3_linear``, ...)
        and a label for tables.
    source : str
        ``"computed"`` (here, from Table 1) or ``"printed"`` (the paper's table).
    predicted : (9, 3) or (9, 2) ndarray
        Robot coordinates of the check points (printed tables give x, y only).
    error : same shape as ``predicted``
        Predicted minus actual.
    norm : (9,) ndarray
        2-norm of each row of ``error``.
    info : dict
        For computed methods: model, optimizer, settings, seed, fitness
        (eq. (16) on Table 1), fitness_start, calibration error summary,
        optimizer message, nfev, seconds, params; empty for printed ones.
    history : list of float
        Best fitness after each generation (PSO) or iteration.
    """

    key: str
    label: str
    source: str
    predicted: np.ndarray
    error: np.ndarray
    norm: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)
    history: list[float] = field(default_factory=list)

    @property
    def summary(self) -> dict[str, float]:
        return error_summary(self.norm)

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "label": self.label, "source": self.source,
                "predicted": self.predicted.tolist(), "error": self.error.tolist(),
                "norm": self.norm.tolist(), "summary": self.summary, "info": self.info,
                "history": [float(h) for h in self.history]}


@dataclass
class PaperReproduction:
    """The section V reproduction: computed and printed methods on the 9 check points.

    Attributes
    ----------
    seed : int
    preset : str
        PSO preset used for ``hybrid_pso``.
    check : PointPairs
        Table 2's check points with their actual robot coordinates.
    calibration : PointPairs
        Table 1.
    methods : list of MethodResult
        Computed methods first, then the paper's printed ones.
    implied : dict
        What the paper's printed Tables 3 and 4 imply about their mapping
        (see :func:`implied_by_printed`).
    as_written : dict
        Check errors of eq. (5)-(6) solved as written (:func:`solve_as_written`).
    files : dict of str -> str
        Files written (name -> path), empty without ``out_dir``.
    seconds : float
        Wall time of the computation (without writing files).
    """

    seed: int
    preset: str
    check: PointPairs
    calibration: PointPairs
    methods: list[MethodResult]
    implied: dict[str, Any] = field(default_factory=dict)
    as_written: dict[str, Any] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0

    def method(self, key: str) -> MethodResult:
        for m in self.methods:
            if m.key == key:
                return m
        raise KeyError(key)

    def summary_rows(self) -> list[dict[str, Any]]:
        """One row per method: key, label, source, rms, mean, max (mm) on the check points."""
        return [{"key": m.key, "label": m.label, "source": m.source, **m.summary} for m in self.methods]

    def summary_table(self) -> str:
        """The summary as aligned plain text (what ``eyetohand paper`` prints)."""
        u = self.check.units
        rows = self.summary_rows()
        w = max(len(r["label"]) for r in rows)
        head = f"{'method':<{w}}  {'rms':>8}  {'mean':>8}  {'max':>8}   (2-norm error on the {len(self.check)} check points, {u})"
        lines = [head]
        for r in rows:
            lines.append(f"{r['label']:<{w}}  {r['rms']:8.5f}  {r['mean']:8.5f}  {r['max']:8.5f}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "eyetohand_version": __version__,
            "seed": self.seed,
            "preset": self.preset,
            "units": self.check.units,
            "calibration": {"n": len(self.calibration), "ids": list(self.calibration.ids)},
            "check": {"ids": list(self.check.ids), "uv": self.check.uv.tolist(), "xyz": self.check.xyz.tolist()},
            "methods": [m.to_dict() for m in self.methods],
            "summary": self.summary_rows(),
            "implied_by_printed": self.implied,
            "as_written": self.as_written,
            "files": dict(self.files),
            "seconds": self.seconds,
        }


def implied_by_printed(data=None) -> dict[str, Any]:
    """What the paper's printed check-point predictions imply about its mappings.

    The paper's model is affine in ``(u, v)`` at one height, so each printed
    table of predictions should be an affine function of the check pixels.
    For each printed table this fits ``x, y = A (u, v, 1)`` to its 9 rows by
    least squares, reports the residual (the printed 4-decimal rounding
    alone gives about 3e-5 mm) and applies the fitted map to Table 1, giving
    the fitness of eq. (16) (over x, y) that the paper's own parameters
    would have had on the calibration pairs.  These are derived from the
    paper's printed numbers, not from its (unpublished) parameters.

    Returns
    -------
    dict : key -> {"affine_residual_rms", "calibration_fitness_xy", "calibration_rms_xy"}
    """
    d = data or paper_data()
    A9 = np.column_stack([d.check.uv, np.ones(len(d.check))])
    A16 = np.column_stack([d.calibration.uv, np.ones(len(d.calibration))])
    out: dict[str, Any] = {}
    for name, pred in d.printed.items():
        coef, *_ = np.linalg.lstsq(A9, pred, rcond=None)
        res = A9 @ coef - pred
        r16 = A16 @ coef - d.calibration.xyz[:, :2]
        out[PRINTED[name][0]] = {
            "affine_residual_rms": float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))),
            "calibration_fitness_xy": float(np.sqrt(np.sum(r16 ** 2))),
            "calibration_rms_xy": float(np.sqrt(np.mean(np.sum(r16 ** 2, axis=1)))),
        }
    return out


def solve_as_written(data=None) -> dict[str, dict[str, float]]:
    """Eq. (5)-(6) solved as the paper writes them, by several textbook routes.

    ``a34 = 1``, the 2n x 11 system of eq. (5) on the raw (unnormalised)
    Table 1, ``b_ij = a_ij / Z_c`` with ``Z_c`` the mean depth, then eq. (13)
    on the check points.  As every point of Table 1 has the same z the system
    has rank 9, not 11, and each route returns a different member of the
    solution family: this shows how ill-posed the as-written solve is, and that
    the check error of a "linear solution" depends on the numerics.  Not used
    by any method; reported for the discussion of Table 3.

    Returns
    -------
    dict : route -> {"rank", "condition_number", "check_rms", "check_max"} (x, y error, robot units)
    """
    d = data or paper_data()
    c, ck = d.calibration, d.check
    n = len(c)
    # eq. (5): the DLT system of uv ~ A [xyz, 1] with a34 = 1 moved to the right-hand side
    G = dlt_system(c.xyz, c.uv)
    G, U = G[:, :11], -G[:, 11]
    routes = {
        "normal equations, inverse": lambda: np.linalg.inv(G.T @ G) @ G.T @ U,
        "normal equations, solve": lambda: np.linalg.solve(G.T @ G, G.T @ U),
        "lstsq (SVD, minimum norm)": lambda: np.linalg.lstsq(G, U, rcond=None)[0],
        "pseudo-inverse": lambda: np.linalg.pinv(G) @ U,
    }
    rank = int(np.linalg.matrix_rank(G))
    cond = float(np.linalg.cond(G))
    state = PaperModel.fit(c).state
    out: dict[str, dict[str, float]] = {}
    for name, solve in routes.items():
        with np.errstate(all="ignore"):
            try:
                a = solve()
            except np.linalg.LinAlgError:
                continue
            A = np.append(a, 1.0).reshape(3, 4)
            Zc = float(np.mean(np.column_stack([c.xyz, np.ones(n)]) @ A[2]))
            m = PaperModel((A / Zc).ravel(), state)
            e = np.linalg.norm(m.forward(m.params, ck.uv, ck.z)[:, :2] - ck.xyz[:, :2], axis=1)
        out[name] = {"rank": rank, "condition_number": cond,
                     "check_rms": float(np.sqrt(np.mean(e ** 2))), "check_max": float(np.max(e))}
    return out


def reproduce(seed: int = 0, preset: str = "paper", out_dir: str | Path | None = None) -> PaperReproduction:
    """Reproduce section V: fit Table 1, predict Table 2's check points, compare with Tables 2-4.

    Parameters
    ----------
    seed : int
        Seed of the hybrid PSO (``np.random.default_rng(seed)``).
    preset : str
        PSO preset, ``"paper"`` or ``"scaled"``.
    out_dir : path, optional
        Folder for report, tables and figures (created if missing).  Nothing
        is written without it, nor when an argument is invalid.

    Returns
    -------
    PaperReproduction
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"`seed` must be a non-negative integer; got {seed!r}")
    if preset not in PRESETS:
        raise InputError(f"`preset` must be one of {', '.join(PRESETS)}; got {preset!r}")
    seed = int(seed)
    t0 = time.perf_counter()
    d = paper_data()
    cal_pairs, check = d.calibration, d.check
    runs = [("linear", "linear (computed)", "none", None),
            ("hybrid_pso", f"hybrid PSO, preset {preset} (computed)", "pso", {"preset": preset}),
            ("lsq", "least squares, eq. (16) (computed)", "lsq", None)]
    methods: list[MethodResult] = []
    for key, label, opt, settings in runs:
        t = time.perf_counter()
        # the fit pipeline of eyetohand.calibrate, without its file-level diagnostics
        fit = fit_model(cal_pairs, PaperModel.kind, opt, settings=settings, seed=seed)
        model, res = fit.model, fit.result
        dt = time.perf_counter() - t
        pred = model.forward(model.params, check.uv, check.z)
        err = pred - check.xyz
        info = {"model": model.kind, "optimizer": opt, "seed": seed, "settings": res.settings,
                "fitness": float(res.fitness), "fitness_start": float(res.fitness_start),
                "calibration": error_summary(np.linalg.norm(model.residuals(cal_pairs), axis=1)),
                "expected": _expected(model, cal_pairs).to_dict(),
                "message": res.message, "nfev": int(res.nfev), "seconds": dt,
                "params": [float(p) for p in model.params], "param_names": model.names}
        methods.append(MethodResult(key, label, "computed", pred, err, np.linalg.norm(err, axis=1), info,
                                    list(res.history)))
    methods.append(_eyetohand_default(cal_pairs, check, seed))
    methods.append(reference19(cal_pairs, check))
    for name, pred in d.printed.items():
        key, label = PRINTED[name]
        err = pred - check.xyz[:, :2]
        methods.append(MethodResult(key, label, "printed", pred.copy(), err, np.linalg.norm(err, axis=1)))
    rep = PaperReproduction(seed=seed, preset=preset, check=check, calibration=cal_pairs, methods=methods,
                            implied=implied_by_printed(d), as_written=solve_as_written(d),
                            seconds=time.perf_counter() - t0)
    if out_dir is not None:
        rep.files = write_outputs(rep, Path(out_dir))
    return rep


def _expected(model: Any, pairs: PointPairs) -> ExpectedError:
    """The expected error on new points of ``model`` fitted to ``pairs`` as
    :meth:`eyetohand.Calibration.expected_error` gives it (its cross-validation, from the
    diagnostics :func:`eyetohand.fitting.uncertainty.describe` stores in a calibration file)."""
    return expected_error(describe(model, pairs), float(np.sqrt(np.mean(np.sum(model.residuals(pairs) ** 2, axis=1)))))


def _eyetohand_default(cal_pairs: PointPairs, check: PointPairs, seed: int) -> "MethodResult":
    """Beyond the paper: :func:`eyetohand.calibrate` with its defaults (model chosen by
    cross-validation on Table 1 alone, exact least squares, outlier check) on the same data."""
    t = time.perf_counter()
    cal = calibrate(cal_pairs, seed=seed)
    dt = time.perf_counter() - t
    pred = cal.map(check.uv)
    err = pred - check.xyz
    o = cal.optimizer
    info = {"model": cal.model.kind, "optimizer": o.name, "seed": seed, "settings": o.settings,
            "fitness": float(o.fitness), "fitness_start": float(o.fitness_start),
            "calibration": error_summary(np.linalg.norm(cal.residuals()[cal.inliers], axis=1)),
            "expected": cal.expected_error().to_dict(),
            "message": o.message, "nfev": int(o.nfev), "seconds": dt,
            "params": [float(p) for p in cal.model.params], "param_names": cal.model.names,
            "outliers": cal.rejected_ids}
    label = f"eyetohand default: {cal.model.kind} chosen by CV, least squares (computed)"
    return MethodResult("eyetohand_default", label, "computed", pred, err, np.linalg.norm(err, axis=1), info,
                        list(cal.history))


def reference19(cal_pairs: PointPairs, check: PointPairs) -> "MethodResult":
    """The conventional method of the paper's reference [19], run here (:func:`eyetohand.analysis.baseline.fit`):
    the camera calibrated on Table 1's plane, the check pixels undistorted and their rays intersected
    with the working plane.  The paper does not give the image size, so the principal point is fixed
    at the centre of Table 1's pixel bounding box (the module docstring of :mod:`eyetohand.analysis.baseline`)."""
    t = time.perf_counter()
    ref = baseline.fit(cal_pairs)
    pred = ref.map(check.uv)
    dt = time.perf_counter() - t
    err = pred - check.xyz
    res = ref.residuals(cal_pairs)
    info = {"model": "reference19", "method": baseline.LABEL, "seconds": dt,
            "fitness": float(np.sqrt(np.sum(res ** 2))),
            "calibration": error_summary(np.linalg.norm(res, axis=1)),
            "camera": ref.to_dict()}
    return MethodResult("reference19", REFERENCE19_LABEL, "computed", pred, err, np.linalg.norm(err, axis=1), info)


# --------------------------------------------------------------------------- outputs

def point_table_rows(rep: PaperReproduction, m: MethodResult) -> list[dict[str, Any]]:
    """Rows like the paper's Tables 3 and 4 for method ``m``."""
    rows = []
    ck = rep.check
    for i in range(len(ck)):
        row: dict[str, Any] = {"id": ck.ids[i], "u": ck.uv[i, 0], "v": ck.uv[i, 1],
                               "x": ck.xyz[i, 0], "y": ck.xyz[i, 1], "z": ck.xyz[i, 2],
                               "x_calc": m.predicted[i, 0], "y_calc": m.predicted[i, 1]}
        if m.predicted.shape[1] == 3:
            row["z_calc"] = m.predicted[i, 2]
        row["ex"], row["ey"] = m.error[i, 0], m.error[i, 1]
        if m.error.shape[1] == 3:
            row["ez"] = m.error[i, 2]
        row["norm"] = m.norm[i]
        rows.append(row)
    return rows


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(rows[0]))
    for r in rows:
        w.writerow([v if isinstance(v, str) else f"{float(v):.6f}" if isinstance(v, (float, np.floating)) else v
                    for v in r.values()])
    return buf.getvalue()


def _fmt(v: float, nd: int = 4) -> str:
    s = f"{v:.{nd}f}"
    return "0.0000" if s in ("-0.0000",) else s


def _md_point_table(rep: PaperReproduction, m: MethodResult) -> str:
    three = m.predicted.shape[1] == 3
    head = "| id | image (u, v) | actual (x, y, z) | computed (x, y" + (", z)" if three else ")") + \
           " | error (x, y" + (", z)" if three else ")") + " | 2-norm |"
    lines = [head, "| --- | --- | --- | --- | --- | --- |"]
    for r in point_table_rows(rep, m):
        calc = [r["x_calc"], r["y_calc"]] + ([r["z_calc"]] if three else [])
        err = [r["ex"], r["ey"]] + ([r["ez"]] if three else [])
        lines.append(f"| {r['id']} | ({r['u']:.3f}, {r['v']:.3f}) | ({r['x']:.4f}, {r['y']:.4f}, {r['z']:.4f}) "
                     f"| ({', '.join(_fmt(c) for c in calc)}) | ({', '.join(_fmt(e) for e in err)}) "
                     f"| {_fmt(r['norm'])} |")
    return "\n".join(lines)


def report_markdown(rep: PaperReproduction) -> str:
    """The Markdown report tying the tables and figures together."""
    u = rep.check.units
    lin, pso = rep.method("linear"), rep.method("hybrid_pso")
    has_lsq = any(m.key == "lsq" for m in rep.methods)
    t3, t4 = rep.method("paper_table3_linear"), rep.method("paper_table4_hybrid_pso")
    imp = rep.implied

    def _train(v: float) -> str:             # a smoother's training rms is far below 0.0001 mm
        return format_lengths([v], u)[0]

    L = [
        "# Reproduction of section V (Huang & Liu, hybrid PSO hand-eye calibration)",
        "",
        f"Command: `eyetohand paper --seed {rep.seed} --preset {rep.preset}` (eyetohand {__version__}). "
        f"Fit on Table 1 ({len(rep.calibration)} pairs), check on the {len(rep.check)} points of Table 2, "
        f"model `paper` (matrix B of eq. (8)-(13)). Rows marked *printed* are the paper's own tables, "
        f"compared with the same actual coordinates; they are not computed here.",
        "",
        "## Summary",
        "",
        f"2-norm of the error on the {len(rep.check)} check points, {u}:",
        "",
        "| method | source | rms | mean | max |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in rep.summary_rows():
        L.append(f"| {r['label']} | {r['source']} | {r['rms']:.5f} | {r['mean']:.5f} | {r['max']:.5f} |")
    L += ["", "Fit on Table 1 (computed methods):", "",
          f"| method | fitness eq. (16) at start | fitness eq. (16) | training rms on Table 1 ({u}) "
          f"| expected error on new points ({u}) | stop |",
          "| --- | --- | --- | --- | --- | --- |"]
    for m in rep.methods:
        exp = m.info.get("expected")
        shown = (f"{exp['rms']:.4f} ({exp['how']})" if exp and exp["rms"] is not None
                 else f"- ({exp['how']})" if exp else "-")
        if m.source == "computed" and "fitness_start" in m.info:
            L.append(f"| {m.label} | {m.info['fitness_start']:.10f} | {m.info['fitness']:.10f} "
                     f"| {_train(m.info['calibration']['rms'])} | {shown} | {m.info['message']} |")
        elif m.source == "computed":
            L.append(f"| {m.label} | - | {m.info['fitness']:.10f} | {_train(m.info['calibration']['rms'])} | {shown} "
                     f"| OpenCV calibrateCamera, reprojection rms {m.info['camera']['reprojection_rms_px']:.4f} px |")
    L += [
        "",
        "## Figures",
        "",
        "![Fig. 4: fitness against generation](fig4_fitness.png)",
        "",
        "![Fig. 5: 2-norm error per check point](fig5_errors.png)",
        "",
        "## What reproduces and what does not",
        "",
        f"* **Hybrid PSO (Table 4).** The paper prints check rms {t4.summary['rms']:.4f} {u} "
        f"(max {t4.summary['max']:.4f}); the hybrid PSO here gives {pso.summary['rms']:.4f} {u} "
        f"(max {pso.summary['max']:.4f}): the rms accuracy the paper reports for its optimised "
        "parameters is reproduced, with a different spread over the points (Fig. 5).",
        f"* **Linear solution (Table 3) does not reproduce.** The paper prints check rms "
        f"{t3.summary['rms']:.4f} {u}; the linear least-squares solution of Table 1 gives "
        f"{lin.summary['rms']:.4f} {u}, already as good as the paper's optimised result. No ordinary "
        "least-squares fit of Table 1 gives Table 3: all of Table 1 lies at one height, so the 11-unknown "
        "system of eq. (5)-(6) is rank-deficient as written and eyetohand solves the well-posed planar "
        "problem instead (see the `paper` model's documentation). The paper's printed Table 3 is itself "
        f"an affine function of the check pixels (an affine fit to its 9 rows leaves "
        f"{imp['paper_table3_linear']['affine_residual_rms']:.1e} {u}, the 4-decimal rounding), so the paper's "
        "linear parameters do define a valid mapping of the model; it is just not the least-squares one. "
        "Solving eq. (5)-(6) as written, on the raw data, gives a different answer for each numerical "
        f"route (rank {next(iter(rep.as_written.values()))['rank'] if rep.as_written else '?'} of 11), "
        "check rms " + ", ".join(f"{k}: {v['check_rms']:.4f}" for k, v in rep.as_written.items())
        + f" {u}, none of them Table 3: the paper's linear solution depends on how it solved an ill-posed "
        "system, which it does not say. eyetohand does not tune to Table 3.",
        f"* **Why the PSO barely moves here.** The linear solution minimises the error in the image; "
        f"eq. (16) measures it in robot units. For this data the two optima almost coincide: the start "
        f"has fitness {pso.info['fitness_start']:.10f} and the optimum of eq. (16)"
        + (f" (least squares) {rep.method('lsq').info['fitness']:.10f}" if has_lsq else "")
        + f"; the hybrid PSO ends at {pso.info['fitness']:.10f}. So Fig. 4 is flat at about "
        f"{pso.info['fitness']:.3f}, whereas the paper's Fig. 4 falls until iteration 80 and settles near "
        "0.1 near iteration 150 (as its text says), consistent with a start from its worse linear solution of Table 3.",
        f"* **Derived from the printed tables.** Mapping Table 1's pixels with affine maps fitted to the "
        f"printed Tables 3 and 4 gives fitness (x, y only) "
        f"{imp['paper_table3_linear']['calibration_fitness_xy']:.3f} and "
        f"{imp['paper_table4_hybrid_pso']['calibration_fitness_xy']:.3f} {u} on Table 1 "
        f"(rms {imp['paper_table3_linear']['calibration_rms_xy']:.3f} and "
        f"{imp['paper_table4_hybrid_pso']['calibration_rms_xy']:.3f} {u}), against "
        f"{pso.info['fitness']:.3f} here: the paper's optimised parameters are not the optimum of "
        "eq. (16) on Table 1 either, though they predict the check points about as well.",
        "",
    ]
    own = next((m for m in rep.methods if m.key == "eyetohand_default"), None)
    if own is not None:
        L += [
            f"* **Beyond the paper.** `eyetohand calibrate` with its defaults chooses the model by "
            f"cross-validation on Table 1 alone (here `{own.info['model']}`) and refines it by exact least "
            f"squares: check rms {own.summary['rms']:.4f} {u} (max {own.summary['max']:.4f}), against "
            f"{lin.summary['rms']:.4f} {u} for the paper's model. The paper's model is affine in the pixel "
            "coordinates at one height, so no optimiser can take it much below the linear solution; "
            "see docs/accuracy.md for every model on these data.",
        ]
    ref = next((m for m in rep.methods if m.key == "reference19"), None)
    t2 = next((m for m in rep.methods if m.key == "paper_table2_reference19"), None)
    if ref is not None and t2 is not None:
        cam = ref.info["camera"]
        L += [
            f"* **Reference [19] (Table 2) does not reproduce either; the method does better here.** The paper "
            f"prints check rms {t2.summary['rms']:.4f} {u} (max {t2.summary['max']:.4f}) for the conventional "
            "method of its reference [19], without saying how it was run. Run here on Table 1 "
            "(`eyetohand.analysis.baseline`: OpenCV `calibrateCamera` on the plane, one view, principal point fixed at the "
            "centre of the calibration pixels' bounding box because the paper gives no image size, square "
            "pixels, k1 and k2, then each check pixel undistorted and its ray intersected with the working "
            f"plane), it gives {ref.summary['rms']:.4f} {u} (max {ref.summary['max']:.4f}), reprojection rms "
            f"{cam['reprojection_rms_px']:.3f} px on Table 1. The view is so close to fronto-parallel that one "
            f"planar view cannot separate focal length from distance: the fit ends at a focal length of "
            f"{cam['K'][0][0]:.3g} px, a nearly affine camera, and the mapping, not those parameters, is what "
            "the check points test. The printed Table 2 is not an affine function of the check pixels (an affine "
            f"fit to its 9 rows leaves {imp['paper_table2_reference19']['affine_residual_rms']:.3f} {u}) and its "
            "errors are almost all in y (x within 0.024 mm): not the errors of a camera calibrated on these "
            "pairs. The paper does not say how [19] was calibrated (which views, which lens model, how the camera "
            "was registered to the robot), so the difference cannot be traced from its data; eyetohand does not "
            "tune to Table 2.",
        ]
    L += [
        "",
        "## Per-point tables",
        "",
    ]
    for m in rep.methods:
        L += [f"### {m.label}", "", _md_point_table(rep, m), ""]
    L += ["## Files", "",
          "* `summary.csv`: the summary table; `check_<method>.csv`: the per-point tables;",
          "* `results.json`: everything above (`eyetohand.analysis.paper.reproduce(...).to_dict()`);",
          "* `fig4_fitness.png`, `fig5_errors.png`.", ""]
    return "\n".join(L)


def write_outputs(rep: PaperReproduction, out: Path) -> dict[str, str]:
    """Write report, tables, figures and JSON into ``out``; returns name -> path."""
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}

    def put(name: str, data: bytes | str) -> None:
        path = out / name
        if isinstance(data, str):
            atomic_write_text(path, data)
        else:
            atomic_write_bytes(path, data)
        files[name] = str(path)

    put("fig4_fitness.png", figure_fitness(rep))
    put("fig5_errors.png", figure_errors(rep))
    for m in rep.methods:
        put(f"check_{m.key}.csv", _csv(point_table_rows(rep, m)))
    put("summary.csv", _csv([{k: r[k] for k in ("key", "label", "source", "rms", "mean", "max")}
                             for r in rep.summary_rows()]))
    put("report.md", report_markdown(rep))
    files["results.json"] = str(out / "results.json")
    rep.files = files
    atomic_write_text(out / "results.json", json.dumps(rep.to_dict(), indent=2, allow_nan=False) + "\n")
    return files


__all__ = ["MethodResult", "PaperReproduction", "REFERENCE19_LABEL", "error_summary", "implied_by_printed",
           "reference19", "reproduce", "solve_as_written"]
