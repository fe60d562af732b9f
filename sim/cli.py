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
    except KeyboardInterrupt:
        print(f"anatomorph {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
