"""The fitness of eq. (16), evaluated for a whole population at once."""

from __future__ import annotations

import numpy as np

from ..models.base import Model
from ..pairs import PointPairs


def fitness(model: Model, params: np.ndarray, pairs: PointPairs) -> np.ndarray:
    """Eq. (16): ``||P_w - P'_w||_2`` over the stacked vector of all pairs.

    The paper does not say whether the 2-norm is per point and summed, or of
    the stacked vector; we take the stacked vector (``sqrt(N) * rms``), which
    is the least-squares objective and matches the scale of Fig. 4 (about 0.1
    for 16 points at about 0.03 mm each).

    Parameters
    ----------
    params : (K, D) or (D,) ndarray
    Returns
    -------
    (K,) ndarray or float; ``inf`` where the mapping is undefined.
    """
    r = model.forward(params, pairs.uv, pairs.z) - pairs.xyz        # (..., N, 3)
    f = np.sqrt(np.sum(r * r, axis=(-1, -2)))
    return np.where(np.isfinite(f), f, np.inf)
