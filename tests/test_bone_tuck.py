"""The bone tuck (fitting.bone_tuck): bones end at least the margin under the skin, smoothly."""

import numpy as np
import trimesh

from fitting.bone_tuck import TUCK_SLOPE, mesh_edges, spread_push, tuck_bones
from scenes.inside import signed_distance


def test_spread_push_falls_off_linearly_along_a_chain():
    # a chain of 11 vertices 1 cm apart; vertex 5 needs 3 cm, vertex 0 needs 0.5 cm
    edges = np.stack([np.arange(10), np.arange(1, 11)], axis=1)
    lengths = np.full(10, 0.01)
    need = np.zeros(11)
    need[5], need[0] = 0.03, 0.005
    push = spread_push(need, edges, lengths, slope=0.5)
    expected = np.maximum(0.03 - 0.005 * np.abs(np.arange(11) - 5), 0.005 - 0.005 * np.arange(11))
    np.testing.assert_allclose(push, np.maximum(expected, 0.0), atol=1e-12)


def test_a_sphere_poking_out_of_a_box_is_tucked_under_it_and_bends_smoothly():
    skin = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    # a 2 cm sphere whose top reaches 1 cm out of the box's +z face
    bone = trimesh.creation.icosphere(subdivisions=4, radius=0.02)
    bone.apply_translation([0.0, 0.0, 0.09])
    margin = 0.002
    assert signed_distance(skin.vertices, skin.faces, bone.vertices).max() > 0.009
    moved, report = tuck_bones(
        bone.vertices,
        bone.faces,
        np.array([0, len(bone.vertices)]),
        ["ball"],
        skin.vertices,
        skin.faces,
        margin=margin,
    )
    depth = signed_distance(skin.vertices, skin.faces, moved)
    assert depth.max() <= -margin + 1e-4, depth.max()
    assert report["max_outside_before_m"] > 0.009 and report["max_outside_after_m"] == 0.0
    assert report["shallow_after"] == 0 and report["bones"]["ball"]["vertices_moved"] > 0
    shift = np.linalg.norm(moved - bone.vertices, axis=1)
    # what lies further along the sphere from the shallow cap (z > 0.098, within 66 degrees of
    # the top) than the largest push can reach stays where it was
    reach = report["bones"]["ball"]["max_push_m"] / TUCK_SLOPE
    from_top = np.arccos(np.clip((bone.vertices[:, 2] - 0.09) / 0.02, -1.0, 1.0)) * 0.02
    far = from_top > np.arccos(0.4) * 0.02 + reach
    assert far.any() and np.all(shift[far] == 0.0)
    # smooth: along every edge the push changes by at most the slope times the edge's length
    # (plus what the later rounds add, which are far smaller)
    edges = mesh_edges(bone.faces)
    lengths = np.linalg.norm(bone.vertices[edges[:, 0]] - bone.vertices[edges[:, 1]], axis=1)
    step = np.abs(shift[edges[:, 0]] - shift[edges[:, 1]])
    assert np.all(step <= TUCK_SLOPE * lengths * 1.5 + 1e-4)


def test_a_bone_deep_inside_is_left_alone():
    skin = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    bone = trimesh.creation.icosphere(subdivisions=2, radius=0.02)
    moved, report = tuck_bones(
        bone.vertices,
        bone.faces,
        np.array([0, len(bone.vertices)]),
        ["ball"],
        skin.vertices,
        skin.faces,
    )
    np.testing.assert_array_equal(moved, bone.vertices)
    assert report["shallow_before"] == 0 and report["bones"] == {}


def test_fitted_bones_lie_under_the_skin(john_model):
    """On the real fit every bone vertex is inside the skin (winding number, an independent
    check) and the tuck reports what it moved: the skull, the jaw and the femurs among them."""
    depth = signed_distance(
        john_model.skin_vertices, john_model.skin_faces, john_model.bone_vertices
    )
    assert depth.max() < 0.0, depth.max()
    report = john_model.metadata["bone_tuck"]
    assert report["max_outside_before_m"] > 0.005 and report["max_outside_after_m"] == 0.0
    assert report["shallow_after"] <= 0.001 * len(depth)
    assert {"hat_skull", "hat_jaw", "r_femur"} <= set(report["bones"])


def _grooved_box(depth: float = 0.03, half_width: float = 0.03) -> trimesh.Trimesh:
    """A 0.2 m box whose top (z = 0.1) has a V-groove along y, `depth` deep at x = 0."""
    skin = trimesh.creation.box(extents=(0.2, 0.2, 0.2)).subdivide_to_size(0.005)
    v = skin.vertices.copy()
    top = np.isclose(v[:, 2], 0.1)
    v[top, 2] -= depth * np.maximum(0.0, 1.0 - np.abs(v[top, 0]) / half_width)
    return trimesh.Trimesh(v, skin.faces, process=False)


def test_a_coarse_bone_whose_faces_cross_a_groove_is_tucked_between_its_vertices():
    """A flat box bone with 10 cm faces: every vertex lies under the skin, but the middle of its
    top spans a groove and stands out of it; the points on its faces are tucked too."""
    from fitting.surface_samples import points_on_faces, triangle_samples

    skin = _grooved_box()
    bone = trimesh.creation.box(extents=(0.1, 0.05, 0.01))
    bone.apply_translation([0.0, 0.0, 0.085])
    margin = 0.002
    assert signed_distance(skin.vertices, skin.faces, bone.vertices).max() < -0.005
    face, weights = triangle_samples(bone.vertices, bone.faces, 0.003)
    on_faces = points_on_faces(bone.vertices, bone.faces, face, weights)
    assert signed_distance(skin.vertices, skin.faces, on_faces).max() > 0.01
    moved, report = tuck_bones(
        bone.vertices,
        bone.faces,
        np.array([0, len(bone.vertices)]),
        ["plate"],
        skin.vertices,
        skin.faces,
        margin=margin,
    )
    assert report["face_points_max_outside_before_m"] > 0.01
    tucked = points_on_faces(moved, bone.faces, face, weights)
    after = signed_distance(skin.vertices, skin.faces, tucked)
    assert after.max() <= -margin + 5e-4, after.max()
    assert report["face_points_max_outside_after_m"] == 0.0
    assert report["face_points_shallow_bones"] == {}
    assert signed_distance(skin.vertices, skin.faces, moved).max() <= -margin + 5e-4
