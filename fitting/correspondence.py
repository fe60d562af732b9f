"""Skeleton correspondence: the generic model's skeleton and the skin's, joint by joint."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenes.errors import InputError
from scenes.skeleton import Skeleton


@dataclass(frozen=True)
class Correspondence:
    """Joint-by-joint pairing of two skeletons.

    Attributes:
        names: the paired joint names, in the generic skeleton's order.
        generic_index: (J,) index of each name in the generic skeleton.
        skin_index: (J,) index of each name in the skin skeleton.
        extra_skin_joints: joints only the skin has (e.g. extra finger or toe joints); they are
            kept in the skin skeleton but drive no generic segment.
    """

    names: tuple[str, ...]
    generic_index: np.ndarray
    skin_index: np.ndarray
    extra_skin_joints: tuple[str, ...]


def match_skeletons(generic: Skeleton, skin: Skeleton) -> Correspondence:
    """Pair every generic joint with the skin joint of the same name.

    Raises InputError naming every generic joint the skin lacks, and any joint whose parent
    differs between the two skeletons (the segments would not mean the same bone).
    """
    missing = [n for n in generic.names if n not in skin.names]
    if missing:
        raise InputError(
            f"skin skeleton lacks {len(missing)} joint(s) of the generic model: "
            + ", ".join(missing)
        )
    generic_index = np.arange(len(generic.names), dtype=np.int32)
    skin_index = np.array([skin.index(n) for n in generic.names], dtype=np.int32)
    wrong_parent = []
    for gi, si in zip(generic_index, skin_index, strict=True):
        gp, sp = generic.parents[gi], skin.parents[si]
        g_parent = generic.names[gp] if gp >= 0 else ""
        s_parent = skin.names[sp] if sp >= 0 else ""
        if g_parent != s_parent:
            wrong_parent.append(
                f"{generic.names[gi]} (generic parent {g_parent or 'none'}, "
                f"skin parent {s_parent or 'none'})"
            )
    if wrong_parent:
        raise InputError("skeletons disagree on parents: " + "; ".join(wrong_parent))
    extra = tuple(n for n in skin.names if n not in generic.names)
    return Correspondence(tuple(generic.names), generic_index, skin_index, extra)
