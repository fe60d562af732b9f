"""Driving the articulated body with a retargeted motion: `kinematic` and `tracked` modes.

Both modes return the same `SegmentTransforms`: per frame, the world position (the body frame's
origin, i.e. the joint head) and orientation of every segment, read from MuJoCo's own
`xpos`/`xquat` (mapped by name: MuJoCo orders bodies depth-first, which need not be ours).

- **kinematic**: every frame's joint rotations go into `qpos` (free root: position and world
  orientation; ball joints: the rotation relative to the rest pose), then `mj_kinematics`.
  Joint limits are not enforced: this is playback.
- **tracked**: a copy of the model gets one mocap body per segment and a weld equality tying
  the segment to it (explicit identity relative pose). Each mocap frame is simulated in
  `substeps` steps of `frame_time / substeps` (at most `max_timestep`), with the mocap targets
  interpolated between the two frames (positions linearly, orientations by slerp), gravity,
  floor contact and the ball-joint limits of the model. Solver choices (`TrackingParams`):
  the weld's `solref` time constant is `weld_timeconst_steps` x timestep (the stiffest that
  MuJoCo's `refsafe` rule, >= 2 x timestep, leaves unchanged) instead of the default 0.02 s,
  which lags tens of centimetres. A weld sees its mocap body as fixed (zero velocity), so even
  then it trails a target moving at v by 2 timeconst dampratio^2 v (MuJoCo's solref ->
  stiffness and damping); the targets are therefore sampled that far ahead in time (`lead`),
  which cuts the walk's mean error from 7 mm to 3 mm. Floor contacts get the same time
  constant but a harder impedance (`contact_solimp` dmin 0.99 vs the welds' 0.9), so the floor
  wins over a weld that pulls a heel into it: the mocap puts john's right heel 3 cm below the
  floor, tracked keeps it within 1 cm. Contacts between segments (fat capsules around soft
  tissue: the shins of a narrow gait touch) stay soft, MuJoCo's default 0.02 s, so they nudge
  the limbs instead of throwing them off the track. Frame 0 is the kinematic pose with
  velocities from finite differences of frames 0 and 1.

Trouble detection (tracked): a non-finite target, a bad state MuJoCo had to reset (NaN/Inf in
qpos, qvel or qacc), or a velocity above `max_speed` / `max_angular_speed` raises a
`SimulationError` subclass whose message and attributes name the frame and the segment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from scenes.bvh import FrameClock
from scenes.frames import quat_wxyz_to_xyzw, quat_xyzw_to_wxyz
from sim.articulated import TIMESTEP, ArticulatedBody, matrices_to_quats_wxyz
from sim.modes import MODES
from sim.retarget import RetargetedMotion

if TYPE_CHECKING:
    import mujoco


class SimulationError(RuntimeError):
    """Trouble in a simulated drive; names the frame and the segment.

    Attributes:
        frame: mocap frame index where it was detected.
        segment: name of the segment (body) concerned.
    """

    def __init__(self, message: str, frame: int, segment: str) -> None:
        super().__init__(message)
        self.frame = frame
        self.segment = segment


class SimulationDiverged(SimulationError):
    """NaN or Inf in the simulation state or in the targets."""


class SimulationExploded(SimulationError):
    """A velocity beyond the configured bound."""


@dataclass(frozen=True, eq=False)
class SegmentTransforms(FrameClock):
    """World transforms of every segment on every frame.

    Attributes:
        names: J segment names (our skeleton order).
        positions: (F, J, 3) float64 body-frame origins (joint heads), metres.
        quats_xyzw: (F, J, 4) float64 body-frame orientations, unit quaternions x, y, z, w
            (Warp/USD order).
        frame_time: seconds per frame.
        info: free details of the run (mode, substeps, timestep, ...).
    """

    names: tuple[str, ...]
    positions: np.ndarray
    quats_xyzw: np.ndarray
    frame_time: float
    info: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        """F."""
        return int(self.positions.shape[0])

    @property
    def quats_wxyz(self) -> np.ndarray:
        """(F, J, 4) orientations in MuJoCo order."""
        return quat_xyzw_to_wxyz(self.quats_xyzw)

    def rotations(self) -> np.ndarray:
        """(F, J, 3, 3) rotation matrices (columns: body axes in world coordinates)."""
        from scipy.spatial.transform import Rotation

        flat = self.quats_xyzw.reshape(-1, 4)
        return Rotation.from_quat(flat).as_matrix().reshape(*self.quats_xyzw.shape[:-1], 3, 3)

    def matrices(self) -> np.ndarray:
        """(F, J, 4, 4) homogeneous body-to-world transforms (column vectors), metres."""
        out = np.zeros(self.positions.shape[:-1] + (4, 4))
        out[..., :3, :3] = self.rotations()
        out[..., :3, 3] = self.positions
        out[..., 3, 3] = 1.0
        return out

    def skinning_matrices(self, rest_rotations: np.ndarray, rest_heads: np.ndarray) -> np.ndarray:
        """(F, J, 4, 4) rest-world to posed-world transforms (what LBS applies), given the
        body frames' rest orientations (J, 3, 3) and origins (J, 3)."""
        rest = np.zeros((len(self.names), 4, 4))
        rest[:, :3, :3] = rest_rotations
        rest[:, :3, 3] = rest_heads
        rest[:, 3, 3] = 1.0
        return self.matrices() @ np.linalg.inv(rest)


@dataclass(frozen=True)
class TrackingParams:
    """Solver settings of the tracked mode (see the module docstring).

    Attributes:
        max_timestep: largest physics step, s; substeps = ceil(frame_time / max_timestep).
        weld_timeconst_steps: weld solref time constant in timesteps (>= 2, MuJoCo's refsafe).
        weld_dampratio: weld solref damping ratio.
        weld_solimp: weld impedance (dmin, dmax, width, midpoint, power).
        contact_timeconst_steps: floor contact solref time constant in timesteps (>= 2).
        contact_solimp: floor contact impedance; harder than the welds' so the floor wins.
        contact_dampratio: floor contact solref damping ratio.
        self_contact_solref: solref of contacts between segments (soft tissue: MuJoCo's
            default 0.02 s, so colliding limbs push each other gently rather than off track).
        self_contact_solimp: impedance of contacts between segments.
        friction: sliding friction coefficient of the segment geoms.
        max_speed: bound on the root's linear speed, m/s.
        max_angular_speed: bound on any joint's angular speed, rad/s.
        gravity: gravity on (the welds carry the body's weight).
        lead: sample the targets 2 x weld timeconst x dampratio^2 ahead to cancel weld lag.
    """

    max_timestep: float = TIMESTEP
    weld_timeconst_steps: float = 2.0
    weld_dampratio: float = 1.0
    weld_solimp: tuple[float, float, float, float, float] = (0.9, 0.95, 0.001, 0.5, 2.0)
    contact_timeconst_steps: float = 2.0
    contact_solimp: tuple[float, float, float, float, float] = (0.99, 0.999, 0.001, 0.5, 2.0)
    contact_dampratio: float = 1.0
    self_contact_solref: tuple[float, float] = (0.02, 1.0)
    self_contact_solimp: tuple[float, float, float, float, float] = (0.9, 0.95, 0.001, 0.5, 2.0)
    friction: float = 1.0
    max_speed: float = 50.0
    max_angular_speed: float = 500.0
    gravity: bool = True
    lead: bool = True

    def validate(self) -> None:
        """Raise ValueError on settings MuJoCo would silently change or that cannot work."""
        if not self.max_timestep > 0.0:
            raise ValueError(f"max_timestep must be > 0, got {self.max_timestep}")
        if self.weld_timeconst_steps < 2.0 or self.contact_timeconst_steps < 2.0:
            raise ValueError(
                "weld_timeconst_steps and contact_timeconst_steps must be >= 2 (MuJoCo's refsafe)"
            )
        if not (self.max_speed > 0.0 and self.max_angular_speed > 0.0):
            raise ValueError("max_speed and max_angular_speed must be > 0")


def _body_ids(model: mujoco.MjModel, names: tuple[str, ...]) -> np.ndarray:
    return np.array([model.body(n).id for n in names], dtype=np.int64)


def kinematic_qpos(
    body: ArticulatedBody, motion: RetargetedMotion, model: mujoco.MjModel
) -> np.ndarray:
    """(F, nq) qpos of every frame of `motion` for `model` (built from `body`)."""
    sk = body.skeleton
    names = sk.names
    frames, count = motion.n_frames, len(names)
    rest = body.rest_rotations
    deltas = motion.deltas
    local = np.empty((frames, count, 3, 3))
    root = np.flatnonzero(sk.parents < 0)
    child = np.flatnonzero(sk.parents >= 0)
    par = sk.parents[child]
    local[:, root] = deltas[:, root] @ rest[root]
    # Ball rotation relative to rest: R0_i^T D_p^T D_i R0_i.
    local[:, child] = (
        np.swapaxes(rest[child], -1, -2)
        @ np.swapaxes(deltas[:, par], -1, -2)
        @ deltas[:, child]
        @ rest[child]
    )
    quats = matrices_to_quats_wxyz(local)
    qpos = np.tile(model.qpos0, (frames, 1))
    for j, name in enumerate(names):
        adr = int(model.jnt_qposadr[model.joint(name).id])
        if sk.parents[j] < 0:
            qpos[:, adr : adr + 3] = motion.root_positions
            qpos[:, adr + 3 : adr + 7] = quats[:, j]
        else:
            qpos[:, adr : adr + 4] = quats[:, j]
    return qpos


def drive_kinematic(
    body: ArticulatedBody, motion: RetargetedMotion, model: mujoco.MjModel | None = None
) -> SegmentTransforms:
    """Kinematic playback: qpos per frame, `mj_kinematics`, MuJoCo's xpos/xquat out."""
    import mujoco

    _check_names(body, motion)
    model = body.compile() if model is None else model
    data = mujoco.MjData(model)
    ids = _body_ids(model, body.names)
    qpos = kinematic_qpos(body, motion, model)
    frames = motion.n_frames
    pos = np.empty((frames, len(ids), 3))
    quat = np.empty((frames, len(ids), 4))
    for f in range(frames):
        data.qpos[:] = qpos[f]
        mujoco.mj_kinematics(model, data)
        pos[f] = data.xpos[ids]
        quat[f] = data.xquat[ids]
    return SegmentTransforms(
        names=body.names,
        positions=pos,
        quats_xyzw=quat_wxyz_to_xyzw(quat),
        frame_time=motion.frame_time,
        info={"mode": "kinematic"},
    )


def _check_names(body: ArticulatedBody, motion: RetargetedMotion) -> None:
    if tuple(motion.skeleton.names) != tuple(body.names):
        raise ValueError("the motion was retargeted onto another skeleton than the body's")


def _sample(pos: np.ndarray, quat: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (..., J, 3) and unit quats (..., J, 4) at fractional frame indices u (...,)
    of a trajectory pos (F, J, 3), quat (F, J, 4): linear and slerp between neighbouring
    frames, held at the ends."""
    frames = pos.shape[0]
    u = np.clip(u, 0.0, frames - 1)
    i = np.minimum(np.floor(u).astype(np.int64), max(frames - 2, 0))
    k = np.minimum(i + 1, frames - 1)
    a = (u - i)[..., None, None]
    out_pos = (1.0 - a) * pos[i] + a * pos[k]
    q0, q1 = quat[i], quat[k].copy()
    dot = np.einsum("...a,...a->...", q0, q1)
    q1 = np.where((dot < 0)[..., None], -q1, q1)
    theta = np.arccos(np.abs(dot).clip(max=1.0))[..., None]
    sin = np.sin(theta)
    small = sin < 1e-9
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / safe)
    w1 = np.where(small, a, np.sin(a * theta) / safe)
    out = w0 * q0 + w1 * q1
    return out_pos, out / np.linalg.norm(out, axis=-1, keepdims=True)


def tracking_spec(
    body: ArticulatedBody, frame_time: float, params: TrackingParams
) -> tuple[mujoco.MjSpec, int]:
    """The body's spec with mocap targets and welds, and the number of substeps per frame."""
    import mujoco

    params.validate()
    substeps = max(1, math.ceil(frame_time / params.max_timestep - 1e-9))
    dt = frame_time / substeps
    spec = body.make_spec()
    spec.option.timestep = dt
    if not params.gravity:
        spec.option.gravity = [0.0, 0.0, 0.0]
    # The floor has the higher priority, so floor contacts take its (hard) parameters and
    # segment-segment contacts the segments' (soft) ones.
    for geom in spec.geoms:
        geom.friction = [params.friction, 0.005, 0.0001]
        if geom.name == "floor":
            geom.priority = 1
            geom.solref = [params.contact_timeconst_steps * dt, params.contact_dampratio]
            geom.solimp = list(params.contact_solimp)
        else:
            geom.solref = list(params.self_contact_solref)
            geom.solimp = list(params.self_contact_solimp)
    offsets = body.skeleton.heads
    quats = body.rest_quats_wxyz
    for j, name in enumerate(body.names):
        spec.worldbody.add_body(name=f"target_{name}", mocap=True, pos=offsets[j], quat=quats[j])
        eq = spec.add_equality(
            name=f"track_{name}",
            type=mujoco.mjtEq.mjEQ_WELD,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            name1=name,
            name2=f"target_{name}",
        )
        data = np.zeros(mujoco.mjNEQDATA)
        data[6] = 1.0  # identity relative orientation (w, x, y, z)
        data[10] = 1.0  # torque scale
        eq.data = data
        eq.solref = [params.weld_timeconst_steps * dt, params.weld_dampratio]
        eq.solimp = list(params.weld_solimp)
    return spec, substeps


def drive_tracked(
    body: ArticulatedBody,
    motion: RetargetedMotion,
    params: TrackingParams | None = None,
    first_frame: int = 0,
) -> SegmentTransforms:
    """Simulated tracking of the kinematic targets with mocap welds (module docstring). The
    state starts at `motion`'s first frame, posed and moving as the clip there; errors count
    frames from `first_frame` (the clip's number of `motion`'s first frame).

    Raises:
        SimulationDiverged: NaN/Inf in a target or in the state (frame and segment named).
        SimulationExploded: a velocity above the bounds in `params`.
    """
    import mujoco

    params = TrackingParams() if params is None else params
    _check_names(body, motion)
    spec, substeps = tracking_spec(body, motion.frame_time, params)
    model = spec.compile()
    data = mujoco.MjData(model)
    names = body.names
    ids = _body_ids(model, names)
    frames = motion.n_frames

    target_pos = motion.positions()
    target_rot = motion.body_rotations(body.rest_rotations)
    bad = ~(np.isfinite(target_pos).all(axis=-1) & np.isfinite(target_rot).all(axis=(-1, -2)))
    if bad.any():
        f, j = (int(x) for x in np.argwhere(bad)[0])
        raise SimulationDiverged(
            f"{motion.source}: frame {f + first_frame}: the target of segment {names[j]!r} "
            "is not finite",
            f + first_frame,
            names[j],
        )
    target_quat = matrices_to_quats_wxyz(target_rot)
    mocap = np.array([model.body_mocapid[model.body(f"target_{n}").id] for n in names])
    order = np.argsort(mocap)  # our segment index for each mocap slot
    traj_pos, traj_quat = target_pos[:, order], target_quat[:, order]
    # A weld sees its mocap body as fixed, so it lags a target moving at v by b v / k =
    # 2 timeconst dampratio^2 v (MuJoCo's solref -> stiffness k, damping b): aim that far ahead.
    weld_tc = params.weld_timeconst_steps * model.opt.timestep
    lead = 2.0 * weld_tc * params.weld_dampratio**2 if params.lead else 0.0
    # Fractional frame index of every substep's target: substep s of frame f ends at
    # f - 1 + (s + 1) / substeps; sampled `lead` ahead (held at the last frame).
    u = np.arange(frames)[:, None] - 1 + np.arange(1, substeps + 1)[None, :] / substeps
    u[0] = 0.0  # frame 0 is not stepped; its row only sets the initial mocap pose
    sub_pos, sub_quat = _sample(traj_pos, traj_quat, u + lead / motion.frame_time)

    qpos = kinematic_qpos(body, motion, model)
    data.qpos[:] = qpos[0]
    if frames > 1:
        mujoco.mj_differentiatePos(model, data.qvel, motion.frame_time, qpos[0], qpos[1])
    data.mocap_pos[:] = sub_pos[0, 0]
    data.mocap_quat[:] = sub_quat[0, 0]
    mujoco.mj_forward(model, data)

    dof_body = model.dof_bodyid
    root_free = np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
    linear = np.concatenate([np.arange(3) + model.jnt_dofadr[j] for j in root_free]).astype(int)
    angular = np.setdiff1d(np.arange(model.nv), linear)
    watched = (
        mujoco.mjtWarning.mjWARN_BADQPOS,
        mujoco.mjtWarning.mjWARN_BADQVEL,
        mujoco.mjtWarning.mjWARN_BADQACC,
    )
    warn_count = {w: int(data.warning[w].number) for w in watched}

    pos = np.empty((frames, len(ids), 3))
    quat = np.empty((frames, len(ids), 4))
    pos[0] = data.xpos[ids]
    quat[0] = data.xquat[ids]
    floor = model.geom("floor").id
    max_floor = max_self = 0.0
    for f in range(1, frames):
        for s in range(substeps):
            data.mocap_pos[:] = sub_pos[f, s]
            data.mocap_quat[:] = sub_quat[f, s]
            mujoco.mj_step(model, data)
            if any(int(data.warning[w].number) != n for w, n in warn_count.items()):
                _raise_diverged(model, data, warn_count, f + first_frame, motion.source)
            lin = np.abs(data.qvel[linear]).max(initial=0.0)
            ang = np.abs(data.qvel[angular]).max(initial=0.0)
            if not (lin <= params.max_speed and ang <= params.max_angular_speed):
                nonfinite = np.flatnonzero(~np.isfinite(data.qvel))
                if nonfinite.size:
                    seg = model.body(dof_body[nonfinite[0]]).name
                    raise SimulationDiverged(
                        f"{motion.source}: frame {f + first_frame}: the velocity of segment "
                        f"{seg!r} is NaN/Inf",
                        f + first_frame,
                        seg,
                    )
                scaled = np.abs(data.qvel).copy()
                scaled[linear] /= params.max_speed
                scaled[angular] /= params.max_angular_speed
                dof = int(np.argmax(scaled))
                seg = model.body(dof_body[dof]).name
                raise SimulationExploded(
                    f"{motion.source}: frame {f + first_frame}: segment {seg!r} moves at "
                    f"{abs(data.qvel[dof]):.3g} {'m/s' if dof in linear else 'rad/s'} (bound "
                    f"{params.max_speed:g} m/s, {params.max_angular_speed:g} rad/s)",
                    f + first_frame,
                    seg,
                )
        mujoco.mj_kinematics(model, data)
        pos[f] = data.xpos[ids]
        quat[f] = data.xquat[ids]
        if data.ncon:
            con = data.contact[: data.ncon]
            on_floor = (con.geom1 == floor) | (con.geom2 == floor)
            depth = -con.dist
            if on_floor.any():
                max_floor = max(max_floor, float(depth[on_floor].max()))
            if not on_floor.all():
                max_self = max(max_self, float(depth[~on_floor].max()))
    return SegmentTransforms(
        names=names,
        positions=pos,
        quats_xyzw=quat_wxyz_to_xyzw(quat),
        frame_time=motion.frame_time,
        info={
            "mode": "tracked",
            "substeps": substeps,
            "timestep": float(model.opt.timestep),
            "max_floor_penetration": max_floor,
            "max_self_penetration": max_self,
            "simulated_time": float(data.time),
        },
    )


def _raise_diverged(
    model: mujoco.MjModel, data: mujoco.MjData, warnings: dict, frame: int, source: str
) -> None:
    """Raise SimulationDiverged naming the segment of the degree of freedom MuJoCo reported.

    `warnings` maps each watched mjtWarning to its count before the step; MuJoCo records the
    offending index in `warning[...].lastinfo` (a dof for QVEL/QACC, a qpos slot for QPOS).
    """
    import mujoco

    dof = 0
    for kind, count in warnings.items():
        if int(data.warning[kind].number) != count:
            info = int(data.warning[kind].lastinfo)
            if kind == mujoco.mjtWarning.mjWARN_BADQPOS:
                joint = int(np.searchsorted(model.jnt_qposadr, info, side="right") - 1)
                dof = int(model.jnt_dofadr[max(joint, 0)])
            else:
                dof = info
            break
    dof = min(max(dof, 0), model.nv - 1)
    seg = model.body(model.dof_bodyid[dof]).name
    raise SimulationDiverged(
        f"{source}: frame {frame}: the simulation state became NaN/Inf (MuJoCo had to reset it) "
        f"at segment {seg!r}",
        frame,
        seg,
    )


def drive(
    body: ArticulatedBody,
    motion: RetargetedMotion,
    mode: str = "kinematic",
    params: TrackingParams | None = None,
    first_frame: int = 0,
) -> SegmentTransforms:
    """Run `mode` ("kinematic" or "tracked") and return the segment transforms; errors count
    frames from `first_frame` (the clip's number of `motion`'s first frame)."""
    if mode == "kinematic":
        return drive_kinematic(body, motion)
    if mode == "tracked":
        return drive_tracked(body, motion, params, first_frame)
    raise ValueError(f"unknown drive mode {mode!r}; expected one of {', '.join(MODES)}")
