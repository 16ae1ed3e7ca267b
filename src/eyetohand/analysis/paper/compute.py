"""Computing the reproduction: each method fitted on Table 1 and run on Table 2's check points,
beside the paper's printed predictions; what the printed tables imply; eq. (5)-(6) as written."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from .. import baseline
from ...calibration.calibrate import calibrate
from ...core.errors import InputError
from ...core.numerics import dlt_system
from ...data.datasets import paper as paper_data
from ...data.pairs import PointPairs
from ...fitting.pipeline import fit_model
from ...fitting.uncertainty import ExpectedError, describe, expected_error
from ...models.paper import PaperModel
from ...optimize.pso import PRESETS
from .record import PRINTED, REFERENCE19_LABEL, MethodResult, PaperReproduction, error_summary
from .report import write_outputs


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

