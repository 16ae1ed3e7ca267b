"""The package's figures, and the one place that loads matplotlib.

matplotlib is heavy (about half a second to import) and is needed only when a figure is asked
for, so no module outside this package imports it, and the modules here import it inside the
functions that draw (:func:`pyplot`, :func:`agg_figure`).  Every figure is written to PNG by
:func:`png`.

The figures (each a function of the record it draws, taking it by its attributes):

* :mod:`.verification`: a verification's residual vectors and errors, the drift history;
* :mod:`.report`: a calibration's residual vectors and its predicted-error map (``eyetohand report``);
* :mod:`.plan`: a point plan's predicted-error map (``eyetohand plan --error-map``);
* :mod:`.paper`: Fig. 4 and Fig. 5 of the paper's reproduction (``eyetohand paper``).
"""

from __future__ import annotations

import io
import math
import textwrap
from typing import Any

#: resolution of a PNG written by :func:`png` unless the figure asks for another
DPI = 110


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed), imported on first use.
    A figure made with it must go through :func:`png` (which closes it) or be closed by the caller."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    return plt


def agg_figure(**kw: Any) -> Any:
    """A ``matplotlib.figure.Figure`` with its own Agg canvas, outside pyplot's figure list (no
    global state: safe in the service's worker threads); ``kw`` as ``Figure(...)``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(**kw)
    FigureCanvasAgg(fig)
    return fig


def png(fig: Any, dpi: int = DPI) -> bytes:
    """The PNG bytes of ``fig``; a pyplot figure is closed after (one of :func:`agg_figure` has
    nothing to close)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    if getattr(fig.canvas, "manager", None) is not None:        # made by pyplot: release it
        pyplot().close(fig)
    return buf.getvalue()


def nice_number(x: float) -> float:
    """A round number (1, 2 or 5 times a power of ten) close to ``x`` (a key arrow's length)."""
    if not x > 0:
        return 1.0
    e = math.floor(math.log10(x))
    f = x / 10 ** e
    return (1 if f < 1.5 else 2 if f < 3.5 else 5 if f < 7.5 else 10) * 10 ** e


def wrap(text: str, width: int, lines: int = 3) -> str:
    """``text`` on at most ``lines`` lines of ``width`` characters (a title)."""
    return "\n".join(textwrap.wrap(text, width)[:lines])


__all__ = ["DPI", "agg_figure", "nice_number", "png", "pyplot", "wrap"]
