"""The reproduction's report: ``report.md`` (one function per section), the per-point tables like
the paper's Tables 3 and 4 (Markdown and CSV), and every file written by :func:`write_outputs`."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from ...core.formatting import format_lengths
from ...core.io import atomic_write_bytes, atomic_write_text
from ...plotting.paper import figure_errors, figure_fitness
from ...version import __version__
from .record import MethodResult, PaperReproduction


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
    L = (_summary_section(rep) + _fit_section(rep) + _figures_section() + _findings_section(rep)
         + _point_tables_section(rep) + _files_section())
    return "\n".join(L)


def _summary_section(rep: PaperReproduction) -> list[str]:
    """The title, the command and the summary table of every method on the check points."""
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
        f"2-norm of the error on the {len(rep.check)} check points, {rep.check.units}:",
        "",
        "| method | source | rms | mean | max |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in rep.summary_rows():
        L.append(f"| {r['label']} | {r['source']} | {r['rms']:.5f} | {r['mean']:.5f} | {r['max']:.5f} |")
    return L


def _fit_section(rep: PaperReproduction) -> list[str]:
    """The computed methods' fit on Table 1: fitness at the start and at the end, training rms,
    expected error on new points and why the optimizer stopped."""
    u = rep.check.units

    def _train(v: float) -> str:             # a smoother's training rms is far below 0.0001 mm
        return format_lengths([v], u)[0]

    L = ["", "Fit on Table 1 (computed methods):", "",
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
    return L


def _figures_section() -> list[str]:
    return [
        "",
        "## Figures",
        "",
        "![Fig. 4: fitness against generation](fig4_fitness.png)",
        "",
        "![Fig. 5: 2-norm error per check point](fig5_errors.png)",
        "",
    ]


def _findings_section(rep: PaperReproduction) -> list[str]:
    """What reproduces and what does not: one paragraph per finding."""
    L = ["## What reproduces and what does not", "",
         _hybrid_pso_finding(rep), _linear_finding(rep), _flat_fitness_finding(rep), _printed_tables_finding(rep),
         ""]
    own = next((m for m in rep.methods if m.key == "eyetohand_default"), None)
    if own is not None:
        L.append(_beyond_the_paper_finding(rep, own))
    ref = next((m for m in rep.methods if m.key == "reference19"), None)
    t2 = next((m for m in rep.methods if m.key == "paper_table2_reference19"), None)
    if ref is not None and t2 is not None:
        L.append(_reference19_finding(rep, ref, t2))
    return L


def _hybrid_pso_finding(rep: PaperReproduction) -> str:
    u = rep.check.units
    pso, t4 = rep.method("hybrid_pso"), rep.method("paper_table4_hybrid_pso")
    return (f"* **Hybrid PSO (Table 4).** The paper prints check rms {t4.summary['rms']:.4f} {u} "
            f"(max {t4.summary['max']:.4f}); the hybrid PSO here gives {pso.summary['rms']:.4f} {u} "
            f"(max {pso.summary['max']:.4f}): the rms accuracy the paper reports for its optimised "
            "parameters is reproduced, with a different spread over the points (Fig. 5).")


def _linear_finding(rep: PaperReproduction) -> str:
    u = rep.check.units
    lin, t3 = rep.method("linear"), rep.method("paper_table3_linear")
    imp = rep.implied
    return (f"* **Linear solution (Table 3) does not reproduce.** The paper prints check rms "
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
            "system, which it does not say. eyetohand does not tune to Table 3.")


def _flat_fitness_finding(rep: PaperReproduction) -> str:
    pso = rep.method("hybrid_pso")
    has_lsq = any(m.key == "lsq" for m in rep.methods)
    return (f"* **Why the PSO barely moves here.** The linear solution minimises the error in the image; "
            f"eq. (16) measures it in robot units. For this data the two optima almost coincide: the start "
            f"has fitness {pso.info['fitness_start']:.10f} and the optimum of eq. (16)"
            + (f" (least squares) {rep.method('lsq').info['fitness']:.10f}" if has_lsq else "")
            + f"; the hybrid PSO ends at {pso.info['fitness']:.10f}. So Fig. 4 is flat at about "
            f"{pso.info['fitness']:.3f}, whereas the paper's Fig. 4 falls until iteration 80 and settles near "
            "0.1 near iteration 150 (as its text says), consistent with a start from its worse linear solution "
            "of Table 3.")


def _printed_tables_finding(rep: PaperReproduction) -> str:
    u = rep.check.units
    pso = rep.method("hybrid_pso")
    imp = rep.implied
    return (f"* **Derived from the printed tables.** Mapping Table 1's pixels with affine maps fitted to the "
            f"printed Tables 3 and 4 gives fitness (x, y only) "
            f"{imp['paper_table3_linear']['calibration_fitness_xy']:.3f} and "
            f"{imp['paper_table4_hybrid_pso']['calibration_fitness_xy']:.3f} {u} on Table 1 "
            f"(rms {imp['paper_table3_linear']['calibration_rms_xy']:.3f} and "
            f"{imp['paper_table4_hybrid_pso']['calibration_rms_xy']:.3f} {u}), against "
            f"{pso.info['fitness']:.3f} here: the paper's optimised parameters are not the optimum of "
            "eq. (16) on Table 1 either, though they predict the check points about as well.")


def _beyond_the_paper_finding(rep: PaperReproduction, own: MethodResult) -> str:
    u = rep.check.units
    lin = rep.method("linear")
    return (f"* **Beyond the paper.** `eyetohand calibrate` with its defaults chooses the model by "
            f"cross-validation on Table 1 alone (here `{own.info['model']}`) and refines it by exact least "
            f"squares: check rms {own.summary['rms']:.4f} {u} (max {own.summary['max']:.4f}), against "
            f"{lin.summary['rms']:.4f} {u} for the paper's model. The paper's model is affine in the pixel "
            "coordinates at one height, so no optimiser can take it much below the linear solution; "
            "see docs/accuracy.md for every model on these data.")


def _reference19_finding(rep: PaperReproduction, ref: MethodResult, t2: MethodResult) -> str:
    u = rep.check.units
    cam = ref.info["camera"]
    imp = rep.implied
    return (f"* **Reference [19] (Table 2) does not reproduce either; the method does better here.** The paper "
            f"prints check rms {t2.summary['rms']:.4f} {u} (max {t2.summary['max']:.4f}) for the conventional "
            "method of its reference [19], without saying how it was run. Run here on Table 1 "
            "(`eyetohand.analysis.baseline`: OpenCV `calibrateCamera` on the plane, one view, principal point fixed "
            "at the centre of the calibration pixels' bounding box because the paper gives no image size, square "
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
            "tune to Table 2.")


def _point_tables_section(rep: PaperReproduction) -> list[str]:
    L = ["", "## Per-point tables", ""]
    for m in rep.methods:
        L += [f"### {m.label}", "", _md_point_table(rep, m), ""]
    return L


def _files_section() -> list[str]:
    return ["## Files", "",
            "* `summary.csv`: the summary table; `check_<method>.csv`: the per-point tables;",
            "* `results.json`: everything above (`eyetohand.analysis.paper.reproduce(...).to_dict()`);",
            "* `fig4_fitness.png`, `fig5_errors.png`.", ""]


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

