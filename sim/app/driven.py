"""A clip driven on a fitted model: which frames of the clip ('A:B'), the drive (kinematic or
tracked, `sim.drive`) on the floor (`sim.grounding`), and the segment motions every deformation
of the clip plays (`DrivenClip`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scenes.errors import InputError
from sim.articulated import articulated_from_fitted
from sim.drive import drive
from sim.grounding import ground_motion


def parse_frames(text: str | None, n_frames: int) -> tuple[int, int]:
    """'A:B' (either side may be empty) -> (a, b) within a clip of `n_frames`; InputError
    otherwise."""
    if not text:
        return 0, n_frames
    a_text, sep, b_text = text.partition(":")
    try:
        a = int(a_text) if a_text.strip() else 0
        b = int(b_text) if sep and b_text.strip() else (n_frames if sep else a + 1)
    except ValueError:
        raise InputError(f"--frames {text!r}: expected A:B with whole numbers") from None
    check_frame_range(a, b, n_frames, f"--frames {text}")
    return a, b


def check_frame_range(a: int, b: int, n_frames: int, where: str) -> None:
    """InputError unless 0 <= a < b <= n_frames, saying which way [a, b) is wrong."""
    if a == b:
        raise InputError(f"{where}: empty range (A:B takes frames A to B-1; B must exceed A)")
    if a > b:
        raise InputError(f"{where}: reversed range (A:B takes frames A to B-1; B must exceed A)")
    if not (0 <= a and b <= n_frames):
        raise InputError(
            f"{where}: outside the clip, which has frames 0..{n_frames - 1} "
            f"(A:B takes frames A to B-1)"
        )


def resolve_frames(motion, frames: str | tuple[int, int] | None) -> tuple[int, int]:
    """Clip frames [a, b) of a `sim.retarget.RetargetedMotion` as `sim.app.animate.animate` plays
    them: 'A:B' text or a pair; None = the whole clip without its lead-in (frame 0 when it is
    the file's reference T- or A-pose, `sim.retarget.choose_rest`)."""
    n = motion.n_frames
    if isinstance(frames, tuple | list):
        a, b = int(frames[0]), int(frames[1])
        check_frame_range(a, b, n, f"frames {a}:{b}")
        return a, b
    a, b = parse_frames(frames, n)
    if frames is None and n > motion.lead_in:
        a = motion.lead_in
    return a, b


def segment_motion(transforms, rest_rotations: np.ndarray, rest_heads: np.ndarray):
    """Rigid motion of every segment from its rest pose, from world body frames.

    Returns rotations (F, J, 3, 3) and translations (F, J, 3) with p_world = R p_rest + t."""
    m = transforms.skinning_matrices(rest_rotations, rest_heads)
    return m[..., :3, :3], m[..., :3, 3]


@dataclass(frozen=True, eq=False)
class DrivenClip:
    """A clip driven once on a fitted model: what every run of a sweep deforms.

    Attributes:
        rotations: (F, J, 3, 3), translations: (F, J, 3) segment motions from rest (metres):
            a rest point p of segment j is at R p + t.
        rest_rotations: (J, 3, 3) the segments' rest body frames (for USD bone transforms).
        first_frame: clip frame of row 0.  fps: frames per second.  mode: the drive mode.
        grounding: what `sim.grounding.ground_motion` did (JSON-ready; empty when not grounded).
        support: (F,) bool frames where a foot carries the body (None when not grounded).
    """

    rotations: np.ndarray
    translations: np.ndarray
    rest_rotations: np.ndarray
    first_frame: int
    fps: float
    mode: str
    grounding: dict = field(default_factory=dict)
    support: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return len(self.rotations)


def drive_clip(
    model, moved, mode: str = "kinematic", first_frame: int = 0, ground: bool = True
) -> DrivenClip:
    """Drive the retargeted clip slice `moved` on `model` (`sim.drive.drive`) and return the
    segment motions (`segment_motion`). With `ground`, the clip is first put on the
    floor (`sim.grounding.ground_motion`: a vertical shift per frame)."""
    grounding, support = {}, None
    if ground:
        moved, grounding, support = ground_motion(
            moved, model.skin_vertices, model.lbs_indices, model.lbs_weights
        )
    art = articulated_from_fitted(model)
    transforms = drive(art, moved, mode=mode, first_frame=first_frame)
    rot, trans = segment_motion(transforms, art.rest_rotations, model.joint_heads)
    fps = float(moved.fps)
    if abs(fps - round(fps)) < 0.01:
        fps = float(round(fps))  # CMU files store 0.0083333 s, meaning 120 fps
    return DrivenClip(
        rotations=np.ascontiguousarray(rot, dtype=np.float64),
        translations=np.ascontiguousarray(trans, dtype=np.float64),
        rest_rotations=np.asarray(art.rest_rotations, dtype=np.float64),
        first_frame=int(first_frame),
        fps=fps,
        mode=mode,
        grounding=grounding,
        support=support,
    )
