"""The CMU clips rewritten in other studios' conventions (`scenes.bvh_convert`) play the same:
rest pose found by its pose whatever the names, joint axes, zero pose, channel layout, extra
root, unit or frame rate. Angles in degrees."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from scenes.body import builtin_body
from scenes.bvh import parse_bvh, read_bvh
from scenes.bvh_convert import STYLES, convert_clip, main, studio_mapping
from scenes.mocap import WALK
from sim.retarget import REFERENCE_POSE_DEG, choose_rest, map_joint_names, retarget

RUN = WALK.parent / "cmu_09_01_run.bvh"
#: Bone directions of a converted clip agree with the original's within this (the issue: 1).
SAME_DEG = 1.0


@pytest.fixture(scope="module")
def skeleton():
    return builtin_body("john").skeleton


def _bone_angles(a, b, skeleton, only=None) -> np.ndarray:
    """(F, K) angles between our bones' world directions (parent head -> child head) in two
    retargeted motions; `only`: (J,) bool, keep the bones whose parent is marked."""
    child = np.flatnonzero(skeleton.parents >= 0)
    parent = skeleton.parents[child]
    pa, pb = a.positions(), b.positions()
    da, db = pa[:, child] - pa[:, parent], pb[:, child] - pb[:, parent]
    keep = np.linalg.norm(skeleton.heads[child] - skeleton.heads[parent], axis=1) > 1e-3
    if only is not None:
        keep &= only[parent]
    da, db = da[:, keep], db[:, keep]
    cos = np.einsum("fka,fka->fk", da, db) / (
        np.linalg.norm(da, axis=-1) * np.linalg.norm(db, axis=-1)
    )
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


@pytest.mark.parametrize("path", [WALK, RUN], ids=["walk", "run"])
def test_studio_convention_plays_the_same(path, skeleton):
    """Bones along X at zero rotation, random joint axes, positions on every joint, a static
    extra root, centimetres, YXZ Euler angles, 30 fps, Poser names, T-pose first frame."""
    original = read_bvh(path)
    text = convert_clip(original, **STYLES["studio"])
    studio = parse_bvh(text, source="studio.bvh")
    assert studio.unit_m == 0.01 and studio.fps == pytest.approx(30.0, rel=1e-4)
    assert studio.joint_names[:2] == ("Reference", "hip")
    assert all(len(c) == 6 for c in studio.channels)
    mapping = studio_mapping()
    src = map_joint_names(studio, skeleton, mapping).sources
    zero = choose_rest(studio, skeleton, src)
    assert zero.frame == 0 and zero.lead_in == 1  # found by its pose: no CMU names
    a = retarget(original, skeleton)
    b = retarget(studio, skeleton, mapping)
    assert b.rest_frame == 0 and b.lead_in == 1 and not b.in_place
    kept = [0, *range(1, original.n_frames, 4)]
    assert b.n_frames == len(kept)
    assert _bone_angles(a.__class__(**_rows(a, kept)), b, skeleton).max() < SAME_DEG
    np.testing.assert_allclose(b.root_positions, a.root_positions[kept], atol=1e-5)


def _rows(moved, rows):
    """The fields of a RetargetedMotion keeping frames `rows`."""
    fields = {f.name: getattr(moved, f.name) for f in dataclasses.fields(moved)}
    fields |= {
        "deltas": moved.deltas[rows],
        "root_positions": moved.root_positions[rows],
        "_positions": None,
    }
    return fields


def test_no_human_rest_pose_in_the_file(skeleton):
    """Without the T-pose frame the studio clip has no human rest pose at all (zero rotations
    89 degrees off one): the most neutral frame is the rest. Every bone with a direction in the
    BVH follows it exactly; the pelvis, Spine1 and the hands (no length in the CMU skeleton)
    are off the T-pose-rest result by the actor's pose in that frame (measured 5.6 degrees
    forward tilt for the pelvis, 7.3 for a hand), and so is the neck, whose alignment lies
    between the chest's and the head's (`sim.retarget.ALIGN_CHAINS`): the actor's neck bends
    against his chest and head in that frame, 13.5 degrees at the upper neck."""
    original = read_bvh(WALK)
    studio = parse_bvh(
        convert_clip(original.slice(1), **(STYLES["studio"] | {"keep_first": False})),
        source="s.bvh",
    )
    mapping = studio_mapping()
    src = map_joint_names(studio, skeleton, mapping).sources
    choice = choose_rest(studio, skeleton, src)
    assert choice.frame is not None and choice.lead_in == 0 and choice.from_motion
    assert "no reference pose" in choice.how
    b = retarget(studio, skeleton, mapping)
    a = retarget(original, skeleton)
    same = a.__class__(**_rows(a, list(range(1, original.n_frames, 4))))
    assert _bone_angles(same, b, skeleton, only=b.aligned).max() < 1e-3
    child = np.flatnonzero(skeleton.parents >= 0)
    parent = skeleton.parents[child]
    has_length = np.linalg.norm(skeleton.heads[child] - skeleton.heads[parent], axis=1) > 1e-3
    neck = np.isin(parent, b.chains[0])[has_length]  # the columns of `_bone_angles`
    angles = _bone_angles(same, b, skeleton)
    assert angles[:, ~neck].max() < 8.0
    assert angles[:, neck].max() < 15.0
    assert not b.in_place


def test_poser_style_without_root_positions(skeleton):
    """Poser names (built-in table, no mapping), no position channels at all, inches: the
    T-pose first frame is found by its pose and left out; the clip plays in place."""
    original = read_bvh(WALK)
    poser = parse_bvh(convert_clip(original, **STYLES["poser"]), source="poser.bvh")
    assert poser.root_translation() is None and poser.joint_names[0] == "hip"
    moved = retarget(poser, skeleton)
    assert moved.mapping.scheme == "poser"
    assert moved.rest_frame == 0 and moved.lead_in == 1 and moved.in_place
    assert "reference pose" in moved.rest_how


def test_zero_pose_and_rest_options(skeleton):
    """Mixamo-like: a clip whose first frame is mid-stride rests at its zero rotations (the
    CMU OFFSET pose is human: 10 degrees off); 'none' and a frame number are taken as given."""
    mid = read_bvh(WALK).slice(50)
    src = map_joint_names(mid, skeleton).sources
    choice = choose_rest(mid, skeleton, src)
    assert choice.frame is None and choice.lead_in == 0
    assert retarget(mid, skeleton, rest_frame="none").rest_frame is None
    given = retarget(mid, skeleton, rest_frame=0)
    assert given.rest_frame == 0 and given.lead_in == 1 and "as asked" in given.rest_how
    # A clip in which frame 0 is not a reference pose scores well above the threshold.
    from sim.retarget import pose_score

    assert pose_score(mid, skeleton, src, 0) > 2 * REFERENCE_POSE_DEG


def test_converter_command_line(tmp_path):
    out, mapping = tmp_path / "s.bvh", tmp_path / "map.json"
    assert main([str(WALK), str(out), "--style", "studio", "--mapping", str(mapping)]) == 0
    assert read_bvh(out).joint_names[0] == "Reference"
    assert '"Reference": null' in mapping.read_text()
    assert main([str(tmp_path / "missing.bvh"), str(out)]) == 2


def test_resampling_slerps_rotations_and_lerps_positions(skeleton):
    """120 -> 30 fps lands on every 4th frame (the CMU rate is 120.0005 fps: within 1e-3);
    halfway between two frames the rotation is the slerp midpoint and the root the mean."""
    from scipy.spatial.transform import Rotation, Slerp

    from scenes.errors import InputError

    moved = retarget(read_bvh(WALK), skeleton).slice(1)
    at30 = moved.resample(30)
    assert at30.fps == 30 and at30.n_frames == 79 and at30.lead_in == 0
    np.testing.assert_allclose(at30.deltas, moved.deltas[: 4 * 79 : 4], atol=1e-3)
    np.testing.assert_allclose(at30.root_positions, moved.root_positions[: 4 * 79 : 4], atol=1e-3)
    double = moved.resample(2 * moved.fps)
    assert double.n_frames == 2 * moved.n_frames - 1
    j = skeleton.index("LeftForeArm")
    pair = Rotation.from_matrix(moved.deltas[10:12, j])
    mid = Slerp([0.0, 1.0], pair)([0.5]).as_matrix()[0]
    np.testing.assert_allclose(double.deltas[21, j], mid, atol=1e-9)
    np.testing.assert_allclose(
        double.root_positions[21], moved.root_positions[10:12].mean(axis=0), atol=1e-12
    )
    with pytest.raises(InputError, match="fps"):
        moved.resample(0)
