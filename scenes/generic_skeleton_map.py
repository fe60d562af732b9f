"""The documented tables that tie MyoFullBody (musclemimic-models) to the `cmu_mb` skeleton.

Four tables, all plain data, read by `scenes.generic_model`:

`JOINT_MAP`: for every `cmu_mb` joint (in `scenes.skeleton.JOINT_NAMES` order) where its head
(the joint centre) and its tail sit on the generic model, as landmark specs evaluated at the
rest pose. A spec is a tuple whose first item names the rule:

    ("anchor", J)            the MJCF joint J's world anchor (`data.xanchor`).
    ("anchor_mid", A, B)     midpoint of the anchors of MJCF joints A and B.
    ("joint", N)             the head of the already placed cmu_mb joint N (same point).
    ("joint_mid", N, M)      midpoint of the heads of cmu_mb joints N and M.
    ("mesh_end", MESH, END)  centroid of the vertices of bone mesh MESH lying within
                             `MESH_END_SLAB_M` of its lowest ("bottom") or highest ("top") z.
    ("mesh_proximal", MESH, A, B)
                             the point on the line from anchor A toward anchor B at the
                             farthest projection of MESH's vertices on that direction
                             (the proximal end of a bone that starts at B's side of A).
    ("child", N)             tail only: the head of cmu_mb joint N (the main child).
    ("extent", DIR)          tail only, for leaves: head + u * max((v - head) . u) over the
                             vertices v of the segment's own bones, u = +Z for "up", or the
                             horizontal part of (head - parent head) for "forward".

Choices worth knowing (checked on musclemimic-models 1.0.6):
- The model has no hip "HipJoint" link, no thoracic, neck or head joints (the thorax is rigid with
  lumbar1, cervical spine and head are one rigid chain). Hips is the midpoint of the two hip
  joint centres (MakeHuman's `joint-pelvis` sits 8 mm above that line); LHipJoint/RHipJoint
  start at the Hips (the CMU BVH gives them a zero offset) and end at the hip joint centre.
- Spine chain: LowerBack = L5/S1 (`flex_extension`, the lumbosacral joint), Spine = L3/L4,
  Spine1 = L1/L2 (the last spinal joint below the rigid thorax), Neck = bottom of the cervical
  mesh (C7/T1), Head = top of the cervical mesh (C1 / skull base), Neck1 = midway between.
- Hands follow the MakeHuman `cmu_mb` rig: LeftHand = wrist (`flexion_l`), LeftFingerBase =
  base of the 2nd metacarpal (CMC2), LeftHandIndex1 = index MCP (`mcp2_flexion_l`, tail at the
  index PIP `pm2_flexion_l`), LThumb = thumb CMC (`cmc_flexion_l`, tail at the thumb MCP
  `mp_flexion_l`).
- Leaf tails without a distal joint in the model: Head ends at the top of the skull,
  LeftToeBase at the toe tip (MakeHuman ends the toe bone 2 cm past the MTP, at the third
  toe's PIP, which the model does not have).
- Suffixes `_l`/`_r` are the subject's left/right; the loader checks that left is +X.

`SEGMENT_ROOT_BODIES`: the MuJoCo bodies where a cmu_mb segment starts. Every other body belongs
to the segment of its nearest listed ancestor, so phantom bodies (clavphant, scapphant,
thorax, Abdomen, ...) follow the bone they hang from. Exception by measurement: the patella is a
child of the femur in the MJCF, but under knee flexion (0 -> 1.5 rad) its origin moves 64 mm in
the femur frame and 13 mm in the tibia frame, so it starts segment LeftLeg/RightLeg.
`humphant_*` (first glenohumeral phantom, rotated by `elv_angle`) starts the Arm segment: the
four shoulder joints elv_angle, shoulder_elv, shoulder1_r2, shoulder_rot together make the
glenohumeral joint. Segments LHipJoint, RHipJoint and Neck1 own no body (Neck1 owns the upper
cervical vertebrae, `SPLIT_BONES`).

`SPLIT_BONES`: bone meshes cut into pieces that move with different segments.

`MUSCLE_REGIONS`: colouring groups. A muscle's group is `<side>_<region>` where region comes
from the segment of its more distal path end (the end segment with more ancestors in the cmu_mb
tree, the last site on a tie; path order is not always origin -> insertion in MyoFullBody) and
side is that segment's side, or for midline segments the side of the mean site x relative to
the sagittal plane (within `MIDLINE_TOLERANCE_M`: "mid").
"""

from __future__ import annotations

#: Slab thickness (m) used by "mesh_end" landmarks.
MESH_END_SLAB_M = 0.010

#: |mean site x - sagittal x| below this (m) counts as a midline muscle.
MIDLINE_TOLERANCE_M = 0.005

#: cmu_mb joint -> (head spec, tail spec). Order = scenes.skeleton.JOINT_NAMES.
JOINT_MAP: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "Hips": (("anchor_mid", "hip_flexion_l", "hip_flexion_r"), ("child", "LowerBack")),
    "LHipJoint": (("joint", "Hips"), ("child", "LeftUpLeg")),
    "LeftUpLeg": (("anchor", "hip_flexion_l"), ("child", "LeftLeg")),
    "LeftLeg": (("anchor", "knee_angle_l"), ("child", "LeftFoot")),
    "LeftFoot": (("anchor", "ankle_angle_l"), ("child", "LeftToeBase")),
    "LeftToeBase": (("anchor", "mtp_angle_l"), ("extent", "forward")),
    "RHipJoint": (("joint", "Hips"), ("child", "RightUpLeg")),
    "RightUpLeg": (("anchor", "hip_flexion_r"), ("child", "RightLeg")),
    "RightLeg": (("anchor", "knee_angle_r"), ("child", "RightFoot")),
    "RightFoot": (("anchor", "ankle_angle_r"), ("child", "RightToeBase")),
    "RightToeBase": (("anchor", "mtp_angle_r"), ("extent", "forward")),
    "LowerBack": (("anchor", "flex_extension"), ("child", "Spine")),
    "Spine": (("anchor", "L3_L4_FE"), ("child", "Spine1")),
    "Spine1": (("anchor", "L1_L2_FE"), ("child", "Neck")),
    "Neck": (("mesh_end", "hat_cervical", "bottom"), ("child", "Neck1")),
    "Neck1": (("joint_mid", "Neck", "Head"), ("child", "Head")),
    "Head": (("mesh_end", "hat_cervical", "top"), ("extent", "up")),
    "LeftShoulder": (("anchor", "sternoclavicular_r2_l"), ("child", "LeftArm")),
    "LeftArm": (("anchor", "shoulder_elv_l"), ("child", "LeftForeArm")),
    "LeftForeArm": (("anchor", "elbow_flex_l"), ("child", "LeftHand")),
    "LeftHand": (("anchor", "flexion_l"), ("child", "LeftFingerBase")),
    "LeftFingerBase": (
        ("mesh_proximal", "2mc_l", "mcp2_flexion_l", "flexion_l"),
        ("child", "LeftHandIndex1"),
    ),
    "LeftHandIndex1": (("anchor", "mcp2_flexion_l"), ("anchor", "pm2_flexion_l")),
    "LThumb": (("anchor", "cmc_flexion_l"), ("anchor", "mp_flexion_l")),
    "RightShoulder": (("anchor", "sternoclavicular_r2_r"), ("child", "RightArm")),
    "RightArm": (("anchor", "shoulder_elv_r"), ("child", "RightForeArm")),
    "RightForeArm": (("anchor", "elbow_flex_r"), ("child", "RightHand")),
    "RightHand": (("anchor", "flexion_r"), ("child", "RightFingerBase")),
    "RightFingerBase": (
        ("mesh_proximal", "2mc_r", "mcp2_flexion_r", "flexion_r"),
        ("child", "RightHandIndex1"),
    ),
    "RightHandIndex1": (("anchor", "mcp2_flexion_r"), ("anchor", "pm2_flexion_r")),
    "RThumb": (("anchor", "cmc_flexion_r"), ("anchor", "mp_flexion_r")),
}


def _side_bodies(side: str) -> dict[str, str]:
    """Segment-start bodies of one limb side ("l" or "r")."""
    s = "Left" if side == "l" else "Right"
    thumb = "LThumb" if side == "l" else "RThumb"
    table = {
        f"femur_{side}": f"{s}UpLeg",
        f"tibia_{side}": f"{s}Leg",
        f"patella_{side}": f"{s}Leg",
        f"talus_{side}": f"{s}Foot",
        f"toes_{side}": f"{s}ToeBase",
        f"clavicle_{side}": f"{s}Shoulder",
        f"humphant_{side}": f"{s}Arm",
        f"ulna_{side}": f"{s}ForeArm",
        f"lunate_{side}": f"{s}Hand",
        f"firstmc_{side}": thumb,
    }
    for digit in ("second", "third", "fourth", "fifth"):
        table[f"{digit}mc_{side}"] = f"{s}FingerBase"
    for digit in "2345":
        table[f"{digit}proxph_{side}"] = f"{s}HandIndex1"
    return table


#: Bone meshes that MyoFullBody keeps rigid on one body but that the skin skeleton bends:
#: mesh -> (cmu_mb joint, name of the new bone). The mesh's pieces (its connected components:
#: vertebrae and discs) whose centroid lies beyond that joint's head along its segment become
#: the new bone, which moves with that joint; the rest keeps the mesh's name and body segment
#: (no muscle site sits on these bodies; the loader checks). The cervical spine is one mesh
#: on the "neck" body, while a skin skeleton bends its neck at Neck and again at Neck1 (the CMU
#: walk bends Neck1 35-47 degrees against Neck): rigid on Neck, the upper vertebrae came 4.8 mm
#: into max's mouth in the walk and 6.7 mm in the run; split, 2.9 and 1.4 mm.
SPLIT_BONES: dict[str, tuple[str, str]] = {"hat_cervical": ("Neck1", "hat_cervical_upper")}

#: MuJoCo body where a segment starts -> cmu_mb joint name of that segment.
SEGMENT_ROOT_BODIES: dict[str, str] = {
    "Full Body": "Hips",  # the free-floating root; pelvis and sacrum hang from it rigidly
    "lumbar5": "LowerBack",
    "lumbar3": "Spine",
    "lumbar1": "Spine1",  # lumbar1 carries the rigid thorax (body "torso")
    "neck": "Neck",
    "head": "Head",
    **_side_bodies("l"),
    **_side_bodies("r"),
}

#: cmu_mb joint name with its side removed -> colouring region of muscles inserting there.
MUSCLE_REGIONS: dict[str, str] = {
    "Hips": "trunk",
    "LowerBack": "trunk",
    "Spine": "trunk",
    "Spine1": "trunk",
    "Neck": "neck",
    "Neck1": "neck",
    "Head": "neck",
    "HipJoint": "hip",
    "UpLeg": "hip",
    "Leg": "thigh",
    "Foot": "calf",
    "ToeBase": "foot",
    "Shoulder": "shoulder_girdle",
    "Arm": "shoulder",
    "ForeArm": "upper_arm",
    "Hand": "forearm",
    "FingerBase": "hand",
    "HandIndex1": "hand",
    "Thumb": "hand",
}


def split_side(joint_name: str) -> tuple[str, str]:
    """("left"|"right"|"", name without side) of a cmu_mb joint name: LThumb -> (left, Thumb)."""
    for prefix, side in (("Left", "left"), ("Right", "right"), ("L", "left"), ("R", "right")):
        rest = joint_name[len(prefix) :]
        if joint_name.startswith(prefix) and rest[:1].isupper():
            return side, rest
    return "", joint_name
