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
from typing import Any, ClassVar

import numpy as np

from ..errors import CalibrationFileError, DegenerateError, InputError, MappingError
from ..io import jsonable
from ..pairs import PointPairs, check_geometry

#: name -> model class; filled by :func:`register_model`
MODELS: dict[str, type["Model"]] = {}


def register_model(cls: type["Model"]) -> type["Model"]:
    """Class decorator: add ``cls`` to :data:`MODELS` under ``cls.kind``."""
    if cls.kind in MODELS:
        raise RuntimeError(f"model kind {cls.kind!r} registered twice")
    MODELS[cls.kind] = cls
    return cls


def get_model(kind: str) -> type["Model"]:
    """The model class registered as ``kind`` (InputError naming the choices if none)."""
    try:
        return MODELS[kind]
    except KeyError:
        raise InputError(f"unknown model {kind!r}; choose one of {', '.join(MODELS)}") from None


class Model(ABC):
    """Base class of every model.

    Subclasses set ``kind``, ``summary``, ``param_names`` (or override
    :attr:`names`), implement :meth:`_fit` and :meth:`forward`, and may
    override :meth:`min_pairs` and :meth:`check`.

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
    #: True when the model maps at any height z inside its calibrated range
    multi_height: ClassVar[bool] = False
    #: True when the model refuses pairs at two or more heights
    single_height: ClassVar[bool] = True

    def __init__(self, params: Any, state: dict[str, Any] | None = None):
        self.params = np.asarray(params, dtype=float).copy()
        self.state = dict(state or {})

    # ----------------------------------------------------------------- fitting
    @classmethod
    def min_pairs(cls) -> int:
        """Smallest number of pairs that determines the model."""
        return 3

    @classmethod
    def check(cls, pairs: PointPairs) -> None:
        """Raise DegenerateError when ``pairs`` cannot determine the model."""
        check_geometry(pairs, cls.kind, cls.min_pairs())
        if cls.single_height:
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
        uv = np.asarray(uv, dtype=float)
        single = uv.ndim == 1
        uv = np.atleast_2d(uv)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise InputError(f"`uv` must have shape (N, 2); got {np.shape(uv)}")
        if not np.isfinite(np.sum(uv)):
            # NaN/inf somewhere, or finite entries whose sum overflows: find the first bad row
            for s in range(0, len(uv), 1 << 16):
                ok = np.isfinite(uv[s:s + (1 << 16)]).all(axis=1)
                if not ok.all():
                    raise InputError(f"`uv` row {s + int(np.argmin(ok))} is not finite")
        zz = self.heights_for(z, len(uv))
        out = self.forward(self.params, uv, zz)
        return out[0] if single else out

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

    def refined(self, pairs: PointPairs) -> "Model":
        """A copy refined by least squares in robot units (the ``lsq`` optimizer, default settings)."""
        from ..optimize.lsq import refine
        return self.with_params(refine(self, pairs).params)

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
    def names(self) -> list[str]:
        """A name for each entry of the parameter vector."""
        names = getattr(self, "param_names", None)
        if names is not None and len(names) == self.n_params:
            return list(names)
        return [f"p{i}" for i in range(self.n_params)]

    def with_params(self, params: Any) -> "Model":
        """A copy with another parameter vector and the same state."""
        params = np.asarray(params, dtype=float)
        if params.shape != self.params.shape:
            raise ValueError(f"expected {self.params.shape} parameters, got {params.shape}")
        return type(self)(params, self.state)

    def param_scale(self, pairs: PointPairs) -> np.ndarray:
        """Typical size of a meaningful change of each parameter: the step that
        moves the mapped points by about one robot unit rms (from a numeric
        Jacobian).  Used for optimizer spreads and finite differences."""
        p = self.params
        h = 1e-6 * np.maximum(np.abs(p), 1e-6)
        P = p + np.diag(h)                                  # (D, D): one perturbed copy per parameter
        base = self.forward(p, pairs.uv, pairs.z)
        d = (self.forward(P, pairs.uv, pairs.z) - base) / h[:, None, None]
        sens = np.sqrt(np.mean(np.sum(d * d, axis=-1), axis=-1))   # robot units per unit parameter
        return 1.0 / np.maximum(sens, 1e-300)

    # ----------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "params": [float(v) for v in self.params.ravel()],
            "param_names": self.names,
            "state": jsonable(self.state),
        }

    @classmethod
    def from_dict(cls, data: Any) -> "Model":
        """Model from :meth:`to_dict` output, checked (CalibrationFileError)."""
        if not isinstance(data, dict):
            raise CalibrationFileError("'model' must be an object")
        kind = data.get("kind")
        if kind not in MODELS:
            raise CalibrationFileError(f"'model.kind' is {kind!r}; known kinds: {', '.join(MODELS)}")
        sub = MODELS[kind]
        params = data.get("params")
        if not isinstance(params, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in params):
            raise CalibrationFileError("'model.params' must be a list of numbers")
        arr = np.asarray(params, dtype=float)
        if not np.isfinite(arr).all():
            raise CalibrationFileError("'model.params' holds a value that is not finite")
        state = data.get("state", {})
        if not isinstance(state, dict):
            raise CalibrationFileError("'model.state' must be an object")
        model = sub._from_state(arr, state)
        expected = model.expected_n_params()
        if expected is not None and arr.size != expected:
            raise CalibrationFileError(f"model {kind!r} has {expected} parameters; the file has {arr.size}")
        return model

    @classmethod
    def _from_state(cls, params: np.ndarray, state: dict[str, Any]) -> "Model":
        return cls(params, state)

    def expected_n_params(self) -> int | None:
        names = getattr(self, "param_names", None)
        return len(names) if names is not None else None

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.kind} with {self.n_params} parameters>"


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


def planar_state(pairs: PointPairs) -> dict[str, Any]:
    """State shared by single-height models: working height and its tolerance."""
    z0 = float(np.mean(pairs.z))
    span = float(np.ptp(pairs.xyz[:, :2], axis=0).max())
    return {"z0": z0, "z_tol": max(float(np.ptp(pairs.z)), 1e-6 * max(span, 1.0, abs(z0)))}


def normalisation(pts: np.ndarray) -> np.ndarray:
    """Hartley similarity T (3, 3) moving ``pts`` (N, 2) to centroid 0, rms radius sqrt(2)."""
    c = pts.mean(axis=0)
    r = np.sqrt(np.mean(np.sum((pts - c) ** 2, axis=1)))
    s = np.sqrt(2.0) / r if r > 0 else 1.0
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])
