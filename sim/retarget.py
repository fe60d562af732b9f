"""Retargeting a BVH motion onto our skeleton: name mapping, rest-pose alignment, root scaling.

**Names.** Each BVH joint is looked up in a joint-name table (`sim.name_maps`): the user's (a
JSON file, a dict or a `NameTable`), a built-in one by name, or, by default, whichever built-in
table maps the most of our joints. Our joints without a source follow their parent rigidly. The
joints in `REQUIRED_JOINTS` must have a source, else `RetargetError` lists the BVH joints that
could not be mapped; with `strict=True` any BVH joint the table does not know is an error too.

**Rest-pose alignment.** The BVH rests in its own pose (zero rotations: its OFFSETs; or a chosen
frame; by default chosen from the poses alone, whatever the names, see `choose_rest`: a T- or
A-pose first frame, left out of the animation, as in the CMU files; else the zero rotations
when they are a human reference pose; else the clip's most neutral frame), our skin in another
(an A-pose). For a mapped bone i driven by BVH joint b, let
`d_b` be the BVH bone's rest direction (from b to the BVH joint driving our bone's tail child,
or to b's End Site for a leaf) and `d_i` ours (tail - head), and `A_i` the smallest rotation
taking `d_b` to `d_i`. Each frame our segment's world rotation *relative to its rest pose* is

    D_i(t) = G_b(t) · G_b(rest)^-1 · A_i^-1

with G the BVH joints' world rotations. Then D_i(t) d_i = G_b(t) G_b(rest)^-1 d_b, which is
exactly the BVH bone's world direction at t: directions match, and the twist about the bone is
the BVH's own (a vector perpendicular to the BVH bone at rest, carried to our rest pose by A_i,
turns with our bone as the BVH's turns with its bone). The other candidate,
R_ours(t) = R_bvh(t) · R_bvh(rest)^-1 · R_ours(rest) without A, keeps directions only where the
two rest poses agree: it would carry the T-pose vs A-pose difference into every frame.
The neck's two bones (`ALIGN_CHAINS`) take alignments between the chest's and the head's: the
lower neck a third of the way from the chest's A to the head's, the upper neck two thirds. Our
neck keeps its own curve under a head that turns as the BVH's does: the two necks hold their
heads differently at rest (the CMU neck's bones lean back, MakeHuman's upper neck leans forward
under the head), and bone by bone that difference became two opposite kinks in every frame,
31 degrees at the neck's base and 40 at the skull on the CMU walk (john), for a chest-to-head
turn of 9. The head, as every other bone, takes its own.
Where a bone has no direction in one skeleton (the CMU Hips, Spine1 and hands have zero length
in the BVH), A_i is its parent's (the root's: identity), so the joint's local rotation is
transferred as it is. Since G_b(rest) is a pose of the clip itself, a constant change of a
joint's axes (G_b -> G_b Q_b) cancels in G_b(t) G_b(rest)^-1: the file's convention of joint
axes, zero pose and channel layout does not change the result.

**Root.** Lengths are ours (bone directions from the BVH, bone lengths from our skeleton). The
root translation is scaled by the leg-length ratio s = (our thigh + shin) / (the BVH's), averaged
over both legs: the midpoint of our two hip joints (UpLeg heads) follows s times the BVH's, with
the horizontal start moved to our rest position (so the clip starts where our skeleton stands);
heights are scaled too, not shifted (`sim.grounding` then puts the feet on the floor). The
hips' position comes from the BVH's forward kinematics, so whichever joint carries the motion
(the root, or the hips below a static extra root) moves them. A BVH in which neither the hips
nor any joint above them has position channels that change plays in place: our root stays at
its rest position and only rotates (`in_place`).

Everything is NumPy over frames and joints; units and up axis come from `scenes.bvh`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenes.bvh import FrameClock, Motion, frame_range, read_bvh
from scenes.errors import InputError
from scenes.skeleton import Skeleton
from sim.name_maps import BUILTIN_TABLES, NameTable, builtin_table, load_user_mapping, user_table

#: Our joints that must have a BVH source.
REQUIRED_JOINTS: tuple[str, ...] = (
    "Hips",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "LeftArm",
    "LeftForeArm",
    "RightArm",
    "RightForeArm",
)
#: Bones shorter than this have no direction, metres.
MIN_DIRECTION_LENGTH = 1e-3
#: A child's head within this distance of a bone's tail makes it the bone's "tail child", m.
TAIL_CHILD_TOLERANCE = 1e-4
#: Runs of our bones whose alignments lie between their parent's and their end's
#: (`_align_chains`): the neck's two bones. Their split differs between skeletons: the CMU
#: neck's two bones lean 5 and 7.5 degrees back at rest, MakeHuman's lower neck stands upright
#: and its upper neck leans 34 degrees forward. Bone by bone, the upper neck turned 41 degrees
#: against the lower one in every frame and the neck vertebrae came into the mouth (max walk
#: 2.9 mm beyond rest). Aligned as one (the BVH's base-to-head direction), the kinks moved to
#: the neck's ends (31 and 40 degrees on the CMU walk), where the upper vertebrae pushed into
#: the mouth's inner wall (john walk sharp folds 0.65 %, 0.25 of them there; LBS 0.45 %).
#: Between the chest's and the head's: 3 degrees at each of the three joints; john walk
#: 0.40 % (LBS 0.37 %), max walk 0.61 -> 0.46 % (LBS 0.47 %).
ALIGN_CHAINS: tuple[tuple[str, ...], ...] = (("Neck", "Neck1"),)


class RetargetError(InputError):
    """A BVH skeleton that cannot be mapped onto ours (lists the unmapped names)."""


@dataclass(frozen=True)
class JointMapping:
    """Result of mapping BVH joint names onto our skeleton.

    Attributes:
        scheme: the table used (``cmu``, ``mixamo``, ``poser``, ``user``).
        sources: (J_ours,) int BVH joint index driving each of our joints, -1 for none.
        unmapped: BVH joint names the table does not know (in file order).
        ignored: BVH joint names the table knows and deliberately drops (or duplicates).
    """

    scheme: str
    sources: np.ndarray
    unmapped: tuple[str, ...]
    ignored: tuple[str, ...]


def _apply_table(
    table: NameTable, bvh_names: tuple[str, ...], our_names: tuple[str, ...]
) -> JointMapping:
    index = {n: i for i, n in enumerate(our_names)}
    sources = np.full(len(our_names), -1, dtype=np.int64)
    unmapped, ignored = [], []
    for b, name in enumerate(bvh_names):
        known, target = table.lookup(name)
        if not known:
            unmapped.append(name)
        elif target is None or target not in index or sources[index[target]] >= 0:
            ignored.append(name)
        else:
            sources[index[target]] = b
    return JointMapping(table.name, sources, tuple(unmapped), tuple(ignored))


def _as_table(mapping: str | Path | dict | NameTable) -> NameTable:
    if isinstance(mapping, NameTable):
        return mapping
    if isinstance(mapping, dict):
        return user_table(mapping)
    text = str(mapping)
    if text in {t.name for t in BUILTIN_TABLES}:
        return builtin_table(text)
    return load_user_mapping(mapping)


def map_joint_names(
    motion: Motion,
    skeleton: Skeleton,
    mapping: str | Path | dict | NameTable | None = None,
    strict: bool = False,
) -> JointMapping:
    """Map `motion`'s joints onto `skeleton`'s (module docstring).

    Args:
        mapping: None (best built-in table), a built-in table name, a JSON file path, a dict
            {BVH name: our name or None} or a `NameTable`.
        strict: fail on any BVH joint the table does not know.

    Raises:
        RetargetError: a required joint has no source, the sources contradict the hierarchy,
            or (strict) unknown BVH joints; the message lists the unmapped BVH names.
    """
    names = motion.joint_names
    if mapping is None:
        candidates = [_apply_table(t, names, skeleton.names) for t in BUILTIN_TABLES]
        result = max(candidates, key=lambda m: int((m.sources >= 0).sum()))
    else:
        result = _apply_table(_as_table(mapping), names, skeleton.names)
    missing = [
        n for n in REQUIRED_JOINTS if n in skeleton.names and result.sources[skeleton.index(n)] < 0
    ]
    if missing or (strict and result.unmapped):
        what = f"our joints {', '.join(missing)} have no source; " if missing else ""
        listed = ", ".join(result.unmapped) if result.unmapped else "(none)"
        raise RetargetError(
            f"{motion.source}: cannot map the BVH skeleton onto cmu_mb with the "
            f"{result.scheme!r} name table: {what}unmapped BVH joints: {listed}"
        )
    _check_hierarchy(motion, skeleton, result)
    return result


def _check_hierarchy(motion: Motion, skeleton: Skeleton, mapping: JointMapping) -> None:
    """Each mapped joint's nearest mapped ancestor must map to a BVH ancestor of its source."""
    src = mapping.sources
    for j, p in enumerate(skeleton.parents):
        if src[j] < 0:
            continue
        a = p
        while a >= 0 and src[a] < 0:
            a = skeleton.parents[a]
        if a < 0:
            continue
        b = int(motion.parents[src[j]])
        while b >= 0 and b != src[a]:
            b = int(motion.parents[b])
        if b < 0:
            raise RetargetError(
                f"{motion.source}: BVH joint {motion.joint_names[src[j]]!r} (our "
                f"{skeleton.names[j]!r}) is not below {motion.joint_names[src[a]]!r} (our "
                f"{skeleton.names[a]!r}); the name mapping contradicts the hierarchy"
            )


@dataclass(frozen=True, eq=False)
class RetargetedMotion(FrameClock):
    """A motion on our skeleton: per frame, each segment's world rotation relative to its rest
    pose and the root position.

    Attributes:
        skeleton: our rest skeleton (J joints, metres, canonical).
        deltas: (F, J, 3, 3) world rotation of each segment relative to its rest orientation:
            a point x of segment j at rest moves to positions[f, j] + deltas[f, j] @ (x - head_j).
        root_positions: (F, 3) world position of our root joint, metres.
        frame_time: seconds per frame (the BVH's).
        source: the BVH's name.
        mapping: how the BVH's joints were mapped.
        alignments: (J, 3, 3) rest alignment A_i (BVH rest direction -> ours).
        direction_joint: (J,) BVH child joint whose direction our bone follows, -1 if none.
        direction_end: (J,) BVH End Site index our (leaf) bone follows, -1 if none.
        chains: the runs of `ALIGN_CHAINS` aligned together (our joint indices): their bones'
            alignments lie between the run's parent's and its end's (`_align_chains`), so no
            bone of a run follows the BVH's direction of its own.
        scale: root translation scale (leg-length ratio).
        in_place: True when no position channel at or above the BVH's hips moves.
        rest_frame: the BVH rest used: a frame index, or None for zero rotations.
        lead_in: frames at the start that are the file's reference pose, not animation (played
            from frame `lead_in` by default).
        rest_how: how the rest was chosen, one line.
    """

    skeleton: Skeleton
    deltas: np.ndarray
    root_positions: np.ndarray
    frame_time: float
    source: str
    mapping: JointMapping
    alignments: np.ndarray
    direction_joint: np.ndarray
    direction_end: np.ndarray
    chains: tuple[tuple[int, ...], ...]
    scale: float
    in_place: bool
    rest_frame: int | None = None
    lead_in: int = 0
    rest_how: str = ""
    _positions: np.ndarray | None = field(default=None, repr=False)

    @property
    def n_frames(self) -> int:
        """F."""
        return int(self.deltas.shape[0])

    @property
    def chained(self) -> np.ndarray:
        """(J,) bool: our bone is in a run aligned together (`chains`)."""
        mask = np.zeros(len(self.direction_joint), dtype=bool)
        for run in self.chains:
            mask[list(run)] = True
        return mask

    @property
    def aligned(self) -> np.ndarray:
        """(J,) bool: our bone follows a BVH direction of its own (`direction_joint/end`), not
        as part of a run (`chained`)."""
        return ((self.direction_joint >= 0) | (self.direction_end >= 0)) & ~self.chained

    def positions(self) -> np.ndarray:
        """(F, J, 3) world position of every joint head, metres (our bone lengths)."""
        if self._positions is None:
            rel = _chain_positions(self.skeleton, self.deltas)
            object.__setattr__(self, "_positions", rel + self.root_positions[:, None, :])
        return self._positions

    def replaced(self, **changes) -> RetargetedMotion:
        """A copy with the given fields replaced (e.g. `root_positions`, `deltas`); the joint
        positions are computed again from them."""
        return dataclasses.replace(self, **changes, _positions=None)

    def slice(self, start: int, stop: int | None = None) -> RetargetedMotion:
        """Frames [start, stop) (negative indices count from the end); InputError if empty."""
        a, b = frame_range(start, stop, self.n_frames, self.source)
        return dataclasses.replace(
            self,
            deltas=self.deltas[a:b],
            root_positions=self.root_positions[a:b],
            _positions=None if self._positions is None else self._positions[a:b],
        )

    def resample(self, fps: float) -> RetargetedMotion:
        """The motion at `fps` frames per second over the same time span: frame k at time
        k / fps from this motion's first frame, rotations by slerp and root positions linearly
        between the two nearest frames (the last frame at or before the clip's end).

        Raises InputError for a rate that is not a positive number.
        """
        from scipy.spatial.transform import Rotation

        from sim.drive import _sample

        if not (isinstance(fps, int | float) and np.isfinite(fps) and fps > 0):
            raise InputError(f"fps: expected a positive number of frames per second, got {fps!r}")
        span = (self.n_frames - 1) * self.frame_time
        count = int(np.floor(span * fps + 1e-6)) + 1
        u = np.arange(count) / fps / self.frame_time
        frames, joints = self.deltas.shape[:2]
        quats = Rotation.from_matrix(self.deltas.reshape(-1, 3, 3)).as_quat()
        root, q = _sample(
            np.repeat(self.root_positions[:, None], joints, axis=1),
            quats.reshape(frames, joints, 4),
            u,
        )
        deltas = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(count, joints, 3, 3)
        return dataclasses.replace(
            self,
            deltas=deltas,
            root_positions=root[:, 0],
            frame_time=1.0 / float(fps),
            lead_in=0,
            _positions=None,
        )

    def body_rotations(self, rest_rotations: np.ndarray) -> np.ndarray:
        """(F, J, 3, 3) world orientation of body frames whose rest orientations are given."""
        return self.deltas @ rest_rotations


def _chain_positions(skeleton: Skeleton, deltas: np.ndarray) -> np.ndarray:
    """(F, J, 3) joint positions relative to the root for world deltas (F, J, 3, 3)."""
    out = np.zeros(deltas.shape[:2] + (3,))
    heads = skeleton.heads
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            out[:, j] = out[:, p] + deltas[:, p] @ (heads[j] - heads[p])
    return out


def minimal_rotation(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(3, 3) smallest rotation taking direction u to direction v (both non-zero)."""
    u = u / np.linalg.norm(u)
    v = v / np.linalg.norm(v)
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(np.dot(u, v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # Opposite directions: half a turn about any axis perpendicular to u.
        helper = np.eye(3)[int(np.argmin(np.abs(u)))]
        axis = np.cross(u, helper)
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = axis / s
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)


def _bvh_rest(motion: Motion, rest_frame: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest joint positions (J, 3), world rotations (J, 3, 3), End Site positions (E, 3)."""
    if rest_frame is None:
        rot = np.broadcast_to(np.eye(3), (motion.n_joints, 3, 3)).copy()
        return motion.rest_positions(), rot, motion.rest_end_site_positions()
    if not 0 <= rest_frame < motion.n_frames:
        raise InputError(
            f"{motion.source}: rest frame {rest_frame} is outside the clip's {motion.n_frames} "
            "frames"
        )
    one = motion.slice(rest_frame, rest_frame + 1)
    pos, rot = one.forward_kinematics()
    return pos[0], rot[0], one.end_site_positions()[0]


#: Limb bones scored by the reference-pose test: (our joint, our child, kind).
_POSE_BONES: tuple[tuple[str, str, str], ...] = (
    ("LeftUpLeg", "LeftLeg", "leg"),
    ("LeftLeg", "LeftFoot", "leg"),
    ("RightUpLeg", "RightLeg", "leg"),
    ("RightLeg", "RightFoot", "leg"),
    ("LeftArm", "LeftForeArm", "left arm"),
    ("LeftForeArm", "LeftHand", "left arm"),
    ("RightArm", "RightForeArm", "right arm"),
    ("RightForeArm", "RightHand", "right arm"),
)
#: Arm elevation in the body's frontal plane accepted as a T- or A-pose, degrees (0: T-pose,
#: negative: arms down).
ARM_ELEVATION_DEG = (-55.0, 5.0)
#: Mean deviation (degrees) of the limb bones from a T-/A-pose under which a pose is taken as
#: a reference (rest) pose. A walk's most neutral frame scores about 30 (arms hanging down);
#: the CMU T-pose frames 0.5, their zero-rotation pose (legs splayed) 10.
REFERENCE_POSE_DEG = 15.0


def pose_score(motion: Motion, skeleton: Skeleton, sources: np.ndarray, rest) -> float:
    """Mean deviation in degrees of the limb bones of BVH pose `rest` (a frame index, or None
    for zero rotations) from a reference pose: legs straight down, arms straight out sideways
    between a T-pose and an A-pose (`ARM_ELEVATION_DEG`), in the body's own frame (sideways is
    the line through the hips, made horizontal), so the facing direction does not matter;
    inf when too few limbs are mapped."""
    pos, _, _ = _bvh_rest(motion, rest)
    return float(_pose_scores(pos[None], skeleton, sources)[0])


def _pose_scores(pos: np.ndarray, skeleton: Skeleton, sources: np.ndarray) -> np.ndarray:
    """`pose_score` of BVH joint positions (F, J, 3): (F,) degrees."""
    hips = [sources[skeleton.index(n)] for n in ("LeftUpLeg", "RightUpLeg")]
    frames = len(pos)
    if min(hips) < 0:
        return np.full(frames, np.inf)
    side = pos[:, hips[0]] - pos[:, hips[1]]
    side[:, 2] = 0.0
    norm = np.linalg.norm(side, axis=1, keepdims=True)
    side = np.where(norm > 1e-9, side / np.maximum(norm, 1e-12), [1.0, 0.0, 0.0])
    up = np.array([0.0, 0.0, 1.0])
    forward = np.cross(up, side)
    total, count = np.zeros(frames), 0
    lo, hi = np.radians(ARM_ELEVATION_DEG)
    for bone, child, kind in _POSE_BONES:
        b, c = sources[skeleton.index(bone)], sources[skeleton.index(child)]
        if b < 0 or c < 0:
            continue
        d = pos[:, c] - pos[:, b]
        length = np.linalg.norm(d, axis=1)
        if not (length > MIN_DIRECTION_LENGTH).all():
            continue
        d = d / length[:, None]
        if kind == "leg":
            dev = np.arccos(np.clip(-d[:, 2], -1.0, 1.0))
        else:
            lateral = np.einsum("fa,fa->f", d, side) * (1.0 if kind == "left arm" else -1.0)
            front = np.einsum("fa,fa->f", d, forward)
            elevation = np.arctan2(d[:, 2], lateral)
            dev = np.abs(np.arcsin(np.clip(front, -1.0, 1.0))) + np.maximum(
                0.0, np.maximum(lo - elevation, elevation - hi)
            )
        total += dev
        count += 1
    if count < 4:
        return np.full(frames, np.inf)
    return np.degrees(total / count)


@dataclass(frozen=True)
class RestChoice:
    """The BVH rest pose picked by `choose_rest`.

    Attributes:
        frame: the rest pose's frame, or None for zero rotations (the OFFSETs).
        lead_in: frames at the start that are a reference pose, left out of the animation.
        how: one line for the summary.
        from_motion: no reference pose in the file: `frame` is only the clip's most neutral
            pose, so the root is also turned to match the hips there (`_root_alignment`).
    """

    frame: int | None
    lead_in: int
    how: str
    from_motion: bool = False


def choose_rest(motion: Motion, skeleton: Skeleton, sources: np.ndarray) -> RestChoice:
    """The BVH rest pose for `rest_frame="auto"`, from the poses alone (`pose_score`):

    1. frame 0 when it is a reference (T- or A-) pose and at least as close to one as the zero
       rotations: it is then left out of the animation (the CMU files' T-pose frame; a
       Poser-style file's);
    2. else the zero-rotation pose when it is a reference pose (Mixamo-style files);
    3. else (no human rest pose in the file: a zero pose with every bone along X, no T-pose
       frame) the clip's frame closest to one: directions are matched there, and the twist
       about each bone is the one the motion shows in that frame.

    Only the twist about each bone depends on this choice (directions always match), and a
    twist is carried over relative to the BVH's rest: the rest should be a neutral pose.
    """
    zero = pose_score(motion, skeleton, sources, None)
    first = pose_score(motion, skeleton, sources, 0)
    if first <= REFERENCE_POSE_DEG and first <= zero and motion.n_frames > 1:
        return RestChoice(0, 1, f"frame 0 is a reference pose ({first:.1f} deg off), left out")
    if zero <= REFERENCE_POSE_DEG:
        return RestChoice(None, 0, f"zero rotations ({zero:.1f} deg off a reference pose)")
    pos, _ = motion.forward_kinematics()
    scores = _pose_scores(pos, skeleton, sources)
    best = int(np.argmin(scores))
    return RestChoice(
        best,
        0,
        from_motion=True,
        how=f"no reference pose in the file (zero rotations {zero:.0f} deg off, frame 0 "
        f"{first:.0f} deg off): bone directions matched on frame {best}, the most neutral "
        f"({scores[best]:.0f} deg off); hip line matched",
    )


def _root_alignment(skeleton: Skeleton, src: np.ndarray, rest_pos: np.ndarray) -> np.ndarray:
    """A for our root when the BVH rest is not a reference pose: the smallest rotation taking
    the BVH's hip line (right hip -> left hip) in that pose to ours, so our pelvis there has the
    clip's heading and sideways tilt and our rest's forward tilt (identity when a hip is
    unmapped)."""
    hips = [skeleton.index(n) for n in ("LeftUpLeg", "RightUpLeg")]
    if min(src[hips]) < 0:
        return np.eye(3)
    theirs = rest_pos[src[hips[0]]] - rest_pos[src[hips[1]]]
    ours = skeleton.heads[hips[0]] - skeleton.heads[hips[1]]
    return minimal_rotation(theirs, ours)


def choose_rest_frame(motion: Motion, skeleton: Skeleton, sources: np.ndarray) -> int | None:
    """`choose_rest(...).frame`."""
    return choose_rest(motion, skeleton, sources).frame


def _leg_length(points: np.ndarray, hip: int, knee: int, ankle: int) -> float:
    return float(
        np.linalg.norm(points[knee] - points[hip]) + np.linalg.norm(points[ankle] - points[knee])
    )


def retarget(
    motion: Motion,
    skeleton: Skeleton,
    mapping: str | Path | dict | NameTable | None = None,
    *,
    strict: bool = False,
    rest_frame: int | str | None = "auto",
    root_scale: float | None = None,
) -> RetargetedMotion:
    """Retarget `motion` onto `skeleton` (module docstring).

    Args:
        motion: a parsed BVH (canonical frame, metres: `scenes.bvh.read_bvh`).
        skeleton: our rest skeleton.
        mapping: joint-name mapping, see `map_joint_names`.
        strict: fail on BVH joints the name table does not know.
        rest_frame: BVH frame taken as its rest pose; None = zero rotations (the OFFSETs);
            "auto" = whichever of the two is closer to a T-pose (`choose_rest_frame`). Retarget
            the whole clip and slice the result (`RetargetedMotion.slice`, `load_motion`) so
            that a clip's rest does not depend on the frames kept.
        root_scale: override the leg-length ratio.

    Returns:
        The `RetargetedMotion` (same frame count and frame time as `motion`).
    """
    m = map_joint_names(motion, skeleton, mapping, strict)
    src = m.sources
    if rest_frame == "auto":
        choice = choose_rest(motion, skeleton, src)
    elif rest_frame is None or rest_frame == "none":
        choice = RestChoice(None, 0, "zero rotations (as asked)")
    elif isinstance(rest_frame, str):
        raise InputError(f"rest_frame must be a frame index, 'none' or 'auto', got {rest_frame!r}")
    else:
        rest_frame = int(rest_frame)
        lead = 1 if rest_frame == 0 and motion.n_frames > 1 else 0
        choice = RestChoice(
            rest_frame, lead, f"frame {rest_frame} (as asked)" + (", left out" if lead else "")
        )
    rest_frame = choice.frame
    rest_pos, rest_rot, rest_end = _bvh_rest(motion, rest_frame)
    count = len(skeleton.names)
    bones = skeleton.bone_vectors
    bone_len = np.linalg.norm(bones, axis=1)
    children: list[list[int]] = [[] for _ in range(count)]
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            children[p].append(j)
    bvh_children: list[list[int]] = [[] for _ in motion.joint_names]
    for b, p in enumerate(motion.parents):
        if p >= 0:
            bvh_children[p].append(b)
    bvh_ends: list[list[int]] = [[] for _ in motion.joint_names]
    for e, p in enumerate(motion.end_site_parents):
        bvh_ends[p].append(e)

    direction_joint = np.full(count, -1, dtype=np.int64)
    direction_end = np.full(count, -1, dtype=np.int64)
    align = np.empty((count, 3, 3))
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            align[j] = align[p]
        else:
            align[j] = _root_alignment(skeleton, src, rest_pos) if choice.from_motion else np.eye(3)
        b = src[j]
        if b < 0 or bone_len[j] < MIN_DIRECTION_LENGTH:
            continue
        target = None
        tail_children = [
            c
            for c in children[j]
            if np.linalg.norm(skeleton.heads[c] - skeleton.tails[j]) < TAIL_CHILD_TOLERANCE
        ]
        for c in tail_children:
            if src[c] >= 0 and motion.parents[src[c]] == b:
                target = ("joint", int(src[c]))
                break
        if target is None and not tail_children:
            if len(bvh_ends[b]) == 1 and not bvh_children[b]:
                target = ("end", bvh_ends[b][0])
        if target is None:
            cands = [("joint", c) for c in bvh_children[b]] + [("end", e) for e in bvh_ends[b]]
            if len(cands) == 1:
                target = cands[0]
        if target is None:
            continue
        kind, k = target
        d_bvh = (rest_pos[k] if kind == "joint" else rest_end[k]) - rest_pos[b]
        if np.linalg.norm(d_bvh) < MIN_DIRECTION_LENGTH:
            continue
        align[j] = minimal_rotation(d_bvh, bones[j])
        if kind == "joint":
            direction_joint[j] = k
        else:
            direction_end[j] = k

    chained = _align_chains(skeleton, src, rest_pos, direction_joint, direction_end, align)
    _, world = motion.forward_kinematics()
    frames = motion.n_frames
    deltas = np.empty((frames, count, 3, 3))
    for j, p in enumerate(skeleton.parents):
        b = src[j]
        if b >= 0:
            deltas[:, j] = world[:, b] @ (rest_rot[b].T @ align[j].T)
        elif p >= 0:
            deltas[:, j] = deltas[:, p]
        else:
            deltas[:, j] = np.eye(3)

    root_positions, scale, in_place = _root_path(
        motion, skeleton, src, deltas, rest_pos, root_scale
    )
    return RetargetedMotion(
        skeleton=skeleton,
        deltas=deltas,
        root_positions=root_positions,
        frame_time=float(motion.frame_time),
        source=motion.source,
        mapping=m,
        alignments=align,
        direction_joint=direction_joint,
        direction_end=direction_end,
        chains=chained,
        scale=scale,
        in_place=in_place,
        rest_frame=rest_frame,
        lead_in=choice.lead_in,
        rest_how=choice.how,
    )


def _align_chains(
    skeleton, src, rest_pos, direction_joint, direction_end, align
) -> tuple[tuple[int, ...], ...]:
    """In place: every run of `ALIGN_CHAINS` whose bones all follow a BVH joint takes the
    alignments between its parent's and its end's (the run's last bone's child that has its
    own direction): bone k of n turns (k + 1) / (n + 1) of the way from the one to the other
    (`slerp_alignment`). Where the run has no such parent or end, its bones take one alignment,
    the smallest rotation from the BVH's rest direction over the run (its first bone's joint to
    its last bone's direction joint) to ours (first head -> last tail). Returns the runs so
    aligned, as our joint indices."""
    index = {n: i for i, n in enumerate(skeleton.names)}
    parents = np.asarray(skeleton.parents)
    done = []
    for chain in ALIGN_CHAINS:
        ids = tuple(index[n] for n in chain if n in index)
        if len(ids) != len(chain) or any(direction_joint[j] < 0 for j in ids):
            continue
        parent = int(parents[ids[0]])
        ends = [
            int(c)
            for c in np.flatnonzero(parents == ids[-1])
            if src[c] >= 0 and (direction_joint[c] >= 0 or direction_end[c] >= 0)
        ]
        if parent >= 0 and ends:
            for k, j in enumerate(ids):
                align[j] = slerp_alignment(align[parent], align[ends[0]], (k + 1) / (len(ids) + 1))
            done.append(ids)
            continue
        d_bvh = rest_pos[direction_joint[ids[-1]]] - rest_pos[src[ids[0]]]
        d_ours = skeleton.tails[ids[-1]] - skeleton.heads[ids[0]]
        if min(np.linalg.norm(d_bvh), np.linalg.norm(d_ours)) < MIN_DIRECTION_LENGTH:
            continue
        align[list(ids)] = minimal_rotation(d_bvh, d_ours)
        done.append(ids)
    return tuple(done)


def slerp_alignment(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """The rotation (3, 3) a share t in [0, 1] of the way from rotation a to rotation b (each
    (3, 3)), along the shortest arc: a exp(t log(a^T b))."""
    from scipy.spatial.transform import Rotation

    step = Rotation.from_matrix(a.T @ b).as_rotvec()
    return a @ Rotation.from_rotvec(t * step).as_matrix()


def _root_path(
    motion: Motion,
    skeleton: Skeleton,
    src: np.ndarray,
    deltas: np.ndarray,
    bvh_rest: np.ndarray,
    root_scale: float | None,
) -> tuple[np.ndarray, float, bool]:
    """Root positions (F, 3), the scale used, and whether the clip plays in place."""
    legs = [
        tuple(skeleton.index(f"{side}{part}") for part in ("UpLeg", "Leg", "Foot"))
        for side in ("Left", "Right")
    ]
    ours = np.mean([_leg_length(skeleton.heads, *leg) for leg in legs])
    theirs = np.mean([_leg_length(bvh_rest, *(src[k] for k in leg)) for leg in legs])
    if not theirs > 0.0:
        raise RetargetError(f"{motion.source}: the BVH's legs have zero length")
    scale = float(ours / theirs) if root_scale is None else float(root_scale)
    frames = motion.n_frames
    root = skeleton.parents.tolist().index(-1)
    hips = [leg[0] for leg in legs]
    bvh_pos, _ = motion.forward_kinematics()
    if not _translates(motion, int(src[skeleton.index("Hips")])):
        return np.broadcast_to(skeleton.heads[root], (frames, 3)).copy(), scale, True
    bvh_centre = bvh_pos[:, [src[h] for h in hips]].mean(axis=1)
    our_centre_rest = skeleton.heads[hips].mean(axis=0)
    target = scale * bvh_centre
    target[:, :2] += our_centre_rest[:2] - target[0, :2]
    rel = _chain_positions(skeleton, deltas)[:, hips].mean(axis=1)
    return target - rel, scale, False


def _translates(motion: Motion, joint: int) -> bool:
    """Whether `joint` or one of its BVH ancestors has position channels that change over the
    clip (a static extra root above the hips carries no motion: the hips' own channels do)."""
    values = motion.values
    starts = np.concatenate([[0], np.cumsum([len(c) for c in motion.channels])])
    j = joint
    while j >= 0:
        for k, name in enumerate(motion.channels[j]):
            if name.endswith("position") and np.ptp(values[:, starts[j] + k]) > 1e-9:
                return True
        j = int(motion.parents[j])
    return False


def load_motion(
    path: str | Path,
    skeleton: Skeleton,
    *,
    unit: str | float = "auto",
    up: str = "Y",
    frames: tuple[int, int | None] | None = None,
    mapping: str | Path | dict | NameTable | None = None,
    strict: bool = False,
    rest_frame: int | str | None = "auto",
) -> RetargetedMotion:
    """Read a BVH file, retarget the whole clip onto `skeleton`, then keep frames [a, b)."""
    motion = read_bvh(path, unit=unit, up=up)
    moved = retarget(motion, skeleton, mapping, strict=strict, rest_frame=rest_frame)
    return moved if frames is None else moved.slice(*frames)
