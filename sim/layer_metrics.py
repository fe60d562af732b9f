"""Layer metrics: what an animator sees with the skin opaque.

Strain, volume and flips can look fine while muscles stand out of the skin, a kneecap shows
through, the thighs pass into each other or the skin breaks into a crease. These metrics
measure each of those, per frame, with the worst frame and the worst place:

- **Outside depth** of a point (`outside_depths`): 0 inside the skin, else its distance to
  the skin surface (m). Inside means: the first surface hit along most of three fixed rays is
  seen from the back (`fitting.criteria_kernels.first_hit_inside_kernel`), or, for a point that vote
  calls outside, the skin's generalised winding number there exceeds 0.5 (so a point where
  the skin overlaps itself, covered twice, is inside).
- **Muscles outside** (`muscle_containment`): share of muscle surface points deeper outside
  than `MUSCLE_OUTSIDE_THRESHOLD` (2 mm), and the deepest (m), per frame and per muscle group.
  The points are the muscle meshes' vertices and the midpoints of their edges: a muscle's
  straight band between two pressed rings can leave the skin where the skin curves in between
  them (with five rings the middle of a band came 11 mm out while every vertex was inside).
- **Bones outside beyond rest** (`bone_containment`): per bone, the largest amount by which
  one of its surface points is further outside the skin in the frame than that same point was
  at rest (m, 0 when none is), so the parts of the generic model that already stick out at
  rest (a jaw, a fingertip) are not counted, and do not hide what the motion pushes out
  elsewhere on the same bone (a kneecap, a hip's trochanter). The surface points are the
  vertices and, on faces longer than `BONE_TEST_SPACING`, a grid on the face: the coarse
  sacrum's vertices all stayed inside while the middle of a face showed in the gluteal cleft.
- **Self-intersection** (`self_intersections`): the number of pairs of skin triangles that
  share no vertex and intersect (one's edge crosses the other).
- **Sharp folds** (`sharp_folds`): the total rest length of interior skin edges whose
  dihedral angle (between the normals of its two triangles) changed by more than
  `FOLD_ANGLE_DEG` from rest, as a share of all interior edge length. A smooth bend turns
  many edges a little each and scores 0; a seam, a shelf or a pinch turns a few edges a lot.

Inputs are plain arrays (metres, outward faces); the Warp work runs on `device`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fitting.surface_samples import one_per_cell

#: Muscle surface points deeper outside the skin than this (m) count as outside.
MUSCLE_OUTSIDE_THRESHOLD = 0.002
#: Bone surface points further than this (m) inside the rest skin are not tested (they cannot
#: reach the surface without the skin collapsing by as much). 5 cm, not 1.5: the head of the arm
#: bone, 2-4 cm inside the armpit at rest, comes 15 mm out of it at 170 degrees of abduction.
BONE_TEST_DEPTH = 0.05
#: The bones' surface is tested at one point per cell of this size (m) of each bone: vertices,
#: and on faces longer than this the points of `fitting.surface_samples.triangle_samples` (the
#: sacrum's faces are 1-3 cm across; between its vertices it came 2 mm out of max's skin).
BONE_TEST_SPACING = 0.003
#: An interior edge whose dihedral angle changes by more than this from rest is a sharp fold.
FOLD_ANGLE_DEG = 45.0


class SkinQuery:
    """One frame's skin as Warp meshes, for inside tests and distances of many points.

    Args:
        points: (V, 3) skin, metres.  faces: (T, 3) outward triangles.
    """

    def __init__(self, points: np.ndarray, faces: np.ndarray, device: str = "cpu"):
        import warp as wp

        from fitting.criteria_kernels import SKIN_RAYS as _SKIN_RAYS

        pts = np.asarray(points, dtype=np.float64)
        self.device = device
        self.origin = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)
        self.points = wp.array((pts - self.origin).astype(np.float32), wp.vec3, device=device)
        self.indices = wp.array(self.faces.ravel(), dtype=wp.int32, device=device)
        self.mesh = wp.Mesh(points=self.points, indices=self.indices, support_winding_number=True)
        self.rays = wp.array(_SKIN_RAYS.astype(np.float32), dtype=wp.vec3, device=device)
        self.far = float(np.ptp(pts, axis=0).max()) * 4.0 + 1.0

    def update(self, points: np.ndarray) -> None:
        """Move the skin to points (V, 3) (same faces) and refit the BVH."""
        local = np.asarray(points, dtype=np.float64) - self.origin
        self.points.assign(local.astype(np.float32))
        self.mesh.refit()

    def _local(self, points: np.ndarray):
        import warp as wp

        local = np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.origin
        return wp.array(local.astype(np.float32), dtype=wp.vec3, device=self.device)

    def outside_depths(self, points: np.ndarray) -> np.ndarray:
        """(P,) float64: 0 for points (P, 3) inside the skin, else their distance to it (m)."""
        import warp as wp

        from fitting.criteria_kernels import closest_distance_kernel, first_hit_inside_kernel
        from sim.deform_kernels import winding_above

        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        depth = np.zeros(len(pts))
        if len(pts) == 0:
            return depth
        far = self.far + 2.0 * float(np.abs(pts - self.origin).max())
        inside = wp.zeros(len(pts), dtype=wp.int32, device=self.device)
        wp.launch(
            first_hit_inside_kernel,
            dim=len(pts),
            inputs=[self.mesh.id, self._local(pts), self.rays, far],
            outputs=[inside],
            device=self.device,
        )
        out = np.flatnonzero(inside.numpy() == 0)
        if len(out) == 0:
            return depth
        covered = wp.zeros(len(out), dtype=wp.int32, device=self.device)
        wp.launch(
            winding_above,
            dim=len(out),
            inputs=[self.mesh.id, self._local(pts[out]), far, 2.0, 0.5],
            outputs=[covered],
            device=self.device,
        )
        out = out[covered.numpy() == 0]
        if len(out) == 0:
            return depth
        dist = wp.empty(len(out), dtype=float, device=self.device)
        ids = wp.array([self.mesh.id], dtype=wp.uint64, device=self.device)
        which = wp.zeros(len(out), dtype=wp.int32, device=self.device)
        wp.launch(
            closest_distance_kernel,
            dim=len(out),
            inputs=[ids, self._local(pts[out]), which, far],
            outputs=[dist],
            device=self.device,
        )
        depth[out] = dist.numpy().astype(np.float64)
        return depth

    def self_intersections(self) -> int:
        """Pairs of triangles that share no vertex and intersect (`self_intersections`)."""
        import warp as wp

        from sim.layer_kernels import intersecting_pairs

        count = wp.zeros(len(self.faces), dtype=wp.int32, device=self.device)
        wp.launch(
            intersecting_pairs,
            dim=len(self.faces),
            inputs=[self.mesh.id, self.points, self.indices],
            outputs=[count],
            device=self.device,
        )
        return int(count.numpy().sum())


def outside_depths(
    skin_points: np.ndarray, faces: np.ndarray, points: np.ndarray, device: str = "cpu"
) -> np.ndarray:
    """(P,) outside depth (m, module docstring) of points (P, 3) for the skin (V, 3)."""
    return SkinQuery(skin_points, faces, device).outside_depths(points)


def self_intersections(points: np.ndarray, faces: np.ndarray, device: str = "cpu") -> int:
    """Number of pairs of triangles of the mesh (points (V, 3), faces (T, 3)) that share no
    vertex and intersect: an edge of one crosses the other (coplanar overlaps not counted)."""
    return SkinQuery(points, faces, device).self_intersections()


def interior_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edges shared by exactly two triangles: vertex pairs (E, 2) and their triangles (E, 2)."""
    f = np.asarray(faces, dtype=np.int64)
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    tri = np.tile(np.arange(len(f)), 3)
    key = np.sort(edges, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, tri = key[order], tri[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    first = np.flatnonzero(same)
    # keep edges met exactly twice (not three or more times)
    lone = np.ones(len(first), dtype=bool)
    if len(first) > 1:
        chained = first[1:] == first[:-1] + 1
        lone[1:] &= ~chained
        lone[:-1] &= ~chained
    first = first[lone]
    return key[first], np.stack([tri[first], tri[first + 1]], axis=1)


def dihedral_angles(points: np.ndarray, faces: np.ndarray, edge_faces: np.ndarray) -> np.ndarray:
    """(E,) angle (radians, in [0, pi]) between the unit normals of each edge's two triangles
    (0: flat; pi: folded back onto itself)."""
    p = np.asarray(points, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    cos = np.einsum("ij,ij->i", n[edge_faces[:, 0]], n[edge_faces[:, 1]])
    return np.arccos(np.clip(cos, -1.0, 1.0))


@dataclass
class FoldReference:
    """Rest quantities of `sharp_folds`: interior edges, their triangles, rest dihedral angles
    (radians) and rest lengths (m)."""

    edges: np.ndarray
    edge_faces: np.ndarray
    rest_angles: np.ndarray
    rest_lengths: np.ndarray

    @classmethod
    def from_rest(cls, rest_points: np.ndarray, faces: np.ndarray) -> FoldReference:
        edges, edge_faces = interior_edges(faces)
        rest = np.asarray(rest_points, dtype=np.float64)
        return cls(
            edges,
            edge_faces,
            dihedral_angles(rest, faces, edge_faces),
            np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1),
        )


def sharp_folds(
    points: np.ndarray,
    faces: np.ndarray,
    reference: FoldReference,
    threshold_deg: float = FOLD_ANGLE_DEG,
) -> tuple[float, np.ndarray]:
    """Sharp-fold share of one frame (points (V, 3)): sum of rest lengths of the interior edges
    with |theta - theta_rest| > threshold, divided by the sum over all interior edges
    (dimensionless, 0 = no sharp fold). Also returns the folded edges' mask (E,)."""
    angles = dihedral_angles(points, faces, reference.edge_faces)
    folded = np.abs(angles - reference.rest_angles) > math.radians(threshold_deg)
    total = float(reference.rest_lengths.sum())
    share = float(reference.rest_lengths[folded].sum()) / total if total > 0 else 0.0
    return share, folded


@dataclass
class LayerMeter:
    """Accumulates the layer metrics frame by frame (one run: ours, LBS or DQS).

    Args:
        rest_skin: (V, 3) rest skin; faces (T, 3) outward.
        muscle_group: (Pm,) group index of every muscle surface point; group_names their names.
        bone_points: (N, 3) rest bone surface points (vertices, points on the faces); bone_of_point
            (N,) their bone; bone_names.
        point_segment: (N,) the segment that moves each bone point.
        muscle_edges: (E, 2) int64 rows into a frame's muscle points: the midpoints of these
            edges are measured too (their group the first end's); None: the points alone.
        region_of_vertex: (V,) a name index per skin vertex for the worst fold's place, with
            region_names (e.g. its dominant segment), or None.

    `add(skin, muscle_points, rotations, translations, frame)` measures one frame; `result()`
    returns the flat metric dict (keys in `result`).
    """

    rest_skin: np.ndarray
    faces: np.ndarray
    muscle_group: np.ndarray
    group_names: tuple
    bone_points: np.ndarray
    bone_of_point: np.ndarray
    bone_names: tuple
    point_segment: np.ndarray
    region_of_vertex: np.ndarray | None = None
    region_names: tuple = ()
    muscle_edges: np.ndarray | None = None
    device: str = "cpu"
    frames: list = field(default_factory=list)

    def __post_init__(self) -> None:
        rest = np.asarray(self.rest_skin, dtype=np.float64)
        query = SkinQuery(rest, self.faces, self.device)
        bones = np.asarray(self.bone_points, dtype=np.float64)
        # Only bone points near the rest surface (or outside it) are tested each frame, one per
        # cell of each bone.
        first = one_per_cell(bones, self.bone_of_point, BONE_TEST_SPACING)
        depth_out = query.outside_depths(bones[first])
        near = self._near_surface(query, bones[first], depth_out)
        self._bone_rows = first[near]
        depth_out = depth_out[near]
        n_bones = len(self.bone_names)
        self._rest_bone_out = depth_out
        self._rest_intersections = query.self_intersections()
        self._folds = FoldReference.from_rest(rest, self.faces)
        groups = np.asarray(self.muscle_group, dtype=np.int64)
        if self.muscle_edges is not None:
            groups = np.concatenate([groups, groups[np.asarray(self.muscle_edges)[:, 0]]])
        self._sample_group = groups
        self._group_count = np.bincount(groups, minlength=len(self.group_names))
        self._group_out_share = np.zeros(len(self.group_names))
        self._group_depth = np.zeros(len(self.group_names))
        self._bone_excess = np.zeros(n_bones)
        self._bone_frame = np.full(n_bones, -1)
        self._fold_place = np.zeros(max(len(self.region_names), 1))
        self._query = query

    def muscle_samples(self, muscle_points: np.ndarray) -> np.ndarray:
        """(Pm + E, 3) float64: the muscle points (Pm, 3) and the midpoints of `muscle_edges`."""
        pts = np.asarray(muscle_points, dtype=np.float64).reshape(-1, 3)
        if self.muscle_edges is None:
            return pts
        edges = np.asarray(self.muscle_edges)
        return np.concatenate([pts, 0.5 * (pts[edges[:, 0]] + pts[edges[:, 1]])])

    @staticmethod
    def _near_surface(query: SkinQuery, points: np.ndarray, depth_out: np.ndarray) -> np.ndarray:
        import warp as wp

        from fitting.criteria_kernels import closest_distance_kernel

        dist = wp.empty(len(points), dtype=float, device=query.device)
        ids = wp.array([query.mesh.id], dtype=wp.uint64, device=query.device)
        wp.launch(
            closest_distance_kernel,
            dim=len(points),
            inputs=[ids, query._local(points), wp.zeros(len(points), wp.int32), BONE_TEST_DEPTH],
            outputs=[dist],
            device=query.device,
        )
        d = dist.numpy()
        return (depth_out > 0) | (np.isfinite(d) & (d < BONE_TEST_DEPTH))

    def add(self, skin, muscle_points, rotations, translations, frame: int) -> None:
        """Measure one frame: skin (V, 3), muscle surface points (Pm, 3), segment motions
        (J, 3, 3) and (J, 3) (bone vertices move rigidly with `point_segment`)."""
        query = self._query
        query.update(skin)
        mdepth = query.outside_depths(self.muscle_samples(muscle_points))
        out = mdepth > MUSCLE_OUTSIDE_THRESHOLD
        n_groups = len(self.group_names)
        g_out = np.bincount(self._sample_group[out], minlength=n_groups)
        share = g_out / np.maximum(self._group_count, 1)
        np.maximum(self._group_out_share, share, out=self._group_out_share)
        g_depth = np.zeros(n_groups)
        np.maximum.at(g_depth, self._sample_group, mdepth)
        np.maximum(self._group_depth, g_depth, out=self._group_depth)

        rows = self._bone_rows
        seg = self.point_segment[rows]
        rot = np.asarray(rotations, dtype=np.float64)
        trans = np.asarray(translations, dtype=np.float64)
        moved = np.einsum("nij,nj->ni", rot[seg], self.bone_points[rows]) + trans[seg]
        bdepth = query.outside_depths(moved)
        excess = np.zeros(len(self.bone_names))
        np.maximum.at(excess, self.bone_of_point[rows], bdepth - self._rest_bone_out)
        worse = excess > self._bone_excess
        self._bone_excess[worse] = excess[worse]
        self._bone_frame[worse] = frame

        fold_share, folded = sharp_folds(skin, self.faces, self._folds)
        if self.region_of_vertex is not None and folded.any():
            verts = self._folds.edges[folded, 0]
            lengths = self._folds.rest_lengths[folded]
            np.add.at(self._fold_place, self.region_of_vertex[verts], lengths)
        self.frames.append(
            {
                "frame": int(frame),
                "muscle_outside_share": float(out.mean()) if len(out) else 0.0,
                "muscle_outside_max": float(mdepth.max()) if len(mdepth) else 0.0,
                "bone_outside_excess_max": float(excess.max()) if len(excess) else 0.0,
                "self_intersections": query.self_intersections(),
                "sharp_fold_share": fold_share,
            }
        )

    def result(self) -> dict:
        """Flat dict: muscle_outside_share_max / _mean (share of muscle surface points more
        than 2 mm outside; worst and mean frame), muscle_outside_max_m (deepest, m),
        muscle_outside_worst_frame, muscle_outside_worst_group (the group with the largest
        share in any frame), bone_outside_excess_max_m, bone_outside_worst (bone name),
        bone_outside_worst_frame, self_intersections_max / _mean (pairs per frame; the rest
        skin's count is self_intersections_rest), sharp_fold_share_max / _mean,
        sharp_fold_worst_frame, sharp_fold_worst_region, layer_frames (frames measured)."""
        if not self.frames:
            return {"layer_frames": 0}
        rows = self.frames

        def col(key):
            return np.array([r[key] for r in rows], dtype=np.float64)

        share, deep = col("muscle_outside_share"), col("muscle_outside_max")
        inter, folds = col("self_intersections"), col("sharp_fold_share")
        frames = [r["frame"] for r in rows]
        worst_bone = int(np.argmax(self._bone_excess))
        worst_group = int(np.lexsort((-self._group_depth, -self._group_out_share))[0])
        out = {
            "muscle_outside_share_max": float(share.max()),
            "muscle_outside_share_mean": float(share.mean()),
            "muscle_outside_max_m": float(deep.max()),
            "muscle_outside_worst_frame": frames[int(np.argmax(deep))],
            "muscle_outside_worst_group": self.group_names[worst_group],
            "bone_outside_excess_max_m": float(self._bone_excess[worst_bone]),
            "bone_outside_worst": self.bone_names[worst_bone],
            "bone_outside_worst_frame": int(self._bone_frame[worst_bone]),
            "self_intersections_max": float(inter.max()),
            "self_intersections_mean": float(inter.mean()),
            "self_intersections_rest": float(self._rest_intersections),
            "sharp_fold_share_max": float(folds.max()),
            "sharp_fold_share_mean": float(folds.mean()),
            "sharp_fold_worst_frame": frames[int(np.argmax(folds))],
            "layer_frames": len(rows),
        }
        if self.region_names:
            out["sharp_fold_worst_region"] = self.region_names[int(np.argmax(self._fold_place))]
        return out

    def groups(self) -> list[dict]:
        """Per muscle group: worst share of its points outside and deepest point (m)."""
        return [
            {"group": g, "outside_share_max": float(s), "outside_max_m": float(d)}
            for g, s, d in zip(
                self.group_names, self._group_out_share, self._group_depth, strict=True
            )
        ]


def layer_meter_for(model, device: str = "cpu", n_around: int = 12) -> LayerMeter:
    """A `LayerMeter` for a `FittedModel`: its muscle groups (surface points in the stage
    layout, `n_around` per ring, and their mesh edges' midpoints), bone surfaces (vertices
    and points on the faces) and segments, fold places by dominant segment."""
    from fitting.surface_samples import surface_points
    from scenes.muscle_mesh import loft_edges, surface_ring_count
    from sim.metrics import dominant_vertex_segments

    rings = surface_ring_count(np.asarray(model.slice_centres).shape[1])
    per = rings * n_around + 2
    edges = loft_edges(rings, n_around, len(model.muscle_names))
    names = tuple(dict.fromkeys(model.muscle_groups))
    index = {g: i for i, g in enumerate(names)}
    group_of_muscle = np.array([index[g] for g in model.muscle_groups], dtype=np.int64)
    bone_points, bone_of_point, _, _ = surface_points(
        model.bone_vertices, model.bone_faces, model.bone_vertex_offsets, BONE_TEST_SPACING
    )
    segments = np.asarray(model.bone_segments, dtype=np.int64)
    return LayerMeter(
        rest_skin=np.asarray(model.skin_vertices, dtype=np.float64),
        faces=np.asarray(model.skin_faces),
        muscle_group=np.repeat(group_of_muscle, per),
        group_names=names,
        bone_points=bone_points,
        bone_of_point=bone_of_point,
        bone_names=tuple(model.bone_names),
        point_segment=segments[bone_of_point],
        region_of_vertex=dominant_vertex_segments(model.lbs_indices, model.lbs_weights),
        region_names=tuple(model.joint_names),
        device=device,
        muscle_edges=edges,
    )


#: Frames of a run the layer metrics measure, at most (evenly spread, first and last
#: included): about 0.2 s each on the 13,380-vertex skin.
LAYER_FRAMES = 12


def layer_rows(n_frames: int, budget: int = LAYER_FRAMES) -> np.ndarray:
    """Rows (indices into a run's frames) the layer metrics measure: all when n_frames <=
    budget, else `budget` evenly spaced ones including the first and the last; none for 0."""
    if n_frames <= 0 or budget <= 0:
        return np.zeros(0, dtype=np.int64)
    if n_frames <= budget:
        return np.arange(n_frames)
    return np.unique(np.round(np.linspace(0, n_frames - 1, budget)).astype(np.int64))


def baseline_muscles(model, rotations, translations, rows, device: str = "cpu") -> list:
    """The muscle surface points (unpressed: a skinning baseline has no layers) at the given
    rows of segment motions (F, J, 3, 3) / (F, J, 3), for measuring LBS or DQS."""
    from sim.deformer import Deformer, SimParams

    deformer = Deformer(model, SimParams(press_muscles=False), device=device)
    return [deformer.step(rotations[r], translations[r]).muscle_points for r in rows]


def measure_layers(
    model, skins, muscles, rotations, translations, rows, first_frame: int, device: str = "cpu"
) -> dict:
    """`LayerMeter.result()` of the frames `rows` of a run: skins / muscles indexable by
    position in `rows` (V, 3) / (Pm, 3), segment motions indexed by row; frame numbers are
    first_frame + row."""
    meter = layer_meter_for(model, device)
    for k, r in enumerate(rows):
        meter.add(skins[k], muscles[k], rotations[r], translations[r], first_frame + int(r))
    return meter.result()
