"""A skeleton, digit landmarks and skinning weights for any watertight human scan.

The MakeHuman template carries what a bare scan lacks: the `cmu_mb` joint cubes, the finger
and toe joint cubes and the artist-painted `cmu_mb` weights. `rig_scan` registers it to the
scan and carries them over:

1. frame: unit, up axis and facing from the mesh (`scenes.scan_frame`), the scan converted to
   the canonical frame (Z up, faces -Y, metres; not re-centred);
2. coarse fit: macro shape (gender, age, muscle, weight, height, proportions), rest pose
   (shoulders, elbows, hips: `scenes.template_pose`, posed with the template's own weights),
   scale, heading and placement, by least squares on surface samples with closest-point
   correspondences refreshed `COARSE_ROUNDS` times (point-to-plane both ways);
3. non-rigid registration of every template vertex: closest points both ways, a displacement
   field smoothed by a graph-Laplacian (membrane + bending) term whose stiffness falls over
   `NONRIGID_STIFFNESS`, correspondences with opposed normals or far away dropped;
4. transfer: joint-cube vertices move with the smoothed displacement of the skin around them
   (inverse-distance weights of the nearby body vertices), joints are the means of their cube's
   vertices as MakeHuman places its rig, landmarks the cube centres, and each scan vertex takes
   the weights of its closest point on the registered template (barycentric blend of the
   painted weights, the `LBS_INFLUENCES` largest kept).

Joints that end up outside the scan (thin parts of a coarse mesh) are pulled inside along the
surface normal (`INSIDE_DEPTH_M`) and named in the report. Landmarks are carried as they are:
like the built-in bodies' they include cubes outside the skin (eye targets, the ground) and
fingertip cubes on it.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np

from scenes.template_pose import POSE_BOUNDS, POSE_NAMES

#: Macro variables fitted (race stays MakeHuman's default mix).
FIT_MACROS: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")
#: Template body vertices and scan surface samples used by the coarse fit.
COARSE_SAMPLES = 1500
#: Correspondence refreshes of the coarse fit.
COARSE_ROUNDS = 4
#: Stiffness schedule of the non-rigid registration (dimensionless, per refresh).
NONRIGID_STIFFNESS: tuple[float, ...] = (30.0, 10.0, 10.0, 3.0, 3.0, 1.0, 1.0, 0.5)
#: Share of the bending (Laplacian squared) term beside the membrane term.
BENDING = 4.0
#: Correspondences whose normals differ by more than this are dropped (cosine).
NORMAL_COS_MIN = 0.3
#: Scan points matched back to the template per refresh (at most).
SCAN_SAMPLES = 20000
#: Influences per scan vertex of the transferred weights (the template's vertices have up to 7).
LBS_INFLUENCES = 7
#: Depth below the skin of a joint pulled back inside, metres.
INSIDE_DEPTH_M = 0.003
#: Body vertices whose displacement a joint-cube vertex follows.
CUBE_NEIGHBOURS = 24


class RegistrationError(RuntimeError):
    """Numerical trouble while registering the template (the CLI exits with status 3)."""


@functools.lru_cache(maxsize=8)
def template_surface(pose: str = "A") -> np.ndarray:
    """(13380, 3) canonical-metre body vertices of the default template in one of
    `scenes.template_pose.DETECT_POSES`."""
    from scenes import makehuman as mh
    from scenes.template_pose import DETECT_POSES, pose_points, template_rig, to_canonical

    asset = mh.load_asset()
    pts = to_canonical(mh.morph_vertices(asset))
    heads = to_canonical(mh.rig_heads_tails(asset, mh.morph_vertices(asset))[0])
    rig = template_rig()
    nb = rig.body_count
    angles = DETECT_POSES[pose]
    out = pose_points(pts[:nb], rig.weights[:nb], heads, angles)
    out.setflags(write=False)
    return out


@dataclass
class RigReport:
    """What `rig_scan` found and how long it took.

    Attributes:
        frame: one line from `ScanFrame.describe`.
        scan_frame: the `scenes.scan_frame.ScanFrame` itself (None before detection).
        macros: fitted macro values.
        pose: fitted pose angles, degrees.
        coarse_rms_m / final_rms_m: RMS scan-to-template distance after each stage, metres.
        joints_pulled_inside: joints or landmarks moved back inside the skin.
        seconds: per stage.
    """

    frame: str = ""
    scan_frame: object = None
    macros: dict[str, float] = field(default_factory=dict)
    pose: dict[str, float] = field(default_factory=dict)
    coarse_rms_m: float = 0.0
    final_rms_m: float = 0.0
    joints_pulled_inside: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)

    def lines(self) -> list[str]:
        macros = " ".join(f"{k}={v:.2f}" for k, v in self.macros.items())
        pose = " ".join(f"{k}={v:+.0f}" for k, v in self.pose.items())
        out = [
            f"scan frame: {self.frame}",
            f"template macros: {macros}",
            f"template pose (deg from MakeHuman's A-pose): {pose}",
            f"template to scan RMS: coarse {1000 * self.coarse_rms_m:.1f} mm, "
            f"registered {1000 * self.final_rms_m:.1f} mm",
            "autorig seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in self.seconds.items()),
        ]
        if self.joints_pulled_inside:
            out.append("pulled inside the skin: " + ", ".join(self.joints_pulled_inside))
        return out


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals of an outward mesh."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    fn = np.cross(b - a, c - a)
    n = np.zeros_like(vertices)
    for i in range(3):
        np.add.at(n, faces[:, i], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)


def heading(yaw: float) -> np.ndarray:
    """(3, 3) rotation by `yaw` radians about the vertical (canonical Z)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _Coarse:
    """The coarse fit's template: sample rows (body vertices and the joint-cube vertices the
    rig heads need), their per-target offsets, and the parameter vector's layout: the
    `FIT_MACROS`, the `POSE_NAMES` angles, scale, heading (yaw) and translation (3)."""

    def __init__(self, scan_v: np.ndarray, scan_f: np.ndarray):
        from scenes import makehuman as mh
        from scenes.scan_frame import surface_samples
        from scenes.template_pose import template_rig

        self.asset = asset = mh.load_asset()
        rig = template_rig()
        nb = rig.body_count
        rng = np.random.default_rng(0)
        body_rows = np.sort(rng.choice(nb, size=min(COARSE_SAMPLES, nb), replace=False))
        head_rows = np.unique(asset.rig_head_vertices)
        self.rows = np.concatenate([body_rows, head_rows])
        self.n_body = len(body_rows)
        # Head CSR remapped to positions in self.rows.
        pos = {int(r): i for i, r in enumerate(self.rows[self.n_body :])}
        self.head_idx = np.array([self.n_body + pos[int(r)] for r in asset.rig_head_vertices])
        self.head_ptr = asset.rig_head_ptr
        # Dense per-target offsets of the sample rows, MakeHuman frame dm: (T, S, 3).
        where = np.full(len(asset.base_vertices), -1)
        where[self.rows] = np.arange(len(self.rows))
        deltas = np.zeros((len(asset.target_names), len(self.rows), 3), dtype=np.float64)
        for t in range(len(asset.target_names)):
            s, e = asset.target_ptr[t], asset.target_ptr[t + 1]
            rows = where[asset.target_vertex[s:e].astype(np.int64)]
            keep = rows >= 0
            deltas[t, rows[keep]] = asset.target_delta[:, s:e][:, keep].T / 1000.0
        self.deltas = deltas.reshape(len(asset.target_names), -1).astype(np.float32)
        self.base = asset.base_vertices[self.rows]
        self.weights = rig.weights[self.rows]
        self.faces_all = rig.faces
        self._morphed: tuple | None = None
        self._posed: tuple | None = None
        self.scan_samples = surface_samples(scan_v, scan_f, COARSE_SAMPLES, seed=1)

    def template(self, x: np.ndarray) -> np.ndarray:
        """(S, 3) canonical metres of the sample rows for parameter vector `x`.

        The morphed rows and the posed rows are kept for the last macros / pose seen: most
        finite-difference steps change only the pose, or only scale, heading and placement.
        """
        from scenes import makehuman as mh
        from scenes.template_pose import pose_points, to_canonical

        macros, angles, scale, yaw, shift = self.unpack(x)
        nm, npose = len(FIT_MACROS), len(POSE_NAMES)
        key_m, key_p = x[:nm].tobytes(), x[: nm + npose].tobytes()
        if self._morphed is None or self._morphed[0] != key_m:
            tw = mh.target_weights(self.asset, macros)
            offsets = (tw.astype(np.float32) @ self.deltas).astype(np.float64)
            pts = to_canonical(self.base + offsets.reshape(-1, 3))
            heads = np.add.reduceat(pts[self.head_idx], self.head_ptr[:-1], axis=0)
            heads /= np.diff(self.head_ptr)[:, None]
            self._morphed = (key_m, pts, heads)
        if self._posed is None or self._posed[0] != key_p:
            _, pts, heads = self._morphed
            self._posed = (key_p, pose_points(pts, self.weights, heads, angles))
        return scale * self._posed[1] @ heading(yaw).T + shift

    @staticmethod
    def unpack(x: np.ndarray):
        nm, npose = len(FIT_MACROS), len(POSE_NAMES)
        macros = dict(zip(FIT_MACROS, x[:nm], strict=True))
        angles = dict(zip(POSE_NAMES, x[nm : nm + npose], strict=True))
        scale, yaw = x[nm + npose], x[nm + npose + 1]
        return macros, angles, float(scale), float(yaw), x[nm + npose + 2 :]


def full_template(macros: dict, angles: dict) -> tuple[np.ndarray, np.ndarray]:
    """All rows (body + joint cubes) of the template for `macros` and pose `angles`,
    canonical metres (unshifted), and the (31, 3) rest heads before posing."""
    from scenes import makehuman as mh
    from scenes.template_pose import pose_points, template_rig, to_canonical

    asset = mh.load_asset()
    morphed = to_canonical(mh.morph_vertices(asset, macros))
    heads = mh.rig_heads_tails(asset, morphed)[0]
    return pose_points(morphed, template_rig().weights, heads, angles), heads


def coarse_fit(scan_v: np.ndarray, scan_f: np.ndarray, pose: str) -> tuple[np.ndarray, _Coarse]:
    """Macro shape, pose, scale, heading and placement of the template closest to the scan.

    `scan_v` (V, 3) canonical metres, `scan_f` (F, 3) outward. The pose parameters start at
    `pose`, a name in `scenes.template_pose.DETECT_POSES`. Returns the parameter vector and
    the `_Coarse` problem (`_Coarse.unpack` reads the vector).
    """
    from scipy.optimize import least_squares
    from scipy.spatial import cKDTree

    from scenes import makehuman as mh
    from scenes.closest_kernels import ClosestPoints
    from scenes.scan_frame import surface_samples
    from scenes.template_pose import DETECT_POSES, template_rig

    co = _Coarse(scan_v, scan_f)
    x0_angles = [DETECT_POSES[pose].get(n, 0.0) for n in POSE_NAMES]
    x = np.array([mh.MACRO_DEFAULTS[m] for m in FIT_MACROS] + x0_angles + [1.0, 0.0, 0, 0, 0])
    lo = [0.0, mh.ADULT_AGE_MIN, 0.0, 0.0, 0.0, 0.0] + [POSE_BOUNDS[n][0] for n in POSE_NAMES]
    hi = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0] + [POSE_BOUNDS[n][1] for n in POSE_NAMES]
    lo += [0.5, -0.5, -np.inf, -np.inf, -np.inf]
    hi += [2.0, 0.5, np.inf, np.inf, np.inf]
    # Initial scale, placement: heights and trunk centres matched.
    t0 = co.template(x)[: co.n_body]
    h_scan = scan_v[:, 2].max() - scan_v[:, 2].min()
    h_tmpl = t0[:, 2].max() - t0[:, 2].min()
    x[-5] = h_scan / h_tmpl

    def trunk(p):
        z0, z1 = p[:, 2].min(), p[:, 2].max()
        band = (p[:, 2] > z0 + 0.3 * (z1 - z0)) & (p[:, 2] < z0 + 0.6 * (z1 - z0))
        return np.array([*np.median(p[band, :2], axis=0), z0])

    macros0, angles0, scale0, _, _ = co.unpack(x)
    full0 = scale0 * full_template(macros0, angles0)[0][: template_rig().body_count]
    x[-3:] = trunk(co.scan_samples) - trunk(surface_samples(full0, co.faces_all, COARSE_SAMPLES))
    scan_cp = ClosestPoints(scan_v, scan_f)
    scan_n = vertex_normals(scan_v, scan_f)
    samples = co.scan_samples
    sf, _, _ = scan_cp.query(samples)
    sample_n = scan_n[scan_f[sf]].mean(axis=1)
    sample_n /= np.maximum(np.linalg.norm(sample_n, axis=1, keepdims=True), 1e-20)
    x_scale = np.array([0.3] * 6 + [0.3] * len(POSE_NAMES) + [0.1, 0.1, 0.05, 0.05, 0.05])
    for rnd in range(COARSE_ROUNDS):
        t = co.template(x)[: co.n_body]
        face, _, target = scan_cp.query(t)
        tn = scan_n[scan_f[face]].mean(axis=1)
        _, near = cKDTree(t).query(samples)
        # Wrong-side matches (arm to torso) are weak in the first round and dropped later.
        limit = 0.15 if rnd == 0 else 0.06
        keep_a = np.linalg.norm(t - target, axis=1) < limit
        keep_b = np.linalg.norm(t[near] - samples, axis=1) < limit

        def residual(xv, target=target, tn=tn, near=near, keep_a=keep_a, keep_b=keep_b):
            p = co.template(xv)[: co.n_body]
            ra = np.einsum("ij,ij->i", p - target, tn)[keep_a]
            pa = 0.2 * (p - target)[keep_a].ravel()
            rb = np.einsum("ij,ij->i", p[near] - samples, sample_n)[keep_b]
            pb = 0.2 * (p[near] - samples)[keep_b].ravel()
            return np.concatenate([ra, pa, rb, pb]) / np.sqrt(len(ra) + len(rb))

        sol = least_squares(
            residual, x, bounds=(lo, hi), x_scale=x_scale, max_nfev=25, diff_step=1e-3
        )
        x = sol.x
    return x, co


def _laplacian(n: int, faces: np.ndarray):
    import scipy.sparse as sp

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    adj = (adj + adj.T).tocsr()
    deg = np.asarray(adj.sum(axis=1)).ravel()
    return (sp.diags(deg) - adj).tocsr()


def nonrigid(
    x0: np.ndarray, faces: np.ndarray, scan_v: np.ndarray, scan_f: np.ndarray
) -> np.ndarray:
    """Registered template body vertices (V, 3): `x0` (V, 3) moved onto the scan.

    Energy per refresh: sum_i w_i |x_i - c_i|^2 over closest-point pairs (both ways) plus
    k (d^T L d + BENDING d^T L^T L d) for the displacement d = x - x0, L the graph
    Laplacian of the template, k from `NONRIGID_STIFFNESS` (scaled by
    the mean number of pairs per vertex so it does not depend on the scan's resolution).
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu
    from scipy.spatial import cKDTree

    from scenes.closest_kernels import ClosestPoints

    n = len(x0)
    lap = _laplacian(n, faces)
    reg_base = (lap + BENDING * (lap.T @ lap)).tocsc()
    scan_cp = ClosestPoints(scan_v, scan_f)
    scan_n = vertex_normals(scan_v, scan_f)
    step = max(1, len(scan_v) // SCAN_SAMPLES)
    scan_pts, scan_pn = scan_v[::step], scan_n[::step]
    x = x0.copy()
    for k in NONRIGID_STIFFNESS:
        xn = vertex_normals(x, faces)
        face, _, target = scan_cp.query(x)
        tn = scan_n[scan_f[face]].mean(axis=1)
        dist_a = np.linalg.norm(x - target, axis=1)
        limit = max(0.02, 4.0 * float(np.median(dist_a)))
        ok_a = (np.einsum("ij,ij->i", xn, tn) > NORMAL_COS_MIN) & (dist_a < limit)
        _, near = cKDTree(x).query(scan_pts)
        dist_b = np.linalg.norm(x[near] - scan_pts, axis=1)
        ok_b = (np.einsum("ij,ij->i", xn[near], scan_pn) > NORMAL_COS_MIN) & (dist_b < limit)
        # Scan-to-template pairs weigh as much in all as template-to-scan ones.
        scale_b = n / max(1, int(ok_b.sum()))
        w = ok_a + scale_b * np.bincount(near[ok_b], minlength=n)
        rhs = target * ok_a[:, None] + scale_b * np.stack(
            [np.bincount(near[ok_b], scan_pts[ok_b, a], minlength=n) for a in range(3)], axis=1
        )
        stiffness = k * max(float(w.mean()), 1e-6)
        solve = splu((sp.diags(w) + stiffness * reg_base).tocsc())
        d = np.stack([solve.solve(rhs[:, i] - w * x0[:, i]) for i in range(3)], axis=1)
        x = x0 + d
    return x


def cube_follow_weights(body: np.ndarray, cubes: np.ndarray):
    """Rows and weights (C, K) by which joint-cube vertices (C, 3) follow the displacement of
    the body vertices (V, 3): inverse fourth power of the distance over the `CUBE_NEIGHBOURS`
    nearest, so a joint keeps its place within the limb's cross-section."""
    from scipy.spatial import cKDTree

    d, idx = cKDTree(body).query(cubes, k=CUBE_NEIGHBOURS)
    w = 1.0 / np.maximum(d, 1e-6) ** 4
    return idx, w / w.sum(axis=1, keepdims=True)


def transfer_weights(
    reg_v: np.ndarray, faces: np.ndarray, dense: np.ndarray, scan_v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Skinning weights of scan vertices (V, 3) from their closest points on the registered
    template (`reg_v`, `faces`, per-vertex `dense` (T, 31) weights): (V, K) int32 joint
    indices and (V, K) float32 weights, K = `LBS_INFLUENCES`, rows sorted, summing to 1."""
    from scenes.closest_kernels import ClosestPoints

    face, bary, _ = ClosestPoints(reg_v, faces).query(scan_v)
    tri = faces[face]
    w = np.einsum("vk,vkj->vj", bary, dense[tri])
    k = LBS_INFLUENCES
    idx = np.argsort(-w, axis=1, kind="stable")[:, :k]
    top = np.take_along_axis(w, idx, axis=1)
    top = np.maximum(top, 0.0)
    top /= np.maximum(top.sum(axis=1, keepdims=True), 1e-12)
    return idx.astype(np.int32), top.astype(np.float32)


def pull_inside(
    scan_v: np.ndarray, scan_f: np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Points (P, 3) outside the skin (or closer than `INSIDE_DEPTH_M` to it from outside)
    moved to `INSIDE_DEPTH_M` below their closest skin point; returns (points, moved mask)."""
    from scenes.closest_kernels import ClosestPoints
    from scenes.inside import signed_distance

    sd = signed_distance(scan_v, scan_f, points)
    moved = ~(sd < 0.0)
    if not moved.any():
        return points, moved
    face, _, closest = ClosestPoints(scan_v, scan_f).query(points[moved])
    a, b, c = (scan_v[scan_f[face, i]] for i in range(3))
    fn = np.cross(b - a, c - a)
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
    out = points.copy()
    out[moved] = closest - INSIDE_DEPTH_M * fn
    return out, moved


def rig_scan(
    vertices: np.ndarray,
    faces: np.ndarray,
    where: str,
    unit: str | float | None = None,
    up: str | None = None,
    name: str = "scan",
):
    """A `scenes.body.Body` with skeleton, landmarks and transferred weights for a scan.

    `vertices` (V, 3) in the file's unit and axes, `faces` (F, 3) outward, closed (checked by
    the caller: `scenes.body.check_skin`). `unit` / `up` override the detection
    (`scenes.scan_frame.detect_frame`). Returns (Body, RigReport). Raises SkinError for a mesh
    that is not a plausible person in a rest pose.
    """
    from threadpoolctl import threadpool_limits

    # The work is many small matrix products and solves: BLAS threads only contend for cores.
    with threadpool_limits(limits=1):
        return _rig_scan(vertices, faces, where, unit, up, name)


def _rig_scan(vertices, faces, where, unit, up, name):
    from scenes import makehuman as mh
    from scenes.body import Body
    from scenes.scan_frame import detect_frame
    from scenes.skeleton import JOINT_NAMES, JOINT_PARENTS, Skeleton
    from scenes.template_pose import template_rig

    report = RigReport()
    t = time.perf_counter()
    frame = detect_frame(vertices, faces, where, unit=unit, up=up)
    scan_v = frame.to_canonical(vertices)
    report.frame = frame.describe()
    report.scan_frame = frame
    report.seconds["frame"] = time.perf_counter() - t

    t = time.perf_counter()
    x, co = coarse_fit(scan_v, faces, frame.pose)
    macros, angles, scale, yaw, shift = co.unpack(x)
    report.macros = {k: float(v) for k, v in macros.items()}
    report.pose = {k: float(np.degrees(v)) for k, v in angles.items()}
    posed, _ = full_template(macros, angles)
    posed = scale * posed @ heading(yaw).T + shift
    rig = template_rig()
    nb = rig.body_count
    report.coarse_rms_m = _rms_to(scan_v, faces, posed[:nb])
    report.seconds["coarse"] = time.perf_counter() - t

    t = time.perf_counter()
    reg = nonrigid(posed[:nb], rig.faces, scan_v, faces)
    report.final_rms_m = _rms_to(scan_v, faces, reg)
    idx, w = cube_follow_weights(posed[:nb], posed[nb:])
    moved = posed.copy()
    moved[:nb] = reg
    moved[nb:] += np.einsum("ck,cka->ca", w, (reg - posed[:nb])[idx])
    if not np.all(np.isfinite(moved)):
        raise RegistrationError(
            f"{where}: the template registration diverged (non-finite positions after the "
            f"{'coarse' if not np.all(np.isfinite(posed)) else 'non-rigid'} fit)"
        )
    report.seconds["register"] = time.perf_counter() - t

    t = time.perf_counter()
    asset = mh.load_asset()
    heads, tails = mh.rig_heads_tails(asset, moved)
    landmarks = {g: moved[rows].mean(axis=0) for g, rows in asset.joint_groups.items()}
    heads, was_moved = pull_inside(scan_v, faces, heads)
    report.joints_pulled_inside = [JOINT_NAMES[i] for i in np.flatnonzero(was_moved)]
    skeleton = Skeleton(JOINT_NAMES, np.array(JOINT_PARENTS), heads, tails)
    l_idx, l_w = transfer_weights(reg, rig.faces, rig.weights[:nb], scan_v)
    report.seconds["transfer"] = time.perf_counter() - t
    body = Body(
        name=name,
        vertices=scan_v,
        faces=np.asarray(faces, dtype=np.int32),
        skeleton=skeleton,
        lbs_indices=l_idx,
        lbs_weights=l_w,
        macros={},
        source=where,
        landmarks=landmarks,
        lbs_painted=True,
    )
    return body, report


def _rms_to(scan_v: np.ndarray, scan_f: np.ndarray, points: np.ndarray) -> float:
    from scenes.closest_kernels import ClosestPoints

    _, _, c = ClosestPoints(scan_v, scan_f).query(points)
    return float(np.sqrt(np.mean(np.sum((points - c) ** 2, axis=1))))
