"""Make the README's pictures from the real demo: `python -m sim.app.readme_pictures --out DIR`
(default a folder in the system's temporary directory, never the source tree; `make pictures`
writes the README's own, exports/readme/). The intermediate stages go to a temporary folder
that is removed afterwards. Writes into DIR:

- fit.png: john's fitted model, front/side/back (skin translucent, muscles and bones);
- walk.png: contact sheet of the CMU walk played on john (the demo's stage);
- walk_opaque.png: the same walk from the front with the skin opaque (muscles or bones that
  came through the skin would show);
- elbow.png: the skin at 120 deg of elbow flexion (between the bones), linear blend skinning
  with MakeHuman's weights (usd-core) beside anatomorph, opaque skin over the muscles and
  bones, same camera;
- rom_hip.png, rom_knee.png, rom_shoulder.png: `anatomorph rom` close-ups (hip flexion 110,
  knee flexion 140, shoulder abduction 170), ours beside LBS, opaque skin;
- sweep.png: copied from a sweep's plots when `--sweep DIR` is given.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np

from exports.contact_sheet import contact_sheet, write_png
from exports.render import fit_picture, frame_camera, prepare_scene, render, render_stage_frames
from scenes.mocap import WALK
from sim.app.animate import animate
from sim.app.models import load_fit
from sim.app.rom import closeup_meshes, run_rom, select_poses
from sim.app.warp_init import quiet_warp
from sim.baselines import flexion_axis, lbs_points, pose_joint_rotation, rest_flexion
from sim.deformer import Deformer, SimParams

#: Where the pictures go without --out.
OUT = Path(tempfile.gettempdir()) / "anatomorph-readme-pictures"


def elbow_comparison(model, path: Path) -> Path:
    """LBS and anatomorph side by side at 120 deg elbow flexion (between the bones)."""

    skeleton = model.skeleton
    joint = "LeftForeArm"
    angle = np.radians(120.0) - rest_flexion(skeleton, joint)
    rot, trans = pose_joint_rotation(skeleton, joint, flexion_axis(skeleton, joint), angle)
    state = Deformer(model).step(rot, trans)
    plain = Deformer(model, SimParams(press_muscles=False)).step(rot, trans).muscle_points
    lbs = lbs_points(model, rot, trans)
    elbow = skeleton.heads[skeleton.index(joint)]
    box = np.array([elbow - 0.13, elbow + 0.13])
    images = []
    for points, muscles in ((lbs, plain), (state.skin_points, state.muscle_points)):
        meshes = closeup_meshes(model, points, muscles, rot, trans, 12)
        camera = frame_camera(box, "left", 480, 480, elevation_deg=0.0)
        images.append(render(prepare_scene(meshes), camera).image)
    sheet = contact_sheet(
        images,
        ["linear blend skinning (usd-core, MakeHuman weights)", "anatomorph"],
        2,
        title="left elbow at 120 deg: joint collapse",
    )
    return write_png(path, sheet)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(OUT), help=f"folder for the pictures (default {OUT})")
    parser.add_argument("--sweep", help="a sweep output folder whose plots to copy")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="anatomorph-readme-") as work:
        make_pictures(out, Path(work), args.sweep)
    print(f"wrote pictures to {out}")
    return 0


def make_pictures(out: Path, work: Path, sweep: str | None = None) -> None:
    """Write the pictures listed in the module docstring into `out`; the stages they are
    rendered from go to `work`."""

    quiet_warp()
    model = load_fit("john")
    fit_picture(model, out / "fit.png")
    stage = work / "john_walk.usdc"
    result = animate(model, WALK, stage)
    first = result.first_frame
    frames = [first + round(i * (result.frames - 1) / 5) for i in range(6)]
    images = render_stage_frames(stage, frames, "side", 480, 360)
    labels = [f"frame {f}  ({(f - first) / result.fps:.2f} s)" for f in frames]
    write_png(out / "walk.png", contact_sheet(images, labels, 3, title="john, CMU walk"))
    images = render_stage_frames(stage, frames, "front", 480, 360, skin_opacity=1.0)
    title = "john, CMU walk, opaque skin"
    write_png(out / "walk_opaque.png", contact_sheet(images, labels, 3, title=title))
    elbow_comparison(model, out / "elbow.png")

    closeups = {"hip_flexion_110": "hip", "knee_flexion_140": "knee"}
    closeups["shoulder_abduction_170"] = "shoulder"
    rom = run_rom(
        model, work / "rom.usdc", poses=select_poses(",".join(closeups)), pictures=work / "rom"
    )
    for path in rom.pictures:
        shutil.copyfile(path, out / f"rom_{closeups[Path(path).stem]}.png")
    if sweep:
        plots = sorted(Path(sweep, "plots").glob("strain_rms-vs-edge_stiffness.png"))
        if plots:
            shutil.copyfile(plots[0], out / "sweep.png")


if __name__ == "__main__":
    raise SystemExit(main())
