"""The generic anatomical model loaded from the real musclemimic-models package.

Oracles: MuJoCo itself (tendon lengths, muscle gain, equality constraints, body kinematics), the
raw STL files read by trimesh, and anatomy (joint centres inside the bones they join).
"""

import itertools
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from scenes.generic_model import SPECIFIC_TENSION_PA, load_generic_model, model_path, rest_qpos
from scenes.skeleton import JOINT_INDEX, JOINT_NAMES, JOINT_PARENTS

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def gm():
    return load_generic_model()


@pytest.fixture(scope="module")
def mj():
    """An independent MuJoCo load of the same file at the same rest pose."""
    model = mujoco.MjModel.from_xml_path(str(model_path()))
    data = mujoco.MjData(model)
    data.qpos[:] = rest_qpos(model)
    mujoco.mj_forward(model, data)
    return model, data


def _box_distance(point, vertices):
    """Euclidean distance (m) from point to the axis-aligned bounding box of vertices (0 inside)."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    return float(np.linalg.norm(np.maximum(0.0, np.maximum(lo - point, point - hi))))


def test_counts_and_summary(gm):
    s = gm.summary()
    assert s["muscles"] == 416
    assert len({m.name for m in gm.muscles}) == 416
    # Every mesh geom (the MJCF also declares one unused "thorax" mesh), the cervical spine in two.
    assert s["bones"] == 103
    assert s["sites"] == 1586
    assert s["wrapped_muscles"] == 176
    assert s["skeleton_joints"] == 31
    # Measured 1.689 m from the lowest foot bone (z 0.063) to the skull top (z 1.752).
    assert 1.60 < s["height_m"] < 1.80
    # Measured 5.83 litres of bone in total.
    assert 0.004 < s["bone_volume_m3"] < 0.008
    assert s["sagittal_x_m"] == pytest.approx(-0.025, abs=1e-3)


def test_load_is_cached_and_read_only(gm):
    assert load_generic_model() is gm
    with pytest.raises(ValueError):
        gm.bones[0].vertices[0, 0] = 1.0
    with pytest.raises(ValueError):
        gm.muscles[0].sites[0, 0] = 1.0


def test_module_import_is_cheap():
    code = "import sys, scenes.generic_model; assert 'mujoco' not in sys.modules, 'mujoco loaded'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


def test_canonical_frame_z_up_faces_minus_y_left_plus_x(gm):
    skull, foot = gm.bone("hat_skull").vertices, gm.bone("l_foot").vertices
    assert skull[:, 2].min() > foot[:, 2].max() + 1.0  # Z up
    assert gm.bone("l_bofoot").vertices[:, 1].mean() < foot[:, 1].mean()  # toes toward -Y
    left, right = gm.bone("l_femur").vertices, gm.bone("r_femur").vertices
    assert left[:, 0].mean() > gm.sagittal_x > right[:, 0].mean()
    assert left[:, 0].min() > gm.sagittal_x  # the whole left femur on the +X side
    sk = gm.skeleton
    for i, name in enumerate(sk.names):
        if name.startswith(("Left", "LHip", "LThumb")) and name != "LHipJoint":
            assert sk.heads[i, 0] > gm.sagittal_x + 0.02, name
        if name.startswith(("Right", "RHip", "RThumb")) and name != "RHipJoint":
            assert sk.heads[i, 0] < gm.sagittal_x - 0.02, name


def test_stand_pose_arms_down(gm):
    sk = gm.skeleton
    for side in ("Left", "Right"):
        shoulder, hand = sk.heads[sk.index(side + "Arm")], sk.heads[sk.index(side + "Hand")]
        # Arms hang: the wrist is 54 cm below the shoulder and within 5 cm of it sideways.
        assert shoulder[2] - hand[2] > 0.5
        assert abs(shoulder[0] - hand[0]) < 0.05


def test_bones_match_raw_stl_files(gm, mj):
    """World vertices = raw STL (trimesh) x mesh scale, placed by the MJCF geom frame and the body
    pose MuJoCo computes: bounding boxes agree to 10 micrometres."""
    model, data = mj
    spec = mujoco.MjSpec.from_file(str(model_path()))
    meshdir = model_path().parent / spec.meshdir
    for geom_name in ("l_femur", "r_pelvis", "torso_geom_1", "secondmc_l", "hat_skull"):
        bone = gm.bone(geom_name)
        sgeom = spec.geom(geom_name)
        smesh = spec.mesh(bone.mesh)
        raw = trimesh.load(meshdir / smesh.file, force="mesh")
        local = np.asarray(raw.vertices) * np.asarray(smesh.scale)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, np.asarray(sgeom.quat, dtype=np.float64))
        in_body = local @ rot.reshape(3, 3).T + np.asarray(sgeom.pos)
        b = model.body(bone.body).id
        world = in_body @ data.xmat[b].reshape(3, 3).T + data.xpos[b]
        np.testing.assert_allclose(bone.vertices.min(0), world.min(0), atol=1e-5)
        np.testing.assert_allclose(bone.vertices.max(0), world.max(0), atol=1e-5)
        assert bone.faces.dtype == np.int32 and bone.vertices.dtype == np.float64


def test_bone_volume_matches_trimesh_on_closed_meshes(gm):
    closed = 0
    for bone in gm.bones:
        mesh = trimesh.Trimesh(bone.vertices, bone.faces, process=False)
        if mesh.is_watertight and mesh.is_winding_consistent:
            closed += 1
            assert bone.volume == pytest.approx(mesh.volume, rel=1e-9), bone.name
        assert bone.volume > 0.0, bone.name
    assert closed == 76  # 26 of the 102 meshes have holes or flipped faces (both cervical parts)


def test_rest_pose_satisfies_the_joint_couplings(gm, mj):
    _, data = mj
    eq = data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    assert np.abs(data.efc_pos[eq]).max() < 1e-9
    np.testing.assert_array_equal(gm.rest_qpos, data.qpos)
    # Plain qpos0 would leave the patella 5 cm back, inside the femoral condyles.
    patella = gm.bone("l_patella").vertices
    femur = gm.bone("l_femur").vertices
    assert patella[:, 1].min() < femur[:, 1].min() - 0.01
    np.testing.assert_allclose(gm.body_positions, data.xpos[1:], atol=1e-12)


def test_every_body_bone_and_site_in_exactly_one_segment(gm):
    flat = [b for seg in gm.segment_bodies for b in seg]
    assert sorted(flat) == sorted(gm.body_names)  # a partition of all bodies
    assert len(gm.segment_bodies) == 31
    for i, seg in enumerate(gm.segment_bodies):
        assert all(gm.body_segment[b] == i for b in seg)
    assert sum(len(gm.segment_bones(i)) for i in range(31)) == len(gm.bones)
    for bone in gm.bones:
        if bone.name != "hat_cervical_upper":
            assert bone.segment == gm.body_segment[bone.body]
    points, offsets, segments = gm.muscle_site_arrays()
    assert points.shape == (1586, 3) and offsets[-1] == 1586
    assert segments.min() >= 0 and segments.max() < 31
    for m in gm.muscles:
        assert [gm.body_segment[b] for b in m.site_bodies] == m.site_segments.tolist()
    # Empty segments are exactly the zero-bone links; all others hold bone.
    empty = {JOINT_NAMES[i] for i in range(31) if not gm.segment_bones(i)}
    assert empty == {"LHipJoint", "RHipJoint"}


def _pieces(vertices, faces):
    """Connected-component label of every vertex (faces (M, 3))."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    edges = np.concatenate([faces[:, :2], faces[:, 1:]])
    n = len(vertices)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def test_the_cervical_spine_is_split_by_vertebra_at_the_upper_neck_joint(gm, mj):
    """The one cervical mesh of MyoFullBody's neck body becomes two bones: the vertebrae
    (and discs) below the Neck1 joint on Neck, those above it on Neck1, whole pieces each."""
    lower, upper = gm.bone("hat_cervical"), gm.bone("hat_cervical_upper")
    assert lower.body == upper.body == "neck"
    assert (JOINT_NAMES[lower.segment], JOINT_NAMES[upper.segment]) == ("Neck", "Neck1")
    model, _ = mj
    mid = model.mesh("hat_cervical").id
    assert len(lower.vertices) + len(upper.vertices) == model.mesh_vertnum[mid]
    assert len(lower.faces) + len(upper.faces) == model.mesh_facenum[mid]
    sk = gm.skeleton
    j = sk.index("Neck1")
    axis = sk.tails[j] - sk.heads[j]
    for bone, above in ((lower, False), (upper, True)):
        assert bone.faces.min() == 0 and bone.faces.max() == len(bone.vertices) - 1
        labels = _pieces(bone.vertices, bone.faces)
        for k in range(labels.max() + 1):
            centroid = bone.vertices[labels == k].mean(axis=0)
            assert (((centroid - sk.heads[j]) @ axis) > 0.0) == above
    # Seven vertebrae and their discs: both parts hold several pieces.
    assert _pieces(lower.vertices, lower.faces).max() >= 3
    assert _pieces(upper.vertices, upper.faces).max() >= 3


def test_phantoms_and_patella_follow_their_bones(gm, mj):
    seg = {b: JOINT_NAMES[i] for b, i in gm.body_segment.items()}
    assert seg["clavphant_l"] == seg["scapula_l"] == seg["scapphant_l"] == "LeftShoulder"
    assert seg["humphant_r"] == seg["humphant1_r"] == seg["humerus_r"] == "RightArm"
    assert seg["thorax"] == seg["torso"] == "Spine1"
    assert seg["Abdomen"] == "LowerBack"
    assert seg["pelvis"] == seg["sacrum"] == "Hips"
    # The patella is a femur child in the MJCF but rides with the tibia: measured with MuJoCo.
    model, _ = mj
    data = mujoco.MjData(model)
    local = {}
    for knee in (0.0, 1.5):
        q = model.qpos0.copy()
        q[model.jnt_qposadr[model.joint("knee_angle_l").id]] = knee
        data.qpos[:] = rest_qpos(model, q)
        mujoco.mj_kinematics(model, data)
        pat = data.xpos[model.body("patella_l").id]
        for ref in ("femur_l", "tibia_l"):
            b = model.body(ref).id
            local[knee, ref] = data.xmat[b].reshape(3, 3).T @ (pat - data.xpos[b])
    in_femur = np.linalg.norm(local[0.0, "femur_l"] - local[1.5, "femur_l"])
    in_tibia = np.linalg.norm(local[0.0, "tibia_l"] - local[1.5, "tibia_l"])
    assert in_tibia < 0.02 < 0.05 < in_femur  # measured 13 mm vs 64 mm
    assert seg["patella_l"] == "LeftLeg"


def test_muscle_ends_and_sites(gm, mj):
    model, data = mj
    for m in gm.muscles:
        assert m.origin_body == m.site_bodies[0]
        assert m.insertion_body == m.site_bodies[-1]
        assert m.sites.shape == (len(m.site_names), 3) and len(m.site_names) >= 2
        sid = [model.site(n).id for n in m.site_names]
        np.testing.assert_allclose(m.sites, data.site_xpos[sid], atol=1e-12)
        assert tuple(model.body(model.site_bodyid[s]).name for s in sid) == m.site_bodies


def test_rest_length_agrees_with_mujoco(gm):
    plain = [m for m in gm.muscles if not m.wrap_geoms]
    wrapped = [m for m in gm.muscles if m.wrap_geoms]
    assert len(plain) == 240
    # Without wrapping MuJoCo's spatial tendon length is the site polyline: 1e-9 m.
    for m in plain:
        assert m.rest_length == pytest.approx(m.mujoco_length, abs=1e-9), m.name
    # A wrapping geom can only lengthen the path (measured up to 20 mm longer).
    for m in wrapped:
        assert m.rest_length <= m.mujoco_length + 1e-9, m.name
        assert m.mujoco_length - m.rest_length < 0.05, m.name
    lengths = np.array([m.rest_length for m in gm.muscles])
    assert 0.02 < lengths.min() and lengths.max() < 0.6  # measured 21 mm .. 585 mm


def test_f_max_is_mujoco_peak_isometric_force(gm, mj):
    """MuJoCo's own muscle gain at optimal length and zero velocity equals -F_max (N)."""
    model, _ = mj
    for m in gm.muscles:
        a = model.actuator(m.name).id
        prm = model.actuator_gainprm[a, :9].copy()
        lr = model.actuator_lengthrange[a].copy()
        l0 = (lr[1] - lr[0]) / (prm[1] - prm[0])
        optimal = lr[0] + (1.0 - prm[0]) * l0
        gain = mujoco.mju_muscleGain(optimal, 0.0, lr, model.actuator_acc0[a], prm)
        assert -gain == pytest.approx(m.f_max, rel=1e-9), m.name


def test_pcsa_and_radius(gm):
    f = np.array([m.f_max for m in gm.muscles])
    pcsa = np.array([m.pcsa for m in gm.muscles])
    r = np.array([m.radius for m in gm.muscles])
    np.testing.assert_allclose(pcsa, f / SPECIFIC_TENSION_PA, rtol=1e-12)
    np.testing.assert_allclose(np.pi * r**2, pcsa, rtol=1e-12)
    # Measured: 2.25 mm (QL_ant_I.2-12.1, 4.8 N) .. 75.1 mm (soleus and vastus lateralis,
    # 5.3 kN); median 9.8 mm. 12 muscles of the legs exceed 45 mm.
    assert r.min() > 0.001 and r.max() < 0.08
    assert 0.005 < np.median(r) < 0.02
    assert gm.muscle("soleus_l").radius == pytest.approx(0.0751, abs=5e-4)


def test_muscle_groups(gm):
    groups = {m.group for m in gm.muscles}
    assert {"left_thigh", "right_calf", "left_hand", "right_trunk", "left_shoulder"} <= groups
    assert gm.muscle("soleus_l").group == "left_calf"
    assert gm.muscle("DELT1_left").group == "left_shoulder"  # path starts on the humerus
    for m in gm.muscles:
        side = m.group.split("_")[0]
        dx = m.sites[:, 0].mean() - gm.sagittal_x
        assert side in ("left", "right")
        assert (dx > 0) == (side == "left"), m.name


def test_skeleton_names_parents_and_lengths(gm):
    sk = gm.skeleton
    assert sk.names == JOINT_NAMES
    np.testing.assert_array_equal(sk.parents, JOINT_PARENTS)
    assert sk.heads.shape == (31, 3) and sk.tails.shape == (31, 3)
    lengths = np.linalg.norm(sk.bone_vectors, axis=1)
    assert lengths.min() > 0.02  # shortest: the hand (wrist -> CMC2), 24 mm
    np.testing.assert_array_equal(sk.heads[JOINT_INDEX["LHipJoint"]], sk.heads[0])
    np.testing.assert_array_equal(sk.tails[0], sk.heads[JOINT_INDEX["LowerBack"]])


def test_skeleton_is_left_right_mirror(gm):
    sk = gm.skeleton
    worst = 0.0
    for i, name in enumerate(sk.names):
        for a, b in (("Left", "Right"), ("LHip", "RHip"), ("LThumb", "RThumb")):
            if name.startswith(a):
                j = sk.index(b + name[len(a) :])
                mirrored = sk.heads[j] * [-1, 1, 1] + [2 * gm.sagittal_x, 0, 0]
                worst = max(worst, float(np.abs(sk.heads[i] - mirrored).max()))
    assert worst < 0.002  # measured 1.0 mm (index MCP)


def test_joint_centres_lie_in_the_bones_they_join(gm):
    sk = gm.skeleton
    for s, side in (("l", "Left"), ("r", "Right")):
        hip, knee = sk.heads[sk.index(side + "UpLeg")], sk.heads[sk.index(side + "Leg")]
        ankle = sk.heads[sk.index(side + "Foot")]
        bone = {n: gm.bone(f"{s}_{n}").vertices for n in ("pelvis", "femur", "tibia", "talus")}
        assert _box_distance(hip, bone["pelvis"]) == 0.0
        assert _box_distance(hip, bone["femur"]) == 0.0
        assert _box_distance(knee, bone["femur"]) == 0.0
        # The knee axis runs through the femoral condyles, 18 mm above the tibial plateau.
        assert _box_distance(knee, bone["tibia"]) < 0.02
        assert _box_distance(ankle, bone["talus"]) == 0.0
        # The ankle axis runs through the talus, 6 mm below the tibia's lowest point.
        assert _box_distance(ankle, bone["tibia"]) < 0.01
        assert knee[2] < hip[2] - 0.35 and ankle[2] < knee[2] - 0.35


def test_spine_chain_and_leaf_tails(gm):
    sk = gm.skeleton
    chain = ["Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head"]
    z = [sk.heads[sk.index(n), 2] for n in chain]
    assert all(b > a for a, b in itertools.pairwise(z))  # strictly rising
    for n in chain:
        assert abs(sk.heads[sk.index(n), 0] - gm.sagittal_x) < 0.002, n
    skull = gm.bone("hat_skull").vertices
    assert sk.tails[sk.index("Head"), 2] == pytest.approx(skull[:, 2].max(), abs=1e-9)
    toes = gm.bone("l_bofoot").vertices
    toe_tail = sk.tails[sk.index("LeftToeBase")]
    assert _box_distance(toe_tail, toes) < 0.005 and toe_tail[1] < toes[:, 1].min() + 0.01
    # The cervical joints sit in the cervical spine mesh.
    cervical = np.concatenate(
        [gm.bone("hat_cervical").vertices, gm.bone("hat_cervical_upper").vertices]
    )
    for n in ("Neck", "Neck1", "Head"):
        assert _box_distance(sk.heads[sk.index(n)], cervical) == 0.0, n
