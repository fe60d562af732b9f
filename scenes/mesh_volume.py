"""Enclosed volumes of triangle meshes by the divergence theorem.

V = (1/6) sum over triangles (a, b, c) of a . (b x c): positive for outward winding, exact for a
closed mesh, the integral of the winding number for a self-intersecting one. For an open mesh
(some bone meshes have small holes) the sum depends on the origin, so `part_volumes` takes each
part about its own vertex centroid: an estimate that does not depend on where the part sits.
Units: the vertices' unit cubed.
"""

from __future__ import annotations

import numpy as np


def mesh_volumes(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed volume of one mesh or of many frames of it: points (..., V, 3), faces (T, 3)
    integer indices -> (...) volumes, in the points' dtype (a 0-d array for one mesh)."""
    p = np.asarray(points)
    f = np.asarray(faces)
    a, b, c = (p[..., f[:, k], :] for k in range(3))
    return np.einsum("...tk,...tk->...", a, np.cross(b, c)) / 6.0


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of one closed mesh: vertices (V, 3), faces (T, 3)."""
    return float(mesh_volumes(vertices, faces))


def part_volumes(vertices: np.ndarray, faces: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(B,) volume of each part about the part's vertex centroid (module docstring).

    vertices (V, 3), faces (T, 3) global indices; `offsets` (B+1,) are the parts' vertex
    ranges (part b owns vertices offsets[b]:offsets[b+1]); a face belongs to the part of its
    first vertex."""
    offsets = np.asarray(offsets, dtype=np.int64)
    counts = np.diff(offsets)
    part_of_vertex = np.repeat(np.arange(len(counts)), counts)
    sums = np.add.reduceat(vertices, offsets[:-1], axis=0) if len(vertices) else vertices
    centroid = sums / np.maximum(counts, 1)[:, None]
    local = vertices - centroid[part_of_vertex]
    a, b, c = (local[faces[:, k]] for k in range(3))
    tet = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return np.bincount(part_of_vertex[faces[:, 0]], weights=tet, minlength=len(counts))
