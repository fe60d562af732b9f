"""Mesh volumes (`scenes.mesh_volume`) against trimesh on the real skin and bones."""

import numpy as np
import trimesh

from scenes.body import builtin_body
from scenes.generic_model import load_generic_model
from scenes.mesh_volume import mesh_volume, mesh_volumes, part_volumes


def test_skin_volume_matches_trimesh_and_frames_match_one_mesh():
    body = builtin_body("john")
    ref = trimesh.Trimesh(body.vertices, body.faces, process=False).volume
    assert abs(mesh_volume(body.vertices, body.faces) - ref) < 1e-9 * abs(ref) + 1e-12
    # Frames: the same mesh moved, then scaled by 2 in every direction (volume x 8).
    frames = np.stack([body.vertices + [0.5, -1.0, 2.0], 2.0 * body.vertices])
    vols = mesh_volumes(frames, body.faces)
    assert vols.shape == (2,)
    np.testing.assert_allclose(vols, [ref, 8.0 * ref], rtol=1e-9)
    # Reversed winding: negative volume.
    assert mesh_volume(body.vertices, body.faces[:, ::-1]) < 0.0


def test_part_volumes_do_not_depend_on_where_open_parts_sit():
    bones = load_generic_model().bones[:6]
    verts = np.concatenate([b.vertices for b in bones])
    offsets = np.cumsum([0] + [len(b.vertices) for b in bones])
    faces = np.concatenate([b.faces + o for b, o in zip(bones, offsets[:-1], strict=True)])
    vols = part_volumes(verts, faces, offsets)
    moved = part_volumes(verts + [3.0, -2.0, 1.0], faces, offsets)
    np.testing.assert_allclose(moved, vols, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(vols, [b.volume for b in bones], rtol=1e-9, atol=1e-15)
