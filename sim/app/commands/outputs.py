"""Checks on output paths, done before any work so bad paths fail in one line and at once.

Nothing of the user's is overwritten: an output may not be one of the command's inputs, nor an
existing file that anatomorph did not write (`written_by_anatomorph`: fitted models and sweep
tables by their format field, JSON reports by their `written_by` field, MJCF, PNG, GIF and MP4
files by the "anatomorph" mark our writers put in them, USD stages by their `anatomorph`
layer data). A file anatomorph wrote may be replaced: running a command again refreshes it.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path

from scenes.errors import InputError

#: The mark our writers leave in files that have no format field (PNG text, GIF comment, MP4
#: and MJCF comments).
MARK = "anatomorph"
_HEAD_TAIL_BYTES = 1 << 18


def _head_and_tail(path: Path) -> bytes:
    with open(path, "rb") as fh:
        head = fh.read(_HEAD_TAIL_BYTES)
        size = fh.seek(0, os.SEEK_END)
        if size <= _HEAD_TAIL_BYTES:
            return head
        fh.seek(max(_HEAD_TAIL_BYTES, size - _HEAD_TAIL_BYTES))
        return head + fh.read()


def _json_is_ours(path: Path) -> bool:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if not isinstance(data, dict):
        return False
    if data.get("written_by") == MARK or str(data.get("format", "")).startswith(MARK):
        return True
    versions = data.get("versions")  # fit reports written before the written_by field
    return isinstance(versions, dict) and MARK in versions


def _usd_is_ours(path: Path) -> bool:
    if path.suffix == ".usda":
        return b"anatomorph" in _head_and_tail(path)[:_HEAD_TAIL_BYTES]
    try:
        from pxr import Sdf

        layer = Sdf.Layer.OpenAsAnonymous(str(path))
    except Exception:  # usd-core raises Tf errors for files it cannot read
        return False
    return layer is not None and MARK in dict(layer.customLayerData)


def written_by_anatomorph(path: str | os.PathLike) -> bool:
    """Whether the existing file `path` carries the mark of an anatomorph writer."""
    path = Path(path)
    try:
        suffix = path.suffix.lower()
        if suffix == ".npz":
            with zipfile.ZipFile(path) as z:
                return b'"format": "anatomorph' in z.read("__header__.npy")
        if suffix == ".json":
            return _json_is_ours(path)
        if suffix in (".usdc", ".usda", ".usd"):
            return _usd_is_ours(path)
        if suffix == ".csv":
            return path.read_bytes()[:64].startswith(b"key,method,label,status")
        return MARK.encode() in _head_and_tail(path)
    except (OSError, zipfile.BadZipFile, KeyError, ValueError):
        return False


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except OSError:
        return False


def check_output(
    path: str | os.PathLike,
    suffixes: tuple[str, ...],
    inputs: Mapping[str, str | os.PathLike | None] | None = None,
    what: str | None = None,
) -> Path:
    """`path` must end in one of `suffixes`, must not be one of `inputs` ({option: path}) nor
    an existing folder or a file anatomorph did not write; its folder is created if missing and
    must be writable. `what` names the option in messages. Returns the path."""
    path = Path(path)
    label = f"{what} {path}" if what else str(path)
    if path.suffix not in suffixes:
        raise InputError(f"{label}: expected a {' or '.join(suffixes)} file name")
    for option, given in (inputs or {}).items():
        if given and _same_file(path, Path(given)):
            raise InputError(
                f"{label}: is also the input {option}; refusing to overwrite it, choose "
                "another output name"
            )
    if path.is_dir():
        raise InputError(f"{label}: is an existing folder; give a file name")
    if path.exists() and not written_by_anatomorph(path):
        raise InputError(
            f"{label}: a file anatomorph did not write is already there; refusing to "
            "overwrite it (choose another name, or move it away)"
        )
    parent = path.parent if str(path.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise InputError(f"{label}: {parent} is not a folder")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{label}: cannot create folder {parent} ({exc.strerror})") from None
    if not os.access(parent, os.W_OK):
        raise InputError(f"{label}: folder {parent} is not writable")
    return path


def check_distinct(outputs: Iterable[tuple[str, Path | None]]) -> None:
    """Two outputs of one command must be different files."""
    seen: list[tuple[str, Path]] = []
    for option, path in outputs:
        if path is None:
            continue
        for other, earlier in seen:
            if _same_file(path, earlier):
                raise InputError(f"{option} {path}: is also the output {other}")
        seen.append((option, path))
