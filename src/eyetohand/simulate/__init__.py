"""Virtual cells and rendered target images with known ground truth.

:mod:`eyetohand.simulate.cell` holds the camera and robot cell
(:class:`Camera`, :class:`Cell`, the preset :data:`CELLS`).
"""

from .cell import CELLS, Camera, Cell, get_cell

__all__ = ["CELLS", "Camera", "Cell", "get_cell"]
