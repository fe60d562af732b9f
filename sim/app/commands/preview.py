"""`anatomorph preview`: render frames of a stage written by anatomorph into a contact sheet
(.png) or a short animation (.gif, or .mp4 where imageio-ffmpeg is installed).

Reads from `args`: stage (the .usdc / .usda), frames ("0,60,120", "0:300:60" or None for 6
frames spread over the clip), output (.png / .gif / .mp4), width, height, view, skin_opacity,
columns (None: up to 4 per row), fixed_camera (frame all frames at once instead of following
the body), fps (animation speed; None: the stage's).
"""

from __future__ import annotations

import argparse
import itertools
import math
from pathlib import Path

from exports.contact_sheet import contact_sheet, mp4_available, write_animation, write_png
from exports.render import VIEWS, StageReader, render_stage_frames
from scenes.errors import InputError
from sim.app.commands.outputs import check_output
from sim.app.commands.progress import Progress
from sim.app.warp_init import quiet_warp

DEFAULT_FRAME_COUNT = 6
#: Pictures one preview renders at most.
MAX_FRAMES = 10_000
OUTPUT_SUFFIXES = (".png", ".gif", ".mp4")
STAGE_SUFFIXES = (".usdc", ".usda", ".usd")


def parse_frames(text: str | None, start: float, end: float) -> list[int]:
    """Frame numbers from "a,b,c" or "start:stop[:step]" (stop excluded, like Python), or
    `DEFAULT_FRAME_COUNT` frames spread over start..end when `text` is None."""
    import numpy as np

    if text is None or not text.strip():
        n = DEFAULT_FRAME_COUNT if end > start else 1
        return sorted({round(float(f)) for f in np.linspace(start, end, n)})
    text = text.strip()
    try:
        if ":" in text:
            parts = [int(p) if p.strip() else None for p in text.split(":")]
            if len(parts) not in (2, 3):
                raise ValueError
            a = int(start) if parts[0] is None else parts[0]
            b = int(end) + 1 if parts[1] is None else parts[1]
            step = 1 if len(parts) == 2 or parts[2] is None else parts[2]
            if step <= 0:
                raise ValueError
            span = range(a, b, step)
            if len(span) > MAX_FRAMES:
                raise InputError(
                    f"--frames: {text!r} names {len(span)} frames; at most {MAX_FRAMES}"
                )
            frames = list(span)
        else:
            frames = [int(p) for p in text.split(",")]
            if len(frames) > MAX_FRAMES:
                raise InputError(f"--frames: {len(frames)} frames; at most {MAX_FRAMES}")
    except ValueError:
        raise InputError(
            f"--frames: expected frame numbers like 0,60,120 or a range start:stop:step, "
            f"got {text!r}"
        ) from None
    if not frames:
        raise InputError(f"--frames: {text!r} names no frame")
    return frames


def run(args: argparse.Namespace) -> int:
    stage = Path(args.stage)
    if stage.suffix.lower() not in STAGE_SUFFIXES:
        raise InputError(
            f"{stage}: expected a USD stage written by `anatomorph animate` "
            f"({', '.join(STAGE_SUFFIXES)})"
        )
    output = check_output(args.output, OUTPUT_SUFFIXES, {"STAGE": stage}, "-o")
    if output.suffix == ".mp4" and not mp4_available():
        check_output(output.with_suffix(".gif"), (".gif",), {"STAGE": stage}, "-o")
    width, height = int(args.width), int(args.height)
    if not (16 <= width <= 8192 and 16 <= height <= 8192):
        raise InputError(f"--width/--height: expected 16..8192 pixels, got {width} x {height}")
    opacity = float(getattr(args, "skin_opacity", 0.35))
    view = getattr(args, "view", "side")
    if view not in VIEWS:
        raise InputError(f"--view: expected one of {', '.join(VIEWS)}, got {view!r}")
    if not 0.0 <= opacity <= 1.0:
        raise InputError(f"--skin-opacity: expected a number in [0, 1], got {opacity:g}")
    columns = getattr(args, "columns", None)
    if columns is not None and not 1 <= columns <= 64:
        raise InputError(f"--columns: expected 1 to 64 pictures per row, got {columns}")
    speed = getattr(args, "fps", None)
    if speed is not None and not (math.isfinite(speed) and 0.1 <= speed <= 1000.0):
        raise InputError(f"--fps: expected 0.1 to 1000 pictures per second, got {speed:g}")
    quiet_warp()
    reader = StageReader(stage)
    frames = parse_frames(getattr(args, "frames", None), reader.start, reader.end)
    for f in frames:
        reader.check_frame(f)
    with Progress("preview", "frame", total=len(frames)) as bar:
        images = render_stage_frames(
            reader,
            frames,
            view,
            width,
            height,
            opacity,
            follow=not getattr(args, "fixed_camera", False),
            progress=lambda _: bar.update_to(bar.done + 1),
        )
    fps = reader.fps
    if output.suffix.lower() == ".png":
        labels = [f"frame {f}  ({(f - reader.start) / fps:.2f} s)" for f in frames]
        title = f"{Path(args.stage).name}: {reader.body or 'body'}, {view} view"
        sheet = contact_sheet(images, labels, columns, title=title)
        written = write_png(output, sheet)
        print(f"wrote {written} ({len(frames)} frames, {sheet.shape[1]} x {sheet.shape[0]})")
        return 0
    if speed is None:
        # Evenly spaced frames play at the clip's own speed; others at 10 pictures a second.
        steps = {b - a for a, b in itertools.pairwise(frames)}
        step = steps.pop() if len(steps) == 1 else 0
        speed = fps / step if step > 0 else 10.0
    written = write_animation(output, images, speed)
    note = "" if written.suffix == output.suffix else " (imageio-ffmpeg not installed: GIF)"
    print(f"wrote {written} ({len(frames)} frames at {speed:.3g} fps){note}")
    return 0
