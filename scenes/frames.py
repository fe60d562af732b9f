"""The one place where foreign coordinate frames, units and quaternion orders are converted.

Canonical frame (the generic model's): right-handed, Z up, the subject faces -Y, the subject's
left is +X, metres. MakeHuman (Y up, decimetres, faces +Z) and CMU BVH (Y up, ASF units, faces
+Z) share the same axis convention and differ only in unit, so one rotation serves both:
(x, y, z) -> (x, -z, y). Its determinant is +1, so handedness and triangle winding are kept.

Quaternions: MuJoCo stores (w, x, y, z); Warp and USD store (x, y, z, w).
"""

from __future__ import annotations

import numpy as np

#: Rotation taking Y-up, faces-+Z coordinates to the canonical Z-up, faces--Y frame.
YUP_TO_CANONICAL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

#: MakeHuman mesh unit in metres (decimetres).
MAKEHUMAN_UNIT_M = 0.1
#: CMU ASF/BVH length unit in metres.
CMU_UNIT_M = 0.056444


def yup_points_to_canonical(points: np.ndarray, unit_m: float) -> np.ndarray:
    """Convert Y-up points (..., 3) in a foreign unit to canonical metres (..., 3), float64."""
    points = np.asarray(points, dtype=np.float64)
    return (points @ YUP_TO_CANONICAL.T) * unit_m


def axis_vector(label: str) -> np.ndarray:
    """ "+X", "-Z", "Y" ... -> the signed unit vector (3,). Raises ValueError."""
    t = label.strip().upper()
    sign = -1.0 if t.startswith("-") else 1.0
    t = t.lstrip("+-")
    if t not in ("X", "Y", "Z"):
        raise ValueError(f"expected X, Y or Z with an optional sign, got {label!r}")
    v = np.zeros(3)
    v["XYZ".index(t)] = sign
    return v


def axes_to_canonical(up: str, front: str) -> np.ndarray:
    """(3, 3) proper rotation taking a file's axes, whose `up` and `front` (the direction the
    subject faces) are signed axis labels, to the canonical frame: canonical = R @ point.

    The subject's left is up x front, as in the canonical frame (Z x -Y = +X), so the
    rotation has determinant +1 and triangle winding is kept. Raises ValueError when `up` and
    `front` are not perpendicular.
    """
    u, f = axis_vector(up), axis_vector(front)
    if abs(float(u @ f)) > 0.5:
        raise ValueError(f"up {up!r} and front {front!r} must be different axes")
    return np.stack([np.cross(u, f), -f, u])


def yup_rotations_to_canonical(rotations: np.ndarray) -> np.ndarray:
    """Convert rotation matrices (..., 3, 3) expressed in a Y-up frame to the canonical frame."""
    rotations = np.asarray(rotations, dtype=np.float64)
    return YUP_TO_CANONICAL @ rotations @ YUP_TO_CANONICAL.T


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """MuJoCo order (..., 4) = (w, x, y, z) to Warp/USD order (x, y, z, w)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """Warp/USD order (..., 4) = (x, y, z, w) to MuJoCo order (w, x, y, z)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)
