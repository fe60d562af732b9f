"""Generic model scaling (§4.2 steps 1-4) onto the real built-in bodies."""

import dataclasses

import numpy as np
import pytest

from fitting.correspondence import match_skeletons
from fitting.place_bones import place_generic_model
from fitting.scaling import segment_maps
from scenes.body import builtin_body
from scenes.errors import InputError
from scenes.generic_model import load_generic_model
from scenes.inside import points_inside
from scenes.skeleton import Skeleton

#: (joint, the segment whose map carries it): a joint is the tail end of its parent segment.
CHECKED_JOINTS = [
    (f"{side}{joint}", f"{side}{parent}")
    for side in ("Left", "Right")
    for joint, parent in (
        ("UpLeg", "HipJoint"),  # hip
        ("Leg", "UpLeg"),  # knee
        ("Foot", "Leg"),  # ankle
        ("Arm", "Shoulder"),  # shoulder
        ("ForeArm", "Arm"),  # elbow
        ("Hand", "ForeArm"),  # wrist
    )
]


def _parent_name(name: str) -> str:
    return name.replace("LeftHipJoint", "LHipJoint").replace("RightHipJoint", "RHipJoint")


@pytest.fixture(scope="module")
def generic():
    return load_generic_model()


@pytest.mark.parametrize("body_name", ["john", "mary"])
def test_scaled_joints_equal_the_skin_skeleton(generic, body_name):
    body = builtin_body(body_name)
    maps = segment_maps(generic.skeleton, body.skeleton)
    gs, ss = generic.skeleton, body.skeleton
    for joint, parent in CHECKED_JOINTS:
        parent = _parent_name(parent)
        mapped = maps.apply(gs.heads[[gs.index(joint)]], np.array([maps.names.index(parent)]))
        np.testing.assert_allclose(mapped[0], ss.heads[ss.index(joint)], atol=1e-6, err_msg=joint)
        # and the joint's own segment map takes its head onto the skin head
        own = maps.apply(gs.heads[[gs.index(joint)]], np.array([maps.names.index(joint)]))
        np.testing.assert_allclose(own[0], ss.heads[ss.index(joint)], atol=1e-6, err_msg=joint)


def test_maps_are_rotation_times_axis_scale(generic):
    body = builtin_body("john")
    maps = segment_maps(generic.skeleton, body.skeleton)
    rot = maps.rotations
    np.testing.assert_allclose(
        np.einsum("jab,jcb->jac", rot, rot), np.tile(np.eye(3), (31, 1, 1)), atol=1e-12
    )
    assert np.all(np.linalg.det(rot) > 0.999999)
    # the axis of each generic segment is stretched by LS/LC and turned onto the skin axis
    g_axis = maps.generic_frames[:, :, 0]
    s_axis = maps.skin_frames[:, :, 0]
    np.testing.assert_allclose(
        np.einsum("jab,jb->ja", maps.linear, g_axis), s_axis * maps.axial_scale[:, None], atol=1e-12
    )
    # upper arm: generic arms hang down, MakeHuman's are in an A-pose: the map turns the arm out
    arm = maps.names.index("LeftArm")
    assert g_axis[arm, 2] < -0.95 and s_axis[arm, 0] > 0.5


def test_cross_scale_override_and_errors(generic):
    body = builtin_body("john")
    maps = segment_maps(generic.skeleton, body.skeleton, {"LeftUpLeg": 0.8})
    assert maps.cross_scale[maps.names.index("LeftUpLeg")] == 0.8
    with pytest.raises(InputError, match="unknown segment 'Tail'"):
        segment_maps(generic.skeleton, body.skeleton, {"Tail": 1.0})
    with pytest.raises(InputError, match="positive"):
        segment_maps(generic.skeleton, body.skeleton, {"LeftUpLeg": -1.0})


def test_missing_joint_is_named(generic):
    skin = builtin_body("john").skeleton
    keep = [i for i, n in enumerate(skin.names) if n != "LThumb"]
    short = Skeleton(
        tuple(skin.names[i] for i in keep),
        np.array([keep.index(p) if p >= 0 else -1 for p in skin.parents[keep]], dtype=np.int32),
        skin.heads[keep],
        skin.tails[keep],
    )
    with pytest.raises(InputError, match="LThumb"):
        match_skeletons(generic.skeleton, short)
    corr = match_skeletons(short, skin)
    assert corr.extra_skin_joints == ("LThumb",)


def test_bone_placement_on_john_with_digit_maps(generic):
    """Bone vertices inside the skin after steps 1-4 (before any correction): the digit maps
    place phalanges on MakeHuman's finger joints; they must beat segment maps alone."""
    body = builtin_body("john")
    placement = place_generic_model(generic, body)
    verts = np.concatenate([b.vertices for b in generic.bones])
    bodies = [b.body for b in generic.bones for _ in range(len(b.vertices))]
    inside = points_inside(body.vertices, body.faces, placement.apply_body_points(verts, bodies))
    segment_only = dataclasses.replace(
        placement, body_map={b: s for b, s in generic.body_segment.items()}
    )
    inside_segments = points_inside(
        body.vertices, body.faces, segment_only.apply_body_points(verts, bodies)
    )
    assert inside.mean() > inside_segments.mean() + 0.1
    assert inside.mean() >= 0.90, inside.mean()
