"""Where fibres cross an image slice: the points a 2D pane shows of each fibre."""

from __future__ import annotations

import numpy as np

from workbench.errors import InputError
from workbench.types import FloatArray, IntArray


def plane_crossings(segments: np.ndarray, axis: int, position: float) -> tuple[FloatArray, IntArray]:
    """Crossings of line segments with the plane ``x[axis] = position``.

    segments (k, 2, 3) mm (each fibre polyline cut into its segments); axis 0, 1 or 2 (the slice normal
    along world x, y or z); position mm. Returns the crossing points (m, 3) mm and the index (m,) of the
    segment each lies on. A segment lying in the plane gives its midpoint; a crossing at the point two
    consecutive segments share is counted once, on the segment that starts there.
    """
    seg = np.asarray(segments, dtype=np.float64)
    if seg.ndim != 3 or seg.shape[1:] != (2, 3):
        raise InputError(f"segments must be (k, 2, 3), got shape {seg.shape}", "segments")
    if axis not in (0, 1, 2):
        raise InputError(f"axis must be 0, 1 or 2, got {axis!r}", "axis")
    a = seg[:, 0, axis] - position
    b = seg[:, 1, axis] - position
    flat = (a == 0) & (b == 0)
    # a crossing at the segment's start counts; one at its end belongs to the next segment
    cross = ((a <= 0) & (b > 0)) | ((a >= 0) & (b < 0))
    cross &= ~flat
    idx = np.nonzero(cross | flat)[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(flat[idx], 0.5, a[idx] / (a[idx] - b[idx]))
    pts = seg[idx, 0] + t[:, None] * (seg[idx, 1] - seg[idx, 0])
    pts[:, axis] = np.where(flat[idx], pts[:, axis], position)
    return pts, idx.astype(np.int64)
