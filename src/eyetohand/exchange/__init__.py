"""Calibrations for other programs: OpenCV YAML, flat JSON, lookup tables (:mod:`.export`)."""
