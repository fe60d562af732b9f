"""Standing on the floor: a vertical correction of a retargeted clip so its feet neither sink
nor float, and the floor figures of a played clip (height of the lowest skin point, foot
sliding).

**Lowest skin point.** The skin is posed by linear blend skinning with the model's weights
(`lbs_indices`, `lbs_weights`) from each segment's rigid motion; its lowest point per frame is
what touches the floor (z = 0). The deformation moves the soles by a few millimetres at most
(the feet are anchored to their bones), so LBS is a good and cheap stand-in for it.

**Support.** A frame is a support frame when a foot carries the body: the lowest skin point,
followed as a material point (the same vertex one frame earlier and later), moves slower than
`SUPPORT_SPEED` (a planted foot stays put; a swinging foot or a body in flight moves at metres
per second; a trailing foot can be still horizontally while it lifts, hence the speed in 3-D).
A clip that plays in place slides its planted foot backwards at walking speed, so there only
the vertical speed counts (after the correction below).

**Correction (vertical only; horizontal motion is never changed).**

- A clip without root positions (it plays in place, our root held at its rest height) is shifted
  on every frame so that its lowest point touches the floor.
- A clip with root positions keeps its vertical motion except for the offset between the
  mocap's feet and ours (other proportions and other feet: the CMU walk's heel goes 4 cm into
  our floor): on support frames the shift puts the lowest point on the floor; between support
  frames (flight, or a jump) the shift is interpolated linearly, so the flight arc is the
  mocap's, and raised where that would still take a point below the floor.

No foot locking (leg IK pinning a planted foot): it would change the mocap's joint angles, and
sliding is reported instead (`FloorStats`); the tracked drive holds the feet with floor contact
and friction.
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: Speed (m/s) of the lowest skin point below which a foot carries the body.
SUPPORT_SPEED = 0.5
#: Frames per chunk when skinning a whole clip (bounds the memory to chunk x V x K x 3).
_CHUNK = 16


def segment_motion_of(moved) -> tuple[np.ndarray, np.ndarray]:
    """Rigid motion (R (F, J, 3, 3), t (F, J, 3)) of every segment of a
    `sim.retarget.RetargetedMotion` from its rest pose: p = R p_rest + t, metres."""
    rot = moved.deltas
    heads = moved.skeleton.heads
    trans = moved.positions() - np.einsum("fjab,jb->fja", rot, heads)
    return rot, trans


def _skin(rest, indices, weights, rot, trans, vertices=None) -> np.ndarray:
    """LBS points (F, V', 3) for frames of rot (F, J, 3, 3), trans (F, J, 3); all vertices or
    the given (V',) subset (then per frame: vertices is (F,) and V' = 1)."""
    if vertices is None:
        idx, w, p = indices, weights.astype(np.float64), rest
        r = rot[:, idx]  # (F, V, K, 3, 3)
        t = trans[:, idx]
        moved = np.einsum("fvkab,vb->fvka", r, p) + t
        return np.einsum("fvka,vk->fva", moved, w)
    f = np.arange(len(vertices))
    idx = indices[vertices]  # (F, K)
    w = weights[vertices].astype(np.float64)
    r = rot[f[:, None], idx]  # (F, K, 3, 3)
    t = trans[f[:, None], idx]
    moved = np.einsum("fkab,fb->fka", r, rest[vertices]) + t
    return np.einsum("fka,fk->fa", moved, w)[:, None, :]


@dataclasses.dataclass(frozen=True)
class FloorTrack:
    """The lowest skin point of every frame.

    Attributes:
        heights: (F,) float64 height of the lowest skin point above the floor, m.
        vertices: (F,) int64 the skin vertex that is lowest.
        velocities: (F, 3) float64 velocity of that vertex as a material point, m/s (central
            differences, one-sided at the ends; 0 for a single frame).
        support: (F,) bool speed < `SUPPORT_SPEED`.
    """

    heights: np.ndarray
    vertices: np.ndarray
    velocities: np.ndarray
    support: np.ndarray


def floor_track(rest, indices, weights, rot, trans, fps: float) -> FloorTrack:
    """The lowest point of the LBS skin of rest (V, 3) posed by rot/trans (F, J, ...)."""
    rest = np.asarray(rest, dtype=np.float64)
    frames = len(rot)
    heights = np.empty(frames)
    verts = np.empty(frames, dtype=np.int64)
    for a in range(0, frames, _CHUNK):
        z = _skin(rest, indices, weights, rot[a : a + _CHUNK], trans[a : a + _CHUNK])[..., 2]
        verts[a : a + _CHUNK] = np.argmin(z, axis=1)
        heights[a : a + _CHUNK] = z[np.arange(len(z)), verts[a : a + _CHUNK]]
    if frames == 1:
        return FloorTrack(heights, verts, np.zeros((1, 3)), np.ones(1, dtype=bool))
    prev = np.maximum(np.arange(frames) - 1, 0)
    nxt = np.minimum(np.arange(frames) + 1, frames - 1)
    p0 = _skin(rest, indices, weights, rot[prev], trans[prev], verts)[:, 0]
    p1 = _skin(rest, indices, weights, rot[nxt], trans[nxt], verts)[:, 0]
    velocities = (p1 - p0) * (fps / (nxt - prev))[:, None]
    support = np.linalg.norm(velocities, axis=1) < SUPPORT_SPEED
    return FloorTrack(heights, verts, velocities, support)


def vertical_correction(track: FloorTrack, in_place: bool) -> np.ndarray:
    """(F,) float64 upward shift (m) of the whole body per frame (module docstring)."""
    h = track.heights
    if in_place:
        return -h
    support = np.flatnonzero(track.support)
    if support.size == 0:
        return np.full_like(h, -h.min())
    shift = np.interp(np.arange(len(h)), support, -h[support])
    return np.maximum(shift, -h)


def ground_motion(moved, rest, indices, weights):
    """`moved` (a RetargetedMotion) with its root shifted vertically so it stands on the floor
    (module docstring); a JSON-ready dict describing what was done; and the (F,) bool support
    frames (a foot carries the body)."""
    rot, trans = segment_motion_of(moved)
    track = floor_track(rest, indices, weights, rot, trans, moved.fps)
    shift = vertical_correction(track, moved.in_place)
    root = moved.root_positions.copy()
    root[:, 2] += shift
    out = dataclasses.replace(moved, root_positions=root, _positions=None)
    support = track.support
    if moved.in_place and len(shift) > 1:
        vz = track.velocities[:, 2] + np.gradient(shift) * moved.fps
        support = np.abs(vz) < SUPPORT_SPEED / 2
    how = (
        "no root positions in the clip: lowest skin point put on the floor on every frame"
        if moved.in_place
        else "root positions kept, lowest skin point put on the floor on support frames"
    )
    info = {
        "grounding": how + " (vertical shift only)",
        "shift_min_m": float(shift.min()),
        "shift_max_m": float(shift.max()),
    }
    return out, info, support


class FloorStats:
    """Floor figures of played skin frames, accumulated frame by frame (`add`, `result`).

    Per frame: the lowest skin point's height (m) and, on support frames (given: a foot
    carries the body, see `ground_motion`), the horizontal speed (m/s) of that vertex since the
    previous frame (a material point: the sliding of the supporting foot).
    """

    def __init__(self, fps: float) -> None:
        self.fps = float(fps)
        self.prev: np.ndarray | None = None
        self.heights: list[float] = []
        self.support: list[bool] = []
        self.sliding: list[float] = []

    def add(self, points: np.ndarray, support: bool) -> None:
        p = np.asarray(points, dtype=np.float64)
        v = int(np.argmin(p[:, 2]))
        self.heights.append(float(p[v, 2]))
        self.support.append(bool(support))
        if support and self.prev is not None:
            self.sliding.append(float(np.linalg.norm(p[v, :2] - self.prev[v, :2]) * self.fps))
        self.prev = p

    def result(self) -> dict[str, float]:
        """JSON-ready: lowest_min_m / lowest_max_m (lowest skin point, most below and most
        above the floor), frames_below_5mm (fraction), support_fraction, and on support frames
        support_max_above_m, support_above_10mm (fraction), sliding_median_mps and
        sliding_p95_mps."""
        h = np.asarray(self.heights)
        sup = np.asarray(self.support, dtype=bool)
        out = {
            "lowest_min_m": float(h.min()),
            "lowest_max_m": float(h.max()),
            "frames_below_5mm": float(np.mean(h < -0.005)),
            "support_fraction": float(sup.mean()),
        }
        if sup.any():
            out["support_max_above_m"] = float(h[sup].max())
            out["support_above_10mm"] = float(np.mean(h[sup] > 0.01))
        if self.sliding:
            out["sliding_median_mps"] = float(np.median(self.sliding))
            out["sliding_p95_mps"] = float(np.percentile(self.sliding, 95))
        return out
