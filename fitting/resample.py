"""Muscle resampling (paper §4.3): any muscle becomes 5 elliptic slices plus its two end points.

`resample_muscle` does it for a muscle mesh: a Bezier curve through the action-line points, slice
planes normal to it at fixed fractions of its arc length, `n_rays` rays from the curve point in
each plane, nearest hits by Möller-Trumbore (Warp), a direct ellipse fit to each slice's hits.
`slices_from_pcsa` makes the same object for a muscle that has no mesh (the generic MyoFullBody
muscles): circles of the PCSA radius with a belly profile. `muscle_mesh` rebuilds a closed
triangle mesh from either.

Slice positions: the paper shoots rays from "the middle five points" of seven action-line
points; our action lines have 2 to 12 sites at uneven spacing, so the slices sit instead at
arc-length fractions k / (n_slices + 1), k = 1..n_slices (1/6 .. 5/6 for 5 slices), which is
the paper's layout when its seven points are evenly spaced.

Frames: columns (u, v, tangent) of a rotation-minimising frame (`fitting.bezier.slice_frames`).
Each ellipse is stored as its centre and two 3D axis vectors `axes[k] = (A0, A1)` whose lengths
are `semi_axes[k]`; A0 is the axis nearer to u (`angles[k]` in [-pi/4, pi/4) is its angle from u
towards v), A1 = the other one, on the v side, so (A0, A1, tangent) is right-handed and the
labels stay consistent from slice to slice along the muscle.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from fitting.bezier import arclength_params, bezier_eval, fit_bezier, slice_frames
from fitting.ellipse import EllipseFitError, fit_ellipse_2d
from scenes.errors import InputError
from scenes.muscle_mesh import loft_faces, slice_samples


@dataclass(frozen=True, eq=False)
class ResampledMuscle:
    """A muscle as n_slices (S) ellipses plus its origin and insertion; metres throughout.
    `to_arrays` / `from_arrays` round-trip it through a dict of arrays (e.g. an .npz)."""

    origin: np.ndarray  #: (3,) first action-line point.
    insertion: np.ndarray  #: (3,) last action-line point.
    centres: np.ndarray  #: (S, 3) ellipse centres (in the slice planes).
    frames: np.ndarray  #: (S, 3, 3) slice frames, columns (u, v, tangent).
    axes: np.ndarray  #: (S, 2, 3) ellipse axis vectors A0 (near u), A1; |A_i| = semi_axes.
    semi_axes: np.ndarray  #: (S, 2) lengths of A0 and A1.
    angles: np.ndarray  #: (S,) angle of A0 from u towards v, radians in [-pi/4, pi/4).
    control_points: np.ndarray  #: (D+1, 3) action-line Bezier curve.
    params: np.ndarray  #: (S,) Bezier parameters of the slice planes.
    fractions: np.ndarray  #: (S,) arc-length fractions of the slice planes.

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The fields as a dict of float64 arrays, keyed by field name."""
        return {f.name: np.asarray(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_arrays(cls, arrays) -> ResampledMuscle:
        """Inverse of `to_arrays` (any mapping with those keys, e.g. an opened .npz)."""
        missing = [f.name for f in fields(cls) if f.name not in arrays]
        if missing:
            raise InputError(f"resampled muscle: missing arrays {missing}")
        return cls(**{f.name: np.asarray(arrays[f.name], dtype=np.float64) for f in fields(cls)})

    @property
    def n_slices(self) -> int:
        return len(self.centres)

    @property
    def areas(self) -> np.ndarray:
        """(S,) ellipse areas pi a b, square metres."""
        return np.pi * self.semi_axes[:, 0] * self.semi_axes[:, 1]

    @property
    def curve_points(self) -> np.ndarray:
        """(S, 3) action-line points of the slice planes (the ray origins)."""
        return bezier_eval(self.control_points, self.params)


def default_fractions(n_slices: int) -> np.ndarray:
    """Arc-length fractions k / (n + 1), k = 1..n, of n evenly spaced inner slices: (n,)."""
    if n_slices < 1:
        raise InputError(f"n_slices: expected at least 1 slice, got {n_slices}")
    return np.arange(1, n_slices + 1) / (n_slices + 1.0)


def _slice_layout(action_points, n_slices, fractions, degree, reference):
    ctrl = fit_bezier(action_points, degree)
    fr = default_fractions(n_slices) if fractions is None else np.asarray(fractions, float)
    if fr.shape != (n_slices,):
        raise InputError(f"fractions: expected {n_slices} values, got shape {fr.shape}")
    if not np.all((fr > 0.0) & (fr < 1.0)) or np.any(np.diff(fr) <= 0.0):
        raise InputError(f"fractions: expected increasing values strictly inside (0, 1): {fr}")
    t = arclength_params(ctrl, fr)
    return ctrl, fr, t, bezier_eval(ctrl, t), slice_frames(ctrl, t, reference)


def _axes_near_u(frames, semi_major_minor, phi):
    """Relabel ellipses (major/minor at angle phi from u) so that A0 is the axis nearer u."""
    quarter = 0.5 * np.pi
    psi = np.mod(phi + 0.25 * np.pi, quarter) - 0.25 * np.pi
    k = np.rint((phi - psi) / quarter).astype(int)
    swap = (k % 2) != 0
    semi = np.where(swap[:, None], semi_major_minor[:, ::-1], semi_major_minor)
    u, v = frames[:, :, 0], frames[:, :, 1]
    c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
    a0 = (c * u + s * v) * semi[:, 0:1]
    a1 = (-s * u + c * v) * semi[:, 1:2]
    return np.stack([a0, a1], axis=1), semi, psi


def resample_muscle(
    vertices: np.ndarray,
    faces: np.ndarray,
    action_points: np.ndarray,
    n_slices: int = 5,
    n_rays: int = 20,
    device: str = "cpu",
    *,
    fractions: np.ndarray | None = None,
    degree: int | None = None,
    reference: np.ndarray | None = None,
    name: str = "muscle",
) -> ResampledMuscle:
    """Resample a muscle mesh into elliptic slices (paper §4.3).

    Args:
        vertices: (V, 3) muscle mesh vertices, metres.
        faces: (F, 3) triangles (any winding; need not be watertight where no ray goes).
        action_points: (P, 3) origin, via points, insertion; the curve must run inside the mesh.
        n_slices: number of slices S.
        n_rays: rays per slice, 2 pi / n_rays apart, starting along u (at least 5).
        device: Warp device for the ray casting.
        fractions: (S,) arc-length fractions of the slices (default k / (S + 1)).
        degree: Bezier degree (default `fit_bezier`'s).
        reference: (3,) direction u starts from at the origin (default `slice_frames`').
        name: used in error messages.

    Returns:
        ResampledMuscle; origin and insertion are the first and last action points.

    Raises:
        InputError: bad arrays, or a slice where fewer than 5 rays hit the mesh or the hits
            do not determine an ellipse (message names the muscle and the slice).
    """
    from fitting.raycast import cast_rays

    if n_rays < 5:
        raise InputError(f"{name}: n_rays must be at least 5 to fit an ellipse, got {n_rays}")
    verts = np.asarray(vertices, dtype=np.float64)
    ctrl, fr, t, centres0, frames = _slice_layout(
        action_points, n_slices, fractions, degree, reference
    )
    theta = 2.0 * np.pi * np.arange(n_rays) / n_rays
    cos, sin = np.cos(theta), np.sin(theta)
    # dirs[k, j] = cos(theta_j) u_k + sin(theta_j) v_k
    dirs = cos[None, :, None] * frames[:, None, :, 0] + sin[None, :, None] * frames[:, None, :, 1]
    origins = np.repeat(centres0[:, None, :], n_rays, axis=1)
    if verts.ndim == 2 and verts.shape[1] == 3 and len(verts):
        max_t = 1.01 * float(np.linalg.norm(np.ptp(verts, axis=0))) + 1e-9
    else:
        max_t = np.inf  # cast_rays reports the bad array
    hit_t, _ = cast_rays(verts, faces, origins.reshape(-1, 3), dirs.reshape(-1, 3), max_t, device)
    hit_t = hit_t.reshape(n_slices, n_rays)

    centres = np.empty((n_slices, 3))
    semi = np.empty((n_slices, 2))
    phi = np.empty(n_slices)
    for k in range(n_slices):
        ok = np.isfinite(hit_t[k])
        if ok.sum() < 5:
            raise InputError(
                f"{name}: slice {k} (arc-length fraction {fr[k]:.3f}): only {ok.sum()} of "
                f"{n_rays} rays hit the mesh; the action line must run inside the muscle mesh"
            )
        pts2d = np.column_stack([hit_t[k, ok] * cos[ok], hit_t[k, ok] * sin[ok]])
        try:
            (cx, cy), semi[k], phi[k] = fit_ellipse_2d(pts2d)
        except EllipseFitError as exc:
            raise InputError(f"{name}: slice {k}: ellipse fit failed: {exc}") from exc
        centres[k] = centres0[k] + cx * frames[k, :, 0] + cy * frames[k, :, 1]

    axes, semi_axes, angles = _axes_near_u(frames, semi, phi)
    pts = np.asarray(action_points, dtype=np.float64)
    return ResampledMuscle(
        origin=pts[0].copy(),
        insertion=pts[-1].copy(),
        centres=centres,
        frames=frames,
        axes=axes,
        semi_axes=semi_axes,
        angles=angles,
        control_points=ctrl,
        params=t,
        fractions=fr,
    )


#: Belly profiles for `slices_from_pcsa`: slice radius / PCSA radius at arc-length fraction f.
BELLY_PROFILES = {
    "sine": lambda f: np.sin(np.pi * f),
    "uniform": lambda f: np.ones_like(f),
}


def slices_from_pcsa(
    sites: np.ndarray,
    radius: float,
    n_slices: int = 5,
    profile: str = "sine",
    *,
    fractions: np.ndarray | None = None,
    degree: int | None = None,
    reference: np.ndarray | None = None,
) -> ResampledMuscle:
    """First slices of a muscle without a mesh: circles on its action line.

    Args:
        sites: (S, 3) action-line sites (origin, via points, insertion), metres.
        radius: PCSA radius sqrt(PCSA / pi), metres: the belly (largest) slice radius.
        n_slices: number of slices.
        profile: "sine": slice radius = radius * sin(pi f) at arc-length fraction f (0.5, 0.87,
            1, 0.87, 0.5 for 5 slices), tapering to the tendons; "uniform": radius everywhere.
        fractions, degree, reference: as in `resample_muscle`.

    Returns:
        ResampledMuscle of circles (semi_axes = (r, r), A0 = r u, A1 = r v, angles 0) centred on
        the curve. Volume of `muscle_mesh` of it (straight line of length L, 5 slices, many
        points around): sine 0.4777 pi radius² L, the continuous sin² profile giving
        0.5 pi radius² L; uniform 7/9 pi radius² L (a cylinder with conical ends).
    """
    r0 = float(radius)
    if not (np.isfinite(r0) and r0 > 0.0):
        raise InputError(f"radius: expected a positive PCSA radius in metres, got {radius}")
    if profile not in BELLY_PROFILES:
        raise InputError(f"profile: expected one of {sorted(BELLY_PROFILES)}, got {profile!r}")
    ctrl, fr, t, centres, frames = _slice_layout(sites, n_slices, fractions, degree, reference)
    r = r0 * BELLY_PROFILES[profile](fr)
    pts = np.asarray(sites, dtype=np.float64)
    return ResampledMuscle(
        origin=pts[0].copy(),
        insertion=pts[-1].copy(),
        centres=centres,
        frames=frames,
        axes=np.stack([frames[:, :, 0], frames[:, :, 1]], axis=1) * r[:, None, None],
        semi_axes=np.column_stack([r, r]),
        angles=np.zeros(n_slices),
        control_points=ctrl,
        params=t,
        fractions=fr,
    )


def muscle_mesh(resampled: ResampledMuscle, n_around: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle mesh of a resampled muscle: rings of `n_around` points on each ellipse,
    joined slice to slice, with triangle fans to the origin and the insertion.

    Returns:
        vertices (1 + S n_around + 1, 3): origin, ring 0 .. ring S-1, insertion (ring k point j
        = centre_k + cos(2 pi j / n) A0_k + sin(2 pi j / n) A1_k); faces (2 S n_around, 3) int32,
        wound counter-clockwise seen from outside (outward normals, positive volume) and
        watertight, for any slice shapes.
    """
    faces, _ = loft_faces(resampled.n_slices, n_around)
    rings = slice_samples(resampled.centres, resampled.axes, n_around)
    verts = np.concatenate(
        [resampled.origin[None], rings.reshape(-1, 3), resampled.insertion[None]]
    )
    return verts, faces
