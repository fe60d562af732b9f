"""Muscle scaling, paper §4.2 eq. 1: M_i = M_R · M_T · M_0^-1 · M_S · M_0.

For muscle i with origin (bone point) O and insertion I in the generic model, and O_s, I_s the
same bone points after the bones were scaled and re-placed:

- M_0 moves O to the world origin and turns the direction OI onto +Z (the minimal rotation; any
  extra turn about Z cancels in M_0^-1 · M_S · M_0 because S_x = S_y);
- M_S = diag(S_x, S_y, S_z) with S_z = LM_S / LM_0 = |O_s I_s| / |OI| and
  S_x = S_y = cross_ratio · S_z (0.4 in the paper: thin enough to lie inside the skin before
  morphing dilates it);
- M_0^-1 takes the muscle back; M_T translates O to O_s;
- M_R rotates by theta = angle(OI, O_s I_s) about the axis OA = OI x O_s I_s through O_s (the
  rotation must pivot on O_s so that O_s stays put and I lands on I_s). theta comes from atan2,
  which is the paper's acos but accurate near 0 and pi; at theta ~ 0 M_R is the identity, at
  theta ~ pi (OA vanishes) the axis is a direction normal to OI, chosen deterministically.

So M_i O = O_s, M_i I = I_s, points on OI scale along the line by S_z, and offsets normal to OI
scale by S_x and turn with it. Matrices are 4x4 homogeneous, acting on column vectors.
"""

from __future__ import annotations

import numpy as np

from fitting.checks import point_array
from scenes.errors import InputError

#: The paper's cross-section scale factor S_x / S_z = S_y / S_z.
CROSS_RATIO = 0.4


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimal rotations (M, 3, 3) turning directions a (M, 3) onto b (M, 3) (non-zero, any
    length). Antiparallel pairs turn by pi about a fixed axis normal to a."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    cross = np.cross(a, b)
    s = np.linalg.norm(cross, axis=1)
    c = np.einsum("ij,ij->i", a, b)
    theta = np.arctan2(s, c)
    # Fallback axis: normal to a, built from the world axis least aligned with it.
    ref = np.zeros_like(a)
    ref[np.arange(len(a)), np.argmin(np.abs(a), axis=1)] = 1.0
    fallback = np.cross(a, ref)
    small = s <= 1e-15
    axis = np.where(small[:, None], fallback, cross)
    # Make the axis exactly normal to a: then R a = b to rounding even when s is tiny.
    axis = axis - np.einsum("ij,ij->i", axis, a)[:, None] * a
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    k = np.zeros((len(a), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    sin = np.sin(theta)[:, None, None]
    one_cos = (1.0 - np.cos(theta))[:, None, None]
    return np.eye(3)[None] + sin * k + one_cos * (k @ k)


def _homogeneous(rot: np.ndarray | None, trans: np.ndarray) -> np.ndarray:
    m = np.zeros((len(trans), 4, 4))
    m[:, :3, :3] = np.eye(3) if rot is None else rot
    m[:, :3, 3] = trans
    m[:, 3, 3] = 1.0
    return m


def eq1_matrices(
    origins: np.ndarray,
    insertions: np.ndarray,
    origins_scaled: np.ndarray,
    insertions_scaled: np.ndarray,
    cross_ratio: float = CROSS_RATIO,
) -> np.ndarray:
    """Eq. 1 for M muscles at once.

    Args:
        origins, insertions: (M, 3) origin / insertion bone points in the generic model, metres.
        origins_scaled, insertions_scaled: (M, 3) the same points in the scaled model.
        cross_ratio: S_x / S_z = S_y / S_z.

    Returns:
        (M, 4, 4) homogeneous matrices M_R · M_T · M_0^-1 · M_S · M_0.
    """
    o = point_array(origins, "origins", "M")
    i = point_array(insertions, "insertions", "M")
    os_ = point_array(origins_scaled, "origins_scaled", "M")
    is_ = point_array(insertions_scaled, "insertions_scaled", "M")
    if not (len(o) == len(i) == len(os_) == len(is_)):
        raise InputError(
            "eq1: origins, insertions, origins_scaled, insertions_scaled must have the same "
            f"length, got {len(o)}, {len(i)}, {len(os_)}, {len(is_)}"
        )
    if not (np.isfinite(cross_ratio) and cross_ratio > 0.0):
        raise InputError(f"cross_ratio: expected a positive number, got {cross_ratio}")
    d, ds = i - o, is_ - os_
    l0, ls = np.linalg.norm(d, axis=1), np.linalg.norm(ds, axis=1)
    for name, length in (("insertions - origins", l0), ("insertions_scaled - origins_scaled", ls)):
        bad = np.flatnonzero(~(length > 1e-12))
        if len(bad):
            raise InputError(f"{name}: muscle {int(bad[0])} has zero length (origin = insertion)")
    sz = ls / l0
    sx = cross_ratio * sz
    # Eq. 1's factors: M_0 takes the generic muscle to the z axis at the origin, M_S scales it,
    # M_0^-1 takes it back, M_T moves its origin to the scaled one and M_R turns it about there.
    r0 = rotation_between(d, np.broadcast_to([0.0, 0.0, 1.0], d.shape))
    to_axis = _homogeneous(r0, -np.einsum("mij,mj->mi", r0, o))
    from_axis = _homogeneous(np.transpose(r0, (0, 2, 1)), o)
    scale = np.zeros((len(o), 4, 4))
    scale[:, 0, 0], scale[:, 1, 1], scale[:, 2, 2], scale[:, 3, 3] = sx, sx, sz, 1.0
    translate = _homogeneous(None, os_ - o)
    rot = rotation_between(d, ds)
    rotate = _homogeneous(rot, os_ - np.einsum("mij,mj->mi", rot, os_))
    return rotate @ translate @ from_axis @ scale @ to_axis


def eq1_matrix(
    origin: np.ndarray,
    insertion: np.ndarray,
    origin_scaled: np.ndarray,
    insertion_scaled: np.ndarray,
    cross_ratio: float = CROSS_RATIO,
) -> np.ndarray:
    """Eq. 1 for one muscle: (4, 4) from origin, insertion, origin_scaled, insertion_scaled (3,)."""
    args = [
        np.asarray(x, dtype=np.float64).reshape(1, -1)
        for x in (origin, insertion, origin_scaled, insertion_scaled)
    ]
    return eq1_matrices(*args, cross_ratio=cross_ratio)[0]


def apply_eq1(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) eq. 1 matrix to points (..., 3), or (M, 4, 4) matrices to points
    (M, N, 3) muscle by muscle; returns points of the same shape."""
    p = np.asarray(points, dtype=np.float64)
    m = np.asarray(matrix, dtype=np.float64)
    if p.shape[-1] != 3:
        raise InputError(f"points: expected shape (..., 3), got {p.shape}")
    if m.shape == (4, 4):
        return p @ m[:3, :3].T + m[:3, 3]
    if m.ndim == 3 and m.shape[1:] == (4, 4) and p.ndim == 3 and len(p) == len(m):
        return np.einsum("mij,mnj->mni", m[:, :3, :3], p) + m[:, None, :3, 3]
    raise InputError(f"apply_eq1: matrix {m.shape} does not fit points {p.shape}")
