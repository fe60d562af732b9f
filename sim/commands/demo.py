"""`anatomorph demo`: the most complete pipeline that exists, on the real built-in data.

Today that is: the generic model (MyoFullBody), the built-in body `john`, the CMU walk clip, and
the first fitting stage (the generic bones scaled and placed inside john's skin). The end-to-end
demo (mocap -> MuJoCo -> Warp deformation -> USD) replaces this when those stages land; until
then the demo says so and prints only what was really computed.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def _stage(title: str) -> float:
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def _done(start: float) -> None:
    print(f"   ({time.perf_counter() - start:.2f} s)")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from sim.commands.runtime import quiet_warp

    quiet_warp()
    from fitting.place_bones import place_generic_model
    from scenes.body import builtin_body, save_skeleton_json
    from scenes.bvh import read_bvh
    from scenes.generic_model import load_generic_model
    from scenes.inside import points_inside
    from scenes.mocap import WALK

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("anatomorph demo: the pipeline as far as it exists today (generic model, built-in")
    print("body, motion capture, bone placement). Mocap playback to USD is not built yet.")

    t = _stage("generic model: MyoFullBody from musclemimic-models")
    generic = load_generic_model()
    s = generic.summary()
    print(
        f"   {s['bones']} bone meshes ({s['bone_vertices']:,} vertices), {s['muscles']} muscles "
        f"({s['sites']} sites), {s['skeleton_joints']} skeleton joints, "
        f"height {s['height_m']:.3f} m, bone volume {s['bone_volume_m3'] * 1000:.2f} L"
    )
    _done(t)

    t = _stage("built-in body: john (MakeHuman, CC0)")
    body = builtin_body("john")
    print(
        f"   {len(body.vertices):,} vertices, {len(body.faces):,} triangles, "
        f"height {body.height_m:.3f} m, mass {body.mass_kg:.1f} kg (volume x 1000 kg/m^3)"
    )
    mesh_path = out / "john.obj"
    body.to_trimesh().export(mesh_path)
    save_skeleton_json(body, out / "john.skeleton.json")
    print(f"   wrote {mesh_path} and {out / 'john.skeleton.json'} (a template for your own skins)")
    _done(t)

    t = _stage(f"motion: {WALK.name} (CMU subject 7, trial 1)")
    motion = read_bvh(WALK)
    positions, _ = motion.forward_kinematics()
    hips = positions[1:, motion.index("Hips")]
    travelled = np.linalg.norm(hips[-1, :2] - hips[0, :2])
    print(
        f"   {motion.n_joints} joints, {motion.n_frames} frames at {motion.fps:.0f} fps "
        f"({motion.duration:.2f} s), unit {motion.unit_m:.6f} m, hips travel {travelled:.2f} m"
    )
    _done(t)

    t = _stage("fitting, §4.2 steps 1-4: generic bones placed inside john")
    placement = place_generic_model(generic, body)
    verts = np.concatenate([b.vertices for b in generic.bones])
    bodies = [b.body for b in generic.bones for _ in range(len(b.vertices))]
    placed = placement.apply_body_points(verts, bodies)
    inside = points_inside(body.vertices, body.faces, placed)
    print(
        f"   {len(placement.maps.names)} maps (31 segments + finger/toe bones); "
        f"{inside.mean() * 100:.1f}% of bone vertices inside the skin"
    )
    _done(t)
    print("\nNext stages (muscle morphing, MuJoCo drive, Warp deformation, USD) are not in this")
    print(f"build yet. Outputs are in {out}/.")
    return 0
