"""The command line: fast help, lazy heavy imports, clear errors."""

import subprocess
import sys

import pytest

HEAVY = ("warp", "mujoco", "pxr", "trimesh", "matplotlib", "dask", "distributed", "scipy")


def _run(*args, **kw):
    return subprocess.run(
        [sys.executable, "-m", "sim.app.cli", *args], capture_output=True, text=True, **kw
    )


def test_help_imports_nothing_heavy():
    """`--help` stays fast by importing none of the heavy libraries (their import is most of
    a command's start-up); how fast it is, `anatomorph bench` would say, not a timed test."""
    code = (
        "import sys; from sim.app.cli import build_parser; build_parser().format_help(); "
        "print(','.join(m for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = {m.split(".")[0] for m in out.stdout.strip().split(",")}
    assert not loaded & set(HEAVY), loaded & set(HEAVY)


def test_help_process_lists_every_command():
    from sim.app.cli import COMMANDS

    result = _run("--help")
    assert result.returncode == 0, result.stderr
    names = [add.__name__.removeprefix("_add_") for add in COMMANDS]
    assert names[0] == "bodies" and len(names) == 9
    for name in names:
        assert f"    {name} " in result.stdout, name


@pytest.mark.parametrize(
    "command", ["bodies", "demo", "fit", "skeleton", "animate", "preview", "bench"]
)
def test_every_command_has_help(command):
    result = _run(command, "--help")
    assert result.returncode == 0
    assert "usage: anatomorph" in result.stdout


def test_unknown_command_fails():
    result = _run("no-such-command")
    assert result.returncode != 0
    assert "invalid choice" in result.stderr


def test_bodies_lists_the_built_in_bodies():
    result = _run("bodies")
    assert result.returncode == 0, result.stderr
    for name in ("john", "eric", "mary", "max"):
        assert name in result.stdout
    assert "13380" in result.stdout


def test_demo_runs_end_to_end_and_writes_outputs(tmp_path, anatomorph_cache):
    result = _run("demo", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "muscle samples inside skin         100.00 %" in result.stdout
    assert "animate (kinematic): 316 frames at 120 fps" in result.stdout
    assert "usdview" in result.stdout and "Blender" in result.stdout
    from sim.app.models import cache_path

    cached = cache_path("john")  # in the cache, not beside the output
    assert cached.parent == anatomorph_cache / "fits" and f"-> {cached}" in result.stdout
    assert cached.stat().st_size > 1_000_000
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "john_fit.png",
        "john_walk.png",
        "john_walk.usdc",
    ]
    assert (tmp_path / "john_walk.usdc").stat().st_size > 10_000_000
    assert (tmp_path / "john_walk.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "john_fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from exports.usd_validate import validate_stage

    assert validate_stage(tmp_path / "john_walk.usdc") == []
    again = _run("demo", "--out", str(tmp_path))  # the second run reuses the cached fit
    assert again.returncode == 0 and "fit: cached" in again.stdout
