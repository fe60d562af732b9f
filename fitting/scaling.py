"""Generic model scaling, paper §4.2, all five steps.

1. Group bones by segment: each bone mesh (and each muscle site) belongs to the segment it
   moves with (`GenericModel.bones[i].segment`, `Muscle.site_segments`).
2. Transform each group into its joint's local frame: `p_local = F_i^T (p - h_i)` with h_i the
   generic joint (segment head) and F_i an orthonormal frame whose first column is the segment
   axis (head -> tail).
3. Scale by LS/LC along the segment axis, and by the same factor across it unless a
   per-segment override is given (the paper lets the user edit the cross factors).
4. Replace the generic skeleton by the skin skeleton: re-place the scaled group with the skin's
   frame F'_i at the skin joint h'_i. Rest-pose differences (the generic model stands with arms
   down, MakeHuman in an A-pose) are exactly the rotations F'_i F_i^T of the segments.
5. Scale every muscle by eq. 1 (`fitting.muscle_scaling`): its origin and insertion bone points
   follow their segments; eq. 1 maps the muscle's shape from the generic line O-I onto the
   scaled line O_s-I_s with S_x = S_y = cross_ratio * S_z.

So segment i maps a generic point p to  p' = h'_i + F'_i diag(s_i, c_i, c_i) F_i^T (p - h_i),
with s_i = |t'_i - h'_i| / |t_i - h_i| and c_i the cross factor. Because a segment's tail is
its main child's head in both skeletons, the child joint lands exactly on the skin's child
joint: joints are continuous across segments.

Chains (where we depart from the paper, measured): the generic model's spine joints are all
lumbar (Hips->LowerBack 15.5 cm, LowerBack->Spine 6.6 cm, Spine->Spine1 6.6 cm, Spine1->Neck 31 cm)
while MakeHuman splits the same trunk evenly (8.9/14.2/14.4/17.6 cm), so per-segment LS/LC would
stretch vertebrae by 2.2x and squash the ribcage to 0.5x. The toe segment ends at the toe tip in
the generic model but at a toe PIP joint in MakeHuman. So some consecutive segments are scaled as
one chain (`CHAINS`): one map from the chain's first joint to its end joint, shared by all its
segments. Joints inside a chain then follow the chain, and the joints the tests and the mocap care
about (hips, knees, ankles, shoulders, elbows, wrists) stay exact.

Frames: the second frame axis is a fixed reference direction (the subject's forward, -Y, or up,
+Z, for segments that point forward such as feet) made orthogonal to the axis; the same
reference is used for the generic and the skin segment, so a segment turns with the least twist.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fitting.correspondence import match_skeletons
from scenes.errors import InputError
from scenes.skeleton import Skeleton

#: Segments shorter than this (metres) take their parent's scale and rotation.
MIN_SEGMENT_LENGTH_M = 1e-4
_FORWARD = np.array([0.0, -1.0, 0.0])
_UP = np.array([0.0, 0.0, 1.0])
#: |axis . forward| above this switches a segment's reference direction to "up".
_PARALLEL_LIMIT = 0.7

#: Consecutive segments mapped as one: (segments, end joint, "head" or "tail" of it).
CHAINS: tuple[tuple[tuple[str, ...], str, str], ...] = (
    (("Hips", "LowerBack", "Spine", "Spine1"), "Neck", "head"),
    (("LeftFoot", "LeftToeBase"), "LeftToeBase", "head"),
    (("RightFoot", "RightToeBase"), "RightToeBase", "head"),
    (("LeftHand", "LeftFingerBase", "LeftHandIndex1"), "LeftHandIndex1", "tail"),
    (("RightHand", "RightFingerBase", "RightHandIndex1"), "RightHandIndex1", "tail"),
)

#: Segments whose frame's second axis points at another joint's head instead of a fixed
#: direction: the hand's plane is set by the thumb, the thumb's by the index finger.
REFERENCE_JOINTS: dict[str, str] = {
    **{s: "LThumb" for s in ("LeftHand", "LeftFingerBase", "LeftHandIndex1")},
    **{s: "RThumb" for s in ("RightHand", "RightFingerBase", "RightHandIndex1")},
    "LThumb": "LeftHandIndex1",
    "RThumb": "RightHandIndex1",
}


@dataclass(frozen=True)
class SegmentMaps:
    """The per-segment similarity-like maps from the generic model onto the skin.

    Attributes:
        names: segment (joint) names, length J.
        generic_heads: (J, 3) generic map origins h_i (the joint, or its chain's first joint), m.
        skin_heads: (J, 3) skin map origins h'_i, metres.
        generic_frames: (J, 3, 3) F_i, columns (axis, reference, axis x reference).
        skin_frames: (J, 3, 3) F'_i.
        axial_scale: (J,) s_i = LS_i / LC_i (skin length over generic length).
        cross_scale: (J,) c_i, the scale across the segment axis.
        generic_lengths: (J,) LC_i, metres.  skin_lengths: (J,) LS_i, metres.
    """

    names: tuple[str, ...]
    generic_heads: np.ndarray
    skin_heads: np.ndarray
    generic_frames: np.ndarray
    skin_frames: np.ndarray
    axial_scale: np.ndarray
    cross_scale: np.ndarray
    generic_lengths: np.ndarray
    skin_lengths: np.ndarray

    @property
    def linear(self) -> np.ndarray:
        """(J, 3, 3) linear parts A_i = F'_i diag(s, c, c) F_i^T."""
        diag = np.stack([self.axial_scale, self.cross_scale, self.cross_scale], axis=1)
        return np.einsum("jab,jb,jcb->jac", self.skin_frames, diag, self.generic_frames)

    @property
    def rotations(self) -> np.ndarray:
        """(J, 3, 3) the rotation part F'_i F_i^T of each segment map."""
        return np.einsum("jab,jcb->jac", self.skin_frames, self.generic_frames)

    def matrices(self) -> np.ndarray:
        """(J, 4, 4) homogeneous maps acting on column vectors."""
        lin = self.linear
        out = np.zeros((len(self.names), 4, 4))
        out[:, :3, :3] = lin
        out[:, :3, 3] = self.skin_heads - np.einsum("jab,jb->ja", lin, self.generic_heads)
        out[:, 3, 3] = 1.0
        return out

    def apply(self, points: np.ndarray, segments: np.ndarray) -> np.ndarray:
        """Map generic points (N, 3) that move with `segments` (N,) onto the skin."""
        points = np.asarray(points, dtype=np.float64)
        segments = np.asarray(segments, dtype=np.intp)
        local = points - self.generic_heads[segments]
        return self.skin_heads[segments] + np.einsum("nab,nb->na", self.linear[segments], local)


def frames_from_axes(axes: np.ndarray, use_up: np.ndarray, ref_vectors: np.ndarray) -> np.ndarray:
    """(N, 3, 3) orthonormal frames with columns (axis, reference, axis x reference).

    The reference is `ref_vectors[i]` where non-zero, else up (+Z) where `use_up[i]`, else
    forward (-Y), made orthogonal to the axis."""
    ref = np.where(use_up[:, None], _UP, _FORWARD)
    has_ref = np.linalg.norm(ref_vectors, axis=1) > 0
    ref = np.where(has_ref[:, None], ref_vectors, ref)
    ref = ref - np.einsum("ij,ij->i", ref, axes)[:, None] * axes
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    third = np.cross(axes, ref)
    return np.stack([axes, ref, third], axis=2)


def segment_maps(
    generic: Skeleton,
    skin: Skeleton,
    cross_scale_override: Mapping[str, float] | None = None,
) -> SegmentMaps:
    """Steps 2-4 of §4.2 for every segment: frames, LS/LC scale factors and the re-placement.

    Args:
        generic: the generic model's skeleton (heads/tails, metres).
        skin: the skin's skeleton; it must hold every generic joint (extra joints are ignored).
        cross_scale_override: segment name -> cross-axis scale factor replacing LS/LC.
    """
    corr = match_skeletons(generic, skin)
    gh = generic.heads[corr.generic_index].copy()
    gt = generic.tails[corr.generic_index].copy()
    sh = skin.heads[corr.skin_index].copy()
    st = skin.tails[corr.skin_index].copy()
    names = list(corr.names)
    for chain, end, end_kind in CHAINS:
        first = names.index(chain[0])
        end_i = names.index(end)
        g_end = (generic.heads if end_kind == "head" else generic.tails)[corr.generic_index[end_i]]
        s_end = (skin.heads if end_kind == "head" else skin.tails)[corr.skin_index[end_i]]
        for seg in chain:
            i = names.index(seg)
            gh[i], sh[i], gt[i], st[i] = gh[first], sh[first], g_end, s_end
    g_vec, s_vec = gt - gh, st - sh
    g_len = np.linalg.norm(g_vec, axis=1)
    s_len = np.linalg.norm(s_vec, axis=1)
    parents = generic.parents[corr.generic_index]
    count = len(corr.names)
    g_axis = np.zeros((count, 3))
    s_axis = np.zeros((count, 3))
    axial = np.ones(count)
    for i in range(count):  # 31 segments; parents come first
        if g_len[i] > MIN_SEGMENT_LENGTH_M and s_len[i] > MIN_SEGMENT_LENGTH_M:
            g_axis[i], s_axis[i] = g_vec[i] / g_len[i], s_vec[i] / s_len[i]
            axial[i] = s_len[i] / g_len[i]
        elif parents[i] >= 0:
            g_axis[i], s_axis[i], axial[i] = (
                g_axis[parents[i]],
                s_axis[parents[i]],
                axial[parents[i]],
            )
        else:
            raise InputError(f"root segment {corr.names[i]} has zero length in a skeleton")
    use_up = (np.abs(g_axis @ _FORWARD) > _PARALLEL_LIMIT) | (
        np.abs(s_axis @ _FORWARD) > _PARALLEL_LIMIT
    )
    g_ref = np.zeros((count, 3))
    s_ref = np.zeros((count, 3))
    for seg, joint in REFERENCE_JOINTS.items():
        i, r = names.index(seg), names.index(joint)
        g_ref[i] = generic.heads[corr.generic_index[r]] - gh[i]
        s_ref[i] = skin.heads[corr.skin_index[r]] - sh[i]
    cross = axial.copy()
    for name, value in (cross_scale_override or {}).items():
        if name not in corr.names:
            raise InputError(f"cross-scale override: unknown segment {name!r}")
        if not (np.isfinite(value) and value > 0):
            raise InputError(f"cross-scale override for {name}: expected a positive number")
        cross[corr.names.index(name)] = float(value)
    return SegmentMaps(
        names=corr.names,
        generic_heads=gh,
        skin_heads=sh,
        generic_frames=frames_from_axes(g_axis, use_up, g_ref),
        skin_frames=frames_from_axes(s_axis, use_up, s_ref),
        axial_scale=axial,
        cross_scale=cross,
        generic_lengths=g_len,
        skin_lengths=s_len,
    )
