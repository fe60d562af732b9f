"""The `anatomorph` command line. Imports stay lazy so `anatomorph --help` is fast: each
subcommand imports what it needs only when it runs."""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Callable, Sequence

from scenes.errors import InputError
from sim.app.commands.runtime import Terminated, raise_on_termination
from sim.modes import MODES


def _command(name: str) -> Callable[[argparse.Namespace], int]:
    """`run(args)` of `sim.app.commands.NAME`, imported only when the command runs."""

    def run(args: argparse.Namespace) -> int:
        return importlib.import_module(f"sim.app.commands.{name}").run(args)

    return run


def _scan_frame_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--unit",
        choices=["m", "dm", "cm", "mm"],
        help="the mesh's length unit (default: found from its height, 1.0-2.3 m)",
    )
    p.add_argument(
        "--up",
        help="the mesh's up axis: X, Y, Z, optionally signed (-Z) (default: found from it)",
    )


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
    for add in COMMANDS:
        add(sub)
    return parser


def _add_bodies(sub) -> None:
    """`anatomorph bodies` and its options."""
    p = sub.add_parser(
        "bodies",
        help="list the built-in bodies (height, mass estimate, vertex count)",
        description=(
            "List the built-in MakeHuman bodies with their macro parameters, height, mass "
            "estimate (skin volume x 1000 kg/m^3) and vertex count."
        ),
    )
    p.add_argument("--json", action="store_true", help="print machine-readable JSON instead")
    p.set_defaults(func=_command("bodies"))


def _add_demo(sub) -> None:
    """`anatomorph demo` and its options."""
    p = sub.add_parser(
        "demo",
        help="the built-in demo: john + the CMU walk, end to end, into out/demo/",
        description=(
            "Fit the generic model inside the built-in body john (cached after the first run), "
            "play the bundled CMU walk clip on it (MuJoCo drive, Warp deformation), write the "
            "USD stage out/demo/john_walk.usdc, a contact sheet of the walk and a picture of "
            "the fit, and print how to open the stage."
        ),
    )
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument(
        "--mode",
        choices=MODES,
        default="kinematic",
        help="drive mode (default: kinematic)",
    )
    p.set_defaults(func=_command("demo"))


def _add_fit(sub) -> None:
    """`anatomorph fit` and its options."""
    p = sub.add_parser(
        "fit",
        help="fit the generic bones and muscles inside a skin -> NAME.fit.npz (+ NAME.xml)",
        description=(
            "Fit the generic anatomical model (MyoFullBody: 102 bone meshes, 416 muscles) inside a "
            "skin: scale it onto the skin skeleton (paper §4.2, fingers and toes included), "
            "give the muscles eq. 1 scaled PCSA slices (§4.3), morph them to fill the room "
            "between bones and skin (§4.4), and measure the fit. Writes the fitted model "
            "(.npz), its MuJoCo articulated body (MJCF, same name with .xml) and optionally a "
            "JSON report of the fit-quality criteria."
        ),
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--body", help="a built-in body (see `anatomorph bodies`)")
    source.add_argument(
        "--skin",
        help="your own skin mesh (OBJ, PLY, STL, GLB): a closed body in an A- or T-pose; "
        "without --skeleton its joints, digits and weights are found from the template",
    )
    p.add_argument("--skeleton", help="skeleton JSON for --skin (schema in README); wins")
    _scan_frame_options(p)
    p.add_argument("-o", "--output", required=True, help="fitted model to write (.npz)")
    p.add_argument("--report", help="also write the fit-quality criteria as JSON here")
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="fit parameter, repeatable: cross_ratio (0.4), fat_margin (0.003 m), "
        "max_dilation (2.5), n_slices (5), n_rays (20), morph_method (direct|iterative), "
        "belly_profile (sine|uniform), fit_bones_inside (true), bone_margin (0.002 m), "
        "cross_scale_override (SEGMENT:FACTOR,...); skin anchoring: anchoring.k_nearest (3), "
        "anchoring.blend_width (0.02 m), anchoring.bone_weights (auto|skin|distance), "
        "anchoring.far_skin (0.03 m; inf: off), "
        "anchoring.* (fitting/anchoring.py AnchorParams)",
    )
    p.add_argument("--no-mjcf", action="store_true", help="do not write the MuJoCo model")
    p.add_argument(
        "--no-picture",
        action="store_true",
        help="do not render the front/side/back picture of the fit (NAME.png)",
    )
    p.set_defaults(func=_command("fit"))


def _add_skeleton(sub) -> None:
    """`anatomorph skeleton` and its options."""
    p = sub.add_parser(
        "skeleton",
        help="find the joints, digit landmarks and weights of a bare scan -> skeleton JSON",
        description=(
            "Register the MakeHuman template (joint cubes, finger and toe joints, painted "
            "weights) to a closed human scan in an A- or T-pose: unit, up axis and facing "
            "from the mesh, macro shape and arm / leg angles, then a non-rigid fit. Writes "
            "the 31 joints and the landmarks as a skeleton JSON in the mesh file's own unit "
            "and axes (to check, edit and give to `fit --skeleton`) and a picture of them "
            "inside the translucent skin (same name, .png)."
        ),
    )
    p.add_argument("mesh", help="the scan (OBJ, PLY, STL, GLB), closed")
    p.add_argument("-o", "--output", required=True, help="skeleton JSON to write (.json)")
    _scan_frame_options(p)
    p.add_argument("--no-picture", action="store_true", help="do not render the picture")
    p.set_defaults(func=_command("skeleton"))


def _add_animate(sub) -> None:
    """`anatomorph animate` and its options."""
    p = sub.add_parser(
        "animate",
        help="play a BVH clip on a fitted model and write USD",
        description=(
            "Play a motion-capture clip (BVH) on a fitted model: retarget it onto the fitted "
            "skeleton, drive the MuJoCo body (kinematic playback or mocap-tracking physics), "
            "deform muscles and skin with Warp every frame, and stream the result to a USD "
            "stage. Given a built-in body name instead of a .fit.npz, the body is fitted first "
            "and the fit cached in ~/.cache/anatomorph/fits/ (or $ANATOMORPH_CACHE/fits/)."
        ),
    )
    p.add_argument("model", metavar="FIT_OR_BODY", help="a .fit.npz file or a built-in body name")
    p.add_argument(
        "--motion",
        required=True,
        nargs="+",
        metavar="BVH_OR_FOLDER",
        help="the BVH clip; or several clips and/or folders of .bvh files (a mocap library: "
        "one stage per clip in the folder -o, clips already done with the same inputs skipped, "
        "failures listed at the end)",
    )
    p.add_argument(
        "-o",
        "--output",
        required=True,
        help="USD stage to write (.usdc or .usda); for several clips, the folder to write "
        "CLIP.usdc into",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="clips animated at once, in separate processes (several clips only; default 1)",
    )
    p.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="run the clips on this Dask distributed scheduler (tcp://host:8786) instead of "
        "local processes; the stages come back here (several clips only)",
    )
    p.add_argument(
        "--mode",
        choices=MODES,
        default="kinematic",
        help="kinematic: joint rotations played back; tracked: physics with floor contact "
        "following the clip through weld constraints (default: kinematic)",
    )
    p.add_argument(
        "--frames",
        metavar="A:B",
        help="clip frames A to B-1 (default: the whole clip; a BVH whose frame 0 is its rest "
        "T-pose starts at frame 1)",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="simulation parameter, repeatable: edge_stiffness (1.0), anchor_stiffness (1.0), "
        "iterations (10), bulge_gain (1.0), damping (0.1), inertia (0.0), ...",
    )
    p.add_argument("--mapping", help="JSON joint-name map for BVHs with other joint names")
    _animate_stage_options(p)
    p.set_defaults(func=_command("animate"))


def _animate_stage_options(p: argparse.ArgumentParser) -> None:
    """`animate`'s options of the rest pose, the frame rate and what the stage holds."""
    p.add_argument(
        "--rest-frame",
        dest="rest_frame",
        default="auto",
        metavar="auto|none|N",
        help="the BVH's rest pose, matched to the body's: auto (default: a T- or A-pose first "
        "frame, found by its pose and left out of the animation; else the zero rotations if they "
        "are a human pose; else the clip's most neutral frame), none (zero rotations) or a frame "
        "number",
    )
    p.add_argument(
        "--fps",
        type=float,
        help="resample the clip to this frame rate before the drive (rotations by slerp, "
        "positions linearly), e.g. 24, 25, 30 or 60 for a DCC's scene rate (default: the clip's)",
    )
    p.add_argument(
        "--layers",
        default="skin,muscles,bones,skeleton",
        help="comma-separated parts of the stage to write: skin, muscles, bones, skeleton "
        "(default: all)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="fail, instead of warning, when a BVH joint maps to nothing or a segment of ours "
        "is driven by no BVH joint",
    )
    p.add_argument(
        "--normals",
        choices=["none", "static", "per_frame"],
        default="none",
        help="skin normals in the stage: none (viewers compute them from each frame, the "
        "default), static (rest normals once) or per_frame (authored every frame)",
    )
    p.add_argument("--summary-json", help="also write the run summary as JSON here")
    p.add_argument(
        "--gif",
        metavar="PATH",
        help="also render a short animation of the result (GIF; MP4 if imageio-ffmpeg is "
        "installed and PATH ends in .mp4)",
    )


def _add_rom(sub) -> None:
    """`anatomorph rom` and its options."""
    p = sub.add_parser(
        "rom",
        help="range of motion: every major joint at its extremes, metrics and close-ups",
        description=(
            "Pose a fitted body through the extremes of each major joint, one at a time and "
            "in a few combinations (hip flexion to 110 and abduction to 45 degrees, knee to "
            "140, ankle both ways, shoulder abduction and flexion to 170, elbow to 145, forearm "
            "twist, wrist flexion and extension, trunk flexion, side bend and twist, neck; sit, "
            "squat, lunge, arms overhead). Writes the stage (each pose ramps up from rest and "
            "back), prints per pose for ours, usd-core LBS and DQS: muscle surface points more "
            "than 2 mm outside the skin and the deepest, bones outside beyond rest, "
            "self-intersecting skin triangle pairs, sharp-fold edge share and RMS edge strain, "
            "and writes an opaque-skin close-up of each pose, ours beside LBS."
        ),
    )
    p.add_argument("model", metavar="FIT_OR_BODY", help="a .fit.npz file or a built-in body name")
    p.add_argument("-o", "--output", required=True, help="USD stage to write (.usdc or .usda)")
    p.add_argument(
        "--poses",
        help='comma-separated pose names (default: all; `python -c "from sim.app.rom import '
        'pose_names; print(pose_names())"` lists them)',
    )
    p.add_argument(
        "--pictures",
        metavar="DIR",
        help="folder for the close-ups (default: next to the stage, STAGE_closeups/)",
    )
    p.add_argument("--no-pictures", action="store_true", help="write no close-ups")
    p.add_argument(
        "--ramp", type=int, default=8, help="frames from rest to each extreme (default 8)"
    )
    p.add_argument(
        "--set", action="append", metavar="NAME=VALUE", help="simulation parameter (as animate)"
    )
    p.add_argument("--summary-json", help="also write the per-pose metrics as JSON here")
    p.set_defaults(func=_command("rom"))


def _add_preview(sub) -> None:
    """`anatomorph preview` and its options."""
    p = sub.add_parser(
        "preview",
        help="render frames of a stage written by anatomorph to a contact sheet or GIF",
        description=(
            "Render frames of a USD stage written by `anatomorph animate` on the CPU (Warp ray "
            "casting: translucent skin, muscles coloured by group, bones, floor shadow) into a "
            "PNG contact sheet, an animated GIF, or an MP4 when imageio-ffmpeg is installed."
        ),
    )
    p.add_argument("stage", help="a .usdc/.usda written by anatomorph")
    p.add_argument(
        "--frames",
        help="frames as 0,60,120 or START:STOP:STEP (default: 6 frames spread over the clip)",
    )
    p.add_argument("-o", "--output", required=True, help="picture to write: .png, .gif or .mp4")
    p.add_argument("--width", type=int, default=640, help="pixels per frame (default 640)")
    p.add_argument("--height", type=int, default=480, help="pixels per frame (default 480)")
    p.add_argument(
        "--view",
        default="side",
        choices=["front", "side", "back", "left", "right"],
        help="camera direction (default: side)",
    )
    p.add_argument(
        "--skin-opacity",
        dest="skin_opacity",
        type=float,
        default=0.35,
        help="0 hides the skin, 1 is opaque (default 0.35)",
    )
    p.add_argument("--columns", type=int, help="pictures per row of the sheet (default: up to 4)")
    p.add_argument(
        "--fixed-camera", action="store_true", help="keep the camera still (default: follow)"
    )
    p.add_argument("--fps", type=float, help="animation speed (default: the clip's)")
    p.set_defaults(func=_command("preview"))


def _add_sweep(sub) -> None:
    """`anatomorph sweep` and its options."""
    p = sub.add_parser(
        "sweep",
        help="run a clip over a grid of simulation parameters; metrics, plots, LBS/DQS beside",
        description=(
            "Run the same clip with every combination of the given simulation parameter values "
            "(Cartesian product) in parallel worker processes, or on a Dask cluster. Each run's "
            "deformation metrics go to OUT/results.csv and .json, with linear blend and "
            "dual-quaternion skinning (usd-core, MakeHuman weights) on the same motion as "
            "reference rows; plots of each metric against each varied parameter go to "
            "OUT/plots/. Finished runs are kept in OUT/runs/: running the same command again "
            "only computes what is missing. A failing run is recorded with its error."
        ),
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--body", help="a built-in body (fitted once and cached)")
    source.add_argument("--fit", help="a fitted model (.fit.npz)")
    p.add_argument("--motion", required=True, help="the BVH clip")
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=V1,V2,...",
        help="values of a simulation parameter to sweep, repeatable "
        "(e.g. --set edge_stiffness=0.1,1,10 --set iterations=5,20)",
    )
    p.add_argument("-o", "--output", required=True, help="sweep folder")
    p.add_argument("--workers", type=int, help="worker processes (default: min(2, CPUs))")
    p.add_argument("--frames", metavar="A:B", help="clip frames A to B-1 (default: whole clip)")
    p.add_argument("--mode", choices=MODES, default="kinematic")
    p.add_argument("--usd", action="store_true", help="also write a USD stage per run")
    p.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="hand the runs to a running Dask scheduler (e.g. tcp://127.0.0.1:8786); an "
        "address that does not answer as one within 20 s fails",
    )
    p.set_defaults(func=_command("sweep"))


def _add_bench(sub) -> None:
    """`anatomorph bench` and its options."""
    p = sub.add_parser(
        "bench",
        help="measure speed: drive, fit, frame, usd, skeleton (medians on this machine)",
        description="Run the speed benchmarks and compare them with the targets.",
    )
    p.add_argument(
        "target",
        nargs="?",
        default="all",
        choices=["drive", "fit", "frame", "usd", "skeleton", "all"],
    )
    p.add_argument("--json", help="also write the results as JSON here")
    p.add_argument("--repeats", type=int, default=3, help="repeats per measurement (median)")
    p.add_argument("--body", default="john", help="built-in body to measure on (default: john)")
    p.set_defaults(func=_command("bench"))


#: The subcommands in the order `--help` lists them.
COMMANDS = (
    _add_bodies,
    _add_demo,
    _add_fit,
    _add_skeleton,
    _add_animate,
    _add_rom,
    _add_preview,
    _add_sweep,
    _add_bench,
)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] | None = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2

    raise_on_termination()
    try:
        return func(args)
    except InputError as exc:
        print(f"anatomorph {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        # the disk filled up, a folder vanished, permissions changed while running
        where = f"{exc.filename}: " if exc.filename else ""
        print(
            f"anatomorph {args.command}: error: {where}{exc.strerror or exc}; nothing was "
            "written under the output name",
            file=sys.stderr,
        )
        return 2
    except Terminated as exc:
        print(f"anatomorph {args.command}: {exc}; temporary files removed", file=sys.stderr)
        return 128 + exc.signum
    except RuntimeError as exc:
        if type(exc).__module__.startswith("pxr"):
            # usd-core could not write (full disk, ...): its message is many lines
            print(f"anatomorph {args.command}: error: {usd_error_line(exc)}", file=sys.stderr)
            return 2
        # numerical trouble (sim.drive.SimulationError, fitting errors) names frame and part
        if type(exc).__module__.split(".")[0] not in ("sim", "fitting", "scenes", "exports"):
            raise
        print(f"anatomorph {args.command}: error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"anatomorph {args.command}: interrupted", file=sys.stderr)
        return 130


def usd_error_line(exc: BaseException) -> str:
    """One line from a usd-core error (`pxr.Tf.ErrorException` names each error's C++ function
    and source file before the commentary in quotes): the first error's commentary."""

    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    for line in lines:
        found = re.search(r" : '(.+)'$", line)
        if found:
            return f"usd-core: {found.group(1)}"
    return f"usd-core: {lines[0] if lines else type(exc).__name__}"


if __name__ == "__main__":
    sys.exit(main())
