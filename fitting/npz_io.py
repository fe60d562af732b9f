"""Versioned `.npz` + JSON-header container, written atomically, read with integrity checks.

Layout of a file: a plain (uncompressed) NumPy `.npz` zip whose member `__header__.npy` holds a
UTF-8 JSON document as a uint8 array, and one member per named array. The header records the
format name, its version, free metadata and, for every array, dtype, shape and SHA-256 of its
bytes, so a truncated or altered file is reported instead of silently loaded. No pickle is ever
written or read (`allow_pickle=False`).
"""

from __future__ import annotations

import hashlib
import json
import os
import tokenize
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from scenes.atomic import atomic_output
from scenes.errors import InputError

HEADER_KEY = "__header__"


class ContainerError(InputError):
    """A container file that is missing, corrupted, of another format or of another version."""


def _digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def save_container(
    path: str | os.PathLike,
    *,
    format_name: str,
    version: int,
    metadata: dict[str, Any],
    arrays: dict[str, np.ndarray],
) -> Path:
    """Write `arrays` and a JSON header to `path` atomically (temporary file, then rename).

    Arrays must not be object arrays. Returns the final path.
    """
    path = Path(path)
    for name, array in arrays.items():
        if name == HEADER_KEY or not name.isidentifier():
            raise ValueError(f"array name {name!r} is not allowed")
        if np.asarray(array).dtype == object:
            raise ValueError(f"array {name!r} has dtype object; containers hold plain arrays only")
    header = {
        "format": format_name,
        "version": version,
        "metadata": metadata,
        "arrays": {
            name: {
                "dtype": np.asarray(a).dtype.str,
                "shape": list(np.shape(a)),
                "sha256": _digest(a),
            }
            for name, a in arrays.items()
        },
    }
    header_bytes = np.frombuffer(json.dumps(header, sort_keys=True).encode("utf-8"), dtype=np.uint8)
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **{HEADER_KEY: header_bytes}, **arrays)
    return path


def load_container(
    path: str | os.PathLike, *, format_name: str, version: int
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a container written by `save_container`; returns (metadata, arrays).

    Raises ContainerError naming the file and what is wrong: missing, not a container, another
    format or version, a missing/extra array, or an array whose bytes do not match the header.
    """
    path = Path(path)
    if not path.is_file():
        raise ContainerError(f"{path}: no such file")
    try:
        if not zipfile.is_zipfile(path):  # np.load would try it as a pickle
            raise ContainerError(f"{path}: not an npz file (not a zip archive)")
        with np.load(path, allow_pickle=False) as npz:
            if HEADER_KEY not in npz.files:
                raise ContainerError(f"{path}: not an anatomorph {format_name} file (no header)")
            header = json.loads(npz[HEADER_KEY].tobytes().decode("utf-8"))
            if not isinstance(header, dict):
                raise ContainerError(f"{path}: corrupted header (not a JSON object)")
            if header.get("format") != format_name:
                raise ContainerError(
                    f"{path}: format {header.get('format')!r}, expected {format_name!r}"
                )
            if header.get("version") != version:
                raise ContainerError(
                    f"{path}: format version {header.get('version')}, this anatomorph reads "
                    f"version {version}; re-create the file with this version"
                )
            expected = header.get("arrays")
            if not isinstance(expected, dict) or not all(
                isinstance(info, dict) and {"dtype", "shape", "sha256"} <= set(info)
                for info in expected.values()
            ):
                raise ContainerError(f"{path}: corrupted header (no valid 'arrays' table)")
            if not isinstance(header.get("metadata"), dict):
                raise ContainerError(f"{path}: corrupted header (no 'metadata' object)")
            present = set(npz.files) - {HEADER_KEY}
            if present != set(expected):
                missing = sorted(set(expected) - present)
                extra = sorted(present - set(expected))
                raise ContainerError(f"{path}: arrays missing {missing}, unexpected {extra}")
            arrays = {}
            for name, info in expected.items():
                array = npz[name]
                if (
                    array.dtype.str != info["dtype"]
                    or list(array.shape) != info["shape"]
                    or _digest(array) != info["sha256"]
                ):
                    raise ContainerError(f"{path}: array {name!r} is corrupted (checksum mismatch)")
                arrays[name] = array
    except ContainerError:
        raise
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ContainerError(f"{path}: corrupted header ({exc})") from None
    except (
        zipfile.BadZipFile,
        zlib.error,
        ValueError,
        KeyError,
        OSError,
        EOFError,
        SyntaxError,  # numpy parses each array's header as a Python literal
        tokenize.TokenError,
    ) as exc:
        raise ContainerError(f"{path}: corrupted or not an npz file ({exc})") from None
    return header["metadata"], arrays
