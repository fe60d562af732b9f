"""The skin's surface as the user gave it: polygons (quads stay quads), face-varying UVs, the
texture image and the subdivision scheme. The simulation works on triangles
(`Surface.triangles`); the exported stage shows this surface (`exports.usd_writer`).

`read_obj` reads a Wavefront OBJ without changing it: vertices in file order (`v` lines), faces
as written (`f` lines with `v`, `v/vt`, `v//vn` or `v/vt/vn` corners, 1-based or negative
indices), UVs per corner from `vt`, and the texture named by the first `map_Kd` of the material
libraries (`mtllib`) that the faces use, resolved next to the .mtl file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenes.errors import InputError, SkinError

SUBDIVISION_SCHEMES = ("none", "catmullClark")


@dataclass(frozen=True, eq=False)
class Surface:
    """Polygon topology, UVs and texture of a skin with V vertices.

    Attributes:
        face_counts: (P,) int32 corners of each polygon (3 or more).
        face_indices: (C,) int32 vertex index of each corner, C = face_counts.sum(), polygons
            in order, corners in their winding order.
        uvs: (C, 2) float32 texture coordinates per corner (face-varying), or None.
        texture: path of the texture image (as given, resolved), or None.
        subdivision: "none" or "catmullClark" (how viewers should smooth the surface).
    """

    face_counts: np.ndarray
    face_indices: np.ndarray
    uvs: np.ndarray | None = None
    texture: str | None = None
    subdivision: str = "none"

    def __post_init__(self) -> None:
        counts, idx = self.face_counts, self.face_indices
        if counts.ndim != 1 or idx.ndim != 1 or int(counts.sum()) != len(idx):
            raise ValueError("face_counts must sum to the length of face_indices")
        if counts.size and counts.min() < 3:
            raise ValueError("every polygon needs at least 3 corners")
        if self.uvs is not None and self.uvs.shape != (len(idx), 2):
            raise ValueError(f"uvs must be ({len(idx)}, 2), got {self.uvs.shape}")
        if self.subdivision not in SUBDIVISION_SCHEMES:
            raise ValueError(f"subdivision must be one of {SUBDIVISION_SCHEMES}")

    @property
    def n_faces(self) -> int:
        """P polygons."""
        return len(self.face_counts)

    def triangles(self) -> np.ndarray:
        """(T, 3) int32 fan triangulation, polygon by polygon: (c0, c_k, c_k+1); a quad
        (a b c d) gives (a b c), (a c d)."""
        counts = self.face_counts.astype(np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        per = counts - 2
        first = np.repeat(starts, per)
        k = np.arange(per.sum()) - np.repeat(np.cumsum(per) - per, per)
        tris = np.stack([first, first + 1 + k, first + 2 + k], axis=1)
        return self.face_indices[tris].astype(np.int32)

    def reversed(self) -> Surface:
        """The same polygons wound the other way (each one's corners and UVs reversed)."""
        counts = self.face_counts.astype(np.int64)
        ends = np.cumsum(counts)
        starts = ends - counts
        pos = np.arange(len(self.face_indices))
        poly = np.repeat(np.arange(len(counts)), counts)
        order = starts[poly] + (ends[poly] - 1 - pos)
        return Surface(
            self.face_counts,
            self.face_indices[order],
            None if self.uvs is None else self.uvs[order],
            self.texture,
            self.subdivision,
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        """npz members (`surface_*`); the texture and scheme go in `surface_info`."""
        out = {
            "surface_face_counts": self.face_counts.astype(np.int32),
            "surface_face_indices": self.face_indices.astype(np.int32),
            "surface_info": np.array(f"{self.subdivision}\n{self.texture or ''}"),
        }
        if self.uvs is not None:
            out["surface_uvs"] = self.uvs.astype(np.float32)
        return out

    @staticmethod
    def from_arrays(arrays) -> Surface | None:
        """The `Surface` saved by `to_arrays`, or None when there is none."""
        if "surface_face_counts" not in arrays:
            return None
        scheme, _, texture = str(arrays["surface_info"]).partition("\n")
        return Surface(
            np.asarray(arrays["surface_face_counts"], dtype=np.int32),
            np.asarray(arrays["surface_face_indices"], dtype=np.int32),
            np.asarray(arrays["surface_uvs"], dtype=np.float32)
            if "surface_uvs" in arrays
            else None,
            texture or None,
            scheme,
        )


def quads_from_triangle_pairs(triangles: np.ndarray) -> np.ndarray:
    """(Q, 4) quads (a b c d) from (2Q, 3) triangles made as (a b c), (a c d) pairs."""
    t0, t1 = triangles[0::2], triangles[1::2]
    if len(t0) != len(t1) or not (
        np.array_equal(t0[:, 0], t1[:, 0]) and np.array_equal(t0[:, 2], t1[:, 1])
    ):
        raise ValueError("triangles are not (a b c), (a c d) pairs")
    return np.concatenate([t0, t1[:, 2:]], axis=1)


def _index(token: str, count: int, where: str) -> int:
    try:
        i = int(token)
    except ValueError:
        raise InputError(f"{where}: index {token!r} is not a whole number") from None
    k = i - 1 if i > 0 else count + i
    if i == 0 or not 0 <= k < count:
        raise InputError(f"{where}: index {i} is outside the {count} defined so far")
    return k


def read_obj(path: str | Path) -> tuple[np.ndarray, Surface]:
    """(V, 3) float64 vertices in the file's units and axes, and the `Surface` of an OBJ."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"{path}: cannot read the file: {exc.strerror or exc}") from None
    verts: list[list[float]] = []
    uv_table: list[list[float]] = []
    counts: list[int] = []
    corners: list[int] = []
    corner_uvs: list[int] = []
    mtllibs: list[str] = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        key, *rest = line.split()
        where = f"{path}:{n}"
        if key == "v":
            try:
                verts.append([float(x) for x in rest[:3]])
            except ValueError:
                raise InputError(f"{where}: vertex coordinates are not numbers") from None
            if len(rest) < 3:
                raise InputError(f"{where}: a vertex needs 3 coordinates")
        elif key == "vt":
            try:
                uv_table.append([float(x) for x in rest[:2]] + [0.0] * (2 - len(rest[:2])))
            except ValueError:
                raise InputError(f"{where}: texture coordinates are not numbers") from None
        elif key == "f":
            if len(rest) < 3:
                raise InputError(f"{where}: a face needs at least 3 corners, found {len(rest)}")
            counts.append(len(rest))
            for tok in rest:
                parts = tok.split("/")
                corners.append(_index(parts[0], len(verts), where))
                has_uv = len(parts) > 1 and parts[1] != ""
                corner_uvs.append(_index(parts[1], len(uv_table), where) if has_uv else -1)
        elif key == "mtllib":
            mtllibs.append(line.split(None, 1)[1])
    if not verts or not counts:
        raise SkinError(f"{path}: the mesh is empty ({len(verts)} vertices, {len(counts)} faces)")
    uv_idx = np.array(corner_uvs, dtype=np.int64)
    uvs = None
    if uv_table and (uv_idx >= 0).all():
        uvs = np.asarray(uv_table, dtype=np.float32)[uv_idx]
    surface = Surface(
        np.array(counts, dtype=np.int32),
        np.array(corners, dtype=np.int32),
        uvs,
        _texture(path, mtllibs),
    )
    return np.asarray(verts, dtype=np.float64), surface


def _texture(obj: Path, mtllibs: list[str]) -> str | None:
    """The first `map_Kd` image of the material libraries, resolved; None if none exists."""
    for lib in mtllibs:
        mtl = (obj.parent / lib).resolve()
        if not mtl.is_file():
            continue
        for raw in mtl.read_text(encoding="utf-8", errors="replace").splitlines():
            words = raw.split("#", 1)[0].split()
            if words and words[0] == "map_Kd" and len(words) > 1:
                # Options (-s 1 1 1, -o ...) come before the file name, which is last.
                image = (mtl.parent / words[-1]).resolve()
                if image.is_file():
                    return str(image)
    return None
