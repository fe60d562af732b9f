"""Shared helpers of the command-line tests: run `anatomorph` in-process, read its one error
line, write a built-in body as a user's skin + skeleton JSON."""

import numpy as np
import trimesh

from scenes.body import builtin_body, save_skeleton_json
from sim.app.cli import main


def run_cli(capsys, *args):
    """(exit code, stdout, stderr) of `anatomorph ARGS` run in this process."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def error_line(err: str) -> str:
    """The one error line of `err` (progress lines aside); fails if there is not exactly one
    or a traceback was printed."""
    lines = [ln for ln in err.splitlines() if ln.startswith("anatomorph ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def write_user_body(folder, stem: str, body: str = "john"):
    """A built-in body's skin as FOLDER/STEM.ply and its skeleton as FOLDER/STEM.json (metres,
    Z up). Returns (Body, mesh path, skeleton path)."""
    source = builtin_body(body)
    mesh = folder / f"{stem}.ply"
    trimesh.Trimesh(np.array(source.vertices), np.array(source.faces), process=False).export(mesh)
    skeleton = folder / f"{stem}.json"
    save_skeleton_json(source, skeleton)
    return source, mesh, skeleton
