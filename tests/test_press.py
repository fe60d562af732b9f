"""The muscle press that follows the skin (`sim.press_kernels.press_tracked`) on a sphere whose
answer is known, and on the real body in the deepest poses."""

import numpy as np
import pytest
import trimesh


def _arr(values, dtype):
    import warp as wp

    return wp.array(np.ascontiguousarray(values), dtype=dtype, device="cpu")


def _skin_on_device(skin, faces):
    """The skin (V, 3) and its faces (F, 3) as Warp arrays, its vertex-to-face CSR pair, its
    vertex normals (`sim.press_kernels.vertex_normals`) and its triangles' cross products:
    (points, flat faces, face offsets, vertex faces, normals, crosses)."""
    import warp as wp

    from sim.deform_model import csr
    from sim.press_kernels import face_cross, vertex_normals

    skin32 = _arr(np.asarray(skin, np.float32), wp.vec3)
    flat = _arr(np.asarray(faces, np.int32).ravel(), wp.int32)
    corners = np.asarray(faces).ravel()
    rows = np.repeat(np.arange(len(faces)), 3)
    offsets, face_ids, _ = csr(corners, rows, np.zeros(len(rows)), len(skin))
    face_offsets, vertex_faces = _arr(offsets, wp.int32), _arr(face_ids, wp.int32)
    normals = wp.empty(len(skin), dtype=wp.vec3, device="cpu")
    crosses = wp.empty(len(faces), dtype=wp.vec3, device="cpu")
    wp.launch(face_cross, len(faces), inputs=[skin32, flat], outputs=[crosses], device="cpu")
    wp.launch(
        vertex_normals,
        len(skin),
        inputs=[crosses, face_offsets, vertex_faces],
        outputs=[normals],
        device="cpu",
    )
    return skin32, flat, face_offsets, vertex_faces, normals, crosses


def press(
    skin, faces, points, start, rest_distance, clearance=0.003, steps=8, slack=0.005, near=0.015
):
    """Run `press_tracked` once; returns the pressed points and the tracked vertices."""
    import warp as wp

    from sim.deform_model import vertex_neighbours
    from sim.press_kernels import press_tracked

    arr = _arr
    skin32, flat, face_offsets, vertex_faces, normals, crosses = _skin_on_device(skin, faces)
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
            crosses,
            face_offsets,
            vertex_faces,
            arr(np.full(n, -1, np.int32), wp.int32),
            arr(np.full(n, clearance, np.float32), float),
            arr(np.asarray(rest_distance, np.float32), float),
            mesh.id,
            slack,
            near,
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


def test_a_triangle_folded_over_does_not_push_a_point_out_through_it():
    """One triangle of the skin around the tracked vertex turned over, as the skin of a crease
    folds (its normal now points into the body): a point 2 cm under that vertex stays where it
    is. Pressed under the folded triangle's plane it would go 2 cm out of the skin."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    faces = np.array(sphere.faces)
    turned = np.flatnonzero((faces == 0).any(axis=1))[0]
    faces[turned] = faces[turned][::-1]
    point = sphere.vertices[:1] * 0.98
    pressed, nearest = press(sphere.vertices, faces, point, [0], [0.02])
    assert nearest[0] == 0
    np.testing.assert_allclose(pressed, point, atol=1e-6)


@pytest.mark.parametrize("pose", ["hip_flexion_110", "sit", "squat", "arms_overhead"])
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


def test_the_squat_keeps_the_thigh_bone_under_the_skin(john_model):
    """John's squat: the skin anchored to the thigh muscles whose action lines cut across the
    bent knee went up to 15 cm from its skinning and opened the thigh over the femur (8.3 mm
    of bone out); with the offsets cut to `offset_limit` (10 cm) no femur vertex is more than
    2 mm further out than at rest (1.4 mm)."""
    from sim.app.rom import pose_motion, select_poses
    from sim.deformer import Deformer
    from sim.layer_metrics import outside_depths

    model = john_model
    squat = select_poses("squat")[0]
    deformer = Deformer(model)
    for share in np.linspace(0.0, 1.0, 7):
        rot, trans = pose_motion(model.skeleton, squat, share)
        state = deformer.step(rot, trans)
    offsets = np.asarray(model.bone_vertex_offsets)
    for name in ("r_femur", "l_femur"):
        b = model.bone_names.index(name)
        rest = np.asarray(model.bone_vertices)[offsets[b] : offsets[b + 1]]
        seg = model.bone_segments[b]
        moved = rest @ rot[seg].T + trans[seg]
        before = outside_depths(model.skin_vertices, model.skin_faces, rest)
        now = outside_depths(state.skin_points, model.skin_faces, moved)
        assert (now - before).max() < 0.002, (name, (now - before).max())


def bone_press(
    skin,
    faces,
    points,
    normals,
    clearance,
    facing=0.3,
    reach=0.03,
    flip_normals=False,
    outside_facing=0.0,
    testing=None,
    tracked=None,
):
    """Run the bone press once on `skin` (identity motion): the pushed skin (V, 3) and which
    bone points asked for a push (P,). With `flip_normals` the skin's vertex normals are turned
    inward, as in a tight crease; `testing=` (P,): the points tested (default all).
    `tracked=` a dict of start (P,) vertices, rest_depth (P,), near, slack and steps: the first,
    tracked pass (`bone_press_tracked`) instead, whose tracked vertices are then
    tracked["nearest"]."""
    import warp as wp

    from sim.deform_model import vertex_neighbours
    from sim.press_kernels import apply_push, bone_press_requests, bone_press_tracked

    arr = _arr
    skin32, flat, face_offsets, vertex_faces, skin_normals, _ = _skin_on_device(skin, faces)
    if flip_normals:
        skin_normals = arr(-skin_normals.numpy(), wp.vec3)
    mesh = wp.Mesh(points=skin32, indices=flat)
    push = wp.zeros(len(skin), dtype=float, device="cpu")
    n = len(points)
    asking = wp.zeros(n, dtype=wp.int32, device="cpu")
    moved = [
        arr(np.asarray(points, np.float32), wp.vec3),
        arr(np.asarray(normals, np.float32), wp.vec3),
        arr(np.zeros(n, np.int32), wp.int32),
        arr(np.eye(3, dtype=np.float32)[None], wp.mat33),
        arr(np.zeros((1, 3), np.float32), wp.vec3),
        arr(np.full(n, clearance, np.float32), float),
    ]
    if tracked is None:
        kernel = bone_press_requests
        inputs = [*moved, skin_normals, flat, mesh.id, reach, facing, outside_facing]
        inputs.append(
            arr(
                np.ones(n, np.int32) if testing is None else np.asarray(testing, np.int32), wp.int32
            )
        )
    else:
        offsets, neighbours = vertex_neighbours(faces, len(skin))
        nearest = arr(np.asarray(tracked["start"], np.int32), wp.int32)
        kernel = bone_press_tracked
        inputs = [
            *moved,
            arr(np.asarray(tracked["rest_depth"], np.float32), float),
            skin32,
            skin_normals,
            flat,
            arr(offsets, wp.int32),
            arr(neighbours, wp.int32),
            face_offsets,
            vertex_faces,
            mesh.id,
            reach,
            facing,
            outside_facing,
            tracked["near"],
            tracked["slack"],
            tracked["steps"],
            nearest,
        ]
    wp.launch(kernel, n, inputs=inputs, outputs=[push, asking], device="cpu")
    if tracked is not None:
        tracked["nearest"] = nearest.numpy()
    wp.launch(
        apply_push, len(skin), inputs=[skin_normals, push], outputs=[push, skin32], device="cpu"
    )
    assert not push.numpy().any()  # the pushes are used up for the next frame
    return skin32.numpy().astype(np.float64), asking.numpy()


def test_bone_press_pushes_the_skin_out_over_a_bone_that_comes_through():
    """A sphere of skin (10 cm), a bone point 5 mm outside it at the top and one deep inside:
    the faces over the first are pushed out until it is about its clearance (1 mm) inside;
    nothing else moves; a bone point facing away from the skin it is near (the other side of a
    crease) pushes nothing; one whose normal is turned sideways pushes only once it is out."""
    from scenes.inside import signed_distance

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    top = np.array([[0.0, 0.0, 0.105]])
    up = np.array([[0.0, 0.0, 1.0]])
    deep = np.array([[0.0, 0.0, 0.02]])
    pushed, asked = bone_press(
        sphere.vertices, sphere.faces, np.vstack([top, deep]), np.vstack([up, up]), 0.001
    )
    np.testing.assert_array_equal(asked, [1, 0])
    depth = -signed_distance(pushed, sphere.faces, top)[0]
    assert 0.0007 <= depth <= 0.003, depth
    moved = np.linalg.norm(pushed - sphere.vertices, axis=1) > 1e-7
    assert 1 <= moved.sum() <= 6
    assert np.all(sphere.vertices[moved, 2] > 0.095)
    # Facing away: outside, it pushes nothing but asks to be looked at again (second pass);
    # 0.5 mm inside (closer than its clearance), it neither pushes nor asks.
    shallow = np.array([[0.0, 0.0, 0.0995]])
    away, asked = bone_press(
        sphere.vertices, sphere.faces, np.vstack([top, shallow]), -np.vstack([up, up]), 0.001
    )
    np.testing.assert_allclose(away, sphere.vertices, atol=1e-7)
    np.testing.assert_array_equal(asked, [1, 0])
    # Over a sharp feature the bone's normal turns sideways (cosine 0.15 with the way out):
    # outside, the point still pushes; 0.5 mm inside, it neither pushes nor asks.
    tilted = np.array([[np.sqrt(1.0 - 0.15**2), 0.0, 0.15]])
    pushed, asked = bone_press(sphere.vertices, sphere.faces, top, tilted, 0.001)
    assert asked[0] == 1 and -signed_distance(pushed, sphere.faces, top)[0] >= 0.0007
    kept, asked = bone_press(sphere.vertices, sphere.faces, shallow, tilted, 0.001)
    np.testing.assert_allclose(kept, sphere.vertices, atol=1e-7)
    assert not asked.any()
    # a point left out of the pass (the second pass tests only those that asked) pushes nothing
    untested, asked = bone_press(sphere.vertices, sphere.faces, top, up, 0.001, testing=[0])
    np.testing.assert_allclose(untested, sphere.vertices, atol=1e-7)
    assert not asked.any()


def test_bone_press_asks_rays_where_the_skin_normal_says_the_bone_is_out():
    """The skin's interpolated normals turned inward (as they turn in the armpit's crease) say
    that a bone point 5 mm inside a sphere of skin is 5 mm outside; rays show it inside, and it
    pushes nothing. Trusting the normals pushed that skin 6 mm out, every frame, in mary's run."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    inside = np.array([[0.0, 0.0, 0.095]])
    pushed, _ = bone_press(
        sphere.vertices, sphere.faces, inside, [[0.0, 0.0, -1.0]], 0.001, flip_normals=True
    )
    np.testing.assert_allclose(pushed, sphere.vertices, atol=1e-7)


def test_closest_on_triangle_matches_trimesh():
    """`closest_on_triangle`'s barycentric weights give the closest point of a triangle to a
    point, in every Voronoi region (corners, edges, face; a degenerate triangle too), as
    trimesh's closest point does."""
    import warp as wp

    from sim.press_kernels import closest_on_triangle

    @wp.kernel
    def closest(tri: wp.array[wp.vec3], points: wp.array[wp.vec3], out: wp.array[wp.vec3]):
        i = wp.tid()
        a, b, c = tri[3 * i], tri[3 * i + 1], tri[3 * i + 2]
        w = closest_on_triangle(points[i], a, b, c)
        out[i] = w[0] * a + w[1] * b + w[2] * c

    rng = np.random.default_rng(3)
    triangles = rng.normal(size=(2000, 3, 3))
    triangles[0] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]  # zero area
    points = 2.0 * rng.normal(size=(2000, 3))
    out = wp.empty(len(points), dtype=wp.vec3, device="cpu")
    wp.launch(
        closest,
        len(points),
        inputs=[_arr(triangles.reshape(-1, 3), wp.vec3), _arr(points, wp.vec3)],
        outputs=[out],
        device="cpu",
    )
    ours = np.linalg.norm(out.numpy() - points, axis=1)
    reference = np.linalg.norm(trimesh.triangles.closest_point(triangles, points) - points, axis=1)
    np.testing.assert_allclose(ours[1:], reference[1:], atol=1e-5)
    assert ours[0] >= reference[0] - 1e-6  # a corner of the degenerate one: no nearer


def test_the_tracked_bone_press_pushes_as_the_bvh_pass_does():
    """The tracked first pass (`bone_press_tracked`) on a sphere of skin (10 cm), each bone
    point's walk starting a few rings from its skin: a point 5 mm outside, one 0.5 mm inside
    (within its clearance) and one 2 cm deep push as `bone_press_requests` pushes, and each
    walk ends at the vertex nearest its point. A walk that cannot reach its skin (no steps,
    started on the far side) asks the BVH and pushes all the same."""
    from scipy.spatial import cKDTree

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    up = np.array([0.0, 0.0, 1.0])
    points = np.array([[0.0, 0.0, 0.105], [0.0, 0.0, 0.0995], [0.0, 0.0, 0.08]])
    normals = np.tile(up, (3, 1))
    top = int(np.argmax(sphere.vertices[:, 2]))
    ring = np.flatnonzero(np.abs(sphere.vertices[:, 2] - 0.092) < 0.004)[0]  # 3-4 rings down
    rest_depth = [0.0, 0.0, 0.02]
    expected, expected_asked = bone_press(sphere.vertices, sphere.faces, points, normals, 0.001)
    assert expected_asked[0] == 1 and not np.allclose(expected, sphere.vertices)
    tracked = dict(start=[ring] * 3, rest_depth=rest_depth, near=0.0025, slack=0.01, steps=8)
    pushed, asked = bone_press(
        sphere.vertices, sphere.faces, points, normals, 0.001, tracked=tracked
    )
    np.testing.assert_allclose(pushed, expected, atol=1e-7)
    np.testing.assert_array_equal(asked, expected_asked)
    np.testing.assert_array_equal(tracked["nearest"], cKDTree(sphere.vertices).query(points)[1])
    assert tracked["nearest"][0] == top
    bottom = int(np.argmin(sphere.vertices[:, 2]))
    lost = dict(start=[bottom] * 3, rest_depth=rest_depth, near=0.0025, slack=0.01, steps=0)
    pushed, asked = bone_press(sphere.vertices, sphere.faces, points, normals, 0.001, tracked=lost)
    np.testing.assert_allclose(pushed, expected, atol=1e-7)
    np.testing.assert_array_equal(asked, expected_asked)


def test_spread_push_reaches_one_ring_further_at_half_height():
    """The bone press's pushes spread over the skin's edges (CSR): a vertex's push is the
    largest of its own and half of each neighbour's, so a 4 mm push at one end of a chain
    of five vertices becomes 4, 2, 1, 0.5, 0.25 mm after four spreads, and never shrinks."""
    import warp as wp

    from sim.press_kernels import spread_push

    offsets = np.array([0, 1, 3, 5, 7, 8], np.int32)
    neighbours = np.array([1, 0, 2, 1, 3, 2, 4, 3], np.int32)
    push = wp.array(np.array([0.004, 0.0, 0.0, 0.0, 0.001], np.float32), dtype=float)
    out = wp.empty(5, dtype=float)
    for _ in range(4):
        wp.launch(
            spread_push,
            5,
            inputs=[
                wp.array(offsets, dtype=wp.int32),
                wp.array(neighbours, dtype=wp.int32),
                push,
                0.5,
            ],
            outputs=[out],
        )
        push, out = out, push
    np.testing.assert_allclose(push.numpy(), [0.004, 0.002, 0.001, 0.0005, 0.001], rtol=1e-6)


def test_a_long_muscle_edge_across_the_inside_of_a_ring_is_pressed_in_its_middle():
    """A thin muscle (rings of 3 points, 1 mm round) along the core circle of a torus skin
    (major radius 5 cm, tube 2 cm), its two rings 120 degrees apart: every point inside, the
    straight band between the rings 5 mm out of the skin's inner side in its middle. One pass
    of `edge_pushes` and `apply_edge_pushes` moves the rings' points alike along the skin's
    normal there, so the band's middle ends under the skin and every point stays inside; with
    a `min_length` longer than the band nothing moves."""
    import warp as wp

    from sim.deform_model import muscle_mesh_edges, vertex_neighbours
    from sim.layer_metrics import outside_depths
    from sim.press_kernels import apply_edge_pushes, edge_pushes

    torus = trimesh.creation.torus(
        major_radius=0.05, minor_radius=0.02, major_sections=96, minor_sections=32
    )
    skin, faces = np.asarray(torus.vertices), np.asarray(torus.faces)
    angles = np.radians([-90.0, -60.0, 60.0, 90.0])  # origin, ring 0, ring 1, insertion
    core = np.stack([0.05 * np.cos(angles), 0.05 * np.sin(angles), np.zeros(4)], axis=1)
    around = 0.001 * np.stack(
        [np.cos(2 * np.pi * np.arange(3) / 3), np.zeros(3), np.sin(2 * np.pi * np.arange(3) / 3)],
        axis=1,
    )
    muscle = np.concatenate([core[:1], core[1] + around, core[2] + around, core[3:]])
    middle = 0.5 * (core[1] + core[2])
    assert outside_depths(skin, faces, middle[None])[0] == pytest.approx(0.005, abs=3e-4)
    edges, point_offsets, point_slots = muscle_mesh_edges(1, 2, 3)
    skin32, flat, _, _, normals, _ = _skin_on_device(skin, faces)
    offsets, neighbours = vertex_neighbours(faces, len(skin))
    mesh = wp.Mesh(points=skin32, indices=flat)
    nearest = np.linalg.norm(muscle[:, None] - skin[None], axis=2).argmin(axis=1)
    before = _arr(muscle.astype(np.float32), wp.vec3)
    results = {}
    for min_length in (0.02, 0.1):
        pushes = wp.zeros(2 * len(edges), dtype=float)
        directions = wp.zeros(len(edges), dtype=wp.vec3)
        wp.launch(
            edge_pushes,
            len(edges),
            inputs=[
                before,
                skin32,
                normals,
                _arr(offsets, wp.int32),
                _arr(neighbours, wp.int32),
                _arr(np.full(8, 0.003, np.float32), float),
                _arr(nearest.astype(np.int32), wp.int32),
                _arr(edges.ravel(), wp.int32),
                8,
                min_length,
                64,
            ],
            outputs=[pushes, directions],
        )
        out = wp.zeros(8, dtype=wp.vec3)
        wp.launch(
            apply_edge_pushes,
            8,
            inputs=[
                before,
                pushes,
                directions,
                _arr(point_offsets, wp.int32),
                _arr(point_slots, wp.int32),
                skin32,
                normals,
                _arr(offsets, wp.int32),
                _arr(neighbours, wp.int32),
                _arr(nearest.astype(np.int32), wp.int32),
                mesh.id,
                64,
            ],
            outputs=[out],
        )
        results[min_length] = out.numpy().astype(np.float64)
    pressed = results[0.02]
    np.testing.assert_array_equal(pressed[[0, 7]], muscle[[0, 7]].astype(np.float32))
    push = pressed[1:7] - muscle[1:7]
    assert np.linalg.norm(push - push.mean(axis=0), axis=1).max() < 1e-3
    assert np.linalg.norm(push, axis=1).min() > 0.005  # 5 mm out + the 3 mm clearance
    assert np.all(outside_depths(skin, faces, pressed) == 0.0)
    band_middles = 0.5 * (pressed[1:4] + pressed[4:7])
    assert np.all(outside_depths(skin, faces, band_middles) == 0.0)
    np.testing.assert_allclose(results[0.1], muscle, atol=1e-7)
