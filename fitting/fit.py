"""The whole fit of the generic model into one skin (paper §4), stage by stage.

Stages, each timed and reported:
1. scale: place the generic bones and muscle sites on the skin (§4.2 steps 1-4,
   `fitting.place_bones`), then correct bone placement so bones lie inside the skin
   (`fitting.bone_fit`, beyond the paper);
2. resample: the generic muscles have no meshes, so their first slices are PCSA circles on the
   generic action line (`fitting.resample.slices_from_pcsa`); eq. 1 (`fitting.muscle_scaling`)
   maps that shape from the generic origin-insertion line onto the fitted one with
   S_x = S_y = cross_ratio * S_z; the slices then sit on the fitted action line at their
   arc-length fractions with the eq. 1 axes laid into the fitted slice planes;
3. morph: dilate each slice as far as skin (minus a fat margin), bones and a maximum
   dilation allow (`fitting.morph`, §4.4);
4. criteria: the fit-quality report (`fitting.criteria`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from fitting.anchoring import AnchorParams
from scenes.errors import InputError
from scenes.json_ready import json_ready
from scenes.versions import package_versions

MORPH_METHODS = ("direct", "iterative")
STAGES = ("load", "scale", "resample", "morph", "criteria", "anchor")


@dataclass(frozen=True)
class FitParams:
    """What a user may vary in a fit (SI units).

    Attributes:
        cross_ratio: eq. 1 S_x / S_z (paper: 0.4).
        fat_margin: slices stop this far inside the skin, metres.
        max_dilation: slices grow to at most this multiple of their PCSA radius.
        n_slices: slices per muscle.  n_rays: rays (and samples) per slice.
        morph_method: "direct" (one ray cast per slice direction) or "iterative" (the paper's).
        belly_profile: PCSA slice profile along the muscle ("sine" or "uniform").
        cross_scale_override: segment name -> cross-axis bone scale replacing LS/LC.
        fit_bones_inside: correct bone placement so bones lie inside the skin, then tuck what
            is still outside or shallow under it (`fitting.bone_tuck`).
        bone_margin: least depth (m, >= 0) of every bone vertex under the skin after the tuck.
        anchoring: how the skin is anchored (`fitting.anchoring.AnchorParams`; `--set
            anchoring.blend_width=0.03` on the command line).
    """

    cross_ratio: float = 0.4
    fat_margin: float = 0.003
    max_dilation: float = 2.5
    n_slices: int = 5
    n_rays: int = 20
    morph_method: str = "direct"
    belly_profile: str = "sine"
    cross_scale_override: dict[str, float] = field(default_factory=dict)
    fit_bones_inside: bool = True
    bone_margin: float = 0.002
    anchoring: AnchorParams = field(default_factory=AnchorParams)

    def validate(self) -> FitParams:
        """Raise InputError naming the first bad field; return self."""
        for name in ("cross_ratio", "max_dilation"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"fit parameter {name}: expected a positive number, got {value}")
        for name in ("fat_margin", "bone_margin"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"fit parameter {name}: expected >= 0 m, got {value}")
        if not (isinstance(self.n_slices, int) and 2 <= self.n_slices <= 32):
            raise InputError(
                f"fit parameter n_slices: expected an integer in 2..32, got {self.n_slices}"
            )
        if not (isinstance(self.n_rays, int) and 6 <= self.n_rays <= 256):
            raise InputError(
                f"fit parameter n_rays: expected an integer in 6..256, got {self.n_rays}"
            )
        if self.morph_method not in MORPH_METHODS:
            raise InputError(
                f"fit parameter morph_method: expected one of {', '.join(MORPH_METHODS)}, "
                f"got {self.morph_method!r}"
            )
        if not isinstance(self.anchoring, AnchorParams):
            raise InputError("fit parameter anchoring: expected AnchorParams")
        self.anchoring.validate()
        return self


Progress = Callable[[str], None]


#: A least-squares Bezier through clustered or wrapping via points can swing far off the action
#: line (measured on MyoFullBody: 64 of 416 curves leave the site polyline by > 2 cm, FCU by
#: 33 cm). Where it strays further than this from the polyline, slices sit on the polyline.
BEZIER_TOLERANCE_M = 0.005
BEZIER_TOLERANCE_REL = 0.05


def polyline_points(line: np.ndarray, fractions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (S,3) at arc-length `fractions` (S,) of the polyline `line` (P,3), and unit
    tangents (S,3) there (central differences over 2% of the length, so corners are eased)."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    total = arc[-1]

    def at(f: np.ndarray) -> np.ndarray:
        target = np.clip(f, 0.0, 1.0) * total
        return np.stack([np.interp(target, arc, line[:, k]) for k in range(3)], axis=1)

    points = at(fractions)
    d = at(fractions + 0.02) - at(fractions - 0.02)
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    fallback = (line[-1] - line[0]) / max(np.linalg.norm(line[-1] - line[0]), 1e-12)
    tangents = np.where(norms > 1e-12, d / np.maximum(norms, 1e-12), fallback)
    return points, tangents


def _muscle_slices(generic, placement, params: FitParams):
    """Stage 2: eq. 1 scaled PCSA slices on the fitted action lines.

    Returns fitted sites (P,3), site offsets (M+1,), site segments (P,), centres (M,S,3),
    axes (M,S,2,3), fractions (M,S), PCSA radii per slice (M,S) and rest lengths (M,)."""
    from fitting.muscle_scaling import eq1_matrices
    from fitting.resample import slices_from_pcsa

    points, offsets, segments = generic.muscle_site_arrays()
    site_bodies = [b for m in generic.muscles for b in m.site_bodies]
    fitted = placement.apply_body_points(points, site_bodies)
    first, last = offsets[:-1], offsets[1:] - 1
    eq1 = eq1_matrices(points[first], points[last], fitted[first], fitted[last], params.cross_ratio)
    count, s = len(generic.muscles), params.n_slices
    centres = np.zeros((count, s, 3))
    axes = np.zeros((count, s, 2, 3))
    fractions = np.zeros((count, s))
    radii = np.zeros((count, s))
    for m, muscle in enumerate(generic.muscles):  # 416 small curve fits
        rest = slices_from_pcsa(muscle.sites, muscle.radius, s, params.belly_profile)
        line = fitted[offsets[m] : offsets[m + 1]]
        here = slices_from_pcsa(line, muscle.radius, s, params.belly_profile)
        scaled = np.einsum("ab,skb->ska", eq1[m, :3, :3], rest.axes)
        here_centres, tangent = here.centres, here.frames[:, :, 2]
        on_line, line_tangent = polyline_points(line, here.fractions)
        length = np.linalg.norm(np.diff(line, axis=0), axis=1).sum()
        straying = np.linalg.norm(here_centres - on_line, axis=1).max()
        if straying > max(BEZIER_TOLERANCE_M, BEZIER_TOLERANCE_REL * length):
            here_centres, tangent = on_line, line_tangent
        in_plane = (
            scaled - np.einsum("ska,sa->sk", scaled, tangent)[..., None] * tangent[:, None, :]
        )
        length = np.linalg.norm(scaled, axis=2, keepdims=True)
        axes[m] = in_plane / np.linalg.norm(in_plane, axis=2, keepdims=True) * length
        centres[m], fractions[m] = here_centres, here.fractions
        radii[m] = rest.semi_axes.mean(axis=1)
    seg_len = np.linalg.norm(np.diff(fitted, axis=0), axis=1)
    seg_len[offsets[1:-1] - 1] = 0.0  # no length between one muscle's last and next's first site
    rest_lengths = np.add.reduceat(np.append(seg_len, 0.0), offsets[:-1])
    return fitted, offsets, segments, centres, axes, fractions, radii, rest_lengths


def _bones(generic, placement):
    """Fitted bone meshes concatenated: vertices (N,3), faces (K,3) global indices, vertex and
    face offsets (B+1,), segment per bone (B,)."""
    verts, faces, v_off, f_off = [], [], [0], [0]
    for bone in generic.bones:
        ids = np.full(len(bone.vertices), placement.body_map[bone.body], dtype=np.intp)
        verts.append(placement.maps.apply(bone.vertices, ids))
        faces.append(bone.faces + v_off[-1])
        v_off.append(v_off[-1] + len(bone.vertices))
        f_off.append(f_off[-1] + len(bone.faces))
    return (
        np.concatenate(verts),
        np.concatenate(faces).astype(np.int32),
        np.array(v_off, dtype=np.int64),
        np.array(f_off, dtype=np.int64),
        np.array([b.segment for b in generic.bones], dtype=np.int32),
    )


def fit_body(
    body,
    params: FitParams | None = None,
    *,
    generic=None,
    progress: Progress | None = None,
    device: str = "cpu",
):
    """Fit the generic model into `body` (a `scenes.body.Body`); returns a `FittedModel`.

    `progress(stage_name)` is called as each stage starts. Stage times (seconds) and every
    criterion end up in `model.metadata`.

    Long because it is the pipeline itself, one stage after another (correspondence, scaling,
    resampling, morphing, bones, criteria, anchoring), each a call into its module; reading it
    top to bottom is reading the method.
    """
    from fitting.anchoring import compute_anchors
    from fitting.bone_fit import fit_bones_inside
    from fitting.bone_tuck import tuck_bones
    from fitting.criteria import fit_criteria
    from fitting.fitted_model import FittedModel
    from fitting.morph import morph_slices
    from fitting.place_bones import place_generic_model
    from scenes.generic_model import load_generic_model

    params = (params or FitParams()).validate()
    report = progress or (lambda _stage: None)
    times: dict[str, float] = {}

    def stage(name: str):
        report(name)
        times[name] = time.perf_counter()

    def done(name: str):
        times[name] = time.perf_counter() - times[name]

    stage("load")
    generic = generic or load_generic_model()
    done("load")

    stage("scale")
    placement = place_generic_model(generic, body, params.cross_scale_override or None)
    bone_report: dict = {}
    if params.fit_bones_inside:
        placement, bone_report = fit_bones_inside(placement, generic, body, device=device)
    bone_v, bone_f, bone_vo, bone_fo, bone_seg = _bones(generic, placement)
    tuck_report: dict = {}
    if params.fit_bones_inside:
        bone_v, tuck_report = tuck_bones(
            bone_v,
            bone_f,
            bone_vo,
            [b.mesh for b in generic.bones],
            body.vertices,
            body.faces,
            margin=params.bone_margin,
            device=device,
        )
    done("scale")

    stage("resample")
    sites, site_off, site_seg, centres, axes, fractions, radii, rest_lengths = _muscle_slices(
        generic, placement, params
    )
    done("resample")

    stage("morph")
    morph = morph_slices(
        centres,
        axes,
        radii,
        body.vertices,
        body.faces,
        bone_v,
        bone_f,
        method=params.morph_method,
        fat_margin=params.fat_margin,
        max_dilation=params.max_dilation,
        n_rays=params.n_rays,
        device=device,
    )
    done("morph")

    stage("criteria")
    segments = placement.segments
    criteria = fit_criteria(
        skin_vertices=body.vertices,
        skin_faces=body.faces,
        bone_vertices=bone_v,
        bone_faces=bone_f,
        bone_offsets=bone_vo,
        bone_names=[b.mesh for b in generic.bones],
        slice_centres=morph.centres,
        slice_axes=morph.axes,
        muscle_names=[m.name for m in generic.muscles],
        segment_names=list(segments.names),
        axial_scale=segments.axial_scale,
        cross_scale=segments.cross_scale,
        n_samples=params.n_rays,
        device=device,
        muscle_origins=sites[site_off[:-1]],
        muscle_insertions=sites[site_off[1:] - 1],
        sagittal_x=float(body.skeleton.heads[0, 0]),
    )
    done("criteria")

    maps = placement.maps
    metadata = {
        "fit_params": fit_params_json(params),
        "criteria": criteria,
        "morph": json_ready(morph.stats),
        "limit_names": list(morph.limit_names),
        "limit_counts": morph.counts(),
        "bone_fit": json_ready(bone_report),
        "bone_tuck": json_ready(tuck_report),
        "stage_seconds": {k: round(v, 4) for k, v in times.items()},
        "body_map": dict(placement.body_map),
        "versions": package_versions(),
        "macros": dict(body.macros),
        "lbs_weights": "painted" if body.lbs_painted else "nearest_bone",
    }
    sk = body.skeleton
    model = FittedModel(
        name=body.name,
        source=body.source,
        joint_names=tuple(sk.names),
        bone_names=tuple(b.name for b in generic.bones),
        bone_bodies=tuple(b.body for b in generic.bones),
        muscle_names=tuple(m.name for m in generic.muscles),
        muscle_groups=tuple(m.group for m in generic.muscles),
        map_names=tuple(maps.names),
        skin_vertices=np.asarray(body.vertices, dtype=np.float64),
        skin_faces=np.asarray(body.faces, dtype=np.int32),
        joint_parents=np.asarray(sk.parents, dtype=np.int32),
        joint_heads=np.asarray(sk.heads),
        joint_tails=np.asarray(sk.tails),
        lbs_indices=np.asarray(body.lbs_indices, dtype=np.int32),
        lbs_weights=np.asarray(body.lbs_weights, dtype=np.float32),
        bone_segments=bone_seg,
        bone_vertex_offsets=bone_vo,
        bone_face_offsets=bone_fo,
        bone_vertices=bone_v,
        bone_faces=bone_f,
        site_offsets=site_off.astype(np.int64),
        sites=sites,
        site_segments=site_seg.astype(np.int32),
        slice_centres=morph.centres,
        slice_axes=morph.axes,
        slice_fractions=fractions,
        slice_limits=morph.limit.astype(np.int8),
        pcsa_radii=np.array([m.radius for m in generic.muscles]),
        rest_lengths=rest_lengths,
        map_generic_origins=maps.generic_heads,
        map_skin_origins=maps.skin_heads,
        map_generic_frames=maps.generic_frames,
        map_skin_frames=maps.skin_frames,
        map_axial_scale=maps.axial_scale,
        map_cross_scale=maps.cross_scale,
        metadata=metadata,
        surface=getattr(body, "surface", None),
    )
    stage("anchor")
    anchors = compute_anchors(model, params.anchoring, device=device)
    done("anchor")
    metadata["stage_seconds"] = {k: round(v, 4) for k, v in times.items()}
    return dataclasses.replace(model, anchors=anchors)


def fit_params_json(params: FitParams) -> dict:
    """The parameters as stored in a FittedModel's metadata (the anchoring's under
    "anchoring"), so that a cached fit made with other parameters or defaults is recognised as
    stale."""
    return json_ready(asdict(params))
