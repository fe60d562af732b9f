"""Per-frame deformation on the real fitted `john`: rest and rigid motions exactly
reproduced, muscles bulging with their volume kept, joint collapse and candy-wrapper against
usd-core linear blend skinning with MakeHuman's cmu_mb weights, the spring sweep on the CMU walk,
same bits twice. Tolerances are stated with each check.

Joint volume ("skin volume within 10 cm of the joint centre"): the skin's material volume in the
ball, the integral over the ball of the skin's generalised winding number, i.e. what the
divergence theorem gives for the skin clipped by the sphere (a region covered twice by
interpenetrating skin counts twice, an inverted one negatively). It is estimated on a 5 mm grid
of points in the ball with Warp's winding-number query at thresholds 0.5, 1.5 and -0.5
(count(w > 0.5) + count(w > 1.5) - count(w < -0.5)). Wrist cross-section: the area enclosed by
the skin's section with the plane through the wrist centre normal to the forearm axis (the
loop within 8 cm of the centre, signed shoelace sum oriented by the face normals).
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from fitting.anchoring import compute_anchors, evaluate_anchors
from scenes.body import builtin_body
from scenes.errors import InputError
from scenes.muscle_mesh import muscle_meshes
from sim.app.bench_frame import bench_frame, lbs_skin
from sim.baselines import axis_angle_matrix
from sim.deform_kernels import winding_above
from sim.deformer import Deformer, SimParams, forward_kinematics

WALK = Path(__file__).resolve().parent.parent / "scenes" / "mocap" / "cmu_07_01_walk.bvh"
REST_TOL_M = 1e-5
RIGID_TOL_M = 1e-4


@pytest.fixture(scope="module")
def body():
    return builtin_body("john")


@pytest.fixture(scope="module")
def model(john_model):
    return john_model


@pytest.fixture(scope="module")
def anchors(model):
    return compute_anchors(model)


@pytest.fixture(scope="module")
def deformer(model, anchors):
    return Deformer(model, SimParams(), anchors=anchors)


def _unit(v):
    return v / np.linalg.norm(v)


def _joint(model, name: str) -> int:
    return list(model.joint_names).index(name)


def _pose(model, rotations: dict[str, np.ndarray]):
    local = np.tile(np.eye(3), (len(model.joint_names), 1, 1))
    for name, rot in rotations.items():
        local[_joint(model, name)] = rot
    return forward_kinematics(model.joint_parents, model.joint_heads, local)


def _flexion(model, upper: str, lower: str, degrees: float):
    """The lower segment (and its children) turned about its head in the plane of the two
    bones until the angle between the bone directions is `degrees` (0 = straight)."""
    i, j = _joint(model, upper), _joint(model, lower)
    u = _unit(model.joint_tails[i] - model.joint_heads[i])
    v = _unit(model.joint_tails[j] - model.joint_heads[j])
    rest = np.arccos(np.clip(u @ v, -1, 1))
    axis = np.cross(u, v)
    return _pose(model, {lower: axis_angle_matrix(axis, np.radians(degrees) - rest)})


def _identity(model):
    j = len(model.joint_names)
    return np.tile(np.eye(3), (j, 1, 1)), np.zeros((j, 3))


def material_volume(vertices, faces, centre, radius=0.1, spacing=0.005) -> float:
    """Integral of the skin's winding number over the ball (module doc), m^3."""
    g = np.arange(-radius, radius + 1e-12, spacing)
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    points = grid[np.linalg.norm(grid, axis=1) <= radius] + centre
    mesh = wp.Mesh(
        points=wp.array(np.asarray(vertices, np.float32), dtype=wp.vec3),
        indices=wp.array(np.asarray(faces, np.int32).ravel(), dtype=wp.int32),
        support_winding_number=True,
    )
    pts = wp.array(points.astype(np.float32), dtype=wp.vec3)
    counts = []
    for threshold in (0.5, 1.5, -0.5):
        out = wp.empty(len(points), dtype=wp.int32)
        wp.launch(winding_above, dim=len(points), inputs=[mesh.id, pts, 10.0, 2.0, threshold],
                  outputs=[out])  # fmt: skip
        counts.append(int(out.numpy().sum()))
    inverted = len(points) - counts[2]
    return (counts[0] + counts[1] - inverted) * spacing**3


def section_area(vertices, faces, centre, normal, radius=0.08) -> float:
    """Area enclosed by the skin's section with the plane (centre, normal) near the centre, m^2
    (module doc)."""
    x = np.asarray(vertices, dtype=np.float64)
    n = _unit(normal)
    s = (x - centre) @ n
    s = np.where(s == 0.0, 1e-12, s)
    tri = x[faces]
    ts = s[faces]
    crossing = (ts.min(axis=1) < 0) & (ts.max(axis=1) > 0)
    tri, ts = tri[crossing], ts[crossing]
    pts = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        cut = (ts[:, a] < 0) != (ts[:, b] < 0)
        w = np.where(cut, ts[:, a] / np.where(cut, ts[:, a] - ts[:, b], 1.0), 0.0)
        pts.append((cut, tri[:, a] + w[:, None] * (tri[:, b] - tri[:, a])))
    cuts = np.stack([c for c, _ in pts], axis=1)
    ends = np.stack([p for _, p in pts], axis=1)
    order = np.argsort(~cuts, axis=1, kind="stable")[:, :2]
    q0 = ends[np.arange(len(ends)), order[:, 0]]
    q1 = ends[np.arange(len(ends)), order[:, 1]]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("ij,ij->i", q1 - q0, np.cross(n, face_n)) < 0
    q0, q1 = np.where(flip[:, None], q1, q0), np.where(flip[:, None], q0, q1)
    near = (np.linalg.norm(q0 - centre, axis=1) < radius) & (
        np.linalg.norm(q1 - centre, axis=1) < radius
    )
    return float(0.5 * (np.cross(q0[near] - centre, q1[near] - centre) @ n).sum())


def _muscle_volume(state, model, m: int) -> float:
    o0, o1 = model.site_offsets[m], model.site_offsets[m + 1]
    verts, faces, _ = muscle_meshes(
        state.slice_centres[m : m + 1].astype(np.float64),
        state.slice_axes[m : m + 1].astype(np.float64),
        40,
        state.sites[o0 : o0 + 1].astype(np.float64),
        state.sites[o1 - 1 : o1].astype(np.float64),
    )
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _areas(axes) -> np.ndarray:
    return (
        np.pi * np.linalg.norm(axes[..., 0, :], axis=-1) * np.linalg.norm(axes[..., 1, :], axis=-1)
    )


# --- parameters and inputs ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"edge_stiffness": -1.0}, "edge_stiffness"),
        ({"anchor_stiffness": 0.0}, "anchor_stiffness"),
        ({"iterations": 2.5}, "iterations"),
        ({"iterations": -1}, "iterations"),
        ({"bulge_gain": float("nan")}, "bulge_gain"),
        ({"damping": 1.5}, "damping"),
        ({"inertia": -0.1}, "inertia"),
        ({"twist_share": 2.0}, "twist_share"),
        ({"bone_twist_share": -0.5}, "bone_twist_share"),
        ({"belly_profile": "cubic"}, "belly_profile"),
        ({"curve_samples": 0}, "curve_samples"),
        ({"wrap_distance": -0.1}, "wrap_distance"),
        ({"volume_restore": 3.0}, "volume_restore"),
        ({"volume_radius": 0.0}, "volume_radius"),
        ({"min_area_scale": 0.0}, "min_area_scale"),
        ({"offset_limit": 0.0}, "offset_limit"),
        ({"leg_offset_smoothing": -1}, "leg_offset_smoothing"),
        ({"leg_offset_smoothing": 2.5}, "leg_offset_smoothing"),
    ],
)
def test_bad_sim_params_name_the_field(change, field):
    with pytest.raises(InputError, match=f"sim parameter {field}"):
        SimParams(**change).validate()


def test_bad_motion_is_refused(model, deformer, anchors):
    rot, trans = _identity(model)
    with pytest.raises(InputError, match="segment motion"):
        deformer.step(rot[:-1], trans[:-1])
    bad = trans.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        deformer.step(rot, bad)
    other = compute_anchors(model)
    object.__setattr__(other, "kinds", other.kinds[:-1])
    with pytest.raises(InputError, match="anchors"):
        Deformer(model, anchors=other)


# --- analytic cases ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "params",
    [
        SimParams(),
        SimParams(iterations=0),
        SimParams(iterations=40, edge_stiffness=10.0, anchor_stiffness=0.1),
        SimParams(inertia=2.0, damping=0.0),
        SimParams(bulge_gain=3.0, twist_share=0.0, bone_twist_share=0.0, wrap_distance=0.0),
        SimParams(volume_restore=0.0, belly_profile="uniform", curve_samples=16),
    ],
    ids=["defaults", "no-relax", "stiff", "inertia", "gains", "options"],
)
def test_rest_pose_gives_the_rest_skin(model, anchors, params):
    """Rest pose in (identity motions), three frames running: skin within 1e-5 m of the rest
    skin, slices within 1e-5 m of the fitted ones, area scales 1 to 1e-6."""
    d = Deformer(model, params, anchors=anchors)
    rot, trans = _identity(model)
    for _ in range(3):
        state = d.step(rot, trans)
    assert np.abs(state.skin_points - model.skin_vertices).max() <= REST_TOL_M
    assert np.abs(state.slice_centres - model.slice_centres).max() <= REST_TOL_M
    assert np.abs(state.slice_axes - model.slice_axes).max() <= REST_TOL_M
    assert np.abs(state.area_scales - 1.0).max() <= 1e-6
    assert np.abs(state.sites - model.sites).max() <= REST_TOL_M


def test_rigid_motion_moves_everything_rigidly(model, deformer):
    """The whole body turned (random rotation) and moved: skin, slices and sites follow that
    rigid motion to 1e-4 m, areas unchanged to 1e-4."""
    rng = np.random.default_rng(7)
    rot = axis_angle_matrix(rng.normal(size=3), 2.3)
    shift = np.array([0.4, -1.2, 0.3])
    j = len(model.joint_names)
    state = deformer.step(np.tile(rot, (j, 1, 1)), np.tile(shift, (j, 1)))
    assert np.abs(state.skin_points - (model.skin_vertices @ rot.T + shift)).max() <= RIGID_TOL_M
    assert np.abs(state.slice_centres - (model.slice_centres @ rot.T + shift)).max() <= RIGID_TOL_M
    assert np.abs(state.slice_axes - model.slice_axes @ rot.T).max() <= RIGID_TOL_M
    assert np.abs(state.sites - (model.sites @ rot.T + shift)).max() <= RIGID_TOL_M
    assert np.abs(state.area_scales - 1.0).max() <= 1e-4
    bone_r, bone_t = state.bone_transforms(model.bone_segments)
    assert bone_r.shape == (len(model.bone_segments), 3, 3) and np.allclose(bone_t, shift)


def test_anchor_kernel_matches_the_numpy_reference(model, anchors):
    """A random pose (every joint turned up to 0.5 rad): the Warp anchoring equals
    `evaluate_anchors` (float64) on the same rectangles and motions to 1e-5 m."""
    rng = np.random.default_rng(2)
    j = len(model.joint_names)
    local = np.stack(
        [axis_angle_matrix(rng.normal(size=3), rng.uniform(-0.5, 0.5)) for _ in range(j)]
    )
    rot, trans = forward_kinematics(model.joint_parents, model.joint_heads, local)
    d = Deformer(model, SimParams(bone_twist_share=0.0), anchors=anchors)
    state = d.step(rot, trans)
    expected = evaluate_anchors(anchors, *d.rectangles(), rot, trans)
    assert np.abs(state.anchored_points - expected).max() <= 1e-5


# --- muscles ----------------------------------------------------------------------------------


def test_elbow_flexion_bulges_the_biceps_and_stretches_the_triceps(model, deformer):
    """Left elbow flexed to 120 degrees: every biceps brachii slice grows in area and each head
    keeps its volume (closed 40-point lofted mesh) within 3 % of rest; each triceps head gets
    longer (> 2 %) and every one of its slices thinner."""
    rest = deformer.step(*_identity(model))
    bent = deformer.step(*_flexion(model, "LeftArm", "LeftForeArm", 120.0))
    rest_len = deformer.rest_lengths()
    names = list(model.muscle_names)
    for name in ("BIClong_left", "BICshort_left"):
        m = names.index(name)
        assert bent.muscle_lengths[m] < 0.95 * rest_len[m], name
        assert (_areas(bent.slice_axes[m]) > 1.001 * _areas(rest.slice_axes[m])).all(), name
        ratio = _muscle_volume(bent, model, m) / _muscle_volume(rest, model, m)
        assert abs(ratio - 1.0) <= 0.03, (name, ratio)
    for name in ("TRIlong_left", "TRIlat_left", "TRImed_left"):
        m = names.index(name)
        assert bent.muscle_lengths[m] > 1.02 * rest_len[m], name
        assert (_areas(bent.slice_axes[m]) < 0.999 * _areas(rest.slice_axes[m])).all(), name


def test_skinning_offsets_are_cut_to_the_offset_limit():
    """Two vertices skinned rigidly to one segment that did not move: one anchored 10 cm from
    its skinned place gets an offset 5 cm long in the same direction, one 1 cm off keeps it."""
    import warp as wp

    from sim.deform_kernels import skinning_offsets

    def arr(values, dtype):
        return wp.array(np.asarray(values), dtype=dtype, device="cpu")

    rest = np.array([[0.0, 0.0, 1.0], [0.2, 0.0, 1.0]], np.float32)
    moved = rest + np.array([[0.06, 0.0, 0.08], [0.0, 0.01, 0.0]], np.float32)
    skinned = wp.empty(2, dtype=wp.vec3, device="cpu")
    offsets = wp.empty(2, dtype=wp.vec3, device="cpu")
    wp.launch(
        skinning_offsets,
        2,
        inputs=[
            arr([0, 1], wp.int32),
            arr(moved, wp.vec3),
            arr(rest, wp.vec3),
            arr([0, 0], wp.int32),
            arr([1.0, 1.0], float),
            arr(np.eye(3, dtype=np.float32)[None], wp.mat33),
            arr(np.zeros((1, 3), np.float32), wp.vec3),
            1,
            0.05,
        ],
        outputs=[skinned, offsets],
        device="cpu",
    )
    out = offsets.numpy()
    np.testing.assert_allclose(out[0], [0.03, 0.0, 0.04], atol=1e-6)
    np.testing.assert_allclose(out[1], [0.0, 0.01, 0.0], atol=1e-6)
    np.testing.assert_allclose(skinned.numpy(), rest, atol=1e-7)


def test_leg_smoothing_smooths_the_legs_skin_only_and_unfolds_the_squat(model):
    """In john's squat the further smoothing steps change the relaxation's targets of the legs'
    muscle-anchored skin and of no other vertex, and the skin has fewer sharp folds than
    without them (the fold metric of `sim.layer_metrics`, edges turning more than 45 degrees)."""
    from sim.app.rom import pose_motion, select_poses
    from sim.deform_model import LEG_SMOOTHING_SEGMENTS
    from sim.layer_metrics import FoldReference, sharp_folds

    pose = select_poses("squat")[0]
    runs = {}
    for steps in (0, SimParams().leg_offset_smoothing):
        d = Deformer(model, SimParams(leg_offset_smoothing=steps))
        for k in range(9):
            state = d.step(*pose_motion(model.skeleton, pose, k / 8))
        runs[steps] = (state.skin_points.astype(np.float64), d.data.target.numpy(), d.model)
    (plain, plain_target, _), (smooth, target, built) = runs[0], runs[max(runs)]
    leg = built.leg_smooth_set.numpy()
    assert len(leg) > 300
    names = np.array(model.skeleton.names)
    lbs_i, lbs_w = np.asarray(model.lbs_indices), np.asarray(model.lbs_weights)
    dominant = names[lbs_i[np.arange(len(lbs_i)), np.argmax(lbs_w, axis=1)]]
    assert np.isin(dominant[leg], LEG_SMOOTHING_SEGMENTS).all()
    moved = np.flatnonzero(np.linalg.norm(target - plain_target, axis=1) > 1e-6)
    assert len(moved) > 0.5 * len(leg) and np.isin(moved, leg).all()
    reference = FoldReference.from_rest(model.skin_vertices, model.skin_faces)
    legs = np.isin(dominant[reference.edges], LEG_SMOOTHING_SEGMENTS).all(axis=1)
    folded = {}
    for name, skin in (("plain", plain), ("smooth", smooth)):
        share, mask = sharp_folds(skin, model.skin_faces, reference)
        folded[name] = (share, reference.rest_lengths[mask & legs].sum())
    assert folded["smooth"][0] < folded["plain"][0], folded
    assert folded["smooth"][1] < 0.95 * folded["plain"][1], folded


# --- skin against linear blend skinning -------------------------------------------------------


@pytest.mark.parametrize(
    ("upper", "lower"),
    [("LeftArm", "LeftForeArm"), ("LeftUpLeg", "LeftLeg")],
    ids=["elbow", "knee"],
)
def test_joint_volume_at_120_degrees_beats_lbs(model, deformer, upper, lower):
    """At 120 degrees of flexion the material volume within 10 cm of the joint centre keeps
    at least 0.93 of rest and gains at most 15 %, closer to rest than usd-core LBS with the
    cmu_mb weights. (The offset smoothing that takes the seams out of the hip spreads the skin
    held over the kneecap into the bend: the knee holds about 1.10 of its rest volume. It held
    1.17 while the bone press trusted the skin's normals in the folded skin behind the knee.)"""
    rot, trans = _flexion(model, upper, lower, 120.0)
    centre = model.joint_heads[_joint(model, lower)]
    tip = model.joint_tails[_joint(model, lower)]
    base = model.joint_heads[_joint(model, upper)]
    moved_tip = rot[_joint(model, lower)] @ tip + trans[_joint(model, lower)]
    assert np.linalg.norm(moved_tip - base) < np.linalg.norm(tip - base)  # it flexes
    faces = model.skin_faces
    v_rest = material_volume(model.skin_vertices, faces, centre)
    ours = material_volume(deformer.step(rot, trans).skin_points, faces, centre) / v_rest
    lbs = material_volume(lbs_skin(model, rot, trans), faces, centre) / v_rest
    assert 0.93 <= ours <= 1.15, (ours, lbs)
    assert abs(ours - 1.0) < abs(lbs - 1.0), (ours, lbs)


def test_wrist_twist_keeps_the_cross_section(model, deformer):
    """Left hand twisted 90 degrees about the forearm axis: the wrist cross-section keeps at
    least 80 % of its rest area, and more than LBS keeps."""
    fa, hand = _joint(model, "LeftForeArm"), _joint(model, "LeftHand")
    axis = _unit(model.joint_heads[hand] - model.joint_heads[fa])
    rot, trans = _pose(model, {"LeftHand": axis_angle_matrix(axis, np.radians(90.0))})
    centre = model.joint_heads[hand]
    faces = model.skin_faces
    rest = section_area(model.skin_vertices, faces, centre, axis)
    assert 5e-4 < rest < 5e-3  # a wrist: 5 to 50 cm^2
    ours = section_area(deformer.step(rot, trans).skin_points, faces, centre, axis) / rest
    lbs = section_area(lbs_skin(model, rot, trans), faces, centre, axis) / rest
    assert ours >= 0.8 and ours > lbs, (ours, lbs)


# --- the walk: springs, determinism, inertia ---------------------------------------------------


@pytest.fixture(scope="module")
def walk(body):
    from sim.articulated import articulated_from_body
    from sim.drive import drive_kinematic
    from sim.retarget import load_motion

    art = articulated_from_body(body)
    motion = load_motion(WALK, body.skeleton, frames=(1, 121))
    mats = drive_kinematic(art, motion).skinning_matrices(art.rest_rotations, body.skeleton.heads)
    return mats[::12, :, :3, :3], mats[::12, :, :3, 3]


def _rms_strain(points, anchors) -> float:
    i, j = anchors.spring_edges.T
    length = np.linalg.norm(points[i].astype(np.float64) - points[j], axis=1)
    rest = anchors.spring_rest_lengths
    return float(np.sqrt(np.mean(((length - rest) / rest) ** 2)))


def test_edge_stiffness_orders_the_edge_strain_on_the_walk(model, anchors, walk):
    """Ten frames of the CMU walk (kinematic drive): the RMS edge strain over all frames falls
    strictly as edge_stiffness goes 0.1, 0.3, 1, 3, 10."""
    rots, trans = walk
    strains = []
    for k in (0.1, 0.3, 1.0, 3.0, 10.0):
        d = Deformer(model, SimParams(edge_stiffness=k), anchors=anchors)
        per_frame = [
            _rms_strain(d.step(r, t).skin_points, anchors) for r, t in zip(rots, trans, strict=True)
        ]
        strains.append(float(np.sqrt(np.mean(np.square(per_frame)))))
    assert all(a > b for a, b in itertools.pairwise(strains)), strains


def test_same_inputs_give_the_same_bits(model, anchors, walk):
    """Two Deformers with inertia on the same walk frames, and one of them again after
    reset: bit-identical skin and slices."""
    rots, trans = walk
    params = SimParams(inertia=0.5, damping=0.2)
    a, b = Deformer(model, params, anchors=anchors), Deformer(model, params, anchors=anchors)
    runs = [[x.step(r, t) for r, t in zip(rots, trans, strict=True)] for x in (a, b)]
    a.reset()
    runs.append([a.step(r, t) for r, t in zip(rots, trans, strict=True)])
    for other in runs[1:]:
        for s, o in zip(runs[0], other, strict=True):
            assert np.array_equal(s.skin_points, o.skin_points)
            assert np.array_equal(s.slice_centres, o.slice_centres)
            assert np.array_equal(s.slice_axes, o.slice_axes)


def test_step_parameters_change_between_steps(model, anchors, walk):
    """Step parameters set between steps act from the next step: after a reset, the same bits
    as a Deformer built with them; a changed build option is refused, naming the field."""
    rots, trans = walk
    first = SimParams(inertia=0.5, damping=0.2)
    second = replace(
        first,
        edge_stiffness=0.3,
        bulge_gain=0.5,
        damping=0.6,
        volume_restore=0.5,
        press_muscles=False,
        twist_share=0.5,
    )
    changed = Deformer(model, first, anchors=anchors)
    before = [changed.step(r, t) for r, t in zip(rots[:3], trans[:3], strict=True)]
    changed.params = second
    changed.reset()
    after = [changed.step(r, t) for r, t in zip(rots[:3], trans[:3], strict=True)]
    built = Deformer(model, second, anchors=anchors)
    rebuilt = [built.step(r, t) for r, t in zip(rots[:3], trans[:3], strict=True)]
    for a, b in zip(after, rebuilt, strict=True):
        assert np.array_equal(a.skin_points, b.skin_points)
        assert np.array_equal(a.muscle_points, b.muscle_points)
    assert not np.array_equal(after[-1].skin_points, before[-1].skin_points)
    for build_change, name in (({"iterations": 3}, "iterations"), ({"inertia": 0.0}, "inertia")):
        with pytest.raises(InputError, match=name):
            changed.params = replace(second, **build_change)
    assert changed.params == second


def test_skipping_rigid_vertices_changes_only_rounding(model, anchors, walk):
    """Walk frames relaxed with and without `skip_rigid`: the same skin to 1e-5 m (float32
    rounding), fewer vertex updates, and the vertices no iteration updates sit bit for bit
    at their anchored points (volume restoration off, so nothing moves them afterwards). The
    offset smoothing's rings are not skipped, so with 8 smoothing steps about a tenth of the
    updates are saved and some 700 vertices (most of the head) never move."""
    rots, trans = walk
    for params in (SimParams(), SimParams(volume_restore=0.0)):
        skip = Deformer(model, params, anchors=anchors)
        every = Deformer(model, params, anchors=anchors, skip_rigid=False)
        assert skip.skips_rigid and not every.skips_rigid
        assert every.relax_updates == params.iterations * every.n_vertices
        assert skip.relax_updates < 0.92 * every.relax_updates
        never = np.setdiff1d(np.arange(skip.n_vertices), skip.model.active_sets[-1].numpy())
        assert len(never) > 500  # most of the head
        for r, t in zip(rots, trans, strict=True):
            a, b = skip.step(r, t), every.step(r, t)
            assert np.abs(a.skin_points - b.skin_points).max() <= 1e-5
            if params.volume_restore == 0.0:
                assert np.array_equal(a.skin_points[never], a.anchored_points[never])
    assert not Deformer(model, SimParams(inertia=0.5), anchors=anchors).skips_rigid


def test_inertia_lags_then_settles(model, anchors):
    """The knee snapped to 90 degrees and held: with inertia the skin lags behind the
    inertia-free result at first (> 1 mm somewhere), and the gap shrinks as the pose is held."""
    rest, bent = _identity(model), _flexion(model, "LeftUpLeg", "LeftLeg", 90.0)
    plain = Deformer(model, SimParams(), anchors=anchors).step(*bent).skin_points
    d = Deformer(model, SimParams(inertia=1.0, damping=0.3), anchors=anchors)
    d.step(*rest)
    gaps = [np.abs(d.step(*bent).skin_points - plain).max() for _ in range(12)]
    assert gaps[0] > 1e-3
    assert gaps[-1] < 0.5 * gaps[0], gaps


def test_bench_frame_reports_stages_and_lbs(model):
    """The benchmark function runs (two frames) and reports every stage, LBS and their ratio."""
    report = bench_frame(model, None, 2)
    for key in ("step", "action_lines", "bulge", "anchor", "relax", "volume", "lbs"):
        assert report[f"{key}_ms_per_frame"] > 0.0, key
    assert report["step_all_vertices_ms_per_frame"] > 0.0
    assert report["gather_floor_ms_per_frame"] > 0.0
    assert 0 < report["relax_vertex_updates"] < report["relax_vertex_updates_all"]
    assert report["step_over_lbs"] > 0.0 and report["n_vertices"] == len(model.skin_vertices)
    assert abs(sum(report["stage_shares"].values()) - 1.0) < 1e-9


def test_volume_regions_are_the_limb_joints_only(model):
    """The volume restoration's regions: the knee and elbow have skin around them, the neck
    and head none (restoring there inflated the face, `VOLUME_JOINTS`); without the mask every
    joint gets its region."""
    from sim.deform_model import VOLUME_JOINTS, joint_regions

    names = list(model.joint_names)
    mask = np.isin(names, VOLUME_JOINTS)
    assert mask.sum() == 12
    args = (model.skin_vertices, model.skin_faces, model.joint_heads, 0.12)
    (offsets, _, _), (_, v_joints, _), _, denom = joint_regions(*args, joints=mask)
    faces_per_joint = np.diff(offsets)
    for name in ("LeftLeg", "RightForeArm", "LeftHand", "RightFoot"):
        assert faces_per_joint[names.index(name)] > 100, name
    for name in ("Neck", "Head", "Spine1", "Hips"):
        assert faces_per_joint[names.index(name)] == 0 and denom[names.index(name)] == 0, name
    assert set(np.unique(v_joints)) <= set(np.flatnonzero(mask))
    (all_offsets, _, _), _, _, _ = joint_regions(*args)
    assert np.diff(all_offsets)[names.index("Head")] > 100


def test_restore_volume_pushes_along_the_given_directions():
    """Each vertex moves along its own direction (made unit; the caller passes the smoothed
    vertex normals) by share x its weighted share of the region's deficit: region 0 has lost 2
    of its 3 units (inverse denominator 0.25), so with share 0.5 a vertex of weight 1 moves
    0.25 and one of weight 0.5 moves 0.125; a vertex in no region stays."""
    from sim.deform_kernels import restore_volume

    def arr(values, dtype):
        return wp.array(np.asarray(values), dtype=dtype, device="cpu")

    x = arr([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], wp.vec3)
    directions = arr([[0.0, 0.0, 2.0], [0.0, 3.0, 0.0], [1.0, 0.0, 0.0]], wp.vec3)
    out = wp.zeros(3, dtype=wp.vec3, device="cpu")
    wp.launch(
        restore_volume,
        dim=3,
        inputs=[
            x,
            directions,
            arr([1.0, 1.0, 1.0], float),
            arr([0, 1, 2, 2], wp.int32),
            arr([0, 0], wp.int32),
            arr([1.0, 0.5], float),
            arr([1.0], float),
            arr([3.0], float),
            arr([0.25], float),
            0.5,
        ],
        outputs=[out],
        device="cpu",
    )
    np.testing.assert_allclose(
        out.numpy(), [[0.0, 0.0, 0.25], [1.0, 0.125, 0.0], [2.0, 0.0, 0.0]], atol=1e-7
    )


def test_the_restoration_gives_a_crease_less_of_the_deficit_and_the_rest_more():
    """Region 0 (three vertices of weight 1 and area 1, as w^2 A) has lost 2 units. Smoothed,
    the normals of its first two vertices keep their length and the third's, in a crease, has
    shrunk below the crease band's low end (`VOLUME_CREASE`): the third is not pushed and the
    first two take the whole deficit, 1 each; with a normal shrunk to the band's middle (crease
    weight 0.5) the deficit splits 0.8 / 0.8 / 0.4 (the weighted pushes sum back to the
    deficit). With the band off (high <= 0) all three move 2 / 3. With the gain capped at 1.2
    (the first case's is 1.5) the two move 2 / 3 x 1.2 = 0.8 each."""
    from sim.deform_frame import VOLUME_CREASE
    from sim.deform_kernels import crease_weights, region_denominators, restore_volume

    def arr(values, dtype):
        return wp.array(np.asarray(values), dtype=dtype, device="cpu")

    low, high = VOLUME_CREASE
    x = arr(np.zeros((3, 3)), wp.vec3)
    up = np.array([0.0, 0.0, 1.0])
    for third, expected, band, gain in (
        (0.5 * low, [1.0, 1.0, 0.0], VOLUME_CREASE, 2.0),
        (0.5 * (low + high), [0.8, 0.8, 0.4], VOLUME_CREASE, 2.0),
        (0.5 * low, [2.0 / 3.0] * 3, (0.0, 0.0), 2.0),
        (0.5 * low, [0.8, 0.8, 0.0], VOLUME_CREASE, 1.2),
    ):
        directions = arr(np.array([up, up, third * up]), wp.vec3)
        crease = wp.zeros(3, dtype=float, device="cpu")
        wp.launch(crease_weights, 3, inputs=[directions, *band], outputs=[crease], device="cpu")
        inv = wp.zeros(1, dtype=float, device="cpu")
        wp.launch(
            region_denominators,
            dim=1,
            inputs=[arr([0, 3], wp.int32), arr([0, 1, 2], wp.int32), arr([1.0] * 3, float)]
            + [crease, gain],
            outputs=[inv],
            device="cpu",
        )
        out = wp.zeros(3, dtype=wp.vec3, device="cpu")
        wp.launch(
            restore_volume,
            dim=3,
            inputs=[x, directions, crease, arr([0, 1, 2, 3], wp.int32), arr([0, 0, 0], wp.int32)]
            + [arr([1.0] * 3, float), arr([1.0], float), arr([3.0], float), inv, 1.0],
            outputs=[out],
            device="cpu",
        )
        np.testing.assert_allclose(out.numpy()[:, 2], expected, atol=1e-6)
