"""BVH reader: the real CMU clips, hand-written feature files, and error line numbers.

Floor of a clip (used by the ground-contact checks): the lowest height reached by any foot point
(LeftFoot, RightFoot, LeftToeBase, RightToeBase joints and the two toe End Sites) over all frames
except frame 0, which is the T-pose the BVH converter prepends (it is not part of the capture and
sits ~5 cm below the capture's ground).
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from scenes.bvh import Motion, parse_bvh, read_bvh
from scenes.errors import BVHError, InputError
from scenes.frames import CMU_UNIT_M, YUP_TO_CANONICAL
from scenes.skeleton import JOINT_NAMES, JOINT_PARENTS

MOCAP = Path(__file__).resolve().parents[1] / "scenes" / "mocap"
WALK = MOCAP / "cmu_07_01_walk.bvh"
RUN = MOCAP / "cmu_09_01_run.bvh"
FOOT_JOINTS = ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase")
C = YUP_TO_CANONICAL


@pytest.fixture(scope="module")
def walk() -> Motion:
    return read_bvh(WALK)


@pytest.fixture(scope="module")
def run() -> Motion:
    return read_bvh(RUN)


def _foot_heights(motion: Motion) -> dict[str, np.ndarray]:
    """Height (F,) of each foot point: the 4 foot joints and the 2 toe-tip End Sites."""
    positions, _ = motion.forward_kinematics()
    tips = motion.end_site_positions()
    out = {name: positions[:, motion.index(name), 2] for name in FOOT_JOINTS}
    for e, parent in enumerate(motion.end_site_parents):
        name = motion.joint_names[parent]
        if name.endswith("ToeBase"):
            out[name + "Tip"] = tips[:, e, 2]
    assert len(out) == 6
    return out


def _floor(motion: Motion) -> float:
    return float(min(h[1:].min() for h in _foot_heights(motion).values()))


# -- the real clips -------------------------------------------------------------------------------


@pytest.mark.parametrize(("path", "frames"), [(WALK, 317), (RUN, 149)])
def test_cmu_clips_parse_with_the_cmu_mb_skeleton(path, frames):
    motion = read_bvh(path)
    assert motion.source == path.name
    assert motion.n_frames == frames
    assert motion.values.shape == (frames, 6 + 3 * 30)
    assert motion.frame_time == 0.0083333
    assert motion.fps == pytest.approx(120.0, abs=0.01)
    assert motion.duration == pytest.approx(frames / 120.0, rel=1e-4)
    assert motion.joint_names == JOINT_NAMES
    np.testing.assert_array_equal(motion.parents, JOINT_PARENTS)
    assert motion.parents.dtype == np.int32
    assert motion.channels[0] == (
        "Xposition",
        "Yposition",
        "Zposition",
        "Zrotation",
        "Yrotation",
        "Xrotation",
    )
    assert all(c == ("Zrotation", "Yrotation", "Xrotation") for c in motion.channels[1:])
    # "auto" recognises the CMU unit from the skeleton's height.
    assert motion.unit_m == CMU_UNIT_M
    tips = {motion.joint_names[p] for p in motion.end_site_parents}
    assert tips == {
        "LeftToeBase",
        "RightToeBase",
        "Head",
        "LeftHandIndex1",
        "LThumb",
        "RightHandIndex1",
        "RThumb",
    }
    assert not motion.values.flags.writeable


def test_the_real_clips_mix_crlf_and_lf():
    """So the parse tests above do exercise mixed line endings."""
    for path in (WALK, RUN):
        data = path.read_bytes()
        crlf = data.count(b"\r\n")
        assert crlf > 100 and data.count(b"\n") - crlf > 0


def test_rest_pose_is_in_the_canonical_frame(walk):
    rest = walk.rest_positions()
    tips = walk.rest_end_site_positions()
    tip = {walk.joint_names[p]: tips[e] for e, p in enumerate(walk.end_site_parents)}
    hips, head = rest[walk.index("Hips")], tip["Head"]
    # Z up: the head is above the hips, the hips above the ankles.
    assert head[2] - hips[2] > 0.4
    assert hips[2] - rest[walk.index("LeftFoot"), 2] > 0.7
    # The subject's left is +X.
    assert rest[walk.index("LeftUpLeg"), 0] > 0.05 > -0.05 > rest[walk.index("RightUpLeg"), 0]
    assert rest[walk.index("LeftHand"), 0] > 0.5
    # Faces -Y: the toes point from the ankle towards -Y.
    for side in ("Left", "Right"):
        toe_dir = tip[side + "ToeBase"] - rest[walk.index(side + "Foot")]
        assert toe_dir[1] < -0.1 and abs(toe_dir[0]) < 0.05
    # Whole rest skeleton (toe tips to the Head End Site) is human-sized in metres.
    height = np.ptp(np.concatenate([rest, tips])[:, 2])
    assert 1.2 < height < 2.0  # measured 1.387 m


def test_walk_feet_touch_the_floor_and_hips_stay_at_walking_height(walk):
    heights = _foot_heights(walk)
    floor = _floor(walk)
    # The capture's ground plane is y = 0 in the file: the floor found from the feet is there.
    assert abs(floor) < 0.03  # measured -0.006 m
    # Each foot reaches the floor (its lowest point comes within 3 cm of it) ...
    for side in ("Left", "Right"):
        lowest = min(heights[n][1:].min() for n in heights if n.startswith(side))
        assert lowest - floor < 0.03  # measured 0.003 (left), 0.0 (right)
    # ... and in a walk some foot is on the ground in every frame (stance never stops).
    per_frame = np.min([h[1:] for h in heights.values()], axis=0) - floor
    assert per_frame.max() < 0.10  # measured 0.076 m
    positions, _ = walk.forward_kinematics()
    hips = positions[1:, walk.index("Hips"), 2] - floor
    assert hips.min() > 0.8 and hips.max() < 1.1  # measured 0.895 .. 0.994 m


@pytest.mark.parametrize(("clip", "speed_range"), [("walk", (1.0, 1.8)), ("run", (2.5, 5.0))])
def test_subject_moves_the_way_its_toes_point(request, clip, speed_range):
    motion = request.getfixturevalue(clip)
    positions, _ = motion.forward_kinematics()
    tips = motion.end_site_positions()
    root = motion.root_translation()
    np.testing.assert_array_equal(root, positions[:, 0])
    travel = root[-1] - root[1]
    speed = np.linalg.norm(travel[:2]) / ((motion.n_frames - 2) * motion.frame_time)
    assert speed_range[0] < speed < speed_range[1]  # measured 1.36 (walk), 3.56 (run) m/s
    toes = (motion.index("LeftToeBase"), motion.index("RightToeBase"))
    toe_es = [e for e, p in enumerate(motion.end_site_parents) if p in toes]
    ankles = positions[1:, [motion.index("LeftFoot"), motion.index("RightFoot")]]
    facing = (tips[1:, toe_es] - ankles).mean(axis=(0, 1))[:2]
    cos = facing @ travel[:2] / np.linalg.norm(facing) / np.linalg.norm(travel[:2])
    assert cos > 0.9  # measured 0.99 (walk), 0.97 (run)


def _raw_offset(lines: list[str], name: str) -> np.ndarray:
    """The OFFSET two lines below 'JOINT name' in raw text lines (file units, Y up)."""
    i = next(k for k, ln in enumerate(lines) if ln.split() == ["JOINT", name])
    words = lines[i + 2].split()
    assert words[0] == "OFFSET"
    return np.array([float(w) for w in words[1:4]])


def test_forward_kinematics_matches_scipy_chained_by_hand(walk):
    """LeftToeBase and its End Site on frame 150, from the raw text with scipy rotations."""
    lines = WALK.read_text().splitlines()
    frame = 150
    row = np.array([float(w) for w in lines[lines.index("MOTION") + 3 + frame].split()])
    chain = ["Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"]
    # Y-up file units; columns: root 6 (X Y Z position, Z Y X rotation), then 3 per joint (ZYX).
    pos = row[0:3].copy()
    rot = Rotation.from_euler("ZYX", row[3:6], degrees=True)
    for name in chain[1:]:
        col = 6 + 3 * (JOINT_NAMES.index(name) - 1)
        pos = pos + rot.apply(_raw_offset(lines, name))
        rot = rot * Rotation.from_euler("ZYX", row[col : col + 3], degrees=True)
    assert lines[25].split() == ["End", "Site"] and lines[27].split()[0] == "OFFSET"
    tip_offset = np.array([float(w) for w in lines[27].split()[1:]])  # LeftToeBase's End Site
    np.testing.assert_array_equal(tip_offset, [0.0, 0.0, 1.00661])
    tip = pos + rot.apply(tip_offset)

    positions, rotations = walk.forward_kinematics()
    j = walk.index("LeftToeBase")
    np.testing.assert_allclose(positions[frame, j], C @ pos * CMU_UNIT_M, atol=1e-12)
    np.testing.assert_allclose(rotations[frame, j], C @ rot.as_matrix() @ C.T, atol=1e-12)
    e = list(walk.end_site_parents).index(j)
    np.testing.assert_allclose(
        walk.end_site_positions()[frame, e], C @ tip * CMU_UNIT_M, atol=1e-12
    )
    # Global rotations are proper rotations on every frame.
    gram = rotations @ np.swapaxes(rotations, -1, -2)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-12)


def test_slice_keeps_frames_and_timing(walk):
    part = walk.slice(1, 101)
    assert part.n_frames == 100 and part.frame_time == walk.frame_time
    np.testing.assert_array_equal(part.values, walk.values[1:101])
    np.testing.assert_array_equal(part.forward_kinematics()[0], walk.forward_kinematics()[0][1:101])
    assert walk.slice(-10).n_frames == 10
    for bad in ((5, 5), (0, 318), (-400, None)):
        with pytest.raises(InputError, match="frames"):
            walk.slice(*bad)


# -- hand-written files ---------------------------------------------------------------------------

TWO_JOINTS = """HIERARCHY
ROOT Base
{
  OFFSET 1 2 3
  CHANNELS 3 Zrotation Xrotation Yrotation
  JOINT Arm
  {
    OFFSET 0 10 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 0 5
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 0 0 0 0 0
90 0 0 0 0 0
10 20 30 40 50 60
"""


def test_root_without_position_channels_plays_in_place():
    motion = parse_bvh(TWO_JOINTS, unit="m")
    assert motion.root_translation() is None
    positions, _ = motion.forward_kinematics()
    # The root stays at its OFFSET (1, 2, 3) Y-up -> (1, -3, 2) canonical on every frame.
    np.testing.assert_array_equal(positions[:, 0], np.tile([1.0, -3.0, 2.0], (3, 1)))
    # Frame 1: the root turns 90 deg about the file's Z (the canonical -Y): the arm's
    # (0, 10, 0) Y-up offset becomes (-10, 0, 0), so the arm sits at (-9, -3, 2).
    np.testing.assert_allclose(positions[1, 1], [-9.0, -3.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(positions[0, 1], [1.0, -3.0, 12.0], atol=1e-12)


def test_per_joint_channel_orders_xyz_and_zxy():
    motion = parse_bvh(TWO_JOINTS, unit="m")
    assert motion.channels == (
        ("Zrotation", "Xrotation", "Yrotation"),
        ("Xrotation", "Yrotation", "Zrotation"),
    )
    local = motion.local_rotations()
    zxy = Rotation.from_euler("ZXY", [10, 20, 30], degrees=True).as_matrix()
    xyz = Rotation.from_euler("XYZ", [40, 50, 60], degrees=True).as_matrix()
    np.testing.assert_allclose(local[2, 0], C @ zxy @ C.T, atol=1e-12)
    np.testing.assert_allclose(local[2, 1], C @ xyz @ C.T, atol=1e-12)
    positions, rotations = motion.forward_kinematics()
    np.testing.assert_allclose(rotations[2, 1], C @ zxy @ xyz @ C.T, atol=1e-12)
    tip = motion.end_site_positions()[2, 0]
    expected = np.array([1, 2, 3]) + zxy @ ([0, 10, 0] + xyz @ [0, 0, 5])
    np.testing.assert_allclose(tip, C @ expected, atol=1e-12)
    np.testing.assert_allclose(positions[2, 1], C @ (np.array([1, 2, 3]) + zxy @ [0, 10, 0]))


SIX_CHANNEL_CHILD = """HIERARCHY
ROOT R
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
\tJOINT J
\t{
\t\tOFFSET 1 0 0
\t\tCHANNELS 6 Xrotation Yrotation Zrotation Xposition Yposition Zposition
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 1 0
\t\t}
\t}
}
MOTION
Frames: 1
Frame Time: 0.0166667
5 0 0 0 0 0 0 0 90 0 2 0
"""


def test_six_channel_non_root_joint_and_single_frame():
    motion = parse_bvh(SIX_CHANNEL_CHILD, unit="m")
    assert motion.n_frames == 1 and motion.fps == pytest.approx(60.0, rel=1e-5)
    np.testing.assert_array_equal(motion.root_translation(), [[5.0, 0.0, 0.0]])
    positions, _ = motion.forward_kinematics()
    # J's position channels (0, 2, 0) replace its OFFSET (1, 0, 0): J at (5, 2, 0) Y-up.
    np.testing.assert_allclose(positions[0], [[5, 0, 0], [5, 0, 2]], atol=1e-12)
    # Its 90 deg Z rotation turns the End Site offset (0, 1, 0) into (-1, 0, 0): (4, 2, 0) Y-up.
    np.testing.assert_allclose(motion.end_site_positions()[0], [[4, 0, 2]], atol=1e-12)
    np.testing.assert_array_equal(motion.rest_positions(), [[0, 0, 0], [1, 0, 0]])


def test_subset_of_position_channels_keeps_the_offset_elsewhere():
    text = TWO_JOINTS.replace(
        "CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 2 yposition Zrotation"
    )
    text = text.replace(
        "0 0 0 0 0 0\n90 0 0 0 0 0\n10 20 30 40 50 60", "7 0 0 0 0\n7 90 0 0 0\n8 0 0 0 0"
    )
    motion = parse_bvh(text, unit="m")
    assert motion.channels[0] == ("Yposition", "Zrotation")
    # OFFSET (1, 2, 3) with Y replaced by the channel: (1, 7, 3) Y-up -> (1, -3, 7) canonical.
    np.testing.assert_array_equal(motion.root_translation()[[0, 2]], [[1, -3, 7], [1, -3, 8]])
    np.testing.assert_allclose(motion.forward_kinematics()[0][1, 1], [-9, -3, 7], atol=1e-12)


@pytest.mark.parametrize(("frame_time", "fps"), [("0.0333333", 30.0), ("0.0166667", 60.0)])
def test_frame_time_sets_fps_and_duration(frame_time, fps):
    motion = parse_bvh(TWO_JOINTS.replace("0.0333333", frame_time), unit="m")
    assert motion.frame_time == float(frame_time)
    assert motion.fps == pytest.approx(fps, rel=1e-5)
    assert motion.duration == pytest.approx(3 / fps, rel=1e-5)


def test_line_endings_and_whitespace_do_not_matter():
    reference = parse_bvh(TWO_JOINTS, unit="m")
    variants = {
        "crlf": TWO_JOINTS.replace("\n", "\r\n"),
        "cr": TWO_JOINTS.replace("\n", "\r"),
        "mixed": "".join(
            ln + ("\r\n" if i % 2 else "\n") for i, ln in enumerate(TWO_JOINTS.splitlines())
        ),
        "tabs": TWO_JOINTS.replace("  ", "\t").replace(" ", " \t "),
        "braces_inline": TWO_JOINTS.replace("Base\n{", "Base {").replace("Site\n    {", "Site {"),
    }
    for name, text in variants.items():
        motion = parse_bvh(text, unit="m")
        assert motion.joint_names == reference.joint_names, name
        np.testing.assert_array_equal(motion.values, reference.values, err_msg=name)
        np.testing.assert_array_equal(motion.offsets, reference.offsets, err_msg=name)
        np.testing.assert_array_equal(motion.end_site_offsets, reference.end_site_offsets)


def test_units_scale_lengths_not_angles():
    metres = parse_bvh(TWO_JOINTS, unit="m")
    for unit, scale in (
        ("cm", 0.01),
        ("mm", 0.001),
        ("inch", 0.0254),
        ("cmu", CMU_UNIT_M),
        (0.5, 0.5),
    ):
        motion = parse_bvh(TWO_JOINTS, unit=unit)
        assert motion.unit_m == scale
        np.testing.assert_allclose(motion.offsets, metres.offsets * scale, rtol=1e-15)
        pos, rot = motion.forward_kinematics()
        np.testing.assert_allclose(pos, metres.forward_kinematics()[0] * scale, rtol=1e-12)
        np.testing.assert_array_equal(rot, metres.forward_kinematics()[1])
    for bad in ("furlong", -1.0, 0.0, float("nan"), None):
        with pytest.raises(InputError, match="unit"):
            parse_bvh(TWO_JOINTS, unit=bad)
    with pytest.raises(InputError, match="up"):
        parse_bvh(TWO_JOINTS, up="X")


def _standing_chain(height: float) -> str:
    """A 3-joint skeleton: hips at 55 % of `height`, feet at 0, head top at `height` (Y up)."""
    hip, leg, top = 0.55 * height, -0.55 * height, 0.45 * height
    return f"""HIERARCHY
ROOT Hips
{{
  OFFSET 0 {hip} 0
  CHANNELS 3 Zrotation Yrotation Xrotation
  JOINT Leg
  {{
    OFFSET 0 {leg} 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {{
      OFFSET 0 0 {0.1 * height}
    }}
  }}
  JOINT Head
  {{
    OFFSET 0 {top} 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {{
      OFFSET 0 0 0
    }}
  }}
}}
MOTION
Frames: 1
Frame Time: 0.01
0 0 0 0 0 0 0 0 0
"""


@pytest.mark.parametrize(
    ("height", "unit_m"),
    [(1.75, 1.0), (175.0, 0.01), (1600.0, 0.001), (68.0, 0.0254), (30.0, CMU_UNIT_M)],
)
def test_auto_unit_makes_the_skeleton_human_sized(height, unit_m):
    motion = parse_bvh(_standing_chain(height))
    assert motion.unit_m == unit_m
    rest = np.concatenate([motion.rest_positions(), motion.rest_end_site_positions()])
    assert 1.5 < np.ptp(rest[:, 2]) < 1.8


def test_z_up_file_matches_the_same_motion_written_y_up():
    """A Y-up file rewritten Z-up (offsets (x, y, z) -> (x, -z, y); a Y-up Z rotation by t is a
    rotation by -t about the canonical Y) gives the same canonical motion."""
    zup = """HIERARCHY
ROOT Base
{
  OFFSET 1 -3 2
  CHANNELS 3 Yrotation Xrotation Zrotation
  JOINT Arm
  {
    OFFSET 0 0 10
    CHANNELS 3 Xrotation Zrotation Yrotation
    End Site
    {
      OFFSET 0 -5 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 0 0 0 0 0
-90 0 0 0 0 0
-10 20 30 40 50 -60
"""
    a = parse_bvh(TWO_JOINTS, unit="m")
    b = parse_bvh(zup, unit="m", up="Z")
    for x, y in zip(a.forward_kinematics(), b.forward_kinematics(), strict=True):
        np.testing.assert_allclose(x, y, atol=1e-12)
    np.testing.assert_allclose(a.end_site_positions(), b.end_site_positions(), atol=1e-12)


# -- error messages -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def walk_lines() -> list[str]:
    """The walk clip's lines with their own line endings (CRLF and LF mixed)."""
    return WALK.read_bytes().decode().splitlines(keepends=True)


def _broken(tmp_path: Path, lines: list[str]) -> Path:
    path = tmp_path / "walk.bvh"
    path.write_bytes("".join(lines).encode())
    return path


def _edit(lines: list[str], lineno: int, old: str, new: str) -> list[str]:
    out = list(lines)
    assert old in out[lineno - 1]
    out[lineno - 1] = out[lineno - 1].replace(old, new, 1)
    return out


def _values_line(lines: list[str], lineno: int, index: int, new: str | None) -> list[str]:
    out = list(lines)
    words = out[lineno - 1].split()
    if new is None:
        del words[index]
    else:
        words[index] = new
    out[lineno - 1] = " ".join(words) + "\r\n"
    return out


# (id, edit of the walk clip's lines, line number the message must give, text it must contain)
BROKEN = [
    (
        "short-row",
        lambda ls: _values_line(ls, 200, 7, None),
        200,
        "has 95 values; the hierarchy declares 96",
    ),
    ("long-row", lambda ls: _edit(ls, 400, "\r\n", " 1 2 3\r\n"), 400, "frame 212 has 99 values"),
    ("nan", lambda ls: _values_line(ls, 250, 3, "nan"), 250, "'nan' (channel 3) is not finite"),
    ("inf", lambda ls: _values_line(ls, 300, 50, "1e999"), 300, "is not finite"),
    ("not-a-number", lambda ls: _values_line(ls, 301, 4, "1.2.3"), 301, "'1.2.3' is not a number"),
    (
        "truncated",
        lambda ls: ls[:-17],
        487,
        "file ends after 300 of the 317 frames announced at line 186",
    ),
    ("extra-row", lambda ls: [*ls, ls[-1]], 505, "more frame lines than the 317"),
    (
        "unknown-channel",
        lambda ls: _edit(ls, 5, "Yrotation", "Wrotation"),
        5,
        "unknown channel 'Wrotation'",
    ),
    (
        "channel-count",
        lambda ls: _edit(ls, 9, "CHANNELS 3", "CHANNELS 4"),
        9,
        "declares 4 channels but names 3",
    ),
    (
        "channel-twice",
        lambda ls: _edit(ls, 13, "Xrotation", "Zrotation"),
        13,
        "Zrotation is listed twice",
    ),
    (
        "short-offset",
        lambda ls: _edit(ls, 12, "0.84976", ""),
        12,
        "OFFSET needs 3 numbers, found 2",
    ),
    ("zero-frames", lambda ls: _edit(ls, 186, "317", "0"), 186, "zero frames"),
    ("bad-frames", lambda ls: _edit(ls, 186, "317", "many"), 186, "frame count 'many'"),
    (
        "bad-frame-time",
        lambda ls: _edit(ls, 187, ".0083333", "abc"),
        187,
        "Frame Time 'abc' is not a number",
    ),
    (
        "negative-frame-time",
        lambda ls: _edit(ls, 187, ".0083333", "-1"),
        187,
        "Frame Time must be a positive",
    ),
    (
        "no-frame-time",
        lambda ls: _edit(ls, 187, "Frame Time", "Frametime"),
        187,
        "expected 'Frame Time:",
    ),
    ("no-motion", lambda ls: ls[:184], 184, "no MOTION section"),
    # A lost '}' (line 31 closes LeftFoot): the root is still open when MOTION comes.
    (
        "lost-brace",
        lambda ls: ls[:30] + ls[31:],
        184,
        "expected '}' closing ROOT 'Hips' (opened at line 3)",
    ),
    # One '}' too many closes the root early; the file's last '}' is then stray.
    (
        "extra-brace",
        lambda ls: [*ls[:183], "}\r\n", *ls[183:]],
        185,
        "unexpected '}' after the hierarchy",
    ),
    (
        "duplicate-name",
        lambda ls: _edit(ls, 35, "RHipJoint", "LeftLeg"),
        35,
        "'LeftLeg' is used twice",
    ),
    (
        "bad-keyword",
        lambda ls: _edit(ls, 64, "JOINT", "JIONT"),
        64,
        "unexpected 'JIONT' in joint 'Hips'",
    ),
]


@pytest.mark.parametrize(
    ("edit", "line", "fragment"), [pytest.param(*c[1:], id=c[0]) for c in BROKEN]
)
def test_errors_name_the_file_and_line(tmp_path, walk_lines, edit, line, fragment):
    with pytest.raises(BVHError) as info:
        read_bvh(_broken(tmp_path, edit(walk_lines)))
    message = str(info.value)
    assert message.startswith(f"walk.bvh:{line}: "), message
    assert fragment in message, message
    assert "\n" not in message


def test_missing_file_is_a_bvh_error(tmp_path):
    with pytest.raises(BVHError, match="nothing.bvh: cannot read"):
        read_bvh(tmp_path / "nothing.bvh")


def test_deep_nesting_has_no_recursion_limit():
    depth = 3000
    opening = "".join(f"JOINT J{i}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Xrotation\n" for i in range(depth))
    text = (
        "HIERARCHY\nROOT R\n{\nOFFSET 0 0 0\nCHANNELS 1 Zrotation\n"
        + opening
        + "}\n" * (depth + 1)
        + "MOTION\nFrames: 1\nFrame Time: 0.1\n"
        + " ".join(["0"] * (depth + 1))
        + "\n"
    )
    motion = parse_bvh(text, unit="m")
    assert motion.n_joints == depth + 1
    np.testing.assert_allclose(motion.forward_kinematics()[0][0, -1], [0, 0, depth], atol=1e-9)
