"""The one cache folder (`sim.app.cache`), the fit cache's key (`sim.app.models`), package
versions in one place (`scenes.versions`) and the one JSON cleaning rule (`scenes.json_ready`)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from scenes import versions
from scenes.json_ready import json_ready
from sim.app import cache, models


def test_the_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "mine"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_root() == tmp_path / "mine"
    assert cache.fit_cache_dir() == tmp_path / "mine" / "fits"
    monkeypatch.setenv(cache.CACHE_ENV, "")
    assert cache.cache_root() == tmp_path / "xdg" / "anatomorph"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.delenv(cache.CACHE_ENV)
    assert cache.cache_root() == Path.home() / ".cache" / "anatomorph"


def test_the_fit_cache_is_outside_the_repository_and_keyed_by_versions(monkeypatch, tmp_path):
    repository = Path(__file__).resolve().parents[1]
    path = models.cache_path("john")
    assert path.parent == cache.fit_cache_dir() and repository not in path.parents
    assert path.name.startswith("john-") and path.name.endswith(".fit.npz")
    assert models.cache_path("john", tmp_path).parent == tmp_path
    other = versions.package_versions() | {"warp-lang": "0.0.1"}
    monkeypatch.setattr(models, "package_versions", lambda: other)
    assert models.cache_path("john") != path


def test_the_source_digest_covers_the_fitting_code():
    digest = models.fit_source_digest()
    assert len(digest) == 64 and int(digest, 16) >= 0
    assert set(models.FIT_SOURCES) == {"fitting", "scenes"}


def test_an_unknown_body_is_one_clear_error(tmp_path):
    from scenes.errors import InputError

    with pytest.raises(InputError, match="neither a fitted model"):
        models.resolve_model("nobody", tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_versions_are_read_from_the_installed_packages():
    found = versions.package_versions()
    assert tuple(found) == versions.FIT_PACKAGES
    assert found["numpy"] == np.__version__
    assert versions.anatomorph_version() == found["anatomorph"] != "unknown"
    assert versions.package_version("no-such-package-anatomorph") == "unknown"


def test_json_ready_is_strict_json_with_null_for_non_finite_numbers():
    value = {
        1: (np.float32(1.5), np.int64(3), np.array([1.0, np.nan])),
        "path": Path("a/b.usdc"),
        "bad": [math.inf, -math.inf, float("nan")],
        "flag": np.bool_(True),
        "text": "nan",
    }
    plain = json_ready(value)
    assert plain == {
        "1": [1.5, 3, [1.0, None]],
        "path": "a/b.usdc",
        "bad": [None, None, None],
        "flag": True,
        "text": "nan",
    }
    json.dumps(plain, allow_nan=False)
