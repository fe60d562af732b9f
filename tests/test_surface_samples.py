"""Points on the faces of a coarse mesh (fitting.surface_samples)."""

import numpy as np
import pytest

from fitting.surface_samples import (
    one_per_cell,
    points_on_faces,
    surface_points,
    triangle_samples,
)


def test_a_long_face_gets_a_barycentric_grid_without_its_corners_and_a_short_one_none():
    vertices = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0.02, 0, 0], [0.021, 0, 0]])
    faces = np.array([[0, 1, 2], [1, 3, 4]])  # legs 10 mm (hypotenuse 14.1 mm); 10 mm long
    face, weights = triangle_samples(vertices, faces, 0.003)
    # the first face: n = ceil(14.1 / 3) = 5 steps, (n + 1)(n + 2) / 2 = 21 grid points less 3
    assert np.count_nonzero(face == 0) == 18
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    assert weights.min() >= 0.0 and weights.max() < 1.0
    points = points_on_faces(vertices, faces, face, weights)
    on_first = points[face == 0]
    assert np.all(on_first[:, 2] == 0.0) and np.all(on_first[:, :2].sum(axis=1) <= 0.01 + 1e-12)
    # neighbouring grid points lie one step (10 mm / 5) apart along the legs
    along = np.sort(on_first[np.isclose(on_first[:, 1], 0.0), 0])
    np.testing.assert_allclose(np.diff(along), 0.002, atol=1e-12)
    # the points follow the face when it moves
    moved = vertices + (1.0, 2.0, 3.0)
    np.testing.assert_allclose(points_on_faces(moved, faces, face, weights), points + (1, 2, 3))
    short = triangle_samples(vertices, faces[:1], 0.02)
    assert len(short[0]) == 0 and short[1].shape == (0, 3)


def test_spacing_must_be_positive():
    with pytest.raises(ValueError, match="spacing"):
        triangle_samples(np.zeros((3, 3)), np.array([[0, 1, 2]]), 0.0)


def test_one_point_per_cell_of_each_group_the_first_one_kept():
    points = np.array(
        [[0.0, 0, 0], [0.001, 0, 0], [0.0025, 0, 0], [0.005, 0, 0], [0.001, 0, 0], [0.009, 0, 0]]
    )
    groups = np.array([0, 0, 0, 0, 1, 1])
    # 3 mm cells from the minimum: group 0 has cells 0, 0, 0, 1; group 1 cells 0 and 3
    np.testing.assert_array_equal(one_per_cell(points, groups, 0.003), [0, 3, 4, 5])
    # cells from another origin move the boundaries: [-2, 1), [1, 4), [4, 7) mm
    np.testing.assert_array_equal(
        one_per_cell(points, groups, 0.003, origin=(-0.002, 0, 0)), [0, 1, 3, 4, 5]
    )
    assert len(one_per_cell(np.zeros((0, 3)), np.zeros(0, int), 0.003)) == 0


def test_surface_points_of_meshes_end_to_end_keep_their_mesh():
    """Two triangles stored end to end: a small one (no face points) and a 1 cm one."""
    small = np.array([[0, 0, 0], [0.001, 0, 0], [0, 0.001, 0]])
    large = np.array([[1, 0, 0], [1.01, 0, 0], [1, 0.01, 0]])
    vertices = np.vstack([small, large])
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    points, mesh, face, weights = surface_points(vertices, faces, np.array([0, 3, 6]), 0.003)
    np.testing.assert_array_equal(points[:6], vertices)
    np.testing.assert_array_equal(mesh[:6], [0, 0, 0, 1, 1, 1])
    assert len(face) > 0 and np.all(face == 1) and np.all(mesh[6:] == 1)
    np.testing.assert_allclose(points[6:], points_on_faces(vertices, faces, face, weights))
    assert np.all(points[6:, 0] >= 1.0)
