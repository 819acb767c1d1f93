"""notebooks/analysis.ipynb runs top to bottom against the session's smoke run."""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "analysis.ipynb"


def test_notebook_is_stored_without_outputs() -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    for c in nb.cells:
        if c.cell_type == "code":
            assert not c.outputs and c.execution_count is None


def test_notebook_executes_against_smoke_run(smoke_run, monkeypatch) -> None:
    from jupyter_client.kernelspec import find_kernel_specs

    if "python3" not in find_kernel_specs():
        # register the venv's own kernel (ipykernel) for this user, then use it
        from ipykernel.kernelspec import install

        install(user=True, kernel_name="python3")
    monkeypatch.setenv("MJXGP_RUN", str(smoke_run))
    monkeypatch.setenv("MJXGP_REPLAY_S", "1.0")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(
        nb,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOK.parent)}},
    )
    client.execute()  # the kernel inherits MJXGP_RUN from this process
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    images = [o for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(images) >= 3
