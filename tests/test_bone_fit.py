"""Bones pulled inside the skin (fitting.bone_fit) on the real bodies and on a synthetic box."""

import json

import numpy as np
import pytest
import trimesh

from fitting import bone_fit
from fitting.bone_fit import (
    SkinQuery,
    allowed_corrections,
    bone_points,
    correct_maps,
    fit_bones_inside,
    tied_maps,
)
from fitting.place_bones import place_generic_model
from fitting.scaling import SegmentMaps
from scenes.body import builtin_body
from scenes.generic_model import load_generic_model
from scenes.inside import points_inside, signed_distance

BODIES = ["john", "mary", "eric", "max"]
#: (joint, the segment whose map carries it as its tail), as in tests/test_scaling.py.
CHECKED_JOINTS = [
    (f"{side}{joint}", f"{side[0] if joint == 'UpLeg' else side}{parent}")
    for side in ("Left", "Right")
    for joint, parent in (
        ("UpLeg", "HipJoint"),
        ("Leg", "UpLeg"),
        ("Foot", "Leg"),
        ("Arm", "Shoulder"),
        ("ForeArm", "Arm"),
        ("Hand", "ForeArm"),
    )
]


@pytest.fixture(scope="module")
def generic():
    return load_generic_model()


@pytest.fixture(scope="module")
def fits(generic):
    """body name -> (body, uncorrected placement, corrected placement, report)."""
    out = {}
    for name in BODIES:
        body = builtin_body(name)
        placement = place_generic_model(generic, body)
        fitted, report = fit_bones_inside(placement, generic, body)
        out[name] = (body, placement, fitted, report)
    return out


def _inside_fraction(placement, generic, body) -> float:
    points, ids, _ = bone_points(placement, generic)
    return float(points_inside(body.vertices, body.faces, placement.maps.apply(points, ids)).mean())


@pytest.mark.parametrize("name", BODIES)
def test_bones_inside_the_skin(generic, fits, name):
    body, placement, fitted, report = fits[name]
    inside = _inside_fraction(fitted, generic, body)
    # the criterion, checked by scenes.inside (winding number), not by the fit itself
    assert inside >= 0.98, (name, inside)
    before = _inside_fraction(placement, generic, body)
    assert before < 0.95 and inside > before + 0.03
    # the report's exact counts agree with the independent check (float32 ties: 1e-4)
    assert abs(report["inside_after"] - inside) <= 1e-4
    assert abs(report["inside_before"] - before) <= 1e-4
    assert report["inside_margin_after"] <= report["inside_after"]
    print(
        f"{name}: inside {before:.4f} -> {inside:.4f} "
        f"(>= {report['margin_m'] * 1000:.0f} mm deep: {report['inside_margin_after']:.4f}), "
        f"{report['seconds']['total']:.2f} s"
    )


@pytest.mark.parametrize("name", BODIES)
def test_pinned_joints_stay_on_the_skin_skeleton(generic, fits, name):
    body, placement, fitted, _ = fits[name]
    gs, ss = generic.skeleton, body.skeleton
    maps = fitted.maps
    for joint, parent in CHECKED_JOINTS:
        head = gs.heads[[gs.index(joint)]]
        for seg in (parent, joint):
            mapped = maps.apply(head, np.array([maps.names.index(seg)]))[0]
            np.testing.assert_allclose(
                mapped, ss.heads[ss.index(joint)], atol=1e-6, err_msg=f"{joint} via {seg}"
            )
    # the segment maps of the placement are the first maps of the combined table
    n_seg = len(fitted.segments.names)
    np.testing.assert_array_equal(fitted.segments.skin_heads, maps.skin_heads[:n_seg])
    np.testing.assert_array_equal(fitted.segments.cross_scale, maps.cross_scale[:n_seg])
    assert fitted.body_map == placement.body_map


def test_corrections_follow_the_rule(generic, fits):
    _, placement, fitted, report = fits["john"]
    allowed = allowed_corrections(placement, generic)
    names = list(placement.maps.names)
    rule = {
        n: "".join(k for k, a in zip("tac", allowed[i], strict=True) if a)
        for i, n in enumerate(names)
    }
    # pinned at both ends: shrink across the axis only; pinned at the origin only (hand, foot):
    # no translation, and no axial shrink for maps with children; leaves may shrink axially
    for seg in ("LeftUpLeg", "RightLeg", "LeftArm", "RightForeArm", "LHipJoint", "LeftShoulder"):
        assert rule[seg] == "c", seg
    assert rule["LeftHand"] == "c" and rule["RightFoot"] == "c"
    assert rule["Head"] == "tac" and rule["Neck"] == "tc"
    assert rule["3distph_l"] == "tac" and rule["toes_r"] == "tac" and rule["3proxph_l"] == "tc"
    groups = tied_maps(placement.maps)
    trunk = [groups[names.index(n)] for n in ("Hips", "LowerBack", "Spine", "Spine1")]
    assert len(set(trunk)) == 1 and groups[names.index("Neck")] != trunk[0]
    start, maps = placement.maps, fitted.maps
    shift = np.linalg.norm(maps.skin_heads - start.skin_heads, axis=1)
    kc = maps.cross_scale / start.cross_scale
    ka = maps.axial_scale / start.axial_scale
    assert np.all(shift[~allowed[:, 0]] == 0.0)
    assert np.all(ka[~allowed[:, 1]] == 1.0) and np.all(kc[~allowed[:, 2]] == 1.0)
    assert shift.max() <= bone_fit.MAX_TRANSLATION_M + 1e-12
    assert kc.min() >= bone_fit.MIN_CROSS - 1e-12 and kc.max() <= 1.0 + 1e-12
    assert ka.min() >= bone_fit.MIN_AXIAL - 1e-12 and ka.max() <= 1.0 + 1e-12
    # frames and generic sides are untouched
    np.testing.assert_array_equal(maps.skin_frames, start.skin_frames)
    np.testing.assert_array_equal(maps.generic_heads, start.generic_heads)
    # the report is JSON and names the head (which pokes out most before the correction)
    entries = {m["name"]: m for m in json.loads(json.dumps(report))["maps"]}
    head = entries["Head"]
    assert head["outside_after"] < head["outside_before"]
    assert head["allowed"] == "tac" and head["vertices"] > 4000


def test_correction_is_deterministic(generic, fits):
    body, placement, fitted, report = fits["mary"]
    again, report2 = fit_bones_inside(placement, generic, body)
    for field in ("skin_heads", "axial_scale", "cross_scale"):
        a, b = getattr(fitted.maps, field), getattr(again.maps, field)
        assert a.tobytes() == b.tobytes(), field
    report.pop("seconds"), report2.pop("seconds")
    assert report == report2


def test_closest_point_kernel_matches_signed_distance():
    """The kernel's distances and signs equal scenes.inside's, with and without certificates."""
    body = builtin_body("john")
    rng = np.random.default_rng(7)
    points = body.vertices[rng.choice(len(body.vertices), 3000, replace=False)]
    points = points + rng.normal(scale=0.01, size=points.shape)
    expected = signed_distance(body.vertices, body.faces, points)
    skin = SkinQuery(body.vertices, body.faces)
    closest, normal, d, used = skin.query(points)
    assert used == len(points)
    np.testing.assert_allclose(d, expected, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(points - closest, axis=1), np.abs(d), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-5)
    # outward: stepping along the normal increases the signed distance
    step = signed_distance(body.vertices, body.faces, closest + 1e-4 * normal)
    assert np.mean(step > 0) > 0.99
    # references 1 mm away certify the sign of points further than 1 mm from the skin
    refs = points + 1e-3 * rng.normal(size=points.shape) / np.sqrt(3)
    ref_d = signed_distance(body.vertices, body.faces, refs)
    _, _, d2, used2 = skin.query(points, refs, ref_d)
    np.testing.assert_allclose(d2, expected, atol=1e-6)
    assert used2 < 0.5 * len(points)


def _box(lo, hi, subdivisions=0):
    mesh = trimesh.creation.box(bounds=np.array([lo, hi], dtype=float))
    for _ in range(subdivisions):
        mesh = mesh.subdivide()
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _one_map(origin, axis_frame=None) -> SegmentMaps:
    """An identity map with its origin at `origin` and axis along the frame's first column."""
    axis_frame = np.eye(3) if axis_frame is None else axis_frame
    return SegmentMaps(
        names=("bone",),
        generic_heads=np.array([origin], dtype=float),
        skin_heads=np.array([origin], dtype=float),
        generic_frames=axis_frame[None].copy(),
        skin_frames=axis_frame[None].copy(),
        axial_scale=np.ones(1),
        cross_scale=np.ones(1),
        generic_lengths=np.ones(1),
        skin_lengths=np.ones(1),
    )


def test_box_bone_poking_out_is_pulled_inside():
    skin_v, skin_f = _box([-0.1, -0.1, -0.1], [0.1, 0.1, 0.1])
    # a 4 cm box bone whose +x half reaches 1 cm out of the skin's +x face
    bone_v, _ = _box([0.07, -0.02, -0.02], [0.11, 0.02, 0.02], subdivisions=3)
    ids = np.zeros(len(bone_v), dtype=np.intp)
    maps = _one_map([0.09, 0.0, 0.0])
    assert points_inside(skin_v, skin_f, bone_v).mean() < 0.9
    margin = 0.001
    fixed, report = correct_maps(
        maps, bone_v, ids, skin_v, skin_f, np.array([[True, False, False]]), margin=margin
    )
    moved = fixed.apply(bone_v, ids)
    assert points_inside(skin_v, skin_f, moved).all()
    assert report["inside_before"] < 0.9 and report["inside_after"] == 1.0
    shift = fixed.skin_heads[0] - maps.skin_heads[0]
    # pulled straight back in along -x by the 1 cm it poked out plus most of the 1 mm margin
    # (the prior on bone motion, PRIOR_WEIGHT, stops it ~0.5 mm short of the full margin)
    assert -0.011 - 1e-4 <= shift[0] <= -0.0102, shift
    np.testing.assert_allclose(shift[1:], 0.0, atol=1e-5)
    assert fixed.cross_scale[0] == 1.0 and fixed.axial_scale[0] == 1.0
    assert report["maps"][0]["translation_m"] == pytest.approx(list(shift))


def test_box_bone_too_wide_shrinks_about_its_axis():
    """Cross-only maps (pinned joints on their axis) shrink the girth and keep the axis."""
    skin_v, skin_f = _box([-0.05, -0.05, -0.3], [0.05, 0.05, 0.3])
    # 12 cm wide bone in a 10 cm wide skin, axis along z through the skin's centre
    bone_v, _ = _box([-0.06, -0.06, -0.1], [0.06, 0.06, 0.1], subdivisions=3)
    ids = np.zeros(len(bone_v), dtype=np.intp)
    frame = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # columns: z, x, y
    maps = _one_map([0.0, 0.0, -0.1], frame)
    fixed, _ = correct_maps(
        maps, bone_v, ids, skin_v, skin_f, np.array([[False, False, True]]), margin=0.001
    )
    moved = fixed.apply(bone_v, ids)
    assert points_inside(skin_v, skin_f, moved).all()
    # the half-width 6 cm must come down to about 5 cm minus the margin: c ~ 0.049 / 0.06
    assert 0.80 <= fixed.cross_scale[0] <= 0.835, fixed.cross_scale[0]
    axis_points = np.array([[0.0, 0.0, -0.1], [0.0, 0.0, 0.1]])
    np.testing.assert_allclose(
        fixed.apply(axis_points, np.zeros(2, np.intp)), axis_points, atol=1e-12
    )
    np.testing.assert_array_equal(fixed.skin_heads, maps.skin_heads)
