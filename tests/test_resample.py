"""Muscle resampling primitives (paper §4.3): Bezier fit, slice frames, ray casting, ellipse fit,
resampling of irregular meshes with known cross-sections, mesh reconstruction, PCSA slices.

Oracles are built here independently: de Casteljau evaluation, a small-step projection
integration of parallel transport, a NumPy float64 Möller-Trumbore, `wp.mesh_query_ray`, and a
spindle mesh whose elliptic cross-sections are known by construction.
"""

import dataclasses

import mujoco
import musclemimic_models
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from fitting.bezier import (
    arclength_params,
    bezier_eval,
    bezier_length,
    bezier_tangent,
    fit_bezier,
    slice_frames,
)
from fitting.ellipse import Ellipse2D, EllipseFitError, ellipse_points, fit_ellipse_2d
from fitting.raycast import cast_rays, cast_rays_mesh
from fitting.resample import ResampledMuscle, muscle_mesh, resample_muscle, slices_from_pcsa
from scenes.errors import InputError

MESHES = musclemimic_models.MODELS_DIR / "meshes"


def de_casteljau(ctrl, t):
    """Points (T, 3) and derivatives (T, 3) by de Casteljau's algorithm."""
    out, der = [], []
    for s in np.atleast_1d(t):
        b = np.array(ctrl, dtype=float)
        while len(b) > 2:
            b = (1 - s) * b[:-1] + s * b[1:]
        out.append((1 - s) * b[0] + s * b[1])
        der.append((len(ctrl) - 1) * (b[1] - b[0]))
    return np.array(out), np.array(der)


QUARTIC = np.array(
    [[0.0, 0.0, 0.0], [0.05, 0.02, 0.1], [0.0, 0.06, 0.2], [-0.03, 0.02, 0.3], [0.01, 0.0, 0.4]]
)


# ---------------------------------------------------------------------------- Bezier + frames


def test_bezier_eval_and_tangent_match_de_casteljau():
    t = np.linspace(0, 1, 13)
    pts, der = de_casteljau(QUARTIC, t)
    np.testing.assert_allclose(bezier_eval(QUARTIC, t), pts, atol=1e-15)
    np.testing.assert_allclose(bezier_tangent(QUARTIC, t), der, atol=1e-14)
    unit = bezier_tangent(QUARTIC, t, normalize=True)
    np.testing.assert_allclose(unit, der / np.linalg.norm(der, axis=1)[:, None], atol=1e-14)


def test_fit_bezier_reproduces_a_known_curve_from_samples():
    t = np.linspace(0, 1, 9) ** 1.4  # uneven, not chord-length
    samples, _ = de_casteljau(QUARTIC, t)
    # with the true parameters: one linear solve, exact to rounding
    np.testing.assert_allclose(fit_bezier(samples, degree=4, params=t), QUARTIC, atol=1e-14)
    # from chord-length parameters: the joint refinement recovers it (1e-9 m)
    np.testing.assert_allclose(fit_bezier(samples), QUARTIC, atol=1e-9)
    # the linear chord-length fit alone is only approximate (mm here): refinement matters
    assert np.abs(fit_bezier(samples, refine=False) - QUARTIC).max() > 1e-4
    # a cubic from 7 samples with degree=3 likewise
    cubic = QUARTIC[[0, 1, 3, 4]]
    s7, _ = de_casteljau(cubic, np.linspace(0, 1, 7) ** 0.8)
    np.testing.assert_allclose(fit_bezier(s7, degree=3), cubic, atol=1e-9)


def test_fit_bezier_interpolates_short_lines_and_fixes_the_ends():
    pts = np.array([[0.0, 0.0, 0.0], [0.02, 0.01, 0.1], [0.0, 0.0, 0.25]])
    ctrl = fit_bezier(pts)
    assert ctrl.shape == (3, 3)
    chord = np.array([0.0, np.linalg.norm(pts[1]), 0.0])
    chord[2] = chord[1] + np.linalg.norm(pts[2] - pts[1])
    np.testing.assert_allclose(bezier_eval(ctrl, chord / chord[2]), pts, atol=1e-15)
    line = fit_bezier(pts[[0, 2]])
    np.testing.assert_array_equal(line, pts[[0, 2]])
    twelve = bezier_eval(QUARTIC, np.linspace(0, 1, 12)) + 1e-3 * np.sin(np.arange(12))[:, None]
    ctrl12 = fit_bezier(twelve)
    assert ctrl12.shape == (5, 3)
    np.testing.assert_array_equal(ctrl12[[0, -1]], twelve[[0, -1]])


def test_fit_bezier_errors():
    with pytest.raises(InputError, match="at least 2 points"):
        fit_bezier(np.zeros((1, 3)))
    with pytest.raises(InputError, match="coincide"):
        fit_bezier(np.zeros((4, 3)))
    with pytest.raises(InputError, match="degree"):
        fit_bezier(QUARTIC, degree=5)
    with pytest.raises(InputError, match=r"shape \(P, 3\)"):
        fit_bezier(np.zeros((4, 2)))


def test_arclength_params_on_a_line_and_a_curve():
    # a straight line with uneven control points: speed varies, positions must not
    line = np.array([[0.0, 0, 0], [0.05, 0, 0], [0.06, 0, 0], [0.3, 0, 0]])
    f = np.linspace(0, 1, 11)
    np.testing.assert_allclose(
        bezier_eval(line, arclength_params(line, f))[:, 0], 0.3 * f, atol=1e-12
    )
    # a curve: against a dense polyline (1e-9 relative)
    dense = np.linspace(0, 1, 400001)
    seg = np.linalg.norm(np.diff(bezier_eval(QUARTIC, dense), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    assert bezier_length(QUARTIC) == pytest.approx(s[-1], rel=1e-9)
    t = arclength_params(QUARTIC, np.arange(1, 6) / 6)
    np.testing.assert_allclose(np.interp(t, dense, s) / s[-1], np.arange(1, 6) / 6, atol=1e-9)


def projection_transport(ctrl, u0, t_end, n=20000):
    """Independent parallel transport: many tiny steps of 'project onto the new normal plane'."""
    ts = np.linspace(0.0, t_end, n)
    _, der = de_casteljau(ctrl, ts)
    tan = der / np.linalg.norm(der, axis=1)[:, None]
    u = u0.copy()
    for k in range(1, n):
        u = u - (u @ tan[k]) * tan[k]
        u /= np.linalg.norm(u)
    return u


def test_slice_frames_are_parallel_transport():
    t = arclength_params(QUARTIC, np.arange(1, 6) / 6)
    frames = slice_frames(QUARTIC, t)
    assert frames.shape == (5, 3, 3)
    np.testing.assert_allclose(
        np.einsum("kji,kjl->kil", frames, frames), np.tile(np.eye(3), (5, 1, 1)), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        frames[:, :, 2], bezier_tangent(QUARTIC, t, normalize=True), atol=1e-12
    )
    start = slice_frames(QUARTIC, np.array([0.0]))[0]
    for k in (0, 2, 4):
        u_ref = projection_transport(QUARTIC, start[:, 0], t[k])
        # measured <= 3.6e-6 rad, the O(h) error of the reference itself (4x finer: 9e-7)
        assert np.arccos(min(1.0, abs(u_ref @ frames[k, :, 0]))) < 1e-5  # radians


def test_slice_frames_do_not_twist_on_a_planar_s_curve():
    """Frenet frames flip at the inflection of an S; parallel transport keeps the plane normal."""
    s_curve = np.array([[0.0, 0, 0], [0.1, 0.08, 0], [0.2, -0.08, 0], [0.3, 0, 0]])
    t = np.linspace(0, 1, 41)
    frames = slice_frames(s_curve, t, reference=np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(frames[:, :, 0], np.tile([0.0, 0.0, 1.0], (41, 1)), atol=1e-12)
    # u starting in the plane stays in it, and v stays the plane normal with one sign
    frames = slice_frames(s_curve, t, reference=np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(frames[:, 2, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(frames[:, 2, 1], frames[0, 2, 1], atol=1e-12)
    assert abs(frames[0, 2, 1]) == pytest.approx(1.0, abs=1e-12)
    # the default reference is the world axis least aligned with the start tangent: Z here
    np.testing.assert_allclose(
        slice_frames(s_curve, t)[:, :, 0], np.tile([0.0, 0.0, 1.0], (41, 1)), atol=1e-12
    )


# ---------------------------------------------------------------------------- ellipse fit


@pytest.mark.parametrize("phi", [0.0, 0.35, -1.2, np.pi / 2, 1.5])
def test_fitzgibbon_exact_on_noise_free_points(phi):
    truth = Ellipse2D(np.array([0.31, -0.12]), np.array([0.042, 0.017]), phi)
    rng = np.random.default_rng(1)
    for theta in (rng.uniform(0, 2 * np.pi, 20), np.linspace(0.2, 2.0, 7)):  # all round; an arc
        fit = fit_ellipse_2d(ellipse_points(truth, theta))
        np.testing.assert_allclose(fit.centre, truth.centre, atol=1e-9)
        np.testing.assert_allclose(fit.semi_axes, truth.semi_axes, atol=1e-9)
        want = (phi + np.pi / 2) % np.pi - np.pi / 2
        assert abs(np.sin(fit.angle - want)) < 1e-9
        assert -np.pi / 2 < fit.angle <= np.pi / 2


def test_fitzgibbon_circle_and_robust_with_noise():
    circle = ellipse_points(
        Ellipse2D(np.array([1.0, 2.0]), np.array([0.5, 0.5]), 0.0),
        np.linspace(0, 2 * np.pi, 9)[:-1],
    )
    fit = fit_ellipse_2d(circle)
    np.testing.assert_allclose(fit.semi_axes, [0.5, 0.5], atol=1e-12)
    rng = np.random.default_rng(2)
    truth = Ellipse2D(np.array([0.0, 0.05]), np.array([0.03, 0.012]), 0.7)
    pts = ellipse_points(truth, rng.uniform(0, 2 * np.pi, 200))
    pts += rng.normal(0.0, 0.01 * 0.012, pts.shape)  # noise 1% of the minor semi-axis
    fit = fit_ellipse_2d(pts)
    np.testing.assert_allclose(fit.semi_axes, truth.semi_axes, rtol=0.02)
    assert np.linalg.norm(fit.centre - truth.centre) < 0.01 * 0.03
    assert abs(fit.angle - 0.7) < np.radians(1.0)


def fitzgibbon_reference(pts):
    """Fitzgibbon, Pilu & Fisher's original generalised eigenproblem S a = l C a (scipy), on
    centred and scaled points (the fit is similarity-covariant); the conic in those units."""
    from scipy.linalg import eig

    x, y = ((pts - pts.mean(axis=0)) / pts.std()).T
    design = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    constraint = np.zeros((6, 6))
    constraint[0, 2] = constraint[2, 0] = 2.0
    constraint[1, 1] = -1.0
    lam, vec = eig(design.T @ design, constraint)
    ok = np.isfinite(lam) & (np.real(lam) > 0)
    assert ok.sum() == 1
    return np.real(vec[:, ok][:, 0]), pts.mean(axis=0), pts.std()


def test_fitzgibbon_is_the_constrained_least_squares_minimiser():
    """On noisy points of a short arc (where ellipse fits differ most) the fitted ellipse lies on
    the conic of Fitzgibbon's original formulation (to 1e-9 of its size)."""
    rng = np.random.default_rng(9)
    truth = Ellipse2D(np.array([0.2, 0.1]), np.array([0.04, 0.015]), 0.5)
    pts = ellipse_points(truth, rng.uniform(0.0, 1.6, 30)) + rng.normal(0.0, 4e-4, (30, 2))
    fit = fit_ellipse_2d(pts)
    conic, mean, scale = fitzgibbon_reference(pts)
    x, y = ((ellipse_points(fit, np.linspace(0, 2 * np.pi, 50)) - mean) / scale).T
    a, b, c, d, e, f = conic
    value = a * x * x + b * x * y + c * y * y + d * x + e * y + f
    grad = np.hypot(2 * a * x + b * y + d, b * x + 2 * c * y + e)
    assert np.abs(value / grad).max() * scale < 1e-9 * fit.semi_axes[0]
    assert abs(fit.semi_axes[0] / truth.semi_axes[0] - 1) > 1e-3  # the noise does matter here


def test_fitzgibbon_errors_on_degenerate_input():
    with pytest.raises(EllipseFitError, match="at least 5"):
        fit_ellipse_2d(np.random.default_rng(0).normal(size=(4, 2)))
    with pytest.raises(EllipseFitError, match="collinear"):
        fit_ellipse_2d(np.column_stack([np.arange(10.0), 3.0 - 2.0 * np.arange(10.0)]))
    with pytest.raises(EllipseFitError, match="coincide"):
        fit_ellipse_2d(np.ones((6, 2)))
    with pytest.raises(EllipseFitError, match="NaN"):
        fit_ellipse_2d(np.array([[0.0, 1], [1, 0], [np.nan, 1], [2, 2], [3, 1]]))
    with pytest.raises(EllipseFitError, match=r"shape \(N, 2\)"):
        fit_ellipse_2d(np.zeros((6, 3)))
    assert issubclass(EllipseFitError, InputError)


# ---------------------------------------------------------------------------- spindle


AXIS = np.array([[0.0, 0.0, 0.0], [0.035, 0.012, 0.09], [-0.025, 0.03, 0.18], [0.01, -0.005, 0.26]])


def semi_a(s):
    return 0.022 * np.sin(np.pi * s) ** 0.6 * (1.0 + 0.3 * s)


def semi_b(s):
    return semi_a(s) * (0.5 + 0.2 * np.sin(2 * np.pi * s))  # a / b from 1.4 to 3.3


def ellipse_angle(s):
    return 0.4 + 1.5 * s  # the ellipse turns by 86 degrees along the muscle


def centre_offset(s):
    return 0.003 * np.sin(np.pi * s)  # section centres off the action line, up to 3 mm


@dataclasses.dataclass
class Spindle:
    vertices: np.ndarray
    faces: np.ndarray
    action_points: np.ndarray
    move: Rotation
    shift: np.ndarray
    s: np.ndarray  # dense axis parameters
    axis: np.ndarray  # (K, 3) axis points, unmoved
    tangent: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    length: float

    def truth(self, idx):
        """Centre, semi-axes (a, b), major and minor axis directions at dense indices idx."""
        s = self.s[idx]
        c = self.axis[idx] + centre_offset(s)[:, None] * self.e1[idx]
        p = ellipse_angle(s)[:, None]
        major = np.cos(p) * self.e1[idx] + np.sin(p) * self.e2[idx]
        minor = -np.sin(p) * self.e1[idx] + np.cos(p) * self.e2[idx]
        return c, semi_a(s), semi_b(s), major, minor

    def to_local(self, x):
        return self.move.inv().apply(np.asarray(x) - self.shift)


def build_spindle(seed, n_rings=150, n_around=96, noise=5e-5, subdivide_fraction=0.3):
    """A curved (non-planar cubic axis, 0.28 m) spindle with elliptic sections of known semi-axes,
    orientation and centre offset; rings at random parameters with random angular jitter, random
    quad diagonals, Gaussian vertex noise (0.05 mm, 1-2% of the smallest sampled semi-axis),
    a random 30% of faces subdivided (T-junctions: not watertight), then a random rigid motion."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, 20001)
    axis, der = de_casteljau(AXIS, s)
    tangent = der / np.linalg.norm(der, axis=1)[:, None]
    e1 = np.empty_like(axis)
    r = np.cross(tangent[0], [1.0, 0.0, 0.0])
    for k in range(len(s)):  # parallel transport by projection (independent of fitting/)
        r = r - (r @ tangent[k]) * tangent[k]
        r /= np.linalg.norm(r)
        e1[k] = r
    e2 = np.cross(tangent, e1)
    length = float(np.linalg.norm(np.diff(axis, axis=0), axis=1).sum())
    sp = Spindle(
        None,
        None,
        None,
        Rotation.random(random_state=rng),
        rng.uniform(-0.5, 0.5, 3),
        s,
        axis,
        tangent,
        e1,
        e2,
        length,
    )

    ring_idx = np.rint(np.sort(rng.uniform(0.004, 0.996, n_rings)) * (len(s) - 1)).astype(int)
    c, a, b, major, minor = sp.truth(ring_idx)
    jitter = rng.uniform(-0.35, 0.35, (n_rings, n_around))
    th = 2 * np.pi * (np.arange(n_around)[None, :] + jitter) / n_around
    ring = (
        c[:, None]
        + (np.cos(th) * a[:, None])[..., None] * major[:, None]
        + (np.sin(th) * b[:, None])[..., None] * minor[:, None]
    )
    verts = np.concatenate([axis[:1], ring.reshape(-1, 3), axis[-1:]])
    verts = verts + rng.normal(0.0, noise, verts.shape)
    j = np.arange(n_around)
    jn = (j + 1) % n_around
    k = np.arange(n_rings - 1)[:, None]
    p, q = 1 + k * n_around + j, 1 + k * n_around + jn
    pn, qn = p + n_around, q + n_around
    flip = (rng.random(p.shape) < 0.5)[..., None]
    t1 = np.where(flip, np.stack([p, q, pn], -1), np.stack([p, q, qn], -1))
    t2 = np.where(flip, np.stack([q, qn, pn], -1), np.stack([p, qn, pn], -1))
    last = len(verts) - 1
    faces = np.concatenate(
        [
            np.column_stack([np.zeros(n_around, int), 1 + jn, 1 + j]),
            t1.reshape(-1, 3),
            t2.reshape(-1, 3),
            np.column_stack([np.full(n_around, last), last - n_around + j, last - n_around + jn]),
        ]
    )
    chosen = np.flatnonzero(rng.random(len(faces)) < subdivide_fraction)
    verts, faces = trimesh.remesh.subdivide(verts, faces, face_index=chosen)
    sp.vertices = sp.move.apply(verts) + sp.shift
    sp.faces = faces
    sp.action_points = sp.move.apply(de_casteljau(AXIS, np.linspace(0, 1, 7))[0]) + sp.shift
    return sp


@pytest.fixture(scope="module", params=[0, 1])
def spindle(request):
    return build_spindle(request.param)


@pytest.fixture(scope="module")
def resampled_spindle(spindle):
    return resample_muscle(spindle.vertices, spindle.faces, spindle.action_points)


def test_resampling_recovers_known_cross_sections(spindle, resampled_spindle):
    res = resampled_spindle
    sp = spindle
    assert res.centres.shape == (5, 3) and res.axes.shape == (5, 2, 3)
    local = sp.to_local(res.curve_points)
    idx = np.array([np.argmin(np.linalg.norm(sp.axis - p, axis=1)) for p in local])
    # the Bezier fit follows the spindle axis (slice planes = the known section planes)
    assert np.linalg.norm(sp.axis[idx] - local, axis=1).max() < 1e-4 * sp.length
    cos_tilt = np.einsum("ij,ij->i", sp.move.inv().apply(res.frames[:, :, 2]), sp.tangent[idx])
    assert np.all(cos_tilt > np.cos(np.radians(0.5)))
    assert np.all(np.diff(idx) > 0)  # five distinct slices, in order along the axis
    c, a, b, major, _ = sp.truth(idx)
    centre_err = np.linalg.norm(sp.to_local(res.centres) - c, axis=1) / sp.length
    got = np.sort(res.semi_axes, axis=1)[:, ::-1]
    err_a, err_b = np.abs(got[:, 0] / a - 1), np.abs(got[:, 1] / b - 1)
    big = np.where(res.semi_axes[:, :1] >= res.semi_axes[:, 1:], res.axes[:, 0], res.axes[:, 1])
    big = sp.move.inv().apply(big) / got[:, :1]
    angle_err = np.degrees(np.arccos(np.minimum(1.0, np.abs(np.einsum("ij,ij->i", big, major)))))
    print(
        f"centre err / L {centre_err.max():.1e}, a err {err_a.max():.2%}, "
        f"b err {err_b.max():.2%}, major axis {angle_err.max():.2f} deg"
    )
    assert centre_err.max() < 0.01  # centres within 1% of the muscle length
    assert err_a.max() < 0.03 and err_b.max() < 0.03  # semi-axes within 3%
    assert angle_err.max() < 2.0  # degrees (a / b >= 1.4 everywhere)
    # stored geometry is consistent
    np.testing.assert_allclose(np.linalg.norm(res.axes, axis=2), res.semi_axes, rtol=1e-12)
    np.testing.assert_allclose(
        np.einsum("kij,kj->ki", res.axes, res.frames[:, :, 2]), 0.0, atol=1e-12
    )
    assert np.all(np.abs(res.angles) <= np.pi / 4)
    assert np.all(np.einsum("kj,kj->k", res.axes[:, 0], res.frames[:, :, 0]) > 0)
    np.testing.assert_allclose(res.fractions, np.arange(1, 6) / 6)
    np.testing.assert_array_equal(res.origin, sp.action_points[0])


def test_resampling_is_deterministic_and_reconstructs_a_closed_mesh(spindle, resampled_spindle):
    again = resample_muscle(spindle.vertices, spindle.faces, spindle.action_points)
    np.testing.assert_array_equal(again.axes, resampled_spindle.axes)
    v, f = muscle_mesh(resampled_spindle, n_around=32)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    # 5 ellipses + 2 tips underestimate a spindle; the volume is of the right size (within 25%)
    orig = trimesh.Trimesh(spindle.vertices, spindle.faces, process=False)
    ratio = mesh.volume / orig.volume
    print(f"reconstructed / spindle volume {ratio:.3f}")
    assert 0.75 < ratio < 1.0


def test_resampled_muscle_round_trips_through_npz(resampled_spindle, tmp_path):
    path = tmp_path / "muscle.npz"
    np.savez(path, **resampled_spindle.to_arrays())
    with np.load(path) as data:
        back = ResampledMuscle.from_arrays(data)
    for name, value in resampled_spindle.to_arrays().items():
        np.testing.assert_array_equal(getattr(back, name), value)
    with pytest.raises(InputError, match="missing arrays"):
        ResampledMuscle.from_arrays({"origin": np.zeros(3)})


def test_resampling_slice_and_ray_counts_are_configurable(spindle):
    res = resample_muscle(spindle.vertices, spindle.faces, spindle.action_points, 3, 8)
    assert res.centres.shape == (3, 3) and res.semi_axes.shape == (3, 2)
    np.testing.assert_allclose(res.fractions, [0.25, 0.5, 0.75])
    with pytest.raises(InputError, match="n_rays must be at least 5"):
        resample_muscle(spindle.vertices, spindle.faces, spindle.action_points, n_rays=4)


def test_resampling_reports_an_action_line_outside_the_mesh(spindle):
    outside = spindle.action_points + 0.2
    with pytest.raises(InputError, match="biceps: slice 0 .* rays hit the mesh"):
        resample_muscle(spindle.vertices, spindle.faces, outside, name="biceps")


# ---------------------------------------------------------------------------- ray casting


def np_moller_trumbore(v, f, o, d):
    """Float64 NumPy reference: nearest positive two-sided hit per ray (loop over rays)."""
    v0 = v[f[:, 0]]
    e1, e2 = v[f[:, 1]] - v0, v[f[:, 2]] - v0
    out = np.full(len(o), np.inf)
    for r in range(len(o)):
        p = np.cross(d[r], e2)
        det = np.einsum("ij,ij->i", e1, p)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tv = o[r] - v0
            u = np.einsum("ij,ij->i", tv, p) * inv
            q = np.cross(tv, e1)
            w = q @ d[r] * inv
            t = np.einsum("ij,ij->i", e2, q) * inv
        ok = (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 0) & (det != 0)
        if ok.any():
            out[r] = t[ok].min()
    return out


def random_rays(v, f, n, rng):
    """Origins in the padded bounding box; half aimed at random points inside random triangles
    (not at vertices or edges), half in random directions."""
    lo, hi = v.min(axis=0), v.max(axis=0)
    o = rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), (n, 3))
    d = rng.normal(size=(n, 3))
    half = n // 2
    bary = rng.dirichlet(np.ones(3), half)
    d[:half] = np.einsum("ij,ijk->ik", bary, v[f[rng.integers(0, len(f), half)]]) - o[:half]
    return o, d / np.linalg.norm(d, axis=1)[:, None]


def test_moller_trumbore_on_a_triangle():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    f = np.array([[0, 1, 2]])
    o = np.array(
        [
            [0.2, 0.3, 1.0],
            [0.2, 0.3, 1.0],
            [0.2, 0.3, 1.0],
            [0.2, 0.3, -1.0],
            [0.8, 0.8, 1.0],
            [-1.0, 0.3, 0.0],
        ]
    )
    d = np.array([[0.0, 0, -1], [0, 0, -2], [0, 0, 1], [0, 0, 1], [0, 0, -1], [1, 0, 0]])
    t, tri = cast_rays(v, f, o, d)
    np.testing.assert_array_equal(t, [1.0, 0.5, np.inf, 1.0, np.inf, np.inf])
    np.testing.assert_array_equal(tri, [0, 0, -1, 0, -1, -1])
    t, tri = cast_rays(v, f, o[:1], d[:1], max_t=0.9)
    assert np.isinf(t[0]) and tri[0] == -1
    t, _ = cast_rays(v, f, o[:1], d[:1], min_t=1.0)
    assert np.isinf(t[0])


def test_moller_trumbore_matches_a_float64_reference_on_the_humerus():
    bone = trimesh.load(MESHES / "humerus.stl")
    v, f = np.asarray(bone.vertices), np.asarray(bone.faces)
    o, d = random_rays(v, f, 400, np.random.default_rng(4))
    t, _ = cast_rays(v, f, o, d)
    want = np_moller_trumbore(v, f, o, d)
    np.testing.assert_array_equal(np.isfinite(t), np.isfinite(want))
    hit = np.isfinite(t)
    assert hit.sum() > 150
    np.testing.assert_allclose(t[hit], want[hit], rtol=1e-12)


def _bone(name):
    mesh = trimesh.load(MESHES / name)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


@pytest.mark.parametrize(
    "case,n_rays", [("spindle", 1500), ("humerus.stl", 4000), ("2mc.stl", 2000)]
)
def test_moller_trumbore_agrees_with_mesh_query_ray(case, n_rays):
    """Hit/miss agreement on all rays but at most 0.1%; where both hit, the same triangle but for
    at most 0.5% (ties on shared edges) and |t_MT - t_BVH| <= 1e-5 of the mesh's bounding-box
    diagonal for rays meeting the triangle more than 0.6 degrees off its plane (|cos| >= 0.01),
    1e-4 for the grazing rest. wp.Mesh works in float32 and the float64 Möller-Trumbore is exact
    to rounding (previous test), so the gap is the BVH's rounding, amplified ~1/|cos| for
    grazing rays: measured <= 3e-6 and <= 1.1e-5."""
    if case == "spindle":
        sp = build_spindle(2, n_rings=60, n_around=48)
        v, f = sp.vertices, sp.faces
    else:
        v, f = _bone(case)
    o, d = random_rays(v, f, n_rays, np.random.default_rng(7))
    t1, tri1 = cast_rays(v, f, o, d)
    t2, tri2 = cast_rays_mesh(v, f, o, d)
    h1, h2 = np.isfinite(t1), np.isfinite(t2)
    both = h1 & h2
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    gap = np.abs(t1[both] - t2[both]) / diag
    tri = v[f[tri1[both]]]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    steep = np.abs(np.einsum("ij,ij->i", normal, d[both])) >= 0.01
    print(
        f"{case}: {len(f)} triangles, {h1.sum()}/{n_rays} hits, {np.sum(h1 != h2)} hit/miss "
        f"disagreements, max |dt| / diag {gap[steep].max():.1e} (|cos| >= 0.01), "
        f"{gap.max():.1e} (all, {np.sum(~steep)} grazing)"
    )
    assert h1.sum() > 0.4 * n_rays
    assert np.sum(h1 != h2) <= 0.001 * n_rays
    assert np.sum(tri1[both] != tri2[both]) <= 0.005 * both.sum()
    assert gap[steep].max() <= 1e-5
    assert gap.max() <= 1e-4
    # deterministic: the same bits again
    t3, tri3 = cast_rays(v, f, o, d)
    np.testing.assert_array_equal(t3, t1)
    np.testing.assert_array_equal(tri3, tri1)


def test_cast_rays_bad_input():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    o = np.zeros((1, 3))
    with pytest.raises(InputError, match="vertex indices"):
        cast_rays(v, np.array([[0, 1, 3]]), o, np.ones((1, 3)))
    with pytest.raises(InputError, match="zero-length"):
        cast_rays(v, np.array([[0, 1, 2]]), o, np.zeros((1, 3)))
    with pytest.raises(InputError, match="dirs: expected shape"):
        cast_rays_mesh(v, np.array([[0, 1, 2]]), o, np.ones((2, 3)))


# ---------------------------------------------------------------------------- reconstruction


def straight_muscle(a, b, length=0.3, direction=(0.3, -0.2, 1.0)):
    """A ResampledMuscle on a straight line with aligned ellipses of semi-axes a (5,), b (5,)."""
    axis = np.asarray(direction) / np.linalg.norm(direction)
    base = slices_from_pcsa(
        np.stack([np.array([0.1, 0.2, 0.9]), [0.1, 0.2, 0.9] + length * axis]),
        0.01,
        profile="uniform",
    )
    frames = base.frames
    axes = np.stack([frames[:, :, 0] * a[:, None], frames[:, :, 1] * b[:, None]], axis=1)
    return dataclasses.replace(base, axes=axes, semi_axes=np.column_stack([a, b]))


def loft_volume(a, b, length):
    """Analytic volume: semi-axes vary linearly between slices (elliptic frusta, exact for that
    surface), elliptic cones from the end slices to the end points; slices at k L / 6."""
    h = length / 6
    vol = np.pi * h * (a[0] * b[0] + a[-1] * b[-1]) / 3
    a0, a1, b0, b1 = a[:-1], a[1:], b[:-1], b[1:]
    return vol + np.sum(np.pi * h * (2 * a0 * b0 + a0 * b1 + a1 * b0 + 2 * a1 * b1) / 6)


def test_reconstructed_mesh_is_closed_outward_and_has_the_analytic_volume():
    a = np.array([0.010, 0.018, 0.024, 0.020, 0.012])
    b = np.array([0.008, 0.010, 0.015, 0.009, 0.006])
    muscle = straight_muscle(a, b)
    want = loft_volume(a, b, 0.3)
    for n_around, rtol in ((720, 1e-3), (20, 0.025)):
        v, f = muscle_mesh(muscle, n_around)
        assert v.shape == (2 + 5 * n_around, 3) and f.shape == (10 * n_around, 3)
        mesh = trimesh.Trimesh(v, f, process=False)
        assert mesh.is_watertight and mesh.is_winding_consistent
        # outward: every face normal points away from the muscle's straight axis
        axis = muscle.insertion - muscle.origin
        axis /= np.linalg.norm(axis)
        rel = mesh.triangles_center - muscle.origin
        radial = rel - np.outer(rel @ axis, axis)
        ends = np.isin(np.arange(len(f)), np.r_[0:n_around, len(f) - n_around : len(f)])
        assert np.all(np.einsum("ij,ij->i", mesh.face_normals[~ends], radial[~ends]) > 0)
        assert np.all(mesh.face_normals[:n_around] @ axis < 0)
        assert np.all(mesh.face_normals[-n_around:] @ axis > 0)
        print(f"n_around {n_around}: volume {mesh.volume:.4e} m^3, analytic {want:.4e}")
        assert mesh.volume == pytest.approx(want, rel=rtol)
        assert mesh.volume < want  # inscribed polygons


def test_muscle_mesh_rejects_too_few_points_around():
    with pytest.raises(InputError, match="n_around"):
        muscle_mesh(straight_muscle(np.ones(5), np.ones(5)), 2)


# ---------------------------------------------------------------------------- PCSA slices


@pytest.fixture(scope="module")
def myo_lines():
    """(sites (S, 3), PCSA radius) of every MyoFullBody muscle: F_max / 0.3 MPa = pi r^2."""
    model, data = musclemimic_models.load("myofullbody")
    mujoco.mj_kinematics(model, data)
    lines = []
    for act in range(model.nu):
        tendon = model.actuator_trnid[act, 0]
        adr, num = model.tendon_adr[tendon], model.tendon_num[tendon]
        kinds = model.wrap_type[adr : adr + num]
        ids = model.wrap_objid[adr : adr + num][kinds == mujoco.mjtWrap.mjWRAP_SITE]
        radius = np.sqrt(model.actuator_gainprm[act, 2] / (0.3e6 * np.pi))
        lines.append((data.site_xpos[ids].copy(), radius))
    return lines


def test_pcsa_slices_on_every_myofullbody_muscle(myo_lines):
    assert len(myo_lines) == 416
    for sites, radius in myo_lines:
        res = slices_from_pcsa(sites, radius)
        np.testing.assert_allclose(
            res.semi_axes[:, 0], radius * np.sin(np.pi * np.arange(1, 6) / 6), rtol=1e-12
        )
        np.testing.assert_allclose(res.centres, res.curve_points, atol=1e-15)
        np.testing.assert_array_equal(res.origin, sites[0])
        np.testing.assert_array_equal(res.insertion, sites[-1])
        np.testing.assert_allclose(np.linalg.norm(res.axes, axis=2), res.semi_axes, rtol=1e-12)
        v, f = muscle_mesh(res, 12)
        # closed and consistently wound: each directed edge once, and its reverse once
        edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).astype(np.int64)
        key, rev = edges[:, 0] * len(v) + edges[:, 1], edges[:, 1] * len(v) + edges[:, 0]
        assert len(np.unique(key)) == len(key)
        assert np.array_equal(np.sort(key), np.sort(rev))
        assert np.all(np.isfinite(v))


@pytest.mark.parametrize("profile,factor", [("sine", 0.4777), ("uniform", 7 / 9)])
def test_pcsa_slice_volume_is_as_documented(profile, factor):
    """Straight line (with a via point on it), 5 slices: the docstring's volume factors."""
    r = 0.012
    sites = np.array([[0.0, 0.0, 0.0], [0.0, 0.05, 0.1], [0.0, 0.1, 0.2]])
    length = float(np.linalg.norm(sites[-1]))
    res = slices_from_pcsa(sites, r, profile=profile)
    radii = r * (np.sin(np.pi * np.arange(1, 6) / 6) if profile == "sine" else np.ones(5))
    np.testing.assert_allclose(res.semi_axes, np.column_stack([radii, radii]), rtol=1e-12)
    smooth = loft_volume(radii, radii, length)  # frusta + cones
    assert smooth / (np.pi * r**2 * length) == pytest.approx(factor, abs=1e-4)
    v, f = muscle_mesh(res, 360)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    assert mesh.volume == pytest.approx(smooth, rel=2e-4)


def test_pcsa_bad_input():
    with pytest.raises(InputError, match="radius"):
        slices_from_pcsa(QUARTIC, 0.0)
    with pytest.raises(InputError, match="profile"):
        slices_from_pcsa(QUARTIC, 0.01, profile="bulgy")
    with pytest.raises(InputError, match="fractions"):
        slices_from_pcsa(QUARTIC, 0.01, fractions=np.array([0.0, 0.2, 0.4, 0.6, 0.8]))
