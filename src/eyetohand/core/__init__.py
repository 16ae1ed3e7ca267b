"""The numerical and file core: errors, units, numerics (Jacobians, rank, DLT), length formatting and
file input/output.  It imports nothing above it."""
