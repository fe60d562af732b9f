"""The Warp meshes and queries of the fit-quality criteria (`fitting.criteria`): the skin, and
per key a set of parts (bones or muscles) with one winding-number mesh each."""

from __future__ import annotations

import numpy as np
import warp as wp

from fitting.criteria_kernels import (
    SKIN_RAYS,
    closest_distance_kernel,
    first_hit_inside_kernel,
    union_signed_distance_kernel,
)
from fitting.warp_scene import ShiftedScene
from scenes.inside import WINDING_ACCURACY, WINDING_THRESHOLD


class CriteriaScene(ShiftedScene):
    """The skin, the bones and the muscles as Warp meshes, all shifted by -`origin`
    (`ShiftedScene`); `add_parts` makes one winding-number mesh per part (bone or muscle)."""

    def __init__(self, skin_v: np.ndarray, skin_f: np.ndarray, device: str):
        super().__init__(skin_v, skin_f, device)
        self.skin_ids = wp.array([self.skin.id], dtype=wp.uint64, device=device)
        self.rays = wp.array(SKIN_RAYS.astype(np.float32), dtype=wp.vec3, device=device)
        self.max_dist = 4.0 * self.extent + 1.0
        self.parts: dict[str, tuple] = {}
        self.keep: list = []

    def _far(self, points: np.ndarray) -> float:
        return self.max_dist + 2.0 * float(np.abs(points - self.origin).max())

    def add_parts(self, key: str, vertices, faces, offsets, face_part, capsules=None) -> None:
        """Part b = vertices[offsets[b]:offsets[b+1]] with the faces (global indices) whose
        face_part is b, stored under `key` as (meshes, ids, box_lo, box_hi, capsules) for
        `union_distance`; capsules = (start (B+1,), a (C, 3), b (C, 3), r (C,)) as in
        `union_signed_distance_kernel` (default none)."""
        order = np.argsort(face_part, kind="stable")
        starts = np.searchsorted(face_part[order], np.arange(len(offsets)))
        meshes, lo, hi = [], [], []
        for b in range(len(offsets) - 1):
            verts = vertices[offsets[b] : offsets[b + 1]]
            tris = faces[order[starts[b] : starts[b + 1]]] - offsets[b]
            meshes.append(
                wp.Mesh(
                    points=self.vec3(verts),
                    indices=self.ints(tris.ravel()),
                    support_winding_number=True,
                )
            )
            lo.append(verts.min(axis=0))
            hi.append(verts.max(axis=0))
        ids = wp.array([m.id for m in meshes], dtype=wp.uint64, device=self.device)
        if capsules is None:
            capsules = (np.zeros(len(offsets), np.int32), np.zeros((0, 3)), np.zeros((0, 3)), [])
        start, cap_a, cap_b, cap_r = capsules
        caps = (self.ints(start), self.vec3(cap_a), self.vec3(cap_b), self.floats(cap_r))
        self.parts[key] = (meshes, ids, self.vec3(np.array(lo)), self.vec3(np.array(hi)), caps)

    def union_mesh(self, vertices: np.ndarray, faces: np.ndarray):
        """One wp.Mesh of all `vertices` / `faces` (no winding numbers), and its id array."""
        mesh = wp.Mesh(points=self.vec3(vertices), indices=self.ints(faces.ravel()))
        self.keep.append(mesh)
        return wp.array([mesh.id], dtype=wp.uint64, device=self.device)

    def inside_skin(self, points: np.ndarray) -> np.ndarray:
        """(P,) bool: points (P, 3) inside the skin (three-ray first-hit vote)."""
        out = wp.zeros(len(points), dtype=wp.int32, device=self.device)
        if len(points):
            wp.launch(
                first_hit_inside_kernel,
                dim=len(points),
                inputs=[self.skin.id, self.vec3(points), self.rays, self._far(points)],
                outputs=[out],
                device=self.device,
            )
        return out.numpy().astype(bool)

    def distance(self, points: np.ndarray, mesh_ids, point_mesh: np.ndarray | None = None):
        """(P,) unsigned distance of points (P, 3) to mesh mesh_ids[point_mesh[i]] (default 0)."""
        if len(points) == 0:
            return np.zeros(0)
        which = np.zeros(len(points), np.int32) if point_mesh is None else point_mesh
        out = wp.empty(len(points), dtype=float, device=self.device)
        wp.launch(
            closest_distance_kernel,
            dim=len(points),
            inputs=[mesh_ids, self.vec3(points), self.ints(which), self._far(points)],
            outputs=[out],
            device=self.device,
        )
        return out.numpy().astype(np.float64)

    def union_distance(
        self, key: str, points: np.ndarray, max_dist: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """`union_signed_distance_kernel` over the parts `key`: (P,) signed distance and (P,)
        part. Without max_dist only the inside depths are computed (outside: 0 and -1)."""
        _, ids, lo, hi, caps = self.parts[key]
        dist = wp.zeros(len(points), dtype=float, device=self.device)
        part = wp.zeros(len(points), dtype=wp.int32, device=self.device)
        if len(points):
            limit = np.zeros(len(points)) if max_dist is None else max_dist
            wp.launch(
                union_signed_distance_kernel,
                dim=len(points),
                inputs=[
                    self.vec3(points),
                    self.floats(limit),
                    ids,
                    lo,
                    hi,
                    *caps,
                    WINDING_ACCURACY,
                    WINDING_THRESHOLD,
                    int(max_dist is not None),
                ],
                outputs=[dist, part],
                device=self.device,
            )
        return dist.numpy().astype(np.float64), part.numpy()
