"""The MuJoCo articulated body of the built-in body `john`: structure, mass model against
trimesh's mass properties, collision geoms and filtering, joint limits, MJCF round trip."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
import trimesh

from scenes.body import builtin_body
from scenes.errors import SkinError
from scenes.skeleton import Skeleton
from sim.articulated import (
    MIN_CAPSULE_RADIUS,
    articulated_from_body,
    articulated_from_fitted,
    build_articulated,
    dense_weights,
    inside_voxel_centres,
)


@pytest.fixture(scope="module")
def john():
    return builtin_body("john")


@pytest.fixture(scope="module")
def art(john):
    return articulated_from_body(john)


@pytest.fixture(scope="module")
def model(art):
    return art.compile()


def test_voxel_volume_of_a_sphere():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    voxel = 0.005
    centres = inside_voxel_centres(sphere.vertices, sphere.faces, voxel)
    assert len(centres) * voxel**3 == pytest.approx(sphere.volume, rel=0.01)
    assert np.linalg.norm(centres, axis=1).max() < 0.1
    np.testing.assert_allclose(centres.mean(axis=0), 0.0, atol=voxel / 4)


def test_mass_is_the_skin_volume(art, john):
    mesh = john.to_trimesh()
    assert art.skin_volume == pytest.approx(mesh.volume, rel=1e-9)
    # Segment masses sum to density x voxelised volume; that is within 1% of the mesh volume
    # (measured: 0.03% at 1 cm voxels).
    assert art.masses.sum() == pytest.approx(1000.0 * art.voxel_volume, rel=1e-9)
    assert art.voxel_volume == pytest.approx(mesh.volume, rel=0.01)
    assert 50.0 < art.masses.sum() < 80.0


def test_centre_of_mass_and_inertia_match_trimesh(art, john, model):
    """Total centre of mass and inertia of all segments (parallel-axis sum) against trimesh's
    mass properties of the closed skin (density 1000): within 5 mm and 3%."""
    mesh = john.to_trimesh()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ids = [model.body(n).id for n in art.names]
    mass = model.body_mass[ids]
    com = data.xipos[ids]
    total_com = (mass[:, None] * com).sum(axis=0) / mass.sum()
    np.testing.assert_allclose(total_com, mesh.center_mass, atol=0.005)
    inertia = np.zeros((3, 3))
    for k, b in enumerate(ids):
        rot = data.ximat[b].reshape(3, 3)
        local = np.diag(model.body_inertia[b])
        r = com[k] - total_com
        inertia += rot @ local @ rot.T + mass[k] * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    reference = 1000.0 * mesh.moment_inertia
    assert np.linalg.norm(inertia - reference) / np.linalg.norm(reference) < 0.03


def test_segment_masses_are_plausible(art):
    m = dict(zip(art.names, art.masses, strict=True))
    assert all(v > 0 for v in m.values())
    assert m["LeftUpLeg"] > m["LeftLeg"] > m["LeftFoot"]
    assert m["LeftArm"] > m["LeftForeArm"] > m["LeftHand"]
    # Left and right agree within 2% for segments over 1 kg; within 10% for the small ones
    # (MakeHuman's foot weights are not mirror images: the feet differ by 7%).
    for name in art.names:
        if name.startswith("Left"):
            rel = 0.02 if m[name] > 1.0 else 0.10
            assert m[name] == pytest.approx(m[name.replace("Left", "Right")], rel=rel)
    eig = np.linalg.eigvalsh(art.inertias)
    assert (eig > 0).all()
    assert (eig[:, 0] + eig[:, 1] >= eig[:, 2] - 1e-12).all()


def test_model_structure_and_rest_frames(art, model, john):
    assert model.nbody == 1 + 31
    assert model.njnt == 31 and model.nq == 7 + 30 * 4 and model.nv == 6 + 30 * 3
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    sk = john.skeleton
    for j, name in enumerate(sk.names):
        b = model.body(name)
        joint = model.joint(name)
        assert model.jnt_bodyid[joint.id] == b.id
        expected = mujoco.mjtJoint.mjJNT_FREE if j == 0 else mujoco.mjtJoint.mjJNT_BALL
        assert model.jnt_type[joint.id] == expected
        parent = sk.parents[j]
        assert model.body_parentid[b.id] == (0 if parent < 0 else model.body(sk.names[parent]).id)
        # Body origin = joint head; body z axis along the bone.
        np.testing.assert_allclose(data.xpos[b.id], sk.heads[j], atol=1e-12)
        frame = data.xmat[b.id].reshape(3, 3)
        np.testing.assert_allclose(frame, art.rest_rotations[j], atol=1e-9)
        bone = sk.tails[j] - sk.heads[j]
        np.testing.assert_allclose(frame[:, 2], bone / np.linalg.norm(bone), atol=1e-9)
    floor = model.geom("floor")
    assert model.geom_type[floor.id] == mujoco.mjtGeom.mjGEOM_PLANE
    assert model.geom_bodyid[floor.id] == 0 and data.geom_xpos[floor.id][2] == 0.0


def test_joint_limits_from_the_generic_model(art, model):
    from musclemimic_models import get_xml_path

    generic = mujoco.MjModel.from_xml_path(str(get_xml_path("myofullbody")))
    knee = np.abs(generic.joint("knee_angle_l").range).max()
    hip = max(
        np.abs(generic.joint(f"hip_{k}_r").range).max()
        for k in ("flexion", "adduction", "rotation")
    )
    assert knee == pytest.approx(np.radians(120.0), rel=1e-4)
    for name, cone in (("LeftLeg", knee), ("RightUpLeg", hip)):
        j = model.joint(name).id
        assert model.jnt_limited[j]
        np.testing.assert_allclose(model.jnt_range[j], [0.0, cone], rtol=1e-12)
    for name in ("Hips", "LHipJoint", "Neck1", "LThumb"):
        assert not model.jnt_limited[model.joint(name).id]


def test_collision_filtering(art, model, john):
    data = mujoco.MjData(model)
    data.qpos[2] -= 0.005  # sink the rest pose 5 mm into the floor
    mujoco.mj_forward(model, data)
    floor = model.geom("floor").id
    # At rest only the feet touch anything (the floor).
    assert data.ncon > 0
    touching = {
        model.body(model.geom_bodyid[g]).name
        for c in data.contact[: data.ncon]
        for g in (c.geom1, c.geom2)
        if g != floor
    }
    assert all(c.geom1 == floor or c.geom2 == floor for c in data.contact[: data.ncon])
    assert touching <= {"LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase"}
    excluded = set(model.exclude_signature.tolist())

    def sig(a: str, b: str) -> int:
        i, k = sorted((model.body(a).id, model.body(b).id))
        return (i << 16) + k

    sk = john.skeleton
    for j, p in enumerate(sk.parents):
        if p >= 0:
            assert sig(sk.names[j], sk.names[p]) in excluded
    siblings = [
        ("LHipJoint", "RHipJoint"),
        ("LHipJoint", "LowerBack"),
        ("Neck", "LeftShoulder"),
        ("LeftShoulder", "RightShoulder"),
        ("LeftFingerBase", "LThumb"),
    ]
    for a, b in siblings:
        assert sig(a, b) in excluded
    # Far-apart segments still collide.
    for a, b in (("LeftHand", "RightUpLeg"), ("LeftLeg", "RightLeg"), ("Head", "LeftFoot")):
        assert sig(a, b) not in excluded


def test_floor_only_contacts(john):
    art = articulated_from_body(john, self_collision=False, joint_limits=False)
    model = art.compile()
    body_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0]
    assert all(model.geom_conaffinity[g] == 0 and model.geom_contype[g] == 1 for g in body_geoms)
    assert not model.jnt_limited.any()
    data = mujoco.MjData(model)
    data.qpos[2] -= 0.005  # sink 5 mm: the feet touch the floor, nothing else touches
    mujoco.mj_forward(model, data)
    floor = model.geom("floor").id
    assert data.ncon > 0
    assert all(floor in (c.geom1, c.geom2) for c in data.contact[: data.ncon])


def test_capsules_fit_the_skin(art, model, john):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    owner = john.lbs_dense().argmax(axis=1)
    for j, name in enumerate(art.names):
        if art.capsule_radii[j] == 0.0:
            continue
        g = model.geom(f"{name}_geom").id
        radius, half = model.geom_size[g, :2]
        assert radius >= MIN_CAPSULE_RADIUS and np.isfinite(half) and half >= 0.0
        # The capsule sits among the vertices it was fitted to: its centre is within the
        # owned vertices' bounding box.
        own = john.vertices[owner == j]
        centre = data.geom_xpos[g]
        assert (centre >= own.min(axis=0) - 1e-9).all() and (centre <= own.max(axis=0) + 1e-9).all()
    # Feet rest on the floor: the lowest capsule point is at z = 0 within 2 mm.
    for foot in ("LeftFoot", "RightFoot"):
        g = model.geom(f"{foot}_geom").id
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2]
        low = data.geom_xpos[g][2] - abs(axis[2]) * model.geom_size[g, 1] - model.geom_size[g, 0]
        assert abs(low) < 0.002


def test_zero_length_segments(john):
    """Bones of zero length (here LHipJoint and LeftHand made so) get their parent's frame and
    no degenerate geom; the model still compiles and every size is finite."""
    sk = john.skeleton
    tails = sk.tails.copy()
    for name in ("LHipJoint", "LeftHand"):
        tails[sk.index(name)] = sk.heads[sk.index(name)]
    flat = Skeleton(sk.names, sk.parents.copy(), sk.heads.copy(), tails)
    art = build_articulated(flat, john.vertices, john.faces, john.lbs_dense(), joint_limits=False)
    for name, parent in (("LHipJoint", "Hips"), ("LeftHand", "LeftForeArm")):
        np.testing.assert_allclose(
            art.rest_rotations[sk.index(name)], art.rest_rotations[sk.index(parent)], atol=1e-15
        )
    model = art.compile()
    assert np.isfinite(model.geom_size).all() and np.isfinite(model.body_quat).all()
    body_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0]
    assert (model.geom_size[body_geoms, 0] >= MIN_CAPSULE_RADIUS).all()


def test_segment_without_skin_gets_no_geom(john):
    """A segment owning no skin vertices (all its weight moved to its parent) has no geom and
    the minimum mass, and the model compiles."""
    w = john.lbs_dense().astype(np.float64)
    j, p = john.skeleton.index("LThumb"), john.skeleton.index("LeftHand")
    w[:, p] += w[:, j]
    w[:, j] = 0.0
    art = build_articulated(john.skeleton, john.vertices, john.faces, w, joint_limits=False)
    assert art.capsule_radii[j] == 0.0
    model = art.compile()
    assert model.body_geomnum[model.body("LThumb").id] == 0
    assert model.body_mass[model.body("LThumb").id] > 0.0


def test_save_mjcf_round_trip(art, model, tmp_path):
    path = art.save_mjcf(tmp_path / "john.xml")
    loaded = mujoco.MjModel.from_xml_path(str(path))
    assert loaded.nbody == model.nbody and loaded.njnt == model.njnt
    assert loaded.ngeom == model.ngeom and loaded.nexclude == model.nexclude
    for name in art.names:
        a, b = loaded.body(name), model.body(name)
        assert a.mass[0] == pytest.approx(b.mass[0], rel=1e-5)
        np.testing.assert_allclose(a.pos, b.pos, atol=1e-6)
        np.testing.assert_allclose(a.inertia, b.inertia, rtol=1e-4, atol=1e-10)
        # MjSpec.to_xml writes 6 significant digits.
        np.testing.assert_allclose(loaded.joint(name).range, model.joint(name).range, rtol=1e-5)
    np.testing.assert_allclose(loaded.geom_size, model.geom_size, atol=1e-6)


def test_bad_skin_inputs(john):
    v, f, w = john.vertices, john.faces, john.lbs_dense()
    with pytest.raises(SkinError, match="LBS weights must have shape"):
        build_articulated(john.skeleton, v, f, w[:, :30])
    with pytest.raises(SkinError, match="outward-wound"):
        build_articulated(john.skeleton, v, f[:, ::-1], w)
    with pytest.raises(SkinError, match="vertices must have shape"):
        build_articulated(john.skeleton, v[:, :2], f, w)


def test_explicit_inertial_survives_zero_com_offset(art, tmp_path):
    """MjSpec.to_xml drops an <inertial> whose pos is exactly 0; the builder avoids that."""
    coms = art.coms.copy()
    coms[5] = 0.0
    odd = dataclasses.replace(art, coms=coms)
    loaded = mujoco.MjModel.from_xml_path(str(odd.save_mjcf(tmp_path / "odd.xml")))
    assert loaded.body(art.names[5]).mass[0] == pytest.approx(art.masses[5], rel=1e-5)


def test_from_fitted_model_fields(john, art):
    """A FittedModel carries the skin as skin_vertices / skin_faces / lbs_indices / lbs_weights
    and its skeleton; built from those fields the body is the same."""
    from types import SimpleNamespace

    dense = dense_weights(john.lbs_indices, john.lbs_weights, 31)
    np.testing.assert_allclose(dense, john.lbs_dense(), atol=1e-7)
    fields = SimpleNamespace(
        skeleton=john.skeleton,
        skin_vertices=john.vertices,
        skin_faces=john.faces,
        lbs_indices=john.lbs_indices,
        lbs_weights=john.lbs_weights,
    )
    again = articulated_from_fitted(fields)
    np.testing.assert_allclose(again.masses, art.masses, rtol=1e-6)
    np.testing.assert_allclose(again.capsule_radii, art.capsule_radii, rtol=1e-6)
    assert again.excluded_pairs == art.excluded_pairs
