"""Per-frame deformation of a fitted model: `SimParams`, `Deformer`, `DeformState`.

The kinds of objects stay apart, as mujoco_warp's Model and Data and Newton's Model, State and
Control do: the static deformation model (`sim.deform_model.DeformModel`, built once from the
`FittedModel`, its `Anchors` and the build options of `SimParams`), the per-frame data
(`sim.deform_data.DeformData`: the buffers a frame writes and the history inertia and the
muscle press carry), the step parameters (the other fields of `SimParams`) and each frame's
result (`DeformState`). `Deformer` builds the model and the data and runs the recorded frame
(`sim.deform_frame`).

Input of a frame: every segment's rigid motion from its rest pose, p_world = R_j p_rest + t_j
(rotations (J, 3, 3), translations (J, 3), metres). A frame runs the kernels of
`sim.deform_kernels` in order:

1. action lines: sites move with their segments, with virtual wrap sites where a line crosses
   a joint (`sim.deform_model.wrap_sites`); slice frames by parallel transport, with a share
   of the insertion's twist spread along the line;
2. bulging: slice areas scaled by a belly profile so that each muscle keeps its rest volume
   (times `bulge_gain`);
3. anchoring: every skin vertex from its hexahedra and segments (`fitting.anchoring`); the
   segments in `sim.deform_model.TWIST_CHILDREN` spread their child's twist along their
   length, as the forearm turns with the hand;
4. smoothing: the skin is held off the kneecaps by its rest clearance (`bone_clearance`), and
   the anchored skin's offsets from the skin's own linear blend skinning are smoothed
   (`offset_smoothing`): the muscle bulges stay, the crinkles between vertices that follow
   different muscle parts go; the skin over the thigh and the shank muscles is smoothed
   further (`leg_offset_smoothing`);
5. `iterations` Jacobi relaxations of the edge and anchor springs (plus inertia if asked), each
   over the vertices it can move (`sim.relax_active`); the edge springs pull but never push,
   since a spring that pushes buckles the skin on the inside of a bend;
6. volume restoration around the limb joints (`sim.deform_model.joint_regions`,
   `VOLUME_JOINTS`), beyond the paper: rigid pieces hinged at a joint centre lose volume inside
   the bend, so each joint region's deficit is given back as a smooth offset along the skin
   normals, smoothed over six rings (`sim.deform_frame.VOLUME_DIRECTION_STEPS`: in a crease the
   two sides' own normals face each other);
7. the kneecap clearance again on the relaxed skin, then the bone press
   (`sim.press_kernels.bone_press_requests`): every bone vertex near the rest skin keeps the
   skin's closest face outside it by its rest depth (at most 1 mm), so no bone comes through
   where the skin slides over it (the trochanters, the shoulder blades, the spine); each push
   reaches the next ring of vertices at half its height (`spread_push`), so the skin bends
   over the bone rather than creasing round one face;
8. the muscle press (`sim.press_kernels`): the muscle surfaces are built from the bulged
   slices and kept under the skin, under the planes of the skin that covered them at rest and
   of the skin nearest to them now.

Why the muscle parts that span a joint are not anchored to and why the twist is spread: on
john at 120 degrees of flexion (material volume within 10 cm of the joint, as
`tests/test_deformer.py` measures it) anchoring to them collapses the elbow and the knee as
LBS does, and a 90 degree wrist twist without the spreading keeps 0.71 of the wrist's
cross-section. The figures now: elbow 0.932, knee 1.102, wrist 1.049 (usd-core LBS 0.842,
0.785, 0.522). The wrap sites keep the muscles themselves from cutting through bent joints.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields

import numpy as np

from fitting.resample import BELLY_PROFILES as _PROFILES
from scenes.errors import InputError
from sim.deform_data import DeformData
from sim.deform_frame import record_frame
from sim.deform_model import BUILD_OPTIONS, DeformModel, build_key

#: The slice area profiles of a muscle belly (`fitting.resample.BELLY_PROFILES`).
BELLY_PROFILES = tuple(_PROFILES)


@dataclass(frozen=True)
class SimParams:
    """The deformation's parameters (SI units; stiffnesses are relative weights).

    Two kinds. Build options shape the static `sim.deform_model.DeformModel` and are fixed once
    a `Deformer` is built (`sim.deform_model.BUILD_OPTIONS`): iterations (the vertex sets of
    each iteration), curve_samples (the spline buffers), wrap_distance (the wrap sites),
    belly_profile (the belly table), volume_radius (the joint regions), offset_smoothing (the
    smoothed vertex set), bone_clearance (the bone planes and their clearances) and
    muscle_clearance (the press planes' clearances). The others are step parameters:
    edge_stiffness, anchor_stiffness, bulge_gain, damping, inertia, twist_share,
    bone_twist_share, volume_restore, min_area_scale, offset_limit, leg_offset_smoothing and
    press_muscles. The frame's launches are recorded with their values baked in, so setting
    `Deformer.params` records the frame again for the next step. Inertia and bone_twist_share
    also decide, with `skip_rigid`, which vertices the relaxation may skip: switching either
    between 0 and a positive value there is a build change too.

    Attributes:
        edge_stiffness: weight of each skin edge spring in the Jacobi update (>= 0).
        anchor_stiffness: weight of the anchor spring pulling a vertex to its anchored point
            (> 0).
        iterations: Jacobi relaxation iterations per frame (>= 0; 0: the anchored skin).
        bulge_gain: share of the volume-keeping area change applied to the slices (0: slices
            keep their rest areas, 1: each muscle's lofted volume stays its rest volume).
        damping: fraction of the previous frame's velocity lost per frame, in [0, 1].
        inertia: weight of the inertial prediction previous + (1 - damping) (previous - before)
            (>= 0; 0: no secondary motion, the result depends on this frame only).
        twist_share: share in [0, 1] of the insertion segment's twist spread along each action
            line (0: pure parallel transport from the origin).
        bone_twist_share: share in [0, 1] of a `TWIST_CHILDREN` child's twist (about the
            segment's rest axis) that its parent segment's points take, growing linearly from
            the segment's head (0) to its tail (1); 0: bone anchors and sites purely rigid.
        belly_profile: how the area change is distributed along a muscle ("sine" or
            "uniform").
        curve_samples: samples per site span of the action-line spline (>= 1).
        wrap_distance: a joint whose centre lies within this distance (m) of an action-line
            span crossing it gets a virtual wrap site (`wrap_sites`); 0: none.
        volume_restore: share in [0, 1] of each joint region's skin volume deficit given back
            by a smooth normal offset after the relaxation (`joint_regions`); 0: off.
        volume_radius: radius (m) of the joint regions.
        min_area_scale: smallest slice area scale a stretched muscle may reach, in (0, 1].
        offset_smoothing: Jacobi steps (>= 0) of Laplacian smoothing of the anchored skin's
            offsets from the skin's own linear blend skinning before the relaxation: the
            anatomy's bulges and joint shapes are smooth, the crinkles where neighbouring
            vertices follow different muscle parts are not (0: the anchored skin as it is).
        leg_offset_smoothing: further Jacobi steps (>= 0) of that smoothing, after the
            offset_smoothing steps and over the skin of the thighs and the shanks that is
            anchored to a muscle (`sim.deform_model.LEG_SMOOTHING_SEGMENTS`): their big
            muscles' parts pull neighbouring vertices apart into folds in a deep bend (0: none;
            nothing without offset_smoothing).
        offset_limit: longest offset (m, > 0) of the anchored skin from its linear blend
            skinning that the smoothing takes (a longer one is shortened to it): a muscle part
            whose action line cuts across a deep bend no longer drags the skin through the limb.
        bone_clearance: least distance (m, >= 0) the skin keeps from the kneecaps, at most what
            it had at rest (`sim.press_kernels.bone_clearance`). Negative: off, with the bone
            press (`sim.deform_model.BONE_PRESS_CLEARANCE`: every bone keeps the skin outside
            it by its rest depth, at most 1 mm).
        press_muscles: keep the muscles under the skin (`sim.press_kernels`): each muscle
            surface point stays at least its clearance below the tangent planes of the skin
            vertices above it at rest and of the skin vertex nearest to it now (tracked from
            frame to frame, with the skin's BVH where the skin has slid away).
        muscle_clearance: that clearance (m, >= 0): a point's depth below the skin at rest,
            at most this much (a point outside the skin at rest gets this much).
    """

    # 1 rather than 0.3: stiffer edges bring the skin's RMS edge strain on the CMU walk below
    # usd-core LBS's while the skin stays within a few millimetres of its anchors and the
    # joint volumes hold (`tests/test_deformer.py`).
    edge_stiffness: float = 1.0
    anchor_stiffness: float = 1.0
    iterations: int = 10
    bulge_gain: float = 1.0
    damping: float = 0.1
    inertia: float = 0.0
    twist_share: float = 1.0
    bone_twist_share: float = 1.0
    belly_profile: str = "sine"
    curve_samples: int = 4
    wrap_distance: float = 0.1
    volume_restore: float = 1.0
    volume_radius: float = 0.13
    min_area_scale: float = 0.1
    offset_smoothing: int = 8
    # 16: max's squat 0.94 -> 0.79 % of sharp folds, its sit 0.63 -> 0.44 (LBS 0.54, 0.44),
    # john's walk 0.55 -> 0.53 %, the joint figures as they were (32 measured the same). The
    # pelvis's skin too did more for max's squat (0.74 %) but raised mary's walk's folds
    # (0.64 -> 0.69 %); the upper arms too let john's arm bone 2.9 mm out with the arms
    # overhead (2.2), and all muscle-anchored skin max's shoulder blade 5 mm out.
    leg_offset_smoothing: int = 16
    # 10 cm: john's squat tore the thigh open over the femur (8.3 mm of bone out) where the
    # skin followed the rectus femoris and the tensor fasciae latae 6-15 cm away from its
    # skinning (1.4 mm with the limit). Shorter limits cut offsets the anatomy needs: at 3 cm
    # the mouth's inner wall, which follows the neck rather than its painted head, let the
    # neck vertebrae 3.5 mm into john's mouth in the walk (1.2 mm); at 5 and 7 cm max's
    # shoulder blade came 6.1 and 3.4 mm out with the arm raised forward 170 degrees.
    offset_limit: float = 0.1
    bone_clearance: float = 0.005
    press_muscles: bool = True
    muscle_clearance: float = 0.003

    def validate(self) -> SimParams:
        """Raise InputError naming the first bad field; return self."""

        def number(name: str, lo: float, lo_open: bool, hi: float | None = None) -> None:
            value = getattr(self, name)
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            ok = ok and np.isfinite(value) and (value > lo if lo_open else value >= lo)
            ok = ok and (hi is None or value <= hi)
            if not ok:
                rng = f"{'>' if lo_open else '>='} {lo}" + (f" and <= {hi}" if hi else "")
                raise InputError(f"sim parameter {name}: expected a number {rng}, got {value!r}")

        number("edge_stiffness", 0.0, False)
        number("anchor_stiffness", 0.0, True)
        if not (isinstance(self.iterations, int) and 0 <= self.iterations <= 10000):
            raise InputError(
                "sim parameter iterations: expected an integer in 0..10000, "
                f"got {self.iterations!r}"
            )
        number("bulge_gain", 0.0, False)
        number("damping", 0.0, False, 1.0)
        number("inertia", 0.0, False)
        number("twist_share", 0.0, False, 1.0)
        number("bone_twist_share", 0.0, False, 1.0)
        if self.belly_profile not in BELLY_PROFILES:
            raise InputError(
                f"sim parameter belly_profile: expected one of {', '.join(BELLY_PROFILES)}, "
                f"got {self.belly_profile!r}"
            )
        if not (isinstance(self.curve_samples, int) and 1 <= self.curve_samples <= 64):
            raise InputError(
                "sim parameter curve_samples: expected an integer in 1..64, "
                f"got {self.curve_samples!r}"
            )
        number("wrap_distance", 0.0, False)
        number("volume_restore", 0.0, False, 1.0)
        number("volume_radius", 0.0, True)
        number("min_area_scale", 0.0, True, 1.0)
        if not (isinstance(self.offset_smoothing, int) and 0 <= self.offset_smoothing <= 1000):
            raise InputError(
                "sim parameter offset_smoothing: expected an integer in 0..1000, "
                f"got {self.offset_smoothing!r}"
            )
        if not (
            isinstance(self.leg_offset_smoothing, int) and 0 <= self.leg_offset_smoothing <= 1000
        ):
            raise InputError(
                "sim parameter leg_offset_smoothing: expected an integer in 0..1000, "
                f"got {self.leg_offset_smoothing!r}"
            )
        if not isinstance(self.press_muscles, bool):
            raise InputError(
                f"sim parameter press_muscles: expected true or false, got {self.press_muscles!r}"
            )
        number("muscle_clearance", 0.0, False)
        number("offset_limit", 0.0, True)
        if not (
            isinstance(self.bone_clearance, int | float)
            and not isinstance(self.bone_clearance, bool)
            and np.isfinite(self.bone_clearance)
        ):
            raise InputError(
                f"sim parameter bone_clearance: expected a number, got {self.bone_clearance!r}"
            )
        return self


@dataclass(frozen=True, eq=False)
class DeformState:
    """One deformed frame (float32 arrays, metres; copies, not views of device memory).

    Attributes:
        skin_points: (V, 3) deformed skin.
        anchored_points: (V, 3) the anchored skin before relaxation.
        slice_centres: (M, S, 3); slice_axes: (M, S, 2, 3) ellipse axis vectors (bulged).
        area_scales: (M, S) slice area / rest area.
        sites: (P, 3) moved action-line sites (the model's, without the virtual wrap sites).
        muscle_points: (M (R n + 2), 3) every muscle's surface in the stage layout
            (`exports.usd_static.muscle_points_from_slices`: origin, R rings of n points made
            from the S slices, insertion), pressed under the skin when
            `SimParams.press_muscles` is on.
        muscle_lengths: (M,) sampled action-line lengths.
        segment_rotations: (J, 3, 3), segment_translations: (J, 3) the input motion (float64).
    """

    skin_points: np.ndarray
    anchored_points: np.ndarray
    slice_centres: np.ndarray
    slice_axes: np.ndarray
    area_scales: np.ndarray
    sites: np.ndarray
    muscle_points: np.ndarray
    muscle_lengths: np.ndarray
    segment_rotations: np.ndarray
    segment_translations: np.ndarray

    def bone_transforms(self, bone_segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per bone b (segment bone_segments[b]): rotation (B, 3, 3) and translation (B, 3)
        taking its rest vertices to this frame."""
        seg = np.asarray(bone_segments, dtype=np.intp)
        return self.segment_rotations[seg], self.segment_translations[seg]


def forward_kinematics(
    parents: np.ndarray,
    heads: np.ndarray,
    rotations: np.ndarray,
    root_translation: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Segment motions (R (J, 3, 3), t (J, 3)) of a pose given by joint rotations.

    Args:
        parents: (J,) parent indices (parents first, -1 for the root).
        heads: (J, 3) rest joint centres, metres.
        rotations: (J, 3, 3) each joint's rotation about its own head, in rest world axes,
            relative to its parent (identity: the rest pose).
        root_translation: (3,) added to the root's motion (metres), default 0.

    Returns:
        R, t such that a rest point p of segment j moves to R[j] p + t[j].
    """
    parents = np.asarray(parents)
    heads = np.asarray(heads, dtype=np.float64)
    rot = np.asarray(rotations, dtype=np.float64)
    out_r = np.empty_like(rot)
    out_t = np.empty_like(heads)
    shift = np.zeros(3) if root_translation is None else np.asarray(root_translation, float)
    for j, p in enumerate(parents):  # J = 31 joints
        if p < 0:
            out_r[j] = rot[j]
            head = heads[j] + shift
        else:
            out_r[j] = out_r[p] @ rot[j]
            head = out_r[p] @ heads[j] + out_t[p]
        out_t[j] = head - out_r[j] @ heads[j]
    return out_r, out_t


class Deformer:
    """Deforms muscles and skin of one fitted model, frame after frame.

    Args:
        model: a `fitting.fitted_model.FittedModel`.
        params: SimParams (validated; defaults if None).
        device: Warp device ("cpu" by default).
        anchors: `fitting.anchoring.Anchors` of the model; by default `model.anchors` when the
            model carries them, else computed here (`compute_anchors` with its defaults).
        skip_rigid: relax only the vertices each Jacobi iteration can move
            (`sim.relax_active`); the others keep their anchored points, as the full iteration
            would up to float rounding. Off, or with inertia, every vertex is relaxed.
        n_around: points per muscle ring of `DeformState.muscle_points` (the stage's).

    Attributes:
        model: the static `sim.deform_model.DeformModel`, uploaded once.
        data: the per-frame `sim.deform_data.DeformData`; it keeps the last two skin results
            for the inertia term and the press's tracked vertices; `reset` forgets them.

    The frame's launches are recorded at the first `step` with the step parameters of
    `params`, and recorded again at the next step after `params` is set.
    """

    def __init__(
        self,
        model,
        params: SimParams | None = None,
        device: str = "cpu",
        anchors=None,
        skip_rigid: bool = True,
        n_around: int = 12,
    ):
        self._params = (params or SimParams()).validate()
        self._skip_rigid = skip_rigid
        self.device = device
        self.model = DeformModel(
            model, self._params, device, anchors=anchors, skip_rigid=skip_rigid, n_around=n_around
        )
        self.data = DeformData(self.model)
        self._frame = None

    @property
    def params(self) -> SimParams:
        """The SimParams of the next steps. Setting it changes the step parameters from the next
        step on (the frame is recorded again); a change of a build option (`SimParams`) raises
        InputError: it needs a new Deformer."""
        return self._params

    @params.setter
    def params(self, params: SimParams) -> None:
        params = params.validate()
        if build_key(params, self._skip_rigid) != self.model.build:
            changed = [
                f.name
                for f in fields(SimParams)
                if f.name in BUILD_OPTIONS
                and getattr(params, f.name) != getattr(self._params, f.name)
            ] or ["inertia or bone_twist_share between zero and positive"]
            raise InputError(
                f"sim parameter {changed[0]}: a build option, fixed once the Deformer is built "
                "(make a new Deformer to change it)"
            )
        if params != self._params:
            self._params = params
            self._frame = None

    anchors = property(lambda self: self.model.anchors, doc="The model's `Anchors`.")
    n_muscles = property(lambda self: self.model.n_muscles, doc="M muscles.")
    n_slices = property(lambda self: self.model.n_slices, doc="S slices per muscle.")
    n_vertices = property(lambda self: self.model.n_vertices, doc="V skin vertices.")
    n_joints = property(lambda self: self.model.n_joints, doc="J segments.")
    n_around = property(lambda self: self.model.n_around, doc="Points per muscle ring.")
    n_wrap_sites = property(lambda self: self.model.n_wrap_sites, doc="Virtual wrap sites.")
    skips_rigid = property(
        lambda self: self.model.skips_rigid,
        doc="Whether some relaxation iteration leaves vertices out (`skip_rigid`).",
    )
    relax_updates = property(
        lambda self: self.model.relax_updates,
        doc="Vertex updates per frame in the relaxation, of iterations x vertices.",
    )
    setup_seconds = property(
        lambda self: self.model.setup_seconds,
        doc='Build seconds: {"anchors": ..., "upload": ...}.',
    )

    def reset(self) -> None:
        """Forget the previous frames (the next step has no inertia from the past, and the
        muscle press tracks the skin from where it was at rest)."""
        self.data.reset()

    def segment_twists(self, rotations: np.ndarray) -> np.ndarray:
        """(J,) radians each segment spreads along its length this frame
        (`sim.deform_model.DeformModel.segment_twists` with `SimParams.bone_twist_share`)."""
        return self.model.segment_twists(rotations, self._params.bone_twist_share)

    def _upload_motion(self, rotations, translations) -> None:
        rot = np.asarray(rotations, dtype=np.float64)
        trans = np.asarray(translations, dtype=np.float64)
        j = self.n_joints
        if rot.shape != (j, 3, 3) or trans.shape != (j, 3):
            raise InputError(
                f"segment motion: expected rotations ({j}, 3, 3) and translations ({j}, 3), "
                f"got {rot.shape} and {trans.shape}"
            )
        if not (np.all(np.isfinite(rot)) and np.all(np.isfinite(trans))):
            raise InputError("segment motion: contains NaN or infinite values")
        self.data.upload_motion(rot, trans, self.segment_twists(rot))

    def step(
        self,
        segment_rotations: np.ndarray,
        segment_translations: np.ndarray,
        timings: dict[str, float] | None = None,
    ) -> DeformState:
        """Deform one frame.

        Args:
            segment_rotations: (J, 3, 3) R_j, segment_translations: (J, 3) t_j (metres): a rest
                point p of segment j is at R_j p + t_j in this frame.
            timings: if given, seconds per stage are added to it ("upload", "action_lines",
                "bulge", "anchor", "relax", "volume", "press", "download"), with a device sync after
                each.

        Returns:
            DeformState of this frame.
        """
        import warp as wp

        model, data, p = self.model, self.data, self._params
        if self._frame is None:
            self._frame = record_frame(model, data, p)
        stages, current = self._frame
        smoothing = any(name == "smooth" and launches for name, launches in stages)
        target = data.target if smoothing else data.anchored
        dev = self.device
        clock = [time.perf_counter()]

        def mark(name: str) -> None:
            if timings is not None:
                wp.synchronize_device(dev)
                now = time.perf_counter()
                timings[name] = timings.get(name, 0.0) + now - clock[0]
                clock[0] = now

        self._upload_motion(segment_rotations, segment_translations)
        mark("upload")
        use_inertia = p.inertia > 0.0
        for name, launches in stages:
            if name == "smooth" and smoothing:  # the vertices it skips keep their anchors
                wp.copy(data.target, data.anchored)
            if name == "relax" and use_inertia and not data.has_history:
                wp.copy(data.previous, target)
                wp.copy(data.before, target)
            if name in ("bones", "bones_again", "press") and data.skin_mesh is not None:
                data.skin_mesh.refit()
            if name == "relax" and model.skips_rigid:  # vertices an iteration skips stay anchored
                for buffer in data.relax_buffers[: min(p.iterations, 2)]:
                    wp.copy(buffer, target)
            for cmd in launches:
                cmd.launch()
            mark(name)
        if use_inertia:
            wp.copy(data.before, data.previous)
            wp.copy(data.previous, current)
            data.has_history = True
        m, s = self.n_muscles, self.n_slices
        axes = np.stack([data.slice_a0.numpy(), data.slice_a1.numpy()], axis=1)
        state = DeformState(
            skin_points=current.numpy().copy(),
            anchored_points=data.anchored.numpy().copy(),
            slice_centres=data.slice_c.numpy().reshape(m, s, 3).copy(),
            slice_axes=axes.reshape(m, s, 2, 3),
            area_scales=data.area.numpy().reshape(m, s).copy(),
            sites=data.sites.numpy()[model.site_rows],
            muscle_points=data.muscle_points.numpy().copy(),
            muscle_lengths=data.lengths.numpy().copy(),
            segment_rotations=np.array(segment_rotations, dtype=np.float64),
            segment_translations=np.array(segment_translations, dtype=np.float64),
        )
        mark("download")
        return state

    def rest_lengths(self) -> np.ndarray:
        """(M,) sampled action-line lengths at rest, metres (the bulging reference)."""
        return self.model.rest_lengths.numpy().astype(np.float64)

    def rectangles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The last frame's anchoring rectangles: centres, half-axes a, b, each (M, S+2, 3)."""
        shape = (self.n_muscles, self.n_slices + 2, 3)
        return (
            self.data.rect_c.numpy().reshape(shape).astype(np.float64),
            self.data.rect_a.numpy().reshape(shape).astype(np.float64),
            self.data.rect_b.numpy().reshape(shape).astype(np.float64),
        )
