"""Similarity model: rotation, uniform scale and translation, with a reflection flag.

In Hartley-normalised coordinates (both normalisations are similarities, so
the model stays a similarity)::

    reflect = False:  xn = a un - b vn + tx,   yn = b un + a vn + ty
    reflect = True:   xn = a un + b vn + tx,   yn = b un - a vn + ty

Image frames (u right, v down) and robot frames (x, y, z right-handed seen
from above) usually have opposite handedness, so the mapping often *must*
mirror.  The handedness is read from the data: the sign of the determinant of
the affine least-squares fit.  The fit is then the closed-form least-squares
similarity (Umeyama 1991) with the determinant of the rotation part fixed to
that sign.  Forcing ``reflect=False`` on mirrored data (or ``reflect=True`` on
unmirrored data) raises :class:`DegenerateError` rather than return the best
wrong-handed fit, which maps every point far off.

A rigid variant (unit scale) is not offered: pixels and robot units differ, so
the scale is never known in advance.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.errors import DegenerateError, InputError
from ..data.pairs import PointPairs
from .affine import (
    AffineModel,
    MatrixModel,
    affine_opencv_form,
    apply_norm,
    norm_state,
    planar_flat_form,
    projective_coefs,
    raw_matrix,
)
from .base import Model, Sampling, check_state, planar_state
from .forms import JSON, LUT, OPENCV, OpenCVForm


class SimilarityModel(MatrixModel):
    """Rotation + uniform scale + translation (+ reflection) pixel -> robot x, y (4 parameters)."""

    kind = "similarity"

    @classmethod
    def from_state(cls, params: Any, state: dict[str, Any]) -> "Model":
        """The stored model, its state checked: the normalisations ``uv_norm``, ``xy_norm`` and the flag ``reflect``."""
        check_state(cls.kind, state, {"uv_norm": 3, "xy_norm": 3}, {"reflect": "bool", "affine_determinant": "number?"})
        return super().from_state(params, state)
    #: the fit is already the least-squares estimate in robot units
    fit_is_least_squares = True
    #: x and y are linear in the parameters: cross-validation by the hat matrix is exact
    linear_family = True
    summary = "rotation, uniform scale, translation, mirrored when the frames are (4 parameters)"
    param_names = ["a", "b", "tx", "ty"]
    export_formats = (OPENCV, JSON, LUT)
    auto_candidate = True

    @classmethod
    def sampling(cls, pairs: PointPairs) -> Sampling:
        """Hypotheses from three pairs each, by the affine map (a looser consensus than a similarity's)."""
        return Sampling(AffineModel)

    def opencv_form(self, z: float) -> OpenCVForm:
        """``pixel_to_robot`` (2x3) for ``cv2.transform``."""
        return affine_opencv_form(self)

    def flat_form(self) -> dict[str, Any]:
        """The affine form of its matrix, and ``reflect``."""
        return {**planar_flat_form(self, projective=False), "reflect": bool(self.state.get("reflect", False))}

    # min_pairs: the base's 3 (two pairs fix a similarity; the third, not on their line, tells
    # the handedness)

    @classmethod
    def _fit(cls, pairs: PointPairs, reflect: bool | None = None, **options: Any) -> "SimilarityModel":
        """Least-squares similarity; ``reflect=None`` decides the handedness from the data."""
        if options:
            raise TypeError(f"model 'similarity' takes only the option 'reflect'; got {', '.join(options)}")
        if reflect not in (None, True, False):
            raise InputError(f"`reflect` must be None (decide from the data), True or False; got {reflect!r}")
        uvn_s, xyn_s = norm_state(pairs.uv), norm_state(pairs.xyz[:, :2])
        un, xn = apply_norm(uvn_s, pairs.uv), apply_norm(xyn_s, pairs.xyz)
        # handedness: determinant of the affine least-squares fit
        D = np.column_stack([un, np.ones(len(un))])
        aff, *_ = np.linalg.lstsq(D, xn, rcond=None)
        det = float(np.linalg.det(aff[:2].T))
        mirrored = det < 0
        if reflect is None:
            reflect = mirrored
        elif bool(reflect) != mirrored:
            if mirrored:
                raise DegenerateError(
                    "the image and robot frames are mirrored (the affine fit has determinant "
                    f"{det:.3g} < 0): a similarity without reflection cannot map them; use "
                    "reflect=True or let the model decide (reflect=None)")
            raise DegenerateError(
                f"the image and robot frames are not mirrored (the affine fit has determinant {det:.3g} > 0); "
                "a reflecting similarity cannot map them; use reflect=False or reflect=None")
        reflect = bool(reflect)
        # Umeyama: both point sets are centred, so the translation is zero in normalised coordinates
        cov = xn.T @ un / len(un)                                  # (2, 2) cross-covariance
        U, S, Vt = np.linalg.svd(cov)
        d = -1.0 if reflect else 1.0
        sgn = np.diag([1.0, d * np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or d])
        R = U @ sgn @ Vt
        var_u = float(np.mean(np.sum(un * un, axis=1)))
        scale = float(np.sum(S * np.diag(sgn))) / var_u
        M = scale * R
        params = np.array([M[0, 0], M[1, 0], 0.0, 0.0])
        state = planar_state(pairs)
        state.update({"uv_norm": uvn_s, "xy_norm": xyn_s, "reflect": reflect,
                      "affine_determinant": det,
                      "condition_number": float(np.linalg.cond(D)),
                      "solve": "closed-form least squares (Umeyama), handedness from the affine fit"})
        return cls(params, state)

    def matrix(self, params: np.ndarray | None = None) -> np.ndarray:
        """Pixel-to-robot 3x3 matrices (..., 3, 3)."""
        p = self.params if params is None else np.asarray(params, dtype=float)
        a, b, tx, ty = (p[..., k] for k in range(4))
        Hn = np.zeros(p.shape[:-1] + (3, 3))
        if self.state.get("reflect", False):
            Hn[..., 0, 0], Hn[..., 0, 1], Hn[..., 1, 0], Hn[..., 1, 1] = a, b, b, -a
        else:
            Hn[..., 0, 0], Hn[..., 0, 1], Hn[..., 1, 0], Hn[..., 1, 1] = a, -b, b, a
        Hn[..., 0, 2], Hn[..., 1, 2], Hn[..., 2, 2] = tx, ty, 1.0
        return raw_matrix(Hn, self.state["uv_norm"], self.state["xy_norm"])

    def _coefs(self, params: np.ndarray) -> Any:
        return projective_coefs(self.matrix(params))

    # a similarity maps like any affine map of its matrix
    _xy = AffineModel._xy
