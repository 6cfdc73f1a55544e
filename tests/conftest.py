"""Test-suite configuration: Hypothesis profiles, the shared fixtures, the ``integration`` mark.

Hypothesis: ``ci`` (the default) is reproducible: examples come from a fixed seed
(``derandomize``), so every run of the suite tests the same inputs, and no deadline applies
(timing is noisy on a busy machine). ``slow`` draws many more, random, examples:
``RMPC_HYPOTHESIS=slow pytest``. A test's own ``@settings`` overrides the profile's count.

Fixtures: ``cli`` (the suite's one CLI runner, :mod:`tests.helpers`), ``write_spec`` (a spec
file in the test's ``tmp_path``) and ``reproduced`` (one ``rmpc reproduce --quick`` for the
whole session, on the small paper folder below). Tests that take ``reproduced`` are marked
``integration`` here; the others that start processes or run studies carry the mark in their
file. ``python -m pytest -m "not integration"`` is the inner loop.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest
from hypothesis import settings

from tests import helpers

try:
    import _posixsubprocess
except ImportError:  # not a POSIX system
    _posixsubprocess = None
from tests.reproduction import Reproduced, write_paper_folder

settings.register_profile("ci", derandomize=True, max_examples=50, deadline=None,
                          print_blob=True)
settings.register_profile("slow", max_examples=1000, deadline=None, print_blob=True)
settings.load_profile(os.environ.get("RMPC_HYPOTHESIS", "ci"))


@pytest.fixture(scope="session")
def cli() -> helpers.Cli:
    """The suite's CLI runner."""
    return helpers.Cli()


@pytest.fixture
def write_spec(tmp_path: Path) -> helpers.SpecWriter:
    """``write_spec(text_or_mapping, name="spec.yaml", folder=tmp_path) -> path``: a spec
    file (a mapping is dumped as YAML in its own key order)."""

    def write(spec: str | Mapping[str, Any], name: str = "spec.yaml",
              folder: Path | None = None) -> Path:
        return helpers.write_spec(tmp_path if folder is None else folder,
                                  spec if isinstance(spec, str) else dict(spec), name)

    return write


# --------------------------------------------------------------- one quick reproduction

@pytest.fixture(scope="session")
def reproduced(tmp_path_factory: pytest.TempPathFactory) -> Reproduced:
    """One quick reproduction for every test that reads its output (read only)."""
    cwd = tmp_path_factory.mktemp("reproduce")
    write_paper_folder(cwd)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(cwd)
        result = helpers.invoke("reproduce", "--quick", "--workers", "1")
    return Reproduced(cwd, result)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A test of the session's reproduction is an integration test, and under xdist the
    tests that share it run on one worker (``--dist loadgroup``), so it runs once. A ``slow``
    test is an integration test too (``-m "not integration"`` replaces the default
    ``-m "not slow"``, and the inner loop must still leave the long studies out)."""
    for item in items:
        if "reproduced" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.integration)
            item.add_marker(pytest.mark.xdist_group("reproduce"))
        if item.get_closest_marker("slow") is not None:
            item.add_marker(pytest.mark.integration)


# ------------------------------------------- the inner loop starts no process

class _Processes:
    """Whether the running test may start a process: only an ``integration`` test may, so
    ``-m "not integration"`` stays in-process (a test that forgets the mark fails, naming
    it)."""

    allowed = True
    test = ""


def _guarded(start: Any) -> Any:
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        if not _Processes.allowed:
            raise AssertionError(f"{_Processes.test} starts a process: mark it "
                                 "@pytest.mark.integration (tests/conftest.py)")
        return start(*args, **kwargs)

    return wrapped


# matplotlib builds its font cache on first use with ``fc-list`` (a process): build it here,
# before any test runs, so a fresh machine's first figure test does not trip the guard
import matplotlib.font_manager  # noqa: E402,F401

# every way a test starts a process ends in one of these: subprocess (its own binding of
# fork_exec, or posix_spawn), multiprocessing (fork; forkserver and spawn by fork_exec),
# concurrent.futures and dask's local cluster
for _owner, _name in ((os, "fork"), (os, "posix_spawn"), (os, "posix_spawnp"),
                      (_posixsubprocess, "fork_exec"), (subprocess, "_fork_exec")):
    if _owner is not None and hasattr(_owner, _name):  # POSIX names; absent elsewhere
        setattr(_owner, _name, _guarded(getattr(_owner, _name)))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Any:
    """Allow processes for the test (its setup, call and teardown) only with the mark."""
    _Processes.allowed = item.get_closest_marker("integration") is not None
    _Processes.test = item.nodeid
    try:
        yield
    finally:
        _Processes.allowed = True
