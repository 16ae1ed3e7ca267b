"""Optional compiled kernels (numba, the extra ``fast``).

Kernels are compiled only when numba is installed and ``EYETOHAND_NO_JIT`` is
unset; every kernel has a numpy twin doing the same arithmetic in the same
order, which runs otherwise.  Modules copy :data:`ENABLED` into a flag of their
own (``JIT``), which tests and benchmarks switch off to compare the two paths.
"""

from __future__ import annotations

import os
from typing import Callable

try:
    from numba import njit as _njit
except ImportError:                                   # pragma: no cover - numba is optional
    _njit = None

#: True when compiled kernels are used
ENABLED: bool = _njit is not None and not os.environ.get("EYETOHAND_NO_JIT")


def kernel(fn: Callable) -> Callable:
    """``fn`` compiled by numba (cached on disk, numpy's floating-point error model).
    Only to be called when :data:`ENABLED`."""
    return _njit(cache=True, error_model="numpy")(fn)
