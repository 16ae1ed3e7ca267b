"""A calibration: :func:`calibrate` makes one from pairs, :class:`Calibration` holds it with
everything it was computed from, and reads and writes its file (:mod:`.record`)."""

from .record import MAX_PAIRS, Calibration, calibrate

__all__ = ["MAX_PAIRS", "Calibration", "calibrate"]
