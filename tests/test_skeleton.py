"""The canonical 31-joint cmu_mb skeleton table."""

import numpy as np
import pytest

from scenes.skeleton import JOINT_NAMES, JOINT_PARENTS, Skeleton


def test_table_has_31_joints_with_parents_first():
    assert len(JOINT_NAMES) == 31
    assert len(set(JOINT_NAMES)) == 31
    assert JOINT_PARENTS[0] == -1
    assert all(0 <= p < i for i, p in enumerate(JOINT_PARENTS) if i > 0)


def test_left_right_symmetry_of_the_table():
    for i, name in enumerate(JOINT_NAMES):
        for a, b in (("Left", "Right"), ("LHip", "RHip"), ("LThumb", "RThumb")):
            if name.startswith(a):
                mirror = JOINT_NAMES.index(b + name[len(a) :])
                pi, pm = JOINT_PARENTS[i], JOINT_PARENTS[mirror]
                assert (
                    JOINT_NAMES[pi].replace("Left", "Right").replace("LHip", "RHip")
                    == (JOINT_NAMES[pm])
                )


def test_skeleton_validates_shapes_and_order():
    heads = np.zeros((31, 3))
    skel = Skeleton(JOINT_NAMES, JOINT_PARENTS, heads, heads + [0, 0, 0.1])
    assert skel.index("Head") == JOINT_NAMES.index("Head")
    np.testing.assert_array_equal(skel.bone_vectors, np.tile([0, 0, 0.1], (31, 1)))
    with pytest.raises(KeyError, match="Tail"):
        skel.index("Tail")
    with pytest.raises(ValueError, match="shape"):
        Skeleton(JOINT_NAMES, JOINT_PARENTS, heads[:5], heads)
    bad_parents = JOINT_PARENTS.copy()
    bad_parents[1] = 5
    with pytest.raises(ValueError, match="precede"):
        Skeleton(JOINT_NAMES, bad_parents, heads, heads)
