"""Rendered images of the paper's calibration target, with known truth.

The target (paper, section V) is a long bright metal strip carrying one solid
dark circle.  :func:`render_target` draws it at a given pose on a plain or
textured conveyor, then applies what a real cell does to an image: uneven
lighting (a linear gradient and vignetting), optical blur and sensor noise.
It returns the image and a ``truth`` dict with the exact centre.

Pixel convention (``docs/conventions.md``): ``(0, 0)`` is the centre of the
top-left pixel, ``u`` right, ``v`` down; pixel ``[row, col]`` spans
``u = col - 0.5 .. col + 0.5``.

Why the centre is exact
-----------------------
The disc is anti-aliased by supersampling every pixel with an ``n x n`` grid
of sub-samples placed symmetrically about the pixel centre.  The rendered
value of a pixel is then a sample, at the pixel centre, of the disc convolved
with a point-symmetric comb; lighting is applied before the blur (as optics
do) and the Gaussian blur is symmetric too, so the noise-free image of the
disc is a sampling of a function that is point-symmetric about exactly the
given ``(u, v)``.  No rounding or half-pixel shift enters.

The same holds for a circle seen at an angle: its image is an ellipse
(:func:`target_ellipse`), in a distant view centred on ``center``, under
perspective (``focal``) centred at the conic's centre, which is not the image
of the circle's centre (``truth`` gives both).  Sub-samples are tested against
the image conic, which is point-symmetric about its centre.

The strip and the occluder use a one-pixel linear ramp of the signed
distance (exact area coverage for axis-aligned edges, within a few percent
otherwise); their edges carry no truth.

The modules: :mod:`.scene` (the :class:`Scene` and its checks), :mod:`.geometry` (the circle's
image, supersampled coverage, occluded areas), :mod:`.draw` (:func:`render_target` and the truth),
:mod:`.scenes` (the random sets of the tests and benchmarks, :func:`hide_circle`).  This package's
names below are its public interface.
"""

from __future__ import annotations

from .draw import render_target
from .geometry import (covered_area, covered_fraction, disc_coverage, ellipse_axes, ellipse_coverage, image_ellipse,
                       plane_to_image, segment_fraction, support, target_ellipse)
from .scene import BACKGROUNDS, OCCLUDERS, Scene
from .scenes import CONDITIONS, hide_circle, negative_scene, random_scene, strip_end_scene

__all__ = ["BACKGROUNDS", "CONDITIONS", "OCCLUDERS", "Scene", "covered_area", "covered_fraction", "disc_coverage",
           "ellipse_axes", "ellipse_coverage", "hide_circle", "image_ellipse", "negative_scene", "plane_to_image",
           "random_scene", "render_target", "segment_fraction", "strip_end_scene", "support", "target_ellipse"]
