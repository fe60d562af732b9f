"""Bezier curves through muscle action lines (paper §4.3, step 1), arc length and slice frames.

A curve of degree D is given by its control points `ctrl` (D+1, 3) in metres and is evaluated at
parameters t in [0, 1]. `fit_bezier` fits one to the ordered action-line points (origin, via
points, insertion); `arclength_params` finds the parameters at given fractions of arc length, so
slices sit at fixed fractions of the muscle's length whatever the parametrisation; `slice_frames`
gives rotation-minimising (parallel-transport) frames, which never flip or twist the way Frenet
frames do at inflections or on straight pieces.
"""

from __future__ import annotations

from math import comb

import numpy as np

from fitting.checks import point_array
from scenes.errors import InputError

#: Default maximum degree of a fitted action-line curve: up to 5 points are interpolated, longer
#: lines (MyoFullBody has up to 12 sites) are approximated by a smooth quartic.
MAX_DEFAULT_DEGREE = 4

# 8-point Gauss-Legendre rule on [-1, 1] for the arc-length integrals.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


def bernstein_matrix(degree: int, t: np.ndarray) -> np.ndarray:
    """Bernstein basis B[i, k] = C(D, k) t_i^k (1 - t_i)^(D - k) for t (T,): shape (T, D+1)."""
    t = np.asarray(t, dtype=np.float64).reshape(-1, 1)
    k = np.arange(degree + 1)
    binom = np.array([comb(degree, int(j)) for j in k], dtype=np.float64)
    return binom * t**k * (1.0 - t) ** (degree - k)


def bezier_eval(ctrl: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points of the curve with control points `ctrl` (D+1, 3) at parameters t (T,): (T, 3)."""
    ctrl = np.asarray(ctrl, dtype=np.float64)
    return bernstein_matrix(len(ctrl) - 1, t) @ ctrl


def bezier_derivative(ctrl: np.ndarray) -> np.ndarray:
    """Control points (D, 3) of the derivative curve dC/dt (a zero curve for D = 0)."""
    ctrl = np.asarray(ctrl, dtype=np.float64)
    degree = len(ctrl) - 1
    if degree == 0:
        return np.zeros_like(ctrl)
    return degree * np.diff(ctrl, axis=0)


def bezier_tangent(ctrl: np.ndarray, t: np.ndarray, normalize: bool = False) -> np.ndarray:
    """Derivative dC/dt (T, 3) in metres per unit parameter at t (T,); unit vectors if
    `normalize` (a zero derivative, e.g. at a repeated end control point, is replaced by the
    direction of the nearby chord)."""
    d = bezier_eval(bezier_derivative(ctrl), t)
    if not normalize:
        return d
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    norm = np.linalg.norm(d, axis=1)
    scale = max(float(np.linalg.norm(np.ptp(np.asarray(ctrl, float), axis=0))), 1e-300)
    bad = norm <= 1e-12 * scale
    if np.any(bad):
        h = 1e-6
        tb = t[bad]
        d[bad] = bezier_eval(ctrl, np.minimum(tb + h, 1.0)) - bezier_eval(
            ctrl, np.maximum(tb - h, 0.0)
        )
        norm = np.linalg.norm(d, axis=1)
    return d / norm[:, None]


def chord_length_params(points: np.ndarray) -> np.ndarray:
    """Chord-length parameters (P,) in [0, 1] of ordered points (P, 3): t_0 = 0, t_{P-1} = 1."""
    pts = point_array(points, "points")
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    total = seg.sum()
    if not total > 0.0:
        raise InputError("points: all points coincide; an action line needs a length > 0")
    return np.concatenate([[0.0], np.cumsum(seg) / total])


def _solve_ctrl(pts: np.ndarray, t: np.ndarray, degree: int) -> np.ndarray:
    """Least squares for the interior control points with both end control points fixed."""
    ctrl = np.empty((degree + 1, 3))
    ctrl[0], ctrl[-1] = pts[0], pts[-1]
    if degree == 1:
        return ctrl
    basis = bernstein_matrix(degree, t)
    rhs = pts - np.outer(basis[:, 0], pts[0]) - np.outer(basis[:, -1], pts[-1])
    a = basis[:, 1:-1]
    if np.linalg.matrix_rank(a) < degree - 1:
        raise InputError(
            f"points: the {len(pts)} points do not determine a degree-{degree} curve "
            "(repeated points?); lower the degree"
        )
    ctrl[1:-1] = np.linalg.lstsq(a, rhs, rcond=None)[0]
    return ctrl


def _refine_jointly(
    pts: np.ndarray, t: np.ndarray, ctrl: np.ndarray, max_iter: int = 60
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the interior control points and the interior points' parameters
    together, from the linear chord-length fit: the geometric least-squares fit, which recovers
    a degree-D curve exactly from enough of its samples. The problem is tiny (at most a few
    dozen unknowns), so a dense normal-equation step is solved directly."""
    n, degree = len(pts), len(ctrl) - 1
    n_c = 3 * (degree - 1)
    inner = np.arange(1, n - 1)
    ctrl, t = ctrl.copy(), t.copy()

    def residual(c, tt):
        return (bezier_eval(c, tt) - pts).ravel()

    r = residual(ctrl, t)
    cost = r @ r
    floor = (1e-15 * float(np.linalg.norm(np.ptp(pts, axis=0)))) ** 2 * n
    lam = 1e-3
    for _ in range(max_iter):
        if cost <= floor:
            break
        jac = np.zeros((n, 3, n_c + n - 2))
        basis = bernstein_matrix(degree, t)[:, 1:-1]
        for axis in range(3):
            jac[:, axis, axis:n_c:3] = basis
        jac[inner, :, n_c + inner - 1] = bezier_eval(bezier_derivative(ctrl), t[inner])
        jac = jac.reshape(3 * n, -1)
        jtj, jtr = jac.T @ jac, jac.T @ r
        diag = np.maximum(np.diag(jtj), 1e-300)
        improved = False
        while lam < 1e12:
            step = np.linalg.solve(jtj + lam * np.diag(diag), -jtr)
            c_new = ctrl.copy()
            c_new[1:-1] += step[:n_c].reshape(-1, 3)
            t_new = t.copy()
            t_new[inner] = np.clip(t[inner] + step[n_c:], 0.0, 1.0)
            r_new = residual(c_new, t_new)
            cost_new = r_new @ r_new
            if cost_new < cost:
                improved = True
                small = cost - cost_new <= 1e-14 * cost
                ctrl, t, r, cost = c_new, t_new, r_new, cost_new
                lam = max(lam / 3.0, 1e-12)
                break
            lam *= 4.0
        if not improved or small:
            break
    return ctrl, t


def fit_bezier(
    points: np.ndarray,
    degree: int | None = None,
    params: np.ndarray | None = None,
    refine: bool = True,
) -> np.ndarray:
    """Least-squares Bezier fit to ordered action-line points.

    Args:
        points: (P, 3) ordered points in metres, origin first, insertion last (P >= 2).
        degree: curve degree D, 1 <= D <= P - 1; default min(P - 1, 4), so up to 5 points are
            interpolated and longer lines are approximated.
        params: (P,) curve parameters of the points (increasing, 0 first, 1 last); default
            chord-length parameters.
        refine: when `params` is not given and the fit is not an interpolation, start from the
            linear chord-length fit (the paper's "set of linear equations") and then minimise
            the geometric error over the interior control points and the points' parameters
            together (Levenberg-Marquardt). That recovers a degree-D curve exactly from its
            samples when they determine it: P - 2 >= 3 (D - 1) / 2, e.g. 7 points for D = 4,
            and a true degree of D (a curve of lower degree is found as a curve, but its
            parametrisation is then not unique).

    Returns:
        (D+1, 3) control points. The curve starts exactly at points[0] and ends exactly at
        points[-1]; the interior control points solve the linear least-squares problem.
    """
    pts = point_array(points, "points")
    n = len(pts)
    if n < 2:
        raise InputError(f"points: an action line needs at least 2 points, got {n}")
    if degree is None:
        degree = min(n - 1, MAX_DEFAULT_DEGREE)
    if not 1 <= degree <= n - 1:
        raise InputError(f"degree: expected 1 <= degree <= {n - 1} for {n} points, got {degree}")
    if params is None:
        t = chord_length_params(pts)
        joint = refine and degree < n - 1
    else:
        t = np.asarray(params, dtype=np.float64).reshape(-1)
        if t.shape != (n,) or not np.all(np.isfinite(t)):
            raise InputError(f"params: expected {n} finite parameters, got shape {t.shape}")
        if t[0] != 0.0 or t[-1] != 1.0 or np.any(np.diff(t) < 0.0):
            raise InputError("params: expected non-decreasing parameters from 0 to 1")
        joint = False
    ctrl = _solve_ctrl(pts, t, degree)
    if joint:
        ctrl, _ = _refine_jointly(pts, t, ctrl)
    return ctrl


def _gl_length(ctrl_d: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Gauss-Legendre arc length of the curve whose derivative has control points `ctrl_d`,
    from a (K,) to b (K,)."""
    half = 0.5 * (b - a)
    x = (a + half)[:, None] + half[:, None] * _GL_X[None, :]
    speed = np.linalg.norm(bezier_eval(ctrl_d, x.ravel()), axis=1).reshape(x.shape)
    return half * (speed @ _GL_W)


def _length_table(ctrl: np.ndarray, n_intervals: int) -> tuple[np.ndarray, np.ndarray]:
    edges = np.linspace(0.0, 1.0, n_intervals + 1)
    pieces = _gl_length(bezier_derivative(ctrl), edges[:-1], edges[1:])
    return edges, np.concatenate([[0.0], np.cumsum(pieces)])


def bezier_length(ctrl: np.ndarray, n_intervals: int = 64) -> float:
    """Arc length of the curve in metres (composite 8-point Gauss-Legendre, ~1e-12 relative)."""
    return float(_length_table(np.asarray(ctrl, dtype=np.float64), n_intervals)[1][-1])


def arclength_params(
    ctrl: np.ndarray, fractions: np.ndarray, n_intervals: int = 64, newton_steps: int = 4
) -> np.ndarray:
    """Parameters t (F,) at which the arc length from t = 0 is `fractions` (F,) of the total.

    A cumulative length table (composite Gauss-Legendre) gives a bracket and a first guess,
    Newton steps on s(t) - s* finish; accurate to ~1e-12 of the length.
    """
    ctrl = np.asarray(ctrl, dtype=np.float64)
    f = np.asarray(fractions, dtype=np.float64).reshape(-1)
    if not np.all((f >= 0.0) & (f <= 1.0)):
        raise InputError(f"fractions: expected values in [0, 1], got {f}")
    edges, cum = _length_table(ctrl, n_intervals)
    total = cum[-1]
    if not total > 0.0:
        raise InputError("ctrl: the curve has zero length")
    target = f * total
    k = np.clip(np.searchsorted(cum, target, side="right") - 1, 0, n_intervals - 1)
    lo, hi = edges[k], edges[k + 1]
    w = (target - cum[k]) / np.maximum(cum[k + 1] - cum[k], 1e-300)
    t = lo + w * (hi - lo)
    d1 = bezier_derivative(ctrl)
    for _ in range(newton_steps):
        s = cum[k] + _gl_length(d1, lo, t)
        speed = np.linalg.norm(bezier_eval(d1, t), axis=1)
        t = np.clip(t - (s - target) / np.maximum(speed, 1e-300), lo, hi)
    return t


def _normalize_rows(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def default_reference(tangent: np.ndarray) -> np.ndarray:
    """The world axis least aligned with a unit `tangent` (3,): the default start of u."""
    ref = np.zeros(3)
    ref[int(np.argmin(np.abs(tangent)))] = 1.0
    return ref


def rotation_minimizing_frames(
    positions: np.ndarray, tangents: np.ndarray, u0: np.ndarray
) -> np.ndarray:
    """Parallel-transport the normal u0 along a sampled curve (double reflection, Wang et al.
    2008, error O(h^4)).

    Args:
        positions: (..., K, 3) curve samples in order.
        tangents: (..., K, 3) unit tangents at the samples.
        u0: (..., 3) unit vector normal to tangents[..., 0, :].

    Returns:
        (..., K, 3, 3) frames whose columns are (u, v, tangent), v = tangent x u: orthonormal and
        right-handed.
    """
    x = np.asarray(positions, dtype=np.float64)
    tan = np.asarray(tangents, dtype=np.float64)
    eye = np.eye(3)

    def reflection(vec):  # I - 2 v v^T / v.v, the identity where v = 0
        c = np.sum(vec * vec, axis=-1)[..., None, None]
        outer = vec[..., :, None] * vec[..., None, :]
        return eye - np.where(c > 0.0, 2.0 / np.where(c > 0.0, c, 1.0), 0.0) * outer

    # Step i: reflect in the chord v1, then in v2 = t_{i+1} - (reflected t_i). Both depend on
    # the curve only, so the step maps are built at once and the loop is one mat-vec per step.
    h1 = reflection(np.diff(x, axis=-2))
    t_l = np.einsum("...ij,...j->...i", h1, tan[..., :-1, :])
    steps = reflection(tan[..., 1:, :] - t_l) @ h1
    us = np.empty_like(x)
    r = np.asarray(u0, dtype=np.float64)
    us[..., 0, :] = r
    for i in range(x.shape[-2] - 1):
        r = np.einsum("...ij,...j->...i", steps[..., i, :, :], r)
        us[..., i + 1, :] = r
    # Reflections are orthogonal, so only rounding separates u from the normal plane: remove it.
    us = us - np.sum(us * tan, axis=-1, keepdims=True) * tan
    us = _normalize_rows(us)
    vs = np.cross(tan, us)
    return np.stack([us, vs, tan], axis=-1)


def slice_frames(
    ctrl: np.ndarray,
    t: np.ndarray,
    reference: np.ndarray | None = None,
    n_steps: int = 64,
) -> np.ndarray:
    """Rotation-minimising frames (T, 3, 3) at parameters t (T,), columns (u, v, tangent).

    u starts at t = 0 as `reference` (3,) made normal to the tangent (default: the world axis
    least aligned with the start tangent) and is parallel-transported along the curve through
    n_steps uniform parameter steps plus the requested parameters, so frames at nearby t agree
    and there is no twist flip anywhere.
    """
    ctrl = np.asarray(ctrl, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if not np.all((t >= 0.0) & (t <= 1.0)):
        raise InputError(f"t: expected parameters in [0, 1], got {t}")
    grid, inverse = np.unique(
        np.concatenate([np.linspace(0.0, 1.0, n_steps + 1), t]), return_inverse=True
    )
    pos = bezier_eval(ctrl, grid)
    tan = bezier_tangent(ctrl, grid, normalize=True)
    ref = default_reference(tan[0]) if reference is None else np.asarray(reference, float)
    u0 = ref - np.dot(ref, tan[0]) * tan[0]
    norm = np.linalg.norm(u0)
    if not norm > 1e-9 * max(np.linalg.norm(ref), 1e-300):
        raise InputError("reference: must not be parallel to the curve's start tangent")
    frames = rotation_minimizing_frames(pos, tan, u0 / norm)
    return frames[inverse[n_steps + 1 :]]
