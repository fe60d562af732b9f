"""Speed, size and memory of the streaming USD writer (for `anatomorph bench usd`).

`bench_usd()` writes `n_frames` frames of a fitted body (the built-in `john` by default: 13,380
skin points, 416 muscles, 103 bones, 31 joints) with `UsdAnimationWriter` and reports the
writer's own seconds (the frame data is made beforehand, outside the timing), the file size, and
how much the process's resident memory grew while writing. Every frame is different (a rigid
motion of the whole fitted body: a turn about the vertical axis while walking forward at
1.4 m/s), so the crate format cannot share sample data between frames.

Memory: resident set size (`/proc/self/statm`) is sampled after every frame and after closing;
the growth is the largest sample minus the size before the writer opened. It is measured for
`n_frames` and for `n_frames // 10` frames, after a 10-frame warm-up run (imports and first
allocations); flat memory means the two are about equal.
`unflushed=True` adds the same run with `flush_bytes=None` (the layer saved only at the end),
which shows what the periodic saves avoid.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from exports.usd_static import DEFAULT_N_AROUND, StageStatic
from exports.usd_writer import DEFAULT_FLUSH_BYTES, UsdAnimationWriter
from fitting.fitted_model import load_fitted_model
from sim.app.models import load_fit

#: Target: seconds for the writer itself to write 1,000 frames.
TARGET_SECONDS_PER_1000 = 3.0


def _rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _pose(f: int, n: int, fps: float, centre: np.ndarray) -> np.ndarray:
    """(4, 4) rigid motion of frame f: a turn about the vertical through `centre` plus a walk."""
    a = 2.0 * np.pi * f / max(n, 1)
    c, s = np.cos(a), np.sin(a)
    out = np.eye(4)
    out[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    out[:3, 3] = centre - out[:3, :3] @ centre + np.array([0.0, -1.4 * f / fps, 0.0])
    return out


def _frame(model, static, ends, pose: np.ndarray) -> dict:
    r, t = pose[:3, :3], pose[:3, 3]
    return {
        "skin_points": model.skin_vertices @ r.T + t,
        "muscle_slices": (
            model.slice_centres @ r.T + t,
            model.slice_axes @ r.T,
            ends[0] @ r.T + t,
            ends[1] @ r.T + t,
        ),
        "segment_xforms": pose @ static.rest_xforms,
    }


def _run(model, static, path: Path, n: int, fps: float, **writer_kw) -> dict:
    """Write n frames to `path`; the writer's seconds, size and memory growth."""

    off = np.asarray(model.site_offsets)
    ends = (model.sites[off[:-1]], model.sites[off[1:] - 1])
    centre = np.asarray(model.joint_heads[0], dtype=np.float64)
    base = _rss_bytes()
    peak = base
    frames_s = cpu_s = 0.0
    t0 = time.perf_counter()
    w = UsdAnimationWriter(path, fps=fps, static=static, **writer_kw)
    static_s = time.perf_counter() - t0
    for f in range(n):
        data = _frame(model, static, ends, _pose(f, n, fps, centre))
        t, c = time.perf_counter(), time.process_time()
        w.write_frame(f, **data)
        frames_s += time.perf_counter() - t
        cpu_s += time.process_time() - c
        peak = max(peak, _rss_bytes())
    t, c = time.perf_counter(), time.process_time()
    w.close()
    close_s = time.perf_counter() - t
    cpu_s += time.process_time() - c
    peak = max(peak, _rss_bytes())
    size = path.stat().st_size
    return {
        "frames": n,
        "static_s": static_s,
        "frames_s": frames_s,
        "close_s": close_s,
        "write_s": frames_s + close_s,
        "write_cpu_s": cpu_s,
        "ms_per_frame": 1e3 * (frames_s + close_s) / n,
        "saves": w.saves,
        "mb": size / 2**20,
        "rss_growth_mb": (peak - base) / 2**20,
    }


def bench_usd(
    model=None,
    params=None,
    n_frames: int = 1000,
    *,
    out_dir: str | os.PathLike | None = None,
    fps: float = 120.0,
    usda: bool = False,
    normals: str | None = None,
    n_around: int | None = None,
    flush_bytes: int | None = None,
    memory: bool = True,
    unflushed: bool = False,
    keep: bool = False,
) -> dict:
    """Time, size and memory of writing `n_frames` frames (module docstring).

    The positional order `(model, params, n_frames)` is the contract of `anatomorph bench`
    (`sim.app.commands.bench`).

    Args:
        model: a `FittedModel` or a path to one; None: the built-in `john` (fitted once and
            cached, untimed).
        params: the simulation parameters (`sim.deformer.SimParams` or a dict), only recorded in
            the stage's metadata: the writer's cost does not depend on them.
        n_frames: frames of the main run.
        out_dir: where the files go (default: a temporary folder, removed unless `keep`).
        fps, usda, normals, n_around, flush_bytes: writer settings (None: the defaults).
        memory: with n_frames >= 100, also write n_frames // 10 frames (after a 10-frame
            warm-up) so the two memory growths can be compared.
        unflushed: also run `n_frames` with `flush_bytes=None` for the memory comparison.
        keep: keep the written files.

    Returns:
        A JSON-ready dict: ``write_s`` (writer seconds for the frames and close, main run),
        ``write_ms_per_frame``, ``static_s`` (authoring the static content),
        ``targets_ms_per_frame`` ({"write": 3.0}, the target, 3 s per 1,000 frames), ``mb``,
        ``rss_growth_mb``, ``points_per_frame``, ``runs`` (per run: frames, static_s, frames_s,
        close_s, write_s, write_cpu_s (process CPU time: less sensitive to a busy machine),
        ms_per_frame, saves, mb, rss_growth_mb) and ``meets_target``.
    """

    if not (isinstance(n_frames, int) and n_frames >= 1):
        raise ValueError(f"n_frames must be an integer >= 1, got {n_frames!r}")
    if model is None:
        model = load_fit("john")
    elif isinstance(model, str | os.PathLike):
        model = load_fitted_model(model)
    if dataclasses.is_dataclass(params):
        params = dataclasses.asdict(params)
    static = StageStatic.from_fitted(model, n_around=n_around or DEFAULT_N_AROUND)
    flush = DEFAULT_FLUSH_BYTES if flush_bytes is None else flush_bytes
    suffix = ".usda" if usda else ".usdc"
    tmp = tempfile.TemporaryDirectory(prefix="anatomorph-bench-usd-") if out_dir is None else None
    folder = Path(tmp.name if tmp is not None else out_dir)
    kw = {"normals": normals, "metadata": {"bench": True, "parameters": params or {}}}
    runs = {}

    def one(label: str, frames: int, flush_bytes: int | None) -> dict:
        path = folder / f"bench_{label}{suffix}"
        return _run(model, static, path, frames, fps, flush_bytes=flush_bytes, **kw)

    try:
        if memory and n_frames >= 100:
            one("warmup", 10, flush)  # imports, first allocations, page cache: not reported
            small = n_frames // 10
            runs[f"{small}_frames"] = one(str(small), small, flush)
        main = runs[f"{n_frames}_frames"] = one(str(n_frames), n_frames, flush)
        if unflushed:
            runs[f"{n_frames}_frames_unflushed"] = one(f"{n_frames}_unflushed", n_frames, None)
        if not keep:
            for p in folder.glob(f"bench_*{suffix}"):
                p.unlink()
    finally:
        if tmp is not None and not keep:
            tmp.cleanup()
    target_ms = 1e3 * TARGET_SECONDS_PER_1000 / 1000.0
    return {
        "body": model.name,
        "format": suffix[1:],
        "normals": normals or "none",
        "n_frames": n_frames,
        "points_per_frame": {
            "skin": len(static.skin_rest_points),
            "muscles": int(static.muscle_point_count),
        },
        "bones": len(static.bone_names),
        "joints": static.n_joints,
        "flush_bytes": flush,
        "write_s": main["write_s"],
        "write_ms_per_frame": main["ms_per_frame"],
        "write_cpu_s": main["write_cpu_s"],
        "static_s": main["static_s"],
        "targets_ms_per_frame": {"write": target_ms},
        "meets_target": main["ms_per_frame"] <= target_ms,
        "mb": main["mb"],
        "rss_growth_mb": main["rss_growth_mb"],
        "runs": runs,
        "out_dir": str(folder) if keep else None,
    }
