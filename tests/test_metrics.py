"""Deformation metrics (`sim.metrics`) on analytic cases and on the built-in body `john`.

Meshes come from trimesh's primitives (sphere, box, cylinder) and MakeHuman's skin; motions are
exact rigid motions or scalings. Tolerances: 1e-9 for exact arithmetic in float64; 1e-3 where
Warp's float32 winding-number test decides sample points; a few percent where a sampled grid
or a polygonal mesh approximates a smooth shape (stated at each check).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from scenes.body import builtin_body
from sim import metrics as M
from sim.baselines import axis_angle_matrix, bone_axis, pose_joint_rotation

EXACT = 1e-9


@pytest.fixture(scope="module")
def john():
    return builtin_body("john")


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    return axis_angle_matrix(rng.normal(size=3), rng.uniform(0.3, 3.0))


def _rigid_clip(rest: np.ndarray, n_frames: int, rng: np.random.Generator):
    """A smooth rigid trajectory: rotation about a fixed random axis growing with time plus a
    quadratic translation. Returns points (F, V, 3), R (F, 3, 3), t (F, 3)."""
    axis = rng.normal(size=3)
    rots = np.stack([axis_angle_matrix(axis, 0.2 * f + 0.1 * f * f) for f in range(n_frames)])
    trans = np.array([[0.1 * f, -0.05 * f * f, 0.3 + 0.02 * f] for f in range(n_frames)])
    points = np.einsum("fab,vb->fva", rots, rest) + trans[:, None, :]
    return points, rots, trans


# --- volume, strain, flips on rigid motions and scalings --------------------------------------


def test_volume_matches_trimesh_and_ball():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.2)
    vol = M.mesh_volumes(sphere.vertices, sphere.faces)
    assert vol.shape == (1,)
    assert abs(vol[0] - sphere.volume) <= EXACT * sphere.volume
    # The polygonal sphere is inscribed: slightly less than the ball, by under 1%.
    ball = 4.0 / 3.0 * math.pi * 0.2**3
    assert 0.99 * ball < vol[0] < ball


def test_rigid_motion_keeps_volume_strain_and_normals(john):
    rng = np.random.default_rng(7)
    rest = john.vertices
    points, rots, _ = _rigid_clip(rest, 6, rng)
    ratios = M.volume_ratios(points, rest, john.faces)
    assert np.max(np.abs(ratios - 1.0)) < EXACT
    dev = M.volume_deviation(points, rest, john.faces)
    assert dev["mean_abs_dev"] < EXACT and dev["max_abs_dev"] < EXACT
    strain = M.edge_strain(points, rest, john.faces)
    assert strain["rms"] < EXACT and strain["p99"] < EXACT

    n_joints = len(john.skeleton.names)
    seg_rots = np.repeat(rots[:, None], n_joints, axis=1)
    tri_seg = M.dominant_triangle_segments(john.faces, john.lbs_indices, john.lbs_weights)
    ref = M.segment_reference_normals(rest, john.faces, seg_rots, tri_seg)
    flips = M.flipped_fraction(points, john.faces, ref, rest_points=rest)
    assert flips == {"fraction": 0.0, "max_frame": 0.0}
    # Reference = the same frames (e.g. LBS in place of ours): nothing flipped either.
    same = M.flipped_fraction(points, john.faces, M.triangle_normals(points, john.faces))
    assert same["fraction"] == 0.0


def test_uniform_scale_gives_cubed_volume_and_uniform_strain(john):
    rest = john.vertices
    centre = np.array([0.3, -0.2, 0.9])
    scales = np.array([0.5, 0.9, 1.0, 1.3, 2.0])
    points = centre + scales[:, None, None] * (rest - centre)
    ratios = M.volume_ratios(points, rest, john.faces)
    np.testing.assert_allclose(ratios, scales**3, rtol=EXACT)
    dev = M.volume_deviation(points, rest, john.faces)
    assert dev["max_abs_dev"] == pytest.approx(2.0**3 - 1.0, rel=EXACT)
    assert dev["mean_abs_dev"] == pytest.approx(np.mean(np.abs(scales**3 - 1.0)), rel=EXACT)
    strains = M.edge_strains(points, rest, john.faces)
    np.testing.assert_allclose(
        strains, np.broadcast_to((scales - 1.0)[:, None], strains.shape), atol=EXACT
    )
    one = M.edge_strain(points[3], rest, john.faces)  # s = 1.3 alone
    assert one["rms"] == pytest.approx(0.3, rel=EXACT)
    assert one["p99"] == pytest.approx(0.3, rel=EXACT)


def test_unique_edges_of_closed_mesh():
    box = trimesh.creation.box()
    edges = M.unique_edges(box.faces)
    # Closed triangle mesh: E = 3T / 2; Euler V - E + T = 2.
    assert len(edges) == 3 * len(box.faces) // 2
    assert len(box.vertices) - len(edges) + len(box.faces) == 2
    assert np.all(edges[:, 0] < edges[:, 1])


def test_flips_counted_on_a_fan():
    """Hexagon fan around a centre vertex; moving the centre to (2, 0) reverses exactly the two
    triangles whose outer edge faces it (edge normals at +-30 deg: 2 cos 30 > cos 30)."""
    angles = np.radians(np.arange(6) * 60.0)
    rim = np.stack([np.cos(angles), np.sin(angles), np.zeros(6)], axis=1)
    rest = np.vstack([[0.0, 0.0, 0.0], rim])
    faces = np.array([[0, 1 + k, 1 + (k + 1) % 6] for k in range(6)])
    moved = rest.copy()
    moved[0] = [2.0, 0.0, 0.0]
    ref = M.triangle_normals(rest, faces)[0]
    result = M.flipped_fraction(np.stack([rest, moved]), faces, ref)
    assert result["max_frame"] == pytest.approx(2.0 / 6.0, abs=EXACT)
    assert result["fraction"] == pytest.approx(1.0 / 6.0, abs=EXACT)


def test_dominant_segments(john):
    seg = M.dominant_vertex_segments(john.lbs_indices, john.lbs_weights)
    dense = john.lbs_dense()
    assert np.all(dense[np.arange(len(seg)), seg] == dense.max(axis=1))
    tri = M.dominant_triangle_segments(john.faces, john.lbs_indices, john.lbs_weights)
    summed = dense[john.faces].sum(axis=1)
    np.testing.assert_allclose(summed[np.arange(len(tri)), tri], summed.max(axis=1), atol=1e-6)


# --- joint regions ----------------------------------------------------------------------------


def test_region_volume_of_a_sphere_inside_the_ball():
    centre = np.array([0.1, -0.2, 1.0])
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    verts = sphere.vertices + centre
    vol = M.region_volume(verts, sphere.faces, centre, radius=0.1)
    # Grid sampling (5 mm cells, ~33,500 samples): within 2% of the enclosed volume.
    assert vol == pytest.approx(sphere.volume, rel=0.02)


def test_region_volume_of_a_half_space_cut():
    """A large box whose top face lies d = 4 cm above the ball centre: the ball minus a cap of
    height R - d, V = 4/3 pi R^3 - pi h^2 (3R - h) / 3."""
    radius, d = 0.1, 0.04
    centre = np.array([0.0, 0.0, 0.0])
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    verts = box.vertices - [0.0, 0.0, 0.5 - d]
    h = radius - d
    expected = 4.0 / 3.0 * math.pi * radius**3 - math.pi * h * h * (3.0 * radius - h) / 3.0
    vol = M.region_volume(verts, box.faces, centre, radius=radius)
    assert vol == pytest.approx(expected, rel=0.01)

    rng = np.random.default_rng(3)
    rot, shift = _random_rotation(rng), rng.normal(size=3)
    moved = verts @ rot.T + shift
    ratio = M.joint_region_ratio(
        moved, verts, box.faces, centre @ rot.T + shift, centre, radius=radius, rotation=rot
    )
    assert ratio == pytest.approx(1.0, abs=1e-3)


def test_limb_triangles_pick_the_leg(john):
    tri_seg = M.dominant_triangle_segments(john.faces, john.lbs_indices, john.lbs_weights)
    leg = M.limb_triangles(john.skeleton, "LeftUpLeg", tri_seg)
    names = {john.skeleton.names[s] for s in np.unique(tri_seg[leg])}
    assert names <= {"LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"}
    assert {"LeftUpLeg", "LeftLeg", "LeftFoot"} <= names
    # The leg's triangles lie on the left (+X) side.
    assert np.all(john.vertices[john.faces[leg]][..., 0].mean(axis=1) > 0.0)


def test_limb_mask_keeps_the_rest_region_volumes(john):
    """The open limb (its boundary > 20 cm away) gives the same inside samples as the closed
    skin at rest (the masks only matter when a pose brings the torso into the ball)."""
    sk = john.skeleton
    tri_seg = M.dominant_triangle_segments(john.faces, john.lbs_indices, john.lbs_weights)
    for name in ("LeftLeg", "RightForeArm"):
        j = sk.index(name)
        limb = M.limb_triangles(sk, int(sk.parents[j]), tri_seg)
        whole = M.region_volume(john.vertices, john.faces, sk.heads[j])
        masked = M.region_volume(john.vertices, john.faces, sk.heads[j], triangle_mask=limb)
        # A knee or elbow region holds 0.5-3 L of the 4.2 L ball.
        assert 0.5e-3 < whole < 3e-3, name
        assert masked == pytest.approx(whole, rel=1e-3), name


def test_flexion_and_twist_angles(john):
    sk = john.skeleton
    axis = bone_axis(sk, "LeftForeArm")
    rot, _ = pose_joint_rotation(sk, "LeftHand", axis, math.radians(90.0))
    hand, arm = sk.index("LeftHand"), sk.index("LeftForeArm")
    assert M.twist_angles(rot[None], hand, arm, axis)[0] == pytest.approx(math.pi / 2, abs=EXACT)
    assert M.relative_rotation_angles(rot[None], hand, arm)[0] == pytest.approx(
        math.pi / 2, abs=EXACT
    )
    # A swing about a perpendicular axis has no twist.
    perp = np.cross(axis, [0.0, 0.0, 1.0])
    swing, _ = pose_joint_rotation(sk, "LeftHand", perp, math.radians(40.0))
    assert M.twist_angles(swing[None], hand, arm, axis)[0] == pytest.approx(0.0, abs=EXACT)
    assert M.relative_rotation_angles(swing[None], hand, arm)[0] == pytest.approx(
        math.radians(40.0), abs=EXACT
    )


# --- cross-sections ---------------------------------------------------------------------------


def _polygon_area(radius: float, sections: int) -> float:
    return 0.5 * sections * radius * radius * math.sin(2.0 * math.pi / sections)


def test_cross_section_of_a_prism():
    radius, sections = 0.03, 32
    cyl = trimesh.creation.cylinder(radius=radius, height=0.4, sections=sections)
    expected = _polygon_area(radius, sections)
    origin = np.array([0.0, 0.0, 0.05])
    z = np.array([0.0, 0.0, 1.0])
    assert M.cross_section_area(cyl.vertices, cyl.faces, origin, z) == pytest.approx(
        expected, rel=EXACT
    )
    assert M.cross_section_area(cyl.vertices, cyl.faces, origin, -z) == pytest.approx(
        expected, rel=EXACT
    )
    # An oblique plane (30 deg) through a prism: area / cos(30 deg), exactly.
    tilted = axis_angle_matrix([1.0, 0.0, 0.0], math.radians(30.0)) @ z
    assert M.cross_section_area(cyl.vertices, cyl.faces, origin, tilted) == pytest.approx(
        expected / math.cos(math.radians(30.0)), rel=EXACT
    )
    # The plane misses the prism, or the origin lies outside every loop: 0.
    assert M.cross_section_area(cyl.vertices, cyl.faces, [0, 0, 1.0], z) == 0.0
    assert M.cross_section_area(cyl.vertices, cyl.faces, [0.1, 0, 0.05], z) == 0.0


def test_cross_section_counts_only_the_loop_around_the_origin():
    radius, sections = 0.03, 24
    a = trimesh.creation.cylinder(radius=radius, height=0.4, sections=sections)
    b = trimesh.creation.cylinder(radius=2 * radius, height=0.4, sections=sections)
    verts = np.vstack([a.vertices, b.vertices + [0.3, 0.0, 0.0]])
    faces = np.vstack([a.faces, b.faces + len(a.vertices)])
    z = np.array([0.0, 0.0, 1.0])
    small = M.cross_section_area(verts, faces, [0.0, 0.0, 0.0], z)
    big = M.cross_section_area(verts, faces, [0.3, 0.0, 0.0], z)
    assert small == pytest.approx(_polygon_area(radius, sections), rel=EXACT)
    assert big == pytest.approx(_polygon_area(2 * radius, sections), rel=EXACT)
    # Masking away the first cylinder's triangles leaves nothing around the origin.
    mask = np.arange(len(faces)) >= len(a.faces)
    assert M.cross_section_area(verts, faces, [0.0, 0.0, 0.0], z, triangle_mask=mask) == 0.0


def test_cross_section_through_vertices():
    """An icosphere cut at its equator, where vertices lie exactly on the plane: the section
    is the inscribed polygon, within 1% of pi r^2."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    assert np.any(sphere.vertices[:, 2] == 0.0)
    area = M.cross_section_area(sphere.vertices, sphere.faces, [0, 0, 0], [0, 0, 1])
    assert area == pytest.approx(math.pi * 0.05**2, rel=0.01)
    assert area < math.pi * 0.05**2


def test_wrist_section_of_john_is_kept_by_a_rigid_motion(john):
    sk = john.skeleton
    hand, axis = sk.heads[sk.index("LeftHand")], bone_axis(sk, "LeftForeArm")
    rest_area = M.cross_section_area(john.vertices, john.faces, hand, axis)
    # A wrist is a few cm across: 10-30 cm^2.
    assert 10e-4 < rest_area < 30e-4
    rng = np.random.default_rng(11)
    rot, shift = _random_rotation(rng), rng.normal(size=3)
    moved = john.vertices @ rot.T + shift
    ratio = M.cross_section_ratio(
        moved, john.vertices, john.faces, rot @ hand + shift, rot @ axis, hand, axis
    )
    assert ratio == pytest.approx(1.0, abs=EXACT)


# --- jitter, anchors, times -------------------------------------------------------------------


def test_jitter_of_rigid_motion_equals_the_bones(john):
    rng = np.random.default_rng(5)
    points, rots, trans = _rigid_clip(john.vertices, 8, rng)
    n_joints = len(john.skeleton.names)
    seg_rots = np.repeat(rots[:, None], n_joints, axis=1)
    seg_trans = np.repeat(trans[:, None], n_joints, axis=1)
    vseg = M.dominant_vertex_segments(john.lbs_indices, john.lbs_weights)
    bones = M.rigid_reference_points(john.vertices, vseg, seg_rots, seg_trans)
    jitter = M.temporal_jitter(points, bones)
    assert jitter["skin"] > 0.01
    assert jitter["ratio"] == pytest.approx(1.0, abs=EXACT)
    # Pure translation: every point, joint heads included, has the same second difference.
    moved = john.vertices + trans[:, None, :]
    heads = john.skeleton.heads + trans[:, None, :]
    jitter = M.temporal_jitter(moved, heads)
    # t_f = (0.1 f, -0.05 f^2, 0.3 + 0.02 f): second difference (0, -0.1, 0) m / frame^2.
    assert jitter["skin"] == pytest.approx(0.1, rel=EXACT)
    assert jitter["bones"] == pytest.approx(0.1, rel=EXACT)
    assert jitter["ratio"] == pytest.approx(1.0, abs=EXACT)
    still = np.broadcast_to(john.vertices, (4, *john.vertices.shape))
    assert M.temporal_jitter(still, still)["ratio"] == 1.0


def test_jitter_of_white_noise():
    """Still points plus i.i.d. noise of std s per coordinate: E|p[f+1] - 2p[f] + p[f-1]|^2 =
    3 (1 + 4 + 1) s^2, so the RMS second difference is sqrt(18) s (within 2%, 144,000 samples)."""
    rng = np.random.default_rng(1)
    sigma = 0.002
    base = rng.uniform(-1.0, 1.0, size=(3000, 3))
    noisy = base + rng.normal(scale=sigma, size=(50, 3000, 3))
    assert M.second_difference_rms(noisy) == pytest.approx(math.sqrt(18.0) * sigma, rel=0.02)
    jitter = M.temporal_jitter(noisy, np.broadcast_to(base, noisy.shape))
    assert jitter["bones"] == 0.0 and jitter["ratio"] == math.inf
    with pytest.raises(ValueError, match="at least 3 frames"):
        M.second_difference_rms(noisy[:2])


def test_anchor_residual_and_frame_time():
    rng = np.random.default_rng(2)
    anchored = rng.normal(size=(4, 100, 3))
    offset = np.array([0.0, 0.003, 0.004])  # 5 mm
    res = M.anchor_residual(anchored + offset, anchored)
    assert res["rms"] == pytest.approx(0.005, rel=EXACT)
    assert res["max"] == pytest.approx(0.005, rel=EXACT)
    points = anchored.copy()
    points[2, 7] += [0.0, 0.0, 0.02]
    res = M.anchor_residual(points, anchored)
    assert res["max"] == pytest.approx(0.02, rel=EXACT)
    assert res["rms"] == pytest.approx(0.02 / math.sqrt(400), rel=EXACT)
    with pytest.raises(ValueError, match="differ in shape"):
        M.anchor_residual(points[:, :50], anchored)

    times = M.frame_time([0.003, 0.001, 0.002, 0.010])
    assert times == pytest.approx({"median_ms": 2.5, "mean_ms": 4.0, "max_ms": 10.0})
    with pytest.raises(ValueError, match="finite seconds"):
        M.frame_time([0.001, -1.0])


# --- one run ------------------------------------------------------------------------------------


def test_run_metrics_of_a_rigid_clip(john):
    rng = np.random.default_rng(9)
    points, rots, trans = _rigid_clip(john.vertices, 4, rng)
    n_joints = len(john.skeleton.names)
    seg_rots = np.repeat(rots[:, None], n_joints, axis=1)
    seg_trans = np.repeat(trans[:, None], n_joints, axis=1)
    out = M.run_metrics(
        points,
        john.vertices,
        john.faces,
        john.skeleton,
        seg_rots,
        seg_trans,
        john.lbs_indices,
        john.lbs_weights,
        anchored=points,
        frame_seconds=np.full(4, 0.002),
    )
    assert all(isinstance(v, float) for v in out.values())
    for key in (
        "volume_mean_abs_dev",
        "volume_max_abs_dev",
        "strain_rms",
        "strain_p99",
        "flipped_fraction",
        "flipped_max_frame",
        "anchor_residual_rms",
        "anchor_residual_max",
    ):
        assert out[key] == pytest.approx(0.0, abs=EXACT), key
    for key in M.JOINT_REGIONS:
        # Same grid carried rigidly; float32 winding numbers may flip a boundary sample.
        assert out[f"{key}_region_ratio"] == pytest.approx(1.0, abs=1e-3), key
    for key in M.WRISTS:
        assert out[f"{key}_section_ratio"] == pytest.approx(1.0, abs=EXACT), key
    assert out["jitter_ratio"] == pytest.approx(1.0, abs=EXACT)
    assert out["frame_median_ms"] == pytest.approx(2.0)


def test_frame_blocks_change_no_result(john, monkeypatch):
    """The clip-wide metrics work FRAME_BLOCK frames at a time: with blocks of 3 frames (7
    frames: blocks of 3, 3 and 1) every metric equals its value in one block, for float64
    points and for float32 ones (a Deformer's, converted block by block)."""
    rng = np.random.default_rng(3)
    rest = john.vertices
    points = rest[None] + 0.004 * rng.normal(size=(7, *rest.shape))
    anchored = points + 0.001 * rng.normal(size=points.shape)
    ref = M.triangle_normals(rest, john.faces)[0]

    def every_metric(pts):
        return [
            M.mesh_volumes(pts, john.faces),
            M.edge_strains(pts, rest, john.faces),
            M.edge_strain(pts, rest, john.faces)["p99"],
            M.triangle_normals(pts, john.faces),
            M.flipped_fraction(pts, john.faces, ref, rest_points=rest)["fraction"],
            M.second_difference_rms(pts),
            M.anchor_residual(pts, anchored)["rms"],
        ]

    monkeypatch.setattr(M, "FRAME_BLOCK", 1000)
    whole = every_metric(points)
    as_float32 = every_metric(points.astype(np.float32))
    monkeypatch.setattr(M, "FRAME_BLOCK", 3)
    for blocked, one in zip(every_metric(points), whole, strict=True):
        np.testing.assert_allclose(blocked, one, rtol=1e-12, atol=0.0)
    for blocked, one in zip(every_metric(points.astype(np.float32)), as_float32, strict=True):
        np.testing.assert_allclose(blocked, one, rtol=1e-12, atol=0.0)
    assert whole[4] > 0.0 and whole[6] > 0.0  # the noise flips triangles and leaves residuals
