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


def test_failure_keeps_the_previous_file_and_leaves_no_temporary(tmp_path):
    path = write_text_atomic(tmp_path / "a.txt", "old")
    with pytest.raises(RuntimeError), atomic_output(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]
