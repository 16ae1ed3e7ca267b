"""Does yesterday's calibration still hold?  Verification on fresh pairs, drift history, update.

A camera gets bumped, a lens refocused, a robot re-mastered.  :func:`verify`
measures the error of a calibration on *fresh* pairs (pairs that took no part
in the fit), compares it with the error the calibration itself predicts at
those pixels, gives a verdict against a tolerance and says what the pattern of
the errors suggests.  A verification never changes the calibration;
:func:`update_calibration` refits with the old and the new pairs when asked,
and says how far the map moved.

The package, by what each part does:

* :mod:`.statistics`: what a fresh pair's error is expected to be, and the
  default tolerance (the verdict's rule);
* :mod:`.diagnosis`: the drift modes fitted to the residuals and their tests
  (the pattern);
* :mod:`.measure`: :func:`verify`, which checks its inputs, maps the fresh
  pairs and puts the above together;
* :mod:`.record`: the :class:`Verification` record, its file form and the
  history file (:func:`append_history`, :func:`read_history`);
* :mod:`.drift`: :func:`update_calibration`, the refit with the fresh pairs.

Its figures are :mod:`eyetohand.plotting.verification`.
"""

from .diagnosis import ALPHA, MEANING, MODES, Pattern, Term, diagnose, field_frame
from .drift import merged_pairs, update_calibration
from .measure import verify
from .record import SCHEMA, SCHEMA_VERSION, Verification, append_history, calibration_key, read_history
from .statistics import DEFAULT_FACTOR, FLOOR_FRACTION

__all__ = ["ALPHA", "DEFAULT_FACTOR", "FLOOR_FRACTION", "MEANING", "MODES", "Pattern", "SCHEMA", "SCHEMA_VERSION",
           "Term", "Verification", "append_history", "calibration_key", "diagnose", "field_frame", "merged_pairs",
           "read_history", "update_calibration", "verify"]
