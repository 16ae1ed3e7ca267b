"""What an activation or a deletion changes for the robot, said before it happens.

A cell's active calibration is what the robot gets: ``POST /api/cells/{name}/map`` and the robot
link's ``MAP <name>``.  A :class:`ChangePreview` says, for one action on one version, which cell
and which map it changes, the version in use and what replaces it (another version, or nothing),
and how the two differ (:func:`~.compare.compare_geometry`: units, heights, calibrated area;
:func:`~eyetohand.analysis.compare.compare_maps`: the largest difference of the two maps over their common area).
It also says what the action must be confirmed with, if anything: ``geometry`` to activate a
version of another geometry, ``deactivate`` to delete the active version (the cell is then left
with no active calibration).  The sentences every interface shows are made here, once.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from ..calibration.record import Calibration
from ..core.errors import EyetohandError, InputError
from ..analysis.compare import compare_maps
from .compare import compare_geometry

#: what an activation of another geometry is confirmed with (``?confirm=geometry``, ``--confirm-geometry``)
GEOMETRY = "geometry"
#: what deleting the active version is confirmed with (``?deactivate=true``, ``--deactivate``)
DEACTIVATE = "deactivate"
#: the summary fields a preview shows of a version
SHOWN = ("id", "cell", "version", "created", "model", "units", "n")


def no_active_sentence(cell: str) -> str:
    """What every interface answers for a cell that has no active calibration."""
    return (f"cell {cell!r} has no active calibration: activate a version (eyetohand registry activate {cell} vN "
            "or the page's Activate)")


def endpoints(cell: str) -> str:
    return f"(POST /api/cells/{cell}/map, robot link MAP {cell})"


def map_of(cell: str) -> str:
    return f"the map of cell {cell!r} {endpoints(cell)}"


def label(version: dict[str, Any] | None) -> str:
    """``v3 (20261212-110513-a2546c)``; a calibration of no cell by its id; one not stored yet
    (``id`` None) as "the new calibration"."""
    if version is None or version.get("id") is None:
        return "the new calibration"
    return f"v{version['version']} ({version['id']})" if version.get("version") is not None else version["id"]


def check_confirm(confirm: Any) -> str | None:
    """``confirm`` as given: None or :data:`GEOMETRY` (InputError otherwise)."""
    if confirm not in (None, GEOMETRY):
        raise InputError(f"confirm must be {GEOMETRY!r} (to activate a version of another geometry); got {confirm!r}")
    return confirm


@dataclass
class ChangePreview:
    """What one action does to the map a robot gets (see the module's docstring).

    Attributes
    ----------
    action : str
        ``activate`` or ``delete``.
    cell : str or None
        The cell whose version it acts on (None: a calibration of no cell).
    target : dict
        The version acted on (id, cell, version, created, model, units, n; id None: not stored yet).
    active : dict or None
        The cell's active version now (None: it has none).
    after : str or None
        The calibration id the cell's map uses after the action (None: no active calibration).
    changes_map : bool
        The cell's map changes.
    geometry : dict or None
        :func:`compare_geometry` of the active version (``in_use``) and the target (``other``),
        without its sentences (``differs``); None when there is nothing to compare (no active
        version, or the target is it).
    difference : dict or None
        :func:`compare_maps` of the active version (a) and the target (b), when they can be
        compared (see ``not_compared``).
    not_compared : str or None
        Why the maps were not compared, when there was something to compare.
    needs : str or None
        What the action must be confirmed with (:data:`GEOMETRY`, :data:`DEACTIVATE`), or None.
    message : str
        One sentence: what the action does to the cell's map.
    refusal : str or None
        The sentence the action is refused with unless ``needs`` is confirmed.
    differs : list of str
        How the target's geometry differs from the active version's, one sentence each (empty:
        the same geometry, or nothing to compare).
    """

    action: str
    cell: str | None
    target: dict[str, Any]
    active: dict[str, Any] | None
    after: str | None
    changes_map: bool
    message: str
    geometry: dict[str, Any] | None = None
    difference: dict[str, Any] | None = None
    not_compared: str | None = None
    needs: str | None = None
    refusal: str | None = None
    differs: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def shown(summary: dict[str, Any] | None) -> dict[str, Any] | None:
    return None if summary is None else {k: summary.get(k) for k in SHOWN}


def _compared(in_use: Calibration | EyetohandError, other: Calibration, maps: bool) -> dict[str, Any]:
    # in_use: the version in use, or why it cannot be read (a damaged row: nothing to compare, and
    # nothing to keep it from being replaced)
    if isinstance(in_use, EyetohandError):
        return {"not_compared": f"the version in use cannot be read ({in_use})", "differs": []}
    geo = compare_geometry(in_use, other)
    out: dict[str, Any] = {"differs": geo.pop("differs"), "geometry": geo}
    if maps:
        try:
            out["difference"] = compare_maps(in_use, other)
        except EyetohandError as exc:
            out["not_compared"] = str(exc)
    return out


def activation_preview(cell: str, target: dict[str, Any], cal: Calibration, active: dict[str, Any] | None,
                       active_cal: Calibration | EyetohandError | None, maps: bool = True) -> ChangePreview:
    """Activating ``target`` (its calibration ``cal``) in ``cell``, whose active version is ``active``
    (``active_cal``, or the error it cannot be read with; None: it has none).  ``maps``: compare the
    maps too (False: the geometry only, what the decision needs)."""
    target, active = shown(target), shown(active)
    if active is None:
        return ChangePreview("activate", cell, target, None, target["id"], True,
                             f"cell {cell!r} has no active calibration; activating {label(target)} makes it "
                             f"{map_of(cell)}")
    if active["id"] == target["id"]:
        return ChangePreview("activate", cell, target, active, target["id"], False,
                             f"{label(target)} is the active version of cell {cell!r} already; {map_of(cell)} "
                             "does not change")
    cmp = _compared(active_cal, cal, maps)
    msg = f"activating {label(target)} in cell {cell!r} replaces {label(active)} as {map_of(cell)}"
    d = cmp.get("difference")
    if cmp["differs"]:
        msg += "; its geometry differs from the version in use's"
    elif d is not None:
        msg += (f"; over their common area the maps differ by at most {d['max_difference']:.3g} {d['units']} "
                f"(rms {d['rms_difference']:.3g} {d['units']})")
    pv = ChangePreview("activate", cell, target, active, target["id"], True, msg, **cmp)
    if pv.differs:
        pv.needs = GEOMETRY
        pv.refusal = (f"{label(target)} is of another geometry than {label(active)}, the active version of cell "
                      f"{cell!r}: {'; '.join(pv.differs)}; to make it {map_of(cell)} anyway, confirm the change of "
                      "geometry (HTTP confirm=geometry, eyetohand registry --confirm-geometry, or the page's dialog)")
    return pv


def deletion_refusal(cell: str, target: dict[str, Any], others: int) -> str:
    """The refusal of deleting ``target``, the active version of ``cell`` (``others``: its other versions)."""
    first = ("activate another version first (eyetohand registry activate {c} vN or the page's Activate)" if others
             else "add and activate another version first")
    return (f"{label(target)} is the active version of cell {cell!r}, the map the robot gets {endpoints(cell)}: "
            f"{first.format(c=cell)}, "
            "or delete it with deactivate (HTTP ?deactivate=true, eyetohand registry delete --deactivate) to leave "
            f"cell {cell!r} with no active calibration")


def deletion_preview(cell: str | None, target: dict[str, Any], cal: Calibration | None,
                     active: dict[str, Any] | None, active_cal: Calibration | EyetohandError | None,
                     others: int) -> ChangePreview:
    """Deleting ``target`` (its calibration ``cal``), a version of ``cell`` (None: of no cell) whose
    active version is ``active`` (``active_cal``); ``others``: the cell's other versions.  The
    calibrations are compared only when the target is not the active version (else they may be None)."""
    target, active = shown(target), shown(active)
    if cell is None:
        return ChangePreview("delete", None, target, None, None, False,
                             f"{target['id']} is a calibration of no cell: no cell's map changes (a client that maps "
                             f"with its id, POST /api/calibrations/{target['id']}/map or robot link MAP {target['id']}, "
                             "is refused after)")
    if active is not None and active["id"] == target["id"]:
        return ChangePreview("delete", cell, target, active, None, True,
                             f"{label(target)} is the active version of cell {cell!r}: deleting it leaves the cell with "
                             f"no active calibration, and {map_of(cell)} answers \"{no_active_sentence(cell)}\"",
                             needs=DEACTIVATE, refusal=deletion_refusal(cell, target, others))
    if active is None:
        return ChangePreview("delete", cell, target, None, None, False,
                             f"{label(target)} is not the active version of cell {cell!r}, which has none; "
                             f"{map_of(cell)} does not change")
    cmp = _compared(active_cal, cal, True)
    return ChangePreview("delete", cell, target, active, active["id"], False,
                         f"{label(target)} is not the active version of cell {cell!r}; {map_of(cell)} stays "
                         f"{label(active)} and does not change", **cmp)


__all__ = ["DEACTIVATE", "GEOMETRY", "ChangePreview", "activation_preview", "check_confirm", "deletion_preview",
           "deletion_refusal", "label", "map_of", "no_active_sentence"]
