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


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory) -> Path:
    """A finished `python -m mjxgp.train exp=smoke` run folder (made in-process, once)."""
    from mjxgp.train import main

    out = tmp_path_factory.mktemp("smoke") / "run"
    assert main(["exp=smoke", f"out={out}"]) == 0
    return out
