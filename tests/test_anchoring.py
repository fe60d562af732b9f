"""Rest-time skin anchoring (paper §5) on the real fitted `john`: closest components against a
brute-force NumPy search, trilinear coordinates by Newton (inside and extrapolated), blending,
springs, the plain-array round trip. Tolerances are stated with each check."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fitting.anchoring import (
    KIND_BONE,
    KIND_MUSCLE,
    AnchorParams,
    Anchors,
    anchor_rectangles,
    compute_anchors,
    evaluate_anchors,
    joint_parts,
    muscle_surfaces,
    solve_trilinear,
    trilinear_eval,
)
from scenes.errors import InputError


@pytest.fixture(scope="module")
def model(john_model):
    return john_model


@pytest.fixture(scope="module")
def anchors(model):
    """The distance blend everywhere (the defaults give bone-only vertices the skin's weights
    on a built-in body, `test_bone_only_vertices_take_the_painted_skin_weights`, and the far
    skin of the pelvis and the thighs its skinning, `test_far_skin_gives_way_to_its_skinning`)."""
    return compute_anchors(model, AnchorParams(bone_weights="distance", far_skin=np.inf))


@pytest.fixture(scope="module")
def anchors1(model):
    return compute_anchors(
        model, AnchorParams(k_nearest=1, bone_weights="distance", far_skin=np.inf)
    )


def _rectangles(model, anchors):
    offsets = model.site_offsets
    return anchor_rectangles(
        model.slice_centres,
        model.slice_axes,
        model.sites[offsets[:-1]],
        model.sites[offsets[1:] - 1],
        anchors.min_box,
        anchors.end_box_fraction,
    )


def _point_triangle_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Exact distance from point p (3,) to triangles (T, 3, 3), NumPy: the least of the distance
    to the plane (where the projection is inside) and to the three edges."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    nn = np.einsum("ij,ij->i", n, n)
    ok = nn > 1e-30
    t = np.where(ok, np.einsum("ij,ij->i", p - a, n) / np.where(ok, nn, 1.0), 0.0)
    q = p - t[:, None] * n
    inside = ok.copy()
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(v - u, q - u), n) >= 0.0
    best = np.where(inside, np.linalg.norm(p - q, axis=1), np.inf)
    for u, v in ((a, b), (b, c), (c, a)):
        d = v - u
        s = np.clip(np.einsum("ij,ij->i", p - u, d) / np.maximum(np.sum(d * d, 1), 1e-30), 0, 1)
        best = np.minimum(best, np.linalg.norm(p - (u + s[:, None] * d), axis=1))
    return best


def test_trilinear_newton_recovers_coordinates_inside_and_outside():
    """Random twisted, tapered hexahedra; coordinates inside the box and extrapolated up to 3
    half-widths out and half a length beyond the ends: evaluate, solve back, same coordinates
    to 1e-9 and positions to 1e-12 m."""
    rng = np.random.default_rng(3)
    n = 2000
    c0 = rng.normal(scale=0.05, size=(n, 3))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    c1 = c0 + 0.06 * axis
    helper = np.cross(axis, rng.normal(size=(n, 3)))
    helper /= np.linalg.norm(helper, axis=1, keepdims=True)
    a0 = 0.012 * helper
    b0 = 0.008 * np.cross(axis, helper)
    twist = rng.uniform(-0.4, 0.4, size=(n, 1))
    a1 = 1.3 * (np.cos(twist) * a0 + np.sin(twist) * b0 * 1.5)
    b1 = 0.8 * (np.cos(twist) * b0 - np.sin(twist) * a0 / 1.5)
    uvw = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-0.5, 1.5, n)])
    x = trilinear_eval(uvw, c0, a0, b0, c1, a1, b1)
    got, ok = solve_trilinear(x, c0, a0, b0, c1, a1, b1)
    assert ok.all()
    assert np.abs(got - uvw).max() <= 1e-9
    assert np.abs(trilinear_eval(got, c0, a0, b0, c1, a1, b1) - x).max() <= 1e-12


def test_trilinear_solve_flags_folded_maps():
    """The far rectangle's first axis flipped to -0.5 times the near one's: the map folds at
    w = 2/3 (its Jacobian changes sign), so points beyond the fold are rejected and points
    before it accepted."""
    n = 50
    c0 = np.zeros((n, 3))
    c1 = np.tile([0.0, 0.0, 0.1], (n, 1))
    a0 = np.tile([0.01, 0.0, 0.0], (n, 1))
    b0 = np.tile([0.0, 0.01, 0.0], (n, 1))
    w = np.linspace(0.05, 0.95, n)
    uvw = np.column_stack([np.full(n, 0.5), np.full(n, -0.3), w])
    x = trilinear_eval(uvw, c0, a0, b0, c1, -0.5 * a0, b0)
    _, ok = solve_trilinear(x, c0, a0, b0, c1, -0.5 * a0, b0)
    assert ok[w < 0.6].all()
    assert not ok[w > 0.7].any()


def test_anchors_reproduce_the_rest_skin(model, anchors, anchors1):
    """Evaluated at rest (NumPy float64 reference), every vertex is where it was, to 1e-9 m; the
    weights are a partition of unity sorted by distance."""
    rects = _rectangles(model, anchors)
    for a in (anchors, anchors1):
        assert np.abs(evaluate_anchors(a, *rects) - model.skin_vertices).max() <= 1e-9
        assert np.allclose(a.weights.sum(axis=1), 1.0, atol=1e-12)
        assert (a.weights >= 0).all() and (a.weights <= 1).all()
        assert set(np.unique(a.kinds)) <= {KIND_BONE, KIND_MUSCLE}
        used = a.weights > 0
        d = np.where(used, a.distances, np.inf)
        assert (np.diff(d[:, :2], axis=1) >= -1e-7).all() or a.k_nearest == 1
    assert anchors1.k_nearest == 1 and (anchors1.weights == 1).all()
    muscle = (anchors1.kinds[:, 0] == KIND_MUSCLE).mean()
    assert 0.05 <= muscle <= 0.95, muscle


def test_blending_near_seams(anchors):
    """With 3 blended components, a good share of the vertices (those within blend_width of a
    seam) follow more than one, and their extra weights fall off with the distance gap."""
    used = (anchors.weights > 1e-12).sum(axis=1)
    assert 0.1 <= np.mean(used > 1) <= 0.9
    gap = anchors.distances[:, 1:] - anchors.distances[:, :1]
    w = anchors.weights[:, 1:] / anchors.weights[:, :1]
    blend = AnchorParams().blend_width
    assert (w[gap >= blend] == 0).all()
    near = (gap < 0.2 * blend) & (w > 0)
    assert near.any() and (w[near] > 0.5).all()


def test_closest_component_against_brute_force(model, anchors1):
    """The Warp mesh queries pick the closest of all allowed components: for 25 random
    vertices, the distance to the chosen component equals the least distance over every bone
    triangle and every allowed muscle-part triangle (NumPy, exact) to 1e-5 m."""
    rng = np.random.default_rng(11)
    sample = rng.choice(len(model.skin_vertices), 25, replace=False)
    offsets = model.site_offsets
    verts, faces, parts = muscle_surfaces(
        model.slice_centres,
        model.slice_axes,
        model.sites[offsets[:-1]],
        model.sites[offsets[1:] - 1],
        AnchorParams().n_around,
    )
    allowed = anchors1.part_mask[:, parts]  # (M, faces per muscle)
    mus_tri = verts[:, faces][allowed]  # (T, 3, 3)
    bone_tri = model.bone_vertices[model.bone_faces]
    tri = np.concatenate([mus_tri, bone_tri])
    for v in sample:
        brute = _point_triangle_distance(model.skin_vertices[v], tri).min()
        assert abs(anchors1.distances[v, 0] - brute) <= 1e-5, (v, anchors1.distances[v, 0], brute)


def test_joint_parts_marks_the_part_over_the_joint():
    """A two-site line from segment 1 to its child 2 over the child's head at 45% of the line:
    the part holding fraction 0.45 is marked, and with margin 1 its neighbours too."""
    parents = np.array([-1, 0, 1])
    sites = np.array([[0.02, 0.0, 0.2], [0.02, 0.0, -0.2]])
    heads = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.5], [0.0, 0.0, 0.2 - 0.45 * 0.4]])
    fractions = np.array([[1, 2, 3, 4, 5]]) / 6.0
    marked = joint_parts(sites, np.array([1, 2]), np.array([0, 2]), fractions, parents, heads)
    assert marked.tolist() == [[False, False, True, False, False, False]]
    marked = joint_parts(
        sites, np.array([1, 2]), np.array([0, 2]), fractions, parents, heads, margin=1
    )
    assert marked.tolist() == [[False, True, True, True, False, False]]


def test_springs_are_the_skin_edges(model, anchors):
    """One spring per skin edge (Euler: V - E + F = 2 on the closed genus-0 skin), rest lengths
    equal to the rest edge lengths, the CSR holds each spring both ways with the same length."""
    v, f = len(model.skin_vertices), len(model.skin_faces)
    e = len(anchors.spring_edges)
    assert v - e + f == 2
    x = model.skin_vertices
    i, j = anchors.spring_edges.T
    assert np.array_equal(anchors.spring_rest_lengths, np.linalg.norm(x[j] - x[i], axis=1))
    deg = np.diff(anchors.adjacency_offsets)
    src = np.repeat(np.arange(v), deg)
    rest = anchors.adjacency_rest_lengths
    pairs = {(a, b): r for a, b, r in zip(src, anchors.adjacency, rest, strict=True)}
    assert len(pairs) == 2 * e
    assert all(pairs[(b, a)] == r for (a, b), r in pairs.items())


def test_anchors_round_trip_as_plain_arrays(anchors, tmp_path):
    """to_arrays -> .npz -> from_arrays gives the same bits; a missing array is named."""
    path = tmp_path / "anchors.npz"
    np.savez(path, **anchors.to_arrays())
    with np.load(path) as data:
        back = Anchors.from_arrays(data)
    for field in dataclasses.fields(Anchors):
        if field.name == "stats":
            continue
        a, b = getattr(anchors, field.name), getattr(back, field.name)
        assert np.array_equal(np.asarray(a), np.asarray(b)), field.name
        assert np.asarray(a).dtype == np.asarray(b).dtype, field.name
    arrays = anchors.to_arrays()
    del arrays["anchor_coords"]
    with pytest.raises(InputError, match="anchor_coords"):
        Anchors.from_arrays(arrays)
    arrays = anchors.to_arrays()
    arrays["anchor_weights"] = arrays["anchor_weights"][:-1]
    with pytest.raises(InputError, match="weights"):
        Anchors.from_arrays(arrays)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"k_nearest": 0}, "k_nearest"),
        ({"blend_width": -0.01}, "blend_width"),
        ({"min_box": float("nan")}, "min_box"),
        ({"n_around": 2}, "n_around"),
        ({"newton_iters": 0}, "newton_iters"),
        ({"min_semi_axis": -1.0}, "min_semi_axis"),
        ({"bone_weights": "painted"}, "bone_weights"),
        ({"far_skin": -0.01}, "far_skin"),
        ({"far_skin_blend": 0.0}, "far_skin_blend"),
    ],
)
def test_bad_anchor_params_name_the_field(change, field):
    with pytest.raises(InputError, match=field):
        AnchorParams(**change).validate()


def test_bone_only_vertices_take_the_painted_skin_weights(model, anchors):
    """By default ("auto"), on a built-in body (painted MakeHuman weights) a vertex anchored to
    bones only takes the skin's largest LBS weights; the others keep the distance blend, the
    rest skin is reproduced, and a model whose weights are the nearest-bone fallback keeps the
    distance blend throughout."""
    import dataclasses

    from fitting.anchoring import MIN_SKIN_WEIGHT, far_painted_share, top_skin_weights

    assert model.metadata["lbs_weights"] == "painted"
    auto = compute_anchors(model)
    bone_only = np.all((anchors.kinds == KIND_BONE) | (anchors.weights == 0), axis=1)
    assert auto.stats["skin_weighted_vertices"] == bone_only.sum() > 1000
    idx, w = top_skin_weights(model.lbs_indices, model.lbs_weights, auto.k_nearest)
    share = np.zeros(len(bone_only))
    rows = np.flatnonzero(bone_only)
    share[rows] = far_painted_share(
        model, model.skin_vertices[rows], idx[rows], w[rows], anchors.distances[rows, 0]
    )
    painted = bone_only & (share == 0.0)
    assert painted.sum() > 0.98 * bone_only.sum()
    assert np.array_equal(auto.weights[painted], w[painted])
    assert np.array_equal(auto.indices[painted], idx[painted])
    assert (auto.kinds[bone_only] == KIND_BONE).all()
    kept = ~bone_only & (auto.distances[:, 0] > 0.0)  # the far skin gives way (own test)
    assert kept.sum() > 0.8 * (~bone_only).sum()
    assert np.array_equal(auto.weights[kept], anchors.weights[kept])
    used = w[bone_only] > 0
    assert (w[bone_only][used] >= MIN_SKIN_WEIGHT).all()
    rects = _rectangles(model, auto)
    assert np.abs(evaluate_anchors(auto, *rects) - model.skin_vertices).max() <= 1e-9

    user_like = dataclasses.replace(
        model, metadata=model.metadata | {"lbs_weights": "nearest_bone"}
    )
    fallback = compute_anchors(user_like, AnchorParams(far_skin=np.inf))
    assert fallback.stats["skin_weighted_vertices"] == 0
    assert np.array_equal(fallback.weights, anchors.weights)
    assert np.array_equal(fallback.indices, anchors.indices)


def test_far_skin_gives_way_to_its_skinning(model, anchors):
    """Skin of the pelvis and the thighs farther than far_skin from every muscle and bone (the
    groin and the perineum) takes its painted weights, in full beyond far_skin + far_skin_blend
    and in part between; nearer skin, and far skin elsewhere (the armpit), keeps its anchors;
    every vertex still sits at its rest position at rest."""
    from fitting.anchoring import FAR_SKIN_SEGMENTS, far_skin_share, top_skin_weights

    p = AnchorParams()
    auto, plain = compute_anchors(model), compute_anchors(model, AnchorParams(far_skin=np.inf))
    names = list(model.skeleton.names)
    lbs_i, lbs_w = np.asarray(model.lbs_indices), np.asarray(model.lbs_weights)
    dominant = np.array(names)[lbs_i[np.arange(len(lbs_i)), np.argmax(lbs_w, axis=1)]]
    pelvic = np.isin(dominant, FAR_SKIN_SEGMENTS)
    has_muscle = np.any((plain.kinds == KIND_MUSCLE) & (plain.weights > 0), axis=1)
    share = far_skin_share(plain.distances[:, 0], p)
    full = pelvic & has_muscle & (share == 1.0)
    part = pelvic & has_muscle & (share > 0.0) & (share < 1.0)
    assert full.sum() >= 20 and part.sum() >= 100, (full.sum(), part.sum())
    assert auto.stats["far_skin_vertices"] == (pelvic & has_muscle & (share > 0.0)).sum()
    idx, w = top_skin_weights(model.lbs_indices, model.lbs_weights, p.k_nearest)
    assert (auto.kinds[full] == KIND_BONE).all()
    assert np.array_equal(auto.indices[full], idx[full])
    assert np.allclose(auto.weights[full], w[full], atol=1e-12)
    # in part: some muscle weight is left, less than before
    left = np.where(auto.kinds[part] == KIND_MUSCLE, auto.weights[part], 0.0).sum(axis=1)
    before = np.where(plain.kinds[part] == KIND_MUSCLE, plain.weights[part], 0.0).sum(axis=1)
    assert (left < before + 1e-12).all() and (left > 0).any()
    # the perineum: between the thighs, below the pelvis, 3.5+ cm from the adductors
    rest = model.skin_vertices
    perineum = (full | part) & (np.abs(rest[:, 0]) < 0.02) & (np.abs(rest[:, 1]) < 0.03)
    assert perineum.any()
    unchanged = ~(pelvic & (share > 0.0))
    assert np.array_equal(
        auto.weights[unchanged & has_muscle], plain.weights[unchanged & has_muscle]
    )
    far_elsewhere = ~pelvic & has_muscle & (share > 0.0)
    assert far_elsewhere.sum() >= 50  # the armpits: far too, and left as they are
    assert np.allclose(auto.weights.sum(axis=1), 1.0, atol=1e-12)
    rects = _rectangles(model, auto)
    assert np.abs(evaluate_anchors(auto, *rects) - rest).max() <= 1e-6


def test_painted_weights_give_way_where_they_reach_past_the_nearest_bone(model, anchors):
    """The inner wall of the mouth lies beside the neck vertebrae and is painted to the head;
    by default those vertices follow the neck (the distance blend), so the vertebrae do not
    pass through the wall when the head nods. Where the painted weights are kept in full, they
    are used as they are; where they give way fully, the distance blend is used as it is."""
    from fitting.anchoring import top_skin_weights

    auto = compute_anchors(model)
    names = list(model.joint_names)
    # The neck vertebrae move with Neck (the lower ones) and Neck1 (the upper ones).
    neck, head = [names.index("Neck"), names.index("Neck1")], names.index("Head")
    idx, w = top_skin_weights(model.lbs_indices, model.lbs_weights, auto.k_nearest)
    painted_head = (idx[:, 0] == head) & (w[:, 0] == 1.0)
    nearest_neck = (anchors.kinds[:, 0] == KIND_BONE) & np.isin(anchors.indices[:, 0], neck)
    wall = np.flatnonzero(painted_head & nearest_neck & (anchors.distances[:, 0] < 0.012))
    assert len(wall) >= 10
    neck_weight = np.where(np.isin(auto.indices[wall], neck), auto.weights[wall], 0.0).sum(axis=1)
    assert np.median(neck_weight) > 0.5, neck_weight
    # in the mouth, not on the outside of the neck: behind the lips, in front of the spine
    assert np.all(model.skin_vertices[wall, 1] > -0.07)
    changed = np.flatnonzero(
        np.any(
            auto.weights != compute_anchors(model, AnchorParams(bone_weights="skin")).weights,
            axis=1,
        )
    )
    assert 10 <= len(changed) <= 0.01 * len(auto.weights)
    for v in changed:
        blend = {
            int(i): x for i, x in zip(anchors.indices[v], anchors.weights[v], strict=True) if x > 0
        }
        got = {int(i): x for i, x in zip(auto.indices[v], auto.weights[v], strict=True) if x > 0}
        assert set(got) <= set(blend) | set(idx[v][w[v] > 0].tolist())
        assert abs(sum(got.values()) - 1.0) < 1e-12
