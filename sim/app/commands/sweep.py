"""`anatomorph sweep`: run the Cartesian product of `--set name=v1,v2,...` SimParams values on
one fitted body and one clip, beside the LBS/DQS baselines (`sim.app.sweep_run`), and print a
summary."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from scenes.errors import InputError
from sim.app.commands.outputs import check_output
from sim.app.commands.progress import Progress
from sim.app.sweep_plan import parse_grid
from sim.app.sweep_run import run_sweep
from sim.app.sweep_tables import summary_table
from sim.app.warp_init import quiet_warp


def run(args: argparse.Namespace) -> int:
    """Arguments: body (built-in body name) or fit (a .fit.npz), motion, set (list of
    "name=v1,v2"), output (folder), workers, frames ("A:B"), mode, usd (bool), cluster
    (Dask scheduler address)."""

    body, fit = getattr(args, "body", None), getattr(args, "fit", None)
    if bool(body) == bool(fit):
        raise InputError("give either --body NAME or --fit FILE.fit.npz (exactly one)")
    if fit and not str(fit).endswith(".npz"):
        raise InputError(f"--fit {fit}: expected a .fit.npz file written by `anatomorph fit`")
    output = Path(args.output)
    if output.exists() and not output.is_dir():
        raise InputError(f"-o {output}: exists and is not a folder")
    grid = parse_grid(getattr(args, "set", None))
    if output.is_dir():  # the tables of an earlier sweep are replaced, anything else refused
        inputs = {"--fit": fit, "--motion": args.motion}
        for name, suffix in (("results.csv", ".csv"), ("results.json", ".json")):
            check_output(output / name, (suffix,), inputs, "-o")
    quiet_warp()
    bar = Progress("sweep", "run")
    progress = bar.update_to
    start = time.perf_counter()
    try:
        result = run_sweep(
            fit or body,
            args.motion,
            grid,
            output=output,
            frames=getattr(args, "frames", None),
            mode=getattr(args, "mode", None) or "kinematic",
            workers=getattr(args, "workers", None),
            usd=bool(getattr(args, "usd", False)),
            cluster=getattr(args, "cluster", None),
            progress=progress,
        )
    finally:
        bar.close()
    plan = result.plan
    n_failed = len(result.failed)
    print(
        f"sweep of {len(plan.runs) - 2} settings + LBS/DQS on {plan.model_name}, "
        f"{plan.motion_path.name} frames {plan.frames_text} ({plan.mode}): "
        f"{len(result.computed)} computed, {len(result.skipped)} already done, "
        f"{n_failed} failed; {time.perf_counter() - start:.1f} s"
    )
    print(summary_table(result.rows))
    print(f"wrote {result.results_csv}, {result.results_json}", end="")
    print(f" and {len(result.plots)} plots in {output / 'plots'}" if result.plots else "")
    if result.lost:
        print(
            f"{len(result.lost)} runs were lost to a dying worker and not recorded; run the same "
            "command again to retry them",
            file=sys.stderr,
        )
        return 1
    return 0
