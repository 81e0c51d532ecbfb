"""Compiled kernel of :mod:`tracker.measure.detectors`: the hand's search mask in work pixels.

``detectors._search_mask`` keeps the work pixels inside the search disc and on the hand side of
the wrist line. As numpy that is a dozen whole-array operations on a crop of up to 96 x 96, whose
per-call overheads cost far more than the arithmetic; here it is one loop, with the same
floating-point operations in the same order per pixel (the result is the same bit for bit:
``tests/test_detectors.py`` compares it with the numpy expressions).
Pure: numba only. Pixels: image pixels of the crop's work grid (``detectors._Work``).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def search_keep(hh, ww, x0, y0, fx, fy, cx, cy, r2, cut, ux, uy, wx, wy, lim):
    """(hh, ww) bool: work pixel (i, j), at image (x0 + (j + .5) / fx - .5, y0 + (i + .5) / fy - .5),
    lies within the disc (centre (cx, cy), squared radius r2) and, with ``cut``, on the hand side
    of the wrist line: (x - wx) * ux + (y - wy) * uy >= lim."""
    keep = np.empty((hh, ww), dtype=np.bool_)
    for i in range(hh):
        y = y0 + (i + 0.5) / fy - 0.5
        dy = y - cy
        dy2 = dy * dy
        ly = (y - wy) * uy
        for j in range(ww):
            x = x0 + (j + 0.5) / fx - 0.5
            dx = x - cx
            k = dx * dx + dy2 <= r2
            if k and cut:
                k = (x - wx) * ux + ly >= lim
            keep[i, j] = k
    return keep
