"""Per-frame cost of the deformation (for `anatomorph bench frame`), with usd-core LBS beside it.

`bench_frame(model, params, n_frames)` builds a `Deformer` for the fitted model, plays
`n_frames` synthetic poses (every joint swinging smoothly about its head, a few tens of
degrees; the same poses every call) after a short warm-up, and times:

- the whole `Deformer.step` (wall clock, `time.perf_counter`, no extra syncs): `step`; the
  same with every vertex relaxed in every iteration (`skip_rigid=False`): `step_all_vertices`;
- each stage in a second pass with a device sync after each (`Deformer.step(timings=...)`);
- usd-core's linear blend skinning of the same skin with MakeHuman's `cmu_mb` weights on the
  same poses (`UsdSkel.SkinPoints`, classicLinear, in place on a copy of the rest points), with
  usd-core's thread pool limited to one thread so that both run on one core: `lbs` is the
  SkinPoints call alone, `lbs_with_arrays` adds building its per-frame Vt arrays;
- `gather_floor`: `iterations` launches of `neighbour_sum` over every vertex, the cost of only
  reading each vertex's neighbours once per Jacobi iteration (a floor for the relaxation on
  this backend, whatever the springs do).

Every figure is a median over the frames, in milliseconds per frame.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from sim.baselines import axis_angle_matrix
from sim.deformer import Deformer, SimParams, forward_kinematics

#: Target: one frame (13,380 vertices, 416 x 5 slices, 10 iterations) <= 5 ms warm on one core,
#: and at most 5x usd-core LBS on the same mesh.
TARGET_STEP_MS = 5.0
TARGET_LBS_RATIO = 5.0
#: Frames stepped before timing.
WARM_FRAMES = 3


def bench_poses(model, n_frames: int, seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """(F, J, 3, 3) rotations and (F, J, 3) translations of F smooth synthetic poses: each
    joint turns about a fixed random axis by up to 0.4 rad (sinusoid, random phase), the root
    also translates a few centimetres."""

    rng = np.random.default_rng(seed)
    j_count = len(model.joint_names)
    axes = rng.normal(size=(j_count, 3))
    amp = rng.uniform(0.1, 0.4, size=j_count)
    phase = rng.uniform(0.0, 2.0 * np.pi, size=j_count)
    rots = np.empty((n_frames, j_count, 3, 3))
    trans = np.empty((n_frames, j_count, 3))
    for f in range(n_frames):  # poses are inputs, not the timed work
        s = 2.0 * np.pi * f / max(n_frames, 1)
        local = np.stack(
            [axis_angle_matrix(axes[j], amp[j] * np.sin(s + phase[j])) for j in range(j_count)]
        )
        shift = 0.05 * np.array([np.sin(s), np.cos(s), 0.0])
        rots[f], trans[f] = forward_kinematics(model.joint_parents, model.joint_heads, local, shift)
    return rots, trans


def _lbs_inputs(model):
    from pxr import Vt

    k = model.lbs_indices.shape[1]
    return (
        Vt.IntArray.FromNumpy(np.ascontiguousarray(model.lbs_indices, dtype=np.int32).ravel()),
        Vt.FloatArray.FromNumpy(np.ascontiguousarray(model.lbs_weights, dtype=np.float32).ravel()),
        k,
        Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(model.skin_vertices, dtype=np.float32)),
    )


def lbs_skin(model, rotations: np.ndarray, translations: np.ndarray, inputs=None) -> np.ndarray:
    """usd-core linear blend skinning of the model's skin for one pose (R (J,3,3), t (J,3)):
    (V, 3) float32 points."""
    from pxr import Gf, UsdSkel, Vt

    indices, weights, k, rest = inputs or _lbs_inputs(model)
    mats = np.zeros((len(rotations), 4, 4))
    mats[:, :3, :3] = rotations
    mats[:, :3, 3] = translations
    mats[:, 3, 3] = 1.0
    # USD matrices act on row vectors: the transpose of our column-vector matrices.
    xforms = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(mats, 1, 2)))
    points = Vt.Vec3fArray(rest)
    if not UsdSkel.SkinPoints(
        UsdSkel.Tokens.classicLinear, Gf.Matrix4d(1.0), xforms, indices, weights, k, points
    ):
        raise RuntimeError("UsdSkel.SkinPoints failed")
    return np.asarray(points, dtype=np.float32)


def _gather_floor_ms(deformer, iterations: int, n_frames: int, device: str) -> float:
    """Median ms of `iterations` `neighbour_sum` launches over the deformer's skin adjacency."""
    import warp as wp

    from sim.deform_kernels import neighbour_sum

    out = wp.empty(deformer.n_vertices, dtype=wp.vec3, device=device)
    cmd = wp.launch(
        neighbour_sum,
        dim=deformer.n_vertices,
        inputs=[deformer.data.anchored, deformer.model.adjacency_offsets, deformer.model.adjacency],
        outputs=[out],
        device=device,
        record_cmd=True,
    )
    cmd.launch()
    times = []
    for _ in range(n_frames):
        t = time.perf_counter()
        for _ in range(iterations):
            cmd.launch()
        wp.synchronize_device(device)
        times.append(1e3 * (time.perf_counter() - t))
    return statistics.median(times)


def bench_frame(model, params=None, n_frames: int = 60, device: str = "cpu") -> dict:
    """Time the per-frame deformation of `model` (a FittedModel) against usd-core LBS.

    Args:
        model: the fitted model (its `anchors` are used when present, else computed).
        params: SimParams (defaults if None).
        n_frames: timed frames.
        device: Warp device of the Deformer.

    Returns:
        A JSON-ready dict: sizes, ``setup_s`` (Deformer build, anchors included when computed),
        ``step_ms_per_frame``, ``<stage>_ms_per_frame`` for every stage, ``lbs_ms_per_frame``,
        ``lbs_with_arrays_ms_per_frame``, ``step_over_lbs`` (step / lbs), ``stage_shares``
        (fraction of the summed stage medians), ``targets_ms_per_frame`` and ``meets_targets``.
    """
    from pxr import Gf, UsdSkel, Vt, Work

    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    params = params or SimParams()
    t0 = time.perf_counter()
    deformer = Deformer(model, params, device=device)
    setup_s = time.perf_counter() - t0
    rots, trans = bench_poses(model, n_frames + WARM_FRAMES)
    for f in range(WARM_FRAMES):
        deformer.step(rots[f], trans[f])

    every = Deformer(model, params, device=device, skip_rigid=False)
    for f in range(WARM_FRAMES):
        every.step(rots[f], trans[f])
    step_ms, every_ms = [], []
    for f in range(WARM_FRAMES, WARM_FRAMES + n_frames):
        for d, times in ((deformer, step_ms), (every, every_ms)):  # alternating: same noise
            t = time.perf_counter()
            d.step(rots[f], trans[f])
            times.append(1e3 * (time.perf_counter() - t))
    stages: dict[str, list[float]] = {}
    deformer.reset()
    for f in range(WARM_FRAMES, WARM_FRAMES + n_frames):
        timings: dict[str, float] = {}
        deformer.step(rots[f], trans[f], timings=timings)
        for name, seconds in timings.items():
            stages.setdefault(name, []).append(1e3 * seconds)

    indices, weights, k, rest = _lbs_inputs(model)
    mats = np.zeros((len(rots), rots.shape[1], 4, 4))
    mats[..., :3, :3] = rots
    mats[..., :3, 3] = trans
    mats[..., 3, 3] = 1.0
    row_major = np.ascontiguousarray(np.swapaxes(mats, -1, -2))
    limit = Work.GetConcurrencyLimit()
    Work.SetConcurrencyLimit(1)
    try:
        lbs_ms, lbs_all_ms = [], []
        for f in range(len(rots)):
            t = time.perf_counter()
            xforms = Vt.Matrix4dArray.FromNumpy(row_major[f])
            points = Vt.Vec3fArray(rest)
            t_call = time.perf_counter()
            UsdSkel.SkinPoints(
                UsdSkel.Tokens.classicLinear, Gf.Matrix4d(1.0), xforms, indices, weights, k, points
            )
            t_end = time.perf_counter()
            if f >= WARM_FRAMES:
                lbs_ms.append(1e3 * (t_end - t_call))
                lbs_all_ms.append(1e3 * (t_end - t))
    finally:
        Work.SetConcurrencyLimit(limit)

    floor_ms = _gather_floor_ms(deformer, params.iterations, n_frames, device)
    step = statistics.median(step_ms)
    lbs = statistics.median(lbs_ms)
    stage_medians = {name: statistics.median(v) for name, v in stages.items()}
    summed = sum(stage_medians.values()) or 1.0
    out = {
        "device": device,
        "n_frames": n_frames,
        "n_vertices": deformer.n_vertices,
        "n_muscles": deformer.n_muscles,
        "n_slices": deformer.n_slices,
        "iterations": params.iterations,
        "k_nearest": deformer.anchors.k_nearest,
        "setup_s": setup_s,
        "step_ms_per_frame": step,
        "step_all_vertices_ms_per_frame": statistics.median(every_ms),
        "relax_vertex_updates": deformer.relax_updates,
        "relax_vertex_updates_all": params.iterations * deformer.n_vertices,
        "gather_floor_ms_per_frame": floor_ms,
        **{f"{name}_ms_per_frame": v for name, v in stage_medians.items()},
        "lbs_ms_per_frame": lbs,
        "lbs_with_arrays_ms_per_frame": statistics.median(lbs_all_ms),
        "step_over_lbs": step / lbs if lbs > 0 else float("inf"),
        "stage_shares": {name: v / summed for name, v in stage_medians.items()},
        "lbs_influences": int(k),
        "targets_ms_per_frame": {"step": TARGET_STEP_MS},
        "target_step_over_lbs": TARGET_LBS_RATIO,
    }
    out["meets_targets"] = bool(step <= TARGET_STEP_MS and out["step_over_lbs"] <= TARGET_LBS_RATIO)
    return out
