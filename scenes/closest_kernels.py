"""Closest points on a triangle mesh with Warp's BVH query (CPU by default)."""

from __future__ import annotations

import numpy as np
import warp as wp


@wp.kernel
def closest_point_kernel(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    face: wp.array(dtype=wp.int32),
    bary: wp.array(dtype=wp.vec3),
    closest: wp.array(dtype=wp.vec3),
):
    """Per point: the closest face (-1 if none within max_dist), its barycentric weights and
    the closest surface point."""
    tid = wp.tid()
    q = wp.mesh_query_point_no_sign(mesh, points[tid], max_dist)
    if q.result:
        face[tid] = q.face
        bary[tid] = wp.vec3(q.u, q.v, 1.0 - q.u - q.v)
        closest[tid] = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
    else:
        face[tid] = -1
        bary[tid] = wp.vec3(0.0, 0.0, 0.0)
        closest[tid] = points[tid]


class ClosestPoints:
    """A triangle mesh prepared once for closest-point queries (coordinates centred on the
    mesh's bounding box before the float32 conversion Warp needs).

    Args:
        vertices: (V, 3) float64 positions, any unit.
        faces: (F, 3) integer triangles.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, device: str = "cpu") -> None:
        vertices = np.asarray(vertices, dtype=np.float64)
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        self.centre = 0.5 * (lo + hi)
        self.extent = float(np.linalg.norm(hi - lo))
        self.faces = np.asarray(faces, dtype=np.int32)
        self.device = device
        self.mesh = wp.Mesh(
            points=wp.array(
                (vertices - self.centre).astype(np.float32), dtype=wp.vec3, device=device
            ),
            indices=wp.array(self.faces.reshape(-1), dtype=wp.int32, device=device),
        )

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest surface points of `points` (P, 3).

        Returns face (P,) int32 (-1: none found), bary (P, 3) float64 weights of the face's
        three vertices, and closest (P, 3) float64 positions, same unit as the mesh.
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(points)
        face = wp.empty(n, dtype=wp.int32, device=self.device)
        bary = wp.empty(n, dtype=wp.vec3, device=self.device)
        closest = wp.empty(n, dtype=wp.vec3, device=self.device)
        far = float(np.abs(points - self.centre).max()) if n else 0.0
        pts = wp.array((points - self.centre).astype(np.float32), dtype=wp.vec3, device=self.device)
        wp.launch(
            closest_point_kernel,
            dim=n,
            inputs=[self.mesh.id, pts, 2.0 * (self.extent + far) + 1.0],
            outputs=[face, bary, closest],
            device=self.device,
        )
        out = closest.numpy().astype(np.float64) + self.centre
        return face.numpy(), bary.numpy().astype(np.float64), out
