"""One mesh of a picture's scene (`exports.render`): points, triangles, colour and opacity."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class SceneMesh:
    """One mesh of a scene.

    Attributes:
        points: (N, 3) metres.  faces: (F, 3) vertex indices.
        color: (3,) or per face (F, 3) linear RGB in [0, 1].
        opacity: 1 = opaque; below 1 the mesh is a translucent layer (e.g. the skin).
        name: for messages.
    """

    points: np.ndarray
    faces: np.ndarray
    color: tuple[float, float, float] | np.ndarray
    opacity: float = 1.0
    name: str = "mesh"
