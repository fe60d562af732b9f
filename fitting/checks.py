"""Input checks shared by the fitting modules; each raises one `InputError` naming the argument
and what was expected."""

from __future__ import annotations

import numpy as np

from scenes.errors import InputError


def point_array(points: np.ndarray, name: str, rows: str = "P") -> np.ndarray:
    """`points` as a finite float64 (N, 3) array; the error names `name` and the shape as
    (`rows`, 3)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{name}: expected an array of shape ({rows}, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError(f"{name}: contains NaN or infinite coordinates")
    return pts
