"""Direct least-squares ellipse fit (paper §4.3 step 4; Fitzgibbon, Pilu & Fisher 1999).

Uses the numerically stable formulation of Halíř & Flusser (1998): the conic
a x² + b xy + c y² + d x + e y + f = 0 minimising the algebraic distance subject to
4ac - b² = 1, which is always an ellipse. Points are centred and scaled to unit RMS radius
first, so the fit does not depend on units or on where the slice sits in space.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from scenes.errors import InputError


class EllipseFitError(InputError):
    """The points do not determine an ellipse (too few, coincident, collinear, or not finite)."""


class Ellipse2D(NamedTuple):
    """An ellipse in the plane: unpacks as (centre, semi_axes, angle)."""

    centre: np.ndarray  #: (2,) centre, same unit as the input points.
    semi_axes: np.ndarray  #: (2,) semi-axes (major, minor), major >= minor > 0.
    angle: float  #: angle of the major axis from +x in radians, in (-pi/2, pi/2].


def conic_to_ellipse(conic: np.ndarray) -> Ellipse2D:
    """Geometric parameters of the ellipse a x² + b xy + c y² + d x + e y + f = 0 (conic (6,))."""
    conic = np.asarray(conic, dtype=np.float64)
    if conic[0] + conic[2] < 0.0:  # make the quadratic form positive definite
        conic = -conic
    a, b, c, d, e, f = conic
    q = np.array([[a, 0.5 * b], [0.5 * b, c]])
    if np.linalg.det(q) <= 0.0:
        raise EllipseFitError("conic: not an ellipse (4ac - b² <= 0)")
    centre = np.linalg.solve(2.0 * q, [-d, -e])
    f_centre = f + 0.5 * (d * centre[0] + e * centre[1])
    lam, vec = np.linalg.eigh(q)  # ascending: lam[0] belongs to the major axis
    sq = -f_centre / lam
    if not np.all(sq > 0.0):
        raise EllipseFitError("conic: imaginary ellipse (no real points)")
    semi = np.sqrt(sq)
    major = vec[:, 0]
    angle = float(np.arctan2(major[1], major[0]))
    if angle <= -0.5 * np.pi:
        angle += np.pi
    elif angle > 0.5 * np.pi:
        angle -= np.pi
    return Ellipse2D(centre, semi, angle)


def fit_ellipse_2d(points: np.ndarray) -> Ellipse2D:
    """Fit an ellipse to points (N, 2), N >= 5, spread in two dimensions.

    Returns:
        Ellipse2D(centre (2,), semi_axes (2,) major first, angle of the major axis in
        (-pi/2, pi/2]); exact (to rounding) when the points lie on an ellipse.

    Raises:
        EllipseFitError: fewer than 5 points, non-finite values, all points coincident or
        collinear (to 1e-9 of their spread), or a singular scatter matrix.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise EllipseFitError(f"points: expected an array of shape (N, 2), got {pts.shape}")
    if len(pts) < 5:
        raise EllipseFitError(f"points: an ellipse needs at least 5 points, got {len(pts)}")
    if not np.all(np.isfinite(pts)):
        raise EllipseFitError("points: contains NaN or infinite coordinates")
    mean = pts.mean(axis=0)
    centred = pts - mean
    scale = float(np.sqrt(np.mean(np.sum(centred**2, axis=1))))
    if not scale > 0.0:
        raise EllipseFitError(f"points: all {len(pts)} points coincide")
    xy = centred / scale
    sv = np.linalg.svd(xy, compute_uv=False)
    if sv[1] <= 1e-9 * sv[0]:
        raise EllipseFitError(f"points: the {len(pts)} points are collinear")
    x, y = xy[:, 0], xy[:, 1]
    d1 = np.column_stack([x * x, x * y, y * y])
    d2 = np.column_stack([x, y, np.ones_like(x)])
    s1, s2, s3 = d1.T @ d1, d1.T @ d2, d2.T @ d2
    try:
        t = -np.linalg.solve(s3, s2.T)
    except np.linalg.LinAlgError as exc:
        raise EllipseFitError("points: singular scatter matrix (degenerate configuration)") from exc
    m = s1 + s2 @ t
    # Premultiply by the inverse of the 3x3 constraint block C1 = [[0,0,2],[0,-1,0],[2,0,0]].
    m = np.vstack([0.5 * m[2], -m[1], 0.5 * m[0]])
    _, vecs = np.linalg.eig(m)
    vecs = np.real(vecs)
    cond = 4.0 * vecs[0] * vecs[2] - vecs[1] ** 2
    ok = cond > 0.0
    if not np.any(ok):
        raise EllipseFitError("points: no ellipse solution (degenerate configuration)")
    # Among the admissible eigenvectors take the one of least normalised algebraic error
    # a^T S a / (4ac - b²): the constrained minimum (normally the only admissible one).
    cands = vecs[:, ok]
    full = np.vstack([cands, t @ cands])
    design = np.column_stack([d1, d2])
    err = np.sum((design @ full) ** 2, axis=0) / cond[ok]
    conic = full[:, int(np.argmin(err))]
    ell = conic_to_ellipse(conic)
    return Ellipse2D(ell.centre * scale + mean, ell.semi_axes * scale, ell.angle)


def ellipse_points(ellipse: Ellipse2D, theta: np.ndarray) -> np.ndarray:
    """Points (T, 2) of `ellipse` at parametric angles theta (T,) radians."""
    (cx, cy), (a, b), phi = ellipse
    th = np.asarray(theta, dtype=np.float64)
    x, y = a * np.cos(th), b * np.sin(th)
    c, s = np.cos(phi), np.sin(phi)
    return np.column_stack([cx + c * x - s * y, cy + s * x + c * y])
