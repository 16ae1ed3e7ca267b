"""The calibration registry: cells, calibration versions, verifications, jobs and an audit log
in one database (SQLite by default, PostgreSQL for a plant).  See :mod:`.core` and
``docs/service.md``, "The registry"."""

from .core import (
    CELL_RE,
    ID_RE,
    SQLITE_NAME,
    Conflict,
    NeedsConfirmation,
    NoActiveCalibration,
    Registry,
    UnknownCalibration,
    UnknownCell,
    check_cell_name,
    parse_calibration,
    sqlite_url,
)
from .actions import DEACTIVATE, GEOMETRY, ChangePreview, no_active_sentence
from .schema import SCHEMA_VERSION, RegistryError
from ..analysis.compare import compare_maps
from .compare import MIN_COVER, compare_geometry
from .transfer import ImportReport, auto_import, export_folder, import_folder
from pathlib import Path


def default_data_dir():
    """``<user data folder>/eyetohand/calibrations`` (platformdirs)."""

    import platformdirs
    return Path(platformdirs.user_data_dir("eyetohand")) / "calibrations"


__all__ = ["CELL_RE", "ChangePreview", "Conflict", "DEACTIVATE", "GEOMETRY", "ID_RE", "ImportReport", "MIN_COVER",
           "NeedsConfirmation", "NoActiveCalibration", "Registry", "RegistryError", "SCHEMA_VERSION", "SQLITE_NAME",
           "UnknownCalibration", "UnknownCell", "auto_import", "check_cell_name", "compare_geometry", "compare_maps",
           "default_data_dir", "export_folder", "import_folder", "no_active_sentence", "parse_calibration",
           "sqlite_url"]
