"""The Python API: load a fit, drive a clip once, deform it with any `SimParams`, get the metrics
(and the LBS/DQS baselines, and whole sweeps) without the command line.

Example::

    from sim.app import SimParams, load_fit, prepare_clip, run_clip, sweep

    model = load_fit("john.fit.npz")        # or load_fit("john"): fit a built-in body
    result = run_clip(model, "walk.bvh", SimParams(edge_stiffness=1.0), frames="1:61")
    print(result.metrics["strain_rms"], result.seconds, result.skin_points.shape)  # (60, V, 3)

    clip = prepare_clip(model, "walk.bvh", frames="1:61")   # drive once, anchor once
    for k in (0.1, 1.0, 10.0):
        run = clip.run(SimParams(edge_stiffness=k), keep_points=False)
        print(k, run.metrics["strain_rms"], run.metrics["jitter_ratio"])
    print("LBS", clip.baseline("lbs").metrics["strain_rms"])

    if __name__ == "__main__":  # worker processes are spawned: a script needs this guard
        done = sweep("john.fit.npz", "walk.bvh", {"edge_stiffness": [0.1, 1, 10],
                     "iterations": [5, 20]}, output="sweep/", frames="1:61", workers=2)
        print(done.results_csv, [row["status"] for row in done.rows])
        print(done.row(edge_stiffness=1.0, iterations=20)["metrics"]["strain_rms"])

Metric keys and their formulas, units and signs: `sim.metrics.run_metrics`. A clip's segment
motions (`DrivenClip`) are computed once per `prepare_clip` (`drive_clip`); the skin anchors
come with the fit (`model_anchors` computes them for an older fit file without them).
Points are metres in the canonical frame (Z up, facing -Y); times are seconds.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from exports.usd_static import StageStatic
from exports.usd_writer import UsdAnimationWriter
from fitting.anchoring import compute_anchors
from scenes.bvh import read_bvh
from scenes.errors import InputError
from sim.app.driven import DrivenClip, drive_clip, resolve_frames
from sim.app.frame_loop import deformed_frames
from sim.app.models import resolve_model
from sim.app.warp_init import quiet_warp
from sim.baselines import BASELINES, skinner_for
from sim.deformer import Deformer, SimParams
from sim.layer_metrics import baseline_muscles, layer_rows, measure_layers
from sim.metrics import run_metrics
from sim.modes import check_mode
from sim.retarget import retarget

__all__ = [
    "BASELINE_METHODS",
    "Clip",
    "DrivenClip",
    "RunResult",
    "SimParams",
    "clip_layer_metrics",
    "clip_metrics",
    "deform_clip",
    "drive_clip",
    "load_fit",
    "model_anchors",
    "prepare_clip",
    "resolve_frames",
    "run_clip",
    "skin_clip",
]

#: Baseline names -> `sim.baselines` skinning methods (usd-core `UsdSkel.SkinPoints`).
BASELINE_METHODS = BASELINES


def load_fit(fit: str | os.PathLike, cache_dir: str | os.PathLike | None = None):
    """A `FittedModel`: a .fit.npz file is loaded; a built-in body name (`anatomorph bodies`)
    is fitted with default parameters once and cached (in `cache_dir`, default the fit cache
    of `sim.app.cache`; `sim.app.models.resolve_model`)."""
    spec = str(fit)
    if spec.endswith(".npz") and not Path(spec).is_file():
        raise InputError(f"{spec}: no such fitted model file")
    return resolve_model(spec, None if cache_dir is None else Path(cache_dir))[0]


def model_anchors(model, device: str = "cpu"):
    """The model's skin anchors: `model.anchors` (stored in the fit file), or for a model
    without them `fitting.anchoring.compute_anchors(model)` (seconds)."""

    carried = getattr(model, "anchors", None)
    return carried if carried is not None else compute_anchors(model, device=device)


def deform_clip(
    model,
    anchors,
    clip: DrivenClip,
    params,
    *,
    usd: str | os.PathLike | None = None,
    usd_metadata: dict | None = None,
    device: str = "cpu",
    muscle_rows=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deform every frame of `clip` with SimParams `params`.

    With `muscle_rows` (row indices), a fourth value is returned: the muscle surface points
    (Pm, 3) of those frames, in that order (`sim.layer_metrics`).

    Returns:
        skin points (F, V, 3) float32 (m), anchored points before relaxation (F, V, 3) float32,
        and the wall time of each `Deformer.step` (F,) in seconds. A NaN or inf skin raises
        `sim.drive.SimulationDiverged` naming the clip frame. With `usd`, the frames are also
        written to that USD stage (nothing is left there on failure).
    """

    deformer = Deformer(model, params, device=device, anchors=anchors)
    count, n_vertices = clip.n_frames, len(model.skin_vertices)
    points = np.empty((count, n_vertices, 3), dtype=np.float32)
    anchored = np.empty_like(points)
    seconds = np.empty(count)
    wanted = set() if muscle_rows is None else {int(r) for r in muscle_rows}
    muscles: dict[int, np.ndarray] = {}
    with contextlib.ExitStack() as stack:
        writer = static = None
        if usd is not None:
            static = StageStatic.from_fitted(model, rest_rotations=clip.rest_rotations)
            writer = stack.enter_context(
                UsdAnimationWriter(
                    usd,
                    fps=clip.fps,
                    static=static,
                    start_frame=clip.first_frame,
                    metadata=usd_metadata,
                )
            )
        for i, state, step_seconds in deformed_frames(deformer, model, clip, writer, static):
            seconds[i] = step_seconds
            points[i] = state.skin_points
            anchored[i] = state.anchored_points
            if i in wanted:
                muscles[i] = state.muscle_points
    if muscle_rows is not None:
        return points, anchored, seconds, [muscles[int(r)] for r in muscle_rows]
    return points, anchored, seconds


def skin_clip(model, clip: DrivenClip, method: str = "lbs") -> tuple[np.ndarray, np.ndarray]:
    """The `clip` skinned by usd-core with the model's `cmu_mb` weights (`sim.baselines`):
    method "lbs" (linear) or "dqs" (dual quaternion). Returns points (F, V, 3) float64 (m) and
    the wall time of each frame (F,) in seconds."""
    if method not in BASELINES:
        raise ValueError(f"method must be one of {', '.join(BASELINES)}, got {method!r}")
    skinner = skinner_for(model, method)
    points = np.empty((clip.n_frames, len(model.skin_vertices), 3))
    seconds = np.empty(clip.n_frames)
    for i in range(clip.n_frames):
        start = time.perf_counter()
        points[i] = skinner.skin(clip.rotations[i], clip.translations[i])
        seconds[i] = time.perf_counter() - start
    return points, seconds


def clip_metrics(model, clip: DrivenClip, points, anchored=None, frame_seconds=None, device="cpu"):
    """`sim.metrics.run_metrics` of a clip's skin points (F, V, 3) on `model` (a dict of
    floats)."""

    return run_metrics(
        points,
        model.skin_vertices,
        model.skin_faces,
        model.skeleton,
        clip.rotations,
        clip.translations,
        model.lbs_indices,
        model.lbs_weights,
        anchored=anchored,
        frame_seconds=frame_seconds,
        device=device,
    )


def clip_layer_metrics(model, clip: DrivenClip, points, muscles=None, device="cpu") -> dict:
    """`sim.layer_metrics` of a run on the frames `layer_rows(clip.n_frames)`: skin points
    (F, V, 3) of the run, and `muscles` the muscle surface points of those frames (what
    `deform_clip(..., muscle_rows=...)` returns), or None for a skinning baseline (the
    unpressed muscles are measured against its skin)."""

    rows = layer_rows(clip.n_frames)
    if muscles is None:
        muscles = baseline_muscles(model, clip.rotations, clip.translations, rows, device)
    return measure_layers(
        model,
        points[rows],
        muscles,
        clip.rotations,
        clip.translations,
        rows,
        clip.first_frame,
        device,
    )


@dataclass(frozen=True, eq=False)
class RunResult:
    """One run on one clip.

    Attributes:
        metrics: `sim.metrics.run_metrics` (flat dict of floats).
        seconds: wall time of the deformation (or skinning) of all frames, s.
        frame_seconds: (F,) wall time of each frame, s.
        skin_points: (F, V, 3) float32 (ours) or float64 (baselines) metres, or None.
        method: "anatomorph", "lbs" or "dqs".  params: the SimParams (None for a baseline).
        frames: clip frames [a, b).
    """

    metrics: dict
    seconds: float
    frame_seconds: np.ndarray
    skin_points: np.ndarray | None
    method: str
    params: SimParams | None
    frames: tuple[int, int]


@dataclass(frozen=True, eq=False)
class Clip:
    """A fitted model with one motion clip driven on it, ready to deform (`prepare_clip`).

    Attributes:
        model: the FittedModel.  driven: the `DrivenClip`.  anchors: the model's Anchors.
        frames: clip frames [a, b).  device: Warp device.
    """

    model: object
    driven: DrivenClip
    anchors: object
    frames: tuple[int, int]
    device: str = "cpu"

    def run(
        self,
        params: SimParams | None = None,
        *,
        keep_points: bool = True,
        usd: str | os.PathLike | None = None,
    ) -> RunResult:
        """Deform every frame with `params` (default SimParams()), optionally writing the USD
        stage `usd`, and score it. Raises `sim.drive.SimulationDiverged` on a NaN skin."""

        params = (params or SimParams()).validate()
        rows = layer_rows(self.driven.n_frames)
        start = time.perf_counter()
        points, anchored, secs, muscles = deform_clip(
            self.model,
            self.anchors,
            self.driven,
            params,
            usd=usd,
            usd_metadata={
                "sim_params": asdict(params),
                "frames": f"{self.frames[0]}:{self.frames[1]}",
            },
            device=self.device,
            muscle_rows=rows,
        )
        seconds = time.perf_counter() - start
        metrics = clip_metrics(self.model, self.driven, points, anchored, secs, self.device)
        metrics.update(clip_layer_metrics(self.model, self.driven, points, muscles, self.device))
        return RunResult(
            metrics,
            seconds,
            secs,
            points if keep_points else None,
            "anatomorph",
            params,
            self.frames,
        )

    def baseline(self, method: str = "lbs", *, keep_points: bool = True) -> RunResult:
        """The same motion skinned by usd-core: "lbs" (linear) or "dqs" (dual quaternion);
        its layer metrics measure the unpressed muscles against that skin."""
        start = time.perf_counter()
        points, secs = skin_clip(self.model, self.driven, method)
        seconds = time.perf_counter() - start
        metrics = clip_metrics(self.model, self.driven, points, None, secs, self.device)
        metrics.update(clip_layer_metrics(self.model, self.driven, points, None, self.device))
        return RunResult(
            metrics, seconds, secs, points if keep_points else None, method, None, self.frames
        )


def prepare_clip(
    model,
    motion_path: str | os.PathLike,
    *,
    frames: str | tuple[int, int] | None = None,
    mode: str = "kinematic",
    anchors=None,
    mapping=None,
    device: str = "cpu",
) -> Clip:
    """Read and retarget the BVH clip onto `model`, drive it once (`mode` "kinematic" or
    "tracked") over `frames` ('A:B' or (a, b); None: the whole clip without its rest frame),
    and anchor the skin once (`anchors`, default `model_anchors(model)`)."""

    check_mode(mode)
    if not Path(motion_path).is_file():
        raise InputError(f"{motion_path}: no such BVH file")
    quiet_warp()
    whole = retarget(read_bvh(motion_path), model.skeleton, mapping)
    a, b = resolve_frames(whole, frames)
    driven = drive_clip(model, whole.slice(a, b), mode, first_frame=a)
    anchors = anchors if anchors is not None else model_anchors(model)
    return Clip(model, driven, anchors, (a, b), device)


def run_clip(
    model,
    motion_path: str | os.PathLike,
    params: SimParams | None = None,
    *,
    frames: str | tuple[int, int] | None = None,
    mode: str = "kinematic",
    keep_points: bool = True,
    usd: str | os.PathLike | None = None,
    anchors=None,
    device: str = "cpu",
) -> RunResult:
    """One run: `prepare_clip(model, motion_path, ...)` then `Clip.run(params)`."""
    clip = prepare_clip(
        model, motion_path, frames=frames, mode=mode, anchors=anchors, device=device
    )
    return clip.run(params, keep_points=keep_points, usd=usd)
