"""Finger and toe bones placed on the skin's own finger and toe joints (beyond the paper).

The paper skipped hands and feet. The 31-joint skeleton has one segment for all four fingers
(`LeftHandIndex1`), so a segment map alone would carry the generic model's straight fingers into
the skin's curled, spread ones: most phalanx vertices would land outside the skin. MakeHuman
places every finger and toe joint (its joint cubes, `Body.landmarks`), and the generic model
has a MuJoCo joint at every finger joint (`GenericModel.joint_anchors`), so each digit bone gets
its own map from its generic joint pair onto the skin's joint pair (same construction as a
segment map: axis along the bone, second axis toward the thumb, LS/LC along the axis).

The digit bones still move with their animated segment; only their rest placement (and that of
the muscle sites on them) uses these maps. Skins without landmarks (user skins) keep the
segment maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fitting.scaling import SegmentMaps, frames_from_axes

#: Digit bones are thinner relative to the skin than the hand chain scale makes them
#: (measured on john: 0.7 takes bone vertices inside the skin from 87% to 92%).
DIGIT_CROSS_FACTOR = 0.7
_NUMBER = {2: "second", 3: "third", 4: "fourth", 5: "fifth"}


def _digit_table(side: str) -> list[tuple[str, tuple[str, str], tuple[str, str], str]]:
    """(body, (generic start, generic end), (skin start, skin end), reference) for one side.

    Generic points are MuJoCo joint names, "tip:<body>" (the bone vertex farthest from the
    start) or "segment:<name>" (a skeleton joint head); skin points are joint-cube names.
    """
    s = side[0]  # "l" or "r"
    hand = "LeftHand" if side == "l" else "RightHand"
    rows = []
    for n in range(2, 6):
        rows += [
            (
                f"{_NUMBER[n]}mc_{s}",
                (f"segment:{hand}", f"mcp{n}_flexion_{s}"),
                (f"joint-{s}-hand", f"joint-{s}-finger-{n}-1"),
                "thumb",
            ),
            (
                f"{n}proxph_{s}",
                (f"mcp{n}_flexion_{s}", f"pm{n}_flexion_{s}"),
                (f"joint-{s}-finger-{n}-1", f"joint-{s}-finger-{n}-2"),
                "thumb",
            ),
            (
                f"{n}midph_{s}",
                (f"pm{n}_flexion_{s}", f"md{n}_flexion_{s}"),
                (f"joint-{s}-finger-{n}-2", f"joint-{s}-finger-{n}-3"),
                "thumb",
            ),
            (
                f"{n}distph_{s}",
                (f"md{n}_flexion_{s}", f"tip:{n}distph_{s}"),
                (f"joint-{s}-finger-{n}-3", f"joint-{s}-finger-{n}-4"),
                "thumb",
            ),
        ]
    rows += [
        (
            f"firstmc_{s}",
            (f"cmc_flexion_{s}", f"mp_flexion_{s}"),
            (f"joint-{s}-finger-1-1", f"joint-{s}-finger-1-2"),
            "index",
        ),
        (
            f"proximal_thumb_{s}",
            (f"mp_flexion_{s}", f"ip_flexion_{s}"),
            (f"joint-{s}-finger-1-2", f"joint-{s}-finger-1-3"),
            "index",
        ),
        (
            f"distal_thumb_{s}",
            (f"ip_flexion_{s}", f"tip:distal_thumb_{s}"),
            (f"joint-{s}-finger-1-3", f"joint-{s}-finger-1-4"),
            "index",
        ),
        (
            f"toes_{s}",
            (f"mtp_angle_{s}", f"tip:toes_{s}"),
            (f"joint-{s}-toe-3-1", f"joint-{s}-toe-3-4"),
            "up",
        ),
    ]
    return rows


@dataclass(frozen=True)
class DigitMaps:
    """Extra maps for digit bones: `maps` (one per entry of `bodies`), keyed by MuJoCo body."""

    bodies: tuple[str, ...]
    maps: SegmentMaps


def digit_maps(generic, body, segments: SegmentMaps) -> DigitMaps | None:
    """Maps for every finger, thumb and toe bone of `generic` onto `body`'s landmarks.

    Returns None when the body has no landmarks (user skins). Cross scales are the hand's (or
    foot's) segment cross scale, so digits keep the girth the hand chain gives them.
    """
    if not body.landmarks:
        return None
    skel_g = generic.skeleton
    names = list(segments.names)
    bodies, g0, g1, s0, s1, g_ref, s_ref, cross, seg_of = [], [], [], [], [], [], [], [], []
    for side, prefix in (("l", "Left"), ("r", "Right")):
        thumb, index = (
            ("LThumb", "LeftHandIndex1") if side == "l" else ("RThumb", "RightHandIndex1")
        )
        hand = names.index(f"{prefix}Hand")
        hand_g = skel_g.heads[skel_g.index(f"{prefix}Hand")]
        hand_s = body.skeleton.heads[body.skeleton.index(f"{prefix}Hand")]
        for bone, (ga, gb), (sa, sb), ref in _digit_table(side):
            pa, pb = _generic_point(generic, ga, None), None
            pb = _generic_point(generic, gb, pa)
            qa, qb = body.landmarks[sa], body.landmarks[sb]
            if ref == "up":
                rg = rs = np.zeros(3)
            else:
                joint = thumb if ref == "thumb" else index
                rg = skel_g.heads[skel_g.index(joint)] - hand_g
                rs = body.skeleton.heads[body.skeleton.index(joint)] - hand_s
            seg = generic.body_segment[bone]
            bodies.append(bone)
            g0.append(pa), g1.append(pb), s0.append(qa), s1.append(qb)
            g_ref.append(rg), s_ref.append(rs)
            cross.append(DIGIT_CROSS_FACTOR * segments.cross_scale[seg if ref == "up" else hand])
            seg_of.append(seg)
    g0, g1, s0, s1 = map(np.array, (g0, g1, s0, s1))
    g_len = np.linalg.norm(g1 - g0, axis=1)
    s_len = np.linalg.norm(s1 - s0, axis=1)
    g_axis = (g1 - g0) / g_len[:, None]
    s_axis = (s1 - s0) / s_len[:, None]
    use_up = np.ones(len(bodies), dtype=bool)
    maps = SegmentMaps(
        names=tuple(bodies),
        generic_heads=g0,
        skin_heads=s0,
        generic_frames=frames_from_axes(g_axis, use_up, np.array(g_ref)),
        skin_frames=frames_from_axes(s_axis, use_up, np.array(s_ref)),
        axial_scale=s_len / g_len,
        cross_scale=np.array(cross),
        generic_lengths=g_len,
        skin_lengths=s_len,
    )
    return DigitMaps(tuple(bodies), maps)


def _generic_point(generic, spec: str, start: np.ndarray | None) -> np.ndarray:
    if spec.startswith("segment:"):
        skel = generic.skeleton
        return np.array(skel.heads[skel.index(spec.split(":", 1)[1])], dtype=np.float64)
    if spec.startswith("tip:"):
        body = spec.split(":", 1)[1]
        verts = np.concatenate([b.vertices for b in generic.bones if b.body == body])
        return verts[np.argmax(np.linalg.norm(verts - start, axis=1))]
    return np.array(generic.joint_anchors[spec], dtype=np.float64)
