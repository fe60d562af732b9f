"""Streaming USD writer of an animation: skin, muscles, bones and a UsdSkel skeleton per frame.

Stage layout (canonical frame: Z up, metres; time code = frame index):

    /Body                      SkelRoot, the default prim
      Skin                     Mesh: static topology, time-sampled points + extent (+ normals)
      Muscles/<group>          Mesh per muscle group (time-sampled points + extent, a constant
        <muscle>               displayColor from `exports.usd_static`), one GeomSubset (family
                               "muscle", a partition of the faces) naming each muscle
      Bones/<segment>          Xform with a time-sampled `xformOp:transform` (the segment's
        <bone>                 body-to-world transform), holding static Meshes in segment-local
                               coordinates
      Skeleton                 Skeleton (joints as paths, parents first; bindTransforms = rest
        Animation              world frames, restTransforms = rest local frames) with
                               SkelBindingAPI's animationSource -> its SkelAnimation (time-sampled
                               local translations and rotations, constant unit scales)

Stage metadata: upAxis Z, metersPerUnit 1, timeCodesPerSecond = framesPerSecond = fps,
startTimeCode / endTimeCode = first / last frame, defaultPrim Body; customLayerData
"anatomorph" holds the writer's own facts (version, body, fps, frames, layout) and the caller's
`metadata` (parameters, input files, ...).

Streaming: the static content is authored through a `Usd.Stage`; frames are written straight
into the `Sdf.Layer` (`SetTimeSample` inside an `Sdf.ChangeBlock`). A new `.usdc` layer keeps
every authored sample in memory until it is saved, so the writer saves it each time the samples
written since the last save reach `flush_bytes`: usd-core's crate format then appends only the
new data to the file and keeps the saved samples as references into it, so memory stays flat as
the clip grows (`sim.app.bench_usd`: john, 1,000 frames, resident memory +3 MB with the default
16 MiB, +430 MB when saved only at the end; the appended structural sections cost ~1.5 % of the
file). The file is written under a temporary name in the output directory and renamed onto
`path` only by a successful `close()`; an exception in a `with` block, `abort()`, or a writer
dropped unclosed removes the temporary file and leaves any previous file at `path` untouched (a
killed process can leave a hidden `.NAME.pidPID.*.tmp.usdc` behind, which the next writer of
the same `path` removes: `scenes.atomic`). `.usda` output is streamed to a
temporary `.usdc` the same way and exported as text at the end (text is ~10x slower and ~3x
larger; for small clips and debugging).

The skin shows the surface as given where the fit carries it (`StageStatic.skin_surface`): the
input's polygons (quads stay quads; the simulation's triangles are only inside), its UVs as the
face-varying `primvars:st` (texCoord2f), its subdivision scheme (Catmull-Clark for the
MakeHuman bodies, none for a user's mesh), and where the input names a texture a
UsdPreviewSurface material /Body/Looks/Skin reading it through `st` (the image named relative
to the stage), bound to the skin.

Normals of the skin (`normals=`): None (default) authors none and sets
`subdivisionScheme = "none"`, so viewers compute smooth normals from each frame's points;
"per_frame" writes area-weighted vertex normals every frame (for tools that need authored
normals; as much data again as the points); "static" authors the rest-pose normals once (right
only near the rest pose, for tools that need normals when file size matters). Muscles and bones
never carry normals.

Layers (`layers=`): any subset of `LAYERS` ("skin", "muscles", "bones", "skeleton"; default
all); the others are not authored at all. `layer_bytes` counts the time-sampled data written for
each (points, extents, transforms; uncompressed, what dominates the file).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from exports.usd_static import (
    BONE_COLOR,
    SKIN_COLOR,
    StageStatic,
    VertexNormals,
    muscle_group_color,
    muscle_points_from_slices,
)
from scenes.atomic import new_temporary
from scenes.errors import InputError
from scenes.muscle_mesh import surface_ring_count
from scenes.versions import anatomorph_version

if TYPE_CHECKING:
    from pxr import Sdf

#: Save the layer when this many bytes of samples are pending (~35 frames of john; each save
#: also appends a new copy of the small structural sections, ~1.5 % of the file for 1,000 frames).
DEFAULT_FLUSH_BYTES = 16 * 2**20
NORMAL_MODES = (None, "static", "per_frame")
#: What a stage can hold; `layers=` picks a subset (default all).
LAYERS = ("skin", "muscles", "bones", "skeleton")
_SUFFIXES = (".usdc", ".usd", ".usda")
#: Rotation matrices further than this from orthonormal are refused (no scaled joints).
_ORTHO_TOL = 1e-4


def to_usd_dictionary(value: Any) -> Any:
    """A JSON-like value as something `customLayerData` can store in .usdc and .usda.

    dicts stay dicts (keys made strings), str / bool / int / float stay, lists of only strings,
    bools, ints or numbers become Vt string / bool / int64 / double arrays (an empty list an
    empty string array), numpy scalars and arrays are treated as their Python values, and
    anything else (None, nested or mixed lists) is stored as its JSON text.
    """
    from pxr import Vt

    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, dict):
        return {str(k): to_usd_dictionary(v) for k, v in value.items()}
    if isinstance(value, bool | str | float):
        return value
    if isinstance(value, int):
        return value if -(2**63) <= value < 2**63 else str(value)
    if isinstance(value, list | tuple):
        items = [v.item() if isinstance(v, np.generic) else v for v in value]
        if all(isinstance(v, str) for v in items):
            return Vt.StringArray(items)
        if all(isinstance(v, bool) for v in items):
            return Vt.BoolArray(items)
        if all(isinstance(v, int) and not isinstance(v, bool) for v in items):
            if all(-(2**63) <= v < 2**63 for v in items):
                return Vt.Int64Array(items)
        elif all(isinstance(v, int | float) and not isinstance(v, bool) for v in items):
            return Vt.DoubleArray([float(v) for v in items])
    return json.dumps(value, default=str)


def _identifier(name: str, taken: set[str]) -> str:
    """A valid prim name for `name`, unique in `taken` (and recorded there)."""
    from pxr import Tf

    base = Tf.MakeValidIdentifier(name)
    out, k = base, 1
    while out in taken:
        k += 1
        out = f"{base}_{k}"
    taken.add(out)
    return out


def _named(prim, name: str) -> None:
    """Keep the original `name` as the prim's displayName where the prim name had to differ."""
    if prim.GetName() != name:
        prim.SetDisplayName(name)


def _usd_matrices(xforms: np.ndarray):
    """(J, 4, 4) column-vector transforms as a Vt.Matrix4dArray (USD: row vectors, transposed)."""
    from pxr import Vt

    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(xforms, -1, -2)))


def _local_transforms(world: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parent-relative translations (J, 3) and rotations as quaternions x, y, z, w (J, 4) of
    rigid world transforms (J, 4, 4); the root's are its world ones."""
    from scipy.spatial.transform import Rotation

    rot, pos = world[:, :3, :3], world[:, :3, 3]
    par = np.where(parents < 0, 0, parents)
    rp = np.where((parents < 0)[:, None, None], np.eye(3), rot[par])
    tp = np.where((parents < 0)[:, None], 0.0, pos[par])
    local_r = np.swapaxes(rp, 1, 2) @ rot
    local_t = np.einsum("jba,jb->ja", rp, pos - tp)
    return local_t, Rotation.from_matrix(local_r).as_quat()


@dataclass
class _Paths:
    """Sdf paths of every time-sampled attribute; bone_segments[i] drives bone_xforms[i]."""

    skin_points: Sdf.Path | None = None
    skin_extent: Sdf.Path | None = None
    skin_normals: Sdf.Path | None = None
    group_points: list[Sdf.Path] = field(default_factory=list)
    group_extent: list[Sdf.Path] = field(default_factory=list)
    bone_xforms: list[Sdf.Path] = field(default_factory=list)
    bone_segments: list[int] = field(default_factory=list)
    anim_translations: Sdf.Path | None = None
    anim_rotations: Sdf.Path | None = None


class UsdAnimationWriter:
    """Write an animation frame by frame into a USD file (module docstring).

    Use as a context manager::

        with UsdAnimationWriter("walk.usdc", fps=120, static=StageStatic.from_fitted(model),
                                metadata={"parameters": ..., "inputs": ...}) as out:
            for f in range(n):
                out.write_frame(f, skin_points, muscle_slices=(centres, axes, origins, insertions),
                                segment_xforms=xforms)
        # the file exists only now

    Args:
        path: output file (.usdc, .usd: binary crate; .usda: text). Parent folders are created.
        fps: frames per second (timeCodesPerSecond and framesPerSecond).
        static: the time-independent content (`StageStatic`).
        metadata: JSON-ready dict stored under customLayerData["anatomorph"] (parameters, input
            files, ...), next to the writer's own "version", "body", "fps", "frames".
        start_frame: time code of the first frame; frames are `start_frame, start_frame + 1, ...`.
        usda: True for text output; None: from the suffix. Must agree with the suffix.
        normals: None, "static" or "per_frame" (module docstring).
        flush_bytes: save the layer when this many bytes of samples are pending; None: only at
            the end (memory then grows with the clip).
        layers: the parts to write, a non-empty subset of `LAYERS` (module docstring).

    Raises:
        InputError: bad path (suffix, a directory, an unwritable or impossible folder) or fps.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        fps: float,
        static: StageStatic,
        metadata: dict | None = None,
        start_frame: int = 0,
        usda: bool | None = None,
        normals: str | None = None,
        flush_bytes: int | None = DEFAULT_FLUSH_BYTES,
        layers: tuple[str, ...] | list[str] = LAYERS,
    ) -> None:
        # All of usd-core's Python modules are loaded before the temporary file exists: USD
        # loads some lazily (Kind, on opening the stage), and a signal that lands inside that
        # load makes usd-core print a traceback over our one-line message.
        from pxr import Kind, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, Vt  # noqa: F401

        layers = tuple(layers)
        unknown = [x for x in layers if x not in LAYERS]
        if unknown or not layers:
            raise InputError(
                f"layers: expected some of {', '.join(LAYERS)}, got {', '.join(layers) or 'none'}"
            )
        self.layers = tuple(x for x in LAYERS if x in layers)
        self.layer_bytes = dict.fromkeys(self.layers, 0)

        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in _SUFFIXES:
            raise InputError(f"{self.path}: expected a .usdc, .usd or .usda file name")
        text = suffix == ".usda"
        if usda is not None and bool(usda) != text:
            raise InputError(
                f"{self.path}: usda={usda} but the suffix {suffix} says "
                f"{'text' if text else 'binary'}"
            )
        if not (isinstance(fps, int | float) and np.isfinite(fps) and fps > 0):
            raise InputError(f"fps: expected a positive number of frames per second, got {fps!r}")
        if normals not in NORMAL_MODES:
            raise ValueError(f"normals: expected one of {NORMAL_MODES}, got {normals!r}")
        if self.path.is_dir():
            raise InputError(f"{self.path}: is a directory, expected a file name")
        self.fps = float(fps)
        self.static = static
        self.start_frame = int(start_frame)
        self.usda = text
        self.normals = normals
        self.flush_bytes = flush_bytes
        self.frames_written = 0
        self.pending_bytes = 0
        self._saved_bytes = 0
        self.saves = 0
        self.seconds = 0.0
        self._closed = False
        self._finished = False
        self._tmp: Path | None = None
        self._tmp_text: Path | None = None
        self._layer: Sdf.Layer | None = None
        t0 = time.perf_counter()
        try:
            tmp = new_temporary(self.path, ".tmp.usdc")
        except OSError as e:
            raise InputError(
                f"{self.path}: cannot write in {self.path.parent}: {e.strerror or e}"
            ) from None
        self._tmp = tmp
        try:
            self._layer = Sdf.Layer.CreateNew(str(self._tmp))
            if self._layer is None:
                raise InputError(f"{self.path}: usd-core could not create {self._tmp}")
            self._metadata = metadata or {}
            self._paths = self._author_static()
            self._layer.Save()
        except BaseException:
            self.abort()
            raise
        self.seconds += time.perf_counter() - t0

    # -- context manager -------------------------------------------------------------------------

    def __enter__(self) -> UsdAnimationWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            self.abort()

    # -- static content --------------------------------------------------------------------------

    def _custom_data(self, frames: int) -> dict:
        st = self.static
        own = {
            "version": anatomorph_version(),
            "writer": "exports.usd_writer.UsdAnimationWriter",
            "body": st.name,
            "fps": self.fps,
            "start_frame": self.start_frame,
            "frames": frames,
            "normals": self.normals or "none",
            "layers": list(self.layers),
            "muscle_slices": st.n_slices,
            "muscle_rings": surface_ring_count(st.n_slices),
            "muscle_ring_points": st.n_around,
            "frame": "Z up, faces -Y, subject's left +X, metres",
        }
        merged = {**self._metadata, **own}
        return {"anatomorph": to_usd_dictionary(merged)}

    def _author_static(self) -> _Paths:
        from pxr import Usd, UsdGeom, UsdSkel

        layer, paths = self._layer, _Paths()
        stage = Usd.Stage.Open(layer)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        layer.timeCodesPerSecond = self.fps
        layer.framesPerSecond = self.fps
        layer.startTimeCode = self.start_frame
        layer.endTimeCode = self.start_frame
        layer.customLayerData = self._custom_data(0)
        root = UsdSkel.Root.Define(stage, "/Body")
        stage.SetDefaultPrim(root.GetPrim())

        self._author_skin(stage, paths)
        self._author_muscles(stage, paths)
        joint_ids, rest_usd = self._author_bones(stage, paths)
        if "skeleton" in self.layers:
            self._author_skeleton(stage, paths, joint_ids, rest_usd)
        return paths

    def _mesh(self, stage, path, points, faces, color, normals=None):
        """A triangle mesh at `path` with its extent and constant displayColor."""
        from pxr import Gf, UsdGeom, Vt

        m = UsdGeom.Mesh.Define(stage, path)
        m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
        m.CreateFaceVertexIndicesAttr(
            Vt.IntArray.FromNumpy(np.ascontiguousarray(faces, np.int32).ravel())
        )
        m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
        m.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(self._extent(points)))
        m.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(*color)]))
        if normals is not None:
            m.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals))
            m.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        return m

    def _author_skin(self, stage, paths: _Paths) -> None:
        """The skin mesh (and its polygons, UVs and material when the body has them)."""
        st = self.static
        self._normals = (
            VertexNormals(st.skin_faces, len(st.skin_rest_points))
            if self.normals and "skin" in self.layers
            else None
        )
        if "skin" in self.layers:
            rest_n = self._normals(st.skin_rest_points) if self._normals else None
            skin = self._mesh(
                stage, "/Body/Skin", st.skin_rest_points, st.skin_faces, SKIN_COLOR, rest_n
            )
            paths.skin_points = skin.GetPointsAttr().GetPath()
            paths.skin_extent = skin.GetExtentAttr().GetPath()
            if self.normals == "per_frame":
                paths.skin_normals = skin.GetNormalsAttr().GetPath()
            if st.skin_surface is not None:
                self._author_surface(stage, skin, st.skin_surface)

    def _author_muscles(self, stage, paths: _Paths) -> None:
        """One mesh per muscle group, its muscles in model order as face subsets; also the
        gather order of the per-frame muscle points."""
        from pxr import UsdGeom, Vt

        st = self.static
        if "muscles" in self.layers:
            UsdGeom.Xform.Define(stage, "/Body/Muscles")
        groups = sorted(set(st.muscle_groups))
        group_of = np.array([groups.index(g) for g in st.muscle_groups], dtype=np.intp)
        order = np.argsort(group_of, kind="stable")
        p = st.points_per_muscle
        self._muscle_order = order
        self._muscle_gather = (order[:, None] * p + np.arange(p)).ravel()
        counts = np.bincount(group_of, minlength=len(groups))
        self._group_point_offsets = np.concatenate([[0], np.cumsum(counts * p)])
        taken: set[str] = set()
        rest = st.muscle_rest_points[self._muscle_gather]
        nf = len(st.muscle_faces)
        for g, group in enumerate(groups if "muscles" in self.layers else ()):
            members = order[group_of[order] == g]
            k = len(members)
            faces = (st.muscle_faces[None] + (p * np.arange(k))[:, None, None]).reshape(-1, 3)
            a, b = self._group_point_offsets[g], self._group_point_offsets[g + 1]
            gm = self._mesh(
                stage,
                f"/Body/Muscles/{_identifier(group, taken)}",
                rest[a:b],
                faces,
                muscle_group_color(group),
            )
            paths.group_points.append(gm.GetPointsAttr().GetPath())
            paths.group_extent.append(gm.GetExtentAttr().GetPath())
            sub_names: set[str] = set()
            for i, m in enumerate(members):
                subset = UsdGeom.Subset.CreateGeomSubset(
                    gm,
                    _identifier(st.muscle_names[m], sub_names),
                    UsdGeom.Tokens.face,
                    Vt.IntArray.FromNumpy(np.arange(i * nf, (i + 1) * nf, dtype=np.int32)),
                    familyName="muscle",
                )
                _named(subset.GetPrim(), st.muscle_names[m])
            UsdGeom.Subset.SetFamilyType(gm, "muscle", UsdGeom.Tokens.partition)

    def _author_bones(self, stage, paths: _Paths) -> tuple[list[str], object]:
        """Per segment an Xform in world coordinates, its bones in segment-local ones. Returns
        the segments' prim names and rest transforms (the skeleton uses them too)."""
        from pxr import UsdGeom

        st = self.static
        if "bones" in self.layers:
            UsdGeom.Xform.Define(stage, "/Body/Bones")
        rest_usd = _usd_matrices(st.rest_xforms)
        segment_names: set[str] = set()
        joint_ids = [_identifier(n, segment_names) for n in st.joint_names]
        segments = sorted(set(st.bone_segments.tolist())) if "bones" in self.layers else []
        for j in segments:
            seg = UsdGeom.Xform.Define(stage, f"/Body/Bones/{joint_ids[j]}")
            _named(seg.GetPrim(), st.joint_names[j])
            op = seg.AddTransformOp()
            op.Set(rest_usd[j])
            paths.bone_xforms.append(op.GetAttr().GetPath())
            paths.bone_segments.append(j)
            names: set[str] = set()
            for b in np.flatnonzero(st.bone_segments == j):
                pts, faces = st.bone_mesh(int(b))
                bm = self._mesh(
                    stage,
                    f"{seg.GetPath()}/{_identifier(st.bone_names[b], names)}",
                    pts,
                    faces,
                    BONE_COLOR,
                )
                _named(bm.GetPrim(), st.bone_names[b])
        self._bone_segments = np.array(paths.bone_segments, dtype=np.intp)
        return joint_ids, rest_usd

    def _author_surface(self, stage, skin, surface) -> None:
        """The skin's polygons, UVs, subdivision scheme and textured material as given."""
        from pxr import Sdf, UsdGeom, UsdShade, Vt

        skin.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(surface.face_counts))
        skin.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(surface.face_indices))
        # Authored normals only mean something without subdivision.
        scheme = surface.subdivision if self.normals is None else "none"
        skin.GetSubdivisionSchemeAttr().Set(scheme)
        if surface.uvs is not None:
            st = UsdGeom.PrimvarsAPI(skin.GetPrim()).CreatePrimvar(
                "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying
            )
            st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(surface.uvs, np.float32)))
        if surface.texture is None or surface.uvs is None:
            return
        material = UsdShade.Material.Define(stage, "/Body/Looks/Skin")
        shader = UsdShade.Shader.Define(stage, "/Body/Looks/Skin/Surface")
        shader.CreateIdAttr("UsdPreviewSurface")
        shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.6)
        reader = UsdShade.Shader.Define(stage, "/Body/Looks/Skin/st")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        texture = UsdShade.Shader.Define(stage, "/Body/Looks/Skin/Texture")
        texture.CreateIdAttr("UsdUVTexture")
        # Relative to the stage, so the stage and its texture can move together.
        image = os.path.relpath(surface.texture, self.path.resolve().parent)
        texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(image))
        texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
            reader.ConnectableAPI(), "result"
        )
        rgb = texture.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
        material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
        UsdShade.MaterialBindingAPI.Apply(skin.GetPrim()).Bind(material)

    def _author_skeleton(self, stage, paths: _Paths, joint_ids: list[str], rest_usd) -> None:
        """The UsdSkel Skeleton (rest and bind transforms) and its SkelAnimation."""
        from pxr import UsdSkel, Vt

        st = self.static
        joint_paths: list[str] = []
        for j, name in enumerate(joint_ids):
            par = int(st.joint_parents[j])
            joint_paths.append(name if par < 0 else f"{joint_paths[par]}/{name}")
        skel = UsdSkel.Skeleton.Define(stage, "/Body/Skeleton")
        skel.CreateJointsAttr(Vt.TokenArray(joint_paths))
        skel.CreateJointNamesAttr(Vt.TokenArray(list(st.joint_names)))
        skel.CreateBindTransformsAttr(rest_usd)
        rest_local = (
            np.linalg.inv(
                np.where(
                    (st.joint_parents < 0)[:, None, None],
                    np.eye(4),
                    st.rest_xforms[st.joint_parents],
                )
            )
            @ st.rest_xforms
        )
        skel.CreateRestTransformsAttr(_usd_matrices(rest_local))
        anim = UsdSkel.Animation.Define(stage, "/Body/Skeleton/Animation")
        anim.CreateJointsAttr(Vt.TokenArray(joint_paths))
        t, q = _local_transforms(st.rest_xforms, st.joint_parents)
        anim.CreateTranslationsAttr(Vt.Vec3fArray.FromNumpy(t.astype(np.float32)))
        anim.CreateRotationsAttr(Vt.QuatfArray.FromNumpy(q.astype(np.float32)))
        anim.CreateScalesAttr(Vt.Vec3hArray.FromNumpy(np.ones((st.n_joints, 3), np.float16)))
        binding = UsdSkel.BindingAPI.Apply(skel.GetPrim())
        binding.CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        paths.anim_translations = anim.GetTranslationsAttr().GetPath()
        paths.anim_rotations = anim.GetRotationsAttr().GetPath()

    @staticmethod
    def _extent(points: np.ndarray) -> np.ndarray:
        cols = np.ascontiguousarray(points.T)  # reducing along rows of (N, 3) is ~10x slower
        return np.stack([cols.min(axis=1), cols.max(axis=1)]).astype(np.float32)

    # -- frames ----------------------------------------------------------------------------------

    def _points(self, name: str, value, count: int) -> np.ndarray:
        arr = np.ascontiguousarray(value, dtype=np.float32)
        if arr.shape != (count, 3):
            raise ValueError(f"{name}: expected shape ({count}, 3), got {arr.shape}")
        return arr

    def _finite(self, name: str, bounds: np.ndarray) -> None:
        # min / max propagate NaN and keep +-inf, so finite bounds mean finite points.
        if not np.isfinite(bounds).all():
            raise ValueError(
                f"{name}: frame {self.start_frame + self.frames_written} has non-finite values"
            )

    def _muscles(self, muscle_points, muscle_slices) -> np.ndarray:
        """(Pm, 3) float32 muscle points of one frame in group order."""
        st = self.static
        if (muscle_points is None) == (muscle_slices is None):
            raise ValueError("give exactly one of muscle_points and muscle_slices")
        if muscle_points is not None:
            pts = self._points("muscle_points", muscle_points, st.muscle_point_count)
            return pts[self._muscle_gather]
        if not 2 <= len(muscle_slices) <= 4:
            raise ValueError("muscle_slices: expected (centres, axes[, origins[, insertions]])")
        arrays = [*muscle_slices, None, None][:4]
        m, s = st.n_muscles, st.n_slices
        shapes = ((m, s, 3), (m, s, 2, 3), (m, 3), (m, 3))
        names = ("centres", "axes", "origins", "insertions")
        order = self._muscle_order
        picked = []
        for name, arr, shape in zip(names, arrays, shapes, strict=True):
            if arr is None:
                picked.append(None)
                continue
            arr = np.asarray(arr)
            if arr.shape != shape:
                raise ValueError(f"muscle_slices {name}: expected shape {shape}, got {arr.shape}")
            picked.append(arr[order])
        layout = st.muscle_ring_layout
        if layout is not None:
            layout = tuple(np.asarray(part)[order] for part in layout)
        return muscle_points_from_slices(*picked, st.n_around, layout)

    def _segment_xforms(self, xforms, positions, quats_xyzw) -> np.ndarray:
        j = self.static.n_joints
        if xforms is not None:
            if positions is not None or quats_xyzw is not None:
                raise ValueError("give segment_xforms or segment_positions + segment_quats_xyzw")
            w = np.asarray(xforms, dtype=np.float64)
            if w.shape != (j, 4, 4):
                raise ValueError(f"segment_xforms: expected shape ({j}, 4, 4), got {w.shape}")
        else:
            from scipy.spatial.transform import Rotation

            if positions is None or quats_xyzw is None:
                raise ValueError(
                    "segment transforms missing: give segment_xforms or "
                    "segment_positions + segment_quats_xyzw"
                )
            pos = np.asarray(positions, dtype=np.float64)
            q = np.asarray(quats_xyzw, dtype=np.float64)
            if pos.shape != (j, 3) or q.shape != (j, 4):
                raise ValueError(
                    f"segment_positions / segment_quats_xyzw: expected shapes ({j}, 3) / ({j}, 4),"
                    f" got {pos.shape} / {q.shape}"
                )
            w = np.zeros((j, 4, 4))
            w[:, :3, :3] = Rotation.from_quat(q).as_matrix()
            w[:, :3, 3] = pos
            w[:, 3, 3] = 1.0
        return self._check_rigid("segment transforms", w)

    def _check_rigid(self, name: str, w: np.ndarray) -> np.ndarray:
        if not np.isfinite(w).all():
            raise ValueError(
                f"{name}: frame {self.start_frame + self.frames_written} has non-finite values"
            )
        r = w[:, :3, :3]
        err = np.abs(np.swapaxes(r, 1, 2) @ r - np.eye(3)).max()
        if err > _ORTHO_TOL or np.abs(w[:, 3] - (0, 0, 0, 1)).max() > 0:
            raise ValueError(f"{name}: expected rigid transforms (rotation + translation)")
        return w

    def write_frame(
        self,
        frame_index: int,
        skin_points: np.ndarray,
        *,
        muscle_points: np.ndarray | None = None,
        muscle_slices: tuple | None = None,
        segment_xforms: np.ndarray | None = None,
        segment_positions: np.ndarray | None = None,
        segment_quats_xyzw: np.ndarray | None = None,
        joint_xforms: np.ndarray | None = None,
    ) -> None:
        """Append one frame; frames come in order `start_frame, start_frame + 1, ...`.

        Args:
            frame_index: this frame's time code.
            skin_points: (V, 3) metres (written as float32).
            muscle_points: (Pm, 3) metres in the `StageStatic` muscle layout; or
            muscle_slices: (centres (M, S, 3), axes (M, S, 2, 3), origins (M, 3) | None,
                insertions (M, 3) | None), from which the points are made.
            segment_xforms: (J, 4, 4) rigid segment body-to-world transforms (column vectors,
                the body frames of `StageStatic.rest_xforms`); or
            segment_positions (J, 3) + segment_quats_xyzw (J, 4): the same as origin and
                orientation (`sim.drive.SegmentTransforms` per frame).
            joint_xforms: (J, 4, 4) world transforms of the skeleton's joints for the
                SkelAnimation; default: the segment transforms.

        Raises:
            ValueError: wrong frame index, shapes, non-finite or non-rigid values.
        """
        from pxr import Sdf, Vt

        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        expected = self.start_frame + self.frames_written
        if frame_index != expected:
            raise ValueError(
                f"frame_index: expected {expected} (frames in order), got {frame_index}"
            )
        t0 = time.perf_counter()
        st = self.static
        skin = self._points("skin_points", skin_points, len(st.skin_rest_points))
        skin_extent = self._extent(skin)
        self._finite("skin_points", skin_extent)
        offs = self._group_point_offsets
        if "muscles" in self.layers:
            muscles = self._muscles(muscle_points, muscle_slices)
            cols = np.ascontiguousarray(muscles.T)
            lo = np.minimum.reduceat(cols, offs[:-1], axis=1).T
            hi = np.maximum.reduceat(cols, offs[:-1], axis=1).T
            self._finite("muscle points", lo)
            self._finite("muscle points", hi)
        seg = self._segment_xforms(segment_xforms, segment_positions, segment_quats_xyzw)
        joints = seg
        if joint_xforms is not None:
            joints = np.asarray(joint_xforms, dtype=np.float64)
            if joints.shape != (st.n_joints, 4, 4):
                raise ValueError(
                    f"joint_xforms: expected shape ({st.n_joints}, 4, 4), got {joints.shape}"
                )
            self._check_rigid("joint_xforms", joints)
        local_t, local_q = _local_transforms(joints, st.joint_parents)
        bones = _usd_matrices(seg[self._bone_segments]) if len(self._bone_segments) else []

        p, layer, tc = self._paths, self._layer, float(frame_index)
        sizes = self.layer_bytes
        with Sdf.ChangeBlock():
            if p.skin_points is not None:
                layer.SetTimeSample(p.skin_points, tc, Vt.Vec3fArray.FromNumpy(skin))
                layer.SetTimeSample(p.skin_extent, tc, Vt.Vec3fArray.FromNumpy(skin_extent))
                sizes["skin"] += skin.nbytes + skin_extent.nbytes
            if p.skin_normals is not None:
                normals = self._normals(skin)
                layer.SetTimeSample(p.skin_normals, tc, Vt.Vec3fArray.FromNumpy(normals))
                sizes["skin"] += skin.nbytes
            for g, (pp, ep) in enumerate(zip(p.group_points, p.group_extent, strict=True)):
                layer.SetTimeSample(pp, tc, Vt.Vec3fArray.FromNumpy(muscles[offs[g] : offs[g + 1]]))
                layer.SetTimeSample(ep, tc, Vt.Vec3fArray.FromNumpy(np.stack([lo[g], hi[g]])))
            if "muscles" in sizes:
                sizes["muscles"] += muscles.nbytes + 24 * len(p.group_points)
            for i, path in enumerate(p.bone_xforms):
                layer.SetTimeSample(path, tc, bones[i])
            if "bones" in sizes:
                sizes["bones"] += 128 * len(p.bone_xforms)
            if p.anim_translations is not None:
                layer.SetTimeSample(
                    p.anim_translations, tc, Vt.Vec3fArray.FromNumpy(local_t.astype(np.float32))
                )
                layer.SetTimeSample(
                    p.anim_rotations, tc, Vt.QuatfArray.FromNumpy(local_q.astype(np.float32))
                )
                sizes["skeleton"] += 28 * st.n_joints
        self.frames_written += 1
        self.pending_bytes = sum(sizes.values()) - self._saved_bytes
        if self.flush_bytes is not None and self.pending_bytes >= self.flush_bytes:
            self._save()
        self.seconds += time.perf_counter() - t0

    def _save(self) -> None:
        self._layer.Save()
        self.saves += 1
        self.pending_bytes = 0
        self._saved_bytes = sum(self.layer_bytes.values())

    # -- finishing -------------------------------------------------------------------------------

    def close(self) -> Path:
        """Finish the file and rename it onto `path`; returns `path`. Without any frame written
        it raises ValueError and writes nothing."""
        if self._closed:
            return self.path
        if self.frames_written == 0:
            self.abort()
            raise ValueError(f"{self.path}: no frames were written; nothing saved")
        t0 = time.perf_counter()
        try:
            layer = self._layer
            layer.endTimeCode = self.start_frame + self.frames_written - 1
            layer.customLayerData = self._custom_data(self.frames_written)
            self._save()
            final = self._tmp
            if self.usda:
                self._tmp_text = new_temporary(self.path, ".tmp.usda")
                text = str(self._tmp_text)
                if not layer.Export(text):
                    raise OSError(f"usd-core could not export {text}")
                final = self._tmp_text
            self._layer = layer = None
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(final, 0o666 & ~umask)
            os.replace(final, self.path)
        except BaseException:
            self.abort()
            raise
        if self.usda and self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
        self._tmp = self._tmp_text = None
        self._closed = self._finished = True
        self.seconds += time.perf_counter() - t0
        return self.path

    def abort(self) -> None:
        """Drop everything written so far: the temporary files go, `path` is not touched."""
        self._closed = True
        self._layer = None
        for tmp in (getattr(self, "_tmp", None), getattr(self, "_tmp_text", None)):
            if tmp is not None:
                tmp.unlink(missing_ok=True)
        self._tmp = self._tmp_text = None

    @property
    def summary(self) -> dict:
        """Frames written, writer seconds, layer saves and the output size (after close)."""
        size = self.path.stat().st_size if self._finished else None
        return {
            "path": str(self.path),
            "frames": self.frames_written,
            "seconds": self.seconds,
            "saves": self.saves,
            "bytes": size,
            "layer_bytes": dict(self.layer_bytes),
        }
