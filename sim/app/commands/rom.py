"""`anatomorph rom`: pose a fitted body through the extremes of its major joints (one at a time
and a few combinations), write the stage, print the metrics per pose for ours, LBS and DQS,
and write opaque-skin close-ups of each pose, ours beside LBS."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from scenes.atomic import write_text_atomic
from scenes.errors import InputError
from sim.app.commands.outputs import check_output
from sim.app.models import resolve_model
from sim.app.rom import rom_table, run_rom, select_poses
from sim.app.settings import apply_settings, parse_assignments
from sim.app.warp_init import quiet_warp
from sim.deformer import SimParams


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    inputs = {"FIT_OR_BODY": args.model if str(args.model).endswith(".npz") else None}
    output = check_output(args.output, (".usdc", ".usda"), inputs, "-o")
    params = apply_settings(SimParams(), parse_assignments(args.set))
    poses = select_poses(args.poses)
    if not 1 <= args.ramp <= 1000:
        raise InputError(f"--ramp {args.ramp}: expected a whole number of frames in 1..1000")
    pictures = (
        None
        if args.no_pictures
        else Path(args.pictures or output.with_suffix("").as_posix() + "_closeups")
    )
    if args.summary_json:
        check_output(args.summary_json, (".json",), inputs, "--summary-json")
    quiet_warp()
    model, _, _ = resolve_model(args.model)
    bar = tqdm(desc="rom", unit="pose", file=sys.stderr, disable=None)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    result = run_rom(
        model,
        output,
        params=params,
        poses=poses,
        pictures=pictures,
        ramp=args.ramp,
        progress=progress,
    )
    bar.close()
    print(rom_table(result))
    for method, worst in result.worst.items():
        print(
            f"worst over the poses, {method}: muscles outside "
            f"{worst['muscle_outside_share_max'] * 100:.2f} % (deepest "
            f"{worst['muscle_outside_max_m'] * 1000:.1f} mm, {worst['muscle_outside_worst_group']}"
            f"), bone beyond rest {worst['bone_outside_excess_max_m'] * 1000:.1f} mm "
            f"({worst['bone_outside_worst']}), self-intersecting pairs "
            f"{worst['self_intersections_max']:.0f}, sharp folds "
            f"{worst['sharp_fold_share_max'] * 100:.2f} %"
        )
    if args.summary_json:
        write_text_atomic(args.summary_json, json.dumps(asdict(result), indent=1) + "\n")
    frames = sum(2 * args.ramp + 1 for _ in poses)
    print(
        f"wrote {output} ({len(poses)} poses, {frames} frames at 24 fps, "
        f"{result.seconds['total']:.1f} s)"
        + (f" and {len(result.pictures)} close-ups in {pictures}/" if result.pictures else "")
    )
    return 0
