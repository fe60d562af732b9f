"""Per-frame cost of the articulated-body drive (for `anatomorph bench`).

`bench_drive()` builds the articulated body of a built-in body, retargets a BVH clip onto it and
times the two drive modes; every figure is the median over `repeats` runs, in milliseconds per
mocap frame (wall clock, `time.perf_counter`). The CMU clips' frame 0 is a T-pose the converter
added in front of the motion; it is skipped by default (`skip_first=True`) so the tracked run
measures the walk, not a jump from the T-pose.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

from scenes.body import builtin_body
from scenes.bvh import read_bvh
from scenes.mocap import WALK
from sim.articulated import articulated_from_body
from sim.drive import drive_kinematic, drive_tracked
from sim.retarget import retarget

#: Targets from the issue (ms per mocap frame on the reference machine).
TARGET_MS_PER_FRAME = {"kinematic": 0.2, "tracked": 5.0}

_DEFAULT_CLIP = WALK


def bench_drive(
    body: str = "john",
    motion: str | Path | None = None,
    frames: tuple[int, int | None] | None = None,
    repeats: int = 3,
    skip_first: bool = True,
) -> dict:
    """Time build, retarget, kinematic and tracked drive on one clip.

    Args:
        body: built-in body name.
        motion: BVH path (default: the CMU walk clip in scenes/mocap).
        frames: optional frame range [a, b) of the clip (after skipping the first frame).
        repeats: runs per figure; medians are reported.
        skip_first: drop frame 0 (the CMU converter's T-pose).

    Returns:
        A JSON-ready dict: ``n_frames``, ``fps``, ``build_s`` (articulated body),
        ``retarget_ms_per_frame``, ``kinematic_ms_per_frame``, ``tracked_ms_per_frame``,
        ``tracked_substeps``, ``targets_ms_per_frame`` and ``meets_targets``.
    """

    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    skin = builtin_body(body)
    path = Path(motion) if motion is not None else _DEFAULT_CLIP
    clip = read_bvh(path)
    first = 1 if skip_first and clip.n_frames > 1 else 0
    a, b = (0, None) if frames is None else frames
    a += first
    b = None if b is None else b + first
    count = len(range(clip.n_frames)[a:b])

    def timed(fn) -> tuple[float, object]:
        t0 = time.perf_counter()
        out = fn()
        return time.perf_counter() - t0, out

    build_s, art = timed(lambda: articulated_from_body(skin))
    retarget_t, kin_t, tracked_t = [], [], []
    substeps = 0
    model = art.compile()
    for _ in range(repeats):
        # The whole clip is retargeted (its rest pose is the clip's), then sliced.
        t, moved = timed(lambda: retarget(clip, skin.skeleton).slice(a, b))
        retarget_t.append(t)
        t, _ = timed(lambda m=moved: drive_kinematic(art, m, model))
        kin_t.append(t)
        t, out = timed(lambda m=moved: drive_tracked(art, m))
        tracked_t.append(t)
        substeps = int(out.info["substeps"])
    per_frame = {
        "retarget": 1e3 * statistics.median(retarget_t) / count,
        "kinematic": 1e3 * statistics.median(kin_t) / count,
        "tracked": 1e3 * statistics.median(tracked_t) / count,
    }
    return {
        "body": body,
        "motion": path.name,
        "n_frames": count,
        "fps": clip.fps,
        "frames": [a, a + count],
        "repeats": repeats,
        "build_s": build_s,
        "retarget_ms_per_frame": per_frame["retarget"],
        "kinematic_ms_per_frame": per_frame["kinematic"],
        "tracked_ms_per_frame": per_frame["tracked"],
        "tracked_substeps": substeps,
        "targets_ms_per_frame": dict(TARGET_MS_PER_FRAME),
        "meets_targets": all(per_frame[k] <= v for k, v in TARGET_MS_PER_FRAME.items()),
    }
