"""Shared fixtures: the session's own cache folder (`ANATOMORPH_CACHE`), and the built-in body
john fitted once per test session with the default parameters, for every test that needs a
fitted model but not a particular one."""

import os
import shutil
import signal

import pytest

from sim.app.cache import CACHE_ENV


@pytest.fixture(scope="session", autouse=True)
def anatomorph_cache(tmp_path_factory):
    """The cache folder of this session, for the tests and the commands they start: the user's
    cache is neither read nor written, and a built-in body is fitted at most once."""
    folder = tmp_path_factory.mktemp("anatomorph_cache")
    saved = os.environ.get(CACHE_ENV)
    os.environ[CACHE_ENV] = str(folder)
    yield folder
    if saved is None:
        os.environ.pop(CACHE_ENV, None)
    else:
        os.environ[CACHE_ENV] = saved


@pytest.fixture(scope="session")
def john_model(anatomorph_cache):
    """john's `FittedModel` with the default parameters, fitted once per session and cached
    where `anatomorph animate john` and `load_fit("john")` find it."""
    from sim.app.models import load_fit

    return load_fit("john")


@pytest.fixture(scope="session")
def john_fit(john_model, tmp_path_factory):
    """Path of a copy of john's session fit (a file of the test's own: the cache stays
    untouched whatever a test does next to it)."""
    from sim.app.models import cache_path

    path = tmp_path_factory.mktemp("john_fit") / "john.fit.npz"
    shutil.copyfile(cache_path("john"), path)
    return path


@pytest.fixture
def keep_signal_handlers():
    """Restore SIGTERM/SIGHUP handling after a test that runs `sim.app.cli.main` in-process (the
    CLI turns them into exceptions)."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)}
    yield
    for s, handler in saved.items():
        signal.signal(s, handler)
