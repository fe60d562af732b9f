"""LBS / DQS baselines (`sim.baselines`, usd-core `UsdSkel.SkinPoints`) against hand-computed
skinning on a two-bone cylinder, the known LBS collapse under twist, and the real body `john`
(rest pose, elbow at 120 deg, hand twisted 90 deg, the CMU walk retargeted).

USD skins float32 points: positions agree with float64 hand computation to 1e-6 m.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from scenes.body import Body, builtin_body
from scenes.mocap import WALK
from scenes.skeleton import Skeleton
from sim import metrics as M
from sim.baselines import (
    UsdSkinner,
    axis_angle_matrix,
    bone_axis,
    dqs_points,
    flexion_axis,
    hinge_axis,
    lbs_points,
    pose_joint_rotation,
    rest_flexion,
    retargeted_to_segment_motion,
    subtree,
)
from sim.retarget import load_motion

#: float32 skinning vs float64 reference, metres.
POINT_TOL = 1e-6
RADIUS = 0.05
LENGTH = 1.0


@pytest.fixture(scope="module")
def john():
    return builtin_body("john")


@pytest.fixture(scope="module")
def walk(john):
    return load_motion(WALK, john.skeleton, frames=(1, 61))


def _cylinder(n_rings: int = 21, n_around: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Side-surface points of a cylinder along +z from 0 to LENGTH, rings (n_rings, n_around),
    and its quad strips as triangles."""
    z = np.linspace(0.0, LENGTH, n_rings)
    a = np.linspace(0.0, 2.0 * math.pi, n_around, endpoint=False)
    pts = np.stack(
        [
            np.broadcast_to(RADIUS * np.cos(a), (n_rings, n_around)),
            np.broadcast_to(RADIUS * np.sin(a), (n_rings, n_around)),
            np.broadcast_to(z[:, None], (n_rings, n_around)),
        ],
        axis=-1,
    ).reshape(-1, 3)
    ring, k = np.meshgrid(np.arange(n_rings - 1), np.arange(n_around), indexing="ij")
    v00 = ring * n_around + k
    v01 = ring * n_around + (k + 1) % n_around
    v10, v11 = v00 + n_around, v01 + n_around
    tris = np.concatenate(
        [np.stack([v00, v01, v11], -1).reshape(-1, 3), np.stack([v00, v11, v10], -1).reshape(-1, 3)]
    )
    return pts, tris.astype(np.int32)


def _two_bone_body(weights_of_z) -> Body:
    """A Body: the cylinder, bone 0 from z = 0 to 0.5, bone 1 from 0.5 to 1, each vertex
    weighted (1 - w, w) between them with w = weights_of_z(z)."""
    pts, tris = _cylinder()
    skeleton = Skeleton(
        ("lower", "upper"),
        np.array([-1, 0], dtype=np.int32),
        np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]]),
        np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 1.0]]),
    )
    w1 = weights_of_z(pts[:, 2]).astype(np.float32)
    weights = np.stack([1.0 - w1, w1], axis=1).astype(np.float32)
    indices = np.tile(np.array([0, 1], dtype=np.int32), (len(pts), 1))
    return Body("cylinder", pts, tris, skeleton, indices, weights)


def _smooth_weights(z: np.ndarray) -> np.ndarray:
    s = np.clip((z - 0.35) / 0.3, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def test_lbs_matches_hand_computed_lbs_on_two_bones():
    body = _two_bone_body(_smooth_weights)
    rng = np.random.default_rng(4)
    n_frames = 3
    rots = np.stack(
        [
            [axis_angle_matrix(rng.normal(size=3), rng.uniform(0.2, 2.5)) for _ in range(2)]
            for _ in range(n_frames)
        ]
    )
    trans = rng.normal(scale=0.3, size=(n_frames, 2, 3))
    got = lbs_points(body, rots, trans)
    assert got.shape == (n_frames, len(body.vertices), 3) and got.dtype == np.float64
    w = body.lbs_weights.astype(np.float64)
    moved = np.einsum("fjab,vb->fjva", rots, body.vertices) + trans[:, :, None, :]  # (F, 2, V, 3)
    expected = w[None, :, 0, None] * moved[:, 0] + w[None, :, 1, None] * moved[:, 1]
    assert np.abs(got - expected).max() < POINT_TOL
    # One frame in, one frame out.
    single = lbs_points(body, rots[1], trans[1])
    assert single.shape == body.vertices.shape
    assert np.abs(single - expected[1]).max() < POINT_TOL
    # Where one bone has all the weight, DQS is that bone's rigid motion too.
    dqs = dqs_points(body, rots, trans)
    rigid0 = body.lbs_weights[:, 1] == 0.0
    rigid1 = body.lbs_weights[:, 0] == 0.0
    assert rigid0.sum() > 50 and rigid1.sum() > 50
    assert np.abs(dqs[:, rigid0] - moved[:, 0][:, rigid0]).max() < POINT_TOL
    assert np.abs(dqs[:, rigid1] - moved[:, 1][:, rigid1]).max() < POINT_TOL


@pytest.mark.parametrize("phi_deg", [60.0, 120.0, 170.0, 180.0])
def test_lbs_collapses_under_a_half_weighted_twist(phi_deg):
    """Bone 1 twisted by phi about the cylinder's axis; the middle ring, weighted 50/50, shrinks
    to RADIUS |cos(phi / 2)| under LBS and keeps RADIUS under DQS."""
    body = _two_bone_body(lambda z: np.where(z < 0.45, 0.0, np.where(z > 0.55, 1.0, 0.5)))
    rots, trans = pose_joint_rotation(
        body.skeleton, "upper", [0.0, 0.0, 1.0], math.radians(phi_deg)
    )
    middle = np.abs(body.vertices[:, 2] - 0.5) < 1e-9
    assert middle.sum() == 16
    lbs = lbs_points(body, rots, trans)
    radius = np.linalg.norm(lbs[middle, :2], axis=1)
    expected = RADIUS * abs(math.cos(math.radians(phi_deg) / 2.0))
    assert np.abs(radius - expected).max() < POINT_TOL
    assert np.abs(lbs[middle, 2] - 0.5).max() < POINT_TOL
    if phi_deg < 180.0:  # at exactly 180 deg the DQS blend's rotation sense is a tie
        dqs = dqs_points(body, rots, trans)
        radius = np.linalg.norm(dqs[middle, :2], axis=1)
        assert np.abs(radius - RADIUS).max() < POINT_TOL
        # ... and turns the ring by half the twist.
        ang = np.arctan2(dqs[middle, 1], dqs[middle, 0]) - np.arctan2(
            body.vertices[middle, 1], body.vertices[middle, 0]
        )
        ang = np.angle(np.exp(1j * ang))
        assert np.abs(ang - math.radians(phi_deg) / 2.0).max() < 1e-5


def test_skinner_rejects_bad_input(john):
    skinner = UsdSkinner(john.vertices, john.lbs_indices, john.lbs_weights)
    eye = np.broadcast_to(np.eye(3), (31, 3, 3))
    with pytest.raises(ValueError, match="translations"):
        skinner.skin(eye, np.zeros((30, 3)))
    with pytest.raises(ValueError, match="only 5 transforms"):
        skinner.skin(eye[:5], np.zeros((5, 3)))
    with pytest.raises(ValueError, match="method"):
        UsdSkinner(john.vertices, john.lbs_indices, john.lbs_weights, method="cubic")
    with pytest.raises(TypeError, match="Body or a FittedModel"):
        lbs_points(object(), eye, np.zeros((31, 3)))


# --- poses --------------------------------------------------------------------------------------


def test_pose_joint_rotation_turns_the_subtree_about_the_head(john):
    sk = john.skeleton
    axis = hinge_axis(sk, "LeftForeArm", (0.0, -1.0, 0.0))
    rots, trans = pose_joint_rotation(sk, "LeftForeArm", axis, math.radians(30.0))
    moving = subtree(sk, "LeftForeArm")
    assert [sk.names[i] for i in np.flatnonzero(moving)] == [
        "LeftForeArm",
        "LeftHand",
        "LeftFingerBase",
        "LeftHandIndex1",
        "LThumb",
    ]
    assert np.all(rots[~moving] == np.eye(3)) and np.all(trans[~moving] == 0.0)
    elbow = sk.heads[sk.index("LeftForeArm")]
    np.testing.assert_allclose(
        rots[sk.index("LeftForeArm")] @ elbow + trans[sk.index("LeftForeArm")], elbow, atol=1e-12
    )
    # The forearm swings by 30 deg toward the front (-Y), staying in the plane of fore and -Y.
    fore = bone_axis(sk, "LeftForeArm")
    now = rots[sk.index("LeftForeArm")] @ fore
    assert math.degrees(math.acos(np.clip(now @ fore, -1, 1))) == pytest.approx(30.0)
    assert now[1] < fore[1] and abs(now @ axis) < 1e-12


def test_flexion_axis_bends_the_elbow(john):
    sk = john.skeleton
    rest = rest_flexion(sk, "LeftForeArm")
    assert 30.0 < math.degrees(rest) < 60.0  # MakeHuman's A-pose has bent elbows
    rots, _ = pose_joint_rotation(
        sk, "LeftForeArm", flexion_axis(sk, "LeftForeArm"), math.radians(120.0) - rest
    )
    upper, fore = bone_axis(sk, "LeftArm"), bone_axis(sk, "LeftForeArm")
    now = rots[sk.index("LeftForeArm")] @ fore
    assert math.degrees(math.acos(upper @ now)) == pytest.approx(120.0)
    with pytest.raises(ValueError, match="no parent"):
        flexion_axis(sk, "Hips")


def test_retargeted_motion_as_segment_motion(walk):
    rots, trans = retargeted_to_segment_motion(walk)
    assert rots.shape == (60, 31, 3, 3) and trans.shape == (60, 31, 3)
    heads = walk.skeleton.heads
    moved_heads = np.einsum("fjab,jb->fja", rots, heads) + trans
    np.testing.assert_allclose(moved_heads, walk.positions(), atol=1e-12)
    # A child's head rides on its parent segment as well (connected skeleton).
    parents = walk.skeleton.parents
    child = np.arange(1, 31)
    via_parent = (
        np.einsum("fjab,jb->fja", rots[:, parents[child]], heads[child]) + trans[:, parents[child]]
    )
    np.testing.assert_allclose(via_parent, walk.positions()[:, child], atol=1e-9)


# --- the real body --------------------------------------------------------------------------------


def test_rest_pose_gives_the_rest_skin(john):
    eye = np.broadcast_to(np.eye(3), (2, 31, 3, 3))
    zero = np.zeros((2, 31, 3))
    for fn in (lbs_points, dqs_points):
        out = fn(john, eye, zero)
        assert np.abs(out - john.vertices).max() < POINT_TOL, fn.__name__


def _finite_metrics(out: dict[str, float], allow_nan: tuple[str, ...]) -> None:
    for key, value in out.items():
        if key in allow_nan:
            assert math.isnan(value), key
        else:
            assert math.isfinite(value), key


NO_CLIP = (
    "jitter_skin",
    "jitter_bones",
    "jitter_ratio",
    "anchor_residual_rms",
    "anchor_residual_max",
    "frame_median_ms",
    "frame_mean_ms",
)


@pytest.fixture(scope="module")
def elbow_120(john):
    sk = john.skeleton
    # 120 deg between upper arm and forearm (the rest pose already bends the elbow ~47 deg).
    angle = math.radians(120.0) - rest_flexion(sk, "LeftForeArm")
    rots, trans = pose_joint_rotation(sk, "LeftForeArm", flexion_axis(sk, "LeftForeArm"), angle)
    return rots[None], trans[None]


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_elbow_at_120_degrees(john, elbow_120, method):
    rots, trans = elbow_120
    points = (lbs_points if method == "lbs" else dqs_points)(john, rots, trans)
    out = M.run_metrics(
        points,
        john.vertices,
        john.faces,
        john.skeleton,
        rots,
        trans,
        john.lbs_indices,
        john.lbs_weights,
    )
    _finite_metrics(out, NO_CLIP)
    # The classic joint collapse: the skin within 10 cm of the elbow loses volume (measured
    # 0.81 for LBS, 0.84 for DQS); the right arm and the legs do not move.
    assert 0.6 < out["elbow_left_region_ratio"] < 0.9
    for key in ("elbow_right_region_ratio", "knee_left_region_ratio", "knee_right_region_ratio"):
        assert out[key] == pytest.approx(1.0, abs=1e-3), key
    assert out["wrist_left_section_ratio"] == pytest.approx(1.0, abs=1e-6)
    assert out["volume_max_abs_dev"] < 0.02


def test_hand_twist_candy_wrapper(john):
    """Hand twisted 90 deg about the forearm axis: LBS keeps about cos^2(45 deg) = 1/2 of the
    wrist section (measured 0.52), DQS nearly all of it (measured 0.96)."""
    sk = john.skeleton
    rots, trans = pose_joint_rotation(
        sk, "LeftHand", bone_axis(sk, "LeftForeArm"), math.radians(90.0)
    )
    hand, axis = sk.heads[sk.index("LeftHand")], bone_axis(sk, "LeftForeArm")
    tri_seg = M.dominant_triangle_segments(john.faces, john.lbs_indices, john.lbs_weights)
    limb = M.limb_triangles(sk, "LeftForeArm", tri_seg)
    ratios = {}
    for fn in (lbs_points, dqs_points):
        points = fn(john, rots, trans)
        ratios[fn.__name__] = M.cross_section_ratio(
            points, john.vertices, john.faces, hand, axis, hand, axis, limb
        )
    assert 0.35 < ratios["lbs_points"] < 0.7
    assert ratios["dqs_points"] > 0.9


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_walk_clip_metrics(john, walk, method):
    rots, trans = retargeted_to_segment_motion(walk)
    points = (lbs_points if method == "lbs" else dqs_points)(john, rots, trans)
    assert points.shape == (60, len(john.vertices), 3)
    out = M.run_metrics(
        points,
        john.vertices,
        john.faces,
        john.skeleton,
        rots,
        trans,
        john.lbs_indices,
        john.lbs_weights,
        frame_seconds=np.full(60, 1e-3),
    )
    _finite_metrics(out, ("anchor_residual_rms", "anchor_residual_max"))
    # Skinning follows the bones: its jitter is the bones' to within 5%.
    assert out["jitter_ratio"] == pytest.approx(1.0, abs=0.05)
    assert out["volume_max_abs_dev"] < 0.05
