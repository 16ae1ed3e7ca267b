"""What a fresh pair's error is expected to be, and the tolerance a verification is held to.

The residual of a fresh pair (mapped minus actual, robot units) has two
independent parts:

* the fresh pair's own noise (detection of its pixel, the robot's
  repeatability when it was recorded): the same process as the calibration
  pairs, so ``sigma`` per coordinate, ``sigma`` being the calibration's noise
  estimate (:func:`eyetohand.fitting.uncertainty.fit_uncertainty`, the
  ``noise_sigma`` of the file); radial mean square ``2 sigma^2``;
* the error of the fitted map at that pixel, whose radial 1-sigma size is
  the calibration's predicted error ``p`` there
  (:meth:`~eyetohand.fitting.uncertainty.FitUncertainty.predicted_error`).

So the expected rms length of a fresh residual at a pixel is
``e = sqrt(2 sigma^2 + p^2)`` and over the fresh pairs
``expected_rms = sqrt(mean(e^2))``.  Because ``sigma`` is estimated from the
calibration's residuals, it also carries the model's misfit (bias) on the
calibration pairs, on average.  A residual-corrected model (a smoother) has no
parameter covariance to propagate: its expected error on new points (held-out
pairs, their noise included) is what every fresh pair should show.

Verdict
-------
The verification **passes** when the rms error over the fresh pairs is at
most the tolerance.  The default tolerance is :data:`DEFAULT_FACTOR` (2) times
``expected_rms``, and never below :data:`FLOOR_FRACTION` (1e-6) of the x-y
span of the calibration's robot points (a numerical floor, for calibrations
from noise-free data).  Under the noise model above ``rms^2 / expected_rms^2``
is about ``chi^2_{2n} / 2n``, so a calibration that still holds fails the
default tolerance with probability below 2 % for one fresh pair and below
1e-4 for four or more; a change is caught when it adds about ``sqrt(3) =
1.7`` times ``expected_rms`` to the error.  The max error is reported beside
it; it is not part of the verdict (one bad detection would decide it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...calibration.record import Calibration
from ...core.errors import InputError
from ...core.formatting import ESTIMATE, length
from ...fitting.uncertainty import fit_uncertainty, jacobian

#: default tolerance = DEFAULT_FACTOR x the expected rms error of the fresh pairs
DEFAULT_FACTOR = 2.0
#: the default tolerance is at least FLOOR_FRACTION of the x-y span of the calibration's robot points
FLOOR_FRACTION = 1e-6


def span(cal: Calibration) -> float:
    """The x-y span of the calibration's robot points (the larger side of their bounding box)."""
    xy = cal.pairs.xyz[:, :2]
    return float(np.ptp(xy, axis=0).max()) if len(xy) else 1.0


def working_height(cal: Calibration) -> tuple[float, float]:
    """The working height ``z0`` of a one-height calibration and how far from it a pair may be
    (the conventions' rule for "one height": a robot reports z with repeatability noise)."""
    z0 = float(cal.model.state.get("z0", 0.0))
    return z0, max(float(cal.model.state.get("z_tol", 0.0)), 1e-3 * span(cal))


@dataclass
class Expectation:
    """What a calibration predicts for N fresh pairs (the module docstring).

    Attributes
    ----------
    sigma : float or None
        The calibration's noise per coordinate (None: no estimate, or a smoother).
    dof : int or None
        Its degrees of freedom (None with ``sigma``).
    predicted : (N,) ndarray
        The predicted 1-sigma error of the map at each pixel (NaN without a noise estimate).
    expected : (N,) ndarray
        The expected error of each pair.
    expected_rms : float or None
        ``sqrt(mean(expected^2))``; a smoother's expected error on new points.
    map_cov : (G, C) or None
        The (2N, D) Jacobian of the mapped points and the parameters' covariance (the diagnosis'
        weights); None without a noise estimate.
    """

    sigma: float | None
    dof: int | None
    predicted: np.ndarray
    expected: np.ndarray
    expected_rms: float | None
    map_cov: tuple[np.ndarray, np.ndarray] | None


def expectation(cal: Calibration, uv: np.ndarray, z: np.ndarray | None, zz: np.ndarray) -> Expectation:
    """What ``cal`` predicts at the fresh pixels ``uv`` (N, 2) mapped at ``z`` (None: the working
    height), ``zz`` (N,) their heights."""
    nan = np.full(len(uv), np.nan)
    if cal.model.smoother:
        rms = cal.expected_error().rms
        return Expectation(None, None, nan, np.full(len(uv), np.nan if rms is None else rms), rms, None)
    unc = fit_uncertainty(cal.fitted_pairs(), cal.model)
    if not (bool(np.isfinite(unc.sigma)) and unc.dof > 0):
        return Expectation(None, None, nan, nan.copy(), None, None)
    sigma = float(unc.sigma)
    pred = unc.predicted_error(uv, z)
    expected = np.sqrt(2 * sigma ** 2 + pred ** 2)
    G = jacobian(unc.model, uv, zz, unc.steps)[:, unc.components, :].reshape(2 * len(uv), -1)
    return Expectation(sigma, int(unc.dof), pred, expected, float(np.sqrt(np.mean(expected ** 2))), (G, unc.cov))


def default_tolerance(cal: Calibration, exp: Expectation, n: int) -> tuple[float, str, list[str]]:
    """The default tolerance for ``n`` fresh pairs (module docstring), where it came from in
    words, and a warning when there are too few pairs to hold a calibration to it.  InputError
    when the calibration expects nothing (no noise estimate, no held-out error)."""
    if exp.expected_rms is None:
        if cal.model.smoother:
            raise InputError("the calibration (a residual-corrected model) holds no held-out error estimate, so "
                             "there is no default tolerance; give one")
        raise InputError(f"the calibration has no noise estimate ({len(cal.fitted_pairs())} pairs for a "
                         f"{cal.model.n_params}-parameter {cal.model.kind} model leave no degrees of freedom), "
                         "so there is no default tolerance; give one")
    floor = FLOOR_FRACTION * span(cal)
    tolerance = max(DEFAULT_FACTOR * exp.expected_rms, floor)
    rule = (f"default: {DEFAULT_FACTOR:g} x the expected rms {length(exp.expected_rms, cal.units, ESTIMATE)}"
            if tolerance > floor else f"default: the floor {FLOOR_FRACTION:g} of the calibrated span")
    warnings = []
    if n < 4:
        from scipy import stats
        p_false = float(stats.chi2.sf(2 * n * DEFAULT_FACTOR ** 2, 2 * n))
        warnings.append(f"only {n} fresh pair{'s' if n > 1 else ''}: a calibration that still holds fails the "
                        f"default tolerance with probability {p_false:.1g}, and the pattern cannot be told apart; "
                        "use 4 or more pairs spread over the area")
    return tolerance, rule, warnings


__all__ = ["DEFAULT_FACTOR", "FLOOR_FRACTION", "Expectation", "default_tolerance", "expectation", "span",
           "working_height"]
