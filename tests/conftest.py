"""Shared fixtures: one fit of the built-in body john per test session, for the tests of
command-line behaviour that need a fitted model but not a particular one."""

import signal

import pytest


@pytest.fixture(scope="session")
def john_fit(tmp_path_factory):
    """Path of john fitted with the default parameters (written once per session)."""
    from fitting.fit import fit_body
    from scenes.body import builtin_body

    path = tmp_path_factory.mktemp("john_fit") / "john.fit.npz"
    fit_body(builtin_body("john")).save(path)
    return path


@pytest.fixture
def keep_signal_handlers():
    """Restore SIGTERM/SIGHUP handling after a test that runs `sim.app.cli.main` in-process (the
    CLI turns them into exceptions)."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)}
    yield
    for s, handler in saved.items():
        signal.signal(s, handler)
