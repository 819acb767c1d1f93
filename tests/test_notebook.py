"""notebooks/analysis.ipynb runs top to bottom against the session's smoke run."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "analysis.ipynb"


def test_notebook_is_stored_without_outputs() -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert all(c.get("id") for c in nb.cells)  # nbformat 4.5 needs them
    for c in nb.cells:
        if c.cell_type == "code":
            assert not c.outputs and c.execution_count is None


def test_notebook_executes_against_smoke_run(smoke_run, monkeypatch, tmp_path) -> None:
    # a kernel of this very interpreter, found through JUPYTER_PATH: whatever kernels the user
    # has installed, the notebook runs against the mjxgp under test (and nothing is installed)
    spec = tmp_path / "kernels" / "mjxgp-test"
    spec.mkdir(parents=True)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    kernel = {"argv": argv, "display_name": "mjxgp (tests)", "language": "python"}
    (spec / "kernel.json").write_text(json.dumps(kernel))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path))
    monkeypatch.setenv("MJXGP_RUN", str(smoke_run))
    monkeypatch.setenv("MJXGP_REPLAY_S", "1.0")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(
        nb,
        timeout=600,
        kernel_name="mjxgp-test",
        resources={"metadata": {"path": str(NOTEBOOK.parent)}},
    )
    client.execute()  # the kernel inherits MJXGP_RUN from this process
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    images = [o for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(images) >= 3
    tables = [
        o["data"]["text/markdown"]
        for c in nb.cells
        for o in c.get("outputs", [])
        if "text/markdown" in o.get("data", {})
    ]
    assert any("stance slip (m)" in t and "| MuJoCo C |" in t for t in tables)  # plausibility
