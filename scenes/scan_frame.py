"""Unit, up axis and facing of a human scan, found from the mesh alone.

A person stands 1.0-2.3 m tall (`HEIGHT_RANGE_M`), so the height along the up axis picks one
of the units in `scenes.body.UNITS_M`. The up axis and the facing are the axis-aligned
orientation (up one of +-X, +-Y, +-Z, front one of the four axes across it: 24 proper
rotations) under which the scan, scaled to unit height, lies closest to the MakeHuman template
in one of a few rest poses (`scenes.template_pose.DETECT_POSES`; symmetric mean
closest-point distance of surface samples): the head is at the
top and the face and toes point forward. The result is a rotation taking file axes to the
canonical frame (Z up, faces -Y, left +X; `scenes.frames`), so left and right follow.

`detect_frame` raises `SkinError` with what was found before any slow work when no unit makes
the mesh a person's height or no orientation looks like a person in a rest pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenes.errors import SkinError
from scenes.frames import axes_to_canonical

#: A plausible standing adult's height, metres.
HEIGHT_RANGE_M = (1.0, 2.3)
#: Surface samples compared per orientation.
FRAME_SAMPLES = 2000
#: Largest symmetric mean distance to the template (fraction of the height) that still counts
#: as a person in a rest pose. MakeHuman bodies of any shape in the rest poses, at any
#: topology, score 0.010-0.018; a 1.7 m box, cylinder or capsule 0.043-0.047.
MATCH_LIMIT = 0.035
#: The template pose that means "arms at the sides" and the score below which a scan closer to
#: it than to every rest pose is refused as such (arms-down MakeHuman bodies: ~0.01).
ARMS_DOWN = "arms down"
ARMS_DOWN_LIMIT = 0.025
AXES = {"X": 0, "Y": 1, "Z": 2}
#: Orientations (best against the A-pose) compared with every template pose.
SHORTLIST = 4
#: A scan turned about its vertical by up to this much (degrees) is turned back to face front.
HEADING_RANGE_DEG = 32.0


@dataclass(frozen=True)
class ScanFrame:
    """How a scan's file coordinates map to the canonical frame.

    Attributes:
        rotation: (3, 3) proper rotation, canonical = unit_m * rotation @ file point (the
            axis-aligned rotation of `up` / `front`, then the `heading_deg` turn).
        unit_m: metres per file unit.
        unit: the unit's name ("m", "dm", "cm", "mm"), or "" for a number given by the user.
        up: the file's up axis, e.g. "+Y" or "-Z".
        front: the file axis the subject faces, e.g. "+Z".
        height_m: extent along the up axis, metres.
        pose: the template pose that matched best (a name in
            `scenes.template_pose.DETECT_POSES`).
        match: that match's symmetric mean distance as a fraction of the height.
        heading_deg: the turn about the vertical, after the axis-aligned rotation, that
            makes the subject face front (included in `rotation`).
    """

    rotation: np.ndarray
    unit_m: float
    unit: str
    up: str
    front: str
    height_m: float
    pose: str
    match: float
    heading_deg: float = 0.0

    def to_canonical(self, points: np.ndarray) -> np.ndarray:
        """File points (..., 3) -> canonical metres."""
        return (np.asarray(points, dtype=np.float64) @ self.rotation.T) * self.unit_m

    def axes_from_canonical(self, points: np.ndarray) -> np.ndarray:
        """Canonical points (..., 3) -> the file's axes turned back by `heading_deg` only (still
        metres): what a skeleton JSON with `up` / `front` labels describes."""
        turn = heading_rotation(np.radians(self.heading_deg))
        return np.asarray(points, dtype=np.float64) @ turn

    def describe(self) -> str:
        """One line: unit, up, front, height, pose."""
        unit = self.unit or f"{self.unit_m:g} m"
        turned = f" turned {self.heading_deg:+.0f} deg" if self.heading_deg else ""
        return (
            f"unit {unit}, up {self.up}, facing {self.front}{turned}, "
            f"height {self.height_m:.3f} m, {self.pose} pose "
            f"(template match {100 * self.match:.1f} % of the height)"
        )


def axis_label(axis: int, sign: float) -> str:
    return f"{'+' if sign > 0 else '-'}{'XYZ'[axis]}"


def parse_axis(text: str) -> tuple[int, float]:
    """ "Y", "+Y", "-Z", "x" -> (axis index, sign). Raises SkinError."""
    t = text.strip().upper()
    sign = -1.0 if t.startswith("-") else 1.0
    t = t.lstrip("+-")
    if t not in AXES:
        raise SkinError(
            f"--up: expected X, Y or Z with an optional sign (e.g. Y, -Z), got {text!r}"
        )
    return AXES[t], sign


def candidate_rotations(up: tuple[int, float] | None = None) -> list[tuple[np.ndarray, str, str]]:
    """Proper rotations R (file -> canonical axes) with the file's up axis to +Z and a file
    axis across it to -Y (the facing); all 24, or the 4 of a given `up`."""
    out = []
    for ua in range(3):
        for us in (1.0, -1.0):
            if up is not None and (ua, us) != up:
                continue
            for fa in range(3):
                if fa == ua:
                    continue
                for fs in (1.0, -1.0):
                    up_label, front_label = axis_label(ua, us), axis_label(fa, fs)
                    rot = axes_to_canonical(up_label, front_label)
                    out.append((rot, up_label, front_label))
    return out


def surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0):
    """(count, 3) points spread over the surface by area (deterministic for a seed)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    rng = np.random.default_rng(seed)
    total = area.sum()
    if not total > 0:
        return vertices[rng.integers(0, len(vertices), count)]
    tri = rng.choice(len(faces), size=count, p=area / total)
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    return (1 - s)[:, None] * a[tri] + (s * (1 - r2))[:, None] * b[tri] + (s * r2)[:, None] * c[tri]


def normalise(points: np.ndarray) -> np.ndarray:
    """Canonical-axis points scaled to unit height, feet at z = 0, the trunk (30-60 % of the
    height) centred on x = y = 0."""
    z0, z1 = points[:, 2].min(), points[:, 2].max()
    h = max(z1 - z0, 1e-12)
    p = (points - [0.0, 0.0, z0]) / h
    band = (p[:, 2] > 0.3) & (p[:, 2] < 0.6)
    centre = np.median(p[band, :2], axis=0) if band.any() else np.median(p[:, :2], axis=0)
    p[:, :2] -= centre
    return p


def _match(a: np.ndarray, tree_a, b: np.ndarray, tree_b) -> float:
    """Symmetric mean closest-point distance of point sets `a` and `b` (with their trees)."""
    d_ab, _ = tree_b.query(a)
    d_ba, _ = tree_a.query(b)
    return 0.5 * (float(d_ab.mean()) + float(d_ba.mean()))


def pick_unit(height: float, unit: str | float | None, where: str) -> tuple[float, str]:
    """Metres per file unit: the given `unit`, or the one that makes `height` (file units) a
    person's height. Raises SkinError saying what was found."""
    from scenes.body import UNITS_M

    lo, hi = HEIGHT_RANGE_M
    if unit is not None:
        unit_m = UNITS_M[unit] if isinstance(unit, str) else float(unit)
        name = unit if isinstance(unit, str) else ""
        if not lo <= height * unit_m <= hi:
            raise SkinError(
                f"{where}: {height:.4g} units tall along the up axis = {height * unit_m:.3f} m "
                f"with --unit {unit}; expected a person {lo}-{hi} m tall"
            )
        return unit_m, name
    for name, unit_m in UNITS_M.items():
        if lo <= height * unit_m <= hi:
            return unit_m, name
    options = ", ".join(f"{height * m:.3g} m in {n}" for n, m in UNITS_M.items())
    raise SkinError(
        f"{where}: the mesh is {height:.4g} units tall along its up axis ({options}); "
        f"expected a person {lo}-{hi} m tall: give --unit (m, dm, cm, mm) and --up if it is one"
    )


def detect_frame(
    vertices: np.ndarray,
    faces: np.ndarray,
    where: str,
    unit: str | float | None = None,
    up: str | None = None,
) -> ScanFrame:
    """Find the unit, up axis and facing of a scan (file coordinates, (V, 3), faces (F, 3)).

    `unit` (a `UNITS_M` name or metres per unit) and `up` ("Y", "-Z", ...) override the
    detection. Raises SkinError, naming `where`, for an implausible height or shape.
    """
    from scipy.spatial import cKDTree

    from scenes.autorig import template_surface
    from scenes.template_pose import DETECT_POSES, template_rig

    up_axis = parse_axis(up) if up else None
    samples = surface_samples(vertices, faces, FRAME_SAMPLES)
    templates = {}
    for pose in DETECT_POSES:
        t = normalise(
            surface_samples(template_surface(pose), template_rig().faces, FRAME_SAMPLES, 2)
        )
        templates[pose] = (cKDTree(t), t)
    # Every orientation against the first pose, then the best few against all poses.
    first = next(iter(templates.values()))
    scored = []
    for rot, up_label, front_label in candidate_rotations(up_axis):
        p = normalise(samples @ rot.T)
        tree_p = cKDTree(p)
        score = _match(p, tree_p, first[1], first[0])
        scored.append((score, rot, up_label, front_label, p, tree_p))
    scored.sort(key=lambda item: item[0])
    best: dict[bool, tuple] = {}  # arms down or not -> (score, rot, up, front, pose)
    for _, rot, up_label, front_label, p, tree_p in scored[:SHORTLIST]:
        for pose, (tree, pts) in templates.items():
            score = _match(p, tree_p, pts, tree)
            down = pose == ARMS_DOWN
            if down not in best or score < best[down][0]:
                best[down] = (score, rot, up_label, front_label, pose)
    score, rot, up_label, front_label, pose = best[False]
    arms_down = best[True][0] < min(score, ARMS_DOWN_LIMIT)
    if arms_down:
        rot, up_label, front_label = best[True][1:4]
    along = (vertices @ rot.T)[:, 2]
    height = float(along.max() - along.min())
    unit_m, unit_name = pick_unit(height, unit, where)
    if arms_down:
        raise SkinError(
            f"{where}: found a person {height * unit_m:.3f} m tall (up {up_label}, facing "
            f"{front_label}) with the arms down at the sides; expected a rest pose with the "
            "arms away from the body (A-pose or T-pose), so that arms and torso can be told apart"
        )
    if score > MATCH_LIMIT:
        raise SkinError(
            f"{where}: does not look like a person standing in an A- or T-pose: found "
            f"{height * unit_m:.3f} m tall along {up_label}, closest to the template's "
            f"{pose} pose facing {front_label} but {100 * score:.1f} % of the height off on "
            f"average (at most {100 * MATCH_LIMIT:.1f} % expected; arms must be away from the "
            "body, legs apart or together, no props)"
        )
    tree, pts = templates[pose]
    yaw, score = _refine_heading(samples @ rot.T, tree, pts, score)
    return ScanFrame(
        heading_rotation(yaw) @ rot,
        unit_m,
        unit_name,
        up_label,
        front_label,
        height * unit_m,
        pose,
        score,
        float(np.degrees(yaw)),
    )


def heading_rotation(yaw: float) -> np.ndarray:
    """(3, 3) rotation by `yaw` radians about the canonical vertical (Z)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _refine_heading(points: np.ndarray, tree, pts: np.ndarray, score: float):
    """The turn about the vertical within +-`HEADING_RANGE_DEG` (whole-degree steps, coarse
    to fine) that brings axis-aligned `points` closest to the template; (yaw rad, score)."""
    from scipy.spatial import cKDTree

    best_yaw, best = 0.0, score
    for step in (8.0, 2.0, 1.0):
        centre = best_yaw
        for k in (-2, -1, 1, 2) if step < 8.0 else range(-4, 5):
            yaw = centre + np.radians(step * k)
            if abs(np.degrees(yaw)) > HEADING_RANGE_DEG or k == 0:
                continue
            p = normalise(points @ heading_rotation(yaw).T)
            value = _match(p, cKDTree(p), pts, tree)
            if value < best:
                best_yaw, best = yaw, value
    return best_yaw, best
