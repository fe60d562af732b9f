"""`anatomorph demo`: the built-in body `john` and the CMU walk, end to end, into out/demo/.

fit (or reuse the cached fit) -> MuJoCo body -> retargeted walk -> Warp deformation every
frame -> USD stage -> contact sheet of the walk and a picture of the fit.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from exports.contact_sheet import contact_sheet, write_png
from exports.render import fit_picture, render_stage_frames
from scenes.errors import InputError
from scenes.mocap import WALK
from sim.app.animate import animate
from sim.app.commands.animate import quality_report
from sim.app.commands.outputs import check_output
from sim.app.commands.progress import Progress
from sim.app.models import resolve_model
from sim.app.warp_init import quiet_warp


def run(args: argparse.Namespace) -> int:
    from fitting.criteria import format_criteria_table

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    for name in ("john_fit.png", "john_walk.usdc", "john_walk.png"):
        check_output(out / name, (Path(name).suffix,), None, "--out")
    quiet_warp()
    start = time.perf_counter()
    print("anatomorph demo: john (MakeHuman) + CMU walk (subject 7, trial 1) -> USD", flush=True)

    model, how, fit_path = resolve_model("john")
    fit_s = time.perf_counter() - start
    print(f"\nfit: {how} ({fit_s:.1f} s) -> {fit_path}")
    for line in format_criteria_table(model.metadata["criteria"]).splitlines():
        print("   " + line)
    fit_png = fit_picture(model, out / "john_fit.png")

    stage = out / "john_walk.usdc"
    with Progress("animate", "frame") as bar:
        result = animate(model, WALK, stage, mode=args.mode, progress=bar.update_to)
    s = result.seconds
    print(
        f"\nanimate ({result.mode}): {result.frames} frames at {result.fps:.0f} fps; "
        f"drive {s.get('drive', 0):.2f} s, setup {s.get('setup', 0):.2f} s, "
        f"deform {s.get('deform', 0):.2f} s, write {s.get('write', 0):.2f} s "
        f"({result.ms_per_frame:.1f} ms per frame)"
    )
    print(quality_report(result))
    first = result.first_frame
    frames = [first + round(i * (result.frames - 1) / 5) for i in range(6)]
    images = render_stage_frames(stage, frames, "side", 480, 360)
    labels = [f"frame {f}  ({(f - first) / result.fps:.2f} s)" for f in frames]
    sheet = write_png(
        out / "john_walk.png", contact_sheet(images, labels, 3, title="john, CMU walk")
    )
    total = time.perf_counter() - start
    print(f"\nwrote {stage} ({result.file_mb:.0f} MB), {sheet}, {fit_png}")
    print(f"total {total:.1f} s")
    print("\nopen the stage:")
    print(f"  usdview {stage}                      (pip install usd-core ships no viewer;")
    print("  usdview comes with OpenUSD builds and NVIDIA's usd tools)")
    print("  Blender: File > Import > Universal Scene Description (.usd*), then press play")
    print("  Omniverse / Houdini: open or reference the file; the timeline is the clip's")
    print("  Hide /Body/Skin to see the muscles and bones move underneath.")
    return 0
