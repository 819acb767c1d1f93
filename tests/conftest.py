"""Session-wide fixtures shared by several test files (CPU compile time dominates, so a run
of the main command is made once per session and read by every test that needs one).

JAX's persistent compilation cache is on for the whole session, in a fresh folder removed at
exit, unless ``JAX_COMPILATION_CACHE_DIR`` is already set (a developer may point it at a
lasting folder to make reruns fast). The variables are set before JAX is imported and are
inherited by every subprocess a test starts (``python -m mjxgp.train``, the notebook's
kernel) and by pytest-xdist's workers (``make test`` runs two), so a program that several
tests compile alike is compiled once."""

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="mjxgp-test-jaxcache-")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
# the default 1 s threshold would skip the many mid-sized compiles of a small test
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")


# `make test` runs `--dist loadgroup`: each file is one group, so its module fixtures stay in
# one worker, and files that compile the same programs share a group. Two workers compiling
# one program side by side both miss the cache (the smoke run's 32-world replay, compiled by
# test_analysis and test_bench at once: 80 s each, 2026-12-22); in one worker the second finds
# the first's compile, and the session's smoke run is made once.
SAME_WORKER = {
    name: "smoke_run"
    for name in (
        "test_analysis.py",
        "test_bench.py",
        "test_export.py",
        "test_notebook.py",
        "test_report.py",
    )
}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            group = SAME_WORKER.get(item.path.name, item.path.name)
            item.add_marker(pytest.mark.xdist_group(group))


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory) -> Path:
    """A finished `python -m mjxgp.train exp=smoke` run folder (made in-process, once)."""
    from mjxgp.train import main

    out = tmp_path_factory.mktemp("smoke") / "run"
    assert main(["exp=smoke", f"out={out}"]) == 0
    return out


@pytest.fixture
def toy_physics(monkeypatch):
    """MJX's physics replaced, for one test, by `toy_physics.install`'s stand-in. Evaluators
    built inside such a test must not be used outside it."""
    from toy_physics import install

    install(monkeypatch.setattr)
