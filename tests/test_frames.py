"""The one conversion point for frames, units and quaternion orders."""

import numpy as np
from scipy.spatial.transform import Rotation

from scenes.frames import (
    CMU_UNIT_M,
    MAKEHUMAN_UNIT_M,
    YUP_TO_CANONICAL,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    yup_points_to_canonical,
    yup_rotations_to_canonical,
)


def test_yup_to_canonical_is_a_proper_rotation():
    np.testing.assert_allclose(YUP_TO_CANONICAL @ YUP_TO_CANONICAL.T, np.eye(3), atol=0)
    assert np.linalg.det(YUP_TO_CANONICAL) == 1.0


def test_axes_map_up_forward_and_left():
    # Y up -> Z up; facing +Z -> facing -Y; the subject's left (+X) stays +X.
    up, forward, left = np.eye(3)[1], np.eye(3)[2], np.eye(3)[0]
    np.testing.assert_array_equal(yup_points_to_canonical(up, 1.0), [0, 0, 1])
    np.testing.assert_array_equal(yup_points_to_canonical(forward, 1.0), [0, -1, 0])
    np.testing.assert_array_equal(yup_points_to_canonical(left, 1.0), [1, 0, 0])


def test_units():
    np.testing.assert_allclose(yup_points_to_canonical([0, 17.0, 0], MAKEHUMAN_UNIT_M), [0, 0, 1.7])
    np.testing.assert_allclose(yup_points_to_canonical([0, 1.0, 0], CMU_UNIT_M), [0, 0, 0.056444])


def test_rotation_conversion_commutes_with_point_conversion():
    rng = np.random.default_rng(0)
    rot = Rotation.random(8, random_state=rng).as_matrix()
    pts = rng.normal(size=(8, 3))
    lhs = yup_points_to_canonical(np.einsum("nij,nj->ni", rot, pts), 1.0)
    rhs = np.einsum(
        "nij,nj->ni", yup_rotations_to_canonical(rot), yup_points_to_canonical(pts, 1.0)
    )
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)


def test_quaternion_order_round_trip_and_meaning():
    rng = np.random.default_rng(1)
    rot = Rotation.random(16, random_state=rng)
    xyzw = rot.as_quat()  # scipy uses x, y, z, w
    wxyz = quat_xyzw_to_wxyz(xyzw)
    np.testing.assert_array_equal(wxyz[:, 0], xyzw[:, 3])
    np.testing.assert_array_equal(quat_wxyz_to_xyzw(wxyz), xyzw)
    # The MuJoCo-order quaternion means the same rotation: compare with mujoco's own conversion.
    import mujoco

    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, wxyz[0])
    np.testing.assert_allclose(mat.reshape(3, 3), rot[0].as_matrix(), atol=1e-12)
