"""Find the calibration target in a camera image: the solid circle on the strip.

The paper's target (section V) is a long bright metal strip carrying one
solid dark circle; each image of it gives one pixel ``(u, v)``, the circle's
centre.  :func:`detect_target` returns that centre with sub-pixel accuracy,
or says why there is no usable target instead of guessing.

Pipeline (all image filtering is OpenCV's):

1. **Shrink** by an integer factor (``cv2.resize``, area averaging) so that
   the smallest circle keeps a radius of >= 2.5 px (factor 2 by default).
2. **The strip**: the conveyor's log grey level is fitted by a quadratic
   surface in ``u, v`` (a smooth light fall-off: gradient, vignetting),
   started from the darker half of a first fit's residuals and trimmed of the
   bright minority; pixels brighter than ``strip_ratio`` times that level,
   opened by 3x3 and grown back 8 px inside the thresholded pixels (so a
   one-pixel margin of strip beside a small circle stays), in components
   larger than a dozen smallest circles, are strip.  No strip that stands out (the surface the circle sits on
   fills the view): the whole image is searched, and anything but one whole
   circle is "no target".  The strip's outline is filled
   (``cv2.findContours``/``cv2.drawContours``), with gaps of up to two circle
   diameters along the image border closed first, so a circle inside the
   strip or in a notch of it at the border lies inside the filled outline.
3. **Candidates**: a morphological black-hat (``cv2.morphologyEx``, a square
   larger than the largest circle) turns every dark spot smaller than the
   square into a bright one, whatever the lighting around it; its pixels
   above a threshold (``min_contrast / 2`` above the black-hat's median on
   the strip, and at least 2.5 noise sigmas), inside the filled strip outline and opened by
   3x3 (to cut bridges along the strip's blurred edge), are labelled
   (``cv2.connectedComponentsWithStats``); a spot touching the image border is
   cut down to its pixels of at least half its peak (vignetting in a corner
   and conveyor closed into the outline there lift the black-hat too).  A
   spot counts if its size fits,
   its peak contrast is at least ``min_contrast`` and the ring around it is
   mostly strip (a ring of the spot's own shape, from its second moments: a
   circle seen at an angle is an ellipse).  A spot touching the image border
   must have an edge on a circle (algebraic least-squares fit), or on an
   ellipse whose part in the image is the spot, that runs over the border:
   "circle cut by the image border"; one that is not is examined as a whole
   circle touching the border with its blurred edge, and failing that, a
   circle-sized one is "circle partly hidden".
4. **Shape** at full resolution in a small window: the spot is thresholded
   half-way between its own level and the strip's (after a Gaussian of
   1.5 px, and a one-pixel opening).  The circle may be seen at an angle, so
   every test is about an ellipse (a circle is one): its contour's
   circularity ``4 pi A / P^2`` over that of the ellipse of the same
   second-moment axis ratio, and its convexity (area over hull area), have
   the limits of :data:`SHAPE_LIMITS`; an ellipse is fitted to the contour
   robustly (:func:`.geometry.robust_ellipse`: ``cv2.fitEllipseDirect``,
   refitted on the points near it), and the contour must follow it all round
   (:func:`.examine._arc_coverage`: an occluder's chord, bite or blob is left out of
   the fit and lies off it); sixteen sectors of the ring just outside the
   ellipse must all be strip-bright.  Failing any of these: "circle partly
   hidden".  The tests look at the circle and at
   the strip around it only where there is strip: the spot's mask is taken
   inside the strip's filled outline, and the ring's sectors, the strip level
   and the fit below use only pixels inside the outline and clear of its
   blurred edge (a circle near the strip's end or a long edge has conveyor in
   its window, which says nothing about the circle); a window that leaves the
   image is cut to it.
5. **Sub-pixel centre**: a least-squares fit (``scipy.optimize.least_squares``,
   Levenberg-Marquardt, analytic Jacobian) of a blurred-ellipse model to the
   pixels of a band around the edge::

       I(x, y) = (a0 + a1 dx + a2 dy) * (1 - k * erfc(D / (sqrt(2) s)) / 2)

   with ``D`` the signed distance to the ellipse ``q^T M q = 1`` about the
   centre ``(u, v)`` (to first order, :func:`.geometry.distance`; exactly ``r - R``
   for a circle), ``M = [[1 + e1, e2], [e2, 1 - e1]] / R^2``.  The plane
   ``a0 + a1 dx + a2 dy`` is the locally lit strip, so a lighting gradient or
   vignetting (multiplicative) shifts neither the edge nor the centre; ``s``
   absorbs the optical blur and the pixel area.  The model is point-symmetric
   about its centre, as the image of a circle is (an ellipse, also under
   perspective), so its remaining shape error (an erf edge is not exactly a
   blurred ellipse's edge) biases the axes a little but not the centre.  A fit
   whose residuals are much larger than the image noise means a disturbed
   edge: "circle partly hidden"; so does a systematic residual on one side:
   the signed mean residual in 16 sectors of the edge band, over 5 times its
   own noise and over 5 % of the contrast, is what an occluder over part of
   the edge leaves; and so does a three-fold deformation of the edge (the
   residual's component along the edge slope times ``cos 3t``, ``sin 3t``)
   over :data:`THREEFOLD` of the radius and 5 times its noise, which no
   ellipse has and every occluder of a quarter or more leaves (a D-shaped
   half disc passes for an ellipse of axis ratio 0.54 otherwise).  And the
   whole contour must be seen: the outline of the thresholded spot lies
   within ``max(1, 0.06 R)`` px of the fitted ellipse in every one of up to
   48 arcs.  A whole ellipse flatter than ``min_axis_ratio`` (0.5, 60 degrees
   of tilt) is "no circle on the strip".

The centre reported is the centre of the image ellipse.  Under perspective
that is not the image of the circle's centre: ``docs/detection.md`` gives
the difference (about ``r^2 sin t cos t / f`` px for a circle of image radius
``r`` on a plane tilted by ``t``, seen by a camera of focal length ``f`` px).

Reasons for no target (``Detection.status``): "unreadable image" (from
:func:`detect_file`), "no target" (no strip), then, in this order, "two
candidate circles" (two whole circles, or a whole one and another
circle-sized spot on the strip), "circle cut by the image border",
"circle partly hidden" (a spot on the strip failing the shape or fit tests,
or something dark biting at least ``max(10, 2 min_radius)`` px into the
strip's outline), "no circle on the strip".

Coordinates follow ``docs/conventions.md``: ``(0, 0)`` is the centre of the
top-left pixel, ``u`` right, ``v`` down.

The modules, in the order of the pipeline:

* :mod:`.image_io`: reading files (the header's size checked before decoding, the PNG, JPEG and
  BMP sniffing), any array to grey levels, the image's noise;
* :mod:`.strip`: step 2, the strip and its filled outline;
* :mod:`.candidates`: step 3, the black-hat spots on the strip, and the test of a spot at the
  image border for a circle cut by it;
* :mod:`.geometry`: the ellipse the tests are about, its robust fit to an outline, the shape
  measures of a spot;
* :mod:`.examine`: steps 4 and 5's tests of one candidate (shape, the ring around it, the arc
  coverage of its contour, the fit's residuals), each a function named by what it decides;
* :mod:`.subpixel`: step 5's blurred-ellipse model and its fit;
* :mod:`.target`: :func:`detect_target` and :func:`detect_file`, and the decision from what the
  candidates were found to be;
* :mod:`.record`: the statuses and the :class:`Detection` record; :mod:`.overlay`: the detection
  drawn on its image.

This package's names below are its public interface.
"""

from __future__ import annotations

from .image_io import IMAGE_EXTENSIONS, MAX_IMAGE_BYTES, MAX_PIXELS, ImageTooLarge, image_size, read_image, to_gray
from .geometry import ellipse_shape
from .overlay import draw_detection, label_box, label_origin
from .record import (CUT, HIDDEN, NO_CIRCLE, NO_TARGET, OK, POLARITIES, STATUSES, TWO, UNREADABLE, Detection,
                     Limits)
from .strip import RECONSTRUCT_STEPS
from .examine import ARC_BINS, SHAPE_LIMITS, THREEFOLD, THREEFOLD_Z
from .target import WHOLE_VIEW_CONTRAST, detect_file, detect_target

__all__ = ["ARC_BINS", "CUT", "Detection", "HIDDEN", "IMAGE_EXTENSIONS", "ImageTooLarge", "Limits", "MAX_IMAGE_BYTES",
           "MAX_PIXELS", "NO_CIRCLE", "NO_TARGET", "OK", "POLARITIES", "RECONSTRUCT_STEPS", "SHAPE_LIMITS",
           "STATUSES", "THREEFOLD", "THREEFOLD_Z", "TWO", "UNREADABLE", "WHOLE_VIEW_CONTRAST", "detect_file",
           "detect_target", "draw_detection", "ellipse_shape", "image_size", "label_box", "label_origin",
           "read_image", "to_gray"]
