"""`anatomorph fit`: fit the generic model into a built-in body or a user skin."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from fitting.fit import STAGES, FitParams, fit_body
from scenes.atomic import write_text_atomic
from scenes.body import builtin_body, load_user_body
from scenes.errors import InputError
from sim.app.commands.outputs import check_distinct, check_output
from sim.app.commands.progress import Progress
from sim.app.settings import apply_settings, parse_assignments
from sim.app.warp_init import quiet_warp


def _write_json_atomically(path: Path, payload: dict) -> None:
    write_text_atomic(path, json.dumps(payload, indent=1, sort_keys=True) + "\n")


def load_body(args: argparse.Namespace, report: list[str] | None = None):
    """The Body named by --body, or read from --skin (with --skeleton, or rigged from the
    template; its summary lines go to `report`)."""

    unit, up = getattr(args, "unit", None), getattr(args, "up", None)
    if (unit or up) and (args.body or args.skeleton):
        raise InputError(
            "--unit / --up are for a --skin without --skeleton (a skeleton JSON gives its own)"
        )
    if args.body:
        return builtin_body(args.body)
    return load_user_body(args.skin, args.skeleton, unit=unit, up=up, report=report)


def output_paths(args: argparse.Namespace) -> dict[str, Path | None]:
    """Every file `fit` will write, checked before any work (`sim.app.commands.outputs`):
    the model, its MJCF (NAME.xml), the fit picture (NAME.png) and the report."""
    inputs = {"--skin": args.skin, "--skeleton": args.skeleton}
    output = check_output(args.output, (".npz",), inputs, "-o")
    stem = output.name.removesuffix(".npz").removesuffix(".fit")
    paths = {"-o": output, "MJCF": None, "picture": None, "--report": None}
    if not args.no_mjcf:
        paths["MJCF"] = check_output(
            output.with_name(stem + ".xml"), (".xml",), inputs, "MJCF (--no-mjcf skips it)"
        )
    if not args.no_picture:
        paths["picture"] = check_output(
            output.with_name(stem + ".png"),
            (".png",),
            inputs,
            "fit picture (--no-picture skips it)",
        )
    if args.report:
        paths["--report"] = check_output(args.report, (".json",), inputs, "--report")
    check_distinct(paths.items())
    return paths


def run(args: argparse.Namespace) -> int:
    paths = output_paths(args)
    output, mjcf, picture, report_path = paths.values()
    params = apply_settings(FitParams(), parse_assignments(args.set))
    quiet_warp()
    start = time.perf_counter()
    rig_lines: list[str] = []
    body = load_body(args, rig_lines)
    if rig_lines:
        print("\n".join(rig_lines))
    bar = Progress("fit", "stage", total=len(STAGES))

    def progress(stage: str) -> None:
        bar.update_to(max(bar.done, STAGES.index(stage)))
        bar.note(stage)

    with bar:
        model = fit_body(body, params, progress=progress)
        bar.update_to(len(STAGES))
    from fitting.criteria import format_criteria_table

    new = [p for p in paths.values() if p is not None and not p.exists()]
    try:
        if mjcf is not None:
            from sim.articulated import articulated_from_fitted

            articulated_from_fitted(model).save_mjcf(mjcf)
        model.save(output)
        if picture is not None:
            from exports.render import fit_picture

            fit_picture(model, picture)
        if report_path:
            _write_json_atomically(report_path, {"written_by": "anatomorph", **model.metadata})
    except BaseException:
        for path in new:  # no MJCF or picture without its model: all or none of the new files
            path.unlink(missing_ok=True)
        raise
    seconds = model.metadata["stage_seconds"]
    print(f"fitted {body.name}: {len(model.muscle_names)} muscles, {len(model.bone_names)} bones")
    print("stage seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in seconds.items()))
    print(f"total {time.perf_counter() - start:.2f} s")
    print(format_criteria_table(model.metadata["criteria"]))
    print(f"limits that stopped the slices: {model.metadata['limit_counts']}")
    written = [output, mjcf, picture, report_path]
    print("wrote " + ", ".join(str(p) for p in written if p))
    return 0
