"""`anatomorph skeleton`: find the skeleton, digit landmarks and weights of a bare scan."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from exports.skeleton_picture import skeleton_picture
from scenes.body import auto_rig_user_body, save_skeleton_json
from scenes.skeleton import Skeleton
from sim.app.commands.outputs import check_output
from sim.app.warp_init import quiet_warp


def unturned(body, frame):
    """`body` with its points turned back by the frame's heading, so that the skeleton JSON's
    axis labels (`up`, `front`) describe the mesh file exactly."""

    sk = body.skeleton
    turn = frame.axes_from_canonical
    return replace(
        body,
        vertices=turn(body.vertices),
        skeleton=Skeleton(sk.names, sk.parents, turn(sk.heads), turn(sk.tails)),
        landmarks={k: turn(v) for k, v in body.landmarks.items()},
    )


def run(args: argparse.Namespace) -> int:
    output = check_output(args.output, (".json",))
    quiet_warp()
    start = time.perf_counter()
    body, report = auto_rig_user_body(args.mesh, unit=args.unit, up=args.up)
    frame = report.scan_frame
    save_skeleton_json(
        unturned(body, frame),
        output,
        unit=frame.unit or frame.unit_m,
        up=frame.up,
        front=frame.front,
    )
    written = [output]
    if not args.no_picture:
        stem = output.name.removesuffix(".json")
        written.append(skeleton_picture(body, output.with_name(stem + ".png")))
    print("\n".join(report.lines()))
    print(f"total {time.perf_counter() - start:.2f} s")
    print(
        f"{len(body.skeleton.names)} joints and {len(body.landmarks)} landmarks in the file's "
        f"own unit and axes (unit {frame.unit or frame.unit_m}, up {frame.up}, front "
        f"{frame.front}); `anatomorph fit --skin {args.mesh} --skeleton {output}` uses them"
    )
    print("wrote " + ", ".join(str(p) for p in written))
    return 0
