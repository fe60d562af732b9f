"""`anatomorph bodies`: list the built-in bodies (numpy only, well under a second)."""

from __future__ import annotations

import argparse
import json
import sys

from scenes.body import BUILTIN_BODIES, builtin_body


def describe_bodies() -> list[dict]:
    """One record per built-in body: name, description, macros, height, mass, counts."""

    rows = []
    for name, spec in BUILTIN_BODIES.items():
        body = builtin_body(name)
        rows.append(
            {
                "name": name,
                "description": spec["description"],
                "macros": dict(spec["macros"]),
                "height_m": round(body.height_m, 4),
                "mass_kg": round(body.mass_kg, 2),
                "vertices": len(body.vertices),
                "faces": len(body.faces),
                "source": body.source,
            }
        )
    return rows


def format_table(rows: list[dict]) -> str:
    """A plain-text table of `describe_bodies()` rows."""
    head = ("name", "description", "height m", "mass kg", "vertices", "faces", "macros")
    lines = [
        (
            r["name"],
            r["description"],
            f"{r['height_m']:.3f}",
            f"{r['mass_kg']:.1f}",
            str(r["vertices"]),
            str(r["faces"]),
            " ".join(f"{k}={v:g}" for k, v in r["macros"].items()),
        )
        for r in rows
    ]
    widths = [max(len(x) for x in col) for col in zip(head, *lines, strict=True)]
    right = {2, 3, 4, 5}

    def fmt(cells: tuple[str, ...]) -> str:
        return "  ".join(
            c.rjust(w) if i in right else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    return "\n".join([fmt(head)] + [fmt(line) for line in lines])


def run(args: argparse.Namespace) -> int:
    rows = describe_bodies()
    if getattr(args, "json", False):
        json.dump(rows, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(format_table(rows))
        print("mass = skin volume x 1000 kg/m^3; heights are the skin's vertical extent")
    return 0
