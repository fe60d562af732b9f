"""BVH (Biovision hierarchy) motion capture reader and forward kinematics.

Format handled: one ROOT hierarchy of JOINTs and End Sites, each joint with an OFFSET and a
CHANNELS line naming any subset of the six channels (Xposition Yposition Zposition Xrotation
Yrotation Zrotation, case-insensitive, any order, each at most once), then a MOTION section with
``Frames:``, ``Frame Time:`` and one line of channel values per frame. Tabs or spaces, CRLF, LF or
CR line endings (mixed within a file, as in the CMU conversions). Braces may share a line with
other tokens.

Semantics (the same as Blender's BVH importer, `io_anim_bvh/import_bvh.py`):

- Rotation channels are Euler angles in degrees, applied in the order listed, intrinsic: for
  ``Zrotation Yrotation Xrotation`` the joint's local rotation is ``R = Rz @ Ry @ Rx`` (column
  vectors, right-handed, positive angle counter-clockwise about the axis).
- Position channels give the joint's translation relative to its parent *instead of* its
  OFFSET (the OFFSET is that translation's rest value), whatever their place in the channel list;
  the translation is applied after the rotation (``local = T(t) @ R``). Where only some of the
  three position channels are present, the missing components keep the OFFSET's value (Blender
  uses 0 there; the two agree for the usual three channels and for zero offsets).
- Global transform of a joint = parent global @ local; a joint's position is the origin of its
  global frame; an End Site's position is its parent's global transform applied to its OFFSET.

Everything this module returns is in the canonical frame (Z up, the subject faces -Y, the
subject's left is +X) and in metres, converted with `scenes.frames`; ``Motion.values`` keeps the
raw channel values of the file (file units, degrees).

Unit ``"auto"``: the rest skeleton's height (extent along the up axis of all joints and End Sites
with offsets chained and no rotation: from the toe tips to the top of the head for a human; or,
if larger, the longest path along the bones / 1.3, which does not depend on the zero pose: a
file whose bones all lie along X at zero rotation has no height) is compared with a 1.7 m
person, and the candidate unit among metres, centimetres, millimetres, inches and CMU ASF units
whose result is closest in ratio (|log(h * unit / 1.7 m)| smallest) wins.
Neighbouring candidates differ by factors of 2.2 (CMU unit / inch) to 10, so a skeleton whose rest
height is between 1.15 m and 2.5 m is recognised in any of these units (a shorter one written in
inches would be taken for CMU units). Give the unit explicitly for children's or non-human
skeletons.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from scenes.errors import BVHError, InputError
from scenes.frames import CMU_UNIT_M, yup_points_to_canonical, yup_rotations_to_canonical

#: Named length units, metres per file unit.
UNITS_M: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "cmu": CMU_UNIT_M,
}
#: Height the "auto" unit heuristic aims for, metres.
AUTO_UNIT_TARGET_HEIGHT_M = 1.7

_CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CHANNEL_CANON = {name.lower(): name for name in _CHANNEL_NAMES}
_AXIS = {"X": 0, "Y": 1, "Z": 2}
# Where a file axis lands in the canonical frame, per up axis: (canonical axis, sign).
# Y up (x, y, z) -> (x, -z, y), as scenes.frames.YUP_TO_CANONICAL; Z-up files are taken as
# canonical already (Z up, faces -Y, left +X: Blender's convention).
_FILE_AXIS_TO_CANONICAL = {
    "Y": ((0, 1.0), (2, 1.0), (1, -1.0)),
    "Z": ((0, 1.0), (1, 1.0), (2, 1.0)),
}
_FRAMES_RE = re.compile(r"^\s*frames\s*:\s*(\S*)\s*$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^\s*frame\s+time\s*:\s*(\S*)\s*$", re.IGNORECASE)


def frame_range(start: int, stop: int | None, count: int, source: str) -> tuple[int, int]:
    """Frames [start, stop) of a clip of `count` frames as indices 0 <= a < b <= count
    (negative indices count from the end, `stop` None is the end); InputError naming `source`
    if the range is empty or reaches outside the clip."""
    stop = count if stop is None else stop
    a = start + count if start < 0 else start
    b = stop + count if stop < 0 else stop
    if not (0 <= a < b <= count):
        raise InputError(
            f"{source}: frames {start}:{stop} are not a non-empty range inside "
            f"the clip's {count} frames"
        )
    return a, b


class FrameClock:
    """Timing of a clip from its `frame_time` (s) and `n_frames`, for the clip classes."""

    frame_time: float

    @property
    def fps(self) -> float:
        """Frames per second, 1 / frame_time."""
        return 1.0 / self.frame_time

    @property
    def times(self) -> np.ndarray:
        """(F,) seconds of each frame from the clip's start."""
        return np.arange(self.n_frames) * self.frame_time


@dataclass(frozen=True, eq=False)
class Motion:
    """A parsed BVH clip. Arrays are read-only.

    Attributes:
        joint_names: J joint names in file order (depth-first, parents first), End Sites excluded.
        parents: (J,) int32 parent index, -1 for the root.
        offsets: (J, 3) float64 rest translation of each joint relative to its parent, canonical
            frame, metres (the root's OFFSET is relative to the world).
        channels: per joint, its channel names in file order (normalised spelling, e.g.
            "Zrotation"); may be empty.
        end_site_offsets: (E, 3) float64 End Site offsets from their parent joint, canonical, m.
        end_site_parents: (E,) int32 index of the joint each End Site hangs from.
        frame_time: seconds per frame.
        values: (F, C) float64 raw channel values as in the file (file units, degrees), columns in
            the order of ``channels`` flattened.
        unit_m: metres per file length unit.
        up: the file's up axis, "Y" or "Z".
        source: file name (or "<string>") used in messages.
    """

    joint_names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_site_offsets: np.ndarray
    end_site_parents: np.ndarray
    frame_time: float
    values: np.ndarray
    unit_m: float
    up: str = "Y"
    source: str = "<string>"

    def __post_init__(self) -> None:
        count = len(self.joint_names)
        n_channels = sum(len(c) for c in self.channels)
        checks = (
            ("parents", self.parents, (count,)),
            ("offsets", self.offsets, (count, 3)),
            ("end_site_offsets", self.end_site_offsets, (len(self.end_site_parents), 3)),
            ("values", self.values, (self.values.shape[0], n_channels)),
        )
        for name, arr, shape in checks:
            if arr.shape != shape:
                raise ValueError(f"Motion.{name} must have shape {shape}, got {arr.shape}")
        if len(self.channels) != count:
            raise ValueError(f"Motion.channels must have {count} entries")
        if self.up not in _FILE_AXIS_TO_CANONICAL:
            raise ValueError(f"Motion.up must be 'Y' or 'Z', got {self.up!r}")
        for arr in (self.parents, self.offsets, self.end_site_offsets, self.end_site_parents):
            arr.flags.writeable = False
        self.values.flags.writeable = False

    # -- timing -------------------------------------------------------------------------------

    @property
    def n_frames(self) -> int:
        """Number of frames F."""
        return int(self.values.shape[0])

    @property
    def n_joints(self) -> int:
        """Number of joints J (End Sites excluded)."""
        return len(self.joint_names)

    @property
    def fps(self) -> float:
        """Frames per second, 1 / frame_time (120.0048 for the CMU files' 0.0083333 s)."""
        return 1.0 / self.frame_time

    @property
    def duration(self) -> float:
        """Seconds covered by the clip, n_frames * frame_time (each frame is held one step)."""
        return self.n_frames * self.frame_time

    def index(self, name: str) -> int:
        """Index of joint `name`; KeyError naming it if absent."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"joint {name!r} is not in {self.source}") from None

    def slice(self, start: int, stop: int | None = None) -> Motion:
        """Frames [start, stop) as a new Motion (negative indices count from the end).

        Raises InputError if the range is empty or reaches outside the clip.
        """
        a, b = frame_range(start, stop, self.n_frames, self.source)
        return replace(self, values=self.values[a:b])

    # -- per-joint local transforms --------------------------------------------------------------

    def _columns(self) -> list[int]:
        """First value column of each joint."""
        starts, col = [], 0
        for chans in self.channels:
            starts.append(col)
            col += len(chans)
        return starts

    def local_rotations(self) -> np.ndarray:
        """(F, J, 3, 3) float64 local rotation of each joint relative to its parent, canonical."""
        frames = self.n_frames
        out = np.broadcast_to(np.eye(3), (frames, self.n_joints, 3, 3)).copy()
        for j, (chans, col) in enumerate(zip(self.channels, self._columns(), strict=True)):
            rot = None
            for k, name in enumerate(chans):
                if name.endswith("rotation"):
                    step = _axis_rotations(_AXIS[name[0]], np.radians(self.values[:, col + k]))
                    rot = step if rot is None else rot @ step
            if rot is not None:
                out[:, j] = rot
        if self.up == "Y":
            out = yup_rotations_to_canonical(out)
        return out

    def local_translations(self) -> np.ndarray:
        """(F, J, 3) float64 translation of each joint relative to its parent, canonical metres.

        The OFFSET, with the components given by position channels replaced by their values.
        """
        out = np.broadcast_to(self.offsets, (self.n_frames, self.n_joints, 3)).copy()
        axes = _FILE_AXIS_TO_CANONICAL[self.up]
        for j, (chans, col) in enumerate(zip(self.channels, self._columns(), strict=True)):
            for k, name in enumerate(chans):
                if name.endswith("position"):
                    axis, sign = axes[_AXIS[name[0]]]
                    out[:, j, axis] = sign * self.unit_m * self.values[:, col + k]
        return out

    def root_translation(self) -> np.ndarray | None:
        """(F, 3) float64 root translation, canonical metres; None when the root has no position
        channels (the clip plays in place)."""
        if not any(name.endswith("position") for name in self.channels[0]):
            return None
        out = np.broadcast_to(self.offsets[0], (self.n_frames, 3)).copy()
        axes = _FILE_AXIS_TO_CANONICAL[self.up]
        for k, name in enumerate(self.channels[0]):
            if name.endswith("position"):
                axis, sign = axes[_AXIS[name[0]]]
                out[:, axis] = sign * self.unit_m * self.values[:, k]
        return out

    # -- global transforms ----------------------------------------------------------------------

    def forward_kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """Global joint positions (F, J, 3) in metres and rotations (F, J, 3, 3), canonical."""
        local_r = self.local_rotations()
        local_t = self.local_translations()
        glob_r = np.empty_like(local_r)
        glob_t = np.empty_like(local_t)
        for j, p in enumerate(self.parents):
            if p < 0:
                glob_r[:, j] = local_r[:, j]
                glob_t[:, j] = local_t[:, j]
            else:
                glob_r[:, j] = glob_r[:, p] @ local_r[:, j]
                glob_t[:, j] = glob_t[:, p] + np.einsum("fab,fb->fa", glob_r[:, p], local_t[:, j])
        return glob_t, glob_r

    def end_site_positions(self) -> np.ndarray:
        """(F, E, 3) float64 End Site positions, canonical metres."""
        positions, rotations = self.forward_kinematics()
        parent = self.end_site_parents
        return positions[:, parent] + np.einsum(
            "feab,eb->fea", rotations[:, parent], self.end_site_offsets
        )

    def rest_positions(self) -> np.ndarray:
        """(J, 3) float64 joint positions with offsets chained and no rotation, canonical metres.

        The root sits at its OFFSET (position channels ignored).
        """
        out = np.empty_like(self.offsets)
        for j, p in enumerate(self.parents):
            out[j] = self.offsets[j] if p < 0 else out[p] + self.offsets[j]
        return out

    def rest_end_site_positions(self) -> np.ndarray:
        """(E, 3) float64 End Site positions in the rest pose (see `rest_positions`), metres."""
        return self.rest_positions()[self.end_site_parents] + self.end_site_offsets


def _axis_rotations(axis: int, angles: np.ndarray) -> np.ndarray:
    """(F, 3, 3) right-handed rotations by `angles` (F,) radians about coordinate axis 0/1/2."""
    c, s = np.cos(angles), np.sin(angles)
    out = np.zeros((angles.shape[0], 3, 3))
    i, k = (axis + 1) % 3, (axis + 2) % 3
    out[:, axis, axis] = 1.0
    out[:, i, i] = c
    out[:, k, k] = c
    out[:, i, k] = -s
    out[:, k, i] = s
    return out


# -- parsing ------------------------------------------------------------------------------------


def read_bvh(path: str | Path, unit: str | float = "auto", up: str = "Y") -> Motion:
    """Read a BVH file. See `parse_bvh` for `unit` and `up`; errors name the file and line."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise BVHError(f"{path}: cannot read the file: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    return parse_bvh(text, source=path.name, unit=unit, up=up)


def parse_bvh(
    text: str, source: str = "<string>", unit: str | float = "auto", up: str = "Y"
) -> Motion:
    """Parse BVH text into a `Motion`.

    Args:
        text: the file's contents.
        source: name used in error messages ("walk.bvh:187: ...") and kept as `Motion.source`.
        unit: metres per file unit: "cmu" (0.056444), "cm", "m", "mm", "inch", a positive float,
            or "auto" (from the rest skeleton's height, see the module docstring).
        up: the file's up axis, "Y" (CMU, MakeHuman: converted to Z up, facing -Y) or "Z"
            (taken as canonical already).

    Raises:
        BVHError: malformed text; the message starts with "source:line:".
        InputError: a bad `unit` or `up` argument.
    """
    up_axis = str(up).upper()
    if up_axis not in _FILE_AXIS_TO_CANONICAL:
        raise InputError(f"{source}: up must be 'Y' or 'Z', got {up!r}")
    unit_m = _explicit_unit(unit, source)
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    parser = _HierarchyParser(lines, source)
    parser.parse()
    frame_time, values = _parse_motion(lines, parser.motion_line, parser.n_channels, source)
    raw_offsets = np.array(parser.offsets, dtype=np.float64).reshape(-1, 3)
    raw_end = np.array(parser.end_offsets, dtype=np.float64).reshape(-1, 3)
    if unit_m is None:
        unit_m = _auto_unit(parser, raw_offsets, raw_end, _AXIS[up_axis], source)
    if up_axis == "Y":
        offsets = yup_points_to_canonical(raw_offsets, unit_m)
        end_offsets = yup_points_to_canonical(raw_end, unit_m)
    else:
        offsets, end_offsets = raw_offsets * unit_m, raw_end * unit_m
    return Motion(
        joint_names=tuple(parser.names),
        parents=np.array(parser.parents, dtype=np.int32),
        offsets=offsets,
        channels=tuple(parser.channels),
        end_site_offsets=end_offsets,
        end_site_parents=np.array(parser.end_parents, dtype=np.int32),
        frame_time=frame_time,
        values=values,
        unit_m=float(unit_m),
        up=up_axis,
        source=source,
    )


def _explicit_unit(unit: str | float, source: str) -> float | None:
    """Metres per unit for an explicit `unit`, None for "auto"; InputError if unusable."""
    if isinstance(unit, str):
        key = unit.strip().lower()
        if key == "auto":
            return None
        if key in UNITS_M:
            return UNITS_M[key]
        raise InputError(
            f"{source}: unknown unit {unit!r}; expected auto, {', '.join(UNITS_M)} or metres "
            "per unit as a number"
        )
    try:
        value = float(unit)
    except (TypeError, ValueError):
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise InputError(f"{source}: unit must be a positive number of metres, got {unit!r}")
    return value


def _auto_unit(
    parser: _HierarchyParser, offsets: np.ndarray, end_offsets: np.ndarray, up: int, source: str
) -> float:
    """Unit making the rest skeleton's height closest to 1.7 m (module docstring)."""
    rest = np.empty_like(offsets)
    for j, p in enumerate(parser.parents):
        rest[j] = offsets[j] if p < 0 else rest[p] + offsets[j]
    points = np.concatenate([rest, rest[parser.end_parents] + end_offsets])
    height = max(float(np.ptp(points[:, up])), _tree_diameter(parser, offsets, end_offsets) / 1.3)
    if not (math.isfinite(height) and height > 0.0):
        raise BVHError(
            f"{source}:{parser.root_line}: cannot infer the unit: the rest skeleton has no "
            "height along the up axis; pass unit= explicitly"
        )
    names = list(UNITS_M)
    scores = [abs(math.log(height * UNITS_M[n] / AUTO_UNIT_TARGET_HEIGHT_M)) for n in names]
    return UNITS_M[names[int(np.argmin(scores))]]


def _tree_diameter(parser: _HierarchyParser, offsets: np.ndarray, end_offsets: np.ndarray) -> float:
    """Longest path between two joints or End Sites along the bones (file units): for a human
    about 1.3 x the height (toes to the other hand's fingertips), whatever the zero pose."""
    count = len(parser.parents)
    lengths = np.linalg.norm(offsets, axis=1)
    down = np.zeros(count)  # longest path from each joint down into its subtree
    best = 0.0
    ends = np.linalg.norm(end_offsets, axis=1) if len(end_offsets) else np.zeros(0)
    for e, p in enumerate(parser.end_parents):
        best = max(best, down[p] + ends[e])
        down[p] = max(down[p], ends[e])
    for j in range(count - 1, 0, -1):
        p = parser.parents[j]
        reach = down[j] + lengths[j]
        best = max(best, down[p] + reach)
        down[p] = max(down[p], reach)
    return float(best)


@dataclass
class _OpenJoint:
    """A joint whose '{' has been read and whose '}' has not."""

    index: int
    name: str
    kind: str
    open_line: int
    have_offset: bool = False
    have_channels: bool = False


class _HierarchyParser:
    """Token-stream parser for the HIERARCHY section; fills flat per-joint lists."""

    def __init__(self, lines: list[str], source: str) -> None:
        self.lines = lines
        self.source = source
        # (token, 0-based line index) for every token before the MOTION line
        self.tokens: list[tuple[str, int]] = []
        self.pos = 0
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[list[float]] = []
        self.channels: list[tuple[str, ...]] = []
        self.end_offsets: list[list[float]] = []
        self.end_parents: list[int] = []
        self.n_channels = 0
        self.motion_line = -1
        self.root_line = 1

    def error(self, line: int, message: str) -> BVHError:
        """BVHError for 0-based `line`."""
        return BVHError(f"{self.source}:{line + 1}: {message}")

    def _tokenise_until_motion(self) -> None:
        for i, line in enumerate(self.lines):
            words = line.replace("{", " { ").replace("}", " } ").split()
            if words and words[0].upper() == "MOTION":
                if len(words) > 1:
                    raise self.error(i, f"unexpected {words[1]!r} after MOTION")
                self.motion_line = i
                return
            self.tokens.extend((w, i) for w in words)

    def _last_line(self) -> int:
        return _last_content_line(self.lines) if self.motion_line < 0 else self.motion_line

    def peek(self) -> tuple[str | None, int]:
        if self.pos < len(self.tokens):
            return self.tokens[self.pos]
        return None, self._last_line()

    def take(self, what: str) -> tuple[str, int]:
        tok, line = self.peek()
        if tok is None:
            where = "MOTION" if self.motion_line >= 0 else "the end of the file"
            raise self.error(line, f"expected {what}, found {where}")
        self.pos += 1
        return tok, line

    def rest_of_line(self, line: int) -> list[tuple[str, int]]:
        """Take the tokens left on `line`, up to (not including) a brace."""
        out = []
        while self.pos < len(self.tokens):
            tok, tl = self.tokens[self.pos]
            if tl != line or tok in ("{", "}"):
                break
            out.append((tok, tl))
            self.pos += 1
        return out

    def parse(self) -> None:
        self._tokenise_until_motion()
        tok, line = self.take("HIERARCHY")
        if tok.upper() != "HIERARCHY":
            raise self.error(line, f"expected HIERARCHY, found {tok!r}")
        tok, line = self.take("ROOT")
        if tok.upper() != "ROOT":
            raise self.error(line, f"expected ROOT, found {tok!r}")
        self.root_line = line + 1
        self._root(line)
        tok, line = self.peek()
        if tok is not None:
            if tok.upper() == "ROOT":
                raise self.error(line, "a second ROOT: only one hierarchy per file is supported")
            raise self.error(line, f"unexpected {tok!r} after the hierarchy; expected MOTION")
        if self.motion_line < 0:
            raise self.error(_last_content_line(self.lines), "no MOTION section")

    def _name(self, line: int, kind: str) -> str:
        words = self.rest_of_line(line)
        if not words:
            raise self.error(line, f"{kind} without a name")
        name = " ".join(w for w, _ in words)
        if name in self.names:
            raise self.error(line, f"joint name {name!r} is used twice")
        return name

    def _open(self, kind: str, name: str) -> int:
        tok, line = self.take(f"'{{' opening {kind} {name!r}")
        if tok != "{":
            raise self.error(line, f"expected '{{' opening {kind} {name!r}, found {tok!r}")
        return line

    def _offset(self, line: int) -> list[float]:
        words = self.rest_of_line(line)
        if len(words) != 3:
            raise self.error(line, f"OFFSET needs 3 numbers, found {len(words)}")
        out = []
        for w, _ in words:
            try:
                v = float(w)
            except ValueError:
                raise self.error(line, f"OFFSET value {w!r} is not a number") from None
            if not math.isfinite(v):
                raise self.error(line, f"OFFSET value {w!r} is not finite")
            out.append(v)
        return out

    def _channels(self, line: int) -> tuple[str, ...]:
        words = self.rest_of_line(line)
        if not words:
            raise self.error(line, "CHANNELS without a count")
        count_word = words[0][0]
        if not _is_whole_number(count_word):
            raise self.error(line, f"CHANNELS count {count_word!r} is not a whole number")
        count = int(count_word)
        names = [w for w, _ in words[1:]]
        if count != len(names):
            raise self.error(line, f"CHANNELS declares {count} channels but names {len(names)}")
        out = []
        for w in names:
            canon = _CHANNEL_CANON.get(w.lower())
            if canon is None:
                raise self.error(
                    line, f"unknown channel {w!r}; expected one of {' '.join(_CHANNEL_NAMES)}"
                )
            if canon in out:
                raise self.error(line, f"channel {canon} is listed twice")
            out.append(canon)
        return tuple(out)

    def _root(self, line: int) -> None:
        """Parse the ROOT at `line` and everything nested in it (iteratively: no depth limit)."""
        stack = [self._open_joint(line, -1)]
        while stack:
            top = stack[-1]
            index, name, kind, open_line = top.index, top.name, top.kind, top.open_line
            tok, tl = self.take(f"'}}' closing {kind} {name!r} (opened at line {open_line + 1})")
            key = tok.upper()
            if tok == "}":
                if not top.have_offset:
                    raise self.error(tl, f"joint {name!r} has no OFFSET")
                stack.pop()
            elif key == "OFFSET":
                if top.have_offset:
                    raise self.error(tl, f"second OFFSET in joint {name!r}")
                self.offsets[index] = self._offset(tl)
                top.have_offset = True
            elif key == "CHANNELS":
                if top.have_channels:
                    raise self.error(tl, f"second CHANNELS in joint {name!r}")
                chans = self._channels(tl)
                self.channels[index] = chans
                self.n_channels += len(chans)
                top.have_channels = True
            elif key in ("JOINT", "END"):
                if not top.have_offset:
                    raise self.error(tl, f"joint {name!r} has no OFFSET before its children")
                if key == "JOINT":
                    stack.append(self._open_joint(tl, index))
                else:
                    self._end_site(tl, index)
            else:
                raise self.error(
                    tl,
                    f"unexpected {tok!r} in joint {name!r}; expected OFFSET, CHANNELS, "
                    "JOINT, End Site or '}'",
                )

    def _open_joint(self, line: int, parent: int) -> _OpenJoint:
        kind = "ROOT" if parent < 0 else "JOINT"
        name = self._name(line, kind)
        index = len(self.names)
        self.names.append(name)
        self.parents.append(parent)
        self.offsets.append([])
        self.channels.append(())
        return _OpenJoint(index, name, kind, self._open(kind, name))

    def _end_site(self, line: int, parent: int) -> None:
        words = self.rest_of_line(line)
        if not words or words[0][0].upper() != "SITE":
            raise self.error(line, "expected 'End Site'")
        open_line = self._open("End Site of", self.names[parent])
        tok, tl = self.take("OFFSET of the End Site")
        if tok.upper() != "OFFSET":
            raise self.error(tl, f"expected OFFSET in End Site, found {tok!r}")
        self.end_offsets.append(self._offset(tl))
        self.end_parents.append(parent)
        tok, tl = self.take(f"'}}' closing the End Site opened at line {open_line + 1}")
        if tok != "}":
            raise self.error(tl, f"expected '}}' closing the End Site, found {tok!r}")


def _last_content_line(lines: list[str]) -> int:
    """0-based index of the last line with a token (0 for an empty text)."""
    for i in range(len(lines) - 1, -1, -1):
        if lines[i].strip():
            return i
    return 0


def _is_whole_number(word: str) -> bool:
    return word.isascii() and word.isdigit()


def _parse_motion(
    lines: list[str], motion_line: int, n_channels: int, source: str
) -> tuple[float, np.ndarray]:
    """Frame time (s) and (F, C) values from the lines after MOTION (0-based `motion_line`)."""

    def err(i: int, message: str) -> BVHError:
        return BVHError(f"{source}:{i + 1}: {message}")

    i = motion_line + 1
    found: list[tuple[str, int]] = []
    for pattern, what in ((_FRAMES_RE, "Frames: <count>"), (_FRAME_TIME_RE, "Frame Time: <s>")):
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise err(_last_content_line(lines), f"expected '{what}', found the end of the file")
        m = pattern.match(lines[i])
        if m is None:
            raise err(i, f"expected '{what}', found {lines[i].strip()[:40]!r}")
        found.append((m.group(1), i))
        i += 1
    (count_word, count_line), (time_word, time_line) = found
    if not _is_whole_number(count_word):
        raise err(count_line, f"frame count {count_word!r} is not a whole number")
    n_frames = int(count_word)
    if n_frames == 0:
        raise err(count_line, "the clip has zero frames")
    try:
        frame_time = float(time_word)
    except ValueError:
        raise err(time_line, f"Frame Time {time_word!r} is not a number") from None
    if not (math.isfinite(frame_time) and frame_time > 0.0):
        raise err(time_line, f"Frame Time must be a positive number of seconds, got {time_word!r}")

    rows: list[list[str]] = []
    row_lines: list[int] = []
    for k in range(i, len(lines)):
        words = lines[k].split()
        if words:
            rows.append(words)
            row_lines.append(k)
    if len(rows) < n_frames:
        raise err(
            _last_content_line(lines),
            f"file ends after {len(rows)} of the {n_frames} frames announced at line "
            f"{count_line + 1}",
        )
    if len(rows) > n_frames:
        raise err(
            row_lines[n_frames],
            f"more frame lines than the {n_frames} announced at line {count_line + 1}",
        )
    lengths = np.fromiter((len(r) for r in rows), dtype=np.int64, count=n_frames)
    bad = np.flatnonzero(lengths != n_channels)
    if bad.size:
        k = int(bad[0])
        raise err(
            row_lines[k],
            f"frame {k} has {lengths[k]} values; the hierarchy declares {n_channels} channels",
        )
    flat = [w for r in rows for w in r]
    try:
        values = np.array(flat, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError:
        for k, r in enumerate(rows):
            for w in r:
                try:
                    float(w)
                except ValueError:
                    raise err(row_lines[k], f"value {w!r} is not a number") from None
        raise  # unreachable: some token failed above
    finite = np.isfinite(values)
    if not finite.all():
        k, c = (int(x) for x in np.argwhere(~finite)[0])
        raise err(row_lines[k], f"value {rows[k][c]!r} (channel {c}) is not finite")
    return frame_time, values
