"""A body's skin as a Warp BVH with every point shifted to the skin's bounding-box centre.

Float32 BVH queries lose precision with the distance from the origin; shifting everything by
-`origin` makes the result independent of where the body stands (~0.1 um at 1 m). The fit's
Warp queries (`fitting.morph`, `fitting.criteria_scene`) build on this class and add the meshes
they need; it keeps every wp.Mesh alive while its id is in use.
"""

from __future__ import annotations

import numpy as np


class ShiftedScene:
    """The skin (V, 3) metres, faces (F, 3), as a wp.Mesh on `device`, shifted by -`origin`.

    Attributes: origin (3,) float64 (the skin's bounding-box centre), extent (the box's
    diagonal, metres), skin (wp.Mesh), device, wp (the warp module)."""

    def __init__(self, skin_v: np.ndarray, skin_f: np.ndarray, device: str):
        import warp as wp

        self.wp = wp
        self.device = device
        lo, hi = skin_v.min(axis=0), skin_v.max(axis=0)
        self.origin = 0.5 * (lo + hi)
        self.extent = float(np.linalg.norm(hi - lo))
        self.skin = wp.Mesh(points=self.vec3(skin_v), indices=self.ints(skin_f.ravel()))

    def vec3(self, points: np.ndarray, shift: bool = True):
        """(P, 3) points (or directions, `shift=False`) as a float32 wp.vec3 array."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if shift:
            p = p - self.origin
        return self.wp.array(p.astype(np.float32), dtype=self.wp.vec3, device=self.device)

    def floats(self, values: np.ndarray):
        return self.wp.array(np.asarray(values, np.float32), dtype=float, device=self.device)

    def ints(self, values: np.ndarray):
        return self.wp.array(np.asarray(values, np.int32), dtype=self.wp.int32, device=self.device)

    def launch(self, kernel, n: int, inputs, out_types) -> list[np.ndarray]:
        """Launch `kernel` over n threads with fresh outputs of `out_types`; their NumPy copies."""
        outs = [self.wp.empty(n, dtype=t, device=self.device) for t in out_types]
        if n:
            self.wp.launch(kernel, dim=n, inputs=inputs, outputs=outs, device=self.device)
        return [o.numpy() for o in outs]
