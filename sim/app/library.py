"""A mocap library onto one fit: `anatomorph animate FIT --motion a.bvh b.bvh ... | FOLDER -o OUT/`
writes one stage per clip, OUT/<clip name>.usdc.

- A clip whose stage is already there with the same inputs is skipped: each stage records a
  key (`library_key`: the fit file's and the clip's SHA-256, every option that changes the
  result, the anatomorph version) in its customLayerData, read back without loading the frames.
- A clip that fails (bad file, unmappable skeleton, numerical trouble) is reported and the
  others go on; the failures are listed at the end and the exit status is non-zero (2 if any
  input was bad, else 3).
- `workers` > 1 runs clips in that many processes (spawned; each loads the fit once per clip,
  the Warp kernels come from the shared cache). `cluster` hands them to a Dask distributed
  scheduler instead (as sweeps do): each task gets the fit's and the clip's bytes and sends
  the stage's bytes back, so the workers need no shared file system. Stages are written
  atomically, so an interrupted run leaves only finished stages, which the next run skips.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from fitting.fitted_model import load_fitted_model
from scenes.atomic import write_bytes_atomic
from scenes.errors import InputError
from scenes.versions import anatomorph_version
from sim.app.animate import animate
from sim.app.dask_jobs import cluster_results
from sim.app.warp_init import quiet_warp

#: customLayerData["anatomorph"] key holding a stage's library key.
KEY_FIELD = "library_key"


def clip_paths(motions: list[str]) -> list[Path]:
    """The BVH files named or found in the given folders (sorted by name, *.bvh any case);
    InputError for a missing path, an empty folder or two clips with the same name."""
    out: list[Path] = []
    for text in motions:
        path = Path(text)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.suffix.lower() == ".bvh" and p.is_file())
            if not found:
                raise InputError(f"{path}: no .bvh files in this folder")
            out += found
        elif path.is_file():
            out.append(path)
        else:
            raise InputError(f"{path}: no such BVH file or folder")
    stems: dict[str, Path] = {}
    for p in out:
        if p.stem in stems and stems[p.stem].resolve() != p.resolve():
            raise InputError(f"{p}: same name as {stems[p.stem]}; both would write {p.stem}.usdc")
        stems[p.stem] = p
    return list(dict.fromkeys(out))


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def library_key(fit_path: Path, clip: Path, options: dict) -> str:
    """SHA-256 of what a clip's stage depends on (module docstring)."""
    mapping = options.get("mapping")
    blob = json.dumps(
        {
            "fit": _sha256(fit_path),
            "clip": _sha256(clip),
            "mapping": _sha256(Path(mapping)) if mapping and Path(mapping).is_file() else None,
            "options": options,
            "version": anatomorph_version(),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def stage_key(path: Path) -> str | None:
    """The library key recorded in the stage at `path`, or None (no stage, another file)."""
    if not path.is_file():
        return None
    from pxr import Sdf

    try:
        layer = Sdf.Layer.OpenAsAnonymous(str(path), metadataOnly=True)
    except Exception:  # an unreadable or foreign file is simply not done
        return None
    if layer is None:
        return None
    data = dict(layer.customLayerData).get("anatomorph", {})
    value = data.get(KEY_FIELD) if hasattr(data, "get") else None
    return str(value) if value else None


@dataclass
class ClipResult:
    """What happened to one clip: status "done", "skipped" or "failed"."""

    clip: str
    output: str
    status: str
    seconds: float = 0.0
    frames: int = 0
    message: str = ""
    exit_code: int = 0


def animate_clip(job: dict) -> ClipResult:
    """Worker: animate one clip (a picklable job dict from `run_library`); never raises for a
    bad clip or numerical trouble, it reports them."""

    clip, output = Path(job["clip"]), Path(job["output"])
    start = time.perf_counter()
    try:
        quiet_warp()
        model = load_fitted_model(job["fit"])
        result = animate(
            model,
            clip,
            output,
            **job["options"],
            metadata={**job["metadata"], KEY_FIELD: job["key"]},
        )
    except InputError as exc:
        return ClipResult(str(clip), str(output), "failed", message=str(exc), exit_code=2)
    except RuntimeError as exc:
        if type(exc).__module__.split(".")[0] not in ("sim", "fitting", "scenes", "exports"):
            raise
        return ClipResult(str(clip), str(output), "failed", message=str(exc), exit_code=3)
    floor = result.floor
    return ClipResult(
        str(clip),
        str(output),
        "done",
        seconds=time.perf_counter() - start,
        frames=result.frames,
        message=(
            f"{result.frames} frames at {result.fps:.4g} fps, {result.file_mb:.1f} MB, lowest "
            f"skin point {1e3 * floor.get('lowest_min_m', 0.0):+.1f} mm"
        ),
    )


def cluster_clip(job: dict, fit_bytes: bytes) -> tuple[ClipResult, bytes | None]:
    """Dask task: `animate_clip` in a scratch folder of the worker from the fit's and the
    clip's bytes; returns the result and the stage's bytes (None on failure)."""

    with tempfile.TemporaryDirectory(prefix="anatomorph-clip-") as tmp:
        work = Path(tmp)
        fit = work / "model.fit.npz"
        fit.write_bytes(fit_bytes)
        clip = work / Path(job["clip"]).name
        clip.write_bytes(job["clip_bytes"])
        stage = work / Path(job["output"]).name
        local = {k: v for k, v in job.items() if k != "clip_bytes"}
        local |= {"fit": str(fit), "clip": str(clip), "output": str(stage)}
        result = animate_clip(local)
        data = stage.read_bytes() if result.status == "done" else None
    result.clip, result.output = job["clip"], job["output"]
    result.message = result.message.replace(str(clip), job["clip"])
    return result, data


def _run_cluster(address: str, fit_path: Path, jobs: list[dict], note) -> None:
    """The clips on the Dask scheduler at `address`; stages written here as they come."""
    tasks = [job | {"clip_bytes": Path(job["clip"]).read_bytes()} for job in jobs]
    keys = [f"anatomorph-clip-{job['key'][:16]}" for job in jobs]
    for task, outcome, error in cluster_results(
        address, cluster_clip, tasks, keys, "fit_bytes", fit_path.read_bytes()
    ):
        if error is not None:
            message = f"cluster: {type(error).__name__}: {error}; re-run to retry"
            note(ClipResult(task["clip"], task["output"], "failed", message=message, exit_code=3))
            continue
        result, data = outcome
        if data is not None:
            write_bytes_atomic(task["output"], data)
        note(result)


def run_library(
    fit_path: Path,
    clips: list[Path],
    folder: Path,
    options: dict,
    metadata: dict,
    workers: int = 1,
    report=print,
    cluster: str | None = None,
) -> list[ClipResult]:
    """Animate every clip onto the fit at `fit_path` into `folder` (module docstring);
    `options`: keyword arguments of `sim.app.animate.animate` (mode, frames, fps, ...); `report`
    gets one line per clip as it finishes; `cluster`: a Dask scheduler address
    ("tcp://host:8786") to run the clips on instead of local processes."""
    folder.mkdir(parents=True, exist_ok=True)
    jobs, results = [], []
    for clip in clips:
        output = folder / f"{clip.stem}.usdc"
        key = library_key(fit_path, clip, options)
        if stage_key(output) == key:
            done = ClipResult(str(clip), str(output), "skipped", message="done already")
            results.append(done)
            report(f"{clip.name}: skipped, {output} is up to date")
            continue
        jobs.append(
            {
                "fit": str(fit_path),
                "clip": str(clip),
                "output": str(output),
                "options": options,
                "metadata": {**metadata, "motion": str(clip)},
                "key": key,
            }
        )

    def note(r: ClipResult) -> None:
        results.append(r)
        name = Path(r.clip).name
        if r.status == "done":
            report(f"{name}: wrote {r.output} in {r.seconds:.1f} s ({r.message})")
        else:
            report(f"{name}: FAILED: {r.message}")

    if cluster is not None and jobs:
        _run_cluster(cluster, fit_path, jobs, note)
    elif workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            note(animate_clip(job))
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            futures = [pool.submit(animate_clip, job) for job in jobs]
            for future in as_completed(futures):
                note(future.result())
    order = {str(c): i for i, c in enumerate(clips)}
    return sorted(results, key=lambda r: order[r.clip])
