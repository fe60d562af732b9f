"""The `anatomorph` command line. Imports stay lazy so `anatomorph --help` is fast: each
subcommand imports what it needs only when it runs."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from scenes.errors import InputError


def _cmd_bodies(args: argparse.Namespace) -> int:
    from sim.commands import bodies

    return bodies.run(args)


def _cmd_demo(args: argparse.Namespace) -> int:
    from sim.commands import demo

    return demo.run(args)


def _cmd_fit(args: argparse.Namespace) -> int:
    from sim.commands import fit

    return fit.run(args)


def _cmd_bench(args: argparse.Namespace) -> int:
    from sim.commands import bench

    return bench.run(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="anatomorph",
        description=(
            "Anatomy-based human body animation: fit a generic model of bones and muscles "
            "inside a skin mesh, drive it with motion capture, deform muscles and skin with "
            "Warp kernels and export the result to USD."
        ),
        epilog="Run `anatomorph COMMAND --help` for the options of one command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser(
        "bodies",
        help="list the built-in bodies (height, mass estimate, vertex count)",
        description=(
            "List the built-in MakeHuman bodies with their macro parameters, height, mass "
            "estimate (skin volume x 1000 kg/m^3) and vertex count."
        ),
    )
    p.add_argument("--json", action="store_true", help="print machine-readable JSON instead")
    p.set_defaults(func=_cmd_bodies)

    p = sub.add_parser(
        "demo",
        help="run the built-in demo on real data",
        description=(
            "Run the most complete pipeline that exists on the built-in body `john` and the "
            "CMU walk clip, and print what each stage produced."
        ),
    )
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser(
        "fit",
        help="fit the generic bones and muscles inside a skin -> NAME.fit.npz (+ NAME.xml)",
        description=(
            "Fit the generic anatomical model (MyoFullBody: 102 bones, 416 muscles) inside a "
            "skin: scale it onto the skin skeleton (paper §4.2, fingers and toes included), "
            "give the muscles eq. 1 scaled PCSA slices (§4.3), morph them to fill the room "
            "between bones and skin (§4.4), and measure the fit. Writes the fitted model "
            "(.npz), its MuJoCo articulated body (MJCF, same name with .xml) and optionally a "
            "JSON report of the fit-quality criteria."
        ),
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--body", help="a built-in body (see `anatomorph bodies`)")
    source.add_argument("--skin", help="your own skin mesh (OBJ, PLY, STL, GLB); needs --skeleton")
    p.add_argument("--skeleton", help="skeleton JSON for --skin (schema in README)")
    p.add_argument("-o", "--output", required=True, help="fitted model to write (.npz)")
    p.add_argument("--report", help="also write the fit-quality criteria as JSON here")
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="fit parameter, repeatable: cross_ratio (0.4), fat_margin (0.003 m), "
        "max_dilation (2.5), n_slices (5), n_rays (20), morph_method (direct|iterative), "
        "belly_profile (sine|uniform), fit_bones_inside (true), "
        "cross_scale_override (SEGMENT:FACTOR,...)",
    )
    p.add_argument("--no-mjcf", action="store_true", help="do not write the MuJoCo model")
    p.set_defaults(func=_cmd_fit)

    p = sub.add_parser(
        "bench",
        help="measure speed: drive, fit, frame, usd (medians on this machine)",
        description="Run the speed benchmarks and compare them with the targets.",
    )
    p.add_argument(
        "target", nargs="?", default="all", choices=["drive", "fit", "frame", "usd", "all"]
    )
    p.add_argument("--json", help="also write the results as JSON here")
    p.add_argument("--repeats", type=int, default=3, help="repeats per measurement (median)")
    p.add_argument("--body", default="john", help="built-in body to measure on (default: john)")
    p.set_defaults(func=_cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] | None = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return func(args)
    except InputError as exc:
        print(f"anatomorph {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        # numerical trouble (sim.drive.SimulationError, fitting errors) names frame and part
        if type(exc).__module__.split(".")[0] not in ("sim", "fitting", "scenes", "exports"):
            raise
        print(f"anatomorph {args.command}: error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"anatomorph {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
