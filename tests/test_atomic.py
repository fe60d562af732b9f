"""Atomic outputs: complete files only, usual permissions, previous file kept on failure."""

import os
import stat

import pytest

from scenes.atomic import atomic_output, write_text_atomic


def test_written_file_has_umask_permissions(tmp_path):
    path = write_text_atomic(tmp_path / "a.txt", "hello")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    assert path.read_text() == "hello"


def test_permissions_are_found_without_setting_the_umask(monkeypatch, tmp_path):
    """Reading the umask with `os.umask` sets it for a moment, which a file created by
    another thread (Dask workers, writers) would get: the mode is found without it, by
    /proc/self/status and by a probe file where that is missing."""
    from scenes import atomic

    mask = os.umask(0)
    os.umask(mask)
    expected = 0o666 & ~mask

    def no_umask(_mask):
        raise AssertionError("os.umask called")

    monkeypatch.setattr(os, "umask", no_umask)
    assert atomic.new_file_mode() == expected
    real_read_text = atomic.Path.read_text

    def no_proc(self, *args, **kwargs):
        if str(self) == "/proc/self/status":
            raise OSError("no /proc here")
        return real_read_text(self, *args, **kwargs)

    monkeypatch.setattr(atomic.Path, "read_text", no_proc)
    assert atomic.new_file_mode() == expected
    path = write_text_atomic(tmp_path / "b.txt", "x")
    assert stat.S_IMODE(path.stat().st_mode) == expected


def test_failure_keeps_the_previous_file_and_leaves_no_temporary(tmp_path):
    path = write_text_atomic(tmp_path / "a.txt", "old")
    with pytest.raises(RuntimeError), atomic_output(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]
