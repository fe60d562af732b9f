"""`anatomorph fit`: fit the generic model into a built-in body or a user skin."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from scenes.atomic import write_text_atomic
from scenes.errors import InputError
from sim.commands.outputs import check_output


def _write_json_atomically(path: Path, payload: dict) -> None:
    write_text_atomic(path, json.dumps(payload, indent=1, sort_keys=True) + "\n")


def load_body(args: argparse.Namespace, report: list[str] | None = None):
    """The Body named by --body, or read from --skin (with --skeleton, or rigged from the
    template; its summary lines go to `report`)."""
    from scenes.body import builtin_body, load_user_body

    unit, up = getattr(args, "unit", None), getattr(args, "up", None)
    if (unit or up) and (args.body or args.skeleton):
        raise InputError(
            "--unit / --up are for a --skin without --skeleton (a skeleton JSON gives its own)"
        )
    if args.body:
        return builtin_body(args.body)
    return load_user_body(args.skin, args.skeleton, unit=unit, up=up, report=report)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from fitting.fit import STAGES, FitParams, fit_body
    from sim.commands.runtime import quiet_warp
    from sim.commands.settings import apply_settings, parse_assignments

    output = check_output(args.output, (".npz",))
    report_path = check_output(args.report, (".json",)) if args.report else None
    params = apply_settings(FitParams(), parse_assignments(args.set))
    quiet_warp()
    start = time.perf_counter()
    rig_lines: list[str] = []
    body = load_body(args, rig_lines)
    if rig_lines:
        print("\n".join(rig_lines))
    bar = tqdm(total=len(STAGES), desc="fit", unit="stage", file=sys.stderr, disable=None)

    def progress(stage: str) -> None:
        if bar.n < STAGES.index(stage):
            bar.update(STAGES.index(stage) - bar.n)
        bar.set_postfix_str(stage)

    model = fit_body(body, params, progress=progress)
    bar.update(len(STAGES) - bar.n)
    bar.close()
    from fitting.criteria import format_criteria_table

    mjcf = None
    if not args.no_mjcf:
        from sim.articulated import articulated_from_fitted

        mjcf = output.with_suffix("").with_suffix(".xml")
        if output.name.endswith(".fit.npz"):
            mjcf = output.with_name(output.name[: -len(".fit.npz")] + ".xml")
        articulated_from_fitted(model).save_mjcf(mjcf)
    model.save(output)
    picture = None
    if not args.no_picture:
        from exports.render import fit_picture

        picture = output.with_name(output.name.removesuffix(".npz").removesuffix(".fit") + ".png")
        fit_picture(model, picture)
    if report_path:
        _write_json_atomically(report_path, model.metadata)
    seconds = model.metadata["stage_seconds"]
    print(f"fitted {body.name}: {len(model.muscle_names)} muscles, {len(model.bone_names)} bones")
    print("stage seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in seconds.items()))
    print(f"total {time.perf_counter() - start:.2f} s")
    print(format_criteria_table(model.metadata["criteria"]))
    print(f"limits that stopped the slices: {model.metadata['limit_counts']}")
    written = [output, mjcf, picture, report_path]
    print("wrote " + ", ".join(str(p) for p in written if p))
    return 0
