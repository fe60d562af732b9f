"""Deformation metrics of one run: plain arrays in, floats or dicts of floats out.

Shapes: F frames, V skin vertices, T triangles, J segments, E unique edges. Points are
(F, V, 3) in metres (a single (V, 3) frame is accepted wherever a clip is). Segment motions are
rigid motions from the rest pose, p = R_j p_rest + t_j, with R (F, J, 3, 3) and t (F, J, 3).
Faces are outward-wound (counter-clockwise seen from outside), as `scenes.body.Body.faces`.

Each metric documents its formula, unit and sign; `run_metrics` gathers all of them into one
flat dict of floats (one row of a results table). Metrics are not a per-frame hot path, but
everything is NumPy over vertices, triangles and edges; loops go over frames or joints only.
Clip-wide metrics work through the frames `FRAME_BLOCK` at a time, so that their float64
temporaries stay bounded (`run_clip` of the 316-frame walk on the 13,380-vertex skin peaks at
0.9 GB of process memory instead of 2.1 GB; the arrays the metrics hold at once, the clip's
points included, peak at 0.47 GB).
"""

from __future__ import annotations

import math

import numpy as np

from fitting.anchoring import dominant_segments as dominant_vertex_segments
from scenes import mesh_volume

#: Frames per block of the clip-wide metrics (bounds their temporaries, not their results).
FRAME_BLOCK = 16
#: Radius of the joint regions (knees, elbows), metres.
JOINT_REGION_RADIUS = 0.1
#: Sample spacing of the joint-region grid as a fraction of the radius (~33,500 samples).
JOINT_REGION_SPACING_FRACTION = 0.05
#: Triangles with a rest area below this (m^2) have no normal and are left out of flip counts.
MIN_TRIANGLE_AREA = 1e-12
#: Knees and elbows: the segment whose head is the joint centre, per side.
JOINT_REGIONS: dict[str, str] = {
    "knee_left": "LeftLeg",
    "knee_right": "RightLeg",
    "elbow_left": "LeftForeArm",
    "elbow_right": "RightForeArm",
}
#: Wrists: (hand segment, forearm segment) per side.
WRISTS: dict[str, tuple[str, str]] = {
    "wrist_left": ("LeftHand", "LeftForeArm"),
    "wrist_right": ("RightHand", "RightForeArm"),
}


def _frames(points: np.ndarray, name: str = "points", dtype=np.float64) -> np.ndarray:
    """(F, V, 3) view of (V, 3) or (F, V, 3) points, as `dtype` (None: as given; convert each
    block with `_block`)."""
    arr = np.asarray(points, dtype=dtype)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(f"{name} must be (V, 3) or (F, V, 3), got {np.shape(points)}")
    return arr


def _blocks(n_frames: int):
    """Slices of at most FRAME_BLOCK consecutive frames covering 0..n_frames."""
    return (slice(s, min(s + FRAME_BLOCK, n_frames)) for s in range(0, n_frames, FRAME_BLOCK))


def _block(points: np.ndarray, frames: slice) -> np.ndarray:
    """The frames of (F, V, 3) points as float64."""
    return np.asarray(points[frames], dtype=np.float64)


def _faces(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be (T, 3) integers, got {f.shape} {f.dtype}")
    if len(f) and (f.min() < 0 or f.max() >= n_vertices):
        raise ValueError(f"faces index outside [0, {n_vertices})")
    return f.astype(np.int64)


# --- skin volume ------------------------------------------------------------------------------


def mesh_volumes(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Enclosed volume per frame (F,) in m^3 (`scenes.mesh_volume`) of (V, 3) or (F, V, 3)
    points, checked, in blocks of FRAME_BLOCK frames (float64) so a long clip needs no
    float64 copy of itself."""
    pts = _frames(points, dtype=None)
    f = _faces(faces, pts.shape[1])
    out = np.empty(len(pts))
    for frames in _blocks(len(pts)):
        p = _block(pts, frames)
        out[frames] = mesh_volume.mesh_volumes(p, f)
    return out


def volume_ratios(points: np.ndarray, rest_points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) V_f / V_rest, unitless (1 = volume kept, > 1 gained); uniform scale s gives s^3."""
    rest = mesh_volumes(rest_points, faces)[0]
    if not rest > 0.0:
        raise ValueError(f"the rest mesh encloses no positive volume ({rest:.3g} m^3)")
    return mesh_volumes(points, faces) / rest


def volume_deviation(
    points: np.ndarray, rest_points: np.ndarray, faces: np.ndarray
) -> dict[str, float]:
    """Skin volume change over a clip, unitless.

    Returns mean_abs_dev = mean_f |V_f/V0 - 1| and max_abs_dev = max_f |V_f/V0 - 1| (both >= 0,
    0 = volume kept), and min_ratio / max_ratio of V_f/V0.
    """
    r = volume_ratios(points, rest_points, faces)
    dev = np.abs(r - 1.0)
    return {
        "mean_abs_dev": float(dev.mean()),
        "max_abs_dev": float(dev.max()),
        "min_ratio": float(r.min()),
        "max_ratio": float(r.max()),
    }


# --- edge strain ------------------------------------------------------------------------------


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """(E, 2) int64 undirected edges of a triangle mesh, each once, i < j, sorted."""
    f = np.asarray(faces, dtype=np.int64)
    pairs = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    return np.unique(pairs, axis=0)


def edge_strains(points: np.ndarray, rest_points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, E) engineering strain |e| / |e0| - 1 of every unique edge, unitless (> 0 stretched,
    < 0 compressed). Edges of zero rest length are left out."""
    pts = _frames(points, dtype=None)
    rest = _frames(rest_points, "rest_points")[0]
    edges = unique_edges(_faces(faces, len(rest)))
    rest_len = np.linalg.norm(rest[edges[:, 1]] - rest[edges[:, 0]], axis=1)
    keep = rest_len > 0.0
    edges, rest_len = edges[keep], rest_len[keep]
    out = np.empty((len(pts), len(edges)))
    for frames in _blocks(len(pts)):
        p = _block(pts, frames)
        out[frames] = np.linalg.norm(p[:, edges[:, 1]] - p[:, edges[:, 0]], axis=2) / rest_len
    return out - 1.0


def edge_strain(points: np.ndarray, rest_points: np.ndarray, faces: np.ndarray) -> dict[str, float]:
    """Edge strain over all frames and unique edges, unitless (>= 0; 0 = lengths kept).

    Returns rms = sqrt(mean eps^2) and p99 = 99th percentile of |eps|, eps = |e|/|e0| - 1.
    """
    eps = edge_strains(points, rest_points, faces)
    rms = float(np.sqrt(np.mean(eps * eps)))
    magnitude = np.abs(eps, out=eps)  # eps is ours: reuse it rather than copy 8 bytes/edge/frame
    return {"rms": rms, "p99": float(np.percentile(magnitude, 99.0, overwrite_input=True))}


# --- flipped triangles ------------------------------------------------------------------------


def triangle_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, T, 3) area vectors (b - a) x (c - a) of each triangle (norm = twice its area, m^2)."""
    pts = _frames(points, dtype=None)
    f = _faces(faces, pts.shape[1])
    out = np.empty((len(pts), len(f), 3))
    for frames in _blocks(len(pts)):
        p = _block(pts, frames)
        a = p[:, f[:, 0]]
        out[frames] = np.cross(p[:, f[:, 1]] - a, p[:, f[:, 2]] - a)
    return out


def dominant_triangle_segments(
    faces: np.ndarray, lbs_indices: np.ndarray, lbs_weights: np.ndarray
) -> np.ndarray:
    """(T,) int64 the segment with the largest weight summed over each triangle's 3 vertices
    (ties: the lowest segment index)."""
    idx = np.asarray(lbs_indices, dtype=np.int64)
    w = np.asarray(lbs_weights, dtype=np.float64)
    n_joints = int(idx.max()) + 1
    dense = np.zeros((len(idx), n_joints))
    np.add.at(dense, (np.repeat(np.arange(len(idx)), idx.shape[1]), idx.ravel()), w.ravel())
    f = _faces(faces, len(idx))
    return np.argmax(dense[f[:, 0]] + dense[f[:, 1]] + dense[f[:, 2]], axis=1).astype(np.int64)


def segment_reference_normals(
    rest_points: np.ndarray,
    faces: np.ndarray,
    rotations: np.ndarray,
    triangle_segments: np.ndarray,
) -> np.ndarray:
    """(F, T, 3) each triangle's rest area vector rotated by its dominant segment's rotation
    R[f, s_t] (rotations (F, J, 3, 3) or (J, 3, 3); segments from `dominant_triangle_segments`)."""
    n_rest = triangle_normals(rest_points, faces)[0]
    rot = np.asarray(rotations, dtype=np.float64)
    if rot.ndim == 3:
        rot = rot[None]
    seg = np.asarray(triangle_segments, dtype=np.int64)
    out = np.empty((len(rot), len(seg), 3))
    for f, r in enumerate(rot):
        out[f] = np.einsum("tab,tb->ta", r[seg], n_rest)
    return out


def flipped_fraction(
    points: np.ndarray,
    faces: np.ndarray,
    reference_normals: np.ndarray,
    rest_points: np.ndarray | None = None,
) -> dict[str, float]:
    """Share of triangles whose normal turned against a reference normal, unitless in [0, 1].

    A triangle t of frame f is flipped when n_ft . r_ft < 0, n its area vector and r the
    reference: either `segment_reference_normals` (the rest normal carried by the triangle's
    dominant segment: robust, defined for any method, LBS included) or `triangle_normals` of
    the same frame under another method (e.g. LBS). A collapsed triangle (n = 0) is not
    flipped. Triangles of zero rest area (< MIN_TRIANGLE_AREA, judged on `rest_points` when
    given, else on the reference) are left out.

    Args:
        reference_normals: (F, T, 3) or (T, 3) (the same for all frames).

    Returns:
        fraction (over all frames and triangles) and max_frame (the largest per-frame share).
    """
    pts = _frames(points, dtype=None)
    ref = np.asarray(reference_normals, dtype=np.float64)
    ref = np.broadcast_to(ref[None] if ref.ndim == 2 else ref, (len(pts), len(faces), 3))
    basis = triangle_normals(rest_points, faces)[0] if rest_points is not None else ref[0]
    valid = 0.5 * np.linalg.norm(basis, axis=-1) >= MIN_TRIANGLE_AREA
    if not valid.any():
        raise ValueError("no triangle has a non-zero rest area")
    per_frame = np.empty(len(pts))
    for frames in _blocks(len(pts)):
        n = triangle_normals(pts[frames], faces)
        flipped = np.einsum("ftk,ftk->ft", n, ref[frames])[:, valid] < 0.0
        per_frame[frames] = flipped.mean(axis=1)
    return {"fraction": float(per_frame.mean()), "max_frame": float(per_frame.max())}


# --- joint regions ----------------------------------------------------------------------------


def ball_samples(radius: float, spacing: float) -> np.ndarray:
    """(N, 3) offsets of a cubic grid of cell centres ((i + 1/2) * spacing) inside a ball of
    `radius` around the origin, metres; symmetric under x, y, z -> -x, -y, -z."""
    if not (radius > 0.0 and spacing > 0.0):
        raise ValueError(f"radius and spacing must be > 0, got {radius}, {spacing}")
    n = math.ceil(radius / spacing)
    axis = (np.arange(-n, n) + 0.5) * spacing
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid[np.einsum("ij,ij->i", grid, grid) <= radius * radius]


def _masked(faces: np.ndarray, n_vertices: int, triangle_mask: np.ndarray | None) -> np.ndarray:
    f = _faces(faces, n_vertices)
    if triangle_mask is None:
        return f
    mask = np.asarray(triangle_mask, dtype=bool)
    if mask.shape != (len(f),):
        raise ValueError(f"triangle_mask must be ({len(f)},) bool, got {mask.shape}")
    return f[mask]


def limb_triangles(skeleton, joint: str | int, triangle_segments: np.ndarray) -> np.ndarray:
    """(T,) bool: triangles whose dominant segment (`dominant_triangle_segments`) is `joint` or
    one of its descendants, e.g. "LeftUpLeg" -> the whole left leg."""
    from sim.baselines import subtree

    return subtree(skeleton, joint)[np.asarray(triangle_segments, dtype=np.int64)]


def region_volume(
    points: np.ndarray,
    faces: np.ndarray,
    centre: np.ndarray,
    radius: float = JOINT_REGION_RADIUS,
    spacing: float | None = None,
    rotation: np.ndarray | None = None,
    triangle_mask: np.ndarray | None = None,
    device: str = "cpu",
) -> float:
    """Volume of the skin inside the ball |x - centre| <= radius, m^3 (>= 0).

    A fixed grid of `ball_samples` (spacing defaults to radius * JOINT_REGION_SPACING_FRACTION,
    optionally turned by `rotation` (3, 3) so a rigidly moved skin is sampled at the moved
    points) is tested with the generalised winding number (`scenes.inside.points_inside`,
    inside when > 0.5: the occupied volume, so overlapping folds of a self-intersecting skin
    count once); volume = inside fraction x 4/3 pi radius^3.

    `triangle_mask` (T,) keeps only some triangles, e.g. `limb_triangles` so that a torso or
    other limb entering the ball is not counted. The limb's open boundary then lies far from
    the ball (> 20 cm for knees and elbows) and shifts the winding number by its small solid
    angle only (~0.02), far below the 0.5 threshold: at rest, john's masked and whole-skin
    knee and elbow regions give the same samples.
    """
    from scenes.inside import points_inside

    pts = _frames(points)[0]
    spacing = radius * JOINT_REGION_SPACING_FRACTION if spacing is None else spacing
    offsets = ball_samples(radius, spacing)
    if rotation is not None:
        offsets = offsets @ np.asarray(rotation, dtype=np.float64).T
    samples = np.asarray(centre, dtype=np.float64) + offsets
    inside = points_inside(pts, _masked(faces, len(pts), triangle_mask), samples, device=device)
    return float(inside.mean() * (4.0 / 3.0) * math.pi * radius**3)


def joint_region_ratio(
    points: np.ndarray,
    rest_points: np.ndarray,
    faces: np.ndarray,
    centre: np.ndarray,
    rest_centre: np.ndarray,
    radius: float = JOINT_REGION_RADIUS,
    rotation: np.ndarray | None = None,
    triangle_mask: np.ndarray | None = None,
    device: str = "cpu",
) -> float:
    """Unitless V_region(points, centre) / V_region(rest_points, rest_centre) (1 = kept,
    < 1 collapsed), both by `region_volume` with the same grid (turned by `rotation` in the
    posed frame) and the same `triangle_mask`."""
    rest = region_volume(
        rest_points, faces, rest_centre, radius, triangle_mask=triangle_mask, device=device
    )
    if not rest > 0.0:
        raise ValueError("the rest skin has no volume within the joint region")
    now = region_volume(
        points,
        faces,
        centre,
        radius,
        rotation=rotation,
        triangle_mask=triangle_mask,
        device=device,
    )
    return now / rest


def relative_rotation_angles(rotations: np.ndarray, joint: int, parent: int) -> np.ndarray:
    """(F,) angle (radians, in [0, pi]) of segment `joint`'s rotation relative to `parent`'s:
    the angle of R_parent^T R_joint, e.g. knee or elbow flexion from rest."""
    rot = np.asarray(rotations, dtype=np.float64)
    rel = np.swapaxes(rot[:, parent], -1, -2) @ rot[:, joint]
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def twist_angles(rotations: np.ndarray, joint: int, parent: int, axis: np.ndarray) -> np.ndarray:
    """(F,) twist (radians, in [0, pi]) of `joint` relative to `parent` about the rest `axis`
    (3,): the twist part of the swing-twist split of R_parent^T R_joint,
    2 atan2(|v . a|, |w|) for its unit quaternion (w, v)."""
    from scipy.spatial.transform import Rotation

    rot = np.asarray(rotations, dtype=np.float64)
    rel = np.swapaxes(rot[:, parent], -1, -2) @ rot[:, joint]
    quat = Rotation.from_matrix(rel).as_quat()  # scalar last, only used here for the angle
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return 2.0 * np.arctan2(np.abs(quat[:, :3] @ a), np.abs(quat[:, 3]))


# --- wrist cross-section ----------------------------------------------------------------------


def cross_section_area(
    points: np.ndarray,
    faces: np.ndarray,
    origin: np.ndarray,
    normal: np.ndarray,
    triangle_mask: np.ndarray | None = None,
) -> float:
    """Area (m^2, >= 0) of the closed mesh's section by the plane through `origin` with
    `normal`, counting only the loops that wind around `origin` (so a plane through the wrist
    ignores the torso or legs it also cuts).

    Each triangle straddling the plane (vertex signed distances d >= 0 on one side, d < 0 on
    the other) gives one segment between its two edge crossings, oriented so that
    (segment x normal) points along the triangle's outward normal (counter-clockwise loops
    around solid regions). Segments sharing a mesh edge are joined into loops (connected
    components); a loop is kept when its winding number about `origin` is non-zero; the area
    is the sum over kept loops of (1/2) sum (p0 - o) x (p1 - o) . normal (Green's theorem).
    0 when the plane misses the mesh or no loop surrounds `origin`. `triangle_mask` (T,)
    keeps only some triangles (e.g. `limb_triangles` of the forearm: a hand that a pose
    pushes into the chest would otherwise find the chest's loop around it).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    pts = _frames(points)[0]
    f = _masked(faces, len(pts), triangle_mask)
    o = np.asarray(origin, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    d = (pts - o) @ n
    above = d >= 0.0
    side = above[f]
    cut = side.any(axis=1) & ~side.all(axis=1)
    if not cut.any():
        return 0.0
    fc, sc = f[cut], side[cut]
    # The two crossed edges of each cut triangle: edge k runs from corner k to corner k+1.
    start = fc
    end = np.roll(fc, -1, axis=1)
    crossed = sc != np.roll(sc, -1, axis=1)  # exactly two True per row
    rows, ks = np.nonzero(crossed)
    ea, eb = start[rows, ks].reshape(-1, 2), end[rows, ks].reshape(-1, 2)
    da, db = d[ea], d[eb]
    t = da / (da - db)
    cross_pts = pts[ea] + t[..., None] * (pts[eb] - pts[ea])  # (S, 2, 3)
    lo, hi = np.minimum(ea, eb), np.maximum(ea, eb)
    keys = lo * len(pts) + hi  # (S, 2) mesh edge of each crossing
    p0, p1 = cross_pts[:, 0], cross_pts[:, 1]
    tri = pts[fc]
    tri_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    swap = np.einsum("sk,sk->s", np.cross(p1 - p0, n), tri_n) < 0.0
    p0, p1 = np.where(swap[:, None], p1, p0), np.where(swap[:, None], p0, p1)

    nodes, local = np.unique(keys, return_inverse=True)
    local = local.reshape(-1, 2)
    graph = coo_matrix(
        (np.ones(len(local)), (local[:, 0], local[:, 1])), shape=(len(nodes), len(nodes))
    )
    _, labels = connected_components(graph, directed=False)
    comp = labels[local[:, 0]]
    u, v = p0 - o, p1 - o
    uxv = np.cross(u, v) @ n
    area = np.bincount(comp, weights=0.5 * uxv)
    winding = np.bincount(comp, weights=np.arctan2(uxv, np.einsum("sk,sk->s", u, v)))
    winding /= 2.0 * math.pi
    return float(max(area[np.abs(winding) > 0.5].sum(), 0.0))


def cross_section_ratio(
    points: np.ndarray,
    rest_points: np.ndarray,
    faces: np.ndarray,
    origin: np.ndarray,
    normal: np.ndarray,
    rest_origin: np.ndarray,
    rest_normal: np.ndarray,
    triangle_mask: np.ndarray | None = None,
) -> float:
    """Unitless section area now / at rest (`cross_section_area`, the same `triangle_mask`;
    1 = kept, < 1 thinned), e.g. the wrist: plane through the wrist centre normal to the
    forearm axis."""
    rest = cross_section_area(rest_points, faces, rest_origin, rest_normal, triangle_mask)
    if not rest > 0.0:
        raise ValueError("the rest skin has no section around the given origin")
    return cross_section_area(points, faces, origin, normal, triangle_mask) / rest


# --- temporal jitter, anchors, time -----------------------------------------------------------


def second_difference_rms(points: np.ndarray) -> float:
    """sqrt(mean_{f,i} |p[f+1] - 2 p[f] + p[f-1]|^2) over a (F, N, 3) trajectory, metres per
    frame^2 (>= 0). Needs F >= 3."""
    pts = _frames(points, dtype=None)
    if len(pts) < 3:
        raise ValueError(f"a second difference needs at least 3 frames, got {len(pts)}")
    total = 0.0
    for frames in _blocks(len(pts) - 2):
        p = _block(pts, slice(frames.start, frames.stop + 2))
        dd = p[2:] - 2.0 * p[1:-1] + p[:-2]
        total += float(np.einsum("fik,fik->", dd, dd))
    return float(np.sqrt(total / ((len(pts) - 2) * pts.shape[1])))


def rigid_reference_points(
    rest_points: np.ndarray,
    vertex_segments: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
) -> np.ndarray:
    """(F, V, 3) each rest vertex carried rigidly by one segment: R[f, s_v] p_v + t[f, s_v]
    (segments e.g. from `dominant_vertex_segments`): the bones' motion seen at the skin."""
    rest = _frames(rest_points, "rest_points")[0]
    seg = np.asarray(vertex_segments, dtype=np.int64)
    rot = np.asarray(rotations, dtype=np.float64)
    trans = np.asarray(translations, dtype=np.float64)
    out = np.empty((len(rot), len(seg), 3))
    for f, (r, t) in enumerate(zip(rot, trans, strict=True)):
        out[f] = np.einsum("vab,vb->va", r[seg], rest) + t[seg]
    return out


def temporal_jitter(points: np.ndarray, bone_points: np.ndarray) -> dict[str, float]:
    """Skin jitter relative to the bones'.

    skin = `second_difference_rms(points)`, bones = `second_difference_rms(bone_points)`
    (metres per frame^2); ratio = skin / bones (unitless; 1 = the skin is as smooth as the
    bones, > 1 jittery; 1 when both are 0, inf when only the bones are still). `bone_points`
    (F, N, 3) are `rigid_reference_points` (then a rigid motion of everything gives exactly 1)
    or the segment origins (joint heads).
    """
    skin = second_difference_rms(points)
    bones = second_difference_rms(bone_points)
    if bones > 0.0:
        ratio = skin / bones
    else:
        ratio = 1.0 if skin == 0.0 else math.inf
    return {"skin": skin, "bones": bones, "ratio": ratio}


def anchor_residual(points: np.ndarray, anchored: np.ndarray) -> dict[str, float]:
    """Distance from the relaxed skin points to their anchored targets, metres (>= 0):
    rms = sqrt(mean |p - a|^2) and max = max |p - a| over all frames and vertices."""
    pts, target = _frames(points, dtype=None), _frames(anchored, "anchored", dtype=None)
    if pts.shape != target.shape:
        raise ValueError(f"points {pts.shape} and anchored {target.shape} differ in shape")
    total, largest = 0.0, 0.0
    for frames in _blocks(len(pts)):
        dist = np.linalg.norm(_block(pts, frames) - _block(target, frames), axis=-1)
        total += float(np.sum(dist * dist))
        largest = max(largest, float(dist.max()))
    return {"rms": float(np.sqrt(total / (pts.shape[0] * pts.shape[1]))), "max": largest}


def frame_time(seconds: np.ndarray) -> dict[str, float]:
    """Per-frame wall time (seconds (F,) in) as milliseconds: median, mean and max (>= 0)."""
    s = np.asarray(seconds, dtype=np.float64).ravel()
    if s.size == 0 or not np.all(np.isfinite(s)) or s.min() < 0.0:
        raise ValueError("frame times must be a non-empty array of finite seconds >= 0")
    ms = 1000.0 * s
    return {
        "median_ms": float(np.median(ms)),
        "mean_ms": float(ms.mean()),
        "max_ms": float(ms.max()),
    }


# --- one run ----------------------------------------------------------------------------------


def run_metrics(
    points: np.ndarray,
    rest_points: np.ndarray,
    faces: np.ndarray,
    skeleton,
    rotations: np.ndarray,
    translations: np.ndarray,
    lbs_indices: np.ndarray,
    lbs_weights: np.ndarray,
    *,
    anchored: np.ndarray | None = None,
    frame_seconds: np.ndarray | None = None,
    radius: float = JOINT_REGION_RADIUS,
    device: str = "cpu",
) -> dict[str, float]:
    """All metrics of one run as a flat dict of floats (one results-table row).

    Args:
        points: (F, V, 3) skin of every frame (ours, LBS or DQS), metres.
        rest_points: (V, 3) rest skin; faces (T, 3) outward.
        skeleton: the rest `scenes.skeleton.Skeleton` the motion is given for.
        rotations, translations: (F, J, 3, 3), (F, J, 3) segment motions from rest.
        lbs_indices, lbs_weights: (V, K) skinning weights (only to pick each vertex's and
            triangle's dominant segment: flip reference, jitter reference, limb triangles).
        anchored: (F, V, 3) anchor targets before relaxation (else the residual is NaN).
        frame_seconds: (F,) wall time of each frame (else the times are NaN).

    Keys: volume_mean_abs_dev, volume_max_abs_dev, strain_rms, strain_p99, flipped_fraction,
    flipped_max_frame, {knee,elbow}_{left,right}_region_ratio (at that joint's most flexed frame,
    relative to its parent segment; ball of `radius` around the joint centre, the limb's
    triangles only: thigh or upper arm and below), wrist_{left,right}_section_ratio (at the
    frame of largest hand twist about the forearm axis; forearm-and-below triangles),
    jitter_skin, jitter_bones, jitter_ratio (skin vs `rigid_reference_points` of the dominant
    segments; NaN with fewer than 3 frames), anchor_residual_rms, anchor_residual_max,
    frame_median_ms, frame_mean_ms.
    """
    pts = _frames(points, dtype=None)
    rest = _frames(rest_points, "rest_points")[0]
    rot = np.asarray(rotations, dtype=np.float64).reshape(len(pts), -1, 3, 3)
    trans = np.asarray(translations, dtype=np.float64).reshape(len(pts), -1, 3)
    heads = np.asarray(skeleton.heads, dtype=np.float64)
    nan = math.nan
    out: dict[str, float] = {}

    vol = volume_deviation(pts, rest, faces)
    out["volume_mean_abs_dev"] = vol["mean_abs_dev"]
    out["volume_max_abs_dev"] = vol["max_abs_dev"]
    strain = edge_strain(pts, rest, faces)
    out["strain_rms"], out["strain_p99"] = strain["rms"], strain["p99"]
    tri_seg = dominant_triangle_segments(faces, lbs_indices, lbs_weights)
    ref = segment_reference_normals(rest, faces, rot, tri_seg)
    flips = flipped_fraction(pts, faces, ref, rest_points=rest)
    del ref  # (F, T, 3) float64
    out["flipped_fraction"], out["flipped_max_frame"] = flips["fraction"], flips["max_frame"]

    for key, name in JOINT_REGIONS.items():
        j = skeleton.index(name)
        p = int(skeleton.parents[j])
        f = int(np.argmax(relative_rotation_angles(rot, j, p)))
        centre = rot[f, j] @ heads[j] + trans[f, j]
        limb = limb_triangles(skeleton, p, tri_seg)
        out[f"{key}_region_ratio"] = joint_region_ratio(
            _block(pts, f), rest, faces, centre, heads[j], radius, rot[f, j], limb, device=device
        )
    for key, (hand_name, arm_name) in WRISTS.items():
        h, a = skeleton.index(hand_name), skeleton.index(arm_name)
        axis = skeleton.tails[a] - skeleton.heads[a]
        axis = axis / np.linalg.norm(axis)
        f = int(np.argmax(twist_angles(rot, h, a, axis)))
        origin = rot[f, h] @ heads[h] + trans[f, h]
        limb = limb_triangles(skeleton, a, tri_seg)
        out[f"{key}_section_ratio"] = cross_section_ratio(
            _block(pts, f), rest, faces, origin, rot[f, a] @ axis, heads[h], axis, limb
        )

    if len(pts) >= 3:
        bones = rigid_reference_points(
            rest, dominant_vertex_segments(lbs_indices, lbs_weights), rot, trans
        )
        jit = temporal_jitter(pts, bones)
        out["jitter_skin"], out["jitter_bones"], out["jitter_ratio"] = (
            jit["skin"],
            jit["bones"],
            jit["ratio"],
        )
    else:
        out["jitter_skin"] = out["jitter_bones"] = out["jitter_ratio"] = nan
    if anchored is not None:
        res = anchor_residual(pts, anchored)
        out["anchor_residual_rms"], out["anchor_residual_max"] = res["rms"], res["max"]
    else:
        out["anchor_residual_rms"] = out["anchor_residual_max"] = nan
    if frame_seconds is not None:
        times = frame_time(frame_seconds)
        out["frame_median_ms"], out["frame_mean_ms"] = times["median_ms"], times["mean_ms"]
    else:
        out["frame_median_ms"] = out["frame_mean_ms"] = nan
    return out
