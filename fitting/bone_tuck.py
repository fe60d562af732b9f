"""Tuck the fitted bones under the skin: the local last step of the bone fit.

The map corrections of `fitting.bone_fit` move and shrink whole bones; they leave local parts
of some bones outside the skin or just under it (john: the chin 16 mm out, the forehead 11 mm,
the sacrum and the spinous processes 5-8 mm, the greater trochanters 7 mm), and those show
through an opaque skin in every pose. `tuck_bones` moves each bone vertex that lies less than
`margin` deep inward to that depth, along the direction of its closest skin point, and its
neighbours with it: the push falls off by `slope` metres per metre along the bone's edges, so the
bone's surface bends smoothly under the skin instead of being flattened into a shelf. A few
rounds, each measured again, settle the vertices whose closest skin point changes as they move.
Coarse bones are tested between their vertices too (`fitting.surface_samples`): a point on a
face that lies less than `margin` deep asks the face's corners for the push it needs (the
sacrum's 1-3 cm faces stood 2.6 mm out of max's skin with every vertex inside).
"""

from __future__ import annotations

import numpy as np

#: Least depth (m) of every bone vertex under the rest skin.
TUCK_MARGIN_M = 0.002
#: How fast the push falls off along a bone's surface (m of push per m of edge).
TUCK_SLOPE = 0.5
#: Rounds of measure-and-push.
TUCK_ROUNDS = 8
#: A round that would push no vertex more than this (m) ends the tuck.
TUCK_TOLERANCE_M = 1e-5
#: A face point's push reaches a corner whose own way out (when measured) makes at most this
#: cosine with the point's.
TUCK_AGREEMENT = 0.5
#: Faces longer than this (m) are tested at points this far apart as well as at their corners.
TUCK_FACE_SPACING = 0.003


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
    The report: vertices less than `margin` deep before and after, the deepest vertex outside
    before and after (m), the same for the points on the faces (`face_points_...`, with the
    bones whose face points are still shallow after), and per bone that was moved its largest
    push (m) and the vertices moved.
    """
    from fitting.bone_fit import DistanceBounds, SkinQuery

    skin = SkinQuery(skin_vertices, skin_faces, device)
    points = np.asarray(bone_vertices, dtype=np.float64).copy()
    faces = np.asarray(bone_faces, dtype=np.int64)
    edges = mesh_edges(faces)
    lengths = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    # Exact queries only where the bounds of `fitting.bone_fit.DistanceBounds` (one query per voxel,
    # signed distance 1-Lipschitz) leave a vertex possibly shallower than the margin, and where
    # a push is to move a vertex (for its direction): the rest are certainly deep.
    known = DistanceBounds(skin, points)
    depth = np.full(len(points), -np.inf)
    outward = np.zeros_like(points)
    _, upper = known.bounds(points)
    rows = np.flatnonzero(upper > -margin - TUCK_TOLERANCE_M)
    on_faces = _FacePoints(skin, points, faces, upper, margin)
    total = np.zeros(len(points))
    before = before_faces = None
    for round_ in range(TUCK_ROUNDS + 1):
        if len(rows):
            _, outward[rows], d = known.query_exact(points, rows)
            depth[rows] = np.nan_to_num(d, nan=-np.inf)
        face_depth, face_out = on_faces.measure(points, margin)
        if before is None:
            before, before_faces = depth.copy(), face_depth
        need = np.maximum(depth + margin, 0.0)
        # A point on a face asks its corners for its push, along its own way out (a corner's
        # own closest skin can lie elsewhere: across the sacrum's cleft, around a bone's edge).
        driven, driven_need, driven_out = on_faces.corner_needs(face_depth + margin, face_out)
        # Not where the corner's own way out points elsewhere: the bone then fills a part of
        # the body too thin for both of its sides (the eyelids over the skull's faces across
        # an eye socket, the lips, a toe), and pushing it off one side pushes it through the
        # other.
        known_corner = np.isfinite(depth[driven])
        agree = np.einsum("ij,ij->i", outward[driven], driven_out) >= TUCK_AGREEMENT
        take = (driven_need > need[driven]) & (agree | ~known_corner)
        need[driven[take]] = driven_need[take]
        if round_ == TUCK_ROUNDS or need.max(initial=0.0) <= TUCK_TOLERANCE_M:
            break
        push = spread_push(need, edges, lengths, TUCK_SLOPE)
        moving = np.flatnonzero(push > 0.0)
        unknown = moving[np.isinf(depth[moving])]
        if len(unknown):
            _, outward[unknown], d = known.query_exact(points, unknown)
            depth[unknown] = np.nan_to_num(d, nan=-np.inf)
        way_out = outward.copy()
        way_out[driven[take]] = driven_out[take]
        points[moving] -= push[moving, None] * way_out[moving]
        total += push
        rows = moving
    bone_of = np.repeat(np.arange(len(bone_names)), np.diff(np.asarray(bone_offsets)))
    moved = total > TUCK_TOLERANCE_M
    largest = np.zeros(len(bone_names))
    np.maximum.at(largest, bone_of, total)
    counts = np.bincount(bone_of[moved], minlength=len(bone_names))
    face_depth, _ = on_faces.measure(points, margin)
    report = {
        "margin_m": float(margin),
        "shallow_before": int((before > -margin + TUCK_TOLERANCE_M).sum()),
        "shallow_after": int((depth > -margin + TUCK_TOLERANCE_M).sum()),
        "max_outside_before_m": float(max(before.max(initial=0.0), 0.0)),
        "face_points_max_outside_before_m": float(max(before_faces.max(initial=0.0), 0.0)),
        "max_outside_after_m": float(max(depth.max(initial=0.0), 0.0)),
        "face_points_tested": len(face_depth),
        "face_points_shallow_after": int((face_depth > -margin + TUCK_TOLERANCE_M).sum()),
        "face_points_max_outside_after_m": float(max(face_depth.max(initial=0.0), 0.0)),
        "face_points_shallow_bones": on_faces.shallow_bones(
            face_depth, margin, np.asarray(bone_offsets), bone_names
        ),
        "bones": {
            bone_names[b]: {"max_push_m": float(largest[b]), "vertices_moved": int(counts[b])}
            for b in np.flatnonzero(counts)
        },
    }
    return points, report


class _FacePoints:
    """The points (`triangle_samples`) of the faces longer than `TUCK_FACE_SPACING` that may come
    within `margin` of the skin (a corner's upper bound on the signed distance, `upper` (N,),
    plus the face's longest edge: the signed distance is 1-Lipschitz), with distance bounds of
    their own so that each round queries only those that may be shallow."""

    def __init__(self, skin, points: np.ndarray, faces: np.ndarray, upper, margin: float):
        from fitting.bone_fit import DistanceBounds
        from fitting.surface_samples import points_on_faces, triangle_samples

        corners = points[faces]
        longest = np.linalg.norm(corners - np.roll(corners, -1, axis=1), axis=2).max(axis=1)
        reach = upper[faces].max(axis=1) + longest
        self.faces = faces[(longest > TUCK_FACE_SPACING) & (reach > -margin - TUCK_TOLERANCE_M)]
        self.face, self.weights = triangle_samples(points, self.faces, TUCK_FACE_SPACING)
        self._at = points_on_faces
        self.known = DistanceBounds(skin, self.points(points)) if len(self.face) else None

    def points(self, bone_points: np.ndarray) -> np.ndarray:
        """(S, 3) the face points on the bones as they are now."""
        return self._at(bone_points, self.faces, self.face, self.weights)

    def measure(self, bone_points: np.ndarray, margin: float):
        """Signed distances (S,) (m, positive outside; -inf: certainly deeper than `margin`)
        and ways out (S, 3) of the face points."""
        depth = np.full(len(self.face), -np.inf)
        out = np.zeros((len(self.face), 3))
        if self.known is None:
            return depth, out
        p = self.points(bone_points)
        _, upper = self.known.bounds(p)
        rows = np.flatnonzero(upper > -margin - TUCK_TOLERANCE_M)
        if len(rows):
            _, out[rows], d = self.known.query_exact(p, rows)
            depth[rows] = np.nan_to_num(d, nan=-np.inf)
        return depth, out

    def shallow_bones(self, depth: np.ndarray, margin: float, offsets: np.ndarray, names):
        """{bone name: its face points less than `margin` deep} for the bones that have any."""
        shallow = depth > -margin + TUCK_TOLERANCE_M
        bone = np.searchsorted(offsets, self.faces[self.face[shallow], 0], side="right") - 1
        counts = np.bincount(bone, minlength=len(names))
        return {names[b]: int(counts[b]) for b in np.flatnonzero(counts)}

    def corner_needs(self, need: np.ndarray, out: np.ndarray):
        """For every corner of a face with a point that needs a push (need (S,) m, > 0): the
        corner (C,), the largest need among its faces' points (C,) and that point's way out
        (C, 3); a corner with weight 0 at a point (the point lies on the opposite edge) is not
        asked."""
        corners, needs, rows = [], [], []
        for c in range(3):
            ask = (self.weights[:, c] > 0.0) & (need > 0.0)
            corners.append(self.faces[self.face[ask], c])
            needs.append(need[ask])
            rows.append(np.flatnonzero(ask))
        corners, needs, rows = map(np.concatenate, (corners, needs, rows))
        order = np.lexsort((-needs, corners))
        corners, needs, rows = corners[order], needs[order], rows[order]
        first = np.flatnonzero(np.r_[True, corners[1:] != corners[:-1]]) if len(corners) else []
        return corners[first], needs[first], out[rows[first]]
