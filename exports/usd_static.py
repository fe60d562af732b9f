"""The time-independent part of an animation stage (`StageStatic`), its colours and its geometry.

`StageStatic.from_fitted(model)` takes everything the USD writer needs once from a
`fitting.fitted_model.FittedModel`: the skin topology and rest points, the skeleton with the rest
body frames of its segments, the bone meshes in segment-local coordinates, and the muscle mesh
topology.

Segment frames (the same as `sim.articulated`): segment j's origin is joint j's head and its rest
orientation is `scenes.skeleton.segment_rest_rotations` (local z along the bone). A per-frame
segment transform maps segment-local points to the world; bone vertices are stored as
`R_rest^T (x_world_rest - head)`, so the rest transform puts them back where the fit left them.

Muscle meshes: muscle m is `R * n_around + 2` points, `[origin, ring 0 .. ring R-1, insertion]`,
ring k point j = `c_k + cos(2 pi j / n) A0_k + sin(2 pi j / n) A1_k` with the closed,
outward-wound faces of `scenes.muscle_mesh`; the R rings are the S slices and the rings
`scenes.muscle_mesh.surface_rings` puts between them (R = `surface_ring_count(S)`). Origin and
insertion are the muscle's first and last fitted sites.

Colour palette (`displayColor`, linear RGB), fixed by muscle-group name `<side>_<region>`
(`scenes.generic_model`): the region picks the hue below; `left_*` is that colour mixed 20 %
towards white, `right_*` is it times 0.8, `mid_*` is it unchanged. A group of another shape
(a user's own model) gets a colour from the CRC-32 of its name.

    trunk (0.80, 0.18, 0.16)   neck (0.93, 0.55, 0.20)      hip (0.62, 0.20, 0.55)
    thigh (0.85, 0.35, 0.45)   calf (0.55, 0.25, 0.15)      foot (0.95, 0.75, 0.30)
    shoulder_girdle (0.35, 0.30, 0.70)   shoulder (0.25, 0.55, 0.75)
    upper_arm (0.20, 0.60, 0.45)   forearm (0.55, 0.70, 0.25)   hand (0.75, 0.55, 0.80)
    skin (0.87, 0.72, 0.62)   bone (0.90, 0.87, 0.78)
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

#: Region -> base colour of its muscle groups (linear RGB in [0, 1]).
REGION_COLORS: dict[str, tuple[float, float, float]] = {
    "trunk": (0.80, 0.18, 0.16),
    "neck": (0.93, 0.55, 0.20),
    "hip": (0.62, 0.20, 0.55),
    "thigh": (0.85, 0.35, 0.45),
    "calf": (0.55, 0.25, 0.15),
    "foot": (0.95, 0.75, 0.30),
    "shoulder_girdle": (0.35, 0.30, 0.70),
    "shoulder": (0.25, 0.55, 0.75),
    "upper_arm": (0.20, 0.60, 0.45),
    "forearm": (0.55, 0.70, 0.25),
    "hand": (0.75, 0.55, 0.80),
}
SKIN_COLOR = (0.87, 0.72, 0.62)
BONE_COLOR = (0.90, 0.87, 0.78)
#: Default points per muscle ring in the stage (the fit samples 20; 12 keeps files smaller).
DEFAULT_N_AROUND = 12


def muscle_group_color(group: str) -> tuple[float, float, float]:
    """Display colour of muscle group `group` (module docstring), linear RGB in [0, 1]."""
    side, _, region = group.partition("_")
    base = REGION_COLORS.get(region)
    if base is None or side not in ("left", "right", "mid"):
        h = zlib.crc32(group.encode("utf-8"))
        return tuple(0.25 + 0.65 * ((h >> s) & 0xFF) / 255.0 for s in (0, 8, 16))
    c = np.asarray(base)
    if side == "left":
        c = c + 0.2 * (1.0 - c)
    elif side == "right":
        c = 0.8 * c
    return tuple(float(x) for x in c)


def muscle_points_from_slices(
    slice_centres: np.ndarray,
    slice_axes: np.ndarray,
    origins: np.ndarray | None,
    insertions: np.ndarray | None,
    n_around: int,
    layout: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """All muscles' mesh points in the stage layout (module docstring), float32.

    Args:
        slice_centres: (M, S, 3) ellipse centres, metres.
        slice_axes: (M, S, 2, 3) ellipse axis vectors A0, A1 (lengths = semi-axes), metres.
        origins / insertions: (M, 3) end points, metres; None: the first / last slice centre.
        n_around: points per ring.
        layout: the rings' `scenes.muscle_mesh.ring_layout` (StageStatic.muscle_ring_layout);
            None: the layout of these slices (right for the rest shape).

    Returns:
        (M * P, 3) float32 points, P = `points_per_muscle(S, n_around)`; muscle m owns rows
        m P .. (m+1) P - 1. Computed in float32.
    """
    from scenes.muscle_mesh import surface_rings

    c, ax = surface_rings(
        np.asarray(slice_centres, dtype=np.float32),
        np.asarray(slice_axes, dtype=np.float32),
        None if origins is None else np.asarray(origins, dtype=np.float32),
        None if insertions is None else np.asarray(insertions, dtype=np.float32),
        layout,
    )
    m, s = c.shape[:2]
    th = 2.0 * np.pi * np.arange(n_around) / n_around
    cos, sin = np.cos(th).astype(np.float32), np.sin(th).astype(np.float32)
    # Coordinate-major (3, M, S, n) so the element-wise work runs along n; element-wise float32
    # gives every muscle the same bits wherever it sits in the arrays.
    a0 = np.ascontiguousarray(ax[:, :, 0].transpose(2, 0, 1))[..., None]
    a1 = np.ascontiguousarray(ax[:, :, 1].transpose(2, 0, 1))[..., None]
    rings = a0 * cos
    rings += a1 * sin
    rings += np.ascontiguousarray(c.transpose(2, 0, 1))[..., None]
    out = np.empty((m, s * n_around + 2, 3), dtype=np.float32)
    out[:, 0] = np.asarray(slice_centres)[:, 0] if origins is None else origins
    out[:, 1:-1].reshape(m, s, n_around, 3)[...] = rings.transpose(1, 2, 3, 0)
    out[:, -1] = np.asarray(slice_centres)[:, -1] if insertions is None else insertions
    return out.reshape(-1, 3)


def muscle_ring_layout(model) -> tuple[np.ndarray, np.ndarray]:
    """`scenes.muscle_mesh.ring_layout` of a `FittedModel`'s rest muscles (origins and
    insertions its first and last sites): (links, t), each (M, R)."""
    from scenes.muscle_mesh import ring_layout

    ends = np.asarray(model.site_offsets, dtype=np.int64)
    sites = np.asarray(model.sites, dtype=np.float64)
    centres = np.asarray(model.slice_centres, dtype=np.float64)
    return ring_layout(centres, sites[ends[:-1]], sites[ends[1:] - 1])


def points_per_muscle(n_slices: int, n_around: int) -> int:
    """P = R n + 2 mesh points of a muscle of S slices (R = `surface_ring_count(S)` rings)."""
    from scenes.muscle_mesh import surface_ring_count

    return surface_ring_count(n_slices) * n_around + 2


def muscle_faces(n_slices: int, n_around: int) -> np.ndarray:
    """(2 R n_around, 3) int32 faces of one muscle mesh of S = `n_slices` slices (indices into
    its own points; R = `surface_ring_count(S)`)."""
    from scenes.muscle_mesh import loft_faces, surface_ring_count

    return loft_faces(surface_ring_count(n_slices), n_around)[0]


class VertexNormals:
    """Area-weighted unit vertex normals of a fixed triangle topology, for many point sets.

    The vertex-face incidence (a sparse (V, F) matrix) is built once; each call sums the
    face cross products into the vertices in a fixed order (deterministic). A vertex on no face
    (or only degenerate ones) gets (0, 0, 1).
    """

    def __init__(self, faces: np.ndarray, n_vertices: int) -> None:
        import scipy.sparse as sp

        self.faces = np.asarray(faces, dtype=np.intp)
        f = len(self.faces)
        self._incidence = sp.csr_matrix(
            (np.ones(3 * f), (self.faces.ravel(), np.repeat(np.arange(f), 3))),
            shape=(n_vertices, f),
        )

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(V, 3) float32 unit normals of `points` (V, 3)."""
        p = np.asarray(points, dtype=np.float64)
        a = p[self.faces[:, 0]]
        e1, e2 = p[self.faces[:, 1]] - a, p[self.faces[:, 2]] - a
        fn = np.empty_like(e1)
        fn[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
        fn[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
        fn[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        out = self._incidence @ fn
        length = np.sqrt(np.einsum("ij,ij->i", out, out))
        bad = length <= 1e-30
        out[bad] = (0.0, 0.0, 1.0)
        length[bad] = 1.0
        return (out / length[:, None]).astype(np.float32)


def vertex_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) float32 area-weighted unit vertex normals of `points` (V, 3) on `faces` (F, 3)
    (`VertexNormals`; build one of those to reuse the topology)."""
    return VertexNormals(faces, len(points))(points)


def rest_frames(heads: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """(J, 4, 4) homogeneous body-to-world transforms (column vectors) from origins (J, 3) and
    rotations (J, 3, 3)."""
    out = np.zeros((len(heads), 4, 4))
    out[:, :3, :3] = rotations
    out[:, :3, 3] = heads
    out[:, 3, 3] = 1.0
    return out


@dataclass(frozen=True, eq=False)
class StageStatic:
    """What an animation stage holds once (shapes: V skin points, F skin triangles, J joints,
    B bones, N bone points, K bone triangles, M muscles, S slices, n ring points).

    Attributes:
        name: body name.
        skin_rest_points (V, 3) float32 metres; skin_faces (F, 3) int32.
        joint_names: J cmu_mb names; joint_parents (J,) int32, parents first.
        rest_xforms (J, 4, 4) float64: segment body-to-world transforms at rest (column vectors).
        bone_names / bone_segments (B,) int32: segment each bone moves with.
        bone_vertex_offsets / bone_face_offsets (B+1,) int64 into bone_local_points / bone_faces.
        bone_local_points (N, 3) float32: bone vertices in their segment's rest frame, metres.
        bone_faces (K, 3) int32: indices local to each bone (0 .. its vertex count - 1).
        muscle_names / muscle_groups: M names and colouring groups.
        n_slices (S), n_around (n): muscle ring layout (module docstring: R rings from S slices).
        muscle_faces (2 R n, 3) int32: one muscle's faces.
        muscle_rest_points (M (R n + 2), 3) float32: the fitted muscles' mesh points.
        site_offsets (M+1,) int64: muscle m's action-line sites are sites[o[m]:o[m+1]] (for
            `muscle_ends`).
        skin_surface: `scenes.surface.Surface`, the skin as given (polygons, UVs, texture,
            subdivision) shown in the stage instead of `skin_faces`; None: the triangles.
        muscle_ring_layout: (links (M, R) int32, t (M, R)) where the surface rings lie on each
            muscle's chain (`scenes.muscle_mesh.ring_layout` of the rest shape).
    """

    name: str
    skin_rest_points: np.ndarray
    skin_faces: np.ndarray
    joint_names: tuple[str, ...]
    joint_parents: np.ndarray
    rest_xforms: np.ndarray
    bone_names: tuple[str, ...]
    bone_segments: np.ndarray
    bone_vertex_offsets: np.ndarray
    bone_face_offsets: np.ndarray
    bone_local_points: np.ndarray
    bone_faces: np.ndarray
    muscle_names: tuple[str, ...]
    muscle_groups: tuple[str, ...]
    n_slices: int
    n_around: int
    muscle_faces: np.ndarray
    muscle_rest_points: np.ndarray
    site_offsets: np.ndarray
    skin_surface: object = None
    muscle_ring_layout: tuple | None = None

    @classmethod
    def from_fitted(
        cls,
        model,
        *,
        rest_rotations: np.ndarray | None = None,
        n_around: int = DEFAULT_N_AROUND,
    ) -> StageStatic:
        """From a `FittedModel`. `rest_rotations` (J, 3, 3): the segments' rest body frames
        (default `scenes.skeleton.segment_rest_rotations(model.skeleton)`, what the MuJoCo body
        uses); `n_around`: points per muscle ring in the stage."""
        from scenes.skeleton import segment_rest_rotations

        if not (isinstance(n_around, int) and n_around >= 3):
            raise ValueError(f"n_around: expected an integer >= 3, got {n_around!r}")
        rot = (
            segment_rest_rotations(model.skeleton)
            if rest_rotations is None
            else np.asarray(rest_rotations, dtype=np.float64)
        )
        heads = np.asarray(model.joint_heads, dtype=np.float64)
        if rot.shape != (len(heads), 3, 3):
            raise ValueError(
                f"rest_rotations: expected shape ({len(heads)}, 3, 3), got {rot.shape}"
            )
        v_off = np.asarray(model.bone_vertex_offsets, dtype=np.int64)
        f_off = np.asarray(model.bone_face_offsets, dtype=np.int64)
        seg = np.asarray(model.bone_segments, dtype=np.int32)
        counts = np.diff(v_off)
        vseg = np.repeat(seg, counts)
        world = np.asarray(model.bone_vertices, dtype=np.float64)
        local = np.einsum("nba,nb->na", rot[vseg], world - heads[vseg]).astype(np.float32)
        faces = np.asarray(model.bone_faces, dtype=np.int64)
        faces = (faces - np.repeat(v_off[:-1], np.diff(f_off))[:, None]).astype(np.int32)
        s = int(model.slice_centres.shape[1])
        ends = np.asarray(model.site_offsets, dtype=np.int64)
        sites = np.asarray(model.sites, dtype=np.float64)
        origins, insertions = sites[ends[:-1]], sites[ends[1:] - 1]
        layout = muscle_ring_layout(model)
        return cls(
            name=model.name,
            skin_rest_points=np.asarray(model.skin_vertices, dtype=np.float32),
            skin_faces=np.asarray(model.skin_faces, dtype=np.int32),
            joint_names=tuple(model.joint_names),
            joint_parents=np.asarray(model.joint_parents, dtype=np.int32),
            rest_xforms=rest_frames(heads, rot),
            bone_names=tuple(model.bone_names),
            bone_segments=seg,
            bone_vertex_offsets=v_off,
            bone_face_offsets=f_off,
            bone_local_points=local,
            bone_faces=faces,
            muscle_names=tuple(model.muscle_names),
            muscle_groups=tuple(model.muscle_groups),
            n_slices=s,
            n_around=n_around,
            muscle_faces=muscle_faces(s, n_around),
            muscle_rest_points=muscle_points_from_slices(
                model.slice_centres, model.slice_axes, origins, insertions, n_around, layout
            ),
            site_offsets=ends,
            skin_surface=getattr(model, "surface", None),
            muscle_ring_layout=layout,
        )

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_muscles(self) -> int:
        return len(self.muscle_names)

    @property
    def points_per_muscle(self) -> int:
        """R n + 2 (`points_per_muscle`)."""
        return points_per_muscle(self.n_slices, self.n_around)

    @property
    def muscle_point_count(self) -> int:
        """Pm = M (R n + 2), rows of a frame's `muscle_points`."""
        return self.n_muscles * self.points_per_muscle

    def muscle_ends(self, sites: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Origins and insertions (M, 3) of all muscles: the first and last of their action-line
        sites in `sites` (P, 3), e.g. a frame's moved sites (`sim.deformer.DeformState.sites`)."""
        sites = np.asarray(sites)
        if sites.shape != (int(self.site_offsets[-1]), 3):
            raise ValueError(
                f"sites: expected shape ({int(self.site_offsets[-1])}, 3), got {sites.shape}"
            )
        return sites[self.site_offsets[:-1]], sites[self.site_offsets[1:] - 1]

    def segment_xforms_from_motion(
        self, rotations: np.ndarray, translations: np.ndarray
    ) -> np.ndarray:
        """(J, 4, 4) segment body-to-world transforms (what `write_frame` takes) from the rigid
        motions of the segments from their rest pose, p_world = R_j p_rest + t_j (rotations
        (J, 3, 3), translations (J, 3): `sim.deformer.DeformState.segment_rotations` /
        `segment_translations`): motion_j @ rest_xforms[j]."""
        j = self.n_joints
        r = np.asarray(rotations, dtype=np.float64)
        t = np.asarray(translations, dtype=np.float64)
        if r.shape != (j, 3, 3) or t.shape != (j, 3):
            raise ValueError(
                f"rotations / translations: expected shapes ({j}, 3, 3) / ({j}, 3), "
                f"got {r.shape} / {t.shape}"
            )
        return rest_frames(t, r) @ self.rest_xforms

    def bone_mesh(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Segment-local points (n, 3) float32 and local faces (k, 3) of bone `b`."""
        v0, v1 = self.bone_vertex_offsets[b], self.bone_vertex_offsets[b + 1]
        f0, f1 = self.bone_face_offsets[b], self.bone_face_offsets[b + 1]
        return self.bone_local_points[v0:v1], self.bone_faces[f0:f1]

    def muscle_points(
        self,
        slice_centres: np.ndarray,
        slice_axes: np.ndarray,
        origins: np.ndarray | None = None,
        insertions: np.ndarray | None = None,
    ) -> np.ndarray:
        """(Pm, 3) float32 muscle mesh points of one frame from its slices (see
        `muscle_points_from_slices`; shapes (M, S, 3), (M, S, 2, 3), (M, 3), (M, 3))."""
        m, s = self.n_muscles, self.n_slices
        for name, arr, shape in (
            ("slice_centres", slice_centres, (m, s, 3)),
            ("slice_axes", slice_axes, (m, s, 2, 3)),
            ("origins", origins, (m, 3)),
            ("insertions", insertions, (m, 3)),
        ):
            if arr is not None and np.shape(arr) != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {np.shape(arr)}")
        return muscle_points_from_slices(
            slice_centres, slice_axes, origins, insertions, self.n_around, self.muscle_ring_layout
        )
