"""Mutated BVH files: the reader either parses them or raises BVHError with "file:line: ..."."""

import re
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from scenes.bvh import parse_bvh
from scenes.errors import BVHError

MOCAP = Path(__file__).resolve().parents[1] / "scenes" / "mocap"
WALK_TEXT = (MOCAP / "cmu_07_01_walk.bvh").read_bytes().decode()
# A short file (fast to parse) that uses most features: 6 channels on a child, a channel subset,
# End Sites, inline braces, tabs.
SMALL_TEXT = """HIERARCHY
ROOT Base {
\tOFFSET 1 2 3
\tCHANNELS 4 Yposition Zrotation Xrotation Yrotation
\tJOINT Arm
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 6 Xrotation Yrotation Zrotation Xposition Yposition Zposition
\t\tEnd Site { OFFSET 0 0 5 }
\t}
\tJOINT Leg
\t{
\t\tOFFSET 0 -90 0
\t\tCHANNELS 1 Xrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -80 0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 0 0 0 0 0 0 0 0 0 0
7 90 0 0 0 0 0 1 2 3 10
8 10 20 30 40 50 60 0 0 0 -20
"""
BASES = {"walk.bvh": WALK_TEXT, "small.bvh": SMALL_TEXT}
TOKENS = [
    "",
    "{",
    "}",
    "{ }",
    "ROOT",
    "JOINT",
    "End",
    "Site",
    "End Site",
    "OFFSET",
    "CHANNELS",
    "CHANNELS 2",
    "MOTION",
    "Frames:",
    "Frame Time:",
    "HIERARCHY",
    "Xposition",
    "Wrotation",
    "3",
    "0",
    "-0",
    "1e5",
    "1e999",
    "-inf",
    "nan",
    "NaN",
    "0x10",
    "1.2.3",
    "#",
    "\t",
    "\r",
    "\x00",
    "é",
    "ǅ",
    "٣",
    "²",
]
OPS = ["delete", "duplicate", "truncate", "token", "insert", "swap", "blank", "blank"]
MESSAGE = re.compile(r"^(walk|small)\.bvh:(\d+): \S")


@st.composite
def mutated(draw):
    """(source name, text): a base file with 1-4 random line/token mutations."""
    name = draw(st.sampled_from(sorted(BASES)))
    lines = BASES[name].splitlines(keepends=True)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(OPS))
        i = draw(st.integers(0, len(lines) - 1))
        if op == "delete" and len(lines) > 1:
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "truncate":
            text = "".join(lines)
            cut = draw(st.integers(0, len(text)))
            lines = text[:cut].splitlines(keepends=True) or [""]
        elif op == "token":
            words = lines[i].split()
            if words:
                words[draw(st.integers(0, len(words) - 1))] = draw(st.sampled_from(TOKENS))
            lines[i] = " ".join(words) + draw(st.sampled_from(["\n", "\r\n", "\r", ""]))
        elif op == "insert":
            garbage = draw(st.lists(st.sampled_from(TOKENS), min_size=1, max_size=4))
            lines.insert(i, " ".join(garbage) + "\n")
        elif op == "blank":  # harmless: whitespace and line endings are free
            body = lines[i].rstrip("\r\n").replace(" ", draw(st.sampled_from(["\t", "  ", " \t"])))
            lines[i] = body + draw(st.sampled_from(["\n", "\r\n", "\r", " \n"]))
        elif op == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
    return name, "".join(lines)


def _line_count(text: str) -> int:
    return max(1, len(text.replace("\r\n", "\n").replace("\r", "\n").split("\n")))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_mutated_files_parse_or_raise_bvh_error(case):
    name, text = case
    try:
        motion = parse_bvh(text, source=name)
    except BVHError as exc:
        message = str(exc)
        match = MESSAGE.match(message)
        assert match, message
        assert 1 <= int(match.group(2)) <= _line_count(text), message
        assert "\n" not in message
        event(f"{name}: BVHError")
        return
    event(f"{name}: parsed")
    # A successful parse is internally consistent and its kinematics are finite.
    count = motion.n_joints
    assert motion.values.shape == (motion.n_frames, sum(len(c) for c in motion.channels))
    assert motion.n_frames >= 1 and motion.frame_time > 0
    assert np.isfinite(motion.values).all() and np.isfinite(motion.offsets).all()
    assert all(-1 <= p < i for i, p in enumerate(motion.parents))
    positions, rotations = motion.forward_kinematics()
    assert positions.shape == (motion.n_frames, count, 3)
    assert rotations.shape == (motion.n_frames, count, 3, 3)
    if np.abs(motion.values).max(initial=0) < 1e6:
        assert np.isfinite(positions).all() and np.isfinite(rotations).all()
        assert np.isfinite(motion.end_site_positions()).all()
