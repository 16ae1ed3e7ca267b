# Long: the one interface every model implements (fit, forward, inverse, domain, Jacobians, file form)
# and the class declarations the rest of the package reads; a model kind is one file because this is one.
"""The one interface every calibration model implements, and the registry.

A model maps pixels ``uv`` (N, 2) to robot points ``xyz`` (N, 3).  Its
parameters are one flat vector (what the optimizers move); everything else it
needs (normalisation, working height, ...) lives in ``state``, which the
optimizers never touch.  The primitive is :meth:`Model.forward`, vectorised
over any leading batch of parameter vectors, so that the particle swarm
evaluates a whole population in a few array operations and least squares
evaluates one vector with the same code.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import Enum
from typing import Any, Callable, ClassVar

import numpy as np

from ..core import numerics
from ..core.errors import CalibrationFileError, DegenerateError, InputError, MappingError
from ..core.io import jsonable
from ..data.pairs import PointPairs, check_geometry
from .forms import LUT, OpenCVForm

#: a pixel is beyond a map's horizon when the depth of what it sees, relative to the depth of the
#: calibrated area's centre, is not within (0, 1 / HORIZON_TOL]: behind the camera, or so near the
#: robot plane's vanishing line that its position would be a billion times farther than the
#: calibrated area (and its digits noise: the projective denominator is ~1e-9 of its value there)
HORIZON_TOL = 1e-9
#: points per block of the domain checks (their temporaries stay in cache)
DOMAIN_BLOCK = 1 << 15
#: Newton's method of the inverse map (:meth:`Model.newton_inverse`) stops for a point once its step
#: is below this (pixels, times max(1, |u|, |v|)), and gives up after this many steps
INVERSE_TOL_PX = 1e-10
INVERSE_STEPS = 50


class HeightMode(Enum):
    """Where a model's pairs may lie and where it maps: the one declaration of a model's heights
    (:attr:`Model.height_mode`)."""

    #: pairs at one working height; maps there only (pairs at several heights and other heights refused)
    ONE = "one"
    #: pairs at two or more heights; maps at any height z inside their range, given for each point
    SEVERAL = "several"
    #: pairs at one height or at several; maps each pixel to the point its own formula gives (the
    #: paper's matrix B: affine at one height, eq. (10)-(13) at several)
    EITHER = "either"

    def takes(self, n_heights: int) -> bool:
        """Whether a model of this mode is fitted to pairs at ``n_heights`` distinct heights."""
        return {HeightMode.ONE: n_heights == 1, HeightMode.SEVERAL: n_heights >= 2}.get(self, n_heights >= 1)


@dataclass
class MinimalSampler:
    """A model's minimal-sample solver, batched over hypotheses: what the outlier search
    (:func:`eyetohand.fitting.outliers.find_outliers`, step 1) draws its hypotheses with.

    Attributes
    ----------
    model : Model
        The model whose parameter vectors the solver gives, with the state (normalisations) of all
        the pairs; its parameters are not used.
    k : int
        Pairs per minimal sample.
    src, dst : ndarray
        What the solver is given of every pair, (N, .) each (normalised pixels and robot points).
    solve : callable
        ``solve(src[idx], dst[idx]) -> (P, ok)`` for index sets ``idx`` (K, k): parameter vectors
        ``P`` (K, D) of ``model`` and ``ok`` (K,) False where a sample does not determine it.
    pairs : PointPairs
        The pairs the hypotheses are scored on.
    """

    model: "Model"
    k: int
    src: np.ndarray
    dst: np.ndarray
    solve: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
    pairs: PointPairs

    def params(self, idx: np.ndarray) -> np.ndarray:
        """(K, D) parameters from samples ``idx`` (K, k); NaN rows for degenerate samples."""
        with np.errstate(all="ignore"):
            P, ok = self.solve(self.src[idx], self.dst[idx])
        P[~ok | ~np.isfinite(P).all(axis=1)] = np.nan
        return P

    def residuals(self, P: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """(K, n) residual norms (x, y) of every hypothesis on the pairs ``rows`` (default all;
        inf where undefined)."""
        uv, z, xyz = self.pairs.uv, self.pairs.z, self.pairs.xyz
        if rows is not None:
            uv, z, xyz = uv[rows], z[rows], xyz[rows]
        with np.errstate(all="ignore"):
            out = self.model.forward(P, uv, z)
            r = np.hypot(out[..., 0] - xyz[:, 0], out[..., 1] - xyz[:, 1])
        return np.where(np.isfinite(r), r, np.inf)


@dataclass(frozen=True)
class Sampling:
    """How the outlier search draws hypotheses for a model (:meth:`Model.sampling`).

    Attributes
    ----------
    model : Model class
        The (simple) model whose :meth:`Model.minimal_sampler` draws them; a model simpler than
        the target only loosens the first consensus set, which the target then verifies.
    undistort : Model class, optional
        A lens model fitted to that first consensus whose undistorted pixels
        (:meth:`~eyetohand.models.lens.LensModel.undistorted_pixels`) are sampled too; the
        sampling with the smaller least median of squares is kept (a homography misfits a strong
        lens's corners by as much as a mis-detection).
    """

    model: type["Model"]
    undistort: type["Model"] | None = None


class Model(ABC):
    """Base class of every model.

    Subclasses set ``kind``, ``summary``, ``param_names`` and :attr:`height_mode`, implement
    :meth:`_fit` and :meth:`forward`, and may override :meth:`min_pairs`, :meth:`check`,
    :meth:`domain_check` (where the map is meaningful), :meth:`inverse` and what the rest of the
    package asks a model: :meth:`sampling` and :meth:`minimal_sampler` (the outlier search),
    :attr:`export_formats` (export), :attr:`auto_candidate` and :attr:`auto_min_pairs` (the
    automatic choice), :attr:`offset_start_pairs` (the tool offset's start).  A kind is added to
    the registry by :func:`eyetohand.models.register_model`.

    Parameters
    ----------
    params : (D,) array_like
        Flat parameter vector.
    state : dict
        JSON-serialisable non-optimised state.  Single-height models keep the
        working height ``z0`` and its tolerance ``z_tol`` here.
    """

    kind: ClassVar[str]
    summary: ClassVar[str] = ""
    #: a name for each entry of the parameter vector (their number is :meth:`n_parameters`)
    param_names: ClassVar[list[str]]
    #: where the model's pairs may lie and where it maps (the one declaration of its heights)
    height_mode: ClassVar[HeightMode] = HeightMode.ONE
    #: derived from :attr:`height_mode` (set for every subclass, not declared): the model maps at
    #: any height z inside its calibrated range, given for each point
    multi_height: ClassVar[bool] = False
    #: the model competes in the automatic choice (:func:`eyetohand.fitting.choice.choose_model`)
    #: for pairs at heights its :attr:`height_mode` takes
    auto_candidate: ClassVar[bool] = False
    #: pairs a training fold of the automatic choice must hold for the model to compete, where more
    #: than :meth:`min_pairs` (None: its minimum); see :meth:`auto_pairs`
    auto_min_pairs: ClassVar[int | None] = None
    #: the tool offset of pairs at several tool angles with no grid at one angle is refined with this
    #: model, from a zero start, when there are at least this many pairs (None: never); the models
    #: that declare it are used in registry order, for pairs at heights their :attr:`height_mode`
    #: takes (:mod:`eyetohand.calibration.calibrate`)
    offset_start_pairs: ClassVar[int | None] = None
    #: True when the linear fit is only a start (lens distortion set to zero, an algebraic DLT of a
    #: model with distortion): the fit pipeline (:func:`eyetohand.fitting.pipeline.fit_model`) then always
    #: refines it by least squares in robot units, whatever optimizer is asked for
    needs_refinement: ClassVar[bool] = False
    #: True when the linear fit, with the refinement the class declares, is already the
    #: least-squares estimate in robot units (so ``lsq`` with its default loss changes nothing)
    fit_is_least_squares: ClassVar[bool] = False
    #: True when the maps the model can represent (x and y) form a linear space, so that a
    #: least-squares fit to a subset of the pairs follows from the hat matrix of the fit to all
    #: of them exactly (cross-validation without refits, :func:`eyetohand.core.numerics.held_out_residuals`)
    linear_family: ClassVar[bool] = False
    #: default ``max_nfev`` of the least-squares refinement (None: 100 per parameter)
    lsq_max_nfev: ClassVar[int | None] = None
    #: True for a smoother (a residual-corrected model ``<base>+rbf``): its complexity is its ``dof``
    #: (trace of the hat matrix), and it has no parameter covariance to propagate
    smoother: ClassVar[bool] = False
    #: the export formats (:data:`eyetohand.models.forms.EXPORT_FORMATS`) that carry the map exactly:
    #: ``opencv`` when :meth:`opencv_form` gives it in OpenCV's terms, ``json`` when :meth:`flat_form`
    #: gives a formula; every map goes into a lookup table (``lut``)
    export_formats: ClassVar[tuple[str, ...]] = (LUT,)
    #: why OpenCV's functions cannot reproduce the map (the refusal's words), for a model whose
    #: :attr:`export_formats` lack ``opencv``
    opencv_refusal: ClassVar[str] = "no exact OpenCV form is known for it"
    #: what :meth:`pair_residuals` gives: the fit's own residuals (``"training"``), or, for a
    #: smoother, which nearly interpolates its pairs, each pair's residual held out of the fit
    #: (``"leave-one-out"``)
    pair_residual_kind: ClassVar[str] = "training"

    def __init_subclass__(cls, **kwargs: Any):
        super().__init_subclass__(**kwargs)
        if "multi_height" in cls.__dict__ or "single_height" in cls.__dict__:
            raise TypeError(f"{cls.__name__}: declare `height_mode` (a HeightMode), not multi_height or single_height")
        cls.multi_height = cls.height_mode is HeightMode.SEVERAL

    def __init__(self, params: Any, state: dict[str, Any] | None = None):
        self.params = np.asarray(params, dtype=float).copy()
        self.state = dict(state or {})

    # ----------------------------------------------------------------- declarations
    @classmethod
    def n_parameters(cls) -> int:
        """The number of entries of the parameter vector (the package's one parameter count)."""
        return len(cls.param_names)

    @classmethod
    def auto_pairs(cls) -> int:
        """Pairs a training fold of the automatic choice must hold for the model to compete."""
        return max(cls.min_pairs(), cls.auto_min_pairs or 0)

    @classmethod
    def sampling(cls, pairs: PointPairs) -> Sampling:
        """How the outlier search draws hypotheses for this model on ``pairs`` (which :meth:`check`
        accepted).  The default: the model's own :meth:`minimal_sampler`."""
        return Sampling(cls)

    @classmethod
    def outlier_target(cls) -> type["Model"]:
        """The model whose outlier search gives this one's inliers in a calibration: the model
        itself (a corrected model: its base, on whose inliers the model choice scored it)."""
        return cls

    @classmethod
    def minimal_sampler(cls, pairs: PointPairs) -> MinimalSampler | None:
        """The model's batched minimal-sample solver on ``pairs``, for the outlier search's
        hypotheses of the models whose :meth:`sampling` names this one.  The default: None (the
        model cannot be sampled: the search verifies from all the pairs, and mode ``ransac``
        refuses)."""
        return None

    # ----------------------------------------------------------------- fitting
    @classmethod
    def min_pairs(cls) -> int:
        """Smallest number of pairs that determines the model."""
        return 3

    @classmethod
    def pairs_reason(cls) -> str | None:
        """Why the model needs :meth:`min_pairs` pairs, for the message when there are fewer
        (None: the count alone is said)."""
        return None

    @classmethod
    def check(cls, pairs: PointPairs) -> None:
        """Raise DegenerateError when ``pairs`` cannot determine the model."""
        check_geometry(pairs, cls.kind, cls.min_pairs(), why=cls.pairs_reason())
        if cls.height_mode is HeightMode.ONE:
            check_single_height(pairs, cls.kind)

    @classmethod
    def fit(cls, pairs: PointPairs, **options: Any) -> "Model":
        """Closed-form (linear) estimate from ``pairs``, after :meth:`check`."""
        cls.check(pairs)
        return cls._fit(pairs, **options)

    @classmethod
    @abstractmethod
    def _fit(cls, pairs: PointPairs, **options: Any) -> "Model":
        ...

    @classmethod
    def same_family(cls, pairs: PointPairs) -> type["Model"] | None:
        """Optional: a model class that represents exactly the same maps (x, y) on these pairs and
        is cheaper to fit by least squares; the outlier search tests the pairs with it, which
        gives the same decisions (same residuals and leverages at the least-squares fit).
        ``None`` (the default): none."""
        return None

    # ----------------------------------------------------------------- mapping
    @abstractmethod
    def forward(self, params: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Robot points for ``uv`` under parameter vector(s) ``params``.

        Parameters
        ----------
        params : (..., D) ndarray
        uv : (N, 2) ndarray
        z : (N,) ndarray
            Height of each point (ignored by single-height models, which
            return their working height).

        Returns
        -------
        (..., N, 3) ndarray
        """

    def __call__(self, uv: Any, z: Any = None) -> np.ndarray:
        """Map pixels ``uv`` (N, 2) (or one (2,) pixel) to robot ``xyz`` (N, 3).

        Parameters
        ----------
        uv : (N, 2) or (2,) array_like
            Pixels; every entry must be finite.
        z : float or (N,) array_like, optional
            Height of each point (see :meth:`heights_for`).

        Returns
        -------
        (N, 3) or (3,) ndarray

        The checks cost no memory in proportion to N: finiteness is one sum
        over ``uv`` (NaN or inf whenever an entry is not finite), and the rows
        are searched, a block at a time, only when it is not finite.
        """
        uv, single = checked_points(uv, "uv", 2)
        zz = self.heights_for(z, len(uv))
        bad = self.domain_check(uv, zz)
        if bad is not None:
            i, why = bad
            raise MappingError.at(i, f"pixel ({uv[i, 0]:g}, {uv[i, 1]:g}) is {why}; it cannot be mapped", single)
        out = self.forward(self.params, uv, zz)
        return out[0] if single else out

    # ----------------------------------------------------------------- the inverse
    def inverse(self, xyz: Any, start: Any = None) -> np.ndarray:
        """Pixels ``uv`` (N, 2) (or one (2,)) that the map sends to the robot points ``xyz`` (N, 3):
        ``self(uv, z) == xyz`` at the points' heights ``z = xyz[:, 2]`` (which :meth:`heights_for`
        checks: a single-height model refuses other heights than its working one).

        In closed form where the model has one (the affine, similarity and homography matrices
        inverted, the paper's eq. (9), the lens and camera kinds by projecting through the
        homography or the camera and distorting), else by Newton's method on the pixel Jacobian
        (:meth:`newton_inverse`: the polynomials, the residual-corrected kinds) from ``start``
        (N, 2), or from the model's own :meth:`inverse_start` when none is given.

        Raises
        ------
        MappingError
            Naming the first point that has no pixel: one beyond the map's horizon (behind the
            camera), one whose pixel would lie beyond the radius where the lens distortion folds
            back, one where Newton's method does not converge, or one at a height the model does
            not map.
        """
        xyz, single = checked_points(xyz, "xyz", 3)
        zz = self.heights_for(xyz[:, 2], len(xyz))
        if start is not None:
            start = np.array(np.broadcast_to(np.asarray(start, dtype=float), (len(xyz), 2)))
        with np.errstate(all="ignore"):
            uv, why = self._inverse(xyz[:, :2], zz, start)
        ok = np.isfinite(uv).all(axis=1)
        if not ok.all():
            i = int(np.argmin(ok))
            raise MappingError.at(i, f"robot point ({', '.join(f'{v:g}' for v in xyz[i])}) has no pixel: {why}", single)
        bad = self.domain_check(uv, zz)
        if bad is not None:
            i, where = bad
            raise MappingError.at(i, f"robot point ({', '.join(f'{v:g}' for v in xyz[i])}) would be seen at pixel "
                                     f"({uv[i, 0]:g}, {uv[i, 1]:g}), which is {where}; it has no pixel", single)
        return uv[0] if single else uv

    def _inverse(self, xy: np.ndarray, z: np.ndarray, start: np.ndarray | None) -> tuple[np.ndarray, str]:
        """The pixels (N, 2) of robot points ``xy`` (N, 2) at heights ``z`` (N,), NaN where there is
        none, and the phrase that says why ("... has no pixel: <why>").  The default: Newton's method
        (:meth:`newton_inverse`)."""
        return self.newton_inverse(xy, z, self.inverse_start(xy, z) if start is None else start)

    def inverse_start(self, xy: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Where Newton's method starts for the robot points ``xy`` (N, 2) at heights ``z`` (a model
        without a closed-form inverse says; :meth:`eyetohand.Calibration.inverse` gives one from its
        pairs).  The default: none (MappingError)."""
        raise MappingError(f"model {self.kind!r} has no closed-form inverse and no start for Newton's method: "
                           "give `start` (pixels near the answer), or use Calibration.inverse")

    def newton_inverse(self, xy: np.ndarray, z: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, str]:
        """The pixels the map sends to ``xy`` (N, 2) at heights ``z``, by Newton's method on the
        map's pixel Jacobian (:meth:`pixel_jacobian`) from ``start`` (N, 2), vectorised over the
        points still moving.  A point converges when its step is below :data:`INVERSE_TOL_PX`
        pixels; one that has not after :data:`INVERSE_STEPS` steps (or whose Jacobian is singular)
        gets NaN."""
        uv = np.array(start, dtype=float, copy=True)
        todo = np.flatnonzero(np.isfinite(uv).all(axis=1))
        done = np.zeros(len(uv), dtype=bool)
        for _ in range(INVERSE_STEPS):
            if not todo.size:
                break
            p, zt = uv[todo], z[todo]
            r = self.forward(self.params, p, zt)[:, :2] - xy[todo]
            J = self.pixel_jacobian(p, zt)[:, :2, :]
            det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
            du = (J[:, 1, 1] * r[:, 0] - J[:, 0, 1] * r[:, 1]) / det
            dv = (J[:, 0, 0] * r[:, 1] - J[:, 1, 0] * r[:, 0]) / det
            uv[todo, 0] -= du
            uv[todo, 1] -= dv
            step = np.hypot(du, dv)
            fine = step <= INVERSE_TOL_PX * np.maximum(1.0, np.abs(uv[todo]).max(axis=1))
            done[todo[fine]] = True
            todo = todo[~fine & np.isfinite(step)]
        uv[~done] = np.nan
        return uv, f"Newton's method on the {self.kind} map did not converge to it within {INVERSE_STEPS} steps"

    def domain_check(self, uv: np.ndarray, z: np.ndarray) -> tuple[int, str] | None:
        """Where the map has no meaningful answer: ``(i, why)`` for the first pixel ``uv[i]`` outside
        the model's domain, ``why`` a phrase that completes "pixel (u, v) is ..."; None when every
        pixel of ``uv`` (N, 2, finite) at heights ``z`` (N,) is inside.

        The default: the map is meaningful everywhere (the affine, similarity, polynomial and paper
        maps are defined for every pixel; they only extrapolate outside the calibrated area, which
        :meth:`eyetohand.Calibration.inside` says).  A projective map refuses pixels beyond its
        horizon (:func:`first_at_or_below`), a lens model pixels beyond the radius where its
        distortion folds back (:class:`eyetohand.models.lens.DistortionDomain`).  :meth:`__call__`
        raises MappingError naming the pixel.  Vectorised, memory O(block) beyond ``uv``."""
        return None

    def cached(self, key: str, make: Any) -> Any:
        """``make()`` computed once per parameter vector (what the domain checks derive from the
        parameters: a horizon line, a fold radius), kept on the instance."""
        memo = self.__dict__.setdefault("_memo", {})
        tag = self.params.tobytes()
        hit = memo.get(key)
        if hit is None or hit[0] != tag:
            hit = memo[key] = (tag, make())
        return hit[1]

    def heights_for(self, z: Any, n: int) -> np.ndarray:
        """Validated (n,) heights for mapping; single-height models refuse other heights.

        Parameters
        ----------
        z : None, float or (n,) array_like
            ``None``: the working height (single-height models only).
        n : int
            Number of points.

        Returns
        -------
        (n,) ndarray
            Read-only: a broadcast view of the working height or of ``z`` (no
            copy of N heights; a scalar ``z`` is checked once).
        """
        z0 = float(self.state.get("z0", 0.0))
        if z is None:
            if self.multi_height:
                raise MappingError(f"model {self.kind!r} was calibrated at several heights; give the height z of each point")
            return np.broadcast_to(np.float64(z0), (n,))
        zz = np.broadcast_to(np.asarray(z, dtype=float), (n,))
        if n == 0:
            return zz
        # min and max decide every check below (NaN propagates through both; |z - z0| and the
        # range test are monotone in z), so no (n,) temporaries; the offending point is searched
        # for only when there is one
        vals = zz[:1] if zz.strides == (0,) else zz
        lo, hi = float(vals.min()), float(vals.max())
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise InputError("every z must be finite")

        def first(bad_in) -> int:
            # index of the first point where bad_in(block) is True, a block at a time
            for s in range(0, n, 1 << 16):
                bad = bad_in(zz[s:s + (1 << 16)])
                if bad.any():
                    return s + int(np.argmax(bad))
            raise AssertionError("no offending point")            # pragma: no cover - min/max said so

        if not self.multi_height:
            tol = float(self.state.get("z_tol", 1e-6))
            if hi - z0 > tol or z0 - lo > tol:
                i = first(lambda b: np.abs(b - z0) > tol)
                raise MappingError(
                    f"this calibration holds for the working height z = {z0:g} only "
                    f"(point {i} asks for z = {zz[i]:g}); calibrate with "
                    "pairs at two or more heights (model 'multiheight') to map at other heights")
        else:
            zlo, zhi = self.state.get("z_range", (-np.inf, np.inf))
            margin = float(self.state.get("z_tol", 0.0))
            if lo < zlo - margin or hi > zhi + margin:
                i = first(lambda b: (b < zlo - margin) | (b > zhi + margin))
                raise MappingError(
                    f"z = {zz[i]:g} is outside the calibrated heights [{zlo:g}, {zhi:g}]")
        return zz

    def map_heights(self) -> tuple[float, float]:
        """The heights z the model maps at (what :meth:`heights_for` accepts): ``(z0, z0)``, its
        working height, for a model that maps one height; its calibrated range ``(z_lo, z_hi)``
        for a multi-height one."""
        if self.multi_height:
            lo, hi = self.state.get("z_range", (-np.inf, np.inf))
            return float(lo), float(hi)
        z0 = float(self.state.get("z0", 0.0))
        return z0, z0

    def residuals(self, pairs: PointPairs) -> np.ndarray:
        """Mapped minus actual robot position for every pair, (N, 3)."""
        return self.forward(self.params, pairs.uv, pairs.z) - pairs.xyz

    # ----------------------------------------------------------------- optional linear form
    def linear_features(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray | None:
        """Optional: fixed features ``W`` (N, F) of the points in which the mapping is linear.

        A model whose mapping is ``forward(params, uv, z) == W @ feature_coefs(params)``
        for every parameter vector, with ``W`` depending on the points and ``state``
        only, returns ``W`` here; the optimizers then evaluate the fitness of a
        population from a few precomputed statistics of ``W`` (see
        :func:`eyetohand.optimize.objective.make_fitness`).  ``None`` (the default):
        the mapping is not of that form.
        """
        return None

    def feature_coefs(self, params: np.ndarray) -> np.ndarray:
        """Coefficients ``(..., F, 3)`` of the linear form (only when
        :meth:`linear_features` is not ``None``): ``forward = W @ feature_coefs``."""
        raise NotImplementedError(f"model {self.kind!r} has no linear form")

    def linear_form_fitness(self, params: np.ndarray, R: np.ndarray, Y: np.ndarray,
                            sse_perp: float) -> np.ndarray | None:
        """Optional fused evaluation of ``sqrt(||R A(params) - Y||^2 + sse_perp)`` for
        ``params`` (K, D), ``A = feature_coefs(params)``, ``inf`` where undefined (see
        :class:`eyetohand.optimize.objective.LinearFormFitness`); ``None`` (the default):
        the generic evaluation is used."""
        return None

    # ----------------------------------------------------------------- params
    @property
    def n_params(self) -> int:
        return int(self.params.size)

    @property
    def effective_params(self) -> float:
        """The model's size: its number of parameters (a smoother: the trace of its hat matrix)."""
        return float(self.n_params)

    def size_text(self) -> str:
        """The model's size as the tools print it (``12 parameters``; a smoother's effective
        number, ``32.0 effective parameters: homography's 8 and a residual correction``)."""
        return f"{self.n_params} parameters"

    def pair_residuals(self, pairs: PointPairs) -> np.ndarray:
        """The per-pair residuals (N, 3) shown for this model on the pairs it was fitted to (mapped
        minus actual): of the kind :attr:`pair_residual_kind` says, here :meth:`residuals`."""
        return self.residuals(pairs)

    @property
    def names(self) -> list[str]:
        """A name for each entry of the parameter vector (:attr:`param_names`)."""
        if len(self.param_names) == self.n_params:
            return list(self.param_names)
        return [f"p{i}" for i in range(self.n_params)]

    def with_params(self, params: Any) -> "Model":
        """A copy with another parameter vector and the same state."""
        params = np.asarray(params, dtype=float)
        if params.shape != self.params.shape:
            raise ValueError(f"expected {self.params.shape} parameters, got {params.shape}")
        return type(self)(params, self.state)

    def param_scale(self, pairs: PointPairs) -> np.ndarray:
        """Typical size of a meaningful change of each parameter (D,): the step that moves
        the mapped points by about one robot unit rms (:func:`eyetohand.core.numerics.param_scale`).
        Used for optimizer spreads and finite-difference steps."""
        return numerics.param_scale(self.bound(pairs.uv, pairs.z), self.params)

    def bound(self, uv: np.ndarray, z: np.ndarray):
        """``P -> forward(P, uv, z)``: the mapping of these points as a function of a batch of
        parameter vectors (what :mod:`eyetohand.core.numerics` differentiates)."""
        return lambda P: self.forward(P, uv, z)

    def fold_objective(self, pairs: PointPairs):
        """``(f, target)``: what this model's own least-squares fit makes close, for the
        cross-validation's fold refits (:func:`eyetohand.fitting.crossval.held_out_errors`).  ``f(P)`` maps a
        batch of parameter vectors (..., D) to (..., N, 2) and the fit minimises the sum of squares
        of ``f(P) - target``.  By default the mapped robot x, y of the pairs against theirs; a model
        fitted on another objective (the pinhole camera, on the reprojection error in pixels) says
        so here, so that every fold is refitted as the model itself is fitted."""
        uv, z = pairs.uv, pairs.z
        return (lambda P: self.forward(P, uv, z)[..., :2]), pairs.xyz[:, :2]

    def own_refit(self, pairs: PointPairs) -> "Model | None":
        """This model refitted to ``pairs`` from its parameters on its own objective, or None
        (the default) when that objective is least squares in robot units (the caller then uses
        :func:`eyetohand.optimize.lsq.refine`).  The fold refits of the cross-validation use it
        where the batched Gauss-Newton steps of :meth:`fold_objective` do not descend."""
        return None

    def jacobian(self, pairs: PointPairs, steps: np.ndarray | None = None) -> np.ndarray:
        """Central-difference Jacobian (N, 3, D) of the mapped pairs w.r.t. the parameters, at
        ``params``, with :func:`eyetohand.core.numerics.fd_steps` unless ``steps`` (D,) are given."""
        f = self.bound(pairs.uv, pairs.z)
        h = self.fd_steps(pairs) if steps is None else steps
        return numerics.central_jacobian(f, self.params, h)

    def fd_steps(self, pairs: PointPairs, scale: np.ndarray | None = None) -> np.ndarray:
        """Finite-difference steps (D,) for these pairs (:func:`eyetohand.core.numerics.fd_steps`;
        ``scale``: :meth:`param_scale` if already known)."""
        return numerics.fd_steps(self.bound(pairs.uv, pairs.z), self.params,
                                 numerics.rms_radius(pairs.xyz[:, :2]),
                                 self.param_scale(pairs) if scale is None else scale)

    def pixel_shifts(self, uv: np.ndarray, z: np.ndarray, res: np.ndarray) -> np.ndarray:
        """Robot-space vectors ``res`` (N, 2 or 3) at pixels ``uv`` (N, 2) as pixel shifts (N, 2):
        the ``d`` with ``J d = (dx, dy)``, ``J`` the local d(x, y)/d(u, v) of the map there (for
        drawing residuals over the image); NaN where the map is singular."""
        J = self.pixel_jacobian(uv, z)[:, :2, :]                            # (N, 2, 2)
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        with np.errstate(all="ignore"):
            du = (J[:, 1, 1] * res[:, 0] - J[:, 0, 1] * res[:, 1]) / det
            dv = (J[:, 0, 0] * res[:, 1] - J[:, 1, 0] * res[:, 0]) / det
        out = np.column_stack([du, dv])
        return np.where(np.isfinite(out), out, np.nan)

    def pixel_jacobian(self, uv: np.ndarray, z: np.ndarray, step: float = 0.5) -> np.ndarray:
        """d(x, y, z)/d(u, v) (N, 3, 2) of the mapping at pixels ``uv`` (N, 2), by central
        differences of ``step`` pixels (the local scale and orientation of the map)."""
        uv = np.asarray(uv, dtype=float)
        J = np.empty((len(uv), 3, 2))
        with np.errstate(all="ignore"):
            for k in range(2):
                d = np.zeros(2)
                d[k] = step
                J[:, :, k] = (self.forward(self.params, uv + d, z) - self.forward(self.params, uv - d, z)) / (2 * step)
        return J

    # ----------------------------------------------------------------- export forms
    def opencv_form(self, z: float) -> OpenCVForm:
        """The map at height ``z`` (the working height of a single-height model) in OpenCV's terms;
        only for a model whose :attr:`export_formats` hold ``opencv``."""
        raise NotImplementedError(f"model {self.kind!r} has no OpenCV form: {self.opencv_refusal}")

    def flat_form(self) -> dict[str, Any]:
        """The map as the fields of a flat JSON object (numbers, lists of numbers, strings), with
        ``form`` (the formula's family) and ``formula`` (how to apply the fields); only for a model
        whose :attr:`export_formats` hold ``json``.  Without units, heights or tool offset: the
        exporter adds those."""
        raise NotImplementedError(f"model {self.kind!r} has no flat formula")

    # ----------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "params": [float(v) for v in self.params.ravel()],
            "param_names": self.names,
            "state": jsonable(self.state),
        }

    @classmethod
    def from_state(cls, params: np.ndarray, state: dict[str, Any]) -> "Model":
        """The model with parameter vector ``params`` and ``state`` as stored in a file, the
        state checked (CalibrationFileError naming the field).  Subclasses check their own
        fields (:func:`check_state`) and then call this, which checks the common ones."""
        check_state(cls.kind, state, {}, COMMON_STATE)
        return cls(params, state)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.kind} with {self.n_params} parameters>"


#: state fields any model may hold, and their type (see :func:`check_state`)
COMMON_STATE: dict[str, Any] = {"z0": "number", "z_tol": "number", "condition_number": "number?",
                                "solve": "str"}


#: state fields that are a normalisation ``[scale, centre...]``: the scale must be positive
NORM_FIELDS = ("uv_norm", "xy_norm", "distortion_norm", "xyz_norm")


def checked_points(points: Any, name: str, width: int) -> tuple[np.ndarray, bool]:
    """``points`` as a float array (N, ``width``), and whether one point (a (``width``,) vector) was
    given; InputError naming the argument ``name`` for another shape, or its first row that is not
    finite.  No memory in proportion to N: finiteness is one sum (NaN or inf whenever an entry is
    not finite), and the rows are searched, a block at a time, only when it is not finite."""
    a = np.asarray(points, dtype=float)
    single = a.ndim == 1
    a = np.atleast_2d(a)
    if a.ndim != 2 or a.shape[1] != width:
        raise InputError(f"`{name}` must have shape (N, {width}); got {a.shape}")
    if not np.isfinite(np.sum(a)):
        # NaN/inf somewhere, or finite entries whose sum overflows: find the first bad row
        for s in range(0, len(a), 1 << 16):
            ok = np.isfinite(a[s:s + (1 << 16)]).all(axis=1)
            if not ok.all():
                raise InputError(f"`{name}` row {s + int(np.argmin(ok))} is not finite")
    return a, single


def check_state(kind: str, state: Any, required: dict[str, Any], optional: dict[str, Any] | None = None) -> None:
    """CalibrationFileError unless the stored ``state`` of model ``kind`` holds every field of
    ``required`` and the fields of ``optional`` it holds are well-typed.

    A field's type is an int ``n`` (a list of ``n`` finite numbers), ``"numbers"`` (a list of
    finite numbers), ``"number"`` (a finite number), ``"number?"`` (a finite number or null),
    ``"str"`` or ``"bool"``."""
    if not isinstance(state, dict):
        raise CalibrationFileError("'model.state' must be an object")

    def finite(v: Any) -> bool:
        return (isinstance(v, (int, float)) and not isinstance(v, bool)
                and abs(v) < 1e308 and bool(np.isfinite(float(v))))

    for fields, needed in ((required, True), (optional or {}, False)):
        for key, typ in fields.items():
            where = f"'model.state.{key}' of model {kind!r}"
            if key not in state:
                if needed:
                    raise CalibrationFileError(f"{where} is missing")
                continue
            v = state[key]
            if isinstance(typ, int) and not isinstance(typ, bool):
                if not (isinstance(v, list) and len(v) == typ and all(finite(x) for x in v)):
                    raise CalibrationFileError(f"{where} must be a list of {typ} finite numbers")
                if key in NORM_FIELDS and not v[0] > 0:
                    raise CalibrationFileError(f"{where} must start with a positive scale; got {v[0]!r}")
            elif typ == "numbers":
                if not (isinstance(v, list) and all(finite(x) for x in v)):
                    raise CalibrationFileError(f"{where} must be a list of finite numbers")
            elif typ == "number":
                if not finite(v):
                    raise CalibrationFileError(f"{where} must be a finite number")
            elif typ == "number?":
                if v is not None and not finite(v):
                    raise CalibrationFileError(f"{where} must be a finite number or null")
            elif typ == "str":
                if not isinstance(v, str):
                    raise CalibrationFileError(f"{where} must be a string")
            elif typ == "bool":
                if not isinstance(v, bool):
                    raise CalibrationFileError(f"{where} must be true or false")
    tol = state.get("z_tol")
    if finite(tol) and tol < 0:
        raise CalibrationFileError(f"'model.state.z_tol' of model {kind!r} must not be negative")


def height_groups(pairs: PointPairs) -> np.ndarray:
    """Distinct working heights of ``pairs`` (:meth:`PointPairs.heights`: z values closer than
    1e-3 of the robot x-y span are one height; robot repeatability noise is not a height)."""
    return pairs.heights()


def check_single_height(pairs: PointPairs, kind: str) -> None:
    """DegenerateError when the pairs are at two or more working heights."""
    hs = height_groups(pairs)
    if len(hs) > 1:
        shown = ", ".join(f"{h:g}" for h in hs[:4]) + (", ..." if len(hs) > 4 else "")
        raise DegenerateError(
            f"model {kind!r} maps one working height, but the pairs are at {len(hs)} heights "
            f"(z = {shown}); use model 'multiheight' or calibrate with pairs at one height")


def check_several_heights(pairs: PointPairs, kind: str) -> None:
    """DegenerateError when the pairs of a model for several heights are all at one."""
    hs = height_groups(pairs)
    if len(hs) < 2:
        raise DegenerateError(f"{kind} needs pairs at two or more heights; all pairs are at z = {hs[0]:g}")


def planar_state(pairs: PointPairs) -> dict[str, Any]:
    """State shared by single-height models: working height and its tolerance."""
    z0 = float(np.mean(pairs.z))
    span = float(np.ptp(pairs.xyz[:, :2], axis=0).max())
    return {"z0": z0, "z_tol": max(float(np.ptp(pairs.z)), 1e-6 * max(span, 1.0, abs(z0)))}


def normalisation(pts: np.ndarray) -> np.ndarray:
    """Hartley similarity T (3, 3) moving ``pts`` (N, 2) to centroid 0, rms radius sqrt(2)."""
    s, cx, cy = numerics.hartley(pts)
    return np.array([[s, 0, -s * cx], [0, s, -s * cy], [0, 0, 1.0]])


def horizon_why(kind: str) -> str:
    """The phrase of a pixel beyond the horizon of model ``kind`` (see :data:`HORIZON_TOL`)."""
    return (f"beyond the horizon of the {'homography' if kind == 'homography' else f'{kind} map'} (the robot "
            "plane's vanishing line, where the map's projective denominator changes sign): what it sees is "
            "not a point of the robot plane in front of the camera")


def complex_rows(uv: np.ndarray) -> np.ndarray:
    """The pixels ``uv`` (N, 2) as N complex numbers ``u + i v`` (a view when ``uv`` is C-contiguous,
    else a copy: give it a block): element-wise work on them runs over one contiguous array, several
    times faster than over the rows of a 2-column array."""
    uv = np.ascontiguousarray(uv, dtype=float)
    return uv.view(np.complex128)[:, 0]


def first_at_or_below(uv: np.ndarray, line: Any, tol: float = HORIZON_TOL) -> int | None:
    """Index of the first pixel of ``uv`` (N, 2) where ``line[0] u + line[1] v + line[2] <= tol``,
    or None: the horizon check of a projective map whose denominator, scaled to 1 at the
    calibrated area's centre, is ``line . (u, v, 1)``.  Vectorised (a block of complex products
    and one minimum; the offending point is searched for only in a block that has one)."""
    a = complex(float(line[0]), -float(line[1]))        # Re((u + iv)(a0 - i a1)) = a0 u + a1 v
    lim = tol - float(line[2])
    with np.errstate(over="ignore", invalid="ignore"):          # 1e308 px: inf or nan, refused
        for s in range(0, len(uv), DOMAIN_BLOCK):
            w = (complex_rows(uv[s:s + DOMAIN_BLOCK]) * a).real
            if not w.min(initial=np.inf) > lim:
                return s + int(np.argmax(~(w > lim)))
    return None
