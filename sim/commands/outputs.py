"""Checks on output paths, done before any work so bad paths fail in one line and at once."""

from __future__ import annotations

import os
from pathlib import Path

from scenes.errors import InputError


def check_output(path: str | os.PathLike, suffixes: tuple[str, ...]) -> Path:
    """`path` must end in one of `suffixes`; its folder is created if missing and must be
    writable. Returns the path."""
    path = Path(path)
    if path.suffix not in suffixes:
        raise InputError(f"{path}: expected a {' or '.join(suffixes)} file name")
    parent = path.parent if str(path.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise InputError(f"{path}: {parent} is not a folder")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{path}: cannot create folder {parent} ({exc.strerror})") from None
    if not os.access(parent, os.W_OK):
        raise InputError(f"{path}: folder {parent} is not writable")
    return path
