"""Layer metrics on analytic cases with known answers, then on the real walk."""

import numpy as np
import pytest
import trimesh

from sim.layer_metrics import (
    FoldReference,
    interior_edges,
    layer_rows,
    outside_depths,
    self_intersections,
    sharp_folds,
)


def box_mesh(size: float = 0.2):
    box = trimesh.creation.box(extents=(size, size, size))
    return np.asarray(box.vertices), np.asarray(box.faces)


def test_sphere_inside_and_partly_outside_a_box():
    skin, faces = box_mesh(0.2)  # faces at +-0.1
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    inside = np.asarray(sphere.vertices)
    assert np.all(outside_depths(skin, faces, inside) == 0.0)
    shifted = inside + [0.08, 0.0, 0.0]  # pokes 0.03 m out of the x = 0.1 face
    depth = outside_depths(skin, faces, shifted)
    expected = np.maximum(shifted[:, 0] - 0.1, 0.0)
    clear = np.abs(shifted[:, 0] - 0.1) > 1e-4
    assert np.allclose(depth[clear], expected[clear], atol=1e-5)
    assert depth.max() == pytest.approx(0.03, abs=1e-5)


def test_a_point_inside_two_overlapping_sheets_is_inside():
    a = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    b = a.copy()
    b.apply_translation([0.12, 0.0, 0.0])
    both = trimesh.util.concatenate([a, b])
    points = np.array([[0.06, 0.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    depth = outside_depths(both.vertices, both.faces, points)
    assert depth[0] == 0.0 and depth[1] == 0.0  # covered twice, and once
    assert depth[2] == pytest.approx(0.5 - 0.22, abs=2e-3)


def test_self_intersections_of_overlapping_and_separate_closed_meshes():
    a = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    assert self_intersections(a.vertices, a.faces) == 0
    far = a.copy()
    far.apply_translation([0.25, 0.0, 0.0])
    apart = trimesh.util.concatenate([a, far])
    assert self_intersections(apart.vertices, apart.faces) == 0
    near = a.copy()
    near.apply_translation([0.15, 0.0, 0.0])
    overlap = trimesh.util.concatenate([a, near])
    count = self_intersections(overlap.vertices, overlap.faces)
    # the intersection is a circle of radius sqrt(0.1^2 - 0.075^2) = 6.6 cm: many pairs
    assert count > 20
    ring = np.abs(overlap.triangles_center[:, 0] - 0.075) < 0.03
    assert count <= ring.sum() ** 2


def strip(n: int = 20, width: float = 0.05, length: float = 0.2):
    """A flat strip of n x 1 quads along x (2 triangles each), in the plane z = 0."""
    xs = np.linspace(0.0, length, n + 1)
    verts = np.array([[x, y, 0.0] for x in xs for y in (0.0, width)])
    faces = []
    for i in range(n):
        a, b, c, d = 2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3
        faces += [[a, c, b], [b, c, d]]
    return verts, np.array(faces)


def bend(verts: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The strip bent about the y axis: the segment after column i turns by angles[i]."""
    out = verts.copy()
    cols = len(verts) // 2
    heading, x, z = 0.0, 0.0, 0.0
    step = verts[2, 0] - verts[0, 0]
    for i in range(cols):
        out[2 * i, [0, 2]] = out[2 * i + 1, [0, 2]] = (x, z)
        heading += angles[i] if i < len(angles) else 0.0
        x, z = x + step * np.cos(heading), z + step * np.sin(heading)
    return out


def test_sharp_fold_counts_a_crease_and_not_a_smooth_bend():
    verts, faces = strip()
    ref = FoldReference.from_rest(verts, faces)
    edges, _ = interior_edges(faces)
    assert len(edges) == 3 * 20 - 1 - 20  # 59 interior edges, 20 rungs + 19 + 20 diagonals
    cols = len(verts) // 2
    sharp = np.zeros(cols)
    sharp[10] = np.radians(90.0)
    share, folded = sharp_folds(bend(verts, sharp), faces, ref)
    rung = 0.05  # the crease is the rung at column 10, 5 cm long
    assert share == pytest.approx(rung / ref.rest_lengths.sum(), rel=1e-6)
    assert folded.sum() == 1
    smooth = np.zeros(cols)
    smooth[5:15] = np.radians(9.0)  # the same 90 degrees over 10 rungs
    share, folded = sharp_folds(bend(verts, smooth), faces, ref)
    assert share == 0.0 and not folded.any()


def test_layer_rows():
    assert list(layer_rows(5, 12)) == [0, 1, 2, 3, 4]
    rows = layer_rows(316, 12)
    assert len(rows) == 12 and rows[0] == 0 and rows[-1] == 315
    assert len(layer_rows(0)) == 0


def test_walk_layers_ours_against_lbs(john_walk_run):
    """On the real walk: the pressed muscles stay inside the anatomorph skin far better than
    the same (unpressed) muscles inside the LBS skin."""
    ours, lbs = john_walk_run
    assert ours["layer_frames"] == lbs["layer_frames"] > 0
    assert ours["muscle_outside_share_max"] < 0.25 * lbs["muscle_outside_share_max"]
    assert ours["muscle_outside_share_max"] <= 0.001
    assert ours["muscle_outside_max_m"] <= 0.010
    assert isinstance(ours["bone_outside_worst"], str)
    # the bone press: no bone comes further out of the skin than it was at rest (2 mm)
    assert ours["bone_outside_excess_max_m"] <= 0.002, ours["bone_outside_worst"]


@pytest.fixture(scope="module")
def john_walk_run(john_model):
    from scenes.mocap import WALK
    from sim.app.api import prepare_clip

    model = john_model
    clip = prepare_clip(model, WALK, frames="1:41")
    return clip.run(keep_points=False).metrics, clip.baseline("lbs", keep_points=False).metrics


def test_pressing_keeps_the_muscles_under_the_skin_of_a_bent_knee(john_model):
    """Knee at 140 degrees: the pressed muscles stay inside the anatomorph skin; without the
    press the same skin lets more of them through."""
    from sim.app.rom import pose_motion, select_poses
    from sim.deformer import Deformer, SimParams

    model = john_model
    rot, trans = pose_motion(model.skeleton, select_poses("knee_flexion_140")[0])
    pressed = Deformer(model).step(rot, trans)
    loose = Deformer(model, SimParams(press_muscles=False)).step(rot, trans)
    assert np.array_equal(pressed.skin_points, loose.skin_points)  # the press moves muscles only
    depth_in = outside_depths(pressed.skin_points, model.skin_faces, pressed.muscle_points)
    depth_out = outside_depths(pressed.skin_points, model.skin_faces, loose.muscle_points)
    assert (depth_in > 0.002).mean() < 0.5 * (depth_out > 0.002).mean()
    assert (depth_in > 0.002).mean() < 0.002


def test_bone_excess_is_per_vertex_so_one_side_out_at_rest_hides_nothing():
    """A small sphere bone that pokes 4 mm out of one side of a cube skin at rest, carried to
    the opposite side: the same depth out by the bone's deepest vertex, but vertices that were
    12 mm inside at rest are now out, which is what the metric reports."""
    from sim.layer_metrics import LayerMeter

    skin = trimesh.creation.box(extents=(0.06, 0.06, 0.06)).subdivide().subdivide()
    bone = trimesh.creation.icosphere(subdivisions=3, radius=0.008)
    points = bone.vertices + (0.026, 0.0, 0.0)
    meter = LayerMeter(
        rest_skin=skin.vertices,
        faces=skin.faces,
        muscle_group=np.zeros(1, dtype=np.int64),
        group_names=("core",),
        bone_points=points,
        bone_of_point=np.zeros(len(points), dtype=np.int64),
        bone_names=("ball",),
        point_segment=np.zeros(len(points), dtype=np.int64),
    )
    still = np.eye(3)[None], np.zeros((1, 3))
    meter.add(skin.vertices, np.zeros((1, 3)), *still, frame=0)
    assert meter.frames[-1]["bone_outside_excess_max"] == pytest.approx(0.0, abs=1e-6)
    meter.add(skin.vertices, np.zeros((1, 3)), np.eye(3)[None], np.array([[-0.052, 0, 0]]), 1)
    assert meter.frames[-1]["bone_outside_excess_max"] == pytest.approx(0.004, abs=5e-4)
    assert meter.result()["bone_outside_worst"] == "ball"


def test_the_bones_are_tested_between_their_vertices_too(john_model):
    """The sacrum is coarse (faces 1-3 cm across): the meter tests points on its faces, at
    most `BONE_TEST_SPACING` from one another, not only its 192 vertices."""
    from sim.layer_metrics import BONE_TEST_SPACING, layer_meter_for

    meter = layer_meter_for(john_model)
    sacrum = john_model.bone_names.index("sacrum_geom_1")
    offsets = np.asarray(john_model.bone_vertex_offsets)
    tested = meter._bone_rows[meter.bone_of_point[meter._bone_rows] == sacrum]
    vertices = (tested >= offsets[sacrum]) & (tested < offsets[sacrum + 1])
    assert np.count_nonzero(~vertices) > 4 * np.count_nonzero(vertices) > 0
    # every tested point of the sacrum's face grid has another within two cells
    points = meter.bone_points[tested]
    gaps = np.linalg.norm(points[:, None] - points[None], axis=2)
    np.fill_diagonal(gaps, np.inf)
    assert gaps.min(axis=1).max() < 2.0 * np.sqrt(3.0) * BONE_TEST_SPACING


def test_a_muscle_edge_across_the_hole_of_a_ring_is_outside_in_its_middle():
    """Two muscle points inside a torus skin on opposite sides of its hole: both are inside,
    the middle of the edge joining them is 3 cm out (major radius 5 cm, tube radius 2 cm)."""
    from sim.layer_metrics import LayerMeter

    skin = trimesh.creation.torus(major_radius=0.05, minor_radius=0.02, major_sections=64)
    muscle = np.array([[0.05, 0.0, 0.0], [-0.05, 0.0, 0.0]])
    common = dict(
        rest_skin=skin.vertices,
        faces=skin.faces,
        muscle_group=np.zeros(2, dtype=np.int64),
        group_names=("across",),
        bone_points=np.zeros((0, 3)),
        bone_of_point=np.zeros(0, dtype=np.int64),
        bone_names=(),
        point_segment=np.zeros(0, dtype=np.int64),
    )
    still = np.eye(3)[None], np.zeros((1, 3))
    for edges, deepest, share in ((None, 0.0, 0.0), (np.array([[0, 1]]), 0.03, 1 / 3)):
        meter = LayerMeter(**common, muscle_edges=edges)
        meter.add(skin.vertices, muscle, *still, frame=0)
        assert meter.frames[-1]["muscle_outside_max"] == pytest.approx(deepest, abs=2e-4)
        assert meter.frames[-1]["muscle_outside_share"] == pytest.approx(share)
