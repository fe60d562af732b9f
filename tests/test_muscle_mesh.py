"""The muscle surface shared by the fit, the deformation and the writers (`scenes.muscle_mesh`)."""

import numpy as np
import pytest
import trimesh

from scenes.errors import InputError
from scenes.muscle_mesh import (
    loft_faces,
    muscle_meshes,
    ring_angles,
    ring_layout,
    slice_samples,
    surface_ring_count,
    surface_rings,
)


def _spindle(m_count: int, s_count: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Slices along z with random elliptical sections, axes in the slice plane."""
    z = np.linspace(0.02, 0.18, s_count)
    centres = np.zeros((m_count, s_count, 3))
    centres[..., 2] = z
    centres[..., :2] = rng.normal(scale=0.002, size=(m_count, s_count, 2))
    angle = rng.uniform(0.0, np.pi, size=(m_count, s_count))
    a, b = rng.uniform(0.005, 0.02, size=(2, m_count, s_count))
    axes = np.zeros((m_count, s_count, 2, 3))
    axes[..., 0, 0], axes[..., 0, 1] = a * np.cos(angle), a * np.sin(angle)
    axes[..., 1, 0], axes[..., 1, 1] = -b * np.sin(angle), b * np.cos(angle)
    return centres, axes


def test_rings_lie_on_their_ellipses():
    rng = np.random.default_rng(3)
    centres, axes = _spindle(2, 4, rng)
    rim = slice_samples(centres, axes, 12)
    assert rim.shape == (2, 4, 12, 3)
    cos, sin = ring_angles(12)
    np.testing.assert_allclose(cos**2 + sin**2, 1.0)
    # Ellipse coordinates of every rim point: (cos, sin) in the axis basis.
    rel = rim - centres[:, :, None]
    for m in range(2):
        for s in range(4):
            coef, *_ = np.linalg.lstsq(axes[m, s].T, rel[m, s].T, rcond=None)
            np.testing.assert_allclose(coef, np.stack([cos, sin]), atol=1e-12)


def test_loft_is_closed_outward_and_parts_are_the_bands():
    rng = np.random.default_rng(4)
    s_count, n = 5, 10
    centres, axes = _spindle(3, s_count, rng)
    origins = centres[:, 0] - np.array([0.0, 0.0, 0.02])
    insertions = centres[:, -1] + np.array([0.0, 0.0, 0.02])
    verts, faces, offsets = muscle_meshes(centres, axes, n, origins, insertions)
    per_faces = 2 * s_count * n
    assert faces.shape == (3 * per_faces, 3) and offsets.tolist() == [0, 52, 104, 156]
    local, parts = loft_faces(s_count, n)
    assert np.bincount(parts).tolist() == [n] + [2 * n] * (s_count - 1) + [n]
    for m in range(3):
        mesh = trimesh.Trimesh(verts[offsets[m] : offsets[m + 1]], local, process=False)
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert mesh.volume > 0.0
        # A face of part k touches ring k - 1 or ring k only (ring r: points 1 + r n ..).
        ring = (local - 1) // n
        lo = np.where(local == 0, 0, ring).min(axis=1)
        assert np.all((parts == 0) | (parts == s_count) | (lo == parts - 1))


def test_too_few_points_per_ring_is_refused():
    with pytest.raises(InputError, match="n_around"):
        loft_faces(3, 2)


def test_surface_rings_spread_by_length_lie_on_the_loft():
    """Rings go to the longest intervals first, every slice stays a ring, and each added ring
    lies on the loft of the slices (between two rings, or between an end and its ring)."""
    s_count, n = 3, 8
    centres = np.zeros((1, s_count, 3))
    centres[0, :, 2] = [0.0, 0.01, 0.10]
    origins, insertions = np.array([[0.0, 0.0, -0.01]]), np.array([[0.0, 0.0, 0.14]])
    axes = np.zeros((1, s_count, 2, 3))
    axes[0, :, 0, 0], axes[0, :, 1, 1] = [0.01, 0.02, 0.015], [0.01, 0.01, 0.02]
    links, t = ring_layout(centres, origins, insertions, n_rings=7)
    # Intervals 10, 10, 90 and 40 mm long: the 90 mm one takes three of the 4 extra rings.
    assert links.tolist() == [[1, 2, 2, 2, 2, 3, 3]]
    np.testing.assert_allclose(t, [[0.0, 0.0, 0.25, 0.5, 0.75, 0.0, 0.5]])
    c, a = surface_rings(centres, axes, origins, insertions, (links, t))
    np.testing.assert_allclose(c[0, 0], centres[0, 0])
    np.testing.assert_allclose(a[0, 5], axes[0, 2])
    np.testing.assert_allclose(c[0, 3, 2], 0.055)
    np.testing.assert_allclose(a[0, 3], 0.5 * (axes[0, 1] + axes[0, 2]))
    np.testing.assert_allclose(a[0, 6], 0.5 * axes[0, 2])  # halfway to the insertion's point
    # A ring point is the blend of the coarse loft's points at its angle (or its end point):
    # it lies on the loft's edge between them.
    dense = slice_samples(c, a, n)[0]
    rims = slice_samples(centres, axes, n)[0]
    ends = np.repeat(origins, n, 0)[None], np.repeat(insertions, n, 0)[None]
    chain = np.concatenate([ends[0], rims, ends[1]])
    for r in range(links.shape[1]):
        k, share = links[0, r], t[0, r]
        blend = (1 - share) * chain[k] + share * chain[k + 1]
        np.testing.assert_allclose(dense[r], blend, atol=1e-15)
    assert surface_ring_count(s_count) == 11


def test_default_layout_has_a_ring_every_few_centimetres_on_a_long_muscle():
    s_count = 5
    centres = np.zeros((1, s_count, 3))
    centres[0, :, 2] = np.linspace(0.10, 0.30, s_count)
    links, t = ring_layout(centres, np.zeros((1, 3)), np.array([[0.0, 0.0, 0.45]]))
    assert links.shape == (1, surface_ring_count(s_count))
    c, _ = surface_rings(
        centres,
        np.zeros((1, s_count, 2, 3)),
        np.zeros((1, 3)),
        np.array([[0.0, 0.0, 0.45]]),
        (links, t),
    )
    steps = np.diff(np.concatenate([[0.0], c[0, :, 2], [0.45]]))
    assert steps.min() > 0.0 and steps.max() <= 0.05 + 1e-12
