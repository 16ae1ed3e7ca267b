"""Homography model: pixel -> robot plane, 8 parameters (normalised DLT).

``[xn, yn, 1] ~ Hn [un, vn, 1]`` with ``Hn[2, 2] = 1`` in Hartley-normalised
coordinates (pixels and robot points each centred and scaled to rms radius
sqrt(2), kept in ``state``).  Fixing ``Hn[2, 2] = 1`` is safe: it is the
projective denominator at the pixel centroid, which maps to a finite robot
point for any valid calibration.  The linear start is the normalised DLT
(Hartley & Zisserman, alg. 4.2) solved by SVD; it minimises an algebraic
error, and the ``lsq`` optimizer then minimises the error in robot units.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core import numerics
from ..core.errors import DegenerateError
from ..data.pairs import PointPairs
from .affine import (MatrixModel, apply_norm, norm_state, normalised_sampler, planar_flat_form, projective_coefs,
                     raw_matrix)
from .base import MinimalSampler, Model, check_state, first_at_or_below, horizon_why, planar_state
from .forms import JSON, LUT, OPENCV, OpenCVForm

NAMES = ["h11", "h12", "h13", "h21", "h22", "h23", "h31", "h32"]


def solve_dlt(src: np.ndarray, dst: np.ndarray, kind: str) -> tuple[np.ndarray, float]:
    """Normalised-space homography ``Hn`` (3, 3) of ``dst ~ Hn src`` with ``Hn[2,2] = 1`` and the
    condition number (largest over second-smallest singular value of the DLT system), by
    :func:`eyetohand.core.numerics.dlt_solve`; DegenerateError when the pairs do not determine it."""
    h, ok, cond = numerics.dlt_solve(numerics.dlt_system(src, dst))
    if not ok:
        raise DegenerateError(
            f"model {kind!r} cannot be determined from these pairs: the DLT system has more than one "
            "solution (at least 4 pairs with no 3 of them on one line are needed)")
    if not np.isfinite(h).all():
        raise DegenerateError(f"model {kind!r}: the pixel centroid maps to infinity; the pairs do not "
                              "come from a view of the robot plane")
    return h.reshape(3, 3), float(cond)


class HomographyModel(MatrixModel):
    """Plane-to-plane homography pixel -> robot x, y at one working height (8 parameters)."""

    kind = "homography"

    @classmethod
    def from_state(cls, params: Any, state: dict[str, Any]) -> "Model":
        """The stored model, its state checked: the normalisations ``uv_norm`` and ``xy_norm``."""
        check_state(cls.kind, state, {"uv_norm": 3, "xy_norm": 3}, None)
        return super().from_state(params, state)
    summary = "homography pixel -> robot plane (8 parameters, normalised DLT)"
    param_names = NAMES
    export_formats = (OPENCV, JSON, LUT)
    auto_candidate = True
    #: the first model the tool offset is refined with from a zero start
    offset_start_pairs = 0

    @classmethod
    def minimal_sampler(cls, pairs: PointPairs) -> MinimalSampler:
        """Four pairs per sample, the normalised DLT of each (batched)."""
        return normalised_sampler(cls, pairs, 4, _solve_samples)

    def opencv_form(self, z: float) -> OpenCVForm:
        """``pixel_to_robot`` (3x3) for ``cv2.perspectiveTransform``."""
        return OpenCVForm({"pixel_to_robot": self.matrix()},
                          "homography: [x, y] = cv2.perspectiveTransform([[u, v]], pixel_to_robot); z is the node z")

    def flat_form(self) -> dict[str, Any]:
        return planar_flat_form(self, projective=True)

    @classmethod
    def min_pairs(cls) -> int:
        return 4

    @classmethod
    def check(cls, pairs: PointPairs) -> None:
        super().check(pairs)
        un = apply_norm(norm_state(pairs.uv), pairs.uv)
        xn = apply_norm(norm_state(pairs.xyz[:, :2]), pairs.xyz)
        solve_dlt(un, xn, cls.kind)

    @classmethod
    def _fit(cls, pairs: PointPairs, **options: Any) -> "HomographyModel":
        if options:
            raise TypeError(f"model 'homography' takes no options; got {', '.join(options)}")
        uvn_s, xyn_s = norm_state(pairs.uv), norm_state(pairs.xyz[:, :2])
        un, xn = apply_norm(uvn_s, pairs.uv), apply_norm(xyn_s, pairs.xyz)
        Hn, cond = solve_dlt(un, xn, cls.kind)
        state = planar_state(pairs)
        state.update({"uv_norm": uvn_s, "xy_norm": xyn_s, "condition_number": cond,
                      "solve": "normalised DLT (SVD), Hn[2,2] = 1"})
        return cls(Hn.ravel()[:8], state)

    def matrix(self, params: np.ndarray | None = None) -> np.ndarray:
        """Pixel-to-robot 3x3 matrices (..., 3, 3)."""
        p = self.params if params is None else np.asarray(params, dtype=float)
        Hn = np.concatenate([p, np.ones(p.shape[:-1] + (1,))], axis=-1).reshape(p.shape[:-1] + (3, 3))
        return raw_matrix(Hn, self.state["uv_norm"], self.state["xy_norm"])

    def _coefs(self, params: np.ndarray) -> Any:
        return projective_coefs(self.matrix(params))

    def domain_check(self, uv: np.ndarray, z: np.ndarray) -> tuple[int, str] | None:
        """Pixels beyond the horizon: the projective denominator ``w = h31 u + h32 v + h33`` of
        :meth:`matrix` (1 at the calibration pixels' centroid, where ``Hn[2, 2] = 1``) at or below
        :data:`~eyetohand.models.base.HORIZON_TOL`."""
        i = first_at_or_below(uv, self.cached("horizon", lambda: self.matrix()[2]))
        return None if i is None else (i, horizon_why(self.kind))

    def _xy(self, c: Any, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = c[6] * u
        w += c[7] * v
        w += c[8]
        np.divide(1.0, w, out=w)
        x = c[0] * u
        x += c[1] * v
        x += c[2]
        x *= w
        y = c[3] * u
        y += c[4] * v
        y += c[5]
        y *= w
        return x, y


def _solve_samples(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised homographies (K, 8) through the four pairs of each sample (K, 4, 2)."""
    h, ok, _ = numerics.dlt_solve(numerics.dlt_system(src, dst[..., :2]))      # (K, 9)
    return h[:, :8], ok
