"""Fit-quality criteria (fitting/criteria.py) on analytic cases and on john's scaled generic model.

Analytic cases use trimesh icospheres: an icosphere of radius R with 4 subdivisions has its
vertices on the sphere and its faces at most 0.00114 R inside it (its volume is 0.22 % short),
3 subdivisions 0.0045 R (0.86 %). Tolerances below follow from these numbers and from the
muscle polyhedra (rings of n points: a ring's edges lie r (1 - cos(pi / n)) inside its circle).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
import trimesh

from fitting.criteria import (
    CRITERIA_FORMAT,
    fit_criteria,
    format_criteria_table,
)
from fitting.resample import muscle_mesh, slices_from_pcsa
from fitting.symmetry import mirror_x, pair_left_right
from scenes.errors import InputError
from scenes.inside import points_inside, signed_distance
from scenes.mesh_volume import part_volumes
from scenes.muscle_mesh import muscle_capsules, muscle_meshes, slice_samples

R_SKIN = 0.10


def sphere(radius, centre=(0.0, 0.0, 0.0), subdivisions=4):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices) + np.asarray(centre, float), np.asarray(m.faces, np.int32)


def bones_of(parts):
    """[(name, vertices, local faces), ...] -> vertices, global faces, offsets, names."""
    verts = [p[1] for p in parts]
    offsets = np.concatenate([[0], np.cumsum([len(v) for v in verts])])
    faces = np.concatenate([p[2] + o for p, o in zip(parts, offsets[:-1], strict=True)])
    return np.concatenate(verts), faces, offsets, [p[0] for p in parts]


def sphere_muscle(radius, n_slices=31):
    """A muscle shaped as a sphere: latitude rings from the south to the north pole."""
    phi = np.pi * np.arange(1, n_slices + 1) / (n_slices + 1)
    centres = np.column_stack([0 * phi, 0 * phi, -radius * np.cos(phi)])
    rho = radius * np.sin(phi)
    axes = np.zeros((n_slices, 2, 3))
    axes[:, 0, 0] = rho
    axes[:, 1, 1] = rho
    return centres, axes, np.array([0, 0, -radius]), np.array([0, 0, radius])


def straight_muscle(start, stop, n_slices, radius, axis=2):
    """Circles of `radius` centred on the segment start-stop (inclusive), normal to `axis`."""
    centres = np.linspace(start, stop, n_slices)
    e = np.eye(3)
    u, v = e[(axis + 1) % 3], e[(axis + 2) % 3]
    axes = np.broadcast_to(np.stack([radius * u, radius * v]), (n_slices, 2, 3)).copy()
    return centres, axes


def run(skin, bones, muscles, n_samples=20, **kw):
    """fit_criteria on a skin (v, f), bones [(name, v, f)], muscles [(name, centres, axes)]."""
    bv, bf, bo, bn = bones_of(bones)
    args = dict(
        skin_vertices=skin[0],
        skin_faces=skin[1],
        bone_vertices=bv,
        bone_faces=bf,
        bone_offsets=bo,
        bone_names=bn,
        slice_centres=np.array([m[1] for m in muscles]),
        slice_axes=np.array([m[2] for m in muscles]),
        muscle_names=[m[0] for m in muscles],
        segment_names=["Hips", "LeftUpLeg"],
        axial_scale=np.array([1.0, 1.1]),
        cross_scale=np.array([1.0, 0.9]),
        n_samples=n_samples,
    )
    args.update(kw)
    return fit_criteria(**args)


# --- analytic cases ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nested():
    """Skin sphere R = 0.1 m; a spherical muscle r = 0.06 m (31 rings of 64 samples); a core
    bone r = 0.03 m at the centre and a small bone r = 0.01 m under the skin at the top."""
    rm, core, cap_r, cap_z = 0.06, 0.03, 0.01, 0.085
    centres, axes, origin, insertion = sphere_muscle(rm)
    crit = run(
        sphere(R_SKIN),
        [("core", *sphere(core)), ("cap", *sphere(cap_r, (0, 0, cap_z)))],
        [("belly", centres, axes)],
        n_samples=64,
        muscle_origins=origin[None],
        muscle_insertions=insertion[None],
    )
    return crit, dict(rm=rm, core=core, cap_r=cap_r, cap_z=cap_z)


def test_nested_spheres_everything_inside_nothing_penetrates(nested):
    crit, _ = nested
    assert crit["format"] == CRITERIA_FORMAT
    ms, bv = crit["muscle_samples_in_skin"], crit["bone_vertices_in_skin"]
    assert ms["fraction"] == 1.0 and ms["outside"] == 0 and ms["max_outside_m"] == 0.0
    assert ms["points"] == 31 * 64 == crit["counts"]["muscle_samples"]
    assert bv["fraction"] == 1.0 and bv["worst_bones"] == []
    pen = crit["muscle_bone_penetration"]
    assert pen["max_m"] == 0.0 and pen["p95_m"] == 0.0 and pen["penetrating_samples"] == 0


def test_nested_spheres_fat_thickness_is_skin_minus_muscle_radius(nested):
    crit, g = nested
    fat = crit["fat_thickness"]
    expected = R_SKIN - g["rm"]
    # The muscle polyhedron lies inside its sphere by at most rm (1 - cos(pi/32) cos(pi/64)).
    slack = g["rm"] * (1 - math.cos(math.pi / 32) * math.cos(math.pi / 64))
    for key in ("min_m", "p5_m", "p50_m", "p95_m"):
        assert expected - 1e-6 <= fat[key] <= expected + slack + 1e-6, (key, fat[key])
    assert fat["vertices_inside_muscle"] == 0
    # Vertices nearer the cap bone than the muscle do not count (bone under the skin).
    skin_v = sphere(R_SKIN)[0]
    d_cap = np.linalg.norm(skin_v - [0, 0, g["cap_z"]], axis=1) - g["cap_r"]
    clear_muscle = int((d_cap > expected + 1e-3).sum())
    ambiguous = int((np.abs(d_cap - expected) <= 1e-3).sum())
    covered = fat["muscle_covered_vertices"]
    assert clear_muscle <= covered <= clear_muscle + ambiguous, (clear_muscle, covered)
    assert clear_muscle < len(skin_v)  # the cap really takes some vertices
    print(f"fat {fat['p50_m']:.5f} m (expected {expected}), {covered} of {len(skin_v)} vertices")


def test_nested_spheres_volume_fractions_are_the_analytic_ratios(nested):
    crit, g = nested
    vol = crit["volumes"]
    assert vol["skin_m3"] == pytest.approx(4 / 3 * math.pi * R_SKIN**3, rel=3e-3)
    bone_ratio = (g["core"] ** 3 + g["cap_r"] ** 3) / R_SKIN**3
    assert vol["bone_fraction"] == pytest.approx(bone_ratio, rel=5e-3)
    # 31 x 64 polyhedron: about 1 % short of the sphere; the skin icosphere 0.22 %.
    assert vol["muscle_fraction"] == pytest.approx((g["rm"] / R_SKIN) ** 3, rel=1.5e-2)
    assert vol["muscle_fraction"] < (g["rm"] / R_SKIN) ** 3 / 0.9978 + 1e-12


def test_penetration_depth_of_a_muscle_through_a_bone_is_analytic_even_with_holes():
    rb, rho, n = 0.03, 0.01, 20
    centres, axes = straight_muscle([0, 0, -0.04], [0, 0, 0.04], 5, rho)
    # a second muscle inside the bone's bounding box but outside the ball (box corner)
    corner, corner_axes = straight_muscle([0.024, 0.024, -0.02], [0.024, 0.024, 0.02], 5, 0.001)
    samples = slice_samples(centres[None], axes[None], n).reshape(-1, 3)
    want = np.maximum(rb - np.linalg.norm(samples, axis=1), 0.0)
    bone_v, bone_f = sphere(rb)
    rng = np.random.default_rng(4)
    damaged = bone_f[rng.permutation(len(bone_f))[: int(0.98 * len(bone_f))]].copy()
    flip = rng.random(len(damaged)) < 0.05
    damaged[flip] = damaged[flip][:, ::-1]
    assert trimesh.Trimesh(bone_v, damaged, process=False).is_watertight is False
    for faces, tol in ((bone_f, 1e-4), (damaged, 2.5e-3)):
        crit = run(
            sphere(R_SKIN),
            [("ball", bone_v, faces)],
            [("through", centres, axes), ("corner", corner, corner_axes)],
            n_samples=n,
        )
        pen = crit["muscle_bone_penetration"]
        assert pen["penetrating_samples"] == int((want > 0).sum()) == 60
        assert pen["fraction"] == pytest.approx(60 / 200)
        assert pen["max_m"] == pytest.approx(rb - rho, abs=tol)
        assert pen["p95_m"] == pytest.approx(np.percentile(want[want > 0], 95), abs=tol)
        assert [w["name"] for w in pen["worst_muscles"]] == ["through"]
        assert pen["worst_muscles"][0]["bone"] == "ball"
    print(f"penetration max {pen['max_m']:.5f} m with holes and flipped faces (exact {rb - rho})")


def test_inside_fractions_count_parts_outside_the_skin():
    inner_c, inner_a = straight_muscle([-0.05, 0, 0], [0.05, 0, 0], 5, 0.005, axis=0)
    cross_c = np.array([[x, 0.0, 0.0] for x in (0.02, 0.05, 0.08, 0.12, 0.15)])
    _, cross_a = straight_muscle([0, 0, 0], [1, 0, 0], 5, 0.005, axis=0)
    inside_bone = ("inside", *sphere(0.02, (0.0, 0.0, -0.04), subdivisions=3))
    outside_bone = ("outside", *sphere(0.02, (0.3, 0.0, 0.0), subdivisions=2))
    crit = run(
        sphere(R_SKIN),
        [inside_bone, outside_bone],
        [("inner", inner_c, inner_a), ("crossing", cross_c, cross_a)],
    )
    ms = crit["muscle_samples_in_skin"]
    assert ms["fraction"] == pytest.approx((100 + 60) / 200)
    assert ms["outside"] == 40
    assert [w["name"] for w in ms["worst_muscles"]] == ["crossing"]
    assert ms["worst_muscles"][0]["outside_fraction"] == pytest.approx(0.4)
    # farthest sample: (0.15, +-0.005, 0) etc., 0.15008 m from the centre
    assert ms["max_outside_m"] == pytest.approx(math.hypot(0.15, 0.005) - R_SKIN, abs=2e-4)
    bv = crit["bone_vertices_in_skin"]
    n_in, n_out = len(inside_bone[1]), len(outside_bone[1])
    assert bv["fraction"] == pytest.approx(n_in / (n_in + n_out))
    assert bv["worst_bones"] == [
        {
            "name": "outside",
            "outside_fraction": 1.0,
            "outside": n_out,
            "max_outside_m": pytest.approx(0.3 + 0.02 - R_SKIN, abs=2e-4),
        }
    ]
    # the crossing muscle pierces the skin at its vertex (0.1, 0, 0): fat there is minus the
    # 20-gon's inradius
    fat = crit["fat_thickness"]
    assert fat["vertices_inside_muscle"] >= 1
    assert fat["min_m"] == pytest.approx(-0.005 * math.cos(math.pi / 20), abs=2e-5)


def test_farthest_and_largest_share_bones_are_named_apart():
    """A big bone poking far out with a small cap and a small bone wholly but barely outside:
    the summary names the first for the distance and the second for the share."""
    c, a = straight_muscle([0, 0, -0.01], [0, 0, 0.01], 5, 0.005)
    poking = ("poking", *sphere(0.05, (0.08, 0.0, 0.0), subdivisions=3))  # out to 0.13
    grazing = ("grazing", *sphere(0.004, (0.0, 0.0, 0.106), subdivisions=2))  # 0.002-0.01 out
    crit = run(sphere(R_SKIN), [poking, grazing], [("m", c, a)])
    bv = crit["bone_vertices_in_skin"]
    assert bv["max_outside_name"] == "poking"
    assert bv["max_outside_m"] == pytest.approx(0.13 - R_SKIN, abs=1e-3)
    assert [w["name"] for w in bv["worst_bones"]] == ["grazing", "poking"]
    line = next(x for x in format_criteria_table(crit).splitlines() if x.startswith("bone"))
    assert "max 30.0 mm (poking), largest share out grazing (100.00 %)" in line
    assert crit["muscle_samples_in_skin"]["max_outside_name"] == ""


def _mirrored(v, f, permute_seed=None):
    """Mirror a mesh about x = 0 (faces flipped to stay outward), optionally reorder vertices."""
    mv, mf = mirror_x(v, 0.0), f[:, ::-1].copy()
    if permute_seed is not None:
        perm = np.random.default_rng(permute_seed).permutation(len(mv))
        inverse = np.argsort(perm)
        mv, mf = mv[perm], inverse[mf]
    return mv, mf


@pytest.fixture(scope="module")
def symmetric_fit():
    """Mirror-image bone and muscle pairs in a skin sphere R = 0.2 m, x = 0 the mirror plane."""
    fv, ff = sphere(0.02, (0.06, 0.01, -0.05), subdivisions=3)
    hv, hf = sphere(0.015, (0.09, -0.02, 0.06), subdivisions=2)
    bones = [
        ("l_femur", fv, ff),
        ("r_femur", *_mirrored(fv, ff, permute_seed=1)),
        ("humerus_l", hv, hf),
        ("humerus_r", *_mirrored(hv, hf)),
        ("skull", *sphere(0.03, (0.0, 0.0, 0.12), subdivisions=2)),
    ]
    a_c, a_a = straight_muscle([0.05, 0.0, -0.1], [0.07, 0.02, 0.0], 5, 0.01)
    d_c, d_a = straight_muscle([0.08, -0.03, 0.05], [0.11, -0.01, 0.09], 5, 0.008)
    s_c, s_a = straight_muscle([0.03, 0.03, 0.0], [0.03, 0.03, 0.05], 5, 0.004)
    m_a = mirror_x(a_a, 0.0)
    muscles = [
        ("a_l", a_c, a_a),
        ("a_r", mirror_x(a_c, 0.0), m_a),
        ("DELT1_left", d_c, d_a),
        ("DELT1", mirror_x(d_c, 0.0), mirror_x(d_a, 0.0)),
        ("solo_l", s_c, s_a),
    ]
    return sphere(0.2), bones, muscles


def _shifted(bones, muscles, d):
    return (
        [(n, v + d, f) for n, v, f in bones],
        [(n, c + d, a) for n, c, a in muscles],
    )


def test_symmetric_fit_has_zero_asymmetry(symmetric_fit):
    skin, bones, muscles = symmetric_fit
    sym = run(skin, bones, muscles)["symmetry"]
    assert sym["plane"] == "skin mean x" and abs(sym["sagittal_x_m"]) < 1e-15
    assert sym["muscles"]["pairs"] == 2 and sym["muscles"]["unpaired"] == ["solo_l"]
    assert sym["muscles"]["rms_m"] < 1e-12 and sym["muscles"]["max_m"] < 1e-12
    assert sym["bones"]["pairs"] == 2 and sym["bones"]["unpaired"] == []
    assert sym["bones"]["centroid_max_m"] < 1e-12
    assert sym["bones"]["surface_max_m"] < 1e-6  # float32 closest-point queries


def test_sideways_shift_gives_twice_the_shift(symmetric_fit):
    skin, bones, muscles = symmetric_fit
    d = 0.004
    sb, sm = _shifted(bones, muscles, np.array([d, 0.0, 0.0]))
    sym = run(skin, sb, sm, sagittal_x=0.0)["symmetry"]
    assert sym["plane"] == "given"
    assert sym["muscles"]["rms_m"] == pytest.approx(2 * d, abs=1e-12)
    assert sym["muscles"]["max_m"] == pytest.approx(2 * d, abs=1e-12)
    assert sym["bones"]["centroid_rms_m"] == pytest.approx(2 * d, abs=1e-12)
    # the pole vertex along x is 2 d from the other sphere's pole vertex, its closest point
    assert sym["bones"]["surface_max_m"] == pytest.approx(2 * d, abs=1e-6)
    assert 0.0 < sym["bones"]["surface_rms_m"] < 2 * d
    worst = sym["muscles"]["worst_pairs"]
    assert {(w["left"], w["right"]) for w in worst} == {("a_l", "a_r"), ("DELT1_left", "DELT1")}


def test_mirror_plane_is_estimated_from_the_skin(symmetric_fit):
    skin, bones, muscles = symmetric_fit
    shift = np.array([0.05, 0.0, 0.0])
    sb, sm = _shifted(bones, muscles, shift)
    moved_skin = (skin[0] + shift, skin[1])
    estimated = run(moved_skin, sb, sm)["symmetry"]
    assert estimated["sagittal_x_m"] == pytest.approx(0.05, abs=1e-12)
    assert estimated["muscles"]["max_m"] < 1e-12
    given = run(moved_skin, sb, sm, sagittal_x=0.0)["symmetry"]
    assert given["muscles"]["max_m"] == pytest.approx(0.1, abs=1e-12)


def test_pairing_rules():
    names = [
        "x_l",
        "x_r",
        "DELT1",
        "DELT1_left",
        "l_femur",
        "r_femur",
        "skull",
        "tib_right",
        "tib_left",
        "lonely_r",
        "firstmc_l",
        "1mc_r",
    ]
    pairs, unpaired = pair_left_right(names)
    got = {(names[a], names[b]) for a, b in pairs}
    assert got == {
        ("x_l", "x_r"),
        ("DELT1_left", "DELT1"),
        ("l_femur", "r_femur"),
        ("tib_left", "tib_right"),
    }
    assert unpaired == ["1mc_r", "firstmc_l", "lonely_r"]
    with pytest.raises(InputError, match="two 'l'-side entries"):
        pair_left_right(["a_l", "l_a", "a_left"])


def test_scale_factors_are_reported_by_segment(nested):
    sc = nested[0]["scale_factors"]
    assert sc["segments"] == {
        "Hips": {"axial": 1.0, "cross": 1.0},
        "LeftUpLeg": {"axial": 1.1, "cross": 0.9},
    }
    assert (sc["axial_min"], sc["axial_max"], sc["cross_min"], sc["cross_max"]) == (
        1.0,
        1.1,
        0.9,
        1.0,
    )


def test_bad_input_gives_one_clear_error(nested):
    skin = sphere(R_SKIN)
    bone = ("b", *sphere(0.02))
    c, a = straight_muscle([0, 0, -0.01], [0, 0, 0.01], 5, 0.005)
    ok = dict(skin=skin, bones=[bone], muscles=[("m", c, a)])
    with pytest.raises(InputError, match=r"slice_axes: expected shape \(1, 5, 2, 3\)"):
        run(ok["skin"], ok["bones"], [("m", c, a[:, :1])])
    with pytest.raises(InputError, match="bone_offsets"):
        run(skin, [bone], [("m", c, a)], bone_offsets=np.array([0, 5]))
    with pytest.raises(InputError, match="joins vertices of different bones"):
        two = [bone, ("b2", *sphere(0.01, (0.05, 0, 0)))]
        bf = bones_of(two)[1]
        bf = bf.copy()
        bf[0, 0] = len(bone[1]) + 1
        run(skin, two, [("m", c, a)], bone_faces=bf)
    with pytest.raises(InputError, match="muscle_names: expected 1 names"):
        run(skin, [bone], [("m", c, a)], muscle_names=["m", "n"])
    with pytest.raises(InputError, match="slice_centres: contains NaN"):
        run(skin, [bone], [("m", np.where(c == 0, np.nan, c), a)])
    with pytest.raises(InputError, match="skin_faces: vertex indices"):
        run(skin, [bone], [("m", c, a)], skin_faces=skin[1] + 1)
    with pytest.raises(InputError, match="n_samples"):
        run(skin, [bone], [("m", c, a)], n_samples=2)
    with pytest.raises(InputError, match="skin: enclosed volume"):
        run((skin[0], skin[1][:, ::-1]), [bone], [("m", c, a)])


def _walk(value, path="criteria"):
    """Every leaf of a JSON-ready tree, with its path; fails on non-JSON types."""
    if isinstance(value, dict):
        for k, v in value.items():
            assert type(k) is str, path
            yield from _walk(v, f"{path}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _walk(v, f"{path}[{i}]")
    else:
        assert value is None or type(value) in (str, int, float, bool), (path, type(value))
        yield path, value


def test_json_is_plain_and_the_table_handles_missing_values():
    # a muscle inside a bone: no skin vertex lies over muscle, so fat values are None
    c, a = straight_muscle([0, 0, -0.01], [0, 0, 0.01], 5, 0.005)
    crit = run(sphere(R_SKIN), [("big", *sphere(0.05))], [("m", c, a)])
    assert crit["fat_thickness"]["p50_m"] is None
    assert crit["fat_thickness"]["muscle_covered_vertices"] == 0
    assert crit["muscle_bone_penetration"]["penetrating_samples"] == 100
    list(_walk(crit))
    assert json.loads(json.dumps(crit, allow_nan=False)) == crit
    table = format_criteria_table(json.loads(json.dumps(crit)))
    assert "fat layer p5 / p50 / p95" in table and "- / - / -" in table
    assert len(table.splitlines()) == 10


# --- helpers against fitting.resample ---------------------------------------------------------


@pytest.fixture(scope="module")
def john_fit():
    """The generic model mapped into john by segment maps, PCSA slices on the mapped sites."""
    from fitting.scaling import segment_maps
    from scenes.body import builtin_body
    from scenes.generic_model import load_generic_model

    generic, body = load_generic_model(), builtin_body("john")
    maps = segment_maps(generic.skeleton, body.skeleton)
    bone_v = [maps.apply(b.vertices, np.full(len(b.vertices), b.segment)) for b in generic.bones]
    offsets = np.concatenate([[0], np.cumsum([len(v) for v in bone_v])])
    slices = [
        slices_from_pcsa(maps.apply(m.sites, m.site_segments), m.radius) for m in generic.muscles
    ]
    args = dict(
        skin_vertices=body.vertices,
        skin_faces=body.faces,
        bone_vertices=np.concatenate(bone_v),
        bone_faces=np.concatenate(
            [b.faces + o for b, o in zip(generic.bones, offsets[:-1], strict=True)]
        ),
        bone_offsets=offsets,
        bone_names=[b.mesh for b in generic.bones],
        slice_centres=np.array([s.centres for s in slices]),
        slice_axes=np.array([s.axes for s in slices]),
        muscle_names=[m.name for m in generic.muscles],
        segment_names=maps.names,
        axial_scale=maps.axial_scale,
        cross_scale=maps.cross_scale,
        muscle_origins=np.array([s.origin for s in slices]),
        muscle_insertions=np.array([s.insertion for s in slices]),
        sagittal_x=0.0,
    )
    fit_criteria(**args)  # warm: kernel load
    start = time.perf_counter()
    crit = fit_criteria(**args)
    elapsed = time.perf_counter() - start
    print(f"\nfit_criteria on john (416 muscles, 103 bones): {elapsed:.2f} s")
    print(format_criteria_table(crit))
    return args, slices, crit


def test_muscle_meshes_are_muscle_mesh_for_every_real_muscle(john_fit):
    args, slices, _ = john_fit
    verts, faces, offsets = muscle_meshes(
        args["slice_centres"],
        args["slice_axes"],
        20,
        args["muscle_origins"],
        args["muscle_insertions"],
    )
    per_face = len(faces) // len(slices)
    for m in (0, 57, 200, 415):
        v, f = muscle_mesh(slices[m], 20)
        np.testing.assert_allclose(verts[offsets[m] : offsets[m + 1]], v, atol=1e-12)
        np.testing.assert_array_equal(faces[m * per_face : (m + 1) * per_face] - offsets[m], f)
    rings = slice_samples(args["slice_centres"], args["slice_axes"], 20)
    np.testing.assert_allclose(verts[offsets[0] + 1 : offsets[1] - 1], rings[0].reshape(-1, 3))
    vols = part_volumes(verts, faces, offsets)
    ref = [trimesh.Trimesh(*muscle_mesh(s, 20), process=False).volume for s in slices[:20]]
    np.testing.assert_allclose(vols[:20], ref, rtol=1e-9)
    assert np.all(vols > 0)


def test_muscle_capsules_contain_the_real_muscles(john_fit):
    """The culling bound of the inside test: mesh vertices and every point a muscle's winding
    number puts inside lie within one of that muscle's capsules."""
    args, slices, _ = john_fit
    c, a = args["slice_centres"], args["slice_axes"]
    o, i = args["muscle_origins"], args["muscle_insertions"]
    start, cap_a, cap_b, cap_r = muscle_capsules(c, a, o, i, margin=0.0)
    verts, faces, offsets = muscle_meshes(c, a, 20, o, i)
    per_face = len(faces) // len(slices)
    rng = np.random.default_rng(2)

    def in_capsules(m, p):
        ab = cap_b[start[m] : start[m + 1]] - cap_a[start[m] : start[m + 1]]
        ap = p[:, None, :] - cap_a[start[m] : start[m + 1]]
        t = np.clip(np.einsum("pkj,kj->pk", ap, ab) / np.einsum("kj,kj->k", ab, ab), 0, 1)
        d = np.linalg.norm(ap - t[..., None] * ab, axis=2)
        return np.any(d <= cap_r[start[m] : start[m + 1]] + 1e-12, axis=1)

    for m in rng.choice(len(slices), 25, replace=False):
        v = verts[offsets[m] : offsets[m + 1]]
        f = faces[m * per_face : (m + 1) * per_face] - offsets[m]
        assert in_capsules(m, v).all()
        lo, hi = v.min(axis=0), v.max(axis=0)
        p = rng.uniform(lo, hi, (400, 3))
        inside = points_inside(v, f, p)
        assert in_capsules(m, p[inside]).all()


# --- the real data ----------------------------------------------------------------------------


def test_john_criteria_are_finite_and_in_range(john_fit):
    args, _, crit = john_fit
    for path, value in _walk(crit):
        if isinstance(value, float):
            assert math.isfinite(value), path
    assert json.loads(json.dumps(crit, allow_nan=False)) == crit
    counts = crit["counts"]
    assert counts == {
        "skin_vertices": 13380,
        "bones": 103,
        "bone_vertices": 144439,
        "muscles": 416,
        "slices_per_muscle": 5,
        "samples_per_slice": 20,
        "muscle_samples": 41600,
    }
    for key in ("muscle_samples_in_skin", "bone_vertices_in_skin"):
        part = crit[key]
        assert 0.0 < part["fraction"] <= 1.0 and part["max_outside_m"] >= 0.0
        assert len(part[f"worst_{key.split('_')[0]}s"]) <= 10
    pen = crit["muscle_bone_penetration"]
    assert 0.0 <= pen["p95_m"] <= pen["max_m"] < 0.05
    fat = crit["fat_thickness"]
    assert fat["min_m"] <= fat["p5_m"] <= fat["p50_m"] <= fat["p95_m"] < 0.2
    assert 0 < fat["muscle_covered_vertices"] <= 13380
    vol = crit["volumes"]
    assert vol["skin_m3"] == pytest.approx(0.0633, rel=0.05)  # ~63 kg man
    assert 0.03 < vol["bone_fraction"] < 0.2 and vol["muscle_fraction"] > 0.1
    sc = crit["scale_factors"]
    assert list(sc["segments"]) == list(args["segment_names"])
    assert [s["axial"] for s in sc["segments"].values()] == list(args["axial_scale"])
    sym = crit["symmetry"]
    assert sym["muscles"]["pairs"] == 208 and sym["muscles"]["unpaired"] == []
    assert sym["bones"]["pairs"] == 40 and sym["bones"]["unpaired"] == []
    # john and MyoFullBody's bones are mirror-symmetric to well under a millimetre
    assert sym["bones"]["centroid_max_m"] < 1e-3 and sym["bones"]["surface_max_m"] < 2e-3
    assert sym["muscles"]["rms_m"] < 0.01


def test_john_inside_counts_match_the_winding_number(john_fit):
    """Skin inside test (3-ray vote) against scenes.inside's winding number, and the
    culled per-bone penetration depth against per-bone signed distances."""
    args, _, crit = john_fit
    samples = slice_samples(args["slice_centres"], args["slice_axes"], 20).reshape(-1, 3)
    inside = points_inside(args["skin_vertices"], args["skin_faces"], samples)
    ms = crit["muscle_samples_in_skin"]
    assert abs(ms["outside"] - int((~inside).sum())) <= 5, (ms["outside"], (~inside).sum())
    bone_v = args["bone_vertices"][::9]
    bone_in = points_inside(args["skin_vertices"], args["skin_faces"], bone_v)
    frac = crit["bone_vertices_in_skin"]["fraction"]
    assert frac == pytest.approx(bone_in.mean(), abs=0.01)
    # depth inside bones, bone by bone, with scenes.inside (no culling, its own centring)
    offsets, faces = args["bone_offsets"], args["bone_faces"]
    owner = np.searchsorted(offsets, faces[:, 0], side="right") - 1
    depth = np.zeros(len(samples))
    for b in range(len(offsets) - 1):
        v = args["bone_vertices"][offsets[b] : offsets[b + 1]]
        near = np.all((samples >= v.min(axis=0)) & (samples <= v.max(axis=0)), axis=1)
        if near.any():
            sd = signed_distance(v, faces[owner == b] - offsets[b], samples[near])
            depth[near] = np.maximum(depth[near], -sd)
    pen = crit["muscle_bone_penetration"]
    assert pen["max_m"] == pytest.approx(depth.max(), abs=1e-5)
    assert abs(pen["penetrating_samples"] - int((depth > 0).sum())) <= 0.002 * len(samples)
    print(f"penetration {pen['penetrating_samples']} samples, max {pen['max_m']:.4f} m")
