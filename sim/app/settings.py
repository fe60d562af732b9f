"""`--set name=value` for parameter dataclasses (FitParams, SimParams): one parser, clear errors."""

from __future__ import annotations

import dataclasses
import re
import typing
from collections.abc import Sequence

from scenes.errors import InputError


def parse_assignments(items: Sequence[str] | None) -> dict[str, str]:
    """['a=1', 'b=x'] -> {'a': '1', 'b': 'x'}; InputError for an item without '='."""
    out: dict[str, str] = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.]*", name.strip()):
            raise InputError(f"--set {item!r}: expected NAME=VALUE")
        out[name.strip()] = value.strip()
    return out


def _convert(name: str, value: str, kind) -> object:
    """Convert text to the field type `kind` (bool, int, float, str, or dict[str, float] written
    as `key:number,key:number`)."""
    expected = getattr(kind, "__name__", str(kind))
    shown = value if value.isprintable() else repr(value)
    try:
        if kind is bool:
            flags = {"1": True, "true": True, "yes": True, "on": True}
            flags |= {"0": False, "false": False, "no": False, "off": False}
            return flags[value.lower()]
        if kind in (int, float, str):
            return kind(value)
        if typing.get_origin(kind) is dict:
            expected = "key:number,key:number"
            out = {}
            for pair in filter(None, value.split(",")):
                key, sep, number = pair.partition(":")
                if not sep:
                    raise ValueError(pair)
                out[key.strip()] = float(number)
            return out
    except (KeyError, ValueError):
        raise InputError(f"--set {name}={shown}: expected {expected}") from None
    raise InputError(f"--set {name}: a parameter of type {kind} cannot be set from the CLI")


def settable_names(params) -> list[str]:
    """Field names of the dataclass `params`, a nested dataclass field's as `field.sub`."""
    out = []
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if dataclasses.is_dataclass(value):
            out += [f"{f.name}.{sub}" for sub in settable_names(value)]
        else:
            out.append(f.name)
    return out


def apply_settings(params, assignments: dict[str, str]):
    """A copy of the dataclass `params` with `assignments` converted to each field's type
    (`outer.inner` names a field of a nested dataclass field), validated with
    `params.validate()`. Unknown names are listed with the known ones."""
    known = settable_names(params)
    nested: dict[str, dict[str, str]] = {}
    changes = {}
    hints = typing.get_type_hints(type(params))
    for name, value in assignments.items():
        if name not in known:
            raise InputError(f"--set {name}: unknown parameter; known: {', '.join(known)}")
        outer, dot, inner = name.partition(".")
        if dot:
            nested.setdefault(outer, {})[inner] = value
        else:
            changes[name] = _convert(name, value, hints[name])
    for outer, inner in nested.items():
        try:
            changes[outer] = apply_settings(getattr(params, outer), inner)
        except InputError as err:  # name the field as the user wrote it
            raise InputError(str(err).replace("--set ", f"--set {outer}.", 1)) from None
    return dataclasses.replace(params, **changes).validate()
