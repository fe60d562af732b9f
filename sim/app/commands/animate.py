"""`anatomorph animate`: play a BVH clip on a fitted model (or a built-in body, fitted first and
cached, `sim.app.models`) and write a USD stage."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

from exports.contact_sheet import mp4_available, write_animation
from exports.render import render_stage_frames
from exports.usd_writer import LAYERS
from scenes.atomic import write_text_atomic
from scenes.errors import InputError
from sim.app.animate import animate
from sim.app.commands.outputs import check_distinct, check_output
from sim.app.commands.progress import Progress
from sim.app.library import clip_paths, run_library
from sim.app.models import resolve_model
from sim.app.settings import apply_settings, parse_assignments
from sim.app.warp_init import quiet_warp
from sim.deformer import SimParams


def output_paths(args: argparse.Namespace) -> dict[str, Path | None]:
    """Every file `animate` will write, checked before any work (`sim.app.commands.outputs`)."""
    inputs = {"FIT_OR_BODY": args.model if str(args.model).endswith(".npz") else None}
    motion = args.motion if isinstance(args.motion, str) else args.motion[0]
    inputs |= {"--motion": motion, "--mapping": args.mapping}
    paths: dict[str, Path | None] = {
        "-o": check_output(args.output, (".usdc", ".usda"), inputs, "-o")
    }
    if args.summary_json:
        paths["--summary-json"] = check_output(
            args.summary_json, (".json",), inputs, "--summary-json"
        )
    if args.gif:
        paths["--gif"] = check_output(args.gif, (".gif", ".mp4"), inputs, "--gif")
        if paths["--gif"].suffix == ".mp4" and not mp4_available():
            # written as a GIF of the same name (see exports.contact_sheet.write_animation)
            check_output(paths["--gif"].with_suffix(".gif"), (".gif",), inputs, "--gif")
    check_distinct(paths.items())
    return paths


def run(args: argparse.Namespace) -> int:
    motions = [args.motion] if isinstance(args.motion, str) else list(args.motion)
    if len(motions) > 1 or Path(motions[0]).is_dir():
        return run_library_command(args, motions)
    paths = output_paths(args)
    output = paths["-o"]
    params = apply_settings(SimParams(), parse_assignments(args.set))
    motion = Path(motions[0])
    if not motion.is_file():
        raise InputError(f"{motion}: no such BVH file")
    quiet_warp()
    start = time.perf_counter()
    folder = output.parent if str(output.parent) else Path(".")
    model, how, fit_path = resolve_model(args.model)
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
            rest_frame=parse_rest_frame(args.rest_frame),
            fps=parse_fps(args.fps),
            layers=parse_layers(args.layers),
            metadata={"fit": str(fit_path), "fit_source": how},
            progress=bar.update_to,
            normals=None if args.normals == "none" else args.normals,
            strict=bool(getattr(args, "strict", False)),
            warn=lambda line: print(f"anatomorph animate: warning: {line}", file=sys.stderr),
        )
    wall = time.perf_counter() - start
    s = result.seconds
    rate = f"{result.fps:.4g} fps"
    if abs(result.fps - result.clip_fps) > 0.01:
        rate += f" (resampled from the clip's {result.clip_fps:.4g})"
    print(
        f"wrote {output} ({result.file_mb:.1f} MB): {result.frames} frames from frame "
        f"{result.first_frame} at {rate}, mode {result.mode}"
    )
    sizes = ", ".join(f"{k} {v / 1e6:.1f} MB" for k, v in result.layer_bytes.items())
    print(f"layers (time-sampled data): {sizes}")
    print(f"rest pose: {result.rest}")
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
    print(quality_report(result))
    if args.summary_json:
        summary = {"written_by": "anatomorph", **result.as_dict()}
        write_text_atomic(paths["--summary-json"], json.dumps(summary, indent=1) + "\n")
    if args.gif:
        write_gif(output, paths["--gif"], result.first_frame, result.frames, result.fps)
    print(
        f"open it: usdview {output} | Blender: File > Import > Universal Scene Description | "
        "Omniverse: open the file"
    )
    return 0


def run_library_command(args: argparse.Namespace, motions: list[str]) -> int:
    """Several clips onto one fit (`sim.app.library`): one stage per clip in the folder -o."""

    folder = Path(args.output)
    if folder.suffix.lower() in (".usdc", ".usda", ".usd"):
        raise InputError(f"{folder}: several clips write one stage each: give a folder for -o")
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: is a file; several clips need a folder for -o")
    if args.workers < 1:
        raise InputError(f"--workers {args.workers}: expected a whole number >= 1")
    if args.gif:
        raise InputError("--gif: only for a single clip")
    clips = clip_paths(motions)
    options = {
        "mode": args.mode,
        "frames": args.frames,
        "sim_params": apply_settings(SimParams(), parse_assignments(args.set)),
        "mapping": args.mapping,
        "rest_frame": parse_rest_frame(args.rest_frame),
        "fps": parse_fps(args.fps),
        "layers": parse_layers(args.layers),
        "normals": None if args.normals == "none" else args.normals,
    }
    quiet_warp()
    start = time.perf_counter()
    folder.mkdir(parents=True, exist_ok=True)
    model, how, fit_path = resolve_model(args.model)
    where = f"cluster {args.cluster}" if args.cluster else f"{args.workers} worker(s)"
    print(f"{len(clips)} clips onto {model.name} ({how}) -> {folder}/, {where}")
    results = run_library(
        fit_path,
        clips,
        folder,
        options,
        {"fit": args.model, "fit_source": how},
        workers=args.workers,
        report=lambda line: print(line, flush=True),
        cluster=getattr(args, "cluster", None),
    )
    done = [r for r in results if r.status == "done"]
    failed = [r for r in results if r.status == "failed"]
    skipped = len(results) - len(done) - len(failed)
    per_clip = sum(r.seconds for r in done) / max(len(done), 1)
    print(
        f"{len(done)} written ({per_clip:.1f} s per clip), {skipped} skipped, "
        f"{len(failed)} failed; wall {time.perf_counter() - start:.1f} s"
    )
    if args.summary_json:
        rows = [asdict(r) for r in results]
        write_text_atomic(args.summary_json, json.dumps(rows, indent=1) + "\n")
    if failed:
        print("failed clips:")
        for r in failed:
            print(f"  {r.clip}: {r.message}")
        return 2 if any(r.exit_code == 2 for r in failed) else 3
    return 0


def parse_fps(value):
    """--fps: None or a positive rate; InputError otherwise."""
    if value is None:
        return None
    if not (value > 0 and value < 1e4):
        raise InputError(f"--fps {value:g}: expected a positive frame rate such as 24, 30 or 60")
    return float(value)


def parse_layers(text: str) -> tuple[str, ...]:
    """--layers "skin,muscles,...": the names, checked; InputError otherwise."""

    names = tuple(x.strip() for x in str(text).split(",") if x.strip())
    bad = [x for x in names if x not in LAYERS]
    if bad or not names:
        raise InputError(
            f"--layers {text!r}: expected a comma-separated list of {', '.join(LAYERS)}"
        )
    return names


def parse_rest_frame(text: str):
    """--rest-frame: "auto", None for "none", or a frame number; InputError otherwise."""
    key = str(text).strip().lower()
    if key in ("auto", "none"):
        return None if key == "none" else "auto"
    if key.isdigit():
        return int(key)
    raise InputError(f"--rest-frame {text!r}: expected auto, none or a frame number")


def quality_report(result) -> str:
    """What a run's stage is worth, as `animate` and `demo` print it: the skin's volume and
    strain, the floor contact (`format_floor`) and the layer table (`layer_table`) of a
    `sim.app.animate.AnimationResult`."""
    m = result.metrics
    lines = [
        f"deformation: skin volume |V/V0 - 1| mean {m['volume_mean_abs_dev']:.4f}, max "
        f"{m['volume_max_abs_dev']:.4f}; RMS edge strain {m['strain_rms']:.4f}"
    ]
    if result.floor:
        lines.append(format_floor(result.floor))
    if result.layer_metrics:
        lines.append(layer_table(result.layer_metrics))
    return "\n".join(lines)


def format_floor(floor: dict) -> str:
    """Summary lines of `sim.app.animate.AnimationResult.floor` (millimetres, m/s)."""
    text = (
        f"floor: lowest skin point {1e3 * floor['lowest_min_m']:+.1f} to "
        f"{1e3 * floor['lowest_max_m']:+.1f} mm, more than 5 mm below on "
        f"{100 * floor['frames_below_5mm']:.1f} % of frames"
    )
    if "support_max_above_m" in floor:
        text += (
            f"; on support frames ({100 * floor['support_fraction']:.0f} %) at most "
            f"{1e3 * floor['support_max_above_m']:.1f} mm above"
        )
    if "sliding_median_mps" in floor:
        text += (
            f"\n  foot sliding (supporting foot, horizontal): median "
            f"{floor['sliding_median_mps']:.3f} m/s, 95th percentile "
            f"{floor['sliding_p95_mps']:.3f} m/s"
        )
    if "grounding" in floor:
        text += f"\n  grounding: {floor['grounding']}"
    return text


def layer_table(layers: dict) -> str:
    """The `sim.layer_metrics` results of ours, LBS and DQS as a small text table."""
    first = next(iter(layers.values()))
    lines = [
        f"layers on {first.get('layer_frames', 0)} frames (muscles > 2 mm outside the skin, "
        "bones outside beyond rest, self-intersecting triangle pairs, sharp-fold edge share):",
        f"  {'':10s} {'muscles out':>11s} {'deepest':>9s} {'bones':>8s} {'self-int':>8s}"
        f" {'folds':>7s}  worst places",
    ]
    for name, m in layers.items():
        lines.append(
            f"  {name:10s} {m['muscle_outside_share_max'] * 100:10.2f}%"
            f" {m['muscle_outside_max_m'] * 1000:6.1f} mm"
            f" {m['bone_outside_excess_max_m'] * 1000:5.1f} mm"
            f" {m['self_intersections_max']:8.0f} {m['sharp_fold_share_max'] * 100:6.2f}%"
            f"  muscles {m['muscle_outside_worst_group']}"
            f" (frame {m['muscle_outside_worst_frame']}),"
            f" bone {m['bone_outside_worst']} (frame {m['bone_outside_worst_frame']}),"
            f" folds {m.get('sharp_fold_worst_region', '-')}"
        )
    return "\n".join(lines)


def write_gif(stage: Path, path: Path, first: int, count: int, fps: float, pictures: int = 24):
    """Render about `pictures` evenly spaced frames of `stage` into an animation at `path`
    (GIF; MP4 when imageio-ffmpeg is installed and the name ends in .mp4)."""

    step = max(1, count // pictures)
    frames = list(range(first, first + count, step))
    images = render_stage_frames(stage, frames, "side", 480, 360)
    written = write_animation(path, images, fps / step)
    print(f"wrote {written} ({len(frames)} pictures at {fps / step:.3g} per second)")
    return written
