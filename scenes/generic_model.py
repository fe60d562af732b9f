"""The generic anatomical model: MyoFullBody bones, muscles and skeleton at rest.

Loaded from the installed `musclemimic-models` package (Apache-2.0, see
`scenes/data/MUSCLEMIMIC_NOTICE.md`) with MuJoCo; nothing is copied into this repository.

Frame: MyoFullBody's own world frame already is the canonical frame (Z up, the subject faces
-Y, the subject's left is +X, metres); `load_generic_model` checks this on the bones and
raises if a future package breaks it. The subject's sagittal plane is x = -0.025 m (the
MJCF root body sits at (-0.025, 0.1, 1.0)), not x = 0.

Rest pose: `qpos0` (all joint angles zero, the free root at its MJCF position), with every
joint that a joint-equality constraint couples to another set to its polynomial value. At
plain qpos0 the knee couplings are violated and the patella sits 5 cm too far back, inside the
femoral condyles. Positions are read after `mj_kinematics`.

Muscles: the 416 actuators (all MuJoCo muscles on spatial tendons). A tendon's wrap path is a
list of sites and wrapping geoms (spheres, cylinders); the action line keeps the sites in path
order and skips the geoms (their names are kept in `Muscle.wrap_geoms`). F_max is
`actuator_gainprm[2]` (MuJoCo's muscle gain layout: range[2], force, scale, lmin, lmax, vmax,
fpmax, fvmax; when the MJCF `force` is negative MuJoCo's compiler replaces it by
scale / actuator_acc0, so the compiled value is always the peak isometric force; all 416 set
`force` explicitly). PCSA = F_max / sigma with sigma = 0.3 MPa, initial radius = sqrt(PCSA / pi).

Bones: one per mesh geom, moving with its body's segment, but for the meshes of
`SPLIT_BONES` (the cervical spine), which are cut into the pieces below and beyond a skin
skeleton joint after the skeleton is placed (`_split_bones`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenes.generic_skeleton_map import (
    JOINT_MAP,
    MESH_END_SLAB_M,
    MIDLINE_TOLERANCE_M,
    MUSCLE_REGIONS,
    SEGMENT_ROOT_BODIES,
    SPLIT_BONES,
    split_side,
)
from scenes.mesh_volume import mesh_volume
from scenes.skeleton import JOINT_INDEX, JOINT_NAMES, JOINT_PARENTS, Skeleton

#: Specific tension used for PCSA = F_max / sigma (Pa).
SPECIFIC_TENSION_PA = 0.3e6

_MODEL_RELPATH = ("model", "body", "myofullbody.xml")


@dataclass(frozen=True)
class BoneMesh:
    """One bone mesh (one MuJoCo mesh geom) in world rest pose.

    Attributes:
        name: geom name.
        mesh: MuJoCo mesh name.
        body: MuJoCo body the geom belongs to.
        segment: index of the cmu_mb segment (scenes.skeleton.JOINT_NAMES) it moves with.
        vertices: (N, 3) float64 world positions, metres.
        faces: (M, 3) int32 vertex indices, counter-clockwise seen from outside (except a few
            flipped faces in 4 meshes; 26 meshes have small holes, see `volume`).
    """

    name: str
    mesh: str
    body: str
    segment: int
    vertices: np.ndarray
    faces: np.ndarray

    @property
    def volume(self) -> float:
        """Enclosed volume (m^3) by the divergence theorem about the vertex centroid.

        26 of the 102 MyoFullBody bone meshes are not closed (small holes; the ribcage is an
        open shell) and 4 (humeri, skull, cervical spine) have a few flipped faces, so this is
        an estimate that does not depend on where the mesh sits; exact for closed meshes.
        """
        return mesh_volume(self.vertices - self.vertices.mean(axis=0), self.faces)


@dataclass(frozen=True)
class Muscle:
    """One muscle-tendon unit: its action line through the tendon's sites at rest.

    Attributes:
        name: actuator name.
        tendon: spatial tendon name.
        site_names: S site names in MJCF wrap-path order. The path usually runs from the
            anatomical origin to the insertion, but not always: the MoBL-ARMS shoulder and arm
            muscles (deltoids, rotator cuff, pectoralis, latissimus, triceps, ...) start at the
            humerus. `origin_body`/`insertion_body` are the path's ends, as MuJoCo orders them.
        sites: (S, 3) float64 world site positions, metres.
        site_bodies: S MuJoCo body names, one per site.
        site_segments: (S,) int32 cmu_mb segment index of each site.
        origin_body: body of the first site.
        insertion_body: body of the last site.
        wrap_geoms: names of the wrapping geoms in the path (skipped by the action line).
        rest_length: polyline length through the sites (m).
        mujoco_length: MuJoCo's `ten_length` at rest (m); equal to rest_length without
            wrapping, >= rest_length with it.
        f_max: peak isometric force (N).
        pcsa: physiological cross-section area F_max / sigma (m^2).
        radius: initial slice radius sqrt(pcsa / pi) (m).
        group: colouring group "<side>_<region>" from the segment of the more distal path end
            (scenes.generic_skeleton_map.MUSCLE_REGIONS), e.g. "left_thigh", "right_trunk".
    """

    name: str
    tendon: str
    site_names: tuple[str, ...]
    sites: np.ndarray
    site_bodies: tuple[str, ...]
    site_segments: np.ndarray
    origin_body: str
    insertion_body: str
    wrap_geoms: tuple[str, ...]
    rest_length: float
    mujoco_length: float
    f_max: float
    pcsa: float
    radius: float
    group: str


@dataclass(frozen=True)
class GenericModel:
    """MyoFullBody at rest in the canonical frame.

    Attributes:
        path: the MJCF file it was loaded from.
        bones: every bone mesh.
        muscles: the 416 muscle-tendon units.
        skeleton: the generic cmu_mb skeleton (heads = joint centres, metres).
        body_names: the B MuJoCo bodies except the world body, in model order.
        body_positions: (B, 3) float64 world body origins at rest (`xpos`), metres.
        body_quats: (B, 4) float64 world body orientations at rest (`xquat`), w, x, y, z.
        body_segment: body name -> cmu_mb segment index.
        segment_bodies: for each of the 31 segments the bodies it owns (may be empty).
        rest_qpos: (nq,) float64 the rest pose used.
        sagittal_x: x of the subject's sagittal plane (midpoint of the hip centres), metres.
        joint_anchors: MuJoCo joint name -> (3,) world anchor at rest (`xanchor`), metres; the
            finger and toe anchors let the fit place phalanges on a skin's finger joints.
    """

    path: str
    bones: tuple[BoneMesh, ...]
    muscles: tuple[Muscle, ...]
    skeleton: Skeleton
    body_names: tuple[str, ...]
    body_positions: np.ndarray
    body_quats: np.ndarray
    body_segment: dict[str, int]
    segment_bodies: tuple[tuple[str, ...], ...]
    rest_qpos: np.ndarray
    sagittal_x: float
    joint_anchors: dict[str, np.ndarray]

    def bone(self, name: str) -> BoneMesh:
        """The bone whose geom or mesh name is `name`; KeyError if absent."""
        for b in self.bones:
            if name in (b.name, b.mesh):
                return b
        raise KeyError(f"no bone mesh named {name!r} in the generic model")

    def muscle(self, name: str) -> Muscle:
        """The muscle whose actuator name is `name`; KeyError if absent."""
        for m in self.muscles:
            if m.name == name:
                return m
        raise KeyError(f"no muscle named {name!r} in the generic model")

    def segment_bones(self, segment: int) -> tuple[BoneMesh, ...]:
        """The bone meshes of segment index `segment`."""
        return tuple(b for b in self.bones if b.segment == segment)

    def muscle_site_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All muscle sites flattened: points (P, 3) float64, offsets (M+1,) int64 (muscle i owns
        rows offsets[i]:offsets[i+1]), segments (P,) int32."""
        counts = np.array([len(m.site_names) for m in self.muscles], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)])
        points = np.concatenate([m.sites for m in self.muscles], axis=0)
        segments = np.concatenate([m.site_segments for m in self.muscles]).astype(np.int32)
        return points, offsets, segments

    def summary(self) -> dict[str, float | int]:
        """Counts and sizes: bones, bone vertices/faces, muscles, sites, wrapped muscles,
        skeleton joints, total bone volume (m^3), height (m, bone extent along Z), lowest and
        highest bone z (m), sagittal x (m)."""
        zmin = min(float(b.vertices[:, 2].min()) for b in self.bones)
        zmax = max(float(b.vertices[:, 2].max()) for b in self.bones)
        return {
            "bones": len(self.bones),
            "bone_vertices": sum(len(b.vertices) for b in self.bones),
            "bone_faces": sum(len(b.faces) for b in self.bones),
            "muscles": len(self.muscles),
            "sites": sum(len(m.site_names) for m in self.muscles),
            "wrapped_muscles": sum(1 for m in self.muscles if m.wrap_geoms),
            "skeleton_joints": len(self.skeleton.names),
            "bone_volume_m3": sum(b.volume for b in self.bones),
            "height_m": zmax - zmin,
            "bone_z_min_m": zmin,
            "bone_z_max_m": zmax,
            "sagittal_x_m": self.sagittal_x,
        }


def model_path() -> Path:
    """Path of `myofullbody.xml` inside the installed musclemimic-models package."""
    import importlib.util

    spec = importlib.util.find_spec("musclemimic_models")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(
            "the generic model needs the package musclemimic-models "
            "(pip install musclemimic-models)"
        )
    path = Path(next(iter(spec.submodule_search_locations))).joinpath(*_MODEL_RELPATH)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: MyoFullBody MJCF missing from musclemimic-models")
    return path


@functools.lru_cache(maxsize=1)
def load_generic_model() -> GenericModel:
    """Load MyoFullBody once (about 1 s) and return it at rest; later calls return the same
    object (its arrays are read-only)."""
    import mujoco

    path = model_path()
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    data.qpos[:] = rest_qpos(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_tendon(model, data)

    body_names = tuple(model.body(i).name for i in range(1, model.nbody))
    body_segment = _body_segments(model)
    bones = _bones(model, data, body_segment)
    _check_canonical_frame(bones)
    skeleton = _skeleton(model, data, bones)
    bones = _split_bones(bones, skeleton)
    sagittal_x = float(skeleton.heads[JOINT_INDEX["Hips"], 0])
    muscles = _muscles(model, data, body_segment, sagittal_x)
    _check_no_sites_on_split_bodies(bones, muscles)
    segment_bodies = tuple(
        tuple(b for b in body_names if body_segment[b] == i) for i in range(len(JOINT_NAMES))
    )
    return GenericModel(
        path=str(path),
        bones=bones,
        muscles=muscles,
        skeleton=skeleton,
        body_names=body_names,
        body_positions=_frozen(data.xpos[1:]),
        body_quats=_frozen(data.xquat[1:]),
        body_segment=body_segment,
        segment_bodies=segment_bodies,
        rest_qpos=_frozen(data.qpos),
        sagittal_x=sagittal_x,
        joint_anchors={model.joint(j).name: _frozen(data.xanchor[j]) for j in range(model.njnt)},
    )


def rest_qpos(model, qpos: np.ndarray | None = None) -> np.ndarray:
    """(nq,) the documented rest pose of `model` (an mjModel): `qpos` (default qpos0) with every
    joint-equality coupled joint set to its quartic polynomial of the driving joint."""
    import mujoco

    qpos = np.array(model.qpos0 if qpos is None else qpos, dtype=np.float64)
    couplings = [
        e
        for e in range(model.neq)
        if int(model.eq_type[e]) == int(mujoco.mjtEq.mjEQ_JOINT) and model.eq_active0[e]
    ]
    # A driving joint may itself be driven; a few passes reach the fixed point of any chain.
    for _ in range(4):
        for e in couplings:
            j1, j2 = model.eq_obj1id[e], model.eq_obj2id[e]
            x = qpos[model.jnt_qposadr[j2]] if j2 >= 0 else 0.0
            coef = model.eq_data[e, :5]
            qpos[model.jnt_qposadr[j1]] = float(np.polynomial.polynomial.polyval(x, coef))
    return qpos


def _frozen(arr: np.ndarray, dtype=np.float64) -> np.ndarray:
    out = np.array(arr, dtype=dtype)
    out.setflags(write=False)
    return out


def _body_segments(model) -> dict[str, int]:
    """Body name -> segment index: listed segment roots, others inherit from their parent."""
    names = [model.body(i).name for i in range(model.nbody)]
    missing = sorted(set(SEGMENT_ROOT_BODIES) - set(names))
    if missing:
        raise ValueError(f"MyoFullBody lacks the segment-root bodies {missing}")
    segment = {}
    for i in range(1, model.nbody):  # parents precede children in MuJoCo's body order
        name = names[i]
        if name in SEGMENT_ROOT_BODIES:
            segment[name] = JOINT_INDEX[SEGMENT_ROOT_BODIES[name]]
        else:
            parent = names[model.body_parentid[i]]
            if parent not in segment:
                raise ValueError(f"MyoFullBody body {name!r} hangs from no segment root")
            segment[name] = segment[parent]
    return segment


def _bones(model, data, body_segment: dict[str, int]) -> tuple[BoneMesh, ...]:
    import mujoco

    bones = []
    for g in range(model.ngeom):
        if int(model.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_MESH):
            continue
        mid = model.geom_dataid[g]
        v0, nv = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        f0, nf = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        local = np.asarray(model.mesh_vert[v0 : v0 + nv], dtype=np.float64)
        rot = data.geom_xmat[g].reshape(3, 3)
        body = model.body(model.geom_bodyid[g]).name
        bones.append(
            BoneMesh(
                name=model.geom(g).name,
                mesh=model.mesh(mid).name,
                body=body,
                segment=body_segment[body],
                vertices=_frozen(local @ rot.T + data.geom_xpos[g]),
                faces=_frozen(model.mesh_face[f0 : f0 + nf], dtype=np.int32),
            )
        )
    return tuple(bones)


def _mesh_pieces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N,) connected-component label of every vertex of a triangle mesh (faces (M, 3))."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    n = len(vertices)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _sub_bone(bone: BoneMesh, keep: np.ndarray, name: str, segment: int) -> BoneMesh:
    """The part of `bone` made of the vertices `keep` (N,) bool, whole pieces only."""
    index = np.cumsum(keep) - 1
    faces = bone.faces[keep[bone.faces].all(axis=1)]
    return BoneMesh(
        name=name,
        mesh=name,
        body=bone.body,
        segment=segment,
        vertices=_frozen(bone.vertices[keep]),
        faces=_frozen(index[faces], dtype=np.int32),
    )


def _split_bones(bones: tuple[BoneMesh, ...], skeleton: Skeleton) -> tuple[BoneMesh, ...]:
    """`bones` with each mesh of `SPLIT_BONES` cut in two: its pieces whose centroid lies
    beyond the head of the table's joint, along that joint's segment (head -> tail), become a
    bone of their own on that segment; the rest keep the bone's name and segment."""
    out = []
    for bone in bones:
        if bone.mesh not in SPLIT_BONES:
            out.append(bone)
            continue
        joint, name = SPLIT_BONES[bone.mesh]
        j = JOINT_INDEX[joint]
        head, axis = skeleton.heads[j], skeleton.tails[j] - skeleton.heads[j]
        labels = _mesh_pieces(bone.vertices, bone.faces)
        centroids = np.array(
            [bone.vertices[labels == k].mean(axis=0) for k in range(labels.max() + 1)]
        )
        beyond = ((centroids - head) @ axis > 0.0)[labels]
        if beyond.all() or not beyond.any():
            raise ValueError(f"MyoFullBody mesh {bone.mesh!r} does not span joint {joint}")
        out.append(_sub_bone(bone, ~beyond, bone.name, bone.segment))
        out.append(_sub_bone(bone, beyond, name, j))
    return tuple(out)


def _check_no_sites_on_split_bodies(bones: tuple[BoneMesh, ...], muscles) -> None:
    """Raise if a muscle site sits on the body of a split mesh: a site there would have to
    follow its piece, and MyoFullBody has none (no neck muscles), so nothing does that."""
    split = {b.body for b in bones if b.mesh in SPLIT_BONES}
    for m in muscles:
        if split & set(m.site_bodies):
            raise ValueError(
                f"MyoFullBody muscle {m.name!r} has a site on body {sorted(split)}, whose bone "
                "mesh is split between segments (scenes.generic_skeleton_map.SPLIT_BONES)"
            )


def _check_canonical_frame(bones: tuple[BoneMesh, ...]) -> None:
    """Raise if the bones are not Z up, facing -Y, left +X (guards against package changes)."""
    by_mesh = {b.mesh: b.vertices for b in bones}
    skull_top = by_mesh["hat_skull"][:, 2].max()
    foot_bottom = min(by_mesh["l_foot"][:, 2].min(), by_mesh["r_foot"][:, 2].min())
    toes_y = by_mesh["l_bofoot"][:, 1].mean()
    heel_y = by_mesh["l_foot"][:, 1].max()
    left_x = by_mesh["l_femur"][:, 0].mean()
    right_x = by_mesh["r_femur"][:, 0].mean()
    if not (skull_top > foot_bottom + 1.0 and toes_y < heel_y and left_x > right_x):
        raise ValueError(
            "MyoFullBody is no longer Z up / facing -Y / left +X: "
            f"skull top z {skull_top:.3f}, foot bottom z {foot_bottom:.3f}, toes y {toes_y:.3f}, "
            f"heel y {heel_y:.3f}, left femur x {left_x:.3f}, right femur x {right_x:.3f}"
        )


def _skeleton(model, data, bones: tuple[BoneMesh, ...]) -> Skeleton:
    """Evaluate JOINT_MAP at rest (see scenes.generic_skeleton_map)."""
    mesh_vertices = {b.mesh: b.vertices for b in bones}

    def anchor(joint: str) -> np.ndarray:
        return np.array(data.xanchor[model.joint(joint).id], dtype=np.float64)

    heads: dict[str, np.ndarray] = {}

    def head(name: str) -> np.ndarray:
        if name not in heads:
            heads[name] = _landmark(JOINT_MAP[name][0], anchor, head, mesh_vertices)
        return heads[name]

    head_arr = np.array([head(n) for n in JOINT_NAMES])
    tails = np.empty_like(head_arr)
    for i, name in enumerate(JOINT_NAMES):
        spec = JOINT_MAP[name][1]
        if spec[0] == "child":
            tails[i] = head(spec[1])
        elif spec[0] == "extent":
            verts = np.concatenate(
                [b.vertices for b in bones if b.segment == i], axis=0
            )  # the leaf's own bones
            if spec[1] == "up":
                u = np.array([0.0, 0.0, 1.0])
            else:  # "forward": horizontal part of the incoming bone direction
                u = head_arr[i] - head_arr[JOINT_PARENTS[i]]
                u[2] = 0.0
                u /= np.linalg.norm(u)
            tails[i] = head_arr[i] + u * float(((verts - head_arr[i]) @ u).max())
        else:
            tails[i] = _landmark(spec, anchor, head, mesh_vertices)
    head_arr.setflags(write=False)
    tails.setflags(write=False)
    return Skeleton(names=JOINT_NAMES, parents=JOINT_PARENTS.copy(), heads=head_arr, tails=tails)


def _landmark(spec, anchor, head, mesh_vertices) -> np.ndarray:
    kind = spec[0]
    if kind == "anchor":
        return anchor(spec[1])
    if kind == "anchor_mid":
        return 0.5 * (anchor(spec[1]) + anchor(spec[2]))
    if kind == "joint":
        return head(spec[1]).copy()
    if kind == "joint_mid":
        return 0.5 * (head(spec[1]) + head(spec[2]))
    if kind == "mesh_end":
        v = mesh_vertices[spec[1]]
        z = v[:, 2]
        sel = (
            z <= z.min() + MESH_END_SLAB_M
            if spec[2] == "bottom"
            else z >= z.max() - MESH_END_SLAB_M
        )
        return v[sel].mean(axis=0)
    if kind == "mesh_proximal":
        v = mesh_vertices[spec[1]]
        start, toward = anchor(spec[2]), anchor(spec[3])
        u = (toward - start) / np.linalg.norm(toward - start)
        return start + u * float(((v - start) @ u).max())
    raise ValueError(f"unknown landmark rule {kind!r} in JOINT_MAP")


def _muscles(model, data, body_segment: dict[str, int], sagittal_x: float) -> tuple[Muscle, ...]:
    import mujoco

    muscles = []
    for a in range(model.nu):
        name = model.actuator(a).name
        if int(model.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_TENDON):
            raise ValueError(f"MyoFullBody actuator {name!r} does not pull a tendon")
        t = int(model.actuator_trnid[a, 0])
        adr, num = model.tendon_adr[t], model.tendon_num[t]
        site_ids, wrap_geoms = [], []
        for k in range(adr, adr + num):
            wtype, obj = int(model.wrap_type[k]), int(model.wrap_objid[k])
            if wtype == int(mujoco.mjtWrap.mjWRAP_SITE):
                site_ids.append(obj)
            elif wtype in (int(mujoco.mjtWrap.mjWRAP_SPHERE), int(mujoco.mjtWrap.mjWRAP_CYLINDER)):
                wrap_geoms.append(model.geom(obj).name)
            else:
                raise ValueError(f"tendon {model.tendon(t).name!r}: unsupported wrap type {wtype}")
        if len(site_ids) < 2:
            raise ValueError(f"tendon {model.tendon(t).name!r} has fewer than two sites")
        sites = np.array(data.site_xpos[site_ids], dtype=np.float64)
        bodies = tuple(model.body(model.site_bodyid[s]).name for s in site_ids)
        segments = np.array([body_segment[b] for b in bodies], dtype=np.int32)
        f_max = float(model.actuator_gainprm[a, 2]) * abs(float(model.actuator_gear[a, 0]))
        if not f_max > 0.0:
            raise ValueError(f"muscle {name!r}: non-positive peak force {f_max}")
        pcsa = f_max / SPECIFIC_TENSION_PA
        sites.setflags(write=False)
        segments.setflags(write=False)
        muscles.append(
            Muscle(
                name=name,
                tendon=model.tendon(t).name,
                site_names=tuple(model.site(s).name for s in site_ids),
                sites=sites,
                site_bodies=bodies,
                site_segments=segments,
                origin_body=bodies[0],
                insertion_body=bodies[-1],
                wrap_geoms=tuple(wrap_geoms),
                rest_length=float(np.linalg.norm(np.diff(sites, axis=0), axis=1).sum()),
                mujoco_length=float(data.ten_length[t]),
                f_max=f_max,
                pcsa=pcsa,
                radius=float(np.sqrt(pcsa / np.pi)),
                group=_muscle_group(segments, sites, sagittal_x),
            )
        )
    return tuple(muscles)


def _muscle_group(segments: np.ndarray, sites: np.ndarray, sagittal_x: float) -> str:
    """Group of a muscle from its distal end's segment (see generic_skeleton_map)."""
    first, last = int(segments[0]), int(segments[-1])
    distal = first if _depth(first) > _depth(last) else last
    side, base = split_side(JOINT_NAMES[distal])
    if not side:
        dx = float(sites[:, 0].mean()) - sagittal_x
        side = "mid" if abs(dx) < MIDLINE_TOLERANCE_M else ("left" if dx > 0 else "right")
    return f"{side}_{MUSCLE_REGIONS[base]}"


def _depth(joint: int) -> int:
    """Number of ancestors of cmu_mb joint index `joint`."""
    depth = 0
    while JOINT_PARENTS[joint] >= 0:
        joint = int(JOINT_PARENTS[joint])
        depth += 1
    return depth
