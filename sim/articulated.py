"""The fitted skeleton as a MuJoCo articulated body, built with `mujoco.MjSpec`.

One body per skeleton segment; segment i moves with joint i. Conventions:

- **Body frames.** Body i's origin is joint i's head. At rest its orientation `rest_rotations[i]`
  has the local **z axis along the bone** (tail - head); local x is the subject's forward
  direction (-Y) with its component along the bone removed, or the subject's left (+X) for bones
  that point forward or backward (|z . Y| > 0.9); y = z x x. A segment shorter than 1 mm
  (no direction) takes its parent's rest orientation (the root: the world axes); the frames
  are `scenes.skeleton.segment_rest_rotations`, shared with the USD stage.
- **Joints.** A free joint at the root, ball joints elsewhere; qpos = 0 rotation is the rest pose.
  Ball-joint limits (a cone: the rotation angle away from rest) come from the generic model's
  joint ranges where they map (`GENERIC_LIMIT_JOINTS`): the largest magnitude among the mapped
  hinge ranges, read from the installed MyoFullBody MJCF with MuJoCo. LowerBack takes the
  lumbar master coordinates (flex_extension, lat_bending, axial_rotation: MyoFullBody couples
  its other lumbar joints to them by equality constraints). Segments with no counterpart
  (LHipJoint/RHipJoint, Spine, Spine1, neck, head, fingers, thumbs) are unlimited. The limits
  act in the tracked drive only; kinematic playback does not enforce them.
- **Mass and inertia** (density 1000 kg/m^3 by default) come from the closed skin volume split
  between segments: the skin is voxelised (voxel centres inside the mesh by the winding number
  of a vertical ray, counted with NumPy from the triangles each column crosses), and every inside
  voxel is shared between segments by the LBS weights of its nearest skin vertices
  (inverse-distance weighted over the 4 nearest). Masses, centres of mass and inertia tensors
  (point masses plus each voxel's own cube inertia) follow from those shares, so the total mass
  equals density x voxelised volume, which matches the mesh's divergence-theorem volume within
  a fraction of a percent at 1 cm voxels (`ArticulatedBody.skin_volume`, `voxel_volume`). A
  segment left with less than `MIN_SEGMENT_MASS` gets that mass as a 1 cm sphere.
- **Collision geoms.** One capsule per segment fitted to the skin vertices it owns (argmax LBS
  weight): axis = principal direction of those vertices, centred at their mean, radius = median
  distance from that axis, ends at the 2nd/98th percentile along it (less the radius). Segments
  owning fewer than `MIN_GEOM_VERTICES` vertices get no geom; a zero-length segment gets its
  parent's frame and, like any other, a capsule only from the skin it owns. The radius is then
  reduced, if needed, so that the capsule stays inside the bounding box of its vertices (world
  axes, rest pose): a foot's capsule stops at the sole. A finite floor plane at z = 0.
- **Collision filtering** (MJCF ``<exclude>`` pairs). Contacts are excluded between bodies at
  most two steps apart in the tree (parent/child, grandparent, siblings at a joint), between
  segments whose owned skin regions share a mesh edge (the neck and the clavicles, the two
  thighs at the crotch, the upper arm and the chest), and between any pair whose capsules are
  within `REST_CONTACT_MARGIN` of each other in the rest pose. Other pairs (the two shins, a
  hand and a thigh) collide. `self_collision=False` keeps only contacts with the floor
  (segment geoms contype 1, conaffinity 0; the floor 1/1).

`save_mjcf(path)` writes MJCF that `mujoco.MjModel.from_xml_path` loads and MuJoCo's viewer opens.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from scenes.atomic import write_text_atomic
from scenes.errors import SkinError
from scenes.frames import quat_xyzw_to_wxyz
from scenes.mesh_volume import mesh_volume
from scenes.skeleton import Skeleton, segment_rest_rotations

if TYPE_CHECKING:
    import mujoco

#: Skin density, kg/m^3.
DEFAULT_DENSITY = 1000.0
#: Voxel edge for the mass split, metres.
DEFAULT_VOXEL_SIZE = 0.01
#: Mass given to a segment that owns (almost) no skin volume, kg.
MIN_SEGMENT_MASS = 0.01
#: A segment owning fewer skin vertices than this gets no collision geom.
MIN_GEOM_VERTICES = 8
#: Smallest capsule radius, metres.
MIN_CAPSULE_RADIUS = 0.005
#: Capsules closer than this in the rest pose never collide, metres.
REST_CONTACT_MARGIN = 0.01
#: Nearest skin vertices whose LBS weights share out one interior voxel.
VOXEL_NEIGHBOURS = 4

#: Our joint -> generic-model (MyoFullBody) joints whose ranges bound its ball-joint cone.
#: "{s}" is the generic model's side suffix (l / r).
GENERIC_LIMIT_JOINTS: dict[str, tuple[str, ...]] = {
    "{S}UpLeg": ("hip_flexion_{s}", "hip_adduction_{s}", "hip_rotation_{s}"),
    "{S}Leg": ("knee_angle_{s}",),
    "{S}Foot": ("ankle_angle_{s}", "subtalar_angle_{s}"),
    "{S}ToeBase": ("mtp_angle_{s}",),
    "{S}Shoulder": ("sternoclavicular_r2_{s}", "sternoclavicular_r3_{s}"),
    "{S}Arm": ("elv_angle_{s}", "shoulder_elv_{s}", "shoulder1_r2_{s}", "shoulder_rot_{s}"),
    "{S}ForeArm": ("elbow_flex_{s}", "pro_sup_{s}"),
    "{S}Hand": ("deviation_{s}", "flexion_{s}"),
    "LowerBack": ("flex_extension", "lat_bending", "axial_rotation"),
}


@dataclass(frozen=True, eq=False)
class ArticulatedBody:
    """Everything needed to build the MuJoCo model of a skeleton inside its skin.

    Attributes:
        skeleton: the rest skeleton (canonical frame, metres), J joints.
        rest_rotations: (J, 3, 3) world orientation of each body frame at rest (z along bone).
        masses: (J,) kg.
        coms: (J, 3) centre of mass in the body frame, metres.
        inertias: (J, 3, 3) inertia tensor about the centre of mass in the body frame, kg m^2.
        capsule_ends: (J, 2, 3) capsule axis end points in the body frame, metres.
        capsule_radii: (J,) metres; 0 where the segment has no geom.
        limits: (J,) ball-joint cone angle in radians, `inf` where unlimited (and for the root).
        skin_volume: closed-skin volume by the divergence theorem, m^3.
        voxel_volume: volume of the inside voxels (what the masses add up to), m^3.
        density: kg/m^3.
        self_collision: whether non-neighbouring segments collide with each other.
        excluded_pairs: body-name pairs whose contacts are excluded.
        name: model name.
    """

    skeleton: Skeleton
    rest_rotations: np.ndarray
    masses: np.ndarray
    coms: np.ndarray
    inertias: np.ndarray
    capsule_ends: np.ndarray
    capsule_radii: np.ndarray
    limits: np.ndarray
    skin_volume: float
    voxel_volume: float
    density: float
    self_collision: bool
    excluded_pairs: tuple[tuple[str, str], ...]
    name: str = "anatomorph"

    @property
    def names(self) -> tuple[str, ...]:
        """Segment (= body = joint) names, skeleton order."""
        return self.skeleton.names

    @property
    def rest_quats_wxyz(self) -> np.ndarray:
        """(J, 4) rest body orientations, MuJoCo order."""
        return matrices_to_quats_wxyz(self.rest_rotations)

    def local_offsets(self) -> np.ndarray:
        """(J, 3) each body's origin in its parent's body frame (the root: in the world), m."""
        sk = self.skeleton
        out = sk.heads.copy()
        child = sk.parents >= 0
        par = sk.parents[child]
        out[child] = np.einsum(
            "jba,jb->ja", self.rest_rotations[par], sk.heads[child] - sk.heads[par]
        )
        return out

    def local_rotations(self) -> np.ndarray:
        """(J, 3, 3) each body's rest orientation relative to its parent's (root: world)."""
        out = self.rest_rotations.copy()
        child = self.skeleton.parents >= 0
        par = self.skeleton.parents[child]
        out[child] = np.swapaxes(self.rest_rotations[par], -1, -2) @ self.rest_rotations[child]
        return out

    def make_spec(self) -> mujoco.MjSpec:
        """A fresh `mujoco.MjSpec` of the articulated body with its floor (not compiled)."""
        return _build_spec(self)

    def compile(self) -> mujoco.MjModel:
        """The compiled `mujoco.MjModel`."""
        return self.make_spec().compile()

    def save_mjcf(self, path: str | Path) -> Path:
        """Write the model as MJCF to `path` (atomically) and return the path.

        The file is checked by loading it back with `mujoco.MjModel.from_xml_string`; masses and
        body count must survive the round trip.
        """
        import mujoco

        spec = self.make_spec()
        model = spec.compile()
        xml = spec.to_xml()
        check = mujoco.MjModel.from_xml_string(xml)
        if check.nbody != model.nbody or not np.allclose(
            check.body_mass, model.body_mass, rtol=1e-4, atol=1e-9
        ):
            raise RuntimeError("the MJCF written by MjSpec.to_xml does not reload the same model")
        # marks the file as ours (sim.app.commands.outputs), inside the <mujoco> element
        head, sep, rest = xml.partition(">")
        return write_text_atomic(path, f"{head}{sep}\n  <!-- written by anatomorph -->{rest}")


# -- rotations -----------------------------------------------------------------------------------


def matrices_to_quats_wxyz(rotations: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices to (..., 4) unit quaternions, MuJoCo order, w >= 0."""
    from scipy.spatial.transform import Rotation

    rotations = np.asarray(rotations, dtype=np.float64)
    flat = rotations.reshape(-1, 3, 3)
    q = Rotation.from_matrix(flat).as_quat(canonical=True)  # x, y, z, w
    return quat_xyzw_to_wxyz(q).reshape(*rotations.shape[:-2], 4)


# -- skin volume and its split -------------------------------------------------------------------


def inside_voxel_centres(vertices: np.ndarray, faces: np.ndarray, voxel: float) -> np.ndarray:
    """(N, 3) centres of the cubic voxels (edge `voxel`, m) whose centre is inside the mesh.

    For every grid column (x, y) the triangles crossing its vertical line are found from their
    bounding boxes; each crossing adds +1 (entering, triangle facing down) or -1 (leaving) to the
    winding number of every voxel centre above it; inside = winding number > 0. The grid origin
    is offset by an odd fraction of a voxel so that columns do not pass exactly through mesh
    edges or vertices of symmetric meshes (such a hit would count one crossing twice).
    """
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[np.asarray(faces, dtype=np.int64)]
    jitter = voxel * np.array([0.0731, 0.0419, 0.0])  # breaks ties with symmetric vertices
    lo = v.min(axis=0) - voxel + jitter
    n = np.ceil((v.max(axis=0) - lo) / voxel).astype(np.int64) + 2
    tmin, tmax = tri.min(axis=1), tri.max(axis=1)
    i0 = np.ceil((tmin[:, :2] - lo[:2]) / voxel - 0.5).astype(np.int64)
    i1 = np.floor((tmax[:, :2] - lo[:2]) / voxel - 0.5).astype(np.int64)
    span = np.clip(i1 - i0 + 1, 0, None)
    counts = span[:, 0] * span[:, 1]
    t = np.repeat(np.arange(len(tri)), counts)
    k = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    ix = i0[t, 0] + k // span[t, 1]
    iy = i0[t, 1] + k % span[t, 1]
    px = lo[0] + (ix + 0.5) * voxel
    py = lo[1] + (iy + 0.5) * voxel
    a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    w0 = (b[:, 0] - px) * (c[:, 1] - py) - (b[:, 1] - py) * (c[:, 0] - px)
    w1 = (c[:, 0] - px) * (a[:, 1] - py) - (c[:, 1] - py) * (a[:, 0] - px)
    w2 = area - w0 - w1
    sign = np.sign(area)
    hit = (area != 0) & (w0 * sign >= 0) & (w1 * sign >= 0) & (w2 * sign >= 0)
    w0, w1, w2, area = w0[hit], w1[hit], w2[hit], area[hit]
    z = (w0 * a[hit, 2] + w1 * b[hit, 2] + w2 * c[hit, 2]) / area
    # Counter-clockwise seen from +z (area > 0) means the outward normal points up: leaving.
    step = np.where(area > 0, -1, 1)
    kz = np.clip(np.ceil((z - lo[2]) / voxel - 0.5).astype(np.int64), 0, n[2])
    col = ix[hit] * n[1] + iy[hit]
    diff = np.zeros(n[0] * n[1] * (n[2] + 1), dtype=np.int64)
    np.add.at(diff, col * (n[2] + 1) + kz, step)
    winding = np.cumsum(diff.reshape(n[0] * n[1], n[2] + 1), axis=1)[:, : n[2]]
    cols, kk = np.nonzero(winding > 0)
    return np.column_stack(
        [
            lo[0] + (cols // n[1] + 0.5) * voxel,
            lo[1] + (cols % n[1] + 0.5) * voxel,
            lo[2] + (kk + 0.5) * voxel,
        ]
    )


def split_skin_volume(
    vertices: np.ndarray,
    faces: np.ndarray,
    lbs_dense: np.ndarray,
    density: float = DEFAULT_DENSITY,
    voxel: float = DEFAULT_VOXEL_SIZE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Masses (J,) kg, centres of mass (J, 3) world m, inertia tensors about them (J, 3, 3)
    world kg m^2, and the inside-voxel volume (m^3) of the skin split by LBS weights.

    `lbs_dense` is (V, J) with rows summing to 1. See the module docstring for the method.
    """
    from scipy.spatial import cKDTree

    centres = inside_voxel_centres(vertices, faces, voxel)
    if len(centres) == 0:
        raise SkinError("the skin mesh encloses no volume at this voxel size")
    dist, idx = cKDTree(vertices).query(centres, k=VOXEL_NEIGHBOURS)
    inv = 1.0 / np.maximum(dist, 1e-9)
    inv /= inv.sum(axis=1, keepdims=True)
    share = np.einsum("nk,nkj->nj", inv, np.asarray(lbs_dense, dtype=np.float64)[idx])
    cell_mass = density * voxel**3
    mass = cell_mass * share.sum(axis=0)
    first = cell_mass * share.T @ centres
    second = cell_mass * np.einsum("nj,na,nb->jab", share, centres, centres)
    safe = np.maximum(mass, 1e-12)
    com = first / safe[:, None]
    # Second moment about the centre of mass, then inertia = tr(S) I - S, plus each voxel's
    # own cube inertia m h^2 / 6 on every axis.
    central = second - mass[:, None, None] * np.einsum("ja,jb->jab", com, com)
    eye = np.eye(3)
    inertia = np.trace(central, axis1=1, axis2=2)[:, None, None] * eye - central
    inertia += (mass * voxel**2 / 6.0)[:, None, None] * eye
    return mass, com, inertia, float(len(centres) * voxel**3)


# -- collision capsules --------------------------------------------------------------------------


def fit_capsules(
    skeleton: Skeleton, rest_rotations: np.ndarray, vertices: np.ndarray, owner: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Capsules (J, 2, 3) end points in body frames and radii (J,) from owned skin vertices.

    `owner` (V,) is each vertex's segment (argmax LBS weight). Radius 0 = no geom.
    """
    count = len(skeleton.names)
    ends = np.zeros((count, 2, 3))
    radii = np.zeros(count)
    order = np.argsort(owner, kind="stable")
    bounds = np.searchsorted(owner[order], np.arange(count + 1))
    for j in range(count):
        own = vertices[order[bounds[j] : bounds[j + 1]]]
        if len(own) < MIN_GEOM_VERTICES:
            continue
        centre = own.mean(axis=0)
        _, _, vt = np.linalg.svd(own - centre, full_matrices=False)
        axis = vt[0]
        along = (own - centre) @ axis
        radial = np.linalg.norm(own - centre - along[:, None] * axis, axis=1)
        radius = float(np.median(radial))
        t_lo, t_hi = np.percentile(along, [2.0, 98.0])
        half = max(0.5 * (t_hi - t_lo) - radius, 0.0)
        mid = centre + 0.5 * (t_lo + t_hi) * axis
        pts = np.stack([mid - half * axis, mid + half * axis])
        # Keep the capsule inside the owned vertices' bounding box (a foot's capsule then
        # stops at the sole instead of reaching through the floor at rest).
        room = np.concatenate(
            [pts.min(axis=0) - own.min(axis=0), own.max(axis=0) - pts.max(axis=0)]
        )
        radius = max(min(radius, float(room.min())), MIN_CAPSULE_RADIUS)
        ends[j] = (pts - skeleton.heads[j]) @ rest_rotations[j]
        radii[j] = radius
    return ends, radii


# -- joint limits from the generic model ---------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _generic_ranges() -> dict[str, tuple[float, float]]:
    """Joint name -> (lower, upper) radians of the limited joints of MyoFullBody."""
    import mujoco
    from musclemimic_models import get_xml_path

    model = mujoco.MjModel.from_xml_path(str(get_xml_path("myofullbody")))
    return {
        model.joint(j).name: (float(model.jnt_range[j, 0]), float(model.jnt_range[j, 1]))
        for j in range(model.njnt)
        if model.jnt_limited[j]
    }


def generic_joint_limits(names: tuple[str, ...]) -> np.ndarray:
    """(J,) ball-joint cone angles (radians) for joints `names`, inf where nothing maps."""
    ranges = _generic_ranges()
    table: dict[str, tuple[str, ...]] = {}
    for ours, theirs in GENERIC_LIMIT_JOINTS.items():
        for side, s in (("Left", "l"), ("Right", "r")):
            table[ours.format(S=side)] = tuple(t.format(s=s) for t in theirs)
    out = np.full(len(names), np.inf)
    for j, name in enumerate(names):
        found = [ranges[g] for g in table.get(name, ()) if g in ranges]
        if found:
            out[j] = min(max(max(abs(lo), abs(hi)) for lo, hi in found), np.pi)
    return out


# -- building ------------------------------------------------------------------------------------


def build_articulated(
    skeleton: Skeleton,
    vertices: np.ndarray,
    faces: np.ndarray,
    lbs_dense: np.ndarray,
    *,
    density: float = DEFAULT_DENSITY,
    voxel_size: float = DEFAULT_VOXEL_SIZE,
    joint_limits: bool = True,
    self_collision: bool = True,
    name: str = "anatomorph",
) -> ArticulatedBody:
    """Build the articulated body of `skeleton` inside its skin.

    Args:
        skeleton: rest skeleton, canonical frame, metres (J joints).
        vertices: (V, 3) rest skin vertices, metres, closed and outward-wound.
        faces: (F, 3) triangles.
        lbs_dense: (V, J) skinning weights, rows summing to 1.
        density: kg/m^3.
        voxel_size: voxel edge of the mass split, metres.
        joint_limits: take ball-joint limits from the generic model (else all unlimited).
        self_collision: let non-neighbouring segments collide (else only with the floor).
        name: MuJoCo model name.

    Raises:
        SkinError: shapes that do not fit together, or a skin that encloses no volume.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    lbs_dense = np.asarray(lbs_dense, dtype=np.float64)
    count = len(skeleton.names)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise SkinError(f"skin vertices must have shape (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise SkinError(f"skin faces must have shape (F, 3), got {faces.shape}")
    if lbs_dense.shape != (len(vertices), count):
        raise SkinError(
            f"LBS weights must have shape ({len(vertices)}, {count}), got {lbs_dense.shape}"
        )
    skin_volume = mesh_volume(vertices, faces)
    if not skin_volume > 0.0:
        raise SkinError(
            f"the skin mesh has volume {skin_volume:.3g} m^3; expected a closed, outward-wound mesh"
        )
    rest = segment_rest_rotations(skeleton)
    mass, com_w, inertia_w, voxel_volume = split_skin_volume(
        vertices, faces, lbs_dense, density, voxel_size
    )
    light = mass < MIN_SEGMENT_MASS
    sphere = 0.4 * MIN_SEGMENT_MASS * 0.01**2 * np.eye(3)
    com_w[light] = skeleton.heads[light]
    inertia_w[light] = sphere
    mass = np.where(light, MIN_SEGMENT_MASS, mass)
    rt = np.swapaxes(rest, -1, -2)
    coms = np.einsum("jab,jb->ja", rt, com_w - skeleton.heads)
    inertias = rt @ inertia_w @ rest
    owner = np.argmax(lbs_dense, axis=1)
    ends, radii = fit_capsules(skeleton, rest, vertices, owner)
    limits = generic_joint_limits(skeleton.names) if joint_limits else np.full(count, np.inf)
    limits[skeleton.parents < 0] = np.inf
    body = ArticulatedBody(
        skeleton=skeleton,
        rest_rotations=rest,
        masses=mass,
        coms=coms,
        inertias=0.5 * (inertias + np.swapaxes(inertias, -1, -2)),
        capsule_ends=ends,
        capsule_radii=radii,
        limits=limits,
        skin_volume=skin_volume,
        voxel_volume=voxel_volume,
        density=float(density),
        self_collision=bool(self_collision),
        excluded_pairs=(),
        name=name,
    )
    return _with_exclusions(body, faces, owner)


def articulated_from_body(body, **kwargs) -> ArticulatedBody:
    """`build_articulated` from a `scenes.body.Body` (skeleton, vertices, faces, LBS weights)."""
    return build_articulated(body.skeleton, body.vertices, body.faces, body.lbs_dense(), **kwargs)


def articulated_from_fitted(fitted, **kwargs) -> ArticulatedBody:
    """`build_articulated` from a `fitting.fitted_model.FittedModel` (its skin skeleton,
    `skin_vertices`, `skin_faces`, `lbs_indices`, `lbs_weights`)."""
    skeleton = fitted.skeleton
    dense = dense_weights(fitted.lbs_indices, fitted.lbs_weights, len(skeleton.names))
    return build_articulated(skeleton, fitted.skin_vertices, fitted.skin_faces, dense, **kwargs)


def dense_weights(indices: np.ndarray, weights: np.ndarray, joints: int) -> np.ndarray:
    """(V, J) float64 dense skinning weights from padded (V, K) indices and weights."""
    indices = np.asarray(indices, dtype=np.int64)
    out = np.zeros((indices.shape[0], joints))
    rows = np.repeat(np.arange(indices.shape[0]), indices.shape[1])
    np.add.at(out, (rows, indices.ravel()), np.asarray(weights, dtype=np.float64).ravel())
    return out


def _tree_neighbours(parents: np.ndarray) -> set[tuple[int, int]]:
    """Pairs (a < b) of joints at most two edges apart in the tree."""
    adj: list[set[int]] = [set() for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            adj[j].add(int(p))
            adj[p].add(j)
    pairs = set()
    for a in range(len(parents)):
        near = set(adj[a])
        for b in adj[a]:
            near |= adj[b]
        pairs |= {(min(a, b), max(a, b)) for b in near if b != a}
    return pairs


def _skin_neighbours(faces: np.ndarray, owner: np.ndarray) -> set[tuple[int, int]]:
    """Pairs (a < b) of segments whose owned skin regions share a mesh edge."""
    ends = owner[faces]  # (F, 3) owner of each triangle corner
    a = ends.ravel()
    b = np.roll(ends, -1, axis=1).ravel()
    keep = a != b
    lo, hi = np.minimum(a[keep], b[keep]), np.maximum(a[keep], b[keep])
    return {(int(x), int(y)) for x, y in np.unique(np.column_stack([lo, hi]), axis=0)}


def _with_exclusions(
    body: ArticulatedBody, faces: np.ndarray, owner: np.ndarray
) -> ArticulatedBody:
    """Add the excluded contact pairs: tree neighbours, segments whose skin regions touch, and
    capsules touching at rest."""

    import mujoco

    names = body.names
    pairs = _tree_neighbours(body.skeleton.parents) | _skin_neighbours(faces, owner)
    if body.self_collision:
        probe = dataclasses.replace(body, excluded_pairs=())
        spec = _build_spec(probe, margin=REST_CONTACT_MARGIN)
        model = spec.compile()
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        index = {names[j]: j for j in range(len(names))}
        for c in data.contact[: data.ncon]:
            b1 = index.get(model.body(model.geom_bodyid[c.geom1]).name)
            b2 = index.get(model.body(model.geom_bodyid[c.geom2]).name)
            if b1 is not None and b2 is not None:
                pairs.add((min(b1, b2), max(b1, b2)))
    excluded = tuple((names[a], names[b]) for a, b in sorted(pairs))
    return dataclasses.replace(body, excluded_pairs=excluded)


#: The body's physics step, s: MuJoCo's model default, and the longest step of the tracked drive
#: (`sim.drive.TrackingParams.max_timestep`).
TIMESTEP = 0.002


def _build_spec(body: ArticulatedBody, margin: float = 0.0) -> mujoco.MjSpec:
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = body.name
    spec.compiler.degree = False
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.worldbody.add_light(name="sun", pos=[0.0, 0.0, 4.0], dir=[0.0, 0.0, -1.0])
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[10.0, 10.0, 0.1],
        rgba=[0.55, 0.6, 0.65, 1.0],
        contype=1,
        conaffinity=1,
    )
    offsets = body.local_offsets()
    quats = matrices_to_quats_wxyz(body.local_rotations())
    sk = body.skeleton
    specs: list[mujoco.MjsBody] = []
    for j, name in enumerate(sk.names):
        parent = spec.worldbody if sk.parents[j] < 0 else specs[sk.parents[j]]
        b = parent.add_body(name=name, pos=offsets[j], quat=quats[j])
        if sk.parents[j] < 0:
            b.add_freejoint(name=name)
        else:
            j_spec = b.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_BALL)
            if np.isfinite(body.limits[j]):
                j_spec.limited = mujoco.mjtLimited.mjLIMITED_TRUE
                j_spec.range = [0.0, float(body.limits[j])]
            else:
                j_spec.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        b.explicitinertial = True
        b.mass = float(body.masses[j])
        ipos = body.coms[j].copy()
        if np.all(np.abs(ipos) < 1e-9):
            # MjSpec.to_xml drops an <inertial> whose pos is exactly zero.
            ipos[2] = 1e-9
        b.ipos = ipos
        t = body.inertias[j]
        b.fullinertia = [t[0, 0], t[1, 1], t[2, 2], t[0, 1], t[0, 2], t[1, 2]]
        if body.capsule_radii[j] > 0.0:
            ends = body.capsule_ends[j]
            self_only = body.self_collision or margin > 0.0
            geom = b.add_geom(
                name=f"{name}_geom",
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                fromto=np.concatenate([ends[0], ends[1]]),
                size=[float(body.capsule_radii[j]), 0.0, 0.0],
                contype=1,
                conaffinity=1 if self_only else 0,
                rgba=[0.8, 0.65, 0.55, 1.0],
                margin=margin,
            )
            if np.linalg.norm(ends[1] - ends[0]) < 1e-9:
                geom.type = mujoco.mjtGeom.mjGEOM_SPHERE
                geom.fromto = [np.nan] * 6
                geom.pos = ends[0]
        specs.append(b)
    for a, b_name in body.excluded_pairs:
        spec.add_exclude(bodyname1=a, bodyname2=b_name)
    return spec
