"""`anatomorph demo`: the most complete pipeline that exists, on the real built-in data.

Today: fit the generic model (MyoFullBody) inside the built-in body `john`, build its MuJoCo
articulated body, retarget the CMU walk clip onto it and drive it in both modes. Warp
deformation and USD export join when those stages land; until then the demo says so and prints
only what it really computed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def _stage(title: str) -> float:
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def _done(start: float) -> float:
    seconds = time.perf_counter() - start
    print(f"   ({seconds:.2f} s)")
    return seconds


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from sim.commands.runtime import quiet_warp

    quiet_warp()
    from fitting.criteria import format_criteria_table
    from fitting.fit import fit_body
    from scenes.body import builtin_body, save_skeleton_json
    from scenes.mocap import WALK
    from sim.articulated import articulated_from_fitted
    from sim.drive import drive
    from sim.retarget import load_motion

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("anatomorph demo: john + the CMU walk, as far as the pipeline goes today")
    print("(fit -> MuJoCo body -> mocap drive; Warp deformation and USD export come next).")

    t = _stage("fit: MyoFullBody (102 bones, 416 muscles) inside john (MakeHuman, CC0)")
    body = builtin_body("john")
    model = fit_body(body)
    fit_path = model.save(out / "john.fit.npz")
    save_skeleton_json(body, out / "john.skeleton.json")
    seconds = model.metadata["stage_seconds"]
    print("   stages: " + ", ".join(f"{k} {v:.2f} s" for k, v in seconds.items()))
    for line in format_criteria_table(model.metadata["criteria"]).splitlines():
        print("   " + line)
    _done(t)

    t = _stage("MuJoCo articulated body from the fitted skeleton")
    art = articulated_from_fitted(model)
    mjcf = art.save_mjcf(out / "john.xml")
    print(
        f"   {len(art.masses)} segments, mass {art.masses.sum():.1f} kg, "
        f"{len(art.excluded_pairs)} excluded collision pairs -> {mjcf}"
    )
    _done(t)

    t = _stage(f"motion: {WALK.name} (CMU subject 7, trial 1) retargeted onto john")
    motion = load_motion(WALK, model.skeleton, frames=(1, None))  # frame 0: converter T-pose
    print(
        f"   {len(motion.deltas)} frames at {motion.fps:.0f} fps, "
        f"root scaled by {motion.scale:.3f} (leg-length ratio)"
    )
    _done(t)

    results = {}
    for mode in ("kinematic", "tracked"):
        t = _stage(f"drive: {mode}")
        start = time.perf_counter()
        results[mode] = drive(art, motion, mode=mode)
        per_frame = (time.perf_counter() - start) / len(results[mode].positions) * 1000
        print(f"   {per_frame:.3f} ms per mocap frame")
        _done(t)
    err = np.linalg.norm(results["tracked"].positions - results["kinematic"].positions, axis=2)
    lowest = results["tracked"].positions[..., 2].min()
    print(
        f"\ntracked vs kinematic joint positions: mean {err.mean() * 1000:.1f} mm, "
        f"max {err.max() * 1000:.1f} mm; lowest segment origin {lowest * 1000:.1f} mm"
    )
    print(f"\nWrote {fit_path}, {mjcf} (open it in MuJoCo's viewer: `python -m mujoco.viewer")
    print(f"--mjcf {mjcf}`) and {out / 'john.skeleton.json'} (a template for your own skins).")
    print("Not built yet: Warp deformation per frame and USD export.", file=sys.stderr)
    return 0
