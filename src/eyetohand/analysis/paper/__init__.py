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

The modules: :mod:`.record` (the records and their JSON form), :mod:`.compute` (the methods
computed, the printed tables' implications), :mod:`.report` (``report.md`` by sections, the
tables, the files written); Fig. 4 and Fig. 5 are drawn by :mod:`eyetohand.plotting.paper`.  This
package's names below are its public interface.
"""

from __future__ import annotations

from .compute import implied_by_printed, reference19, reproduce, solve_as_written
from .record import PRINTED, REFERENCE19_LABEL, SCHEMA, SCHEMA_VERSION, MethodResult, PaperReproduction, error_summary
from .report import point_table_rows, report_markdown, write_outputs

__all__ = ["MethodResult", "PRINTED", "PaperReproduction", "REFERENCE19_LABEL", "SCHEMA", "SCHEMA_VERSION",
           "error_summary", "implied_by_printed", "point_table_rows", "reference19", "report_markdown", "reproduce",
           "solve_as_written", "write_outputs"]
