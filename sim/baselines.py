"""LBS and DQS baselines: MakeHuman's `cmu_mb` weights skinned by usd-core's `UsdSkel.SkinPoints`.

The baselines are an independent implementation (Pixar's), not ours: every frame hands each
segment's rigid motion from its rest pose, p = R_j p_rest + t_j, to `UsdSkel.SkinPoints` as
the joint skinning transform, with an identity geomBind transform, so

    linear (LBS):          p' = sum_k w_k (R_{j_k} p + t_{j_k})
    dual quaternion (DQS): p' = the blend of the segments' unit dual quaternions, applied to p.

USD stores matrices for row vectors (p' = p M), so the 4x4 handed to it is
M = [[R^T, 0], [t, 1]]. USD skins float32 points: results carry ~1e-7 relative rounding.

Pose helpers: `pose_joint_rotation` (one joint's subtree turned about its head),
`hinge_axis` (the axis that swings a bone toward a direction), `flexion_axis` /
`rest_flexion` (the plane and angle of a bent joint such as the elbow), and
`retargeted_to_segment_motion` (a `sim.retarget.RetargetedMotion` as per-frame R, t).
"""

from __future__ import annotations

import numpy as np

from scenes.skeleton import Skeleton

SKINNING_METHODS = ("linear", "dual_quaternion")
#: The skinning baselines by their short names (tables, sweeps, the API) -> `SKINNING_METHODS`.
BASELINES = {"lbs": "linear", "dqs": "dual_quaternion"}


def _rest_and_weights(fitted_or_body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest skin (V, 3) float64, lbs_indices (V, K) int32, lbs_weights (V, K) float32."""
    if hasattr(fitted_or_body, "skin_vertices"):
        rest = fitted_or_body.skin_vertices
    elif hasattr(fitted_or_body, "vertices"):
        rest = fitted_or_body.vertices
    else:
        raise TypeError(
            f"expected a scenes.body.Body or a FittedModel, got {type(fitted_or_body).__name__}"
        )
    rest = np.asarray(rest, dtype=np.float64)
    indices = np.asarray(fitted_or_body.lbs_indices, dtype=np.int32)
    weights = np.asarray(fitted_or_body.lbs_weights, dtype=np.float32)
    if indices.shape != weights.shape or indices.ndim != 2 or len(indices) != len(rest):
        raise ValueError(
            f"lbs_indices {indices.shape} / lbs_weights {weights.shape} must both be (V, K) "
            f"with V = {len(rest)}"
        )
    return rest, indices, weights


def usd_joint_xforms(rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """Row-vector 4x4 matrices (J, 4, 4) float64 for p' = R p + t: [[R^T, 0], [t, 1]]."""
    rotations = np.asarray(rotations, dtype=np.float64)
    translations = np.asarray(translations, dtype=np.float64)
    out = np.zeros(rotations.shape[:-2] + (4, 4))
    out[..., :3, :3] = np.swapaxes(rotations, -1, -2)
    out[..., 3, :3] = translations
    out[..., 3, 3] = 1.0
    return out


class UsdSkinner:
    """Skins one mesh frame by frame with `UsdSkel.SkinPoints` (weights converted once).

    Args:
        rest_points: (V, 3) rest skin, metres.
        lbs_indices: (V, K) int joint index of each influence.
        lbs_weights: (V, K) float weights (rows sum to 1; padding has weight 0).
        method: "linear" (UsdSkel classicLinear) or "dual_quaternion" (dualQuaternion).
    """

    def __init__(
        self,
        rest_points: np.ndarray,
        lbs_indices: np.ndarray,
        lbs_weights: np.ndarray,
        method: str = "linear",
    ):
        from pxr import Gf, UsdSkel, Vt

        if method not in SKINNING_METHODS:
            raise ValueError(f"method must be one of {SKINNING_METHODS}, got {method!r}")
        rest = np.asarray(rest_points, dtype=np.float64)
        if rest.ndim != 2 or rest.shape[1] != 3:
            raise ValueError(f"rest_points must be (V, 3), got {rest.shape}")
        indices = np.ascontiguousarray(lbs_indices, dtype=np.int32)
        weights = np.ascontiguousarray(lbs_weights, dtype=np.float32)
        if indices.shape != weights.shape or indices.shape[0] != len(rest) or indices.ndim != 2:
            raise ValueError(
                f"lbs_indices {indices.shape} / lbs_weights {weights.shape} must be (V, K), "
                f"V = {len(rest)}"
            )
        self._gf, self._skel, self._vt = Gf, UsdSkel, Vt
        self.method = method
        self._token = (
            UsdSkel.Tokens.classicLinear if method == "linear" else UsdSkel.Tokens.dualQuaternion
        )
        self._rest32 = rest.astype(np.float32)
        self._indices = Vt.IntArray.FromNumpy(indices.ravel())
        self._weights = Vt.FloatArray.FromNumpy(weights.ravel())
        self._k = int(indices.shape[1])
        self._geom_bind = Gf.Matrix4d(1.0)
        self.n_joints = int(indices.max()) + 1 if indices.size else 0

    def skin(self, rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
        """One frame: rotations (J, 3, 3), translations (J, 3) -> skin points (V, 3) float64."""
        rotations = np.asarray(rotations, dtype=np.float64)
        translations = np.asarray(translations, dtype=np.float64)
        if rotations.ndim != 3 or rotations.shape[1:] != (3, 3):
            raise ValueError(f"rotations must be (J, 3, 3), got {rotations.shape}")
        if translations.shape != (len(rotations), 3):
            raise ValueError(
                f"translations must be ({len(rotations)}, 3), got {translations.shape}"
            )
        if len(rotations) < self.n_joints:
            raise ValueError(
                f"the weights use {self.n_joints} joints, only {len(rotations)} transforms given"
            )
        xforms = self._vt.Matrix4dArray.FromNumpy(usd_joint_xforms(rotations, translations))
        points = self._vt.Vec3fArray.FromNumpy(self._rest32)
        ok = self._skel.SkinPoints(
            self._token, self._geom_bind, xforms, self._indices, self._weights, self._k, points
        )
        if not ok:
            raise RuntimeError(f"UsdSkel.SkinPoints ({self.method}) failed")
        return np.asarray(points, dtype=np.float64)

    def skin_frames(self, rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
        """rotations (F, J, 3, 3), translations (F, J, 3) -> skin points (F, V, 3) float64."""
        rotations = np.asarray(rotations, dtype=np.float64)
        translations = np.asarray(translations, dtype=np.float64)
        if rotations.ndim != 4 or translations.ndim != 3 or len(rotations) != len(translations):
            raise ValueError(
                f"expected rotations (F, J, 3, 3) and translations (F, J, 3), got "
                f"{rotations.shape} and {translations.shape}"
            )
        out = np.empty((len(rotations), len(self._rest32), 3))
        for f in range(len(rotations)):  # per frame; the points are vectorised inside USD
            out[f] = self.skin(rotations[f], translations[f])
        return out


def skinner_for(fitted_or_body, method: str = "linear") -> UsdSkinner:
    """A `UsdSkinner` of the skin of a `scenes.body.Body` or a `FittedModel` with its `cmu_mb`
    weights; `method` one of `SKINNING_METHODS` or a short name of `BASELINES`."""
    return UsdSkinner(*_rest_and_weights(fitted_or_body), BASELINES.get(method, method))


def _skin(fitted_or_body, rotations, translations, method: str) -> np.ndarray:
    skinner = skinner_for(fitted_or_body, method)
    rotations = np.asarray(rotations, dtype=np.float64)
    if rotations.ndim == 3:
        return skinner.skin(rotations, translations)
    return skinner.skin_frames(rotations, translations)


def lbs_points(fitted_or_body, segment_rotations: np.ndarray, segment_translations: np.ndarray):
    """Linear blend skinning by usd-core (classicLinear) with the body's `cmu_mb` weights.

    Args:
        fitted_or_body: a `scenes.body.Body` (vertices) or a `FittedModel` (skin_vertices);
            its `lbs_indices` / `lbs_weights` are used.
        segment_rotations: (F, J, 3, 3) (or (J, 3, 3) for one frame) rotation of each segment
            from its rest pose.
        segment_translations: (F, J, 3) (or (J, 3)) translations, metres: a rest point p of
            segment j goes to R_j p + t_j.

    Returns:
        (F, V, 3) (or (V, 3)) float64 skin points, metres.
    """
    return _skin(fitted_or_body, segment_rotations, segment_translations, "linear")


def dqs_points(fitted_or_body, segment_rotations: np.ndarray, segment_translations: np.ndarray):
    """Dual-quaternion skinning by usd-core (dualQuaternion); arguments as `lbs_points`."""
    return _skin(fitted_or_body, segment_rotations, segment_translations, "dual_quaternion")


# --- poses ------------------------------------------------------------------------------------


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by `angle` radians about `axis` (3,), right-handed (Rodrigues)."""
    axis = np.asarray(axis, dtype=np.float64)
    norm = float(np.linalg.norm(axis))
    if axis.shape != (3,) or not np.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"axis must be a non-zero finite 3-vector, got {axis!r}")
    k = axis / norm
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * (kx @ kx)


def subtree(skeleton: Skeleton, joint: str | int) -> np.ndarray:
    """(J,) bool: `joint` and all its descendants (parents precede children)."""
    j = skeleton.index(joint) if isinstance(joint, str) else int(joint)
    inside = np.zeros(len(skeleton.names), dtype=bool)
    inside[j] = True
    for i, p in enumerate(skeleton.parents):
        if p >= 0 and inside[p]:
            inside[i] = True
    return inside


def pose_joint_rotation(
    skeleton: Skeleton, joint: str | int, axis: np.ndarray, angle: float
) -> tuple[np.ndarray, np.ndarray]:
    """Segment motions when one joint turns: its subtree rotates by `angle` radians about the
    world axis `axis` (3,) through the joint's head; every other segment stays at rest.

    Returns:
        R (J, 3, 3) and t (J, 3) (metres) with p' = R_j p + t_j for rest points p of segment j.
    """
    rot = axis_angle_matrix(axis, angle)
    j = skeleton.index(joint) if isinstance(joint, str) else int(joint)
    centre = skeleton.heads[j]
    moving = subtree(skeleton, j)
    count = len(skeleton.names)
    rotations = np.broadcast_to(np.eye(3), (count, 3, 3)).copy()
    translations = np.zeros((count, 3))
    rotations[moving] = rot
    translations[moving] = centre - rot @ centre
    return rotations, translations


def hinge_axis(skeleton: Skeleton, joint: str | int, toward: np.ndarray) -> np.ndarray:
    """(3,) unit axis about which a positive rotation swings `joint`'s bone (head -> tail)
    toward the direction `toward` (e.g. (0, -1, 0), the front, for elbow flexion; (0, 1, 0)
    for knee flexion)."""
    j = skeleton.index(joint) if isinstance(joint, str) else int(joint)
    bone = skeleton.tails[j] - skeleton.heads[j]
    axis = np.cross(bone, np.asarray(toward, dtype=np.float64))
    norm = float(np.linalg.norm(axis))
    if norm < 1e-12:
        raise ValueError(f"joint {skeleton.names[j]!r}: its bone is parallel to {toward!r}")
    return axis / norm


def flexion_axis(skeleton: Skeleton, joint: str | int) -> np.ndarray:
    """(3,) unit axis about which a positive rotation of `joint`'s subtree increases the angle
    between its parent's bone and its own (elbow or knee flexion): parent bone x bone. Raises
    ValueError when the two bones are parallel (no plane of flexion)."""
    j = skeleton.index(joint) if isinstance(joint, str) else int(joint)
    p = int(skeleton.parents[j])
    if p < 0:
        raise ValueError(f"joint {skeleton.names[j]!r} has no parent")
    axis = np.cross(bone_axis(skeleton, p), bone_axis(skeleton, j))
    norm = float(np.linalg.norm(axis))
    if norm < 1e-6:
        raise ValueError(f"joint {skeleton.names[j]!r} is straight at rest: no flexion plane")
    return axis / norm


def rest_flexion(skeleton: Skeleton, joint: str | int) -> float:
    """Angle (radians) between the parent's bone and `joint`'s bone at rest (0 = straight);
    e.g. about 47 deg at the elbows of the MakeHuman bodies."""
    j = skeleton.index(joint) if isinstance(joint, str) else int(joint)
    cos = float(bone_axis(skeleton, int(skeleton.parents[j])) @ bone_axis(skeleton, j))
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def bone_axis(skeleton: Skeleton, joint: str | int) -> np.ndarray:
    """(3,) unit rest direction head -> tail of `joint`'s bone (e.g. the forearm axis)."""
    j = skeleton.index(joint) if isinstance(joint, str) else int(joint)
    bone = skeleton.tails[j] - skeleton.heads[j]
    norm = float(np.linalg.norm(bone))
    if norm < 1e-12:
        raise ValueError(f"joint {skeleton.names[j]!r} has a zero-length bone")
    return bone / norm


def retargeted_to_segment_motion(retargeted) -> tuple[np.ndarray, np.ndarray]:
    """A `sim.retarget.RetargetedMotion` as segment motions from rest.

    Returns:
        R (F, J, 3, 3) = its deltas and t (F, J, 3) = positions() - R @ head (metres), so that
        a rest point p of segment j goes to R_j p + t_j (the joint head to its world position).
    """
    rotations = np.asarray(retargeted.deltas, dtype=np.float64)
    heads = np.asarray(retargeted.skeleton.heads, dtype=np.float64)
    translations = retargeted.positions() - np.einsum("fjab,jb->fja", rotations, heads)
    return rotations, translations
