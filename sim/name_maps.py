"""Joint-name tables that map a BVH skeleton's joints onto the 31 `cmu_mb` joints.

A table maps a *source* (BVH) joint name to one of our joint names, or to `None` for a
source joint that is known and deliberately ignored (fingers, eyes, end effectors). Lookups are
case-insensitive, and a namespace prefix such as ``mixamorig:`` / ``mixamorig1:`` or
``Character1_`` is stripped only by the tables that declare it.

Tables:

- ``cmu``: the CMU / MakeHuman ``cmu_mb`` names map onto themselves (MakeHuman's
  ``LeftHandFinger1`` is accepted as ``LeftHandIndex1``).
- ``mixamo``: Adobe Mixamo rigs (``mixamorig:Hips``, ``Spine``, ``Spine1``, ``Spine2``, ``Neck``,
  ``Head``, ``LeftShoulder``, ``LeftArm``, ``LeftForeArm``, ``LeftHand``, ``LeftUpLeg``,
  ``LeftLeg``, ``LeftFoot``, ``LeftToeBase``, fingers ``LeftHandThumb1..4``, ...). Mixamo has
  three spine joints above the hips and one neck joint: ``Spine -> LowerBack``,
  ``Spine1 -> Spine``, ``Spine2 -> Spine1``, ``Neck -> Neck``, ``Head -> Head``; our
  ``LHipJoint``/``RHipJoint``, ``Neck1`` and ``Left/RightFingerBase`` have no source and follow
  their parents rigidly.
- ``poser``: Poser / DAZ style BVH (``hip``, ``abdomen``, ``chest``, ``neck``, ``head``,
  ``lCollar``, ``lShldr``, ``lForeArm``, ``lHand``, ``lThigh``, ``lShin``, ``lFoot``, ``lToe``,
  ``rCollar``, ``rShldr``, ...). The abdomen joint sits at the waist, so ``abdomen -> Spine``
  (our ``LowerBack``, pelvis to waist, follows the hips) and ``chest -> Spine1``.

A user mapping file is JSON: either ``{"SourceName": "OurName", ...}`` or
``{"map": {...}}``; a value of ``null`` ignores that source joint. See `load_user_mapping`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from scenes.errors import InputError
from scenes.skeleton import JOINT_NAMES


@dataclass(frozen=True)
class NameTable:
    """One naming scheme.

    Attributes:
        name: short scheme name (``cmu``, ``mixamo``, ``poser``, ``user``).
        entries: source name (lower case, prefix stripped) -> our joint name, or None to ignore.
        prefixes: lower-case namespace prefixes stripped from source names before lookup.
    """

    name: str
    entries: dict[str, str | None]
    prefixes: tuple[str, ...] = ()

    def key(self, source_name: str) -> str:
        """Normalised lookup key of a source joint name."""
        key = source_name.strip().lower()
        for prefix in self.prefixes:
            if key.startswith(prefix):
                return key[len(prefix) :]
        return key

    def lookup(self, source_name: str) -> tuple[bool, str | None]:
        """(known, target): known is False for a name the table does not list."""
        key = self.key(source_name)
        if key in self.entries:
            return True, self.entries[key]
        return False, None


def _lower(table: dict[str, str | None]) -> dict[str, str | None]:
    for target in table.values():
        if target is not None and target not in JOINT_NAMES:
            raise ValueError(f"name table target {target!r} is not a cmu_mb joint")
    return {k.lower(): v for k, v in table.items()}


def _sided(pattern: dict[str, str | None], left: str, right: str) -> dict[str, str | None]:
    """Expand `{"{s}Arm": "{S}Arm"}` into left and right entries ({s}: source side prefix,
    {S}: our side word Left/Right)."""
    out: dict[str, str | None] = {}
    for src, dst in pattern.items():
        for s, side in ((left, "Left"), (right, "Right")):
            ours = None if dst is None else dst.format(S=side, s1=side[0])
            out[src.format(s=s)] = ours
    return out


_CMU: dict[str, str | None] = {name: name for name in JOINT_NAMES}
_CMU.update({"LeftHandFinger1": "LeftHandIndex1", "RightHandFinger1": "RightHandIndex1"})

_MIXAMO: dict[str, str | None] = {
    "Hips": "Hips",
    "Spine": "LowerBack",
    "Spine1": "Spine",
    "Spine2": "Spine1",
    "Neck": "Neck",
    "Head": "Head",
    "HeadTop_End": None,
    "HeadTop": None,
    "LeftEye": None,
    "RightEye": None,
}
_MIXAMO.update(
    _sided(
        {
            "{s}Shoulder": "{S}Shoulder",
            "{s}Arm": "{S}Arm",
            "{s}ForeArm": "{S}ForeArm",
            "{s}Hand": "{S}Hand",
            "{s}HandThumb1": "{s1}Thumb",
            "{s}HandIndex1": "{S}HandIndex1",
            "{s}UpLeg": "{S}UpLeg",
            "{s}Leg": "{S}Leg",
            "{s}Foot": "{S}Foot",
            "{s}ToeBase": "{S}ToeBase",
            "{s}Toe_End": None,
        },
        "Left",
        "Right",
    )
)
for _side in ("Left", "Right"):
    for _finger in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
        for _k in range(1, 5):
            _MIXAMO.setdefault(f"{_side}Hand{_finger}{_k}", None)

_POSER: dict[str, str | None] = {
    "hip": "Hips",
    "hips": "Hips",
    "pelvis": None,
    "abdomen": "Spine",
    "abdomenLower": "Spine",
    "abdomenUpper": None,
    "chest": "Spine1",
    "chestLower": "Spine1",
    "chestUpper": None,
    "neck": "Neck",
    "neckLower": "Neck",
    "neckUpper": "Neck1",
    "head": "Head",
    "leftEye": None,
    "rightEye": None,
}
_POSER.update(
    _sided(
        {
            "{s}Collar": "{S}Shoulder",
            "{s}Shldr": "{S}Arm",
            "{s}ShldrBend": "{S}Arm",
            "{s}ShldrTwist": None,
            "{s}ForeArm": "{S}ForeArm",
            "{s}ForearmBend": "{S}ForeArm",
            "{s}ForearmTwist": None,
            "{s}Hand": "{S}Hand",
            "{s}Thumb1": "{s1}Thumb",
            "{s}Index1": "{S}HandIndex1",
            "{s}Buttock": None,
            "{s}Thigh": "{S}UpLeg",
            "{s}ThighBend": "{S}UpLeg",
            "{s}ThighTwist": None,
            "{s}Shin": "{S}Leg",
            "{s}Foot": "{S}Foot",
            "{s}Toe": "{S}ToeBase",
            "{s}Toes": "{S}ToeBase",
        },
        "l",
        "r",
    )
)
for _s in ("l", "r"):
    for _finger in ("Thumb", "Index", "Mid", "Ring", "Pinky", "Carpal"):
        for _k in range(1, 5):
            _POSER.setdefault(f"{_s}{_finger}{_k}", None)

#: The built-in tables, tried in this order when no mapping is given.
BUILTIN_TABLES: tuple[NameTable, ...] = (
    NameTable("cmu", _lower(_CMU)),
    NameTable("mixamo", _lower(_MIXAMO), prefixes=("mixamorig:", "mixamorig1:", "mixamorig_")),
    NameTable("poser", _lower(_POSER)),
)


def builtin_table(name: str) -> NameTable:
    """The built-in table called `name` (``cmu``, ``mixamo``, ``poser``)."""
    for table in BUILTIN_TABLES:
        if table.name == name:
            return table
    known = ", ".join(t.name for t in BUILTIN_TABLES)
    raise InputError(f"unknown joint-name table {name!r}; expected one of: {known}")


def user_table(entries: dict[str, str | None], source: str = "mapping") -> NameTable:
    """A table from a user dict {source name: our joint name or None}; `source` names it in
    error messages."""
    if not isinstance(entries, dict) or not entries:
        raise InputError(f"{source}: expected a non-empty JSON object of joint names")
    out: dict[str, str | None] = {}
    for src, dst in entries.items():
        if dst is not None and (not isinstance(dst, str) or dst not in JOINT_NAMES):
            raise InputError(
                f"{source}: field {src!r}: {dst!r} is not a cmu_mb joint name "
                f"(expected one of {', '.join(JOINT_NAMES)} or null)"
            )
        out[str(src).strip().lower()] = dst
    return NameTable("user", out)


def load_user_mapping(path: str | Path) -> NameTable:
    """Read a user mapping JSON file: ``{"SourceName": "OurName" | null, ...}`` or
    ``{"map": {...}}``. Raises InputError naming the file and the bad field."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: mapping file not found") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: line {exc.lineno}: not valid JSON ({exc.msg})") from None
    if isinstance(data, dict) and "map" in data:
        data = data["map"]
    return user_table(data, source=str(path))
