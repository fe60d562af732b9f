"""Reads the meshes of a stage written by `exports.usd_writer.UsdAnimationWriter` back, at any
time code, as `SceneMesh` lists for the preview renderer; a file that is not such a stage is one
`InputError` naming the file and what is missing."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from exports.scene_mesh import SceneMesh
from scenes.errors import InputError


class StageReader:
    """The meshes of a stage written by `exports.usd_writer.UsdAnimationWriter`, at any time
    code: /Body/Skin (time-sampled points), /Body/Muscles/* (time-sampled points, constant
    displayColor), /Body/Bones/<segment>/* (static local points under time-sampled segment
    transforms). Topology and colours are read once."""

    def __init__(self, path: str | os.PathLike) -> None:
        from pxr import Usd

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such file")
        try:
            stage = Usd.Stage.Open(str(self.path))
        except Exception as exc:  # pxr.Tf.ErrorException: truncated, not USD, unreadable
            first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")
            detail = first.rpartition(" : ")[2].strip("'") or type(exc).__name__
            raise InputError(
                f"{self.path}: usd-core cannot open it as a USD stage ({detail})"
            ) from None
        if stage is None:
            raise InputError(f"{self.path}: usd-core cannot open it as a USD stage")
        try:
            self._read(stage)
        except InputError:
            raise
        except Exception as exc:  # Tf errors, None attributes, bad shapes of a damaged file
            raise InputError(
                f"{self.path}: not a readable anatomorph stage ({type(exc).__name__}: "
                f"{str(exc).splitlines()[0][:200] if str(exc) else 'damaged data'})"
            ) from None

    def _read(self, stage) -> None:
        from pxr import Usd, UsdGeom

        self.stage = stage
        skin = stage.GetPrimAtPath("/Body/Skin")
        if not skin or not skin.IsA(UsdGeom.Mesh):
            raise InputError(
                f"{self.path}: expected a Mesh at /Body/Skin (a stage written by anatomorph)"
            )
        self.start = float(stage.GetStartTimeCode())
        self.end = float(stage.GetEndTimeCode())
        self.fps = float(stage.GetTimeCodesPerSecond())
        info = stage.GetRootLayer().customLayerData.get("anatomorph", {})
        self.body = str(info.get("body", "")) if hasattr(info, "get") else ""
        self._skin = UsdGeom.Mesh(skin)
        self.skin_faces = self._triangles(self._skin)
        self.skin_color = self._color(self._skin)
        self._muscles = []
        muscles = stage.GetPrimAtPath("/Body/Muscles")
        if muscles:
            for prim in muscles.GetChildren():
                if prim.IsA(UsdGeom.Mesh):
                    m = UsdGeom.Mesh(prim)
                    self._muscles.append((m, self._triangles(m), self._color(m)))
        self._bones = []
        bones = stage.GetPrimAtPath("/Body/Bones")
        if bones:
            for prim in Usd.PrimRange(bones):
                if prim.IsA(UsdGeom.Mesh):
                    m = UsdGeom.Mesh(prim)
                    local = np.asarray(m.GetPointsAttr().Get(), dtype=np.float64)
                    self._bones.append((prim, local, self._triangles(m), self._color(m)))
        if self._bones:
            self.bone_faces = np.concatenate(
                [f + o for (_, _, f, _), o in zip(self._bones, self._offsets(), strict=True)]
            )
            self.bone_colors = np.concatenate(
                [np.broadcast_to(c, (len(f), 3)) for (_, _, f, c) in self._bones]
            )

    def _offsets(self) -> list[int]:
        sizes = [len(b[1]) for b in self._bones]
        return list(np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int))

    def _triangles(self, mesh) -> np.ndarray:
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
        idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
        where = f"{self.path}: {mesh.GetPath()}"
        if counts.ndim != 1 or idx.ndim != 1 or counts.sum() != len(idx):
            raise InputError(f"{where}: faceVertexCounts and faceVertexIndices disagree")
        if counts.size == 0:
            return np.zeros((0, 3), dtype=np.int64)
        if (counts == 3).all():
            return idx.reshape(-1, 3)
        if (counts < 3).any():
            raise InputError(f"{where}: faceVertexCounts below 3")
        # Fan-triangulate polygons.
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        k = np.repeat(starts, counts - 2)
        j = np.arange(len(k)) - np.repeat(np.cumsum(counts - 2) - (counts - 2), counts - 2)
        return np.stack([idx[k], idx[k + j + 1], idx[k + j + 2]], axis=1)

    @staticmethod
    def _color(mesh) -> np.ndarray:
        from exports.usd_static import BONE_COLOR

        value = mesh.GetDisplayColorPrimvar().Get()
        if value is None or len(value) == 0:
            return np.asarray(BONE_COLOR, dtype=np.float32)
        return np.asarray(value[0], dtype=np.float32)

    def check_frame(self, frame: float) -> float:
        if not self.start <= frame <= self.end:
            raise InputError(
                f"{self.path}: frame {frame:g} is outside the stage's frames "
                f"{self.start:g}..{self.end:g}"
            )
        return float(frame)

    def _points(self, mesh, t: float, faces: np.ndarray) -> np.ndarray:
        """(V, 3) points of `mesh` at time `t`, checked against its triangles."""
        pts = np.asarray(mesh.GetPointsAttr().Get(t) or [], dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1:] != (3,) or (len(faces) and faces.max() >= len(pts)):
            raise InputError(
                f"{self.path}: {mesh.GetPath()} has no usable points at frame {t:g} "
                "(a damaged or truncated stage?)"
            )
        if not np.isfinite(pts).all():
            raise InputError(f"{self.path}: {mesh.GetPath()}: NaN or inf points at frame {t:g}")
        return pts

    def skin_points(self, frame: float) -> np.ndarray:
        """(V, 3) skin points at `frame`, metres."""
        return self._points(self._skin, self.check_frame(frame), self.skin_faces)

    def meshes(self, frame: float, skin_opacity: float = 0.35) -> list[SceneMesh]:
        """The stage's meshes at `frame` (skin as in `exports.render.fitted_scene`)."""
        from pxr import UsdGeom

        t = self.check_frame(frame)
        out = []
        for m, faces, color in self._muscles:
            pts = self._points(m, t, faces)
            out.append(SceneMesh(pts, faces, color, 1.0, str(m.GetPath())))
        if self._bones:
            cache = UsdGeom.XformCache(t)
            pts = []
            for prim, local, _, _ in self._bones:
                mat = np.asarray(cache.GetLocalToWorldTransform(prim))  # row vectors
                pts.append(local @ mat[:3, :3] + mat[3, :3])
            out.append(
                SceneMesh(np.concatenate(pts), self.bone_faces, self.bone_colors, 1.0, "bones")
            )
        if skin_opacity > 0.0:
            out.append(
                SceneMesh(
                    self.skin_points(t),
                    self.skin_faces,
                    self.skin_color,
                    float(skin_opacity),
                    "skin",
                )
            )
        return out
