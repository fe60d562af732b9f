"""Retargeting the real CMU clips onto the built-in body `john`: name tables, rest-pose alignment,
root scaling, units, in-place clips. Angles are compared in degrees; tolerances are stated."""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from scenes.body import builtin_body
from scenes.bvh import parse_bvh, read_bvh
from scenes.errors import InputError
from sim.name_maps import builtin_table, load_user_mapping
from sim.retarget import RetargetError, load_motion, map_joint_names, retarget

MOCAP = Path(__file__).resolve().parent.parent / "scenes" / "mocap"
WALK = MOCAP / "cmu_07_01_walk.bvh"
RUN = MOCAP / "cmu_09_01_run.bvh"

#: Exact math (no simulation): directions agree to this many degrees.
EXACT_DEG = 1e-5

MIXAMO_NAMES = {
    "Hips": "mixamorig:Hips",
    "LowerBack": "mixamorig:Spine",
    "Spine": "mixamorig:Spine1",
    "Spine1": "mixamorig:Spine2",
    "Neck": "mixamorig:Neck",
    "Head": "mixamorig:Head",
    "LThumb": "mixamorig:LeftHandThumb1",
    "RThumb": "mixamorig:RightHandThumb1",
    **{
        f"{s}{p}": f"mixamorig:{s}{p}"
        for s in ("Left", "Right")
        for p in (
            "UpLeg",
            "Leg",
            "Foot",
            "ToeBase",
            "Shoulder",
            "Arm",
            "ForeArm",
            "Hand",
            "HandIndex1",
        )
    },
}
POSER_NAMES = {
    "Hips": "hip",
    "Spine": "abdomen",
    "Spine1": "chest",
    "Neck": "neck",
    "Head": "head",
    **{
        f"{side}{part}": f"{s}{poser}"
        for side, s in (("Left", "l"), ("Right", "r"))
        for part, poser in (
            ("Shoulder", "Collar"),
            ("Arm", "Shldr"),
            ("ForeArm", "ForeArm"),
            ("Hand", "Hand"),
            ("UpLeg", "Thigh"),
            ("Leg", "Shin"),
            ("Foot", "Foot"),
            ("ToeBase", "Toe"),
        )
    },
}
# The spelling: lower case works too.
POSER_NAMES.update(
    {"RightArm": "rshldr", "RightForeArm": "rforearm", "RightUpLeg": "rthigh", "RightLeg": "rshin"}
)


@pytest.fixture(scope="module")
def skeleton():
    return builtin_body("john").skeleton


@pytest.fixture(scope="module")
def walk():
    return read_bvh(WALK)


@pytest.fixture(scope="module")
def walk_retarget(walk, skeleton):
    return retarget(walk, skeleton)


def renamed(motion, table: dict[str, str]):
    return dataclasses.replace(
        motion, joint_names=tuple(table.get(n, n) for n in motion.joint_names)
    )


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors (..., 3), degrees."""
    cos = np.einsum("...a,...a->...", a, b) / (
        np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    )
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def bvh_bone_directions(motion, moved) -> tuple[np.ndarray, np.ndarray]:
    """(F, K, 3) BVH bone directions from the reader's own forward kinematics for our aligned
    bones, and their indices (K,)."""
    pos, _ = motion.forward_kinematics()
    ends = motion.end_site_positions()
    bones = np.flatnonzero(moved.aligned)
    out = []
    for j in bones:
        b = moved.mapping.sources[j]
        tip = (
            pos[:, moved.direction_joint[j]]
            if moved.direction_joint[j] >= 0
            else ends[:, moved.direction_end[j]]
        )
        out.append(tip - pos[:, b])
    return np.stack(out, axis=1), bones


def our_bone_directions(moved, bones: np.ndarray) -> np.ndarray:
    vec = moved.skeleton.bone_vectors[bones]
    return np.einsum("fjab,jb->fja", moved.deltas[:, bones], vec)


def rodrigues(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Smallest rotation u -> v, written out independently of sim.retarget."""
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    axis = np.cross(u, v)
    angle = np.arctan2(np.linalg.norm(axis), np.dot(u, v))
    k = axis / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


# -- names ---------------------------------------------------------------------------------------


def test_cmu_names_map_onto_themselves(walk, skeleton):
    m = map_joint_names(walk, skeleton)
    assert m.scheme == "cmu"
    assert [walk.joint_names[b] for b in m.sources] == list(skeleton.names)
    assert m.unmapped == ()


def test_mixamo_names_drive_the_same_bones(walk, skeleton, walk_retarget):
    moved = retarget(renamed(walk, MIXAMO_NAMES), skeleton)
    assert moved.mapping.scheme == "mixamo"
    # CMU joints with no Mixamo counterpart keep their names: unknown to the table, not fatal.
    assert set(moved.mapping.unmapped) == {
        "LHipJoint",
        "RHipJoint",
        "Neck1",
        "LeftFingerBase",
        "RightFingerBase",
    }
    src = {
        skeleton.names[j]: walk.joint_names[b]
        for j, b in enumerate(moved.mapping.sources)
        if b >= 0
    }
    assert src["LowerBack"] == "LowerBack" and src["Spine1"] == "Spine1"
    assert "LHipJoint" not in src and "Neck1" not in src
    # Limbs see the same BVH bones and the same alignment: identical world rotations.
    for name in ("LeftUpLeg", "LeftLeg", "RightFoot", "LeftArm", "RightForeArm"):
        j = skeleton.index(name)
        np.testing.assert_allclose(moved.deltas[:, j], walk_retarget.deltas[:, j], atol=1e-12)
    # Our LHipJoint has no source: it follows the hips rigidly.
    np.testing.assert_allclose(
        moved.deltas[:, skeleton.index("LHipJoint")], moved.deltas[:, 0], atol=1e-15
    )


def test_poser_names_including_lower_case(walk, skeleton):
    motion = renamed(walk, POSER_NAMES)
    moved = retarget(motion, skeleton)
    assert moved.mapping.scheme == "poser"
    src = {
        skeleton.names[j]: motion.joint_names[b]
        for j, b in enumerate(moved.mapping.sources)
        if b >= 0
    }
    assert src["RightArm"] == "rshldr" and src["LeftArm"] == "lShldr"
    assert src["Spine"] == "abdomen" and src["Spine1"] == "chest"
    d_bvh, bones = bvh_bone_directions(motion, moved)
    assert angle_deg(d_bvh, our_bone_directions(moved, bones)).max() < EXACT_DEG


def test_user_mapping_file(tmp_path, walk, skeleton, walk_retarget):
    table = {f"joint_{i}": n for i, n in enumerate(walk.joint_names)}
    motion = renamed(walk, {v: k for k, v in table.items()})
    path = tmp_path / "map.json"
    path.write_text(json.dumps({"map": table}))
    moved = retarget(motion, skeleton, path)
    assert moved.mapping.scheme == "user"
    np.testing.assert_allclose(moved.deltas, walk_retarget.deltas, atol=1e-12)
    np.testing.assert_allclose(moved.root_positions, walk_retarget.root_positions, atol=1e-12)


def test_user_mapping_errors_name_file_and_field(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"hip": "Pelvis"}))
    with pytest.raises(InputError, match=r"bad\.json.*'hip'.*'Pelvis'"):
        load_user_mapping(bad)
    broken = tmp_path / "broken.json"
    broken.write_text('{"hip": "Hips",\n "x": }')
    with pytest.raises(InputError, match=r"broken\.json: line 2"):
        load_user_mapping(broken)
    with pytest.raises(InputError, match="unknown joint-name table"):
        builtin_table("blender")


def test_unmappable_bvh_lists_unmapped_names(walk, skeleton):
    motion = renamed(walk, {n: f"bone{i:02d}" for i, n in enumerate(walk.joint_names)})
    with pytest.raises(RetargetError) as err:
        retarget(motion, skeleton)
    text = str(err.value)
    assert "cmu_07_01_walk.bvh" in text
    for i in range(walk.n_joints):
        assert f"bone{i:02d}" in text
    assert "Hips" in text  # the required joints left without a source are named too


def test_strict_mode_rejects_unknown_joints(walk, skeleton):
    motion = renamed(walk, {"LThumb": "Prop1"})
    assert retarget(motion, skeleton).mapping.unmapped == ("Prop1",)
    with pytest.raises(RetargetError, match="Prop1"):
        retarget(motion, skeleton, strict=True)


def test_mapping_that_contradicts_the_hierarchy(walk, skeleton):
    table = {n: n for n in walk.joint_names}
    table["LeftLeg"], table["RightLeg"] = "RightLeg", "LeftLeg"
    with pytest.raises(RetargetError, match="contradicts the hierarchy"):
        retarget(walk, skeleton, table)


# -- rest-pose alignment -------------------------------------------------------------------------


@pytest.mark.parametrize("path", [WALK, RUN], ids=["walk", "run"])
def test_bone_directions_follow_the_bvh(path, skeleton):
    motion = read_bvh(path)
    moved = retarget(motion, skeleton)
    d_bvh, bones = bvh_bone_directions(motion, moved)
    err = angle_deg(d_bvh, our_bone_directions(moved, bones))
    assert err.shape == (motion.n_frames, 25)  # all but Hips, Spine1, the hands and the neck
    assert err.max() < EXACT_DEG


def rotation_deg(r: np.ndarray) -> np.ndarray:
    """Angle (degrees) of rotation matrices (..., 3, 3)."""
    cos = (np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


@pytest.mark.parametrize("path", [WALK, RUN], ids=["walk", "run"])
def test_the_neck_shares_the_turn_from_the_chest_to_the_head(path, skeleton):
    """The neck's two bones take alignments a third and two thirds of the way from the chest's
    to the head's: at the BVH's rest the chest-to-head turn is shared evenly by the three
    joints (Spine1-Neck, Neck-Neck1, Neck1-Head), and the head still turns as the BVH's head
    (its own alignment). Bone by bone the two neck alignments would differ by 17-20 degrees;
    as one (the BVH's base-to-head direction), the joints at the neck's ends would carry 31
    and 40 degrees in opposite senses for a chest-to-head turn of 9 (john)."""
    motion = read_bvh(path)
    moved = retarget(motion, skeleton)
    chest, neck, upper, head = (skeleton.index(n) for n in ("Spine1", "Neck", "Neck1", "Head"))
    assert moved.chains == ((neck, upper),)
    assert moved.chained[[neck, upper]].all() and not moved.aligned[[neck, upper]].any()
    assert moved.aligned[head]
    f0 = moved.rest_frame
    rest = moved.deltas[f0]
    chain = [chest, neck, upper, head]
    kinks = [rotation_deg(rest[a].T @ rest[b]) for a, b in itertools.pairwise(chain)]
    total = rotation_deg(rest[chest].T @ rest[head])
    np.testing.assert_allclose(kinks, total / 3.0, atol=1e-6)
    assert total < 15.0
    pos, _ = motion.forward_kinematics()
    src = moved.mapping.sources
    a_neck, a_upper = (
        rodrigues(pos[f0, moved.direction_joint[j]] - pos[f0, src[j]], skeleton.bone_vectors[j])
        for j in (neck, upper)
    )
    assert rotation_deg(a_neck.T @ a_upper) > 15.0


def test_a_neck_without_a_head_is_aligned_as_one(skeleton):
    """Where the BVH's head is not mapped there is no head alignment to share the turn with:
    the neck's two bones take one alignment, the smallest rotation from the BVH's rest
    direction from the neck's base to the head joint onto ours, and that direction follows the
    BVH's exactly at rest."""
    motion = read_bvh(WALK)
    cmu = builtin_table("cmu")
    entries = {k: (None if v == "Head" else v) for k, v in cmu.entries.items()}
    moved = retarget(motion, skeleton, dataclasses.replace(cmu, entries=entries))
    neck, upper, head = (skeleton.index(n) for n in ("Neck", "Neck1", "Head"))
    assert moved.mapping.sources[head] < 0
    assert moved.chains == ((neck, upper),)
    f0 = moved.rest_frame
    np.testing.assert_allclose(moved.deltas[f0, upper], moved.deltas[f0, neck], atol=1e-9)
    pos, _ = motion.forward_kinematics()
    src = moved.mapping.sources
    d_bvh = pos[f0, moved.direction_joint[upper]] - pos[f0, src[neck]]
    ours = moved.positions()[f0]
    assert angle_deg(d_bvh, ours[head] - ours[neck]) < EXACT_DEG


def test_twist_is_the_bvh_twist(walk, walk_retarget):
    """A vector perpendicular to the BVH bone at rest, carried to our rest pose by the smallest
    rotation between the two rest directions, turns with our bone as it does with the BVH's."""
    moved = walk_retarget
    assert moved.rest_frame == 0  # the CMU T-pose (see test_auto_rest_keeps_cmu_feet_flat)
    pos, rot = walk.forward_kinematics()
    ends = walk.end_site_positions()
    f0 = moved.rest_frame
    checked = 0
    for j in np.flatnonzero(moved.aligned):
        b = moved.mapping.sources[j]
        k = moved.direction_joint[j]
        tip = pos[f0, k] if k >= 0 else ends[f0, moved.direction_end[j]]
        d_bvh = tip - pos[f0, b]
        perp = np.cross(d_bvh, [0.3, 0.5, 0.8])
        bvh_now = rot[:, b] @ (rot[f0, b].T @ perp)
        ours_now = moved.deltas[:, j] @ (rodrigues(d_bvh, moved.skeleton.bone_vectors[j]) @ perp)
        assert angle_deg(bvh_now, ours_now).max() < EXACT_DEG
        checked += 1
    assert checked == 25


def twist_deg(rotations: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Twist angle (degrees) of rotations (..., 3, 3) about `axis` (swing-twist split)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_quat()  # x, y, z, w
    axis = axis / np.linalg.norm(axis)
    return np.degrees(np.abs(2.0 * np.arctan2(q[:, :3] @ axis, q[:, 3])))


def test_auto_rest_keeps_cmu_feet_flat(walk, skeleton, walk_retarget):
    """CMU files: the OFFSET pose splays the legs by 21 degrees; taking it as rest would roll
    our feet by 21 degrees when the BVH's stand flat (frame 0). "auto" takes frame 0."""
    zero = retarget(walk, skeleton, rest_frame=None)
    assert zero.rest_frame is None and walk_retarget.rest_frame == 0
    for name in ("LeftFoot", "RightFoot"):
        j = skeleton.index(name)
        axis = skeleton.bone_vectors[j]
        assert twist_deg(walk_retarget.deltas[0, j], axis)[0] < 0.5
        assert twist_deg(zero.deltas[0, j], axis)[0] == pytest.approx(21.0, abs=1.5)
    # A clip whose first frame is mid-stride keeps the zero-rotation rest.
    assert retarget(walk.slice(50), skeleton).rest_frame is None


def test_copying_rotations_blindly_would_be_wrong(walk, walk_retarget):
    """T-pose vs A-pose is real: without the alignment the arms would be off by > 30 degrees."""
    moved = walk_retarget
    _, rot = walk.forward_kinematics()
    d_bvh, bones = bvh_bone_directions(walk, moved)
    vec = moved.skeleton.bone_vectors[bones]
    blind = np.einsum("fjab,jb->fja", rot[:, moved.mapping.sources[bones]], vec)
    err = angle_deg(d_bvh, blind)
    arm = list(bones).index(moved.skeleton.index("LeftArm"))
    assert err[:, arm].min() > 30.0


# -- root, units, timing -------------------------------------------------------------------------


def leg_length(points: np.ndarray, names: tuple[str, ...]) -> float:
    """Thigh + shin, averaged over both sides."""
    total = 0.0
    for side in ("Left", "Right"):
        hip, knee, ankle = (points[names.index(side + p)] for p in ("UpLeg", "Leg", "Foot"))
        total += np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee)
    return total / 2.0


def test_root_translation_scaled_by_leg_length(walk, skeleton, walk_retarget):
    moved = walk_retarget
    expected = leg_length(skeleton.heads, skeleton.names) / leg_length(
        walk.rest_positions(), walk.joint_names
    )
    assert moved.scale == pytest.approx(expected, rel=1e-12)
    assert 0.9 < moved.scale < 1.1
    # The midpoint of our hip joints moves exactly `scale` times as far as the BVH's.
    hips = [skeleton.index("LeftUpLeg"), skeleton.index("RightUpLeg")]
    bvh_pos, _ = walk.forward_kinematics()
    bvh_mid = bvh_pos[:, [walk.index("LeftUpLeg"), walk.index("RightUpLeg")]].mean(axis=1)
    our_mid = moved.positions()[:, hips].mean(axis=1)
    np.testing.assert_allclose(
        our_mid - our_mid[0], moved.scale * (bvh_mid - bvh_mid[0]), atol=1e-12
    )
    # It starts over our rest hip midpoint, at the BVH's (scaled) height.
    np.testing.assert_allclose(our_mid[0, :2], skeleton.heads[hips].mean(axis=0)[:2], atol=1e-12)
    assert our_mid[0, 2] == pytest.approx(moved.scale * bvh_mid[0, 2], abs=1e-12)
    travel = np.linalg.norm(our_mid[-1, :2] - our_mid[1, :2])
    assert 3.0 < travel < 4.0  # the subject walks ~3.5 m forward (-Y)


def test_unit_does_not_change_the_result(skeleton, walk_retarget):
    """The reader converts units; the leg-length scale then cancels any unit."""
    inch = retarget(read_bvh(WALK, unit="inch"), skeleton)
    assert inch.scale == pytest.approx(walk_retarget.scale * 0.056444 / 0.0254, rel=1e-9)
    np.testing.assert_allclose(inch.deltas, walk_retarget.deltas, atol=1e-12)
    np.testing.assert_allclose(inch.root_positions, walk_retarget.root_positions, atol=1e-9)


def test_bvh_without_root_position_plays_in_place(skeleton):
    lines = WALK.read_text().replace("\r\n", "\n").split("\n")
    start = lines.index("MOTION") + 3
    lines = [
        line.replace("CHANNELS 6 Xposition Yposition Zposition ", "CHANNELS 3 ") for line in lines
    ]
    lines[start:] = [" ".join(line.split()[3:]) for line in lines[start:] if line.strip()]
    motion = parse_bvh("\n".join(lines), source="inplace.bvh")
    assert motion.root_translation() is None
    moved = retarget(motion, skeleton)
    assert moved.in_place
    np.testing.assert_allclose(
        moved.root_positions, np.broadcast_to(skeleton.heads[0], (motion.n_frames, 3))
    )
    full = retarget(read_bvh(WALK), skeleton)
    np.testing.assert_allclose(moved.deltas, full.deltas, atol=1e-12)


def test_single_frame_and_frame_range(skeleton, walk_retarget):
    one = load_motion(WALK, skeleton, frames=(100, 101))
    assert one.n_frames == 1
    assert one.frame_time == pytest.approx(1 / 120, rel=1e-4)
    np.testing.assert_allclose(one.deltas[0], walk_retarget.deltas[100], atol=1e-12)


@pytest.mark.parametrize("step", [1, 2, 4], ids=["120fps", "60fps", "30fps"])
def test_frame_rate_keeps_timing(step, skeleton, walk_retarget):
    lines = WALK.read_text().replace("\r\n", "\n").split("\n")
    start = lines.index("MOTION")
    frames = [line for line in lines[start + 3 :] if line.strip()][::step]
    head = lines[: start + 1] + [f"Frames: {len(frames)}", f"Frame Time: {0.0083333 * step:.7f}"]
    moved = retarget(parse_bvh("\n".join(head + frames), source=f"{step}.bvh"), skeleton)
    assert moved.n_frames == len(frames) == len(range(0, 317, step))
    assert moved.frame_time == pytest.approx(0.0083333 * step, rel=1e-6)
    assert moved.times[-1] == pytest.approx((len(frames) - 1) * 0.0083333 * step, rel=1e-6)
    # Frame k at this rate is frame step*k at 120 fps.
    np.testing.assert_allclose(moved.deltas, walk_retarget.deltas[::step], atol=1e-12)
    np.testing.assert_allclose(
        moved.root_positions, walk_retarget.root_positions[::step], atol=1e-12
    )


def test_rest_frame_option(walk, skeleton, walk_retarget):
    """Any rest keeps the directions; only the twist reference changes."""
    for rest in (None, 100):
        moved = retarget(walk, skeleton, rest_frame=rest)
        assert moved.rest_frame == rest
        d_bvh, bones = bvh_bone_directions(walk, moved)
        assert angle_deg(d_bvh, our_bone_directions(moved, bones)).max() < EXACT_DEG
    with pytest.raises(InputError, match="rest frame 400"):
        retarget(walk, skeleton, rest_frame=400)
    with pytest.raises(InputError, match="rest_frame must be"):
        retarget(walk, skeleton, rest_frame="tpose")
