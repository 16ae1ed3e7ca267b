"""Calibrations for other programs: OpenCV YAML, flat JSON, lookup tables (:mod:`.export`), the
lookup table read back (:mod:`.lut`), the tool part every format carries (:mod:`.tool`)."""
