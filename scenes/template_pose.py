"""The MakeHuman template in the canonical frame, posed at the shoulders, elbows and hips.

A scan is registered to this template (`scenes.autorig`): the template is morphed by macro
parameters (`scenes.makehuman`) and posed with its own `cmu_mb` skinning weights, so its joint
cubes and painted weights move with the skin. The rest pose of MakeHuman's base mesh is an
A-pose (upper arms about 49 degrees below horizontal, forearms bent slightly forward); a T-pose
is the A-pose with the arms raised by `T_POSE_ANGLES`.

Pose parameters (`POSE_NAMES`, radians, 0 = MakeHuman's rest pose), each a rotation of a joint
and everything below it about an axis through the joint's head, positive meaning away from the
body (mirrored left / right):

    arm_abduct_{l,r}:   upper arm raised sideways (about the forward axis)
    arm_flex_{l,r}:     upper arm raised forward (about the left-right axis)
    elbow_{l,r}:        forearm straightened (about the left-right axis, opening the elbow)
    leg_abduct_{l,r}:   thigh spread sideways (about the forward axis)

Joint-cube vertices (rows past the body) take the skinning weights of their nearest body
vertices, so they follow the bones they sit in.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from scenes.frames import MAKEHUMAN_UNIT_M, yup_points_to_canonical
from scenes.skeleton import JOINT_INDEX, JOINT_PARENTS

#: Pose parameters: (name, joint rotated, axis in the canonical frame).
#: Canonical frame: Z up, faces -Y, left +X. A positive angle about -Y raises the left arm.
POSE_TABLE: tuple[tuple[str, str, tuple[float, float, float]], ...] = (
    ("arm_abduct_l", "LeftArm", (0.0, -1.0, 0.0)),
    ("arm_abduct_r", "RightArm", (0.0, 1.0, 0.0)),
    ("arm_flex_l", "LeftArm", (-1.0, 0.0, 0.0)),
    ("arm_flex_r", "RightArm", (-1.0, 0.0, 0.0)),
    ("elbow_l", "LeftForeArm", (1.0, 0.0, 0.0)),
    ("elbow_r", "RightForeArm", (1.0, 0.0, 0.0)),
    ("leg_abduct_l", "LeftUpLeg", (0.0, -1.0, 0.0)),
    ("leg_abduct_r", "RightUpLeg", (0.0, 1.0, 0.0)),
)
POSE_NAMES: tuple[str, ...] = tuple(name for name, _, _ in POSE_TABLE)
#: The T-pose: the rest A-pose with both upper arms raised to horizontal.
T_POSE_ANGLES: dict[str, float] = {"arm_abduct_l": 0.85, "arm_abduct_r": 0.85}
_LEGS_APART = {"leg_abduct_l": 0.3, "leg_abduct_r": 0.3}
#: Template poses a scan's orientation and pose are recognised by (`scenes.scan_frame`).
#: Upper arms from the body: A 41 degrees, arms low 21, arms down 5. "arms down" is not a rest
#: pose: it is there to be recognised and refused (arms closer than ~13 degrees to the body).
DETECT_POSES: dict[str, dict[str, float]] = {
    "A": {},
    "T": dict(T_POSE_ANGLES),
    "A, legs apart": dict(_LEGS_APART),
    "T, legs apart": {**T_POSE_ANGLES, **_LEGS_APART},
    "A, arms low": {"arm_abduct_l": -0.35, "arm_abduct_r": -0.35},
    "arms down": {"arm_abduct_l": -0.63, "arm_abduct_r": -0.63},
}
#: Bounds of each pose parameter, radians.
POSE_BOUNDS: dict[str, tuple[float, float]] = {
    "arm_abduct_l": (-0.6, 1.4),
    "arm_abduct_r": (-0.6, 1.4),
    "arm_flex_l": (-0.6, 0.8),
    "arm_flex_r": (-0.6, 0.8),
    "elbow_l": (-0.4, 0.6),
    "elbow_r": (-0.4, 0.6),
    "leg_abduct_l": (-0.2, 0.5),
    "leg_abduct_r": (-0.2, 0.5),
}
#: Body vertices whose weights a joint-cube vertex takes (averaged).
CUBE_WEIGHT_NEIGHBOURS = 8


@dataclass(frozen=True, eq=False)
class TemplateRig:
    """Fixed data of the template: canonical-frame base, skinning weights of every row.

    Attributes:
        weights: (N, 31) float64 dense skinning weights of all rows of the MakeHuman asset
            (body vertices: the painted `cmu_mb` weights; joint-cube vertices: the mean of
            their nearest body vertices'), rows sum to 1.
        body_count: number of body rows (the rest are joint-cube vertices).
        faces: (F, 3) int32 outward body triangles.
    """

    weights: np.ndarray
    body_count: int
    faces: np.ndarray


def to_canonical(mh_points: np.ndarray) -> np.ndarray:
    """MakeHuman-frame points (..., 3) in dm -> canonical metres, unshifted."""
    return yup_points_to_canonical(mh_points, MAKEHUMAN_UNIT_M)


@functools.lru_cache(maxsize=1)
def template_rig() -> TemplateRig:
    """The template's dense weights for all rows (cached, read-only)."""
    from scipy.spatial import cKDTree

    from scenes import makehuman as mh

    asset = mh.load_asset()
    nb = asset.body_vertex_count
    idx, w = mh.dense_lbs(asset)
    dense = np.zeros((len(asset.base_vertices), len(JOINT_PARENTS)))
    np.add.at(dense, (np.repeat(np.arange(nb), idx.shape[1]), idx.ravel()), w.ravel())
    base = asset.base_vertices
    _, near = cKDTree(base[:nb]).query(base[nb:], k=CUBE_WEIGHT_NEIGHBOURS)
    dense[nb:] = dense[near].mean(axis=1)
    dense /= dense.sum(axis=1, keepdims=True)
    dense.setflags(write=False)
    faces = np.array(asset.triangles, dtype=np.int32)
    faces.setflags(write=False)
    return TemplateRig(dense, nb, faces)


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by `angle` radians about unit `axis` (Rodrigues)."""
    x, y, z = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def joint_transforms(heads: np.ndarray, angles: dict[str, float]) -> np.ndarray:
    """(31, 3, 4) world transforms [R | t] of every joint for pose `angles` (see module).

    `heads` (31, 3) are the rest joint heads. Rotations of one joint compose in `POSE_TABLE`
    order; a joint's transform is its parent's followed by its own rotation about its head.
    """
    local = np.tile(np.eye(3), (len(heads), 1, 1))
    for name, joint, axis in POSE_TABLE:
        angle = float(angles.get(name, 0.0))
        if angle:
            j = JOINT_INDEX[joint]
            local[j] = rotation(np.array(axis), angle) @ local[j]
    out = np.zeros((len(heads), 3, 4))
    for j, p in enumerate(JOINT_PARENTS):
        # local about head: x -> R (x - h) + h
        own = np.concatenate([local[j], (heads[j] - local[j] @ heads[j])[:, None]], axis=1)
        if p < 0:
            out[j] = own
        else:
            pr, pt = out[p][:, :3], out[p][:, 3]
            out[j] = np.concatenate([pr @ own[:, :3], (pr @ own[:, 3] + pt)[:, None]], axis=1)
    return out


def pose_points(
    points: np.ndarray, weights: np.ndarray, heads: np.ndarray, angles: dict[str, float]
) -> np.ndarray:
    """Linear-blend-skinned `points` (P, 3) with `weights` (P, 31) for pose `angles`.

    `heads` (31, 3): rest joint heads, same frame and unit as `points`. Returns (P, 3).
    """
    xf = joint_transforms(heads, angles)
    b = weights @ xf.reshape(len(xf), 12)  # (P, 12): the blended [R | t] row by row
    x, y, z = points[:, 0:1], points[:, 1:2], points[:, 2:3]
    return b[:, [0, 4, 8]] * x + b[:, [1, 5, 9]] * y + b[:, [2, 6, 10]] * z + b[:, [3, 7, 11]]


def posed_heads(heads: np.ndarray, angles: dict[str, float]) -> np.ndarray:
    """(31, 3) joint heads after pose `angles` (each head moves with its parent's transform)."""
    xf = joint_transforms(heads, angles)
    out = heads.copy()
    for j, p in enumerate(JOINT_PARENTS):
        if p >= 0:
            out[j] = xf[p][:, :3] @ heads[j] + xf[p][:, 3]
    return out
