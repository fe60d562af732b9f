"""Blender as a client: the demo's stage (john + the CMU walk) imported by Blender 4.5's own USD
importer (`bpy.ops.wm.usd_import`, the `bpy` wheel) comes in as the stage says.

`bpy` 4.5 pins numpy 1.26 and Python 3.11, so it lives in its own environment (`make
test-blender` builds `.venv-blender` from the `blender` dependency group of pyproject.toml) and
runs `blender_probe.py` there; this test reads the stage with usd-core and compares. Skipped
unless ANATOMORPH_BLENDER_PYTHON names that environment's python (as `make test-blender` does).
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

BLENDER_PYTHON = os.environ.get("ANATOMORPH_BLENDER_PYTHON")
PROBE = Path(__file__).with_name("blender_probe.py")

pytestmark = pytest.mark.skipif(
    not BLENDER_PYTHON, reason="ANATOMORPH_BLENDER_PYTHON not set (make test-blender sets it)"
)


@pytest.fixture(scope="module")
def demo(tmp_path_factory, john_model):
    """The demo's stage (`anatomorph demo`: john, the whole CMU walk, kinematic) and what
    Blender made of it at the first, a middle and the last frame."""
    from scenes.mocap import WALK
    from sim.app.animate import animate

    folder = tmp_path_factory.mktemp("blender")
    stage = folder / "john_walk.usdc"
    result = animate(john_model, WALK, stage)
    first, last = result.first_frame, result.first_frame + result.frames - 1
    frames = [first, (first + last) // 2, last]
    probe = folder / "blender.npz"
    run = subprocess.run(
        [BLENDER_PYTHON, str(PROBE), str(stage), str(probe), *map(str, frames)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, f"Blender's import failed:\n{run.stdout}\n{run.stderr}"
    with np.load(probe) as data:
        arrays = {k: data[k] for k in data.files}
    return stage, frames, json.loads(str(arrays.pop("info"))), arrays


def _open(stage):
    from pxr import Usd

    return Usd.Stage.Open(str(stage))


def test_frame_range_and_rate(demo):
    stage, frames, info, _ = demo
    st = _open(stage)
    assert info["result"] == ["FINISHED"] and info["blender"].startswith("4.5")
    assert (info["frame_start"], info["frame_end"]) == (frames[0], frames[-1])
    assert (st.GetStartTimeCode(), st.GetEndTimeCode()) == (frames[0], frames[-1])
    assert st.GetTimeCodesPerSecond() == st.GetFramesPerSecond() == 120
    # Blender 4.5's importer has no frame-rate option and does not read timeCodesPerSecond
    # or framesPerSecond: the scene keeps 24 fps (README: set the scene rate, or --fps 24).
    assert info["fps"] == 24, (
        f"Blender now sets the scene to {info['fps']} fps on import (stage: 120): update the "
        "README's Blender section"
    )


def test_meshes_and_their_sizes(demo):
    from pxr import UsdGeom

    stage, _, info, arrays = demo
    st = _open(stage)
    meshes = info["meshes"]
    skin = UsdGeom.Mesh(st.GetPrimAtPath("/Body/Skin"))
    counts = np.array(skin.GetFaceVertexCountsAttr().Get())
    got = meshes["Skin"]
    assert got["vertices"] == len(skin.GetPointsAttr().Get(0)) == 13380
    assert got["faces"] == len(counts) == 13378, "the skin's quads did not arrive as quads"
    assert got["cache"], "the skin has no Mesh Sequence Cache: it would not move"
    assert got["uv_layers"] == ["st"]
    assert np.array_equal(arrays["skin_face_sizes"], counts)
    assert np.array_equal(arrays["skin_loops"], np.array(skin.GetFaceVertexIndicesAttr().Get()))
    st_uv = np.array(UsdGeom.PrimvarsAPI(skin).GetPrimvar("st").Get(), dtype=np.float32)
    assert np.array_equal(arrays["skin_uv"], st_uv), "the UVs differ from the stage's st"
    groups = [p for p in st.GetPrimAtPath("/Body/Muscles").GetChildren() if p.IsA(UsdGeom.Mesh)]
    stage_muscles = {p.GetName(): len(UsdGeom.Mesh(p).GetPointsAttr().Get(0)) for p in groups}
    blender_muscles = {n: m["vertices"] for n, m in meshes.items() if m["parent"] == "Muscles"}
    assert blender_muscles == stage_muscles
    assert all(meshes[n]["cache"] for n in blender_muscles)


def test_skin_points_equal_the_stage(demo):
    from pxr import UsdGeom

    stage, frames, _, arrays = demo
    st = _open(stage)  # held: prims of a dropped stage are invalid
    points = UsdGeom.Mesh(st.GetPrimAtPath("/Body/Skin")).GetPointsAttr()
    for f in frames:
        want = np.array(points.Get(f), dtype=np.float32)
        got = arrays[f"skin:{f}"].astype(np.float32)
        diff = np.abs(got - want).max()
        assert diff == 0.0, f"frame {f}: Blender's skin is {diff:.3g} m off the stage's"


def _usd_joints(stage, frame) -> np.ndarray:
    """(J, 4, 4) skeleton-space joint transforms (column vectors) at `frame`, or the bind
    transforms for frame None."""
    from pxr import UsdSkel

    st = _open(stage)
    skel = UsdSkel.Skeleton(st.GetPrimAtPath("/Body/Skeleton"))
    if frame is None:
        rows = np.array(skel.GetBindTransformsAttr().Get())
    else:
        query = UsdSkel.Cache().GetSkelQuery(skel)
        rows = np.array(query.ComputeJointSkelTransforms(frame))
    return np.swapaxes(rows, -1, -2)


def test_armature_and_bone_transforms(demo):
    """Bone heads where the stage's joints are; each bone turned from its rest as the stage's
    joint is (Blender orients its bones along Y, so only rotations from rest compare)."""
    stage, frames, info, arrays = demo
    st = _open(stage)
    from pxr import UsdSkel

    names = list(UsdSkel.Skeleton(st.GetPrimAtPath("/Body/Skeleton")).GetJointNamesAttr().Get())
    assert list(info["armatures"]) == ["Skeleton"]
    assert info["armatures"]["Skeleton"] == names and len(names) == 31
    rest_b = arrays["rest:Skeleton"][:, :3, :3]
    rest_u = _usd_joints(stage, None)[:, :3, :3]
    for f in frames[:2]:
        usd = _usd_joints(stage, f)
        pose = arrays[f"pose:Skeleton:{f}"]
        head = np.abs(pose[:, :3, 3] - usd[:, :3, 3]).max()
        assert head < 1e-5, f"frame {f}: a bone head is {head:.3g} m off its joint"
        turn_b = pose[:, :3, :3] @ np.swapaxes(rest_b, -1, -2)
        turn_u = usd[:, :3, :3] @ np.swapaxes(rest_u, -1, -2)
        err = np.abs(turn_b - turn_u).max()
        assert err < 1e-4, f"frame {f}: a bone's rotation from rest differs by {err:.3g}"
