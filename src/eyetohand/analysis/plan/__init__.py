"""Point planning: where to move the robot for a calibration, and how accurate that plan will be.

:func:`plan` takes the corners of the work area in robot coordinates (three or
four jog positions) and the model wanted, and returns the positions to visit
(:class:`Plan`): a grid over the area inset by a margin, extra positions on
its edges for models with lens distortion, optional rotation poses, and the
predicted error of the plan from the simulator (:class:`Prediction`).
:func:`evaluate` predicts the error of any set of positions in the same way,
so that a hand-made plan can be compared with the planned one before the
robot moves.

The area
--------
* Four corners: a quadrilateral, corners in order around it (either
  direction); it must be convex.
* Three corners: consecutive corners of a parallelogram (the second is the
  corner between the other two); the fourth is ``c0 + c2 - c1``.

The grid is bilinear over the area, ``X(s, t) = (1-s)(1-t) c0 + s(1-t) c1 +
s t c2 + (1-s) t c3``, with ``s`` along the side c0-c1 and ``t`` along c0-c3,
inset on every side by ``margin`` (robot units, measured along the sides:
exact for a parallelogram).

Density
-------
The default grid has at least 1.5 positions per parameter of the model
(``2N >= 3D``: of the ``2N`` equations, ``2D`` are spare), at least 3 along
each side, with nearly equal spacing along the two sides.  Models with lens
distortion (the classes with distortion coefficients, ``n_dist > 0``) get an
extra position midway between neighbouring positions on the outer ring: the
distortion grows with the distance from the image centre, so the edges carry
most of what tells the coefficients apart (measured: see
``docs/plan-and-export.md``).  ``model="auto"`` plans as for ``lens``, which
determines every candidate of the automatic choice.

Predicted error (what it covers)
--------------------------------
The plan is run through a virtual cell (:class:`eyetohand.simulate.Cell`):
unless one is given, a nominal camera straight above the area centre whose
image (``image_size``, default 1280 x 1024) the area fills to ``fill`` (0.9),
with focal length 1.2 image widths, radial distortion ``k1 = -0.1`` for lens
models and none otherwise, detection noise ``pixel_noise`` (0.1 px) and robot
repeatability ``robot_noise`` (0.01 mm) per coordinate.  The robot is
commanded to each position, stops with repeatability noise, the camera sees
it with detection noise (as in :meth:`Cell.calibration_pairs`), and the model
is fitted by the package's fit pipeline (:func:`eyetohand.fitting.pipeline.fit_model`,
least squares).  Two numbers come out:

* the **predicted 1-sigma error** over the whole area
  (:func:`eyetohand.fitting.uncertainty.fit_uncertainty`, its covariance scaled to the
  cell's known noise level instead of the one estimated from one draw of
  residuals, so that it depends on the positions and not on the draw): rms and
  max over a 25 x 25 grid of the area, margin included;
* the **simulated check error**: the fitted calibration against the cell's
  exact mapping on the same grid, rms over ``trials`` noise draws (model bias
  included, which the nominal cell makes zero for every model that represents
  a pinhole camera with its lens), and the largest error over the grid,
  averaged over the draws.

Both scale with the noise levels; the ratio between two plans in the same cell
does not, which is what the numbers are for: to compare plans.  They do not
know the real camera's tilt, lens or resolution (give ``cell`` to use a known
one), nor the robot's accuracy away from the calibration positions.

Rotation poses
--------------
``rotation_poses = K`` adds K poses at the area centre with the tool turned
about its z axis by ``rz`` evenly spread over ``rotation_arc`` degrees (centred
on the jog orientation, ``rz = 0`` for every other position).  A target that
is not on the tool axis moves on a circle about the tool point as the tool
turns; the circle's centre is the tool point's position and its radius the
target's offset.  The poses are not calibration pairs and take no part in the
predicted error.

The modules: :mod:`.area` (the corners and the bilinear area), :mod:`.prediction` (the virtual
cell, :func:`evaluate`, :class:`Prediction`), :mod:`.layout` (:func:`plan`, :class:`Plan`,
:func:`read_positions`).  This package's names below are its public interface.
"""

from __future__ import annotations

from .area import area_corners, bilinear, check_corners, parse_corners, side_lengths
from .layout import (MARGIN_FRACTION, POSITIONS_PER_PARAMETER, Plan, decimals, default_grid, insert_cheapest, plan,
                     read_positions, serpentine)
from .prediction import (AUTO_PLANS_FOR, FILL, FOCAL_PER_WIDTH, IMAGE_SIZE, MAP_NODES, MAX_TRIALS, NOMINAL_K1,
                         PIXEL_NOISE, ROBOT_NOISE_MM, Prediction, evaluate, has_lens, nominal_cell,
                         simulate_pairs)

__all__ = ["AUTO_PLANS_FOR", "FILL", "FOCAL_PER_WIDTH", "IMAGE_SIZE", "MAP_NODES", "MARGIN_FRACTION", "MAX_TRIALS",
           "NOMINAL_K1", "PIXEL_NOISE", "POSITIONS_PER_PARAMETER", "ROBOT_NOISE_MM", "Plan", "Prediction",
           "area_corners", "bilinear", "check_corners", "decimals", "default_grid", "evaluate", "has_lens",
           "insert_cheapest", "nominal_cell", "parse_corners", "plan", "read_positions",
           "serpentine", "side_lengths", "simulate_pairs"]
