"""Versioned npz container: bit-identical round trip, clear errors, atomic writes."""

import numpy as np
import pytest

from fitting.npz_io import ContainerError, load_container, save_container


def _arrays():
    rng = np.random.default_rng(3)
    return {
        "vertices": rng.normal(size=(100, 3)),
        "faces": rng.integers(0, 100, size=(50, 3)).astype(np.int32),
        "weights": rng.random((100, 4)).astype(np.float32),
        "empty": np.zeros((0, 3)),
    }


def test_round_trip_is_bit_identical(tmp_path):
    arrays = _arrays()
    path = save_container(
        tmp_path / "a.npz", format_name="test", version=2, metadata={"k": [1, 2]}, arrays=arrays
    )
    meta, loaded = load_container(path, format_name="test", version=2)
    assert meta == {"k": [1, 2]}
    for name, array in arrays.items():
        assert loaded[name].dtype == array.dtype
        assert loaded[name].tobytes() == array.tobytes()
    # the same inputs give the same file bytes
    path2 = save_container(
        tmp_path / "b.npz", format_name="test", version=2, metadata={"k": [1, 2]}, arrays=arrays
    )
    assert path.read_bytes() == path2.read_bytes()


def test_wrong_version_and_format(tmp_path):
    path = save_container(tmp_path / "a.npz", format_name="test", version=1, metadata={}, arrays={})
    with pytest.raises(ContainerError, match="version 1.*reads version 2"):
        load_container(path, format_name="test", version=2)
    with pytest.raises(ContainerError, match="format 'test', expected 'other'"):
        load_container(path, format_name="other", version=1)


def test_corruption_is_detected(tmp_path):
    path = save_container(
        tmp_path / "a.npz", format_name="test", version=1, metadata={}, arrays=_arrays()
    )
    data = bytearray(path.read_bytes())
    # flip bytes inside the first array's data (after its local zip header)
    offset = data.find(b"vertices") + 400
    data[offset : offset + 8] = b"\xff" * 8
    bad = tmp_path / "bad.npz"
    bad.write_bytes(bytes(data))
    with pytest.raises(ContainerError, match="bad.npz"):
        load_container(bad, format_name="test", version=1)
    truncated = tmp_path / "trunc.npz"
    truncated.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(ContainerError, match="trunc.npz"):
        load_container(truncated, format_name="test", version=1)
    with pytest.raises(ContainerError, match="no such file"):
        load_container(tmp_path / "missing.npz", format_name="test", version=1)


def test_failed_write_leaves_previous_file(tmp_path):
    path = save_container(
        tmp_path / "a.npz", format_name="test", version=1, metadata={}, arrays={"x": np.ones(3)}
    )
    before = path.read_bytes()
    with pytest.raises(ValueError, match="object"):
        save_container(
            path, format_name="test", version=1, metadata={}, arrays={"x": np.array([{}])}
        )
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz"]
