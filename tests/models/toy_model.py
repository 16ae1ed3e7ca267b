"""A model kind in one file: what a new kind must say for the whole package to handle it.

``toy`` is an axis-aligned map at one working height, ``x = a u + c``, ``y = b v + d`` (a camera
whose image axes are the robot's, with its own scale along each): 4 parameters, fitted per axis by
least squares, inverted in closed form, sampled for the outlier search two pairs at a time, written
as a flat JSON formula (OpenCV's functions have no such map: the exporter refuses it and names the
formats that can), and an automatic candidate.  ``tests/models/test_toy_model.py`` registers it with
:func:`eyetohand.models.register_model` and finds it handled everywhere.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from eyetohand.data.pairs import PointPairs
from eyetohand.models.base import MinimalSampler, Model, check_state, planar_state
from eyetohand.models.forms import JSON, LUT, named


class ToyModel(Model):
    """``x = a u + c``, ``y = b v + d`` at one working height (4 parameters)."""

    kind = "toy"
    summary = "axis-aligned scale and offset per axis (4 parameters, least squares)"
    param_names = ["a", "c", "b", "d"]
    auto_candidate = True
    fit_is_least_squares = True
    export_formats = (JSON, LUT)
    opencv_refusal = "an axis-aligned map is written as its formula"
    #: how often the outlier search asked for this model's sampler (the test reads it)
    sampler_calls = 0

    @classmethod
    def min_pairs(cls) -> int:
        return 2

    @classmethod
    def _fit(cls, pairs: PointPairs, **options: Any) -> "ToyModel":
        if options:
            raise TypeError(f"model {cls.kind!r} takes no options; got {', '.join(options)}")
        params = []
        for k in range(2):
            A = np.column_stack([pairs.uv[:, k], np.ones(len(pairs))])
            params += list(np.linalg.lstsq(A, pairs.xyz[:, k], rcond=None)[0])
        state = planar_state(pairs)
        state["solve"] = "least squares per axis"
        return cls(np.array(params), state)

    @classmethod
    def from_state(cls, params: np.ndarray, state: dict[str, Any]) -> "Model":
        check_state(cls.kind, state, {"z0": "number"})
        return super().from_state(params, state)

    @classmethod
    def minimal_sampler(cls, pairs: PointPairs) -> MinimalSampler:
        """Two pairs per sample, each axis through them."""
        cls.sampler_calls += 1
        model = cls(np.zeros(4), {"z0": 0.0})
        return MinimalSampler(model, 2, pairs.uv, pairs.xyz[:, :2], _solve_samples, pairs)

    def forward(self, params: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        params = np.asarray(params, dtype=float)
        a, c, b, d = (params[..., k, None] for k in range(4))
        out = np.empty(params.shape[:-1] + (len(uv), 3))
        out[..., 0] = a * uv[:, 0] + c
        out[..., 1] = b * uv[:, 1] + d
        out[..., 2] = float(self.state.get("z0", 0.0))
        return out

    def _inverse(self, xy: np.ndarray, z: np.ndarray, start: np.ndarray | None) -> tuple[np.ndarray, str]:
        a, c, b, d = self.params
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.column_stack([(xy[:, 0] - c) / a, (xy[:, 1] - d) / b])
        return np.where(np.isfinite(uv), uv, np.nan), "a scale of the toy map is zero"

    def flat_form(self) -> dict[str, Any]:
        return {"form": "toy", "params": named(self.names, self.params), "formula": "x = a*u + c; y = b*v + d; z = z0"}


def _solve_samples(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    du = src[:, 1] - src[:, 0]                                   # (K, 2): u and v differences
    ok = (np.abs(du) > 1e-9).all(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = (dst[:, 1] - dst[:, 0]) / du                     # (K, 2): a, b
        off = dst[:, 0] - scale * src[:, 0]                      # (K, 2): c, d
    return np.column_stack([scale[:, 0], off[:, 0], scale[:, 1], off[:, 1]]), ok
