"""The streaming USD writer on john's real fit: read back with pxr, validated with UsdValidation.

Frames are known arrays: every frame is a rigid motion of the whole fit (a turn and a drift)
with, per segment, an extra random rotation about its own origin, and muscle slices whose axes
swell and shrink. The stage must return exactly what went in (float32 bits for points) and
UsdSkel / UsdGeom must place joints and bones where the input transforms say (float32
tolerances below).
"""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel
from scipy.spatial.transform import Rotation

from exports.usd_static import StageStatic, muscle_group_color, vertex_normals
from exports.usd_validate import validate_stage
from exports.usd_writer import UsdAnimationWriter
from scenes.errors import InputError
from scenes.inside import signed_distance
from scenes.versions import anatomorph_version

FPS = 120.0
N_FRAMES = 30
CHECK_FRAMES = (0, 13, 29)
METADATA = {
    "parameters": {"edge_stiffness": 0.5, "iterations": 10, "mode": "kinematic"},
    "inputs": {"body": "john", "motion": "cmu_07_01_walk.bvh"},
    "frames": [0, 30],
}
#: float32 translations / quaternions in the SkelAnimation, composed down a 7-joint chain.
JOINT_TOL_M = 5e-6
JOINT_TOL_ROT = 5e-6
#: Bone points: float32 local points times a float64 transform.
BONE_TOL_M = 2e-6


def _rigid(angle: float, shift) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec([0.0, 0.0, angle]).as_matrix()
    out[:3, 3] = shift
    return out


def make_frames(model, static, n: int, seed: int = 0) -> list[dict]:
    """Known per-frame inputs (module docstring) plus the pose that made them."""
    rng = np.random.default_rng(seed)
    frames = []
    for f in range(n):
        pose = _rigid(0.15 * f, (0.02 * f, -0.03 * f, 0.002 * f))
        r, t = pose[:3, :3], pose[:3, 3]
        extra = np.tile(np.eye(4), (static.n_joints, 1, 1))
        extra[:, :3, :3] = Rotation.from_rotvec(
            rng.normal(0.0, 0.3, (static.n_joints, 3))
        ).as_matrix()
        swell = 1.0 + 0.2 * np.sin(0.7 * f + np.arange(model.n_muscles))[:, None, None, None]
        origins, insertions = static.muscle_ends(model.sites @ r.T + t)
        frames.append(
            {
                "pose": pose,
                "skin_points": model.skin_vertices @ r.T + t,
                "muscle_slices": (
                    model.slice_centres @ r.T + t,
                    (model.slice_axes * swell) @ r.T,
                    origins,
                    insertions,
                ),
                "segment_xforms": pose @ static.rest_xforms @ extra,
            }
        )
    return frames


def write(path, static, frames, **kw):
    with UsdAnimationWriter(path, fps=FPS, static=static, metadata=METADATA, **kw) as out:
        for f, data in enumerate(frames):
            out.write_frame(
                f,
                data["skin_points"],
                muscle_slices=data["muscle_slices"],
                segment_xforms=data["segment_xforms"],
            )
    return out


@pytest.fixture(scope="module")
def model(john_model):
    return john_model


@pytest.fixture(scope="module")
def static(model):
    return StageStatic.from_fitted(model)


@pytest.fixture(scope="module")
def frames(model, static):
    return make_frames(model, static, N_FRAMES)


@pytest.fixture(scope="module")
def written(tmp_path_factory, static, frames):
    path = tmp_path_factory.mktemp("usd") / "walk.usdc"
    writer = write(path, static, frames)
    return path, writer


@pytest.fixture(scope="module")
def stage(written):
    return Usd.Stage.Open(str(written[0]))


def _bits(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


def test_stage_metadata(written, stage):
    path, writer = written
    assert writer.summary["frames"] == N_FRAMES and path.stat().st_size > 0
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == FPS and stage.GetFramesPerSecond() == FPS
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, N_FRAMES - 1.0)
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/Body")
    assert stage.GetDefaultPrim().IsA(UsdSkel.Root)
    data = stage.GetRootLayer().customLayerData["anatomorph"]
    assert data["version"] == anatomorph_version() != "unknown"
    assert data["parameters"] == METADATA["parameters"]
    assert data["inputs"] == METADATA["inputs"]
    assert data["body"] == "john" and data["fps"] == FPS
    # The writer's own frame count wins over a caller key of the same name.
    assert data["frames"] == N_FRAMES


def test_skin_time_codes_topology_and_points_bit_for_bit(stage, model, frames):
    skin = UsdGeom.Mesh(stage.GetPrimAtPath("/Body/Skin"))
    points = skin.GetPointsAttr()
    assert points.GetTimeSamples() == [float(f) for f in range(N_FRAMES)]
    assert skin.GetExtentAttr().GetTimeSamples() == [float(f) for f in range(N_FRAMES)]
    counts = np.array(skin.GetFaceVertexCountsAttr().Get())
    indices = np.array(skin.GetFaceVertexIndicesAttr().Get())
    # MakeHuman's own quads (the simulation's triangles are their halves), its UVs per corner,
    # marked for Catmull-Clark subdivision.
    assert (counts == 4).all() and len(counts) == len(model.skin_faces) // 2 == 13378
    assert np.array_equal(indices.reshape(-1, 4)[:, :3], model.skin_faces[0::2])
    assert np.array_equal(indices.reshape(-1, 4)[:, [0, 2, 3]], model.skin_faces[1::2])
    assert skin.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.catmullClark
    st = UsdGeom.PrimvarsAPI(skin.GetPrim()).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    assert st.GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray
    uv = np.array(st.Get())
    assert np.array_equal(uv, model.surface.uvs) and uv.shape == (4 * 13378, 2)
    assert 0.0 <= uv.min() and uv.max() <= 1.0
    assert skin.GetFaceVertexCountsAttr().GetTimeSamples() == []
    for f in CHECK_FRAMES:
        got = np.array(points.Get(Usd.TimeCode(f)))
        assert got.dtype == np.float32 and got.shape == model.skin_vertices.shape
        assert np.array_equal(_bits(got), _bits(frames[f]["skin_points"])), f"frame {f}"
    # Default (non-time-sampled) value: the rest skin.
    assert np.array_equal(_bits(points.Get()), _bits(model.skin_vertices))


def test_extents_contain_points(stage):
    meshes = [UsdGeom.Mesh(stage.GetPrimAtPath("/Body/Skin"))] + [
        UsdGeom.Mesh(p) for p in stage.GetPrimAtPath("/Body/Muscles").GetChildren()
    ]
    for mesh in meshes:
        for f in range(N_FRAMES):
            pts = np.array(mesh.GetPointsAttr().Get(f))
            lo, hi = np.array(mesh.GetExtentAttr().Get(f))
            assert (pts >= lo).all() and (pts <= hi).all(), (mesh.GetPath(), f)
            # Tight: the extent is the bounding box itself.
            assert np.array_equal(lo, pts.min(axis=0)) and np.array_equal(hi, pts.max(axis=0))


def test_skeleton_joints_and_world_transforms(stage, static, frames):
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Body/Skeleton"))
    joints = [str(j) for j in skel.GetJointsAttr().Get()]
    assert len(joints) == 31 == len(static.joint_names)
    assert [j.split("/")[-1] for j in joints] == list(static.joint_names)
    assert list(skel.GetJointNamesAttr().Get()) == list(static.joint_names)
    for j, p in enumerate(static.joint_parents):  # paths encode the hierarchy
        assert joints[j] == (
            static.joint_names[j] if p < 0 else f"{joints[p]}/{static.joint_names[j]}"
        )
    bind = np.swapaxes(np.array(skel.GetBindTransformsAttr().Get()), 1, 2)
    assert np.allclose(bind, static.rest_xforms, atol=1e-12)

    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Body")), Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(skel)
    assert query and query.HasRestPose() and query.HasBindPose()
    assert query.GetAnimQuery().GetPrim().GetPath() == Sdf.Path("/Body/Skeleton/Animation")
    for f in CHECK_FRAMES:
        got = np.swapaxes(np.array(query.ComputeJointWorldTransforms(UsdGeom.XformCache(f))), 1, 2)
        want = frames[f]["segment_xforms"]
        assert np.abs(got[:, :3, 3] - want[:, :3, 3]).max() < JOINT_TOL_M, f
        assert np.abs(got[:, :3, :3] - want[:, :3, :3]).max() < JOINT_TOL_ROT, f


def test_bones_follow_their_segments(stage, model, static, frames):
    bones = [p for p in stage.GetPrimAtPath("/Body/Bones").GetChildren()]
    meshes = [m for seg in bones for m in seg.GetChildren()]
    assert len(meshes) == len(model.bone_names) == 103
    names = sorted(m.GetDisplayName() or m.GetName() for m in meshes)
    assert names == sorted(model.bone_names)
    index = {n: b for b, n in enumerate(model.bone_names)}
    cache = UsdGeom.XformCache()
    for f in (None, *CHECK_FRAMES):
        cache.SetTime(Usd.TimeCode.Default() if f is None else Usd.TimeCode(f))
        worst = 0.0
        for mesh in meshes:
            b = index[mesh.GetDisplayName() or mesh.GetName()]
            j = int(model.bone_segments[b])
            assert mesh.GetParent().GetName() == model.joint_names[j]
            local = np.array(UsdGeom.Mesh(mesh).GetPointsAttr().Get(), dtype=np.float64)
            to_world = np.array(cache.GetLocalToWorldTransform(mesh)).T
            got = local @ to_world[:3, :3].T + to_world[:3, 3]
            v0, v1 = model.bone_vertex_offsets[b], model.bone_vertex_offsets[b + 1]
            seg = static.rest_xforms[j] if f is None else frames[f]["segment_xforms"][j]
            move = seg @ np.linalg.inv(static.rest_xforms[j])
            want = model.bone_vertices[v0:v1] @ move[:3, :3].T + move[:3, 3]
            worst = max(worst, np.abs(got - want).max())
        assert worst < BONE_TOL_M, (f, worst)


def test_muscles_per_group_with_subsets_and_colours(stage, model, static, frames):
    groups = stage.GetPrimAtPath("/Body/Muscles").GetChildren()
    assert sorted(g.GetName() for g in groups) == sorted(set(model.muscle_groups))
    index = {n: m for m, n in enumerate(model.muscle_names)}
    seen = []
    per = static.points_per_muscle
    expected = {f: static.muscle_points(*frames[f]["muscle_slices"]) for f in CHECK_FRAMES}
    for g in groups:
        mesh = UsdGeom.Mesh(g)
        color = np.array(mesh.GetDisplayColorPrimvar().Get())
        assert np.allclose(color, [muscle_group_color(g.GetName())], atol=1e-7)
        subsets = UsdGeom.Subset.GetGeomSubsets(mesh, familyName="muscle")
        assert UsdGeom.Subset.GetFamilyType(mesh, "muscle") == UsdGeom.Tokens.partition
        members = [index[s.GetPrim().GetDisplayName() or s.GetPrim().GetName()] for s in subsets]
        assert all(model.muscle_groups[m] == g.GetName() for m in members)
        nf = len(static.muscle_faces)
        for i, s in enumerate(subsets):
            assert np.array_equal(
                np.array(s.GetIndicesAttr().Get()), np.arange(i * nf, (i + 1) * nf)
            )
        seen += members
        for f in CHECK_FRAMES:
            got = np.array(mesh.GetPointsAttr().Get(f)).reshape(len(members), per, 3)
            want = expected[f].reshape(-1, per, 3)[members]
            assert np.array_equal(_bits(got), _bits(want)), (g.GetName(), f)
    assert sorted(seen) == list(range(model.n_muscles))


def test_muscle_layout_is_the_fits_muscle_mesh(model, static):
    """The stage's rest muscle meshes: `scenes.muscle_mesh.muscle_meshes` (float64) of the
    surface rings (`surface_rings`) to float32, a ring on every slice."""
    from scenes.muscle_mesh import muscle_meshes, surface_rings

    off = model.site_offsets
    ends = model.sites[off[:-1]], model.sites[off[1:] - 1]
    centres, axes = surface_rings(model.slice_centres, model.slice_axes, *ends)
    verts, faces, _ = muscle_meshes(centres, axes, static.n_around, *ends)
    assert np.abs(verts - static.muscle_rest_points).max() < 1e-6
    assert np.array_equal(faces[: len(static.muscle_faces)], static.muscle_faces)
    _, t = static.muscle_ring_layout
    on_slice = t == 0.0
    assert (on_slice.sum(axis=1) == model.slice_centres.shape[1]).all()
    np.testing.assert_allclose(centres[on_slice], model.slice_centres.reshape(-1, 3), atol=1e-12)


def test_static_helpers(model, static):
    off = model.site_offsets
    first, last = static.muscle_ends(model.sites)
    assert np.array_equal(first, model.sites[off[:-1]]) and np.array_equal(
        last, model.sites[off[1:] - 1]
    )
    j = static.n_joints
    assert np.array_equal(
        static.segment_xforms_from_motion(np.tile(np.eye(3), (j, 1, 1)), np.zeros((j, 3))),
        static.rest_xforms,
    )
    # Rest frames: origin at the joint head, z along the bone for segments longer than 1 mm.
    assert np.array_equal(static.rest_xforms[:, :3, 3], model.joint_heads)
    bone = model.joint_tails - model.joint_heads
    length = np.linalg.norm(bone, axis=1)
    long = length > 1e-3
    z = static.rest_xforms[long, :3, 2]
    assert np.allclose(z, bone[long] / length[long, None], atol=1e-12)
    with pytest.raises(ValueError, match="sites: expected shape"):
        static.muscle_ends(model.sites[:-1])


def test_usd_validation_reports_no_errors(written, tmp_path):
    assert validate_stage(written[0]) == []
    # The validators do run: a stage without upAxis / metersPerUnit is reported.
    bare = tmp_path / "bare.usda"
    stage = Usd.Stage.CreateNew(str(bare))
    UsdGeom.Mesh.Define(stage, "/Thing")
    stage.SetDefaultPrim(stage.GetPrimAtPath("/Thing"))
    stage.Save()
    errors = validate_stage(bare)
    assert any("upAxis" in e or "metersPerUnit" in e for e in errors), errors


def test_interrupted_export_leaves_previous_file_untouched(tmp_path, static, frames):
    target = tmp_path / "clip.usdc"
    target.write_bytes(b"previous export")
    with pytest.raises(RuntimeError, match="stop"):
        with UsdAnimationWriter(target, fps=FPS, static=static, flush_bytes=1) as out:
            for f in range(3):
                data = frames[f]
                out.write_frame(
                    f,
                    data["skin_points"],
                    muscle_slices=data["muscle_slices"],
                    segment_xforms=data["segment_xforms"],
                )
            raise RuntimeError("stop")
    assert target.read_bytes() == b"previous export"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.usdc"]

    fresh = tmp_path / "new.usdc"
    with pytest.raises(KeyboardInterrupt):
        with UsdAnimationWriter(fresh, fps=FPS, static=static) as out:
            out.write_frame(
                0,
                frames[0]["skin_points"],
                muscle_slices=frames[0]["muscle_slices"],
                segment_xforms=frames[0]["segment_xforms"],
            )
            raise KeyboardInterrupt
    assert not fresh.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.usdc"]


def test_streaming_saves_as_it_goes(tmp_path, static, frames):
    """With a tiny flush threshold every frame is saved into the temporary file (which grows by
    at least a skin's worth of float32 per frame) and `path` appears only at close."""
    target = tmp_path / "stream.usdc"
    sizes = []
    with UsdAnimationWriter(target, fps=FPS, static=static, flush_bytes=1) as out:
        for f in range(4):
            data = frames[f]
            out.write_frame(
                f,
                data["skin_points"],
                muscle_slices=data["muscle_slices"],
                segment_xforms=data["segment_xforms"],
            )
            assert out.pending_bytes == 0 and out.saves == f + 1
            assert not target.exists()
            (tmp,) = [p for p in tmp_path.iterdir() if p.name.endswith(".tmp.usdc")]
            sizes.append(tmp.stat().st_size)
    assert np.all(np.diff(sizes) >= 12 * len(static.skin_rest_points))
    stage = Usd.Stage.Open(str(target))
    pts = stage.GetPrimAtPath("/Body/Skin").GetAttribute("points")
    assert pts.GetTimeSamples() == [0.0, 1.0, 2.0, 3.0]
    assert np.array_equal(_bits(pts.Get(3)), _bits(frames[3]["skin_points"]))


def test_usda_output_start_frame_and_alternative_inputs(tmp_path, written, static, frames):
    """Text output from frame 5 on; positions + quaternions and ready-made muscle points give
    the same values as the binary stage's matrices and slices."""
    target = tmp_path / "walk.usda"
    start = 5
    with UsdAnimationWriter(target, fps=FPS, static=static, start_frame=start) as out:
        for f in range(3):
            data = frames[f]
            seg = data["segment_xforms"]
            out.write_frame(
                start + f,
                data["skin_points"],
                muscle_points=static.muscle_points(*data["muscle_slices"]),
                segment_positions=seg[:, :3, 3],
                segment_quats_xyzw=Rotation.from_matrix(seg[:, :3, :3]).as_quat(),
            )
    assert target.read_bytes().startswith(b"#usda 1.0")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walk.usda"]
    assert validate_stage(target) == []
    text, binary = Usd.Stage.Open(str(target)), Usd.Stage.Open(str(written[0]))
    assert (text.GetStartTimeCode(), text.GetEndTimeCode()) == (5.0, 7.0)
    skin = text.GetPrimAtPath("/Body/Skin").GetAttribute("points")
    assert skin.GetTimeSamples() == [5.0, 6.0, 7.0]
    for path in ["/Body/Skin"] + [
        str(g.GetPath()) for g in binary.GetPrimAtPath("/Body/Muscles").GetChildren()
    ]:
        for f in range(3):
            a = np.array(text.GetPrimAtPath(path).GetAttribute("points").Get(start + f))
            b = np.array(binary.GetPrimAtPath(path).GetAttribute("points").Get(f))
            assert np.array_equal(_bits(a), _bits(b)), (path, f)
    for seg in binary.GetPrimAtPath("/Body/Bones").GetChildren():
        attr = text.GetPrimAtPath(seg.GetPath()).GetAttribute("xformOp:transform")
        a = np.array(attr.Get(start + 2))
        b = np.array(seg.GetAttribute("xformOp:transform").Get(2))
        assert np.abs(a - b).max() < 1e-12


@pytest.mark.parametrize("mode", ["per_frame", "static"])
def test_skin_normals(tmp_path, model, static, frames, mode):
    target = tmp_path / f"normals_{mode}.usdc"
    write(target, static, frames[:3], normals=mode)
    stage = Usd.Stage.Open(str(target))  # prims do not keep their stage alive
    skin = UsdGeom.Mesh(stage.GetPrimAtPath("/Body/Skin"))
    attr = skin.GetNormalsAttr()
    assert skin.GetNormalsInterpolation() == UsdGeom.Tokens.vertex
    rest = vertex_normals(static.skin_rest_points, static.skin_faces)
    assert np.array_equal(np.array(attr.Get()), rest)
    if mode == "static":
        assert attr.GetTimeSamples() == []
        return
    assert attr.GetTimeSamples() == [0.0, 1.0, 2.0]
    n2 = np.array(attr.Get(2))
    assert np.allclose(np.linalg.norm(n2, axis=1), 1.0, atol=1e-6)
    # A rigid frame's normals are the rest normals turned with it (float32 point rounding).
    rotated = rest @ frames[2]["pose"][:3, :3].T
    assert np.percentile(np.linalg.norm(n2 - rotated, axis=1), 99) < 1e-3
    # Outward: 1 mm along the normal is outside the skin, 1 mm against it inside.
    pts = np.array(skin.GetPointsAttr().Get(2), dtype=np.float64)
    out_in = np.concatenate([pts + 1e-3 * n2, pts - 1e-3 * n2])
    sd = signed_distance(pts, static.skin_faces, out_in)
    assert np.mean(sd[: len(pts)] > 0) > 0.99 and np.mean(sd[len(pts) :] < 0) > 0.99


def test_bad_input(tmp_path, static, frames):
    data = frames[0]
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(InputError, match="cannot write"):
        UsdAnimationWriter(blocker / "out.usdc", fps=FPS, static=static)
    with pytest.raises(InputError, match=r"\.usdc, \.usd or \.usda"):
        UsdAnimationWriter(tmp_path / "out.abc", fps=FPS, static=static)
    with pytest.raises(InputError, match="usda=True"):
        UsdAnimationWriter(tmp_path / "out.usdc", fps=FPS, static=static, usda=True)
    with pytest.raises(InputError, match="fps"):
        UsdAnimationWriter(tmp_path / "out.usdc", fps=0, static=static)
    (tmp_path / "folder.usdc").mkdir()
    with pytest.raises(InputError, match="is a directory"):
        UsdAnimationWriter(tmp_path / "folder.usdc", fps=FPS, static=static)

    target = tmp_path / "bad.usdc"
    out = UsdAnimationWriter(target, fps=FPS, static=static)
    kw = {"muscle_slices": data["muscle_slices"], "segment_xforms": data["segment_xforms"]}
    with pytest.raises(ValueError, match="frame_index: expected 0"):
        out.write_frame(1, data["skin_points"], **kw)
    with pytest.raises(ValueError, match=r"skin_points: expected shape \(13380, 3\)"):
        out.write_frame(0, data["skin_points"][:-1], **kw)
    nan = data["skin_points"].copy()
    nan[17, 1] = np.nan
    with pytest.raises(ValueError, match="skin_points: frame 0 has non-finite"):
        out.write_frame(0, nan, **kw)
    scaled = data["segment_xforms"].copy()
    scaled[3, :3, :3] *= 1.1
    with pytest.raises(ValueError, match="rigid"):
        out.write_frame(
            0, data["skin_points"], muscle_slices=data["muscle_slices"], segment_xforms=scaled
        )
    with pytest.raises(ValueError, match="exactly one of muscle_points and muscle_slices"):
        out.write_frame(0, data["skin_points"], segment_xforms=data["segment_xforms"])
    with pytest.raises(ValueError, match="no frames were written"):
        out.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "folder.usdc"]


def test_textured_user_surface_gets_a_material(tmp_path, static, frames):
    """A surface naming a texture: UsdPreviewSurface reading it through `st`, bound to the
    skin; the user's mesh (triangles here) keeps subdivision none."""
    import dataclasses

    from pxr import UsdShade

    from scenes.surface import Surface

    image = tmp_path / "skin.png"
    image.write_bytes(b"\x89PNG\r\n\x1a\n")
    tris = static.skin_faces
    uvs = np.random.default_rng(1).random((tris.size, 2)).astype(np.float32)
    surface = Surface(np.full(len(tris), 3, np.int32), tris.ravel(), uvs, str(image))
    textured = dataclasses.replace(static, skin_surface=surface)
    path = tmp_path / "textured.usda"
    write(path, textured, frames[:2])
    st = Usd.Stage.Open(str(path))
    skin = UsdGeom.Mesh(st.GetPrimAtPath("/Body/Skin"))
    assert skin.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    material, _ = UsdShade.MaterialBindingAPI(skin.GetPrim()).ComputeBoundMaterial()
    assert material.GetPath() == Sdf.Path("/Body/Looks/Skin")
    texture = UsdShade.Shader(st.GetPrimAtPath("/Body/Looks/Skin/Texture"))
    assert texture.GetInput("file").Get().path == "skin.png"  # relative to the stage
    assert texture.GetInput("file").Get().resolvedPath == str(image)
    reader = UsdShade.Shader(st.GetPrimAtPath("/Body/Looks/Skin/st"))
    assert reader.GetInput("varname").Get() == "st"
    assert np.array_equal(np.array(UsdGeom.PrimvarsAPI(skin).GetPrimvar("st").Get()), uvs)
    assert validate_stage(path) == []
