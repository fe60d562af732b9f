"""The 31-joint `cmu_mb` skeleton shared by MakeHuman's rig, CMU BVH clips and the fit.

Joint order is the CMU BVH depth-first order, so every parent precedes its children.
MakeHuman's rig calls the index finger `LeftHandFinger1`; we use the CMU name
`LeftHandIndex1` (the converter renames it once).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: (joint name, parent name) in CMU BVH order; the root's parent is "".
JOINT_TABLE: tuple[tuple[str, str], ...] = (
    ("Hips", ""),
    ("LHipJoint", "Hips"),
    ("LeftUpLeg", "LHipJoint"),
    ("LeftLeg", "LeftUpLeg"),
    ("LeftFoot", "LeftLeg"),
    ("LeftToeBase", "LeftFoot"),
    ("RHipJoint", "Hips"),
    ("RightUpLeg", "RHipJoint"),
    ("RightLeg", "RightUpLeg"),
    ("RightFoot", "RightLeg"),
    ("RightToeBase", "RightFoot"),
    ("LowerBack", "Hips"),
    ("Spine", "LowerBack"),
    ("Spine1", "Spine"),
    ("Neck", "Spine1"),
    ("Neck1", "Neck"),
    ("Head", "Neck1"),
    ("LeftShoulder", "Spine1"),
    ("LeftArm", "LeftShoulder"),
    ("LeftForeArm", "LeftArm"),
    ("LeftHand", "LeftForeArm"),
    ("LeftFingerBase", "LeftHand"),
    ("LeftHandIndex1", "LeftFingerBase"),
    ("LThumb", "LeftHand"),
    ("RightShoulder", "Spine1"),
    ("RightArm", "RightShoulder"),
    ("RightForeArm", "RightArm"),
    ("RightHand", "RightForeArm"),
    ("RightFingerBase", "RightHand"),
    ("RightHandIndex1", "RightFingerBase"),
    ("RThumb", "RightHand"),
)

JOINT_NAMES: tuple[str, ...] = tuple(name for name, _ in JOINT_TABLE)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}
JOINT_PARENTS: np.ndarray = np.array(
    [JOINT_INDEX[p] if p else -1 for _, p in JOINT_TABLE], dtype=np.int32
)
#: Segments shorter than this have no direction of their own, metres.
MIN_BONE_LENGTH = 1e-3


@dataclass(frozen=True)
class Skeleton:
    """A rest-pose skeleton in canonical world coordinates (metres).

    Attributes:
        names: joint names, length J, parents before children.
        parents: (J,) int32 parent index, -1 for the root.
        heads: (J, 3) float64 joint positions (bone heads) in metres.
        tails: (J, 3) float64 bone tails in metres (where the bone points; for a leaf, the tip).
    """

    names: tuple[str, ...]
    parents: np.ndarray
    heads: np.ndarray
    tails: np.ndarray

    def __post_init__(self) -> None:
        count = len(self.names)
        if self.parents.shape != (count,):
            raise ValueError(f"parents must have shape ({count},), got {self.parents.shape}")
        for field in ("heads", "tails"):
            arr = getattr(self, field)
            if arr.shape != (count, 3):
                raise ValueError(f"{field} must have shape ({count}, 3), got {arr.shape}")
        for i, p in enumerate(self.parents):
            if p >= i:
                raise ValueError(f"joint {self.names[i]!r}: parent index {p} does not precede it")

    def index(self, name: str) -> int:
        """Index of joint `name`; KeyError naming the joint if it is absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"joint {name!r} is not in this skeleton") from None

    @property
    def bone_vectors(self) -> np.ndarray:
        """(J, 3) tail - head, metres."""
        return self.tails - self.heads


def segment_rest_rotations(skeleton: Skeleton) -> np.ndarray:
    """(J, 3, 3) rest orientations of the segments' body frames, columns (x, y, z).

    Local z runs along the bone (tail - head); x is the subject's forward direction (-Y) with
    its component along the bone removed, or the subject's left (+X) for a bone that points
    forward or backward (|z . Y| > 0.9); y = z x x. A segment shorter than `MIN_BONE_LENGTH`
    has no direction and takes its parent's orientation (the root: the world axes). The MuJoCo
    body and the USD stage both use these frames."""
    vec = skeleton.bone_vectors
    length = np.linalg.norm(vec, axis=1)
    out = np.empty((len(skeleton.names), 3, 3))
    forward, left = np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    for j, p in enumerate(skeleton.parents):
        if length[j] < MIN_BONE_LENGTH:
            out[j] = np.eye(3) if p < 0 else out[p]
            continue
        z = vec[j] / length[j]
        ref = left if abs(z[1]) > 0.9 else forward
        x = ref - np.dot(ref, z) * z
        x /= np.linalg.norm(x)
        out[j] = np.column_stack([x, np.cross(z, x), z])
    return out
