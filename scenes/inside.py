"""Point-in-mesh and signed distance with Warp's winding-number mesh query (CPU by default).

`points_inside` and `signed_distance` take any triangle mesh as arrays and build a `wp.Mesh`
with winding-number support each call (~30 ms for 80k triangles). The sign comes from the
generalised winding number (threshold 0.5), which is robust for closed, consistently wound
meshes and degrades gracefully for small holes; distances are to the closest surface point.
"""

from __future__ import annotations

import numpy as np
import warp as wp

#: Fast winding number accuracy (Warp's dipole approximation parameter; its default).
WINDING_ACCURACY = 2.0
#: Winding number above which a point counts as inside.
WINDING_THRESHOLD = 0.5


@wp.kernel
def signed_distance_kernel(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    accuracy: float,
    threshold: float,
    distance: wp.array(dtype=float),
):
    """distance[i] = signed distance of points[i] to the mesh, negative inside; NaN if no face."""
    tid = wp.tid()
    p = points[tid]
    q = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist, accuracy, threshold)
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        distance[tid] = q.sign * wp.length(p - c)
    else:
        distance[tid] = wp.nan


def _check_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ValueError(f"vertices must have shape (V, 3) with V > 0, got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"faces must have shape (F, 3) with F > 0, got {faces.shape}")
    if (
        not np.issubdtype(faces.dtype, np.integer)
        or faces.min() < 0
        or faces.max() >= len(vertices)
    ):
        raise ValueError(f"faces must be integer indices in [0, {len(vertices)})")
    return vertices, faces.astype(np.int32)


def signed_distance(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, device: str = "cpu"
) -> np.ndarray:
    """Signed distance (P,) float64 from `points` (P, 3) to a triangle mesh, negative inside.

    Args:
        vertices: (V, 3) mesh vertex positions, any unit (the result is in the same unit).
        faces: (F, 3) integer triangle indices, consistently wound (either orientation:
            the winding number's sign follows the orientation; outward is assumed).
        points: (P, 3) query points.
        device: Warp device, default "cpu".

    Coordinates are shifted to the mesh's bounding-box centre before the float32 conversion
    Warp needs, so precision does not depend on where the mesh sits.
    """
    vertices, faces = _check_mesh(vertices, faces)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0, dtype=np.float64)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = 0.5 * (lo + hi)
    extent = float(np.linalg.norm(hi - lo))
    far = float(np.abs(points - centre).max()) if len(points) else 0.0
    mesh = wp.Mesh(
        points=wp.array((vertices - centre).astype(np.float32), dtype=wp.vec3, device=device),
        indices=wp.array(faces.reshape(-1), dtype=wp.int32, device=device),
        support_winding_number=True,
    )
    pts = wp.array((points - centre).astype(np.float32), dtype=wp.vec3, device=device)
    out = wp.empty(len(points), dtype=float, device=device)
    wp.launch(
        signed_distance_kernel,
        dim=len(points),
        inputs=[mesh.id, pts, 2.0 * (extent + far) + 1.0, WINDING_ACCURACY, WINDING_THRESHOLD],
        outputs=[out],
        device=device,
    )
    return out.numpy().astype(np.float64)


def points_inside(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, device: str = "cpu"
) -> np.ndarray:
    """(P,) bool: whether each of `points` (P, 3) lies inside the mesh (winding number > 0.5).

    Same arguments as `signed_distance`; a point exactly on the surface may go either way.
    """
    return signed_distance(vertices, faces, points, device=device) < 0.0
