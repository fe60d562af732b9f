"""Where every generic bone vertex and muscle site lands on a skin (steps 1-4 of §4.2).

Each MuJoCo body is mapped by its digit map when it has one (`fitting.digits`), otherwise by
the map of the segment it moves with (`fitting.scaling`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fitting.digits import digit_maps
from fitting.scaling import SegmentMaps, segment_maps


@dataclass(frozen=True)
class Placement:
    """All maps of one fit, and which map each MuJoCo body uses.

    Attributes:
        segments: the 31 segment maps.
        maps: segment maps followed by digit maps, as one SegmentMaps (names: segment names,
            then MuJoCo body names of the digit bones).
        body_map: MuJoCo body name -> index into `maps`.
    """

    segments: SegmentMaps
    maps: SegmentMaps
    body_map: dict[str, int]

    def apply_body_points(
        self, points: np.ndarray, bodies: list[str] | tuple[str, ...]
    ) -> np.ndarray:
        """Map generic points (N, 3), point i fixed to MuJoCo body `bodies[i]`."""
        ids = np.array([self.body_map[b] for b in bodies], dtype=np.intp)
        return self.maps.apply(points, ids)


def _concat(a: SegmentMaps, b: SegmentMaps) -> SegmentMaps:
    return SegmentMaps(
        names=a.names + b.names,
        **{
            f: np.concatenate([getattr(a, f), getattr(b, f)])
            for f in (
                "generic_heads",
                "skin_heads",
                "generic_frames",
                "skin_frames",
                "axial_scale",
                "cross_scale",
                "generic_lengths",
                "skin_lengths",
            )
        },
    )


def place_generic_model(generic, body, cross_scale_override=None) -> Placement:
    """Segment maps plus digit maps (when the body has finger/toe landmarks) for `body`."""
    segments = segment_maps(generic.skeleton, body.skeleton, cross_scale_override)
    body_map = {name: seg for name, seg in generic.body_segment.items()}
    maps = segments
    digits = digit_maps(generic, body, segments)
    if digits is not None:
        offset = len(segments.names)
        maps = _concat(segments, digits.maps)
        for k, name in enumerate(digits.bodies):
            body_map[name] = offset + k
    return Placement(segments, maps, body_map)
