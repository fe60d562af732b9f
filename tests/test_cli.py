"""The command line: fast help, lazy heavy imports, clear errors."""

import subprocess
import sys
import time

import pytest

HEAVY = ("warp", "mujoco", "pxr", "trimesh")


def _run(*args, **kw):
    return subprocess.run(
        [sys.executable, "-m", "sim.app.cli", *args], capture_output=True, text=True, **kw
    )


def test_help_is_fast_and_imports_nothing_heavy():
    code = (
        "import sys, time; t = time.perf_counter(); from sim.app.cli import build_parser; "
        "build_parser().format_help(); "
        "print(time.perf_counter() - t); print(','.join(m for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    seconds, modules = out.stdout.splitlines()
    assert float(seconds) < 1.0
    loaded = set(modules.split(","))
    assert not loaded & set(HEAVY), loaded & set(HEAVY)


def test_help_process_under_one_second():
    _run("--help", check=True)  # warm the bytecode cache
    start = time.perf_counter()
    result = _run("--help")
    elapsed = time.perf_counter() - start
    assert result.returncode == 0
    assert "bodies" in result.stdout
    assert elapsed < 1.0, f"--help took {elapsed:.2f} s"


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
    (cached,) = (anatomorph_cache / "fits").glob("john-*.fit.npz")  # the cache, not beside
    assert cached.stat().st_size > 1_000_000 and f"-> {cached}" in result.stdout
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
