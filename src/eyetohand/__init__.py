"""eyetohand: eye-to-hand robot calibration from (pixel, robot position) pairs.

The main entry points::

    pairs = eyetohand.load_pairs("pairs.csv")
    cal = eyetohand.calibrate(pairs, model="paper", optimizer="pso", seed=0)
    cal.save("calib.json")
    xyz = eyetohand.Calibration.load("calib.json").map(uv)
"""

from .version import __version__
from .core.errors import (
    CalibrationFileError,
    DegenerateError,
    DetectionError,
    EyetohandError,
    InputError,
    MappingError,
)
from .data.pairs import PointPairs, load_pairs, pairs_from_arrays, pairs_from_records  # noqa: E402
from .models import MODELS  # noqa: E402
from .optimize import OPTIMIZERS  # noqa: E402
from .calibration import Calibration, calibrate  # noqa: E402
from .data import datasets  # noqa: E402

__all__ = [
    "Calibration", "CalibrationFileError", "DegenerateError", "DetectionError", "EyetohandError",
    "InputError", "MODELS", "MappingError", "OPTIMIZERS", "PointPairs", "calibrate", "datasets",
    "load_pairs", "pairs_from_arrays", "pairs_from_records", "__version__",
]
