"""`FittedModel`: the static product of fitting, saved as `.npz` + JSON header (no pickle).

Everything later stages need, in the canonical frame and metres, at the skin's rest pose:
the skin, its skeleton and LBS weights, the fitted bones (per bone: vertices, faces, segment),
the fitted muscles (sites fixed to segments, morphed elliptic slices), the maps that produced
them, the fit parameters and the fit-quality criteria. Saved with `fitting.npz_io`: a format
version, per-array checksums, atomic write; a round trip is bit-identical.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fitting.npz_io import load_container, save_container
from scenes.skeleton import Skeleton

FORMAT_NAME = "anatomorph-fitted-model"
FORMAT_VERSION = 2  # 2: rest-time skin anchors and springs stored (paper §5)

#: Names of the array fields, saved as npz members.
_ARRAY_FIELDS = (
    "skin_vertices",
    "skin_faces",
    "joint_parents",
    "joint_heads",
    "joint_tails",
    "lbs_indices",
    "lbs_weights",
    "bone_segments",
    "bone_vertex_offsets",
    "bone_face_offsets",
    "bone_vertices",
    "bone_faces",
    "site_offsets",
    "sites",
    "site_segments",
    "slice_centres",
    "slice_axes",
    "slice_fractions",
    "slice_limits",
    "pcsa_radii",
    "rest_lengths",
    "map_generic_origins",
    "map_skin_origins",
    "map_generic_frames",
    "map_skin_frames",
    "map_axial_scale",
    "map_cross_scale",
)


@dataclass(frozen=True, eq=False)
class FittedModel:
    """The fitted anatomical model of one skin (shapes: V skin vertices, F skin triangles,
    J joints, B bones, N bone vertices, K bone triangles, M muscles, P sites, S slices per
    muscle, Q maps).

    Attributes:
        name: body name.  source: where the skin came from.
        joint_names: J cmu_mb joint names (segment i moves with joint i).
        bone_names / bone_bodies: B bone geom names and their MuJoCo bodies.
        muscle_names / muscle_groups: M names and colouring groups.
        map_names: Q map names (31 segments, then digit bodies).
        skin_vertices (V,3) float64, skin_faces (F,3) int32.
        joint_parents (J,) int32, joint_heads / joint_tails (J,3) float64: the skin skeleton.
        lbs_indices (V,K) int32, lbs_weights (V,K) float32: MakeHuman cmu_mb weights.
        bone_segments (B,) int32; bone_vertex_offsets / bone_face_offsets (B+1,) int64: bone b
            owns bone_vertices[o[b]:o[b+1]] and bone_faces[f[b]:f[b+1]] (indices into all
            bone_vertices); bone_vertices (N,3) float64; bone_faces (K,3) int32.
        site_offsets (M+1,) int64; sites (P,3) float64; site_segments (P,) int32.
        slice_centres (M,S,3); slice_axes (M,S,2,3) ellipse axis vectors (|A| = semi-axis, m);
        slice_fractions (M,S) arc-length fractions on the action line; slice_limits (M,S) int8
            what stopped each slice in morphing (codes in `metadata["limit_names"]`);
        pcsa_radii (M,) m; rest_lengths (M,) m along the fitted sites.
        map_*: the placement maps (see `fitting.scaling.SegmentMaps`).
        metadata: JSON-ready dict: fit parameters, criteria, timings, limit names, versions.
        anchors: `fitting.anchoring.Anchors` (skin anchoring and springs, §5), or None for a
            model built by hand; saved as the `anchor_*` arrays.
        surface: `scenes.surface.Surface`, the skin as given (polygons, UVs, texture) that the
            stage shows, or None (the triangles `skin_faces`); saved as the `surface_*` arrays.
    """

    name: str
    source: str
    joint_names: tuple[str, ...]
    bone_names: tuple[str, ...]
    bone_bodies: tuple[str, ...]
    muscle_names: tuple[str, ...]
    muscle_groups: tuple[str, ...]
    map_names: tuple[str, ...]
    skin_vertices: np.ndarray
    skin_faces: np.ndarray
    joint_parents: np.ndarray
    joint_heads: np.ndarray
    joint_tails: np.ndarray
    lbs_indices: np.ndarray
    lbs_weights: np.ndarray
    bone_segments: np.ndarray
    bone_vertex_offsets: np.ndarray
    bone_face_offsets: np.ndarray
    bone_vertices: np.ndarray
    bone_faces: np.ndarray
    site_offsets: np.ndarray
    sites: np.ndarray
    site_segments: np.ndarray
    slice_centres: np.ndarray
    slice_axes: np.ndarray
    slice_fractions: np.ndarray
    slice_limits: np.ndarray
    pcsa_radii: np.ndarray
    rest_lengths: np.ndarray
    map_generic_origins: np.ndarray
    map_skin_origins: np.ndarray
    map_generic_frames: np.ndarray
    map_skin_frames: np.ndarray
    map_axial_scale: np.ndarray
    map_cross_scale: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)
    anchors: Any = None
    surface: Any = None

    @property
    def skeleton(self) -> Skeleton:
        """The skin skeleton the fit was made on."""
        return Skeleton(self.joint_names, self.joint_parents, self.joint_heads, self.joint_tails)

    @property
    def n_muscles(self) -> int:
        return len(self.muscle_names)

    def bone_mesh(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (n,3) and faces (k,3) (local indices) of bone `b`."""
        v0, v1 = self.bone_vertex_offsets[b], self.bone_vertex_offsets[b + 1]
        f0, f1 = self.bone_face_offsets[b], self.bone_face_offsets[b + 1]
        return self.bone_vertices[v0:v1], self.bone_faces[f0:f1] - v0

    def muscle_sites(self, m: int) -> np.ndarray:
        """(S_m, 3) fitted action-line sites of muscle `m`."""
        return self.sites[self.site_offsets[m] : self.site_offsets[m + 1]]

    def save(self, path: str | os.PathLike) -> Path:
        """Write to `path` (.npz) atomically; see `load_fitted_model`."""
        header = {
            "name": self.name,
            "source": self.source,
            "joint_names": list(self.joint_names),
            "bone_names": list(self.bone_names),
            "bone_bodies": list(self.bone_bodies),
            "muscle_names": list(self.muscle_names),
            "muscle_groups": list(self.muscle_groups),
            "map_names": list(self.map_names),
            "metadata": self.metadata,
        }
        arrays = {f: getattr(self, f) for f in _ARRAY_FIELDS}
        if self.anchors is not None:
            arrays.update(self.anchors.to_arrays())
        if self.surface is not None:
            arrays.update(self.surface.to_arrays())
        return save_container(
            path, format_name=FORMAT_NAME, version=FORMAT_VERSION, metadata=header, arrays=arrays
        )


def load_fitted_model(path: str | os.PathLike) -> FittedModel:
    """Read a `FittedModel` saved by `FittedModel.save`. A file of another format version, a
    corrupted or truncated file raises `fitting.npz_io.ContainerError` naming the file."""
    header, arrays = load_container(path, format_name=FORMAT_NAME, version=FORMAT_VERSION)
    try:
        return _from_header(header, arrays)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        from fitting.npz_io import ContainerError

        what = f"missing {exc}" if isinstance(exc, KeyError) else str(exc).splitlines()[0]
        raise ContainerError(
            f"{path}: not a complete fitted model ({what}); re-create it with `anatomorph fit`"
        ) from None


def _from_header(header: dict, arrays: dict[str, np.ndarray]) -> FittedModel:
    for key in ("name", "source", "metadata"):
        header[key]
    if not isinstance(header["metadata"], dict):
        raise TypeError("field 'metadata' is not an object")
    tuples = {
        k: tuple(header[k])
        for k in (
            "joint_names",
            "bone_names",
            "bone_bodies",
            "muscle_names",
            "muscle_groups",
            "map_names",
        )
    }
    anchors = None
    if any(k.startswith("anchor_") for k in arrays):
        from fitting.anchoring import Anchors

        anchors = Anchors.from_arrays(arrays)
    from scenes.surface import Surface

    model = FittedModel(
        name=str(header["name"]),
        source=str(header["source"]),
        metadata=header["metadata"],
        anchors=anchors,
        surface=Surface.from_arrays(arrays),
        **tuples,
        **{f: arrays[f] for f in _ARRAY_FIELDS},
    )
    check_consistent(model)
    return model


def check_consistent(model: FittedModel) -> None:
    """ValueError naming the first disagreement between the name lists and the array shapes
    of `model` (a hand-edited header, arrays from another model)."""
    from scenes.skeleton import JOINT_NAMES

    for field_name in ("joint_names", "bone_names", "bone_bodies", "muscle_names"):
        values = getattr(model, field_name)
        if not all(isinstance(v, str) for v in values):
            raise ValueError(f"'{field_name}' holds something other than names")
    if model.joint_names != JOINT_NAMES:
        raise ValueError("'joint_names' are not the 31 cmu_mb joints")
    j, b, m = len(model.joint_names), len(model.bone_names), len(model.muscle_names)
    expected = {
        "joint_parents": (j,),
        "joint_heads": (j, 3),
        "joint_tails": (j, 3),
        "bone_segments": (b,),
        "bone_vertex_offsets": (b + 1,),
        "bone_face_offsets": (b + 1,),
        "site_offsets": (m + 1,),
        "pcsa_radii": (m,),
        "rest_lengths": (m,),
        "map_axial_scale": (len(model.map_names),),
    }
    for name, shape in expected.items():
        if np.shape(getattr(model, name)) != shape:
            raise ValueError(
                f"array {name!r} has shape {np.shape(getattr(model, name))}, "
                f"expected {shape} from the names in the header"
            )
    if len(model.bone_bodies) != b or len(model.muscle_groups) != m:
        raise ValueError("'bone_bodies' / 'muscle_groups' do not match the bones / muscles")
    if np.shape(model.slice_centres)[:1] != (m,):
        raise ValueError("array 'slice_centres' does not match the muscles")
    model.skeleton  # noqa: B018 - checks the parent order


def replace(model: FittedModel, **changes: Any) -> FittedModel:
    """A copy of `model` with some fields changed (dataclasses.replace)."""
    return dataclasses.replace(model, **changes)
