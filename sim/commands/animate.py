"""`anatomorph animate`: play a BVH clip on a fitted model (or a built-in body, fitted first and
cached next to the output) and write a USD stage."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from scenes.errors import InputError
from sim.commands.outputs import check_distinct, check_output

#: Folder, beside a command's output, where fits of built-in bodies are cached.
CACHE_FOLDER = ".anatomorph-cache"


def cache_path(name: str, cache_dir: Path) -> Path:
    """Where the default-parameter fit of the built-in body `name` is cached in `cache_dir`:
    NAME-DIGEST.fit.npz, DIGEST from the fit parameters and the anatomorph version, so a cache
    file is never replaced by a fit made with other parameters or another version."""
    import hashlib
    import json

    from fitting.fit import FitParams, fit_params_json
    from sim.sweep import anatomorph_version

    text = json.dumps(
        {"params": fit_params_json(FitParams()), "anatomorph": anatomorph_version()},
        sort_keys=True,
    )
    return cache_dir / f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:12]}.fit.npz"


def resolve_model(spec: str, cache_dir: Path, progress=None):
    """A FittedModel from a .npz path, or from a built-in body name (fitted with default
    parameters and cached as `cache_path(NAME, cache_dir)`; an unreadable cache file is
    refitted). Returns (model, how, path) with how in {"loaded", "cached", "fitted"} and path
    the fit file."""
    from fitting.fit import FitParams, fit_body, fit_params_json
    from fitting.fitted_model import load_fitted_model
    from fitting.npz_io import ContainerError
    from scenes.body import BUILTIN_BODIES, builtin_body

    if spec.endswith(".npz"):
        return load_fitted_model(spec), "loaded", Path(spec)
    if spec not in BUILTIN_BODIES:
        raise InputError(
            f"{spec!r} is neither a fitted model (.npz) nor a built-in body "
            f"({', '.join(BUILTIN_BODIES)})"
        )
    cache = cache_path(spec, cache_dir)
    wanted = fit_params_json(FitParams())
    if cache.is_file():
        try:
            model = load_fitted_model(cache)
            if model.metadata.get("fit_params") == wanted and model.name == spec:
                return model, "cached", cache
        except ContainerError:
            pass
    model = fit_body(builtin_body(spec), FitParams(), progress=progress)
    model.save(cache)
    return model, "fitted", cache


def output_paths(args: argparse.Namespace) -> dict[str, Path | None]:
    """Every file `animate` will write, checked before any work (`sim.commands.outputs`)."""
    inputs = {"FIT_OR_BODY": args.model if str(args.model).endswith(".npz") else None}
    inputs |= {"--motion": args.motion, "--mapping": args.mapping}
    paths: dict[str, Path | None] = {
        "-o": check_output(args.output, (".usdc", ".usda"), inputs, "-o")
    }
    if args.summary_json:
        paths["--summary-json"] = check_output(
            args.summary_json, (".json",), inputs, "--summary-json"
        )
    if args.gif:
        from exports.contact_sheet import mp4_available

        paths["--gif"] = check_output(args.gif, (".gif", ".mp4"), inputs, "--gif")
        if paths["--gif"].suffix == ".mp4" and not mp4_available():
            # written as a GIF of the same name (see exports.contact_sheet.write_animation)
            check_output(paths["--gif"].with_suffix(".gif"), (".gif",), inputs, "--gif")
    check_distinct(paths.items())
    return paths


def run(args: argparse.Namespace) -> int:
    from sim.animate import animate
    from sim.commands.progress import Progress
    from sim.commands.runtime import quiet_warp
    from sim.commands.settings import apply_settings, parse_assignments
    from sim.deformer import SimParams

    paths = output_paths(args)
    output = paths["-o"]
    params = apply_settings(SimParams(), parse_assignments(args.set))
    motion = Path(args.motion)
    if not motion.is_file():
        raise InputError(f"{motion}: no such BVH file")
    quiet_warp()
    start = time.perf_counter()
    folder = output.parent if str(output.parent) else Path(".")
    model, how, fit_path = resolve_model(args.model, folder / CACHE_FOLDER)
    if how != "loaded":
        beside = folder / f"{args.model}.fit.npz"
        note = f"built-in body {args.model} fitted with default parameters ({how}: {fit_path})"
        if beside.is_file():
            note += (
                f"; {beside} is left untouched (a fit of yours? give its path instead of "
                f"{args.model!r} to animate it)"
            )
        print(f"anatomorph animate: {note}", file=sys.stderr)
    fit_seconds = time.perf_counter() - start
    bar = Progress("animate", "frame")
    with bar:
        result = animate(
            model,
            motion,
            output,
            mode=args.mode,
            frames=args.frames,
            sim_params=params,
            mapping=args.mapping,
            metadata={"fit": str(fit_path), "fit_source": how},
            progress=bar.update_to,
            normals=None if args.normals == "none" else args.normals,
            strict=bool(getattr(args, "strict", False)),
            warn=lambda line: print(f"anatomorph animate: warning: {line}", file=sys.stderr),
        )
    wall = time.perf_counter() - start
    s = result.seconds
    print(
        f"wrote {output} ({result.file_mb:.1f} MB): {result.frames} frames from frame "
        f"{result.first_frame} at {result.fps:.0f} fps, mode {result.mode}"
    )
    print(
        f"model {model.name} ({how}, {fit_seconds:.2f} s); drive {s.get('drive', 0):.2f} s, "
        f"setup {s.get('setup', 0):.2f} s, deform {s.get('deform', 0):.2f} s, "
        f"write {s.get('write', 0):.2f} s, metrics {s.get('metrics', 0):.2f} s; "
        f"{result.ms_per_frame:.2f} ms per frame (deform + write); "
        f"wall {wall:.2f} s"
    )
    crit = model.metadata.get("criteria", {})
    if crit:
        inside = crit["bone_vertices_in_skin"]["fraction"] * 100
        print(
            f"fit: muscle samples inside skin "
            f"{crit['muscle_samples_in_skin']['fraction'] * 100:.2f} %, bone vertices inside "
            f"{inside:.2f} %"
        )
    m = result.metrics
    print(
        f"deformation: skin volume |V/V0 - 1| mean {m['volume_mean_abs_dev']:.4f}, max "
        f"{m['volume_max_abs_dev']:.4f}; RMS edge strain {m['strain_rms']:.4f}"
    )
    if args.summary_json:
        from scenes.atomic import write_text_atomic

        summary = {"written_by": "anatomorph", **result.as_dict()}
        write_text_atomic(paths["--summary-json"], json.dumps(summary, indent=1) + "\n")
    if args.gif:
        write_gif(output, paths["--gif"], result.first_frame, result.frames, result.fps)
    print(
        f"open it: usdview {output} | Blender: File > Import > Universal Scene Description | "
        "Omniverse: open the file"
    )
    return 0


def write_gif(stage: Path, path: Path, first: int, count: int, fps: float, pictures: int = 24):
    """Render about `pictures` evenly spaced frames of `stage` into an animation at `path`
    (GIF; MP4 when imageio-ffmpeg is installed and the name ends in .mp4)."""
    from exports.contact_sheet import write_animation
    from exports.render import render_stage_frames

    step = max(1, count // pictures)
    frames = list(range(first, first + count, step))
    images = render_stage_frames(stage, frames, "side", 480, 360)
    written = write_animation(path, images, fps / step)
    print(f"wrote {written} ({len(frames)} pictures at {fps / step:.3g} per second)")
    return written
