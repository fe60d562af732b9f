"""Left/right partners by name and the mirror about the sagittal plane, for the fit's symmetry
criteria."""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from scenes.errors import InputError

_SIDE_PATTERNS = (
    (re.compile(r"^(?P<base>.+)_(?P<side>left|right)$"), {"left": "l", "right": "r"}),
    (re.compile(r"^(?P<base>.+)_(?P<side>[lr])$"), {"l": "l", "r": "r"}),
    (re.compile(r"^(?P<side>[lr])_(?P<base>.+)$"), {"l": "l", "r": "r"}),
)


def _side(name: str) -> tuple[str, str]:
    """(side, base) of a name: side "l", "r" or "" (no side marker)."""
    for pattern, sides in _SIDE_PATTERNS:
        hit = pattern.match(name)
        if hit:
            return sides[hit.group("side")], hit.group("base")
    return "", name


def pair_left_right(names: Sequence[str]) -> tuple[list[tuple[int, int]], list[str]]:
    """Left/right partners by name: ([(left index, right index), ...], unpaired names).

    Side markers: suffix `_l`/`_r` or `_left`/`_right`, prefix `l_`/`r_`. A marked name whose
    partner with the other marker is missing pairs with the unmarked base name: MyoFullBody
    marks only the left arm muscles (`DELT1` is the right deltoid, `DELT1_left` the left one).
    Names without a marker and no marked partner are midline parts (not listed as unpaired);
    marked names left without a partner are returned as unpaired. Sorted by left name.
    """
    index = {n: i for i, n in enumerate(names)}
    by_base: dict[str, dict[str, int]] = {}
    for i, n in enumerate(names):
        side, base = _side(n)
        if side:
            if side in by_base.setdefault(base, {}):
                raise InputError(f"names: two {side!r}-side entries for {base!r} ({n!r})")
            by_base[base][side] = i
    pairs, unpaired = [], []
    for base, sides in by_base.items():
        left, right = sides.get("l"), sides.get("r")
        if left is None and base in index:
            left = index[base]
        if right is None and base in index:
            right = index[base]
        if left is None or right is None or left == right:
            unpaired.extend(names[i] for i in sides.values())
        else:
            pairs.append((left, right))
    pairs.sort(key=lambda p: names[p[0]])
    return pairs, sorted(unpaired)


def mirror_x(points: np.ndarray, sagittal_x: float) -> np.ndarray:
    """Points (..., 3) mirrored about the plane x = sagittal_x: (2 x0 - x, y, z)."""
    out = np.array(points, dtype=np.float64, copy=True)
    out[..., 0] = 2.0 * sagittal_x - out[..., 0]
    return out
