"""The calibration registry: cells, calibration versions, verifications, jobs and an audit log
in one database (SQLite by default, PostgreSQL for a plant).  See :mod:`.core` and
``docs/service.md``, "The registry"."""

from pathlib import Path

from ..analysis.compare import compare_maps
from .actions import DEACTIVATE, GEOMETRY, ChangePreview, no_active_sentence
from .cells import CELL_RE, check_cell_name
from .compare import MIN_COVER, compare_geometry
from .core import Registry
from .database import SQLITE_NAME, sqlite_url
from .errors import Conflict, NeedsConfirmation, NoActiveCalibration, UnknownCalibration, UnknownCell
from .schema import SCHEMA_VERSION, RegistryError
from .transfer import ImportReport, auto_import, export_folder, import_folder
from .versions import ID_RE


def default_data_dir():
    """``<user data folder>/eyetohand/calibrations`` (platformdirs)."""

    import platformdirs
    return Path(platformdirs.user_data_dir("eyetohand")) / "calibrations"


__all__ = ["CELL_RE", "ChangePreview", "Conflict", "DEACTIVATE", "GEOMETRY", "ID_RE", "ImportReport", "MIN_COVER",
           "NeedsConfirmation", "NoActiveCalibration", "Registry", "RegistryError", "SCHEMA_VERSION", "SQLITE_NAME",
           "UnknownCalibration", "UnknownCell", "auto_import", "check_cell_name", "compare_geometry", "compare_maps",
           "default_data_dir", "export_folder", "import_folder", "no_active_sentence", "sqlite_url"]
