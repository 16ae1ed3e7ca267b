"""A calibration: :func:`calibrate` makes one from pairs (:mod:`.calibrate`), :class:`Calibration` holds
it with everything it was computed from, and reads and writes its file (:mod:`.record`)."""

from .calibrate import MAX_PAIRS, calibrate
from .record import Calibration

__all__ = ["MAX_PAIRS", "Calibration", "calibrate"]
