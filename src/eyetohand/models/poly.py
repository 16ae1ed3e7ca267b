"""Bivariate polynomial models ``poly2`` and ``poly3``: pixel -> robot x, y.

``xn = sum c_ij un^i vn^j`` and the same for ``yn``, over every term with
``i + j <= degree`` (6 terms for degree 2, 10 for degree 3), in
Hartley-normalised pixels and robot coordinates (kept in ``state``).  The
polynomial is linear in its coefficients, so the linear least-squares solve
in normalised robot space is already the exact least-squares fit in robot
units.  A polynomial absorbs mild perspective and lens distortion but
extrapolates badly: keep mapped points inside the calibrated area.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..data.pairs import PointPairs
from .affine import PlanarFastForward, apply_norm, check_rank, lstsq_cond, norm_state
from .base import Model, Sampling, check_state, planar_state
from .homography import HomographyModel
from .lens import RadialLensModel
from .forms import JSON, LUT, floats, named


def terms(degree: int) -> list[tuple[int, int]]:
    """Exponents ``(i, j)`` of ``u^i v^j``, by total degree."""
    return [(d - j, j) for d in range(degree + 1) for j in range(d + 1)]


def design(un: np.ndarray, degree: int) -> np.ndarray:
    """(N, T) monomials of normalised pixels ``un`` (N, 2)."""
    return np.column_stack([un[:, 0] ** i * un[:, 1] ** j for i, j in terms(degree)])


def _name(i: int, j: int) -> str:
    return ("u" * i + "v" * j) or "1"


class _PolyModel(PlanarFastForward):

    @classmethod
    def from_state(cls, params: Any, state: dict[str, Any]) -> "Model":
        """The stored model, its state checked: the normalisations ``uv_norm`` and ``xy_norm``."""
        check_state(cls.kind, state, {"uv_norm": 3, "xy_norm": 3}, None)
        return super().from_state(params, state)
    #: the fit is already the least-squares estimate in robot units
    fit_is_least_squares = True
    #: x and y are linear in the parameters: cross-validation by the hat matrix is exact
    linear_family = True
    degree: int = 2
    export_formats = (JSON, LUT)
    opencv_refusal = "a polynomial map is not a camera matrix with distortion and a homography"

    @classmethod
    def sampling(cls, pairs: PointPairs) -> Sampling:
        """Hypotheses from four pairs each, by the homography, of the pixels as they are and as
        undistorted by the radial lens."""
        return Sampling(HomographyModel, RadialLensModel)

    @classmethod
    def n_terms(cls) -> int:
        return len(terms(cls.degree))

    @classmethod
    def min_pairs(cls) -> int:
        return cls.n_terms()

    @classmethod
    def check(cls, pairs: PointPairs) -> None:
        super().check(pairs)
        un = apply_norm(norm_state(pairs.uv), pairs.uv)
        check_rank(design(un, cls.degree), cls.kind, "polynomial terms",
                   f"the pixels lie on too few distinct rows or columns, or on one curve of degree "
                   f"{cls.degree}; spread the pairs over the image or use a lower degree")

    @classmethod
    def _fit(cls, pairs: PointPairs, **options: Any) -> "_PolyModel":
        if options:
            raise TypeError(f"model {cls.kind!r} takes no options; got {', '.join(options)}")
        uvn_s, xyn_s = norm_state(pairs.uv), norm_state(pairs.xyz[:, :2])
        un, xn = apply_norm(uvn_s, pairs.uv), apply_norm(xyn_s, pairs.xyz)
        coef, cond = lstsq_cond(design(un, cls.degree), xn)          # (T, 2)
        state = planar_state(pairs)
        state.update({"uv_norm": uvn_s, "xy_norm": xyn_s, "condition_number": cond,
                      "solve": "linear least squares in normalised coordinates"})
        return cls(coef.T.ravel(), state)

    def inverse_start(self, xy: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Newton's start: the inverse of the polynomial's linear part (its terms of degree 0 and 1)."""
        T = self.n_terms()
        c = self.params.reshape(2, T)                                # normalised: xn = sum c_T T(un, vn)
        sr, cx, cy = self.state["xy_norm"]
        s, cu, cv = self.state["uv_norm"]
        xn = sr * (xy - [cx, cy]) - c[:, 0]
        with np.errstate(all="ignore"):
            un = np.linalg.solve(c[:, 1:3], xn.T).T if np.linalg.det(c[:, 1:3]) != 0 else np.full_like(xn, np.nan)
        return un / s + [cu, cv]

    def flat_form(self) -> dict[str, Any]:
        """The coefficients named by their monomial, the normalisations and the formula."""
        return {"form": "polynomial", "params": named(self.names, self.params),
                "uv_norm": floats(self.state["uv_norm"]), "xy_norm": floats(self.state["xy_norm"]),
                "formula": ("un = uv_norm[0]*(u - uv_norm[1]); vn = uv_norm[0]*(v - uv_norm[2]); "
                            "x = xy_norm[1] + (sum over the parameters x_T of x_T * T) / xy_norm[0]; "
                            "y = xy_norm[2] + (sum over the parameters y_T of y_T * T) / xy_norm[0]; z = z0; "
                            "where the term T of a parameter name is the product of its letters after the '_' "
                            "(u = un, v = vn; '1' = 1: x_uv = coefficient of un*vn)")}

    def _coefs(self, params: np.ndarray) -> Any:
        T = self.n_terms()
        sr, cx, cy = self.state["xy_norm"]
        p = params.reshape(params.shape[:-1] + (2, T)) / sr           # robot units per monomial
        cxs = [p[..., 0, k] for k in range(T)]
        cys = [p[..., 1, k] for k in range(T)]
        cxs[0] = cxs[0] + cx
        cys[0] = cys[0] + cy
        if params.ndim > 1:
            cxs = [c[..., None] for c in cxs]
            cys = [c[..., None] for c in cys]
        else:
            cxs = [float(c) for c in cxs]
            cys = [float(c) for c in cys]
        return cxs, cys

    def linear_features(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The monomials of the normalised pixels, (N, T) (:func:`design`)."""
        return design(apply_norm(self.state["uv_norm"], uv), self.degree)

    def feature_coefs(self, params: np.ndarray) -> np.ndarray:
        """(..., T, 3): the x and y coefficients in robot units per monomial; column z is ``(z0, 0, ..)``."""
        params = np.asarray(params, dtype=float)
        T = self.n_terms()
        sr, cx, cy = self.state["xy_norm"]
        A = np.zeros(params.shape[:-1] + (T, 3))
        A[..., :, :2] = np.swapaxes(params.reshape(params.shape[:-1] + (2, T)), -1, -2) / sr
        A[..., 0, 0] += cx
        A[..., 0, 1] += cy
        A[..., 0, 2] = float(self.state.get("z0", 0.0))
        return A

    def _xy(self, c: Any, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cxs, cys = c
        s, cu, cv = self.state["uv_norm"]
        un = u - cu
        un *= s
        vn = v - cv
        vn *= s
        # monomials by total degree, each from one product of a lower one
        mons = [None, un, vn]
        prev = [un, vn]
        for _ in range(2, self.degree + 1):
            cur = [prev[0] * un] + [m * vn for m in prev]
            mons.extend(cur)
            prev = cur
        x = np.full(np.broadcast_shapes(np.shape(cxs[0]), u.shape), 0.0)
        y = np.full_like(x, 0.0)
        x += cxs[0]
        y += cys[0]
        for k in range(1, len(mons)):
            x += cxs[k] * mons[k]
            y += cys[k] * mons[k]
        return x, y


class Poly2Model(_PolyModel):
    """Full bivariate polynomial of degree 2 (12 parameters)."""

    kind = "poly2"
    summary = "bivariate polynomial of degree 2 pixel -> robot x, y (12 parameters, linear least squares)"
    degree = 2
    param_names = [f"{c}_{_name(i, j)}" for c in "xy" for i, j in terms(2)]


class Poly3Model(_PolyModel):
    """Full bivariate polynomial of degree 3 (20 parameters)."""

    kind = "poly3"
    summary = "bivariate polynomial of degree 3 pixel -> robot x, y (20 parameters, linear least squares)"
    degree = 3
    param_names = [f"{c}_{_name(i, j)}" for c in "xy" for i, j in terms(3)]
