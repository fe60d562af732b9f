"""Writing BVH files, and rewriting a clip in another studio's convention (for testing that
the retargeting does not depend on conventions).

`format_bvh` writes a hierarchy and its channel values as BVH text (Y up, as most tools
expect). `convert_clip` rewrites a parsed `scenes.bvh.Motion` so that the same world motion
(every joint's position, every bone's direction and twist) is written in another convention:

- other joint names (`rename`);
- every joint's axes turned by a constant rotation of its own (`axes_seed`: random, seeded),
  so that the zero-rotation pose is nothing like a human (every OFFSET along its parent's X
  axis: `bones_along_x`);
- position channels on every joint (`positions_everywhere`), or none at all, not even on the
  root (`root_positions=False`: the clip plays in place);
- an extra static root above the original one (`extra_root`);
- another Euler order and unit;
- every `step`-th frame (120 fps -> 30 fps with step 4), keeping frame 0 (the CMU files'
  T-pose) as the first frame when `keep_first` is set.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from scenes.bvh import Motion

# Canonical (Z up) = C @ file (Y up): (x, y, z)_file -> (x, -z, y).
_C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def format_bvh(
    names: Sequence[str],
    parents: Sequence[int],
    offsets: np.ndarray,
    channels: Sequence[Sequence[str]],
    values: np.ndarray,
    frame_time: float,
    end_sites: dict[int, list[np.ndarray]] | None = None,
) -> str:
    """BVH text for joints in depth-first order (parents before children, the root first).

    Args:
        names, parents: J joint names and parent indices (-1 for the root).
        offsets: (J, 3) OFFSETs in file units and axes.
        channels: per joint, its channel names ("Xposition", ..., "Zrotation").
        values: (F, C) channel values, columns in the order of `channels` flattened.
        frame_time: seconds per frame.
        end_sites: joint index -> list of (3,) End Site offsets.
    """
    end_sites = end_sites or {}
    children: list[list[int]] = [[] for _ in names]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{v:.6f}' for v in offsets[j])}")
        lines.append(f"{pad}  CHANNELS {len(channels[j])} {' '.join(channels[j])}".rstrip())
        for c in children[j]:
            emit(c, depth + 1)
        for e in end_sites.get(j, []):
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET {' '.join(f'{v:.6f}' for v in e)}")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    lines += ["MOTION", f"Frames: {len(values)}", f"Frame Time: {frame_time:.8f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    return "\n".join(lines) + "\n"


def _random_rotations(count: int, seed: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(count, random_state=seed).as_matrix()


def convert_clip(
    motion: Motion,
    *,
    rename: dict[str, str] | None = None,
    axes_seed: int | None = 7,
    bones_along_x: bool = True,
    positions_everywhere: bool = True,
    root_positions: bool = True,
    extra_root: str | None = "Reference",
    euler_order: str = "ZXY",
    unit_m: float = 0.01,
    step: int = 1,
    keep_first: bool = True,
) -> str:
    """`motion` rewritten in another convention (module docstring), as Y-up BVH text.

    The world motion is the same up to rounding: joint positions to 1e-6 file units, angles to
    1e-6 degrees.
    """
    from scipy.spatial.transform import Rotation

    rename = rename or {}
    pos, rot = motion.forward_kinematics()  # canonical, metres
    frames = (
        [0, *range(1, motion.n_frames, step)]
        if keep_first
        else list(range(0, motion.n_frames, step))
    )
    pos, rot = pos[frames], rot[frames]
    count = motion.n_joints
    q = (
        _random_rotations(count, axes_seed)
        if axes_seed is not None
        else np.broadcast_to(np.eye(3), (count, 3, 3))
    )
    world = rot @ q  # the new joint frames
    shift = 1 if extra_root else 0
    names = ([extra_root] if extra_root else []) + [rename.get(n, n) for n in motion.joint_names]
    parents = ([-1] if extra_root else []) + [
        (int(p) + shift) if p >= 0 else (0 if extra_root else -1) for p in motion.parents
    ]
    n_frames = len(frames)
    local_r = np.empty((n_frames, count, 3, 3))
    local_t = np.empty((n_frames, count, 3))
    for j, p in enumerate(motion.parents):
        if p < 0:
            local_r[:, j] = world[:, j]
            local_t[:, j] = pos[:, j]
        else:
            pr = np.swapaxes(world[:, p], -1, -2)
            local_r[:, j] = pr @ world[:, j]
            local_t[:, j] = np.einsum("fab,fb->fa", pr, pos[:, j] - pos[:, p])
    # To the file's axes (Y up) and unit.
    file_r = _C.T @ local_r @ _C
    file_t = np.einsum("ab,fjb->fja", _C.T, local_t) / unit_m
    pos_names = ["Xposition", "Yposition", "Zposition"]
    rot_names = [f"{a}rotation" for a in euler_order]
    channels: list[list[str]] = []
    columns: list[np.ndarray] = []
    offsets = np.zeros((len(names), 3))
    if extra_root:
        channels.append(pos_names + rot_names)
        columns.append(np.zeros((n_frames, 6)))
    for j, p in enumerate(motion.parents):
        has_pos = positions_everywhere or (p < 0 and root_positions)
        if p < 0 and not root_positions:
            has_pos = False
        rest_t = file_t[0, j]
        if bones_along_x and has_pos:
            offsets[j + shift] = [np.linalg.norm(rest_t), 0.0, 0.0]
        else:
            offsets[j + shift] = rest_t
        if p < 0 and not has_pos:
            offsets[j + shift] = file_t[0, j]
        euler = Rotation.from_matrix(file_r[:, j]).as_euler(euler_order, degrees=True)
        chans = (pos_names if has_pos else []) + rot_names
        channels.append(chans)
        columns.append(np.concatenate([file_t[:, j], euler], axis=1) if has_pos else euler)
    end_sites: dict[int, list[np.ndarray]] = {}
    for e, p in enumerate(motion.end_site_parents):
        local = q[p].T @ motion.end_site_offsets[e]  # metres, in the new joint frame
        end_sites.setdefault(int(p) + shift, []).append(_C.T @ local / unit_m)
    return format_bvh(
        names,
        parents,
        offsets,
        channels,
        np.concatenate(columns, axis=1),
        motion.frame_time * step,
        end_sites,
    )


#: CMU joint names -> Poser / DAZ-style names (`sim.name_maps` "poser" table).
POSER_NAMES: dict[str, str] = {
    "Hips": "hip",
    "LowerBack": "pelvis",
    "Spine": "abdomen",
    "Spine1": "chest",
    "Neck": "neck",
    "Neck1": "neckUpper",
    "Head": "head",
    **{
        f"{side}{cmu}": f"{s}{poser}"
        for side, s in (("Left", "l"), ("Right", "r"))
        for cmu, poser in (
            ("Shoulder", "Collar"),
            ("Arm", "Shldr"),
            ("ForeArm", "ForeArm"),
            ("Hand", "Hand"),
            ("FingerBase", "Carpal1"),
            ("HandIndex1", "Index1"),
            ("UpLeg", "Thigh"),
            ("Leg", "Shin"),
            ("Foot", "Foot"),
            ("ToeBase", "Toe"),
        )
    },
    "LHipJoint": "lButtock",
    "RHipJoint": "rButtock",
    "LThumb": "lThumb1",
    "RThumb": "rThumb1",
}

#: Presets of `convert_clip`: "poser" (Poser names, no position channels at all, the file's
#: own axes and OFFSETs, T-pose first frame, 120 fps) and "studio" (Poser names, every joint's
#: axes turned and every bone along X at zero rotation, positions on every joint, a static
#: extra root, 30 fps, T-pose first frame: play it with `studio_mapping`).
STYLES: dict[str, dict] = {
    "poser": {
        "rename": POSER_NAMES,
        "axes_seed": None,
        "bones_along_x": False,
        "positions_everywhere": False,
        "root_positions": False,
        "extra_root": None,
        "euler_order": "ZXY",
        "unit_m": 0.0254,
        "step": 1,
    },
    "studio": {
        "rename": POSER_NAMES,
        "axes_seed": 7,
        "bones_along_x": True,
        "positions_everywhere": True,
        "root_positions": True,
        "extra_root": "Reference",
        "euler_order": "YXZ",
        "unit_m": 0.01,
        "step": 4,
    },
}


def studio_mapping(rename: dict[str, str] = POSER_NAMES, extra_root: str = "Reference") -> dict:
    """The `--mapping` of a converted clip: each new name -> the CMU joint it came from (the
    cmu_mb names), the extra root ignored."""
    from scenes.skeleton import JOINT_NAMES

    out: dict[str, str | None] = {extra_root: None}
    for cmu, new in rename.items():
        out[new] = cmu if cmu in JOINT_NAMES else None
    return out


def main(argv: list[str] | None = None) -> int:
    """`python -m scenes.bvh_convert IN.bvh OUT.bvh --style poser|studio [--mapping OUT.json]`."""
    import argparse
    import json

    from scenes.bvh import read_bvh
    from scenes.errors import InputError

    parser = argparse.ArgumentParser(description="Rewrite a CMU BVH clip in another convention.")
    parser.add_argument("input")
    parser.add_argument("output")
    parser.add_argument("--style", choices=sorted(STYLES), default="studio")
    parser.add_argument("--mapping", help="also write the joint-name mapping (JSON) here")
    args = parser.parse_args(argv)
    try:
        motion = read_bvh(args.input)
    except InputError as exc:
        print(f"error: {exc}")
        return 2
    from scenes.atomic import write_text_atomic

    write_text_atomic(args.output, convert_clip(motion, **STYLES[args.style]))
    if args.mapping:
        write_text_atomic(args.mapping, json.dumps(studio_mapping(), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
