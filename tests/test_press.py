"""The muscle press that follows the skin (`sim.press_kernels.press_tracked`) on a sphere whose
answer is known, and on the real body in the deepest poses."""

import numpy as np
import pytest
import trimesh


def press(skin, faces, points, start, rest_distance, clearance=0.003, steps=8, slack=0.005):
    """Run `press_tracked` once; returns the pressed points and the tracked vertices."""
    import warp as wp

    from sim.deform_model import csr, vertex_neighbours

    def arr(values, dtype):
        return wp.array(np.ascontiguousarray(values), dtype=dtype, device="cpu")

    from sim.press_kernels import press_tracked, vertex_normals

    skin32 = arr(np.asarray(skin, np.float32), wp.vec3)
    flat = arr(np.asarray(faces, np.int32).ravel(), wp.int32)
    corners = np.asarray(faces).ravel()
    rows = np.repeat(np.arange(len(faces)), 3)
    offsets, face_ids, _ = csr(corners, rows, np.zeros(len(rows)), len(skin))
    face_offsets, vertex_faces = arr(offsets, wp.int32), arr(face_ids, wp.int32)
    normals = wp.empty(len(skin), dtype=wp.vec3, device="cpu")
    wp.launch(
        vertex_normals,
        len(skin),
        inputs=[skin32, flat, face_offsets, vertex_faces],
        outputs=[normals],
        device="cpu",
    )
    offsets, neighbours = vertex_neighbours(faces, len(skin))
    mesh = wp.Mesh(points=skin32, indices=flat)
    n = len(points)
    nearest = arr(np.asarray(start, np.int32), wp.int32)
    out = arr(np.asarray(points, np.float32), wp.vec3)
    wp.launch(
        press_tracked,
        n,
        inputs=[
            skin32,
            normals,
            arr(offsets, wp.int32),
            arr(neighbours, wp.int32),
            flat,
            face_offsets,
            vertex_faces,
            arr(np.full(n, -1, np.int32), wp.int32),
            arr(np.full(n, clearance, np.float32), float),
            arr(np.asarray(rest_distance, np.float32), float),
            mesh.id,
            slack,
            1,
            steps,
        ],
        outputs=[nearest, out],
        device="cpu",
    )
    return out.numpy().astype(np.float64), nearest.numpy()


def test_a_point_the_skin_shrank_past_is_pressed_under_it():
    """Unit sphere skin shrunk to radius 0.9: points that were 5 cm deep are now 5 cm out;
    pressed, each lies its clearance under the new skin, along its own radius."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    rest = sphere.vertices[:40] * 0.95
    skin = sphere.vertices * 0.9
    pressed, nearest = press(skin, sphere.faces, rest, np.arange(40), np.full(40, 0.05))
    radius = np.linalg.norm(pressed, axis=1)
    assert np.all(radius < 0.9 - 0.003 + 1e-4)
    assert np.all(radius > 0.88)  # pressed flat under the skin, not pulled to the middle
    direction = pressed / radius[:, None]
    assert np.all(np.einsum("ij,ij->i", direction, sphere.vertices[:40]) > 0.999)
    assert np.array_equal(nearest, np.arange(40))


def test_the_tracked_vertex_walks_to_the_skin_that_slid_under_the_point():
    """The sphere turned 30 degrees under points that keep their place: each tracked vertex
    walks from where it was to the vertex now nearest, and a point left inside stays put."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    turn = trimesh.transformations.rotation_matrix(np.radians(30.0), [0, 0, 1])[:3, :3]
    skin = sphere.vertices @ turn.T
    points = sphere.vertices[:40] * 0.8  # 20 cm deep: no plane reaches them
    pressed, nearest = press(skin, sphere.faces, points, np.arange(40), np.full(40, 0.2))
    expected = np.argmin(np.linalg.norm(points[:, None] - skin[None], axis=2), axis=1)
    found = np.linalg.norm(points - skin[nearest], axis=1)
    best = np.linalg.norm(points - skin[expected], axis=1)
    assert np.allclose(found, best, atol=1e-6)
    assert np.allclose(pressed, points, atol=1e-6)


@pytest.mark.parametrize("pose", ["hip_flexion_110", "squat", "arms_overhead"])
def test_deep_poses_keep_the_muscles_under_the_skin(pose, john_model):
    """The real body ramped into a deep pose: few muscle points more than 2 mm out, none far."""
    from sim.app.rom import pose_motion, select_poses
    from sim.deformer import Deformer
    from sim.layer_metrics import outside_depths

    model = john_model
    chosen = select_poses(pose)[0]
    deformer = Deformer(model)
    for share in np.linspace(0.0, 1.0, 7):
        state = deformer.step(*pose_motion(model.skeleton, chosen, share))
    depth = outside_depths(state.skin_points, model.skin_faces, state.muscle_points)
    assert (depth > 0.002).mean() < 0.001
    assert depth.max() < 0.012
