"""Built-in bodies, user skins and the winding-number inside test, on real data."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from scenes import makehuman as mh
from scenes.body import (
    BUILTIN_BODIES,
    LEAF_TAIL_FRACTION,
    Body,
    body_from_macros,
    builtin_body,
    default_tails,
    edge_report,
    load_user_body,
    save_skeleton_json,
)
from scenes.errors import InputError, SkinError
from scenes.frames import MAKEHUMAN_UNIT_M, YUP_TO_CANONICAL, yup_points_to_canonical
from scenes.inside import points_inside, signed_distance
from scenes.skeleton import JOINT_INDEX, JOINT_NAMES, JOINT_PARENTS

NAMES = list(BUILTIN_BODIES)


@pytest.fixture(scope="module")
def bodies() -> dict[str, Body]:
    return {n: builtin_body(n) for n in NAMES}


@pytest.fixture(scope="module")
def john_files(tmp_path_factory, bodies):
    """john written as OBJ/PLY/STL/GLB plus its skeleton JSON."""
    folder = tmp_path_factory.mktemp("john")
    mesh = bodies["john"].to_trimesh()
    paths = {ext: folder / f"john.{ext}" for ext in ("obj", "ply", "stl", "glb")}
    for path in paths.values():
        mesh.export(path)
    paths["json"] = folder / "john.json"
    save_skeleton_json(bodies["john"], paths["json"])
    return paths


# --- built-in bodies --------------------------------------------------------------------------


def test_builtin_catalogue():
    assert {"john", "eric", "mary", "max"} <= set(BUILTIN_BODIES)
    for spec in BUILTIN_BODIES.values():
        assert isinstance(spec["description"], str) and "\n" not in spec["description"]
    with pytest.raises(InputError, match="known: john, eric, mary, max"):
        builtin_body("bob")


def test_plausible_heights_and_masses(bodies):
    h = {n: b.height_m for n, b in bodies.items()}
    m = {n: b.mass_kg for n, b in bodies.items()}
    # Measured: john 1.730 m 63.3 kg, eric 1.846 m 59.6 kg, mary 1.662 m 53.2 kg, max 78.1 kg.
    assert 1.70 <= h["john"] <= 1.85 and 60 <= m["john"] <= 95
    assert h["eric"] >= h["john"] + 0.05 and m["eric"] < m["john"]
    assert 1.55 <= h["mary"] <= 1.75
    assert m["max"] > m["john"]
    for b in bodies.values():
        assert b.mass_kg == pytest.approx(1000.0 * b.volume_m3)
        assert b.volume_m3 == pytest.approx(b.to_trimesh().volume, rel=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_body_structure(bodies, name):
    b = bodies[name]
    assert b.name == name and b.source == "makehuman:anny==0.6.2"
    assert b.macros == mh.resolve_macros(BUILTIN_BODIES[name]["macros"])
    assert b.vertices.shape == (13380, 3) and b.faces.shape == (26756, 3)
    assert b.skeleton.names == JOINT_NAMES
    assert np.array_equal(b.skeleton.parents, JOINT_PARENTS)
    # Placement: feet on the floor, pelvis over the origin.
    assert b.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    assert np.abs(b.skeleton.heads[JOINT_INDEX["Hips"], :2]).max() < 1e-12
    # Canonical frame: Z up (head top above the pelvis), faces -Y (toes in front of the heels),
    # left is +X.
    sk = b.skeleton.heads
    assert sk[JOINT_INDEX["Head"], 2] > sk[JOINT_INDEX["Hips"], 2] + 0.4
    assert b.skeleton.tails[JOINT_INDEX["LeftToeBase"], 1] < sk[JOINT_INDEX["LeftFoot"], 1]
    assert sk[JOINT_INDEX["LeftArm"], 0] > 0.1 > -0.1 > sk[JOINT_INDEX["RightArm"], 0]


@pytest.mark.parametrize("name", NAMES)
def test_skin_watertight_and_consistent(bodies, name):
    b = bodies[name]
    mesh = b.to_trimesh()
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.euler_number == 2
    assert edge_report(b.faces) == {
        "boundary_edges": 0, "holes": 0, "nonmanifold_edges": 0, "misoriented_edges": 0
    }  # fmt: skip
    assert b.volume_m3 > 0


@pytest.mark.parametrize("name", NAMES)
def test_joint_heads_strictly_inside(bodies, name):
    b = bodies[name]
    d = signed_distance(b.vertices, b.faces, b.skeleton.heads)
    # Closest to the skin: the toe joints, measured 2.7-4.5 mm deep.
    assert np.all(d < -1e-3), dict(zip(JOINT_NAMES, np.round(d * 1000, 2), strict=True))
    assert np.all(points_inside(b.vertices, b.faces, b.skeleton.heads))


def test_skeleton_from_morphed_cubes(bodies):
    """Heads/tails are the rig's vertex means on the morphed mesh, moved like the skin."""
    b = bodies["eric"]
    asset = mh.load_asset()
    morphed = mh.morph_vertices(asset, b.macros)
    heads, tails = mh.rig_heads_tails(asset, morphed)
    skin = yup_points_to_canonical(morphed[: asset.body_vertex_count], MAKEHUMAN_UNIT_M)
    shift = b.vertices[0] - skin[0]
    np.testing.assert_allclose(b.vertices, skin + shift, atol=1e-12)
    np.testing.assert_allclose(
        b.skeleton.heads, yup_points_to_canonical(heads, MAKEHUMAN_UNIT_M) + shift, atol=1e-12
    )
    np.testing.assert_allclose(
        b.skeleton.tails, yup_points_to_canonical(tails, MAKEHUMAN_UNIT_M) + shift, atol=1e-12
    )
    # A taller body has a longer leg: the knee-to-ankle bone of eric beats john's.
    leg = JOINT_INDEX["LeftLeg"]
    lengths = {n: np.linalg.norm(bodies[n].skeleton.bone_vectors[leg]) for n in ("john", "eric")}
    assert lengths["eric"] > lengths["john"] * 1.03


@pytest.mark.parametrize("name", NAMES)
def test_lbs_normalised(bodies, name):
    b = bodies[name]
    assert b.lbs_indices.shape == b.lbs_weights.shape == (13380, 7)
    assert np.abs(b.lbs_weights.sum(axis=1, dtype=np.float64) - 1.0).max() < 1e-6
    dense = b.lbs_dense()
    assert dense.shape == (13380, 31) and dense.dtype == np.float32
    assert np.abs(dense.sum(axis=1, dtype=np.float64) - 1.0).max() < 1e-6
    assert dense.min() >= 0.0


def test_custom_macros_and_readonly():
    b = body_from_macros({"gender": 0.3, "weight": 0.8}, name="custom")
    assert b.macros["gender"] == 0.3 and b.macros["weight"] == 0.8
    assert 1.5 < b.height_m < 1.8
    with pytest.raises(ValueError):
        builtin_body("john").vertices[0, 0] = 1.0  # cached bodies are read-only
    with pytest.raises(InputError, match="'age'"):
        body_from_macros({"age": 0.2})


# --- user skins -------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", ["obj", "ply", "glb"])
def test_user_skin_round_trip(bodies, john_files, ext):
    john = bodies["john"]
    u = load_user_body(john_files[ext], john_files["json"])
    assert u.name == "john" and u.macros == {} and u.source == str(john_files[ext])
    assert np.array_equal(u.faces, john.faces)
    np.testing.assert_allclose(u.vertices, john.vertices, atol=1e-6)
    np.testing.assert_allclose(u.skeleton.heads, john.skeleton.heads, atol=1e-6)
    np.testing.assert_allclose(u.skeleton.tails, john.skeleton.tails, atol=1e-6)
    assert u.skeleton.names == JOINT_NAMES
    assert u.mass_kg == pytest.approx(john.mass_kg, rel=1e-5)
    # Fallback weights: 2 nearest bones, normalised.
    assert u.lbs_indices.shape == (13380, 2)
    assert np.abs(u.lbs_weights.sum(1, dtype=np.float64) - 1).max() < 1e-6
    top = np.argmax(u.vertices[:, 2])
    assert JOINT_NAMES[u.lbs_indices[top, 0]] == "Head"


def test_textured_quad_obj_keeps_its_surface(bodies, john_files, tmp_path):
    """john written as the quads MakeHuman models, with UVs, a material and a texture: the
    body keeps the file's vertex order, quads, UVs per corner and the texture's path; the
    simulation's triangles are the quads' halves."""
    john = bodies["john"]
    quads = john.surface.face_indices.reshape(-1, 4)
    uvs = john.surface.uvs
    image = tmp_path / "tex" / "skin.png"
    image.parent.mkdir()
    from PIL import Image

    Image.new("RGB", (4, 4), (200, 150, 120)).save(image)
    (tmp_path / "john.mtl").write_text("newmtl skin\nKd 1 1 1\nmap_Kd -s 1 1 1 tex/skin.png\n")
    lines = ["mtllib john.mtl", "o john"]
    lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in john.vertices]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in uvs]
    lines.append("usemtl skin")
    lines += [
        "f " + " ".join(f"{a + 1}/{4 * q + k + 1}" for k, a in enumerate(quad))
        for q, quad in enumerate(quads)
    ]
    obj = tmp_path / "john.obj"
    obj.write_text("\n".join(lines) + "\n")
    u = load_user_body(obj, john_files["json"])
    np.testing.assert_allclose(u.vertices, john.vertices, atol=1e-8)
    assert np.array_equal(u.faces, john.faces)
    assert (u.surface.face_counts == 4).all()
    assert np.array_equal(u.surface.face_indices, john.surface.face_indices)
    assert np.array_equal(u.surface.uvs, uvs)
    assert u.surface.texture == str(image.resolve()) and u.surface.subdivision == "none"


def test_user_skin_stl_is_welded(bodies, john_files):
    """STL stores three vertices per triangle; exact duplicates are welded back."""
    john = bodies["john"]
    u = load_user_body(john_files["stl"], john_files["json"])
    assert len(u.vertices) == len(john.vertices) and len(u.faces) == len(john.faces)
    assert np.array_equal(
        np.unique(u.vertices.astype(np.float32), axis=0),
        np.unique(john.vertices.astype(np.float32), axis=0),
    )
    assert u.volume_m3 == pytest.approx(john.volume_m3, rel=1e-5)


def _write_skeleton(path, spec):
    path.write_text(json.dumps(spec))
    return path


def test_user_skin_units_and_y_up(bodies, john_files, tmp_path):
    """The same body in Y-up decimetres (MakeHuman's convention) loads back canonical."""
    john = bodies["john"]
    to_yup = YUP_TO_CANONICAL.T  # a rotation: its inverse is its transpose
    mesh = trimesh.Trimesh((john.vertices @ to_yup.T) * 10.0, john.faces, process=False)
    mesh.export(tmp_path / "yup.ply")
    spec = json.loads(john_files["json"].read_text())
    spec["unit"], spec["up"] = "dm", "Y"
    for joint in spec["joints"].values():
        joint["position"] = (np.array(joint["position"]) @ to_yup.T * 10.0).tolist()
        del joint["tail"]
    spec["landmarks"] = {
        k: (np.array(p) @ to_yup.T * 10.0).tolist() for k, p in spec.get("landmarks", {}).items()
    }
    u = load_user_body(tmp_path / "yup.ply", _write_skeleton(tmp_path / "yup.json", spec))
    np.testing.assert_allclose(u.vertices, john.vertices, atol=1e-6)
    np.testing.assert_allclose(u.skeleton.heads, john.skeleton.heads, atol=1e-6)
    # Derived tails: Hips -> LowerBack (the coincident hip joints are left out), leaves extend
    # their parent bone.
    h = john.skeleton.heads
    t = u.skeleton.tails
    np.testing.assert_allclose(t[JOINT_INDEX["Hips"]], h[JOINT_INDEX["LowerBack"]], atol=1e-6)
    np.testing.assert_allclose(t[JOINT_INDEX["LeftUpLeg"]], h[JOINT_INDEX["LeftLeg"]], atol=1e-6)
    head, neck1 = h[JOINT_INDEX["Head"]], h[JOINT_INDEX["Neck1"]]
    np.testing.assert_allclose(
        t[JOINT_INDEX["Head"]], head + LEAF_TAIL_FRACTION * (head - neck1), atol=1e-6
    )
    np.testing.assert_allclose(t, default_tails(u.skeleton.heads), atol=1e-12)


def test_hole_is_reported(bodies, john_files, tmp_path):
    john = bodies["john"]
    faces = np.delete(john.faces, [100, 20000], axis=0)  # two separate holes
    trimesh.Trimesh(john.vertices, faces, process=False).export(tmp_path / "holes.obj")
    with pytest.raises(SkinError, match=r"holes\.obj.*2 holes / 6 boundary edges"):
        load_user_body(tmp_path / "holes.obj", john_files["json"])


def test_inconsistent_winding_is_reported(bodies, john_files, tmp_path):
    john = bodies["john"]
    faces = john.faces.copy()
    faces[500] = faces[500, ::-1]
    trimesh.Trimesh(john.vertices, faces, process=False).export(tmp_path / "flip.ply")
    with pytest.raises(SkinError, match="inconsistent winding"):
        load_user_body(tmp_path / "flip.ply", john_files["json"])


def test_inward_skin_is_flipped(bodies, john_files, tmp_path):
    john = bodies["john"]
    trimesh.Trimesh(john.vertices, john.faces[:, ::-1], process=False).export(tmp_path / "in.ply")
    u = load_user_body(tmp_path / "in.ply", john_files["json"])
    assert u.volume_m3 == pytest.approx(john.volume_m3, rel=1e-6)


def test_empty_mesh(john_files, tmp_path):
    (tmp_path / "empty.obj").write_text("# nothing here\n")
    with pytest.raises(SkinError, match=r"empty\.obj.*empty"):
        load_user_body(tmp_path / "empty.obj", john_files["json"])


def test_joint_outside_is_named(john_files, tmp_path):
    spec = json.loads(john_files["json"].read_text())
    spec["joints"]["LeftHand"]["position"][0] += 0.30  # 30 cm beyond the wrist
    path = _write_skeleton(tmp_path / "out.json", spec)
    with pytest.raises(SkinError, match=r"LeftHand \(0\.[0-9]+ m outside\)") as err:
        load_user_body(john_files["obj"], path)
    assert "RightHand" not in str(err.value)


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda s: s["joints"].pop("LeftFoot"), r"missing joint\(s\) \['LeftFoot'\]"),
        (lambda s: s["joints"].update(Tail={"position": [0, 0, 1], "parent": "Hips"}),
         r"unknown joint\(s\) \['Tail'\]"),
        (lambda s: s["joints"]["LeftLeg"].update(parent="Hips"),
         r"joints\.LeftLeg\.parent: expected 'LeftUpLeg'"),
        (lambda s: s["joints"]["Neck"].update(position=[0, 1]), r"joints\.Neck\.position"),
        (lambda s: s.update(unit="furlong"), r"field 'unit'"),
        (lambda s: s.update(up="W"), r"field 'up'"),
        (lambda s: s.update(up="X"), r"field 'front' is required with up 'X'"),
        (lambda s: s.update(up="-Z", front="+Z"), r"must be different axes"),
        (lambda s: s.update(format="bvh"), r"field 'format'"),
        (lambda s: s.update(units="cm"), r"unknown field\(s\) \['units'\]"),
    ],
)  # fmt: skip
def test_bad_skeleton_json(john_files, tmp_path, edit, needle):
    spec = json.loads(john_files["json"].read_text())
    edit(spec)
    path = _write_skeleton(tmp_path / "bad.json", spec)
    with pytest.raises(SkinError, match=needle) as err:
        load_user_body(john_files["obj"], path)
    assert "bad.json" in str(err.value)


def test_missing_files(john_files, tmp_path):
    with pytest.raises(SkinError, match="not found"):
        load_user_body(tmp_path / "nope.obj", john_files["json"])
    with pytest.raises(SkinError, match="not found"):
        load_user_body(john_files["obj"], tmp_path / "nope.json")


# --- inside / signed distance -----------------------------------------------------------------


def test_signed_distance_box_is_exact():
    box = trimesh.creation.box(extents=(2.0, 4.0, 6.0))
    pts = np.array([[0, 0, 0], [3, 0, 0], [0.5, 1.5, 2.0], [0, 0, -5], [2, 3, 0]], float)
    want = np.array([-1.0, 2.0, -0.5, 2.0, np.hypot(1.0, 1.0)])
    got = signed_distance(box.vertices, box.faces, pts)
    np.testing.assert_allclose(got, want, atol=1e-6)
    # Far from the origin: the result does not lose float32 precision.
    shifted = signed_distance(box.vertices + 1000.0, box.faces, pts + 1000.0)
    np.testing.assert_allclose(shifted, want, atol=1e-5)


def test_points_inside_sphere_matches_analytic():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    rng = np.random.default_rng(7)
    pts = rng.uniform(-1.5, 1.5, size=(4000, 3))
    r = np.linalg.norm(pts, axis=1)
    clear = np.abs(r - 1.0) > 0.01  # the facets sit within 0.3% of the sphere
    inside = points_inside(sphere.vertices, sphere.faces, pts)
    assert np.array_equal(inside[clear], r[clear] < 1.0)
    d = signed_distance(sphere.vertices, sphere.faces, pts)
    np.testing.assert_allclose(d, r - 1.0, atol=4e-3)


def test_inside_rejects_bad_input():
    with pytest.raises(ValueError, match="faces"):
        points_inside(np.zeros((3, 3)), np.array([[0, 1, 5]]), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="vertices"):
        signed_distance(np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros((1, 3)))


# --- CLI --------------------------------------------------------------------------------------


def test_bodies_command(capsys, bodies):
    from sim.app.cli import main

    assert main(["bodies", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == NAMES
    for r in rows:
        b = bodies[r["name"]]
        assert r["height_m"] == pytest.approx(b.height_m, abs=1e-4)
        assert r["mass_kg"] == pytest.approx(b.mass_kg, abs=1e-2)
        assert (r["vertices"], r["faces"]) == (13380, 26756)
    assert main(["bodies"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:4] == ["name", "description", "height", "m"]
    assert table[1].startswith("john") and "average adult male" in table[1]


def test_skeleton_json_in_a_files_own_unit_and_axes(bodies, tmp_path):
    """A mesh written in centimetres with -X up and facing +Y loads with a skeleton JSON saved
    in the same unit and axes, back to the canonical body."""
    from scenes.frames import axes_to_canonical

    john = bodies["john"]
    rot = axes_to_canonical("-X", "+Y")
    mesh = tmp_path / "john_cm.obj"
    trimesh.Trimesh(john.vertices @ rot / 0.01, john.faces, process=False).export(mesh)
    path = tmp_path / "john_cm.json"
    save_skeleton_json(john, path, unit="cm", up="-X", front="+Y")
    data = json.loads(path.read_text())
    assert (data["unit"], data["up"], data["front"]) == ("cm", "-X", "+Y")
    loaded = load_user_body(mesh, path)
    assert np.allclose(loaded.vertices, john.vertices, atol=1e-6)
    assert np.allclose(loaded.skeleton.heads, john.skeleton.heads, atol=1e-9)
    assert np.allclose(loaded.landmarks["joint-l-finger-2-1"], john.landmarks["joint-l-finger-2-1"])
