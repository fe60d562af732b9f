"""Motion capture to USD, end to end: one function used by `anatomorph animate`, `demo` and
sweeps.

fitted model -> MuJoCo articulated body -> retargeted clip -> drive (kinematic or tracked)
-> per frame: Warp deformation -> USD frame. Each frame's result is checked for NaN/inf before
it is written; trouble raises `sim.drive.SimulationError` naming the frame and the part.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from exports.usd_static import StageStatic
from exports.usd_writer import LAYERS, UsdAnimationWriter
from scenes.bvh import read_bvh
from scenes.errors import InputError
from scenes.versions import anatomorph_version
from sim.app.driven import drive_clip, resolve_frames
from sim.app.frame_loop import deformed_frames
from sim.baselines import BASELINES, skinner_for
from sim.deformer import Deformer, SimParams
from sim.grounding import FloorStats
from sim.layer_metrics import baseline_muscles, layer_rows, measure_layers
from sim.metrics import mesh_volumes, unique_edges
from sim.modes import check_mode
from sim.retarget import RetargetError, retarget


@dataclass
class AnimationResult:
    """Summary of one run (JSON-ready via `as_dict`)."""

    output: str
    frames: int
    first_frame: int
    fps: float
    mode: str
    seconds: dict[str, float] = field(default_factory=dict)
    file_mb: float = 0.0
    sim_params: dict = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    floor: dict = field(default_factory=dict)
    rest: str = ""
    clip_fps: float = 0.0
    layer_bytes: dict[str, int] = field(default_factory=dict)
    #: `sim.layer_metrics` results for "anatomorph", "lbs" and "dqs" on the same frames.
    layer_metrics: dict[str, dict] = field(default_factory=dict)

    @property
    def ms_per_frame(self) -> float:
        loop = self.seconds.get("deform", 0.0) + self.seconds.get("write", 0.0)
        return 1000.0 * loop / max(self.frames, 1)

    def as_dict(self) -> dict:
        out = asdict(self)
        out["ms_per_frame"] = self.ms_per_frame
        return out


#: The fastest the root may move between two frames, m/s (as the tracked drive's bound,
#: `sim.drive.TrackingParams.max_speed`): faster is a broken clip, not a motion.
MAX_ROOT_SPEED = 50.0


class ImpossibleMotion(InputError):
    """A clip whose root jumps faster than any body moves; names the clip frame."""


def check_motion(moved, first_frame: int = 0) -> None:
    """Raise `ImpossibleMotion` naming the clip frame where the retargeted root of `moved`
    (a `sim.retarget.RetargetedMotion`, row 0 = clip frame `first_frame`) is not finite or
    moves faster than `MAX_ROOT_SPEED` from the frame before."""
    pos = np.asarray(moved.root_positions, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(pos).all(axis=1))
    if bad.size:
        raise ImpossibleMotion(
            f"{moved.source}: clip frame {first_frame + int(bad[0])}: the root position is "
            "not a finite number"
        )
    if len(pos) < 2:
        return
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=1) / moved.frame_time
    fast = np.flatnonzero(speed > MAX_ROOT_SPEED)
    if fast.size:
        i = int(fast[0]) + 1
        jump = float(np.linalg.norm(pos[i] - pos[i - 1]))
        raise ImpossibleMotion(
            f"{moved.source}: clip frame {first_frame + i}: the root jumps {jump:.3g} m from "
            f"the frame before ({speed[i - 1]:.3g} m/s; a body moves at most "
            f"{MAX_ROOT_SPEED:g} m/s): a broken value in the clip?"
        )


def mapping_warnings(moved, strict: bool = False) -> list[str]:
    """What the retargeting leaves out, one line each: BVH joints the name table does not
    know, and our segments that no BVH joint drives (they follow their parent rigidly).
    With `strict` these are errors (`sim.retarget.RetargetError`)."""

    names = moved.skeleton.names
    undriven = [names[j] for j in np.flatnonzero(np.asarray(moved.mapping.sources) < 0)]
    lines = []
    if moved.mapping.unmapped:
        lines.append(
            f"{moved.source}: BVH joints not mapped onto ours ({moved.mapping.scheme!r} name "
            f"table; give --mapping to map them): {', '.join(moved.mapping.unmapped)}"
        )
    if undriven:
        lines.append(
            f"{moved.source}: our segments that no BVH joint drives (they follow their parent "
            f"rigidly): {', '.join(undriven)}"
        )
    if strict and lines:
        raise RetargetError("; ".join(lines) + " (--strict)")
    return lines


class _RunningMetrics:
    """Skin volume ratio to rest and RMS edge strain over the frames of a run (the cheap
    metrics of `sim.metrics`, accumulated frame by frame so nothing is kept)."""

    def __init__(self, rest: np.ndarray, faces: np.ndarray) -> None:
        self._volume = mesh_volumes
        self.faces = faces
        self.edges = unique_edges(faces)
        self.rest_lengths = np.linalg.norm(rest[self.edges[:, 1]] - rest[self.edges[:, 0]], axis=1)
        self.rest_volume = float(mesh_volumes(rest[None], faces)[0])
        self.deviations: list[float] = []
        self.strain_sq = 0.0
        self.count = 0

    def add(self, points: np.ndarray) -> None:
        p = np.asarray(points, dtype=np.float64)
        volume = float(self._volume(p[None], self.faces)[0])
        self.deviations.append(abs(volume / self.rest_volume - 1.0))
        length = np.linalg.norm(p[self.edges[:, 1]] - p[self.edges[:, 0]], axis=1)
        self.strain_sq += float(np.sum((length / self.rest_lengths - 1.0) ** 2))
        self.count += len(length)

    def result(self) -> dict[str, float]:
        return {
            "volume_mean_abs_dev": float(np.mean(self.deviations)),
            "volume_max_abs_dev": float(np.max(self.deviations)),
            "strain_rms": float(np.sqrt(self.strain_sq / max(self.count, 1))),
        }


def _stopwatch(seconds: dict[str, float]) -> Callable[[str], None]:
    """`lap(name)`: add the time since the previous lap (or since now) to `seconds[name]`."""
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        seconds[name] = seconds.get(name, 0.0) + now - clock
        clock = now

    return lap


def played_clip(model, motion_path, frames, mapping, rest_frame, fps, strict=False, warn=None):
    """The BVH clip `motion_path` retargeted onto `model` (`sim.retarget.retarget`), cut to
    `frames` ('A:B'; None: without its lead-in, the file's reference pose), checked
    (`check_motion`) and resampled to `fps` (None keeps the clip's). Mapping warnings go to
    `warn(line)` (errors with `strict`). Returns (the whole retargeted clip, the played
    slice, (a, b) its clip frames, the stage frame of its first row)."""
    whole = retarget(
        read_bvh(motion_path), model.skeleton, mapping, rest_frame=rest_frame, strict=strict
    )
    for line in mapping_warnings(whole, strict):
        if warn is not None:
            warn(line)
    a, b = resolve_frames(whole, frames)
    moved, first = whole.slice(a, b), a
    check_motion(moved, a)
    if fps is not None:
        first = round(a * whole.frame_time * fps)
        moved = moved.resample(fps)
    return whole, moved, (a, b), first


def animate(
    model,
    motion_path: str | Path,
    output: str | Path,
    *,
    mode: str = "kinematic",
    frames: str | None = None,
    sim_params=None,
    mapping=None,
    rest_frame="auto",
    fps: float | None = None,
    layers: tuple[str, ...] | None = None,
    metadata: dict | None = None,
    progress: Callable[[int, int], None] | None = None,
    normals: str | None = None,
    device: str = "cpu",
    strict: bool = False,
    warn: Callable[[str], None] | None = None,
) -> AnimationResult:
    """Play the BVH clip `motion_path` on the fitted `model` and write the USD stage `output`
    (.usdc or .usda). `frames` is 'A:B' in clip frames; `rest_frame`: "auto", None (zero
    rotations) or a frame (`sim.retarget.retarget`); `fps`: resample the clip to this rate
    before the drive (`RetargetedMotion.resample`; None keeps the clip's; the stage's frames then
    count at that rate, from `frames`' start time); `layers`: the stage's parts (default all,
    `exports.usd_writer.LAYERS`); `progress(done, total)` per frame;
    `normals`: None (viewers compute them), "static" or "per_frame" (see exports.usd_writer).
    BVH joints that map to nothing and segments nothing drives go to `warn(line)` (errors with
    `strict`); a clip whose root jumps impossibly raises `ImpossibleMotion`."""

    check_mode(mode)
    params = (sim_params or SimParams()).validate()
    seconds: dict[str, float] = {}
    lap = _stopwatch(seconds)
    whole, moved, (a, b), first = played_clip(
        model, motion_path, frames, mapping, rest_frame, fps, strict, warn
    )
    driven = drive_clip(model, moved, mode, first_frame=first)
    lap("drive")

    deformer = Deformer(model, params, device=device)
    static = StageStatic.from_fitted(model, rest_rotations=driven.rest_rotations)
    lap("setup")
    info = {
        "anatomorph": anatomorph_version(),
        "motion": str(motion_path),
        "frames": f"{a}:{b}",
        "clip_fps": whole.fps,
        "mode": mode,
        "rest_pose": whole.rest_how,
        "model": model.name,
        "sim_params": asdict(params),
        **(metadata or {}),
    }
    count = moved.n_frames
    rows = layer_rows(count)
    muscles: list = []
    layer_skins: list = []
    running = _RunningMetrics(np.asarray(model.skin_vertices, np.float64), model.skin_faces)
    fps = driven.fps
    floor = FloorStats(fps)
    with UsdAnimationWriter(
        output,
        fps=fps,
        static=static,
        start_frame=first,
        metadata=info,
        normals=normals,
        layers=layers or LAYERS,
    ) as writer:
        for i, state, _ in deformed_frames(deformer, model, driven, writer, static, lap):
            running.add(state.skin_points)
            floor.add(state.skin_points, driven.support is None or bool(driven.support[i]))
            if i in rows:
                layer_skins.append(state.skin_points)
                muscles.append(state.muscle_points)
            lap("metrics")
            if progress:
                progress(i + 1, count)
    lap("write")
    layer_report = layer_comparison(model, driven, rows, layer_skins, muscles, device)
    lap("metrics")
    size = Path(output).stat().st_size / 1e6
    return AnimationResult(
        output=str(output),
        frames=count,
        first_frame=first,
        fps=fps,
        mode=mode,
        seconds={k: round(v, 4) for k, v in seconds.items()},
        file_mb=round(size, 2),
        sim_params=asdict(params),
        metrics=running.result(),
        floor={**driven.grounding, **floor.result()},
        rest=whole.rest_how,
        clip_fps=whole.fps,
        layer_bytes=dict(writer.layer_bytes),
        layer_metrics=layer_report,
    )


def layer_comparison(model, driven, rows, skins, muscles, device: str = "cpu") -> dict:
    """`sim.layer_metrics` on the clip rows `rows` for ours (skins / muscles of those rows)
    and for usd-core LBS and DQS (the unpressed muscles against their skin)."""
    out = {}
    if len(rows) == 0:
        return out
    rot, trans = driven.rotations, driven.translations
    first = driven.first_frame
    out["anatomorph"] = measure_layers(model, skins, muscles, rot, trans, rows, first, device)
    plain = baseline_muscles(model, rot, trans, rows, device)
    for name in BASELINES:
        skinner = skinner_for(model, name)
        base = [skinner.skin(rot[r], trans[r]) for r in rows]
        out[name] = measure_layers(model, base, plain, rot, trans, rows, first, device)
    return out
