"""Run by Blender's Python (the `bpy` wheel), not by the project's: import a USD stage with
`bpy.ops.wm.usd_import` and save what Blender made of it to an .npz for `test_blender.py`.

    python blender_probe.py STAGE.usdc OUT.npz FRAME [FRAME ...]

Saved: the scene's frame range and rate after the import; per mesh object its name, parent,
vertex and face counts, UV layer names, whether it has a Mesh Sequence Cache; the skin's
evaluated vertex positions (world) at each FRAME; the armatures' bone names, rest matrices and
posed matrices (armature space, world) at each FRAME.
"""

import json
import sys

import bpy
import numpy as np


def main() -> None:
    stage, out, *frames = sys.argv[1:]
    frames = [int(f) for f in frames]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.wm.usd_import(filepath=stage)
    scene = bpy.context.scene
    info = {
        "result": sorted(result),
        "blender": bpy.app.version_string,
        "fps": scene.render.fps / scene.render.fps_base,
        "frame_start": scene.frame_start,
        "frame_end": scene.frame_end,
        "meshes": {},
        "armatures": {},
    }
    arrays = {}
    for obj in bpy.data.objects:
        if obj.type == "MESH":
            info["meshes"][obj.name] = {
                "parent": obj.parent.name if obj.parent else None,
                "vertices": len(obj.data.vertices),
                "faces": len(obj.data.polygons),
                "corners": len(obj.data.loops),
                "uv_layers": [uv.name for uv in obj.data.uv_layers],
                "cache": any(m.type == "MESH_SEQUENCE_CACHE" for m in obj.modifiers),
            }
        elif obj.type == "ARMATURE":
            bones = obj.data.bones
            info["armatures"][obj.name] = [b.name for b in bones]
            arrays[f"rest:{obj.name}"] = np.array([np.array(b.matrix_local) for b in bones])
    skin = bpy.data.objects.get("Skin")
    if skin is not None and skin.data.uv_layers:
        uv = skin.data.uv_layers[0].data
        arrays["skin_uv"] = np.array([d.uv[:] for d in uv], dtype=np.float32)
        arrays["skin_loops"] = np.array([lp.vertex_index for lp in skin.data.loops])
        arrays["skin_face_sizes"] = np.array([p.loop_total for p in skin.data.polygons])
    for f in frames:
        scene.frame_set(f)
        graph = bpy.context.evaluated_depsgraph_get()
        if skin is not None:
            evaluated = skin.evaluated_get(graph)
            mesh = evaluated.to_mesh()
            co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
            mesh.vertices.foreach_get("co", co)
            world = np.array(evaluated.matrix_world)
            arrays[f"skin:{f}"] = co.reshape(-1, 3) @ world[:3, :3].T + world[:3, 3]
            evaluated.to_mesh_clear()
        for obj in bpy.data.objects:
            if obj.type == "ARMATURE":
                world = np.array(obj.matrix_world)
                arrays[f"pose:{obj.name}:{f}"] = np.array(
                    [world @ np.array(p.matrix) for p in obj.pose.bones]
                )
    arrays["info"] = np.array(json.dumps(info))
    np.savez(out, **arrays)


main()
