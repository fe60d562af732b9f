"""Range of motion: pose a fitted body through the extremes of its major joints and measure it.

Every pose is a list of joint turns (joint, axis in rest world axes, angle), composed by
`sim.deformer.forward_kinematics`; the angles are measured from the rest pose, except the knee
and elbow flexion, which are the angle between the two bones. Single-joint poses turn the left
side; the combinations (sit, squat, lunge, arms overhead) turn both sides. In the stage each
pose ramps from rest to its extreme over `ramp` frames and holds there for one frame; the
metrics and close-ups are taken at the extreme.

The metrics per pose (ours, usd-core LBS and DQS with the skin's weights, same motion):
`sim.layer_metrics` (muscles and bones outside the skin, self-intersection, sharp folds) and
the RMS edge strain.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from exports.contact_sheet import contact_sheet, write_png
from exports.render import SceneMesh, frame_camera, prepare_scene, render
from exports.usd_static import (
    BONE_COLOR,
    SKIN_COLOR,
    StageStatic,
    muscle_faces,
    muscle_group_color,
    points_per_muscle,
)
from exports.usd_writer import UsdAnimationWriter
from scenes.errors import InputError
from sim.app.frame_loop import check_frame, write_state
from sim.articulated import articulated_from_fitted
from sim.baselines import BASELINES, axis_angle_matrix, skinner_for
from sim.deformer import Deformer, SimParams, forward_kinematics
from sim.layer_metrics import layer_meter_for
from sim.metrics import edge_strain

#: Frames from rest to a pose's extreme in the stage.
RAMP_FRAMES = 8
#: Stage frame rate of the range-of-motion animation.
ROM_FPS = 24.0

FRONT = (0.0, -1.0, 0.0)
BACK = (0.0, 1.0, 0.0)
UP = (0.0, 0.0, 1.0)
DOWN = (0.0, 0.0, -1.0)


@dataclass(frozen=True)
class Turn:
    """One joint turn: `joint` (cmu_mb name) swings its bone `degrees` toward `toward` (a world
    direction at rest), or with `about` set, turns about that world axis (a twist when it is the
    bone itself: "bone"). `between`: `degrees` is the final angle between the parent's bone and
    this one (elbow, knee flexion) rather than a turn from rest."""

    joint: str
    degrees: float
    toward: tuple[float, float, float] | None = None
    about: tuple[float, float, float] | str | None = None
    between: bool = False


@dataclass(frozen=True)
class Pose:
    """A named pose: its turns, the joint the close-up looks at and from where."""

    name: str
    turns: tuple[Turn, ...]
    focus: str
    view: str = "left"


def _both(turn: Turn) -> tuple[Turn, Turn]:
    """The turn on the left and mirrored on the right (Left* -> Right*, x flipped)."""

    def mirror(v):
        if v is None or isinstance(v, str):
            return v
        return (-v[0], v[1], v[2])

    # An axis given with `toward` gets its sign from `toward` (`turn_axis_angle`).
    right = Turn(
        turn.joint.replace("Left", "Right"),
        turn.degrees,
        mirror(turn.toward),
        mirror(turn.about),
        turn.between,
    )
    return turn, right


LEFT_OUT = (1.0, 0.0, 0.0)
ROM_POSES: tuple[Pose, ...] = (
    Pose("hip_flexion_110", (Turn("LeftUpLeg", 110, FRONT),), "LeftUpLeg", "left"),
    Pose("hip_abduction_45", (Turn("LeftUpLeg", 45, LEFT_OUT),), "LeftUpLeg", "front"),
    Pose("knee_flexion_140", (Turn("LeftLeg", 140, BACK, between=True),), "LeftLeg", "left"),
    Pose("ankle_dorsiflexion_20", (Turn("LeftFoot", 20, UP),), "LeftFoot", "left"),
    Pose("ankle_plantarflexion_45", (Turn("LeftFoot", 45, DOWN),), "LeftFoot", "left"),
    Pose(
        "shoulder_abduction_170",
        (Turn("LeftArm", 170, UP, about=(0.0, -1.0, 0.0)),),
        "LeftArm",
        "front",
    ),
    Pose(
        "shoulder_flexion_170",
        (Turn("LeftArm", 170, FRONT, about=(-1.0, 0.0, 0.0)),),
        "LeftArm",
        "left",
    ),
    Pose(
        "elbow_flexion_145", (Turn("LeftForeArm", 145, FRONT, between=True),), "LeftForeArm", "left"
    ),
    Pose("forearm_pronation_80", (Turn("LeftHand", 80, about="bone"),), "LeftHand", "left"),
    Pose("forearm_supination_80", (Turn("LeftHand", -80, about="bone"),), "LeftHand", "left"),
    Pose("wrist_flexion_70", (Turn("LeftHand", 70, FRONT),), "LeftHand", "left"),
    Pose("wrist_extension_70", (Turn("LeftHand", 70, BACK),), "LeftHand", "left"),
    Pose(
        "trunk_flexion_60",
        (Turn("LowerBack", 30, FRONT), Turn("Spine", 20, FRONT), Turn("Spine1", 10, FRONT)),
        "Spine",
        "left",
    ),
    Pose(
        "trunk_side_bend_30",
        (Turn("LowerBack", 15, LEFT_OUT), Turn("Spine", 10, LEFT_OUT), Turn("Spine1", 5, LEFT_OUT)),
        "Spine",
        "front",
    ),
    Pose(
        "trunk_twist_40",
        (
            Turn("LowerBack", 15, about=UP),
            Turn("Spine", 15, about=UP),
            Turn("Spine1", 10, about=UP),
        ),
        "Spine1",
        "front",
    ),
    Pose("neck_flexion_40", (Turn("Neck", 25, FRONT), Turn("Head", 15, FRONT)), "Neck", "left"),
    Pose("neck_extension_40", (Turn("Neck", 25, BACK), Turn("Head", 15, BACK)), "Neck", "left"),
    Pose(
        "neck_rotation_60",
        (Turn("Neck", 35, about=UP), Turn("Head", 25, about=UP)),
        "Neck",
        "front",
    ),
    Pose(
        "sit",
        (*_both(Turn("LeftUpLeg", 90, FRONT)), *_both(Turn("LeftLeg", 90, BACK, between=True))),
        "LeftUpLeg",
        "left",
    ),
    Pose(
        "squat",
        (
            *_both(Turn("LeftUpLeg", 110, FRONT)),
            *_both(Turn("LeftLeg", 140, BACK, between=True)),
            *_both(Turn("LeftFoot", 20, UP)),
        ),
        "LeftLeg",
        "left",
    ),
    Pose(
        "lunge",
        (
            Turn("LeftUpLeg", 100, FRONT),
            Turn("LeftLeg", 100, BACK, between=True),
            Turn("RightUpLeg", 20, BACK),
        ),
        "Hips",
        "left",
    ),
    Pose(
        "arms_overhead", _both(Turn("LeftArm", 170, UP, about=(0.0, -1.0, 0.0))), "LeftArm", "front"
    ),
)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def turn_axis_angle(skeleton, turn: Turn) -> tuple[np.ndarray, float]:
    """(axis (3,), angle radians) of one `Turn` on the rest `skeleton`."""
    j = skeleton.index(turn.joint)
    bone = _unit(skeleton.tails[j] - skeleton.heads[j])
    angle = np.radians(turn.degrees)
    if isinstance(turn.about, str):
        return bone, angle
    if turn.about is not None:
        axis = _unit(turn.about)
        if turn.toward is not None:  # the sign that swings the bone toward `toward`
            if np.cross(axis, bone) @ np.asarray(turn.toward) < 0:
                axis = -axis
        return axis, angle
    toward = np.asarray(turn.toward, dtype=np.float64)
    if turn.between:
        parent = _unit(skeleton.tails[skeleton.parents[j]] - skeleton.heads[skeleton.parents[j]])
        rest = float(np.arccos(np.clip(parent @ bone, -1.0, 1.0)))
        axis = np.cross(parent, bone)
        if np.linalg.norm(axis) < 1e-6 or np.cross(axis, bone) @ toward < 0:
            axis = np.cross(bone, toward)
            rest = 0.0
        return _unit(axis), angle - rest
    axis = np.cross(bone, toward)
    if np.linalg.norm(axis) < 1e-6:  # the bone already points that way: any perpendicular
        axis = np.cross(bone, (1.0, 0.0, 0.0))
    return _unit(axis), angle


def pose_motion(skeleton, pose: Pose, share: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Segment motions (R (J, 3, 3), t (J, 3)) of `pose` at `share` of its angles (0 = rest)."""

    local = np.tile(np.eye(3), (len(skeleton.names), 1, 1))
    for turn in pose.turns:
        axis, angle = turn_axis_angle(skeleton, turn)
        j = skeleton.index(turn.joint)
        local[j] = axis_angle_matrix(axis, share * angle) @ local[j]
    return forward_kinematics(skeleton.parents, skeleton.heads, local)


def pose_names() -> list[str]:
    """Names of the built-in range-of-motion poses, in order."""
    return [p.name for p in ROM_POSES]


def select_poses(names: str | None) -> list[Pose]:
    """The poses named in a comma list ("all" or None: every pose); InputError for others."""

    if names is None or names.strip() in ("", "all"):
        return list(ROM_POSES)
    by_name = {p.name: p for p in ROM_POSES}
    out = []
    for name in (n.strip() for n in names.split(",")):
        if name not in by_name:
            raise InputError(
                f"--poses: unknown pose {name!r}; expected some of {', '.join(by_name)}"
            )
        out.append(by_name[name])
    return out


#: Side of the box a close-up frames around its joint, metres.
CLOSEUP_SIZE = 0.36
#: Close-up pixels (each of ours and LBS).
CLOSEUP_PIXELS = 420
#: Methods compared at every pose.
ROM_METHODS = ("anatomorph", "lbs", "dqs")


@dataclass
class RomResult:
    """A range-of-motion run: the stage, one row per pose (its extreme frame and, per method in
    `ROM_METHODS`, the per-frame layer metrics of `sim.layer_metrics.LayerMeter` plus
    strain_rms), the worst over all poses per method, the close-up pictures and timings (s)."""

    output: str
    rows: list
    worst: dict
    pictures: list
    seconds: dict


def closeup_meshes(model, skin, muscle_points, rotations, translations, n_around: int):
    """Opaque skin, muscles (coloured by group) and bones of one frame, for a close-up."""

    m, s = np.asarray(model.slice_centres).shape[:2]
    per = points_per_muscle(s, n_around)
    one = muscle_faces(s, n_around)
    faces = (one[None] + (per * np.arange(m))[:, None, None]).reshape(-1, 3)
    colors = np.array([muscle_group_color(g) for g in model.muscle_groups], dtype=np.float32)
    face_colors = np.repeat(colors, len(one), axis=0)
    offsets = np.asarray(model.bone_vertex_offsets, dtype=np.int64)
    seg = np.repeat(np.asarray(model.bone_segments, dtype=np.int64), np.diff(offsets))
    bones = np.einsum("nij,nj->ni", rotations[seg], model.bone_vertices) + translations[seg]
    return [
        SceneMesh(np.asarray(muscle_points, np.float64), faces, face_colors, 1.0, "muscles"),
        SceneMesh(bones, model.bone_faces, BONE_COLOR, 1.0, "bones"),
        SceneMesh(np.asarray(skin, np.float64), model.skin_faces, SKIN_COLOR, 1.0, "skin"),
    ]


def closeup(model, pose: Pose, skins: dict, muscles: dict, rotations, translations, n_around):
    """(H, W, 3) uint8: ours beside LBS at the pose's extreme, opaque skin, the same camera on
    the moved centre of the pose's focus joint."""

    j = model.skeleton.index(pose.focus)
    centre = rotations[j] @ model.skeleton.heads[j] + translations[j]
    box = np.array([centre - CLOSEUP_SIZE / 2, centre + CLOSEUP_SIZE / 2])
    camera = frame_camera(box, pose.view, CLOSEUP_PIXELS, CLOSEUP_PIXELS, elevation_deg=10.0)
    images = []
    for method in ("anatomorph", "lbs"):
        meshes = closeup_meshes(
            model, skins[method], muscles[method], rotations, translations, n_around
        )
        images.append(render(prepare_scene(meshes), camera).image)
    labels = ["anatomorph", "linear blend skinning (usd-core, the skin's weights)"]
    return contact_sheet(images, labels, 2, title=f"{model.name}: {pose.name.replace('_', ' ')}")


def run_rom(
    model,
    output,
    *,
    params=None,
    poses=None,
    pictures=None,
    ramp: int = RAMP_FRAMES,
    device: str = "cpu",
    progress=None,
) -> RomResult:
    """Pose `model` through `poses` (default `ROM_POSES`), write the stage `output` (each pose
    ramps up from rest over `ramp` frames and back), measure every pose's extreme for ours, LBS
    and DQS, and with `pictures` (a folder) write a close-up PNG per pose there.
    `progress(done, total)` after each pose."""

    clock = time.perf_counter()
    params = (params or SimParams()).validate()
    poses = list(poses or ROM_POSES)
    art = articulated_from_fitted(model)
    static = StageStatic.from_fitted(model, rest_rotations=art.rest_rotations)
    ours = Deformer(model, params, device=device, n_around=static.n_around)
    plain = Deformer(model, replace(params, press_muscles=False), n_around=static.n_around)
    skinners = {name: skinner_for(model, name) for name in BASELINES}
    meters = {m: layer_meter_for(model, device, static.n_around) for m in ROM_METHODS}
    rest = np.asarray(model.skin_vertices, dtype=np.float64)
    info = {"rom_poses": [p.name for p in poses], "sim_params": asdict(params), "ramp": ramp}
    seconds = {"setup": time.perf_counter() - clock}
    rows, written = [], []
    frame = 0
    folder = None if pictures is None else Path(pictures)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    with UsdAnimationWriter(
        output, fps=ROM_FPS, static=static, start_frame=0, metadata=info
    ) as writer:
        for index, pose in enumerate(poses):
            shares = [k / ramp for k in range(ramp + 1)] + [
                k / ramp for k in range(ramp - 1, -1, -1)
            ]
            extreme_state = None
            for k, share in enumerate(shares):
                rot, trans = pose_motion(model.skeleton, pose, share)
                state = ours.step(rot, trans)
                check_frame(state, frame, model)
                write_state(writer, static, frame, state)
                if k == ramp:
                    extreme_state, extreme_frame, motion = state, frame, (rot, trans)
                frame += 1
            rot, trans = motion
            skins = {"anatomorph": extreme_state.skin_points}
            skins.update({m: s.skin(rot, trans) for m, s in skinners.items()})
            unpressed = plain.step(rot, trans).muscle_points
            muscles = {m: unpressed for m in ROM_METHODS}
            muscles["anatomorph"] = extreme_state.muscle_points
            row = {"pose": pose.name, "frame": extreme_frame}
            for m in ROM_METHODS:
                meters[m].add(skins[m], muscles[m], rot, trans, extreme_frame)
                values = dict(meters[m].frames[-1])
                values["strain_rms"] = edge_strain(skins[m], rest, model.skin_faces)["rms"]
                row[m] = values
            rows.append(row)
            if folder is not None:
                picture = closeup(model, pose, skins, muscles, rot, trans, static.n_around)
                written.append(str(write_png(folder / f"{pose.name}.png", picture)))
            if progress is not None:
                progress(index + 1, len(poses))
    seconds["total"] = time.perf_counter() - clock
    worst = {m: meters[m].result() for m in ROM_METHODS}
    return RomResult(str(output), rows, worst, written, seconds)


def rom_table(result: RomResult) -> str:
    """The per-pose metrics of ours, LBS and DQS as a text table."""
    head = (
        f"{'pose':24s} {'method':10s} {'muscles out':>11s} {'deepest':>9s} {'bones':>8s}"
        f" {'self-int':>8s} {'folds':>7s} {'strain':>7s}"
    )
    lines = [head]
    for row in result.rows:
        for m in ROM_METHODS:
            v = row[m]
            lines.append(
                f"{row['pose'] if m == 'anatomorph' else '':24s} {m:10s}"
                f" {v['muscle_outside_share'] * 100:10.2f}%"
                f" {v['muscle_outside_max'] * 1000:6.1f} mm"
                f" {v['bone_outside_excess_max'] * 1000:5.1f} mm {v['self_intersections']:8d}"
                f" {v['sharp_fold_share'] * 100:6.2f}% {v['strain_rms']:7.3f}"
            )
    return "\n".join(lines)
