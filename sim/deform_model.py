"""The static deformation model: `DeformModel`, built once from a fitted model and its build
options, and the rest-time geometry it is built with.

What every frame reads and no frame writes lives here, as mujoco_warp's Model and Newton's Model
hold it: the action-line sites with their wrap sites and the slices' rest coordinates, the
anchors and the skin's spring tables, the vertex sets each relaxation iteration moves, the joint
regions of the volume restoration, the press planes of the muscles and the bone planes of the
skin. Some rest quantities (the rest curves, the muscles' rest volumes, the joint regions' rest
volumes) are measured at build time by the per-frame kernels themselves on a throwaway
`sim.deform_data.DeformData`, so that rest and frames agree to the bit.
"""

from __future__ import annotations

import time

import numpy as np

from scenes.errors import InputError
from scenes.skeleton import MIN_BONE_LENGTH

#: The joints whose skin region the volume restoration keeps (by the child segment's name: the
#: shoulders, elbows, wrists, hips, knees and ankles). Only the limb hinges: restoring the spine
#: and neck regions too inflated the face and the trunk by normal offsets where no volume was
#: lost (CMU walk and run, frames 1-120: RMS edge strain 0.167 / 0.174 with every joint, 0.147
#: / 0.157 with these; whole-body max |V/V0 - 1| 0.047 / 0.042 and 0.043 / 0.035; the knee and
#: elbow region ratios unchanged).
VOLUME_JOINTS = tuple(
    f"{side}{seg}"
    for side in ("Left", "Right")
    for seg in ("Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot")
)
#: The segments whose muscle-anchored skin (largest LBS weight on one of these, anchored to a
#: muscle part) takes `SimParams.leg_offset_smoothing` further smoothing steps.
LEG_SMOOTHING_SEGMENTS = ("LeftUpLeg", "RightUpLeg", "LeftLeg", "RightLeg")
#: Skin tangent planes each muscle surface point is kept under (`press_planes`).
PRESS_PLANES = 4
#: Bone tangent planes each skin vertex is kept outside of (`bone_planes`), the distance (m)
#: within which they are looked for at rest.
BONE_PLANES = 4
BONE_REACH = 0.03
#: The bones the skin is held off (names containing one of these): the kneecaps, which slide
#: under the skin of the knee while the skin follows the thigh and the shin. Holding the skin
#: off every bone pushed it out in many small places (walk: sharp-fold edge share 0.47 % ->
#: 0.84 %) for bones that the anchoring already keeps inside.
CLEARANCE_BONES = ("patella",)
#: The bone press (`_build_bone_press`): points of the bones' surface (`_bone_surface`) less
#: than BONE_PRESS_DEPTH (m) under the rest skin, one per BONE_PRESS_SPACING (m) cell of each
#: bone, keep the skin outside them by their rest depth, at most BONE_PRESS_CLEARANCE (m),
#: looking for the skin within BONE_PRESS_REACH (m), where the way out and the bone's normal
#: agree (cosine >= BONE_PRESS_FACING), and not where the skin moves with the bone (its
#: skinning weight on the bone's segment >= BONE_PRESS_RIGID_WEIGHT). 1 mm rather than the
#: kneecaps' 5 mm: the press then acts only where a bone would otherwise come through (john
#: walk: sharp folds 0.66 % at 1 mm, 0.85 % at 5 mm); 2 cm deep rather than 1 cm: the top of
#: the shoulder blade, 1-1.5 cm under the skin at rest, came 10 mm out in the run; 4 mm cells
#: rather than 6 mm: a finger's phalanx came 2.04 mm out between 6 mm samples.
BONE_PRESS_DEPTH = 0.02
#: Bones (name contains one of these) pressed from deeper, BONE_PRESS_DEEP_DEPTH (m): the
#: head of the arm bone lies 3-4 cm under the armpit's skin at rest, and with the arm raised
#: past 150 degrees that skin, which follows the chest, folds onto it; the neck vertebrae of
#: a thick neck (max) lie 2-3 cm behind the mouth's inner wall, which follows the head (max
#: walk: 13.1 mm into the mouth with the humerus alone, 6.4 mm with the neck too).
BONE_PRESS_DEEP_BONES = ("humerus", "cervical")
BONE_PRESS_DEEP_DEPTH = 0.05
BONE_PRESS_SPACING = 0.004
#: Points deeper than BONE_PRESS_FINE_DEPTH (m) at rest, one per BONE_PRESS_COARSE_SPACING (m)
#: cell instead (but the deep bones'): the skin comes that close to them only where it is
#: pressed flat over a broad area. john: 21,918 press points -> 14,154; the walk's worst bone
#: 0.6 -> 0.8 mm, max's run and walk the same (6.7, 4.8 mm), the range-of-motion poses the same.
#: With the deep bones coarsened too, the neck vertebrae came 8.8 mm into max's mouth in the run.
BONE_PRESS_FINE_DEPTH = 0.01
BONE_PRESS_COARSE_SPACING = 0.008
BONE_PRESS_REACH = 0.03
BONE_PRESS_CLEARANCE = 0.001
BONE_PRESS_RIGID_WEIGHT = 0.99
BONE_PRESS_FACING = 0.3
#: ... or, for a bone point already outside the skin, where they do not disagree (cosine >=
#: BONE_PRESS_OUTSIDE_FACING): over a sharp feature (the tip of a neck vertebra's spine under
#: the back of a thick neck) the bone's normal turns sideways, and max's run let it 3.4 mm out
#: (cosines 0.06-0.28); 0.4 mm with this. The mouth's inner wall beside the vertebrae, which a
#: push regardless of facing buckled, faces them at cosines -0.2 to -0.7.
BONE_PRESS_OUTSIDE_FACING = 0.0

#: Segment -> the child whose twist about the segment's axis it spreads along its length (the
#: forearm turns with the hand as the radius does in pronation; knee, hip and shoulder likewise).
TWIST_CHILDREN: dict[str, str] = {
    f"{side}{seg}": f"{side}{child}"
    for side in ("Left", "Right")
    for seg, child in (("Arm", "ForeArm"), ("ForeArm", "Hand"), ("UpLeg", "Leg"), ("Leg", "Foot"))
}


def wrap_sites(
    sites: np.ndarray,
    site_segments: np.ndarray,
    site_offsets: np.ndarray,
    parents: np.ndarray,
    heads: np.ndarray,
    max_distance: float,
) -> tuple[np.ndarray, ...]:
    """Action lines with a virtual wrap site wherever a site span crosses a joint.

    The generic model's wrapping surfaces are not part of the fitted action lines, so a muscle
    crossing a joint would cut through it when the joint bends (a quadriceps line through the
    flexed knee drags the front of the thigh inwards). For every span between two sites on
    different segments and every joint on the tree path between them whose centre h lies within
    `max_distance` (m) of the span, with its projection strictly inside the span, a wrap site
    is inserted at the point of the span nearest to h. Each frame it is the point of the chord
    between the span's two (moved) sites nearest to the moved joint centre, pushed out to its
    rest distance r from the centre when the chord comes closer (`action_lines`): an extensor
    wraps over the joint like a tendon over a pulley, a flexor bowstrings freely. Continuous,
    and exactly the straight span at rest.

    Returns sites (P', 3), segments (P',) (the joint's segment for a wrap site), offsets (M + 1,),
    wrap_from / wrap_to (P',) int32 rows of the span's sites (-1 for ordinary sites),
    wrap_radius (P',) float64 (0 for ordinary sites), and each original site's row (P,).
    """
    from fitting.anchoring import path_joints

    new_sites, new_segs, wrap_from, wrap_to, radius = [], [], [], [], []
    new_off, rows = [0], []
    for m in range(len(site_offsets) - 1):  # 416 muscles, at rest only
        pts = sites[site_offsets[m] : site_offsets[m + 1]]
        segs = site_segments[site_offsets[m] : site_offsets[m + 1]]
        for i in range(len(pts)):
            start = len(new_sites)
            rows.append(start)
            new_sites.append(pts[i])
            new_segs.append(int(segs[i]))
            wrap_from.append(-1)
            wrap_to.append(-1)
            radius.append(0.0)
            if i + 1 == len(pts) or segs[i] == segs[i + 1] or max_distance <= 0.0:
                continue
            d = pts[i + 1] - pts[i]
            dd = float(d @ d)
            if dd <= 1e-12:
                continue
            found: list[tuple[float, int, float]] = []
            for j in path_joints(parents, int(segs[i]), int(segs[i + 1])):
                tau = float((heads[j] - pts[i]) @ d) / dd
                r = float(np.linalg.norm(pts[i] + tau * d - heads[j]))
                repeated = any(
                    np.linalg.norm(heads[j] - heads[k]) < MIN_BONE_LENGTH for _, k, _ in found
                )
                if 0.05 < tau < 0.95 and r <= max_distance and not repeated:
                    found.append((tau, j, r))
            end = start + 1 + len(found)  # row the span's second site will get
            for tau, j, r in sorted(found):
                new_sites.append(pts[i] + tau * d)
                new_segs.append(j)
                wrap_from.append(start)
                wrap_to.append(end)
                radius.append(r)
        new_off.append(len(new_sites))
    return (
        np.array(new_sites, dtype=np.float64).reshape(-1, 3),
        np.array(new_segs, dtype=np.int32),
        np.array(new_off, dtype=np.int64),
        np.array(wrap_from, dtype=np.int32),
        np.array(wrap_to, dtype=np.int32),
        np.array(radius, dtype=np.float64),
        np.array(rows, dtype=np.intp),
    )


def csr(rows: np.ndarray, cols: np.ndarray, values: np.ndarray, n_rows: int):
    """CSR of (row, col, value) triples sorted by row then col: offsets (n_rows + 1,) int32,
    cols int32, values float32."""
    order = np.lexsort((cols, rows))
    offsets = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n_rows))])
    return (
        offsets.astype(np.int32),
        cols[order].astype(np.int32),
        values[order].astype(np.float32),
    )


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) a third of the area of the faces around each vertex (m^2)."""
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    return np.bincount(f.ravel(), np.repeat(area / 3.0, 3), minlength=len(v))


def region_vertices(vertex_regions, vertices: np.ndarray, faces: np.ndarray, n_joints: int):
    """The vertex CSR of `joint_regions` turned round: per joint region its vertices and their
    w_vj^2 A_v (m^2, A_v of `vertex_areas`), as (offsets (J+1,), vertices, weights)."""
    offsets, joints, weights = vertex_regions
    rows = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    area = vertex_areas(vertices, faces)[rows]
    return csr(joints.astype(np.int64), rows, weights.astype(np.float64) ** 2 * area, n_joints)


def joint_regions(
    vertices: np.ndarray,
    faces: np.ndarray,
    heads: np.ndarray,
    radius: float,
    joints: np.ndarray | None = None,
):
    """The skin around each joint, for the volume restoration.

    Vertex weight w_vj = (1 - (d / radius)^2)^2 for rest distance d < radius to joint j's centre
    (only joints with `joints[j]` true, (J,) bool, all if None; joints whose centre repeats an
    earlier joint's within 1 cm are left out); a face's weight is the mean of its vertices'.
    Returns (region CSR over faces: offsets (J+1,), faces, weights), (vertex CSR over regions:
    offsets (V+1,), joints, weights), (vertex-face CSR: offsets (V+1,), faces) and the rest
    denominators sum_v w_vj^2 A_v (J,) (A_v a third of the area of the faces around v)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    j_count, v_count = len(heads), len(v)
    keep = np.ones(j_count, dtype=bool) if joints is None else np.asarray(joints, bool).copy()
    for j in range(j_count):
        earlier = np.flatnonzero(keep[:j])
        if keep[j] and len(earlier):
            keep[j] = np.min(np.linalg.norm(heads[earlier] - heads[j], axis=1)) >= 0.01
    dist = np.linalg.norm(v[:, None, :] - heads[None, :, :], axis=2)  # (V, J), J = 31
    w = np.where((dist < radius) & keep[None], (1.0 - (dist / radius) ** 2) ** 2, 0.0)
    vi, ji = np.nonzero(w)
    vertex_regions = csr(vi, ji, w[vi, ji], v_count)
    fw = w[f].mean(axis=1)  # (F, J)
    fi, fj = np.nonzero(fw)
    region_faces = csr(fj, fi, fw[fi, fj], j_count)
    v_area = vertex_areas(v, f)
    denom = (w**2 * v_area[:, None]).sum(axis=0)
    rows = f.ravel()
    cols = np.repeat(np.arange(len(f)), 3)
    vf_off, vf_faces, _ = csr(rows, cols, np.zeros(len(rows)), v_count)
    return region_faces, vertex_regions, (vf_off, vf_faces), denom


def area_weighted_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) unit vertex normals of a mesh (points (N, 3), faces (F, 3)): the normalised sum
    of the area vectors of each vertex's triangles (0 where they cancel)."""
    area = np.cross(
        points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]]
    )
    normals = np.zeros_like(points)
    for corner in range(3):
        np.add.at(normals, faces[:, corner], area)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)


def first_slots(
    eligible: np.ndarray, candidates: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first k eligible candidates of each row: eligible (R, C) bool, candidates (R, C)
    int, nearest first. Returns slots (R, k) int32 (-1: unused), the kept mask (R, C) and each
    kept candidate's slot (R, C) (meaningful where kept)."""
    rank = np.cumsum(eligible, axis=1)
    keep = eligible & (rank <= k)
    slots = np.full((len(candidates), k), -1, dtype=np.int32)
    rows, cols = np.nonzero(keep)
    slots[rows, rank[rows, cols] - 1] = candidates[rows, cols]
    return slots, keep, rank - 1


def vertex_neighbours(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's neighbours along the edges of triangles `faces` (F, 3), as CSR: offsets
    (V + 1,) int32 and neighbours int32, each row sorted."""
    f = np.asarray(faces, dtype=np.int64)
    pairs = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    pairs = np.unique(np.concatenate([pairs, pairs[:, ::-1]]), axis=0)
    offsets, neighbours, _ = csr(pairs[:, 0], pairs[:, 1], np.zeros(len(pairs)), n_vertices)
    return offsets, neighbours


def press_planes(
    points: np.ndarray,
    skin_vertices: np.ndarray,
    skin_faces: np.ndarray,
    k: int,
    clearance: float,
    candidates: int = 16,
) -> tuple[np.ndarray, np.ndarray]:
    """The skin planes that keep each muscle surface point under the skin (`sim.press_kernels`).

    Of the `candidates` skin vertices nearest to point x (P, 3) at rest, the k nearest whose
    tangent plane has x below it ((x - v) . n_v < 0, n_v the area-weighted vertex normal); a
    point above all of them (outside the skin at rest) gets its nearest vertex alone. Its
    clearance is its least depth below those planes, at most `clearance` (m), and `clearance`
    for a point outside at rest.

    Returns: vertices (P, k) int32 (-1: unused slot), clearance (P,) float64 metres.
    """
    from scipy.spatial import cKDTree

    x = np.asarray(points, dtype=np.float64)
    v = np.asarray(skin_vertices, dtype=np.float64)
    f = np.asarray(skin_faces, dtype=np.int64)
    normals = area_weighted_normals(v, f)
    near = cKDTree(v).query(x, k=min(candidates, len(v)))[1].reshape(len(x), -1)
    depth = -np.einsum("pcj,pcj->pc", x[:, None] - v[near], normals[near])  # (P, C)
    below = depth > 0.0
    out, keep, _ = first_slots(below, near, k)
    outside = ~below.any(axis=1)
    out[outside, 0] = near[outside, 0]
    least = np.where(keep, depth, np.inf).min(axis=1)
    limit = np.where(outside, clearance, np.minimum(least, clearance))
    return out, limit


def bone_planes(
    skin_vertices: np.ndarray,
    bone_vertices: np.ndarray,
    bone_faces: np.ndarray,
    k: int,
    reach: float,
    clearance: float,
    candidates: int = 16,
    allowed: np.ndarray | None = None,
    bone_point_segments: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bone surface planes that keep each skin vertex outside its bones (`sim.press_kernels
    .bone_clearance`).

    Of the `candidates` bone vertices nearest to a skin vertex within `reach` (m) at rest, the
    k nearest whose tangent plane has the skin vertex above it ((v - b) . n_b > 0, n_b the
    area-weighted vertex normal of the bone mesh), and, with `allowed` (V, J) bool and
    `bone_point_segments` (N,), whose segment moves the skin vertex (a neck vertebra does not
    push the skin of the head). Each slot's clearance is that height, at most `clearance` (m).

    Returns: bone vertex normals (N, 3), slots (V, k) int32 (-1: unused), clearance (V, k).
    """
    from scipy.spatial import cKDTree

    v = np.asarray(skin_vertices, dtype=np.float64)
    b = np.asarray(bone_vertices, dtype=np.float64)
    f = np.asarray(bone_faces, dtype=np.int64)
    normals = area_weighted_normals(b, f)
    dist, near = cKDTree(b).query(v, k=candidates, distance_upper_bound=reach)
    found = np.isfinite(dist)
    near = np.where(found, near, 0)
    height = np.einsum("vcj,vcj->vc", v[:, None] - b[near], normals[near])
    above = found & (height > 0.0)
    if allowed is not None:
        above &= allowed[np.arange(len(v))[:, None], np.asarray(bone_point_segments)[near]]
    slots, keep, slot = first_slots(above, near, k)
    limit = np.zeros((len(v), k))
    rows, cols = np.nonzero(keep)
    limit[rows, slot[rows, cols]] = np.minimum(height[rows, cols], clearance)
    return normals, slots, limit


def _default_reference(t: np.ndarray) -> np.ndarray:
    """(M, 3) unit vectors normal to unit tangents t (M, 3): the least aligned world axis made
    orthogonal."""
    ref = np.zeros_like(t)
    ref[np.arange(len(t)), np.argmin(np.abs(t), axis=1)] = 1.0
    ref -= np.einsum("ij,ij->i", ref, t)[:, None] * t
    return ref / np.linalg.norm(ref, axis=1, keepdims=True)


#: The `sim.deformer.SimParams` fields the model is built with (fixed once it is built).
BUILD_OPTIONS = (
    "iterations",
    "curve_samples",
    "wrap_distance",
    "belly_profile",
    "volume_radius",
    "offset_smoothing",
    "bone_clearance",
    "muscle_clearance",
)


def build_key(params, skip_rigid: bool) -> tuple:
    """What of `params` (`sim.deformer.SimParams`) and `skip_rigid` a model's build depends on:
    the `BUILD_OPTIONS` values and, when the relaxation skips rigid vertices, whether inertia is
    off and whether bone twist is spread (they decide which vertices count as rigid)."""
    skip = bool(skip_rigid) and params.inertia == 0.0
    bending = skip and params.bone_twist_share > 0.0
    return (*(getattr(params, name) for name in BUILD_OPTIONS), skip, bending)


class DeformModel:
    """The static arrays and rest quantities of one fitted model's deformation (float32 device
    arrays unless said; metres).

    Args:
        fitted: a `fitting.fitted_model.FittedModel`.
        params: `sim.deformer.SimParams` (validated); its `BUILD_OPTIONS` shape the model,
            inertia and bone_twist_share only through `build_key`, min_area_scale goes to the
            rest volume pass, where no area is scaled.
        device: Warp device.
        anchors: `fitting.anchoring.Anchors` of the model; by default the model's, else computed.
        skip_rigid: give the relaxation only the vertices each iteration can move.
        n_around: points per muscle ring of the muscle surfaces.

    Attributes (M muscles, S slices, J segments, V skin vertices, F skin faces, P' sites with the
    wrap sites, R = `scenes.muscle_mesh.surface_ring_count(S)` surface rings, N = M (R n_around
    + 2) muscle surface points):
        Sizes: n_muscles, n_slices, n_joints, n_vertices, n_faces, n_around, n_wrap_sites,
            n_line_sites (P'), n_curve_samples, n_muscle_points; curve_samples (per site span).
        Action lines: rest_sites (P',), site_segments, site_offsets (M + 1,), wrap_from,
            wrap_to, wrap_radius (P',), site_rows (P,) numpy rows of the model's own sites,
            fractions (M S,), start_t / start_u (M,) the origin frames, end_t / end_u (M,) the
            rest insertion frames (the twist references), rest_lengths (M,).
        Segments: seg_heads, seg_axes, seg_inv_len (J,); twist_parent / twist_child numpy
            indices of the `TWIST_CHILDREN` pairs, twist_axis (J, 3) numpy rest unit axes.
        Slices: local_c, local_a0, local_a1 (M S,) slice centres and axes in the rest curve
            frames, box_scales (M S,) vec2, belly (M S,), rest_volumes (M,).
        Anchors: anchors (the `Anchors`), anchor_kinds, anchor_indices, anchor_coords,
            anchor_weights (V k,), adjacency_offsets (V + 1,), adjacency, adjacency_rest_lengths.
        Relaxation: active_sets (one int32 array per iteration), smooth_set, leg_smooth_set
            (`leg_smoothing_set`), skips_rigid,
            relax_updates (vertex updates per frame); lbs_indices, lbs_weights (V w,), lbs_count
            (w), rest_skin (V,).
        Volume restoration: faces (3 F,), region, vert_region, region_vertices (CSR triples),
            vert_faces (CSR pair), rest_region_volumes (J,), all_vertices (V,) int32 (the
            smoothing of its directions runs over every vertex).
        Muscle press: ring_cos, ring_sin (n_around,), n_rings (R), ring_links (M R,) int32 and
            ring_t (M R,) (`scenes.muscle_mesh.ring_layout`), muscle_edges (2 E,),
            point_edge_offsets (N + 1,), point_edges (2 E,) (`muscle_mesh_edges`),
            press_vertices (N PRESS_PLANES,),
            neighbours (CSR pair), rest_nearest (N,) int32, rest_distance, clearance (N,).
        Bone clearance: bone_active (int32 skin vertices, or None when off), bone_points,
            bone_normals, bone_point_segments, bone_slots, bone_limit.
        Bone press: press_points (rest bone points, or None when off), press_point_normals,
            press_point_segments, press_point_clearance, press_point_rest_depth (m),
            press_rest_nearest (int32, the skin vertex nearest to each at rest).
        build: `build_key` of the options it was built with; setup_seconds: {"anchors",
            "upload"} seconds.
    """

    def __init__(
        self,
        fitted,
        params,
        device: str = "cpu",
        anchors=None,
        skip_rigid: bool = True,
        n_around: int = 12,
    ):
        from fitting.anchoring import compute_anchors

        t0 = time.perf_counter()
        self.device = device
        if anchors is None:
            anchors = getattr(fitted, "anchors", None)
        if anchors is None:
            anchors = compute_anchors(fitted, device=device)
        self.anchors = anchors
        t_anchor = time.perf_counter()
        self.build = build_key(params, skip_rigid)
        self.curve_samples = params.curve_samples
        _check_inputs(self, fitted, anchors)
        _build_action_lines(self, fitted, params)
        _build_segments(self, fitted)
        _build_anchoring(self, fitted, params, skip_rigid)
        _build_regions(self, fitted, params)
        _build_press(self, fitted, params, n_around)
        _build_bone_clearance(self, fitted, params)
        _build_bone_press(self, fitted, params)
        _measure_rest(self, fitted, params)
        self.setup_seconds = {"anchors": t_anchor - t0, "upload": time.perf_counter() - t_anchor}

    def segment_twists(self, rotations: np.ndarray, share: float) -> np.ndarray:
        """(J,) radians each segment spreads along its length this frame: `share` times the
        twist of its `TWIST_CHILDREN` child relative to it about its rest axis (swing-twist split
        of Q = R_parent^T R_child: tau = 2 atan2(vee(Q - Q^T) . a / 2, (1 + trace Q) / 2)); 0
        for the other segments. rotations: (J, 3, 3)."""
        out = np.zeros(self.n_joints)
        if share == 0.0 or len(self.twist_parent) == 0:
            return out
        par, chi = self.twist_parent, self.twist_child
        q = np.swapaxes(rotations[par], 1, 2) @ rotations[chi]
        vee = np.stack(
            [q[:, 2, 1] - q[:, 1, 2], q[:, 0, 2] - q[:, 2, 0], q[:, 1, 0] - q[:, 0, 1]], 1
        )
        s = 0.5 * np.einsum("ij,ij->i", vee, self.twist_axis[par])
        c = 0.5 * (1.0 + np.trace(q, axis1=1, axis2=2))
        out[par] = share * 2.0 * np.arctan2(s, c)
        return out


def _array(model, values, dtype):
    import warp as wp

    return wp.array(np.ascontiguousarray(values), dtype=dtype, device=model.device)


def _check_inputs(model, fitted, anchors) -> None:
    """Sizes, and the fit's sites and slices as the kernels need them."""
    fractions = np.asarray(fitted.slice_fractions, dtype=np.float64)
    offsets = np.asarray(fitted.site_offsets, dtype=np.int64)
    model.n_muscles, model.n_slices = np.asarray(fitted.slice_centres).shape[:2]
    model.n_vertices = len(fitted.skin_vertices)
    model.n_joints = len(fitted.joint_names)
    if anchors.n_vertices != model.n_vertices or anchors.n_slices != model.n_slices:
        raise InputError(
            f"anchors: made for {anchors.n_vertices} vertices and {anchors.n_slices} slices, "
            f"the model has {model.n_vertices} and {model.n_slices}"
        )
    if np.any(np.diff(offsets) < 2) or offsets[-1] != len(fitted.sites):
        raise InputError("site_offsets: expected at least 2 sites per muscle")
    if np.any(np.diff(fractions, axis=1) <= 0) or fractions.min() <= 0 or fractions.max() >= 1:
        raise InputError("slice_fractions: expected increasing fractions inside (0, 1)")


def _build_action_lines(model, fitted, params) -> None:
    """The sites with their wrap sites (`wrap_sites`), the slice fractions and origin frames."""
    import warp as wp

    f32 = np.float32
    sites = np.asarray(fitted.sites, dtype=np.float64)
    ext_sites, ext_segs, ext_off, w_from, w_to, w_radius, model.site_rows = wrap_sites(
        sites,
        np.asarray(fitted.site_segments, np.int32),
        np.asarray(fitted.site_offsets, dtype=np.int64),
        np.asarray(fitted.joint_parents, dtype=np.int32),
        np.asarray(fitted.joint_heads, dtype=np.float64),
        params.wrap_distance,
    )
    model.wrap_from = _array(model, w_from, wp.int32)
    model.wrap_to = _array(model, w_to, wp.int32)
    model.wrap_radius = _array(model, w_radius.astype(f32), float)
    model.n_wrap_sites = len(ext_sites) - len(sites)
    model.n_line_sites = len(ext_sites)
    model.n_curve_samples = (len(ext_sites) - model.n_muscles) * params.curve_samples
    model.rest_sites = _array(model, ext_sites.astype(f32), wp.vec3)
    model.site_segments = _array(model, ext_segs, wp.int32)
    model.site_offsets = _array(model, ext_off.astype(np.int32), wp.int32)
    fractions = np.asarray(fitted.slice_fractions, dtype=np.float64)
    model.fractions = _array(model, fractions.ravel().astype(f32), float)
    chord = ext_sites[ext_off[:-1] + 1] - ext_sites[ext_off[:-1]]
    norm = np.linalg.norm(chord, axis=1, keepdims=True)
    t_start = np.where(norm > 1e-9, chord / np.maximum(norm, 1e-300), [0.0, 0.0, 1.0])
    model.start_t = _array(model, t_start.astype(f32), wp.vec3)
    model.start_u = _array(model, _default_reference(t_start).astype(f32), wp.vec3)
    # The rest curves' references, replaced by the rest curves' own ends (`_measure_rest`).
    m_count = model.n_muscles
    model.end_t = _array(model, np.tile([0.0, 0.0, 1.0], (m_count, 1)).astype(f32), wp.vec3)
    model.end_u = _array(model, np.tile([1.0, 0.0, 0.0], (m_count, 1)).astype(f32), wp.vec3)
    belly = np.sin(np.pi * fractions) if params.belly_profile == "sine" else None
    belly = np.ones_like(fractions) if belly is None else belly
    model.belly = _array(model, belly.ravel().astype(f32), float)


def _build_segments(model, fitted) -> None:
    """Segment heads, rest axes and inverse lengths, and the `TWIST_CHILDREN` pairs."""
    import warp as wp

    f32 = np.float32
    heads = np.asarray(fitted.joint_heads, dtype=np.float64)
    bone = np.asarray(fitted.joint_tails, dtype=np.float64) - heads
    length = np.linalg.norm(bone, axis=1)
    names = list(fitted.joint_names)
    pairs = [
        (names.index(a), names.index(b))
        for a, b in TWIST_CHILDREN.items()
        if a in names and b in names and length[names.index(a)] > 1e-6
    ]
    model.twist_parent = np.array([a for a, _ in pairs], dtype=np.intp)
    model.twist_child = np.array([b for _, b in pairs], dtype=np.intp)
    safe = np.where(length > 1e-6, length, 1.0)
    model.twist_axis = bone / safe[:, None]
    model.seg_heads = _array(model, heads.astype(f32), wp.vec3)
    model.seg_axes = _array(model, model.twist_axis.astype(f32), wp.vec3)
    model.seg_inv_len = _array(model, (1.0 / safe).astype(f32), float)


def leg_smoothing_set(fitted, anchors, smooth_set: np.ndarray) -> np.ndarray:
    """(N,) int32: the vertices of `smooth_set` whose largest LBS weight is on a
    `LEG_SMOOTHING_SEGMENTS` segment and that is anchored to a muscle part."""
    from fitting.anchoring import KIND_MUSCLE, dominant_segments

    names = list(fitted.skeleton.names)
    segments = [names.index(n) for n in LEG_SMOOTHING_SEGMENTS if n in names]
    dominant = dominant_segments(fitted.lbs_indices, fitted.lbs_weights)
    on_muscle = np.any((anchors.kinds == KIND_MUSCLE) & (anchors.weights > 0.0), axis=1)
    keep = on_muscle & np.isin(dominant, segments)
    return smooth_set[keep[smooth_set]].astype(np.int32)


def _build_anchoring(model, fitted, params, skip_rigid: bool) -> None:
    """The anchors, the skin springs, the skinning and the vertex sets of the relaxation and the
    offset smoothing (`sim.relax_active`)."""
    import warp as wp

    from fitting.anchoring import box_scales
    from sim.relax_active import active_sets, rigid_labels, seed_distances, skinning_labels

    f32 = np.float32
    a = model.anchors
    axes = np.asarray(fitted.slice_axes, dtype=np.float64)
    ms = model.n_muscles * model.n_slices
    model.box_scales = _array(
        model, box_scales(axes, a.min_box).reshape(ms, 2).astype(f32), wp.vec2
    )
    model.anchor_kinds = _array(model, a.kinds.ravel().astype(np.int32), wp.int32)
    model.anchor_indices = _array(model, a.indices.ravel().astype(np.int32), wp.int32)
    model.anchor_coords = _array(model, a.coords.reshape(-1, 3).astype(f32), wp.vec3)
    model.anchor_weights = _array(model, a.weights.ravel().astype(f32), float)
    model.adjacency_offsets = _array(model, a.adjacency_offsets.astype(np.int32), wp.int32)
    model.adjacency = _array(model, a.adjacency.astype(np.int32), wp.int32)
    model.adjacency_rest_lengths = _array(model, a.adjacency_rest_lengths.astype(f32), float)
    smoothing, iterations = params.offset_smoothing, params.iterations
    if skip_rigid and params.inertia == 0.0:
        bending = model.twist_parent if params.bone_twist_share > 0.0 else []
        labels = rigid_labels(a.kinds, a.indices, a.weights, np.asarray(bending, np.int64))
        if smoothing > 0:  # a target is rigid only where the skinning is rigid too
            labels[labels != skinning_labels(fitted.lbs_indices, fitted.lbs_weights)] = -1
        rings = seed_distances(
            labels, a.adjacency_offsets.astype(np.int64), a.adjacency.astype(np.int64)
        )
        # Smoothing spreads the seeds' offsets `smoothing` rings; the relaxation starts there.
        sets = active_sets(np.maximum(rings - smoothing, 0), iterations)
        smooth_set = np.flatnonzero(rings <= smoothing).astype(np.int32)
        model.active_sets = [_array(model, k, wp.int32) for k in sets]
    else:
        sets = [np.arange(model.n_vertices, dtype=np.int32)] * iterations
        model.active_sets = [_array(model, sets[0], wp.int32)] * iterations if sets else []
        smooth_set = np.arange(model.n_vertices, dtype=np.int32)
    model.smooth_set = _array(model, smooth_set, wp.int32)
    model.leg_smooth_set = _array(model, leg_smoothing_set(fitted, a, smooth_set), wp.int32)
    lbs_indices = np.asarray(fitted.lbs_indices)
    model.lbs_indices = _array(model, lbs_indices.ravel().astype(np.int32), wp.int32)
    model.lbs_weights = _array(model, np.asarray(fitted.lbs_weights).ravel().astype(f32), float)
    model.lbs_count = int(lbs_indices.shape[1])
    model.rest_skin = _array(model, np.asarray(fitted.skin_vertices).astype(f32), wp.vec3)
    model.skips_rigid = any(len(k) < model.n_vertices for k in sets)
    model.relax_updates = int(sum(len(k) for k in sets))


def _build_regions(model, fitted, params) -> None:
    """The joint regions of the volume restoration (`joint_regions`, `VOLUME_JOINTS`)."""
    import warp as wp

    rest_skin = np.asarray(fitted.skin_vertices, dtype=np.float64)
    faces = np.asarray(fitted.skin_faces, dtype=np.int32)
    regions, vert_regions, vert_faces, _ = joint_regions(
        rest_skin,
        faces,
        np.asarray(fitted.joint_heads, dtype=np.float64),
        params.volume_radius,
        joints=np.isin(list(fitted.joint_names), VOLUME_JOINTS),
    )
    model.n_faces = len(faces)
    model.faces = _array(model, faces.ravel(), wp.int32)
    model.region = [
        _array(model, regions[0], wp.int32),
        _array(model, regions[1], wp.int32),
        _array(model, regions[2], float),
    ]
    model.vert_region = [
        _array(model, vert_regions[0], wp.int32),
        _array(model, vert_regions[1], wp.int32),
        _array(model, vert_regions[2], float),
    ]
    model.vert_faces = [
        _array(model, vert_faces[0], wp.int32),
        _array(model, vert_faces[1], wp.int32),
    ]
    by_region = region_vertices(vert_regions, rest_skin, faces, len(fitted.joint_heads))
    model.region_vertices = [
        _array(model, by_region[0], wp.int32),
        _array(model, by_region[1], wp.int32),
        _array(model, by_region[2], float),
    ]
    model.all_vertices = _array(model, np.arange(len(rest_skin), dtype=np.int32), wp.int32)


def muscle_mesh_edges(
    n_muscles: int, n_rings: int, n_around: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The edges of all muscle meshes (`scenes.muscle_mesh.loft_edges` of R = n_rings rings of
    n_around points, muscle m owning rows m P .. m P + P - 1, P = R n_around + 2).

    Returns:
        edges (E, 2) int32 with edges[k, 0] < edges[k, 1]; point_offsets (N + 1,) int32 and
        point_slots (2 E,) int32: point i's slots 2 k + end (end 0: the edge's first point)
        are point_slots[point_offsets[i] : point_offsets[i + 1]], in edge order.
    """
    from scenes.muscle_mesh import loft_edges

    per = n_rings * n_around + 2
    edges = loft_edges(n_rings, n_around, n_muscles)
    ends = edges.ravel()
    order = np.argsort(ends, kind="stable")
    counts = np.bincount(ends, minlength=n_muscles * per)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    return edges.astype(np.int32), offsets, order.astype(np.int32)


def _build_press(model, fitted, params, n_around: int) -> None:
    """Rest-time part of the muscle press: every muscle surface point's skin planes and
    clearance (`press_planes`), the skin's neighbours and each point's nearest skin vertex."""
    import warp as wp
    from scipy.spatial import cKDTree

    from scenes.muscle_mesh import ring_layout, slice_samples, surface_rings

    if not (isinstance(n_around, int) and n_around >= 3):
        raise InputError(f"n_around: expected an integer >= 3, got {n_around!r}")
    theta = 2.0 * np.pi * np.arange(n_around) / n_around
    model.ring_cos = _array(model, np.cos(theta).astype(np.float32), float)
    model.ring_sin = _array(model, np.sin(theta).astype(np.float32), float)
    model.n_around = n_around
    rest_skin = np.asarray(fitted.skin_vertices, dtype=np.float64)
    faces = np.asarray(fitted.skin_faces, dtype=np.int32)
    c = np.asarray(fitted.slice_centres, dtype=np.float64)
    ax = np.asarray(fitted.slice_axes, dtype=np.float64)
    sites = np.asarray(fitted.sites, dtype=np.float64)
    offsets = np.asarray(fitted.site_offsets, dtype=np.int64)
    origins, insertions = sites[offsets[:-1]], sites[offsets[1:] - 1]
    links, t = ring_layout(c, origins, insertions)
    model.n_rings = links.shape[1]
    model.ring_links = _array(model, links.ravel(), wp.int32)
    model.ring_t = _array(model, t.ravel().astype(np.float32), float)
    c, ax = surface_rings(c, ax, origins, insertions, (links, t))
    rings = slice_samples(c, ax, n_around).reshape(model.n_muscles, -1, 3)
    rest = np.concatenate([origins[:, None], rings, insertions[:, None]], axis=1).reshape(-1, 3)
    edges, point_offsets, point_slots = muscle_mesh_edges(model.n_muscles, model.n_rings, n_around)
    model.muscle_edges = _array(model, edges.ravel(), wp.int32)
    model.point_edge_offsets = _array(model, point_offsets, wp.int32)
    model.point_edges = _array(model, point_slots, wp.int32)
    vertices, clearance = press_planes(
        rest, rest_skin, faces, PRESS_PLANES, params.muscle_clearance
    )
    model.n_muscle_points = len(rest)
    model.press_vertices = _array(model, vertices.ravel(), wp.int32)
    offsets, neighbours = vertex_neighbours(faces, len(rest_skin))
    model.neighbours = [_array(model, offsets, wp.int32), _array(model, neighbours, wp.int32)]
    distance, nearest = cKDTree(rest_skin).query(rest)
    model.rest_nearest = _array(model, nearest.astype(np.int32), wp.int32)
    model.rest_distance = _array(model, distance.astype(np.float32), float)
    model.clearance = _array(model, clearance.astype(np.float32), float)


def _build_bone_clearance(model, fitted, params) -> None:
    """Rest-time part of the bone clearance: each skin vertex's bone planes (`bone_planes`)
    and the vertices that have any (`bone_active` None: no clearance)."""
    import warp as wp

    model.bone_active = None
    if params.bone_clearance < 0:
        return
    bones = np.asarray(fitted.bone_vertices, dtype=np.float64)
    offsets = np.asarray(fitted.bone_vertex_offsets, dtype=np.int64)
    chosen = [
        b for b, name in enumerate(fitted.bone_names) if any(k in name for k in CLEARANCE_BONES)
    ]
    if not chosen:
        return
    rows = np.concatenate([np.arange(offsets[b], offsets[b + 1]) for b in chosen])
    tris = np.concatenate(
        [
            fitted.bone_faces[fitted.bone_face_offsets[b] : fitted.bone_face_offsets[b + 1]]
            for b in chosen
        ]
    )
    renumber = np.full(len(bones), -1, dtype=np.int64)
    renumber[rows] = np.arange(len(rows))
    segments = np.repeat(np.asarray(fitted.bone_segments, np.int32), np.diff(offsets))[rows]
    bones, faces = bones[rows], renumber[tris]
    # A skin vertex is held off the bones of the segments that move it: its skinning
    # weights' and its bone anchors'.
    v_count = model.n_vertices
    allowed = np.zeros((v_count, model.n_joints), dtype=bool)
    lbs_w = np.asarray(fitted.lbs_weights)
    rows = np.repeat(np.arange(v_count), lbs_w.shape[1])
    used = lbs_w.ravel() > 0.05
    allowed[rows[used], np.asarray(fitted.lbs_indices).ravel()[used]] = True
    a = model.anchors
    bone_slot = (a.kinds == 0) & (a.weights > 0)
    rows = np.repeat(np.arange(v_count), a.kinds.shape[1]).reshape(a.kinds.shape)
    allowed[rows[bone_slot], a.indices[bone_slot]] = True
    normals, slots, limit = bone_planes(
        np.asarray(fitted.skin_vertices, dtype=np.float64),
        bones,
        faces,
        BONE_PLANES,
        BONE_REACH,
        params.bone_clearance,
        allowed=allowed,
        bone_point_segments=segments,
    )
    active = np.flatnonzero((slots >= 0).any(axis=1)).astype(np.int32)
    if len(active) == 0:
        return
    model.bone_active = _array(model, active, wp.int32)
    model.bone_points = _array(model, bones.astype(np.float32), wp.vec3)
    model.bone_normals = _array(model, normals.astype(np.float32), wp.vec3)
    model.bone_point_segments = _array(model, segments, wp.int32)
    model.bone_slots = _array(model, slots.ravel(), wp.int32)
    model.bone_limit = _array(model, limit.ravel().astype(np.float32), float)


def _skin_weight_of(fitted, points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(N,) the skinning weight of segment segments[i] at the rest skin vertex nearest to
    points[i] (N, 3)."""
    from scipy.spatial import cKDTree

    _, nearest = cKDTree(np.asarray(fitted.skin_vertices)).query(points)
    idx = np.asarray(fitted.lbs_indices)[nearest]
    w = np.asarray(fitted.lbs_weights, dtype=np.float64)[nearest]
    return np.where(idx == np.asarray(segments)[:, None], w, 0.0).sum(axis=1)


def _bone_surface(fitted, spacing: float):
    """Every bone's surface as points (`fitting.surface_samples.surface_points`: its vertices,
    then points on its faces longer than `spacing`, m; the sacrum's faces are 1-3 cm across).
    Returns points (P, 3) m, unit outward normals (P, 3) (area-weighted vertex normals,
    interpolated on the faces) and the bone of each point (P,)."""
    from fitting.surface_samples import points_on_faces, surface_points

    faces = np.asarray(fitted.bone_faces, dtype=np.int64)
    points, bone_of, face, weights = surface_points(
        fitted.bone_vertices, faces, fitted.bone_vertex_offsets, spacing
    )
    normals = area_weighted_normals(np.asarray(fitted.bone_vertices, dtype=np.float64), faces)
    face_normals = points_on_faces(normals, faces, face, weights)
    face_normals /= np.maximum(np.linalg.norm(face_normals, axis=1, keepdims=True), 1e-12)
    return points, np.concatenate([normals, face_normals]), bone_of


def _build_bone_press(model, fitted, params) -> None:
    """Rest-time part of the bone press (`sim.press_kernels.bone_press_tracked`): the points of
    the bones' surfaces (`_bone_surface`) near the rest skin (`BONE_PRESS_DEPTH`), one per
    `BONE_PRESS_SPACING` cell of each bone (`BONE_PRESS_COARSE_SPACING` deeper than
    `BONE_PRESS_FINE_DEPTH`), their segments and clearances. press_points None: off
    (`bone_clearance` < 0)."""
    import warp as wp
    from scipy.spatial import cKDTree

    from fitting.surface_samples import one_per_cell
    from sim.press_kernels import bone_depths

    model.press_points = None
    if params.bone_clearance < 0:
        return
    bones, normals, bone_of = _bone_surface(fitted, BONE_PRESS_SPACING)
    segments = np.asarray(fitted.bone_segments, np.int32)[bone_of]
    deep_bone = np.array(
        [any(key in name for key in BONE_PRESS_DEEP_BONES) for name in fitted.bone_names]
    )
    first = one_per_cell(bones, bone_of, BONE_PRESS_SPACING)
    rest_skin = np.asarray(fitted.skin_vertices, dtype=np.float32)
    skin_faces = np.asarray(fitted.skin_faces, np.int32)
    rest_normals = area_weighted_normals(rest_skin.astype(np.float64), skin_faces)
    mesh = wp.Mesh(
        points=_array(model, rest_skin, wp.vec3),
        indices=_array(model, skin_faces.ravel(), wp.int32),
    )
    dist = wp.empty(len(first), dtype=float, device=model.device)
    wp.launch(
        bone_depths,
        dim=len(first),
        inputs=[
            _array(model, bones[first].astype(np.float32), wp.vec3),
            mesh.id,
            _array(model, rest_normals.astype(np.float32), wp.vec3),
            _array(model, skin_faces.ravel(), wp.int32),
            max(BONE_PRESS_DEPTH, BONE_PRESS_DEEP_DEPTH),
        ],
        outputs=[dist],
        device=model.device,
    )
    depth = dist.numpy().astype(np.float64)
    # Bones outside the rest skin (a fit without `fit_bones_inside`) are left where they are,
    # and so are bones whose skin moves with them (the skull under the face, the middle of a
    # finger): nothing slides there, and the thin skin's faces over them are easily mistaken.
    limit = np.where(deep_bone[bone_of[first]], BONE_PRESS_DEEP_DEPTH, BONE_PRESS_DEPTH)
    near = np.isfinite(depth) & (depth > 0.0) & (depth < limit)
    near &= _skin_weight_of(fitted, bones[first], segments[first]) < BONE_PRESS_RIGID_WEIGHT
    # Deeper than BONE_PRESS_FINE_DEPTH, one point per coarser cell (not for the deep bones,
    # whose points are deep by design).
    coarse = np.flatnonzero(near & (depth > BONE_PRESS_FINE_DEPTH) & ~deep_bone[bone_of[first]])
    if len(coarse):
        kept = np.zeros(len(coarse), dtype=bool)
        kept[
            one_per_cell(
                bones[first[coarse]],
                bone_of[first[coarse]],
                BONE_PRESS_COARSE_SPACING,
                origin=bones.min(axis=0),
            )
        ] = True
        near[coarse[~kept]] = False
    rows = first[near]
    if len(rows) == 0:
        return
    model.press_points = _array(model, bones[rows].astype(np.float32), wp.vec3)
    model.press_all = _array(model, np.ones(len(rows), np.int32), wp.int32)
    model.press_point_normals = _array(model, normals[rows].astype(np.float32), wp.vec3)
    model.press_point_segments = _array(model, segments[rows], wp.int32)
    clearance = np.minimum(depth[near], BONE_PRESS_CLEARANCE).astype(np.float32)
    model.press_point_clearance = _array(model, clearance, float)
    model.press_point_rest_depth = _array(model, depth[near].astype(np.float32), float)
    _, nearest = cKDTree(rest_skin).query(bones[rows])
    model.press_rest_nearest = _array(model, nearest.astype(np.int32), wp.int32)


def _measure_rest(model, fitted, params) -> None:
    """The rest quantities the frame kernels measure: the rest curves (their frames give the
    slices' local coordinates, their ends the twist references), the muscles' rest volumes and
    the joint regions' rest volumes, on a throwaway `DeformData` in the rest pose."""
    import warp as wp

    from sim.deform_data import DeformData
    from sim.deform_frame import launch_action_lines, launch_bulge_factors, launch_region_volumes

    f32 = np.float32
    ms = model.n_muscles * model.n_slices
    rest = DeformData(model)
    eye = np.broadcast_to(np.eye(3), (model.n_joints, 3, 3))
    zero = np.zeros((model.n_joints, 3))
    rest.upload_motion(eye, zero, np.zeros(model.n_joints))
    launch_action_lines(model, rest, twist_share=0.0)
    model.end_t = _array(model, rest.end_t.numpy(), wp.vec3)
    model.end_u = _array(model, rest.end_u.numpy(), wp.vec3)
    model.rest_lengths = _array(model, rest.lengths.numpy(), float)
    rest_points = rest.curve_points.numpy().astype(np.float64)
    rest_frames = rest.curve_frames.numpy().astype(np.float64)
    centres = np.asarray(fitted.slice_centres, dtype=np.float64)
    flat_axes = np.asarray(fitted.slice_axes, dtype=np.float64).reshape(ms, 2, 3)
    local_c = np.linalg.solve(rest_frames, (centres.reshape(ms, 3) - rest_points)[..., None])
    local_a = np.linalg.solve(rest_frames[:, None], flat_axes[..., None])[..., 0]
    model.local_c = _array(model, local_c[..., 0].astype(f32), wp.vec3)
    model.local_a0 = _array(model, local_a[:, 0].astype(f32), wp.vec3)
    model.local_a1 = _array(model, local_a[:, 1].astype(f32), wp.vec3)
    model.rest_volumes = wp.zeros(model.n_muscles, dtype=float, device=model.device)
    launch_bulge_factors(model, rest, 0.0, params.min_area_scale)
    model.rest_volumes = _array(model, rest.volumes.numpy(), float)
    model.rest_region_volumes = wp.zeros(model.n_joints, dtype=float, device=model.device)
    rest_skin = np.asarray(fitted.skin_vertices, dtype=np.float64)
    launch_region_volumes(model, rest, _array(model, rest_skin.astype(f32), wp.vec3))
    model.rest_region_volumes = _array(model, rest.region_volumes.numpy(), float)
