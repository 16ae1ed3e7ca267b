"""The sub-pixel centre: a blurred-ellipse model fitted to the band of pixels around the edge.

``I(x, y) = (a0 + a1 dx + a2 dy) * (1 - k * erfc(D / (sqrt(2) s)) / 2)``, ``D`` the signed
distance to the ellipse (:func:`~.geometry.distance`), fitted by Levenberg-Marquardt
(``scipy.optimize.least_squares``, analytic Jacobian).  The fit also measures what an occluder
over part of the edge leaves in its residuals: a systematic residual in one of 16 sectors of the
edge band, and a three-fold deformation of the edge (the package docstring, step 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.special import erfc

from .geometry import angle_on, distance, ellipse_matrix, ellipse_params

def disc_model(p: np.ndarray, x: np.ndarray, y: np.ndarray, dx: np.ndarray, dy: np.ndarray,
                jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The blurred-ellipse model ``(a0 + a1 dx + a2 dy) * (1 - k erfc(D / (sqrt(2) s)) / 2)``,
    ``D`` the distance to the ellipse (:func:`distance`), and its Jacobian in
    ``p = (u, v, R, e1, e2, s, a0, a1, a2, k)``."""
    u, v, R, e1, e2, s, a0, a1, a2, k = p
    ex, ey = x - u, y - v
    M = ellipse_matrix(R, e1, e2)
    wx, wy = M[0, 0] * ex + M[0, 1] * ey, M[0, 1] * ex + M[1, 1] * ey
    rho2 = np.maximum(ex * wx + ey * wy, 1e-18)
    rho = np.sqrt(rho2)
    nw = np.maximum(np.hypot(wx, wy), 1e-12)
    D = (rho2 - rho) / nw
    s = max(abs(s), 0.05)
    t = D / (math.sqrt(2.0) * s)
    E = 0.5 * erfc(t)
    P = a0 + a1 * dx + a2 * dy
    g = 1.0 - k * E
    f = P * g
    if not jac:
        return f, None
    dE_dt = -np.exp(-t * t) / math.sqrt(math.pi)
    cD = -P * k * dE_dt / (math.sqrt(2.0) * s)          # d f / d D
    R2 = R * R
    # d(rho^2) and d(w) for u, v, R, e1, e2
    drho2 = (-2 * wx, -2 * wy, -2 * rho2 / R, (ex * ex - ey * ey) / R2, 2 * ex * ey / R2)
    dw = ((-M[0, 0], -M[0, 1]), (-M[0, 1], -M[1, 1]), (-2 * wx / R, -2 * wy / R), (ex / R2, -ey / R2),
          (ey / R2, ex / R2))
    J = np.empty((x.size, 10))
    for i in range(5):
        dnw = (wx * dw[i][0] + wy * dw[i][1]) / nw
        dD = (drho2[i] * (1 - 0.5 / rho) - D * dnw) / nw
        J[:, i] = cD * dD
    J[:, 5] = -P * k * dE_dt * (-t / s)
    J[:, 6] = g
    J[:, 7] = dx * g
    J[:, 8] = dy * g
    J[:, 9] = -P * E
    return f, J


@dataclass
class DiscFit:
    """The blurred-ellipse fit of :func:`fit_disc`."""

    p: np.ndarray        # (u, v, R, e1, e2, s, a0, a1, a2, k), ROI coordinates
    rms: float           # rms residual, grey levels
    n: int               # pixels fitted
    zmax: float          # worst sector's signed mean residual over its noise (from the residuals)
    dmax: float          # worst sector's |mean residual|, grey levels
    threefold: float     # amplitude of the edge's three-fold deformation, px
    threefold_z: float   # the same over its noise, times the image noise sigma


def fit_disc(roi: np.ndarray, u0: float, v0: float, M0: np.ndarray, strip: float, disc: float,
              width: float, valid: np.ndarray | None = None, s0: float = 1.0) -> DiscFit:
    """Fit the blurred-ellipse model to the band of ``roi`` within ``width`` px of the ellipse
    ``(u0, v0, M0)``.

    ``valid``: the pixels outside the ellipse that show the strip (the rest, the conveyor
    beyond a near strip edge, is not part of the model and left out).
    Coordinates are the ROI's, the parameters as in :func:`disc_model`.
    """
    h, w = roi.shape
    yy, xx = np.mgrid[0:h, 0:w]
    dist = distance(xx - u0, yy - v0, M0)
    sel = np.abs(dist) <= width
    if valid is not None:
        sel &= valid | (dist <= 0)
    x = xx[sel].astype(float)
    y = yy[sel].astype(float)
    z = roi[sel].astype(float)
    R0, e10, e20 = ellipse_params(M0)
    scale = R0 + width
    dx, dy = (x - u0) / scale, (y - v0) / scale
    k0 = 1.0 - disc / strip if strip > 0 else 0.8
    p0 = np.array([u0, v0, R0, e10, e20, s0, strip, 0.0, 0.0, k0])

    def fun(p: np.ndarray) -> np.ndarray:
        return disc_model(p, x, y, dx, dy, False)[0] - z

    def jac(p: np.ndarray) -> np.ndarray:
        return disc_model(p, x, y, dx, dy, True)[1]

    with np.errstate(all="ignore"):   # a hidden circle can send the fit far off; it is caught after
        res = least_squares(fun, p0, jac=jac, method="lm", x_scale="jac", max_nfev=80)
    p = res.x.copy()
    p[5] = abs(p[5])
    rms = float(np.sqrt(np.mean(res.fun ** 2)))
    if not (np.isfinite(p).all() and p[2] > 0 and math.hypot(p[3], p[4]) < 1):
        return DiscFit(p, rms, int(z.size), math.inf, math.inf, math.inf, math.inf)
    # signed mean residual in 16 sectors of the edge band (|D| < 2 s + 1): an occluder
    # leaves a systematic residual where it covers the edge
    M = ellipse_matrix(*p[2:5])
    ex, ey = x - p[0], y - p[1]
    band = np.abs(distance(ex, ey, M)) < 2 * p[5] + 1
    sect = ((angle_on(ex[band], ey[band], M) + np.pi) / (2 * np.pi) * 16).astype(int) % 16
    cnt = np.bincount(sect, minlength=16)
    mean = np.bincount(sect, weights=res.fun[band], minlength=16) / np.maximum(cnt, 1)
    # in units of each sector mean's noise (sigma / sqrt(n), sigma from the residuals)
    z_sect = mean * np.sqrt(np.maximum(cnt, 1)) / max(rms, 1e-6)
    # a three-fold deformation of the edge (in px, least squares: the residual on the edge
    # profile's slope times cos / sin 3t).  The image of a circle is an ellipse, point-symmetric:
    # it has none, and the model's own shape error, symmetric too, puts none there; an occluder
    # over part of the edge (a chord, a bite, a blob) does
    th = angle_on(ex, ey, M)
    tt = distance(ex, ey, M) / (math.sqrt(2.0) * max(p[5], 0.05))
    slope = (p[6] + p[7] * dx + p[8] * dy) * p[9] * np.exp(-tt * tt) / (math.sqrt(2.0 * math.pi) * max(p[5], 0.05))
    G = np.column_stack([slope * np.cos(3 * th), slope * np.sin(3 * th)])
    GG = G.T @ G
    c3 = np.linalg.solve(GG + 1e-12 * np.eye(2), G.T @ res.fun)
    return DiscFit(p, rms, int(z.size), float(np.abs(z_sect).max()), float(np.abs(mean).max()),
                float(np.hypot(*c3)), float(math.sqrt(max(c3 @ GG @ c3, 0.0))))

