"""Driving `john` with the real CMU clips: kinematic playback against MuJoCo's own transforms
and the BVH's bone directions, tracked simulation against kinematic, trouble detection,
single-frame clips and frame rates. Tolerances are stated with each check."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest

from scenes.body import builtin_body
from scenes.bvh import parse_bvh, read_bvh
from scenes.frames import quat_wxyz_to_xyzw
from sim.app.bench_drive import bench_drive
from sim.articulated import articulated_from_body
from sim.drive import (
    SegmentTransforms,
    SimulationDiverged,
    SimulationError,
    SimulationExploded,
    TrackingParams,
    drive,
    drive_kinematic,
    drive_tracked,
    kinematic_qpos,
)
from sim.retarget import retarget

MOCAP = Path(__file__).resolve().parent.parent / "scenes" / "mocap"
WALK = MOCAP / "cmu_07_01_walk.bvh"
RUN = MOCAP / "cmu_09_01_run.bvh"

#: The issue's bounds for tracked vs kinematic on the walk (metres).
TRACKED_MEAN_M, TRACKED_MAX_M, BELOW_FLOOR_M = 0.02, 0.06, 0.01


@pytest.fixture(scope="module")
def john():
    return builtin_body("john")


@pytest.fixture(scope="module")
def art(john):
    return articulated_from_body(john)


@pytest.fixture(scope="module")
def model(art):
    return art.compile()


@pytest.fixture(scope="module")
def walk():
    return read_bvh(WALK)


@pytest.fixture(scope="module")
def walk_moved(walk, john):
    return retarget(walk, john.skeleton)


@pytest.fixture(scope="module")
def walk_kinematic(art, walk_moved, model):
    return drive_kinematic(art, walk_moved, model)


@pytest.fixture(scope="module")
def walk_steps(walk_moved, art):
    """The walk without frame 0 (the CMU converter's T-pose, 8 ms before the first step), in
    both modes."""
    moved = walk_moved.slice(1)
    return drive_kinematic(art, moved), drive_tracked(art, moved)


def resampled(step: int, frames: int | None = None):
    """The walk BVH rewritten at 120 / step fps (every step-th frame), optionally shortened."""
    lines = WALK.read_text().replace("\r\n", "\n").split("\n")
    start = lines.index("MOTION")
    rows = [line for line in lines[start + 3 :] if line.strip()][::step][:frames]
    head = lines[: start + 1] + [f"Frames: {len(rows)}", f"Frame Time: {0.0083333 * step:.7f}"]
    return parse_bvh("\n".join(head + rows), source=f"walk_{120 // step}fps.bvh")


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.einsum("...a,...a->...", a, b) / (
        np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    )
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


# -- kinematic -------------------------------------------------------------------------------------


def test_segment_transforms_are_mujocos_own(art, model, walk_moved, walk_kinematic):
    """Our transforms equal xpos/xquat read back from MuJoCo (1e-12 here, 1e-6 required); the
    quaternion order conversion is checked once, against xmat."""
    out = walk_kinematic
    data = mujoco.MjData(model)
    qpos = kinematic_qpos(art, walk_moved, model)
    ids = [model.body(n).id for n in out.names]  # by name: MuJoCo's order is its own
    for f in (0, 1, 150, walk_moved.n_frames - 1):
        data.qpos[:] = qpos[f]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(out.positions[f], data.xpos[ids], atol=1e-12)
        np.testing.assert_allclose(
            out.quats_xyzw[f], quat_wxyz_to_xyzw(data.xquat[ids]), atol=1e-12
        )
        np.testing.assert_allclose(out.quats_xyzw[f][:, 3], data.xquat[ids][:, 0], atol=1e-12)
        xmat = data.xmat[ids].reshape(-1, 3, 3)
        np.testing.assert_allclose(out.rotations()[f], xmat, atol=1e-6)
        np.testing.assert_allclose(out.matrices()[f][:, :3, :3], xmat, atol=1e-6)
        np.testing.assert_allclose(out.matrices()[f][:, :3, 3], data.xpos[ids], atol=1e-12)


def test_kinematic_matches_the_retargeted_pose(art, walk_moved, walk_kinematic):
    """MuJoCo's forward kinematics of our qpos reproduce the retargeted world pose (1e-6)."""
    out = walk_kinematic
    np.testing.assert_allclose(out.positions, walk_moved.positions(), atol=1e-6)
    np.testing.assert_allclose(
        out.rotations(), walk_moved.body_rotations(art.rest_rotations), atol=1e-6
    )
    skin = out.skinning_matrices(art.rest_rotations, art.skeleton.heads)
    np.testing.assert_allclose(skin[..., :3, :3], walk_moved.deltas, atol=1e-6)


@pytest.mark.parametrize("path", [WALK, RUN], ids=["walk", "run"])
def test_kinematic_bone_directions_match_the_bvh(path, john, art, model):
    """Every bone aligned on its own on every frame (T-pose frame included) points where the
    BVH bone points, within 1 degree (measured: < 1e-5 degrees); the neck's two bones, aligned
    as one, are tested in tests/test_retarget.py."""
    motion = read_bvh(path)
    moved = retarget(motion, john.skeleton)
    out = drive_kinematic(art, moved, model)
    pos, _ = motion.forward_kinematics()
    ends = motion.end_site_positions()
    bones = np.flatnonzero(moved.aligned)
    assert len(bones) == 25
    local = np.einsum("jba,jb->ja", art.rest_rotations[bones], john.skeleton.bone_vectors[bones])
    ours = np.einsum("fjab,jb->fja", out.rotations()[:, bones], local)
    tips = np.where(
        (moved.direction_joint[bones] >= 0)[None, :, None],
        pos[:, np.maximum(moved.direction_joint[bones], 0)],
        ends[:, np.maximum(moved.direction_end[bones], 0)],
    )
    theirs = tips - pos[:, moved.mapping.sources[bones]]
    err = angle_deg(ours, theirs)
    assert err.shape == (motion.n_frames, 25)
    assert err.max() < 1.0
    assert err.max() < 1e-5


# -- tracked ---------------------------------------------------------------------------------------


def test_tracked_follows_kinematic_on_the_walk(walk_steps):
    """Measured on john (Dec 2026): mean 2.9 mm, max 4.1 cm (the right foot, which the mocap
    puts 3 cm below the floor), lowest segment origin +2.5 mm, capsules at most 8.5 mm in the
    floor."""
    kin, tracked = walk_steps
    assert np.isfinite(tracked.positions).all() and np.isfinite(tracked.quats_xyzw).all()
    err = np.linalg.norm(tracked.positions - kin.positions, axis=-1)
    assert err.mean() <= TRACKED_MEAN_M
    assert err.max() <= TRACKED_MAX_M
    assert tracked.positions[..., 2].min() >= -BELOW_FLOOR_M
    assert tracked.info["max_floor_penetration"] < 0.015
    np.testing.assert_allclose(np.linalg.norm(tracked.quats_xyzw, axis=-1), 1.0, atol=1e-9)
    # The floor contact matters: the kinematic playback puts the heel's joint lower than the
    # tracked body lets it go.
    assert kin.positions[..., 2].min() < tracked.positions[..., 2].min()


def test_tracked_timing(walk_steps):
    _, tracked = walk_steps
    assert tracked.info["substeps"] == 5
    assert tracked.info["timestep"] * 5 == pytest.approx(tracked.frame_time, rel=1e-12)
    assert tracked.info["simulated_time"] == pytest.approx(
        (tracked.n_frames - 1) * tracked.frame_time, rel=1e-9
    )


@pytest.fixture(scope="module")
def short_walk(walk_moved):
    return walk_moved.slice(1, 41)


def test_exploding_velocity_names_frame_and_segment(art, short_walk):
    root = short_walk.root_positions.copy()
    root[20:, 2] += 100.0  # the target jumps 100 m up at frame 20
    jumped = short_walk.replaced(root_positions=root)
    with pytest.raises(SimulationExploded) as err:
        drive_tracked(art, jumped)
    # The targets lead by 2 weld time constants, so the jump shows while stepping to 19 or 20.
    assert err.value.frame in (19, 20) and err.value.segment == "Hips"
    assert f"frame {err.value.frame}" in str(err.value) and "'Hips'" in str(err.value)
    # Played from clip frame 1 (short_walk is frames 1..40): the error names the clip's frame.
    with pytest.raises(SimulationExploded) as err:
        drive(art, jumped, mode="tracked", first_frame=1)
    assert err.value.frame in (20, 21) and f"frame {err.value.frame}:" in str(err.value)


def test_nan_state_names_frame_and_segment(art, short_walk):
    root = short_walk.root_positions.copy()
    root[20:, 2] += 1e30
    jumped = short_walk.replaced(root_positions=root)
    params = TrackingParams(max_speed=np.inf, max_angular_speed=np.inf)
    with pytest.raises(SimulationDiverged) as err:
        drive_tracked(art, jumped, params)
    assert err.value.frame in (19, 20) and err.value.segment in art.names
    assert "NaN/Inf" in str(err.value)


def test_nan_target_names_frame_and_segment(art, short_walk):
    deltas = short_walk.deltas.copy()
    deltas[7, art.names.index("LeftForeArm")] = np.nan
    broken = short_walk.replaced(deltas=deltas)
    with pytest.raises(SimulationError) as err:
        drive_tracked(art, broken)
    # Its children inherit the NaN position; the first bad segment in our order is reported.
    assert (err.value.frame, err.value.segment) == (7, "LeftForeArm")
    assert "frame 7" in str(err.value)


# -- clips of any length and rate ------------------------------------------------------------------


def test_single_frame_clip(art, walk, john, walk_moved):
    one = retarget(walk.slice(100, 101), john.skeleton)
    assert walk_moved.slice(100, 101).n_frames == 1
    for mode in ("kinematic", "tracked"):
        out = drive(art, one, mode)
        assert out.positions.shape == (1, 31, 3) and out.quats_xyzw.shape == (1, 31, 4)
        np.testing.assert_allclose(out.positions[0], one.positions()[0], atol=1e-6)
        np.testing.assert_allclose(
            out.rotations()[0], one.body_rotations(art.rest_rotations)[0], atol=1e-6
        )


@pytest.mark.parametrize("step", [1, 2, 4], ids=["120fps", "60fps", "30fps"])
def test_frame_rate_keeps_timing(step, art, john, model, walk_kinematic):
    motion = resampled(step)
    moved = retarget(motion, john.skeleton)
    kin = drive_kinematic(art, moved, model)
    assert kin.frame_time == pytest.approx(0.0083333 * step, rel=1e-6)
    assert kin.n_frames == len(range(0, 317, step))
    np.testing.assert_allclose(kin.times, np.arange(kin.n_frames) * 0.0083333 * step, rtol=1e-6)
    # Frame k is the 120 fps frame step*k: the same pose (the clip's poses are not re-timed).
    np.testing.assert_allclose(kin.positions, walk_kinematic.positions[::step], atol=1e-9)
    # Tracked on 40 frames after the T-pose: substeps follow the frame time.
    short = moved.slice(1, 41)
    tracked = drive_tracked(art, short)
    substeps = int(np.ceil(0.0083333 * step / 0.002 - 1e-9))
    assert tracked.info["substeps"] == substeps
    assert tracked.info["simulated_time"] == pytest.approx(39 * short.frame_time, rel=1e-9)
    err = np.linalg.norm(tracked.positions - drive_kinematic(art, short, model).positions, axis=-1)
    assert err.mean() <= TRACKED_MEAN_M and err.max() <= TRACKED_MAX_M


def test_drive_arguments(art, walk_moved, walk_kinematic, john):
    sk = walk_moved.skeleton
    out = drive(art, walk_moved, "kinematic")
    assert isinstance(out, SegmentTransforms) and out.names == john.skeleton.names
    np.testing.assert_array_equal(out.positions, walk_kinematic.positions)
    with pytest.raises(ValueError, match="unknown drive mode"):
        drive(art, walk_moved, "ragdoll")
    with pytest.raises(ValueError, match="weld_timeconst_steps"):
        drive_tracked(art, walk_moved, TrackingParams(weld_timeconst_steps=1.0))
    renamed = dataclasses.replace(sk, names=tuple(f"x{n}" for n in sk.names))
    with pytest.raises(ValueError, match="another skeleton"):
        drive_kinematic(art, dataclasses.replace(walk_moved, skeleton=renamed))


def test_bench_drive_reports_per_frame_costs():
    report = bench_drive(frames=(0, 30), repeats=1)
    assert report["n_frames"] == 30 and report["tracked_substeps"] == 5
    for key in ("retarget_ms_per_frame", "kinematic_ms_per_frame", "tracked_ms_per_frame"):
        assert 0.0 < report[key] < 1e3
    assert report["targets_ms_per_frame"] == {"kinematic": 0.2, "tracked": 5.0}
