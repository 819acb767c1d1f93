"""End to end with the real batched MJX evaluator: exp=smoke, tiny and short (CPU)."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from mjxgp import train


def _state(folder: Path) -> dict:
    mngr = ocp.CheckpointManager((folder / "checkpoints").absolute())
    args = ocp.args.Composite(state=ocp.args.StandardRestore())
    got = mngr.restore(mngr.latest_step(), args=args)
    mngr.close()
    return got["state"]


def test_smoke_end_to_end_and_resume(tmp_path: Path) -> None:
    full, part = tmp_path / "full", tmp_path / "part"
    assert train.main(["exp=smoke", f"out={full}", "generations=2"]) == 0
    summary = json.loads((full / "summary.json").read_text())
    assert summary["generations"] == 2 and len(summary["best"]) == 4  # 2 runs x 2 controllers
    for b in summary["best"]:
        assert np.isfinite(b["fitness"]) and len(b["infix"]) == 4
    lines = (full / "best.jsonl").read_text().splitlines()
    assert len(lines) == 2 * 4

    # interrupted after generation 1, resumed: the same populations and fitnesses, bit for bit
    assert train.main(["exp=smoke", f"out={part}", "generations=1"]) == 0
    assert train.main([f"resume={part}", "generations=2"]) == 0
    a, b = _state(full), _state(part)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
