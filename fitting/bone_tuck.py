"""Tuck the fitted bones under the skin: the local last step of the bone fit.

The map corrections of `fitting.bone_fit` move and shrink whole bones; they leave local parts
of some bones outside the skin or just under it (john: the chin 16 mm out, the forehead 11 mm,
the sacrum and the spinous processes 5-8 mm, the greater trochanters 7 mm), and those show
through an opaque skin in every pose. `tuck_bones` moves each bone vertex that lies less than
`margin` deep inward to that depth, along the direction of its closest skin point, and its
neighbours with it: the push falls off by `slope` metres per metre along the bone's edges, so the
bone's surface bends smoothly under the skin instead of being flattened into a shelf. A few
rounds, each measured again, settle the vertices whose closest skin point changes as they move.
"""

from __future__ import annotations

import numpy as np

#: Least depth (m) of every bone vertex under the rest skin.
TUCK_MARGIN_M = 0.002
#: How fast the push falls off along a bone's surface (m of push per m of edge).
TUCK_SLOPE = 0.5
#: Rounds of measure-and-push.
TUCK_ROUNDS = 4
#: A round that would push no vertex more than this (m) ends the tuck.
TUCK_TOLERANCE_M = 1e-5


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) int64 of triangles `faces` (T, 3), smaller index first."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def spread_push(need: np.ndarray, edges: np.ndarray, lengths: np.ndarray, slope: float):
    """The least push p (N,) >= need (N,, m) with p_i >= p_j - slope * |e_ij| along every edge
    (E, 2) of rest length lengths (E,, m): the needs spread over the mesh and fall off
    linearly with the distance along its edges (a max-plus dilation, iterated to its fixed
    point)."""
    push = np.asarray(need, dtype=np.float64).copy()
    a, b = edges[:, 0], edges[:, 1]
    drop = slope * lengths
    while True:
        grown = push.copy()
        np.maximum.at(grown, a, push[b] - drop)
        np.maximum.at(grown, b, push[a] - drop)
        if np.array_equal(grown, push):
            return push
        push = grown


def tuck_bones(
    bone_vertices: np.ndarray,
    bone_faces: np.ndarray,
    bone_offsets: np.ndarray,
    bone_names: list[str],
    skin_vertices: np.ndarray,
    skin_faces: np.ndarray,
    margin: float = TUCK_MARGIN_M,
    device: str = "cpu",
) -> tuple[np.ndarray, dict]:
    """Bone vertices (N, 3, m) moved to at least `margin` (m) under the skin, and a JSON-ready
    report.

    bone_faces (K, 3) index bone_vertices (no face joins two bones, so each bone bends on its
    own); bone_offsets (B + 1,) split the vertices into the bones named bone_names (B,).
    The report: vertices less than `margin` deep before and after, the deepest point outside
    before and after (m), and per bone that was moved its largest push (m) and the vertices
    moved.
    """
    from fitting.bone_fit import DistanceBounds, SkinQuery

    skin = SkinQuery(skin_vertices, skin_faces, device)
    points = np.asarray(bone_vertices, dtype=np.float64).copy()
    edges = mesh_edges(bone_faces)
    lengths = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    # Exact queries only where the bounds of `fitting.bone_fit.DistanceBounds` (one query per voxel,
    # signed distance 1-Lipschitz) leave a vertex possibly shallower than the margin, and where
    # a push is to move a vertex (for its direction): the rest are certainly deep.
    known = DistanceBounds(skin, points)
    depth = np.full(len(points), -np.inf)
    outward = np.zeros_like(points)
    _, upper = known.bounds(points)
    rows = np.flatnonzero(upper > -margin - TUCK_TOLERANCE_M)
    total = np.zeros(len(points))
    before = None
    for round_ in range(TUCK_ROUNDS + 1):
        if len(rows):
            _, outward[rows], d = known.query_exact(points, rows)
            depth[rows] = np.nan_to_num(d, nan=-np.inf)
        if before is None:
            before = depth.copy()
        need = np.maximum(depth + margin, 0.0)
        if round_ == TUCK_ROUNDS or need.max(initial=0.0) <= TUCK_TOLERANCE_M:
            break
        push = spread_push(need, edges, lengths, TUCK_SLOPE)
        moving = np.flatnonzero(push > 0.0)
        unknown = moving[np.isinf(depth[moving])]
        if len(unknown):
            _, outward[unknown], d = known.query_exact(points, unknown)
            depth[unknown] = np.nan_to_num(d, nan=-np.inf)
        points[moving] -= push[moving, None] * outward[moving]
        total += push
        rows = moving
    bone_of = np.repeat(np.arange(len(bone_names)), np.diff(np.asarray(bone_offsets)))
    moved = total > TUCK_TOLERANCE_M
    largest = np.zeros(len(bone_names))
    np.maximum.at(largest, bone_of, total)
    counts = np.bincount(bone_of[moved], minlength=len(bone_names))
    report = {
        "margin_m": float(margin),
        "shallow_before": int((before > -margin + TUCK_TOLERANCE_M).sum()),
        "shallow_after": int((depth > -margin + TUCK_TOLERANCE_M).sum()),
        "max_outside_before_m": float(max(before.max(initial=0.0), 0.0)),
        "max_outside_after_m": float(max(depth.max(initial=0.0), 0.0)),
        "bones": {
            bone_names[b]: {"max_push_m": float(largest[b]), "vertices_moved": int(counts[b])}
            for b in np.flatnonzero(counts)
        },
    }
    return points, report
