"""Session-wide fixtures shared by several test files (CPU compile time dominates, so a run
of the main command is made once per session and read by every test that needs one)."""

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory) -> Path:
    """A finished `python -m mjxgp.train exp=smoke` run folder (made in-process, once)."""
    from mjxgp.train import main

    out = tmp_path_factory.mktemp("smoke") / "run"
    assert main(["exp=smoke", f"out={out}"]) == 0
    return out
