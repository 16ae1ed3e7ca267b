"""Bundled example data: the paper's Tables 1-4 (Huang & Liu)."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

import numpy as np

from .pairs import PointPairs, load_pairs


@dataclass(frozen=True)
class PaperData:
    """The paper's data, section V.

    Attributes
    ----------
    calibration : PointPairs
        Table 1, the 16 calibration pairs.
    check : PointPairs
        Table 2, the 9 check pairs with their actual robot coordinates.
    printed : dict of str -> (9, 2) ndarray
        Robot x, y the paper printed for the check points: ``"reference19"``
        (Table 2), ``"linear"`` (Table 3), ``"hybrid_pso"`` (Table 4).
    """

    calibration: PointPairs
    check: PointPairs
    printed: dict[str, np.ndarray]


def _path(name: str):
    return resources.files("eyetohand.data").joinpath("tables", name)


def paper() -> PaperData:
    """The paper's Tables 1-4, bundled with the package (units: px and mm)."""
    with resources.as_file(_path("paper_table1_calibration.csv")) as p1, \
            resources.as_file(_path("paper_table2_check.csv")) as p2:
        cal = load_pairs(p1)
        chk = load_pairs(p2)
    printed = {}
    for key, fname in (("reference19", "paper_table2_reference19_predicted.csv"),
                       ("linear", "paper_table3_linear_predicted.csv"),
                       ("hybrid_pso", "paper_table4_hybrid_pso_predicted.csv")):
        with resources.as_file(_path(fname)) as p:
            printed[key] = np.loadtxt(p, delimiter=",", skiprows=1, usecols=(1, 2))
    return PaperData(cal, chk, printed)


def paper_csv(which: str = "calibration"):
    """Path-like of the bundled CSV of Table 1 (``"calibration"``) or Table 2 (``"check"``)."""
    return _path({"calibration": "paper_table1_calibration.csv", "check": "paper_table2_check.csv"}[which])
