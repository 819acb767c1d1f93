"""Multi-host training: two CPU processes joined by jax.distributed share out the runs, and each
run equals the same run of a one-host command (fake evaluator, so this is the bookkeeping:
run indices, key streams, folders, checkpoints without cross-host barriers)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

SCRIPT = textwrap.dedent(
    """
    import sys
    from mjxgp import train
    from mjxgp.evolve.testing import make_fake_evaluate
    sys.exit(train.main(sys.argv[1:], make_evaluate=make_fake_evaluate))
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _main(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    return subprocess.Popen(
        [sys.executable, "-c", SCRIPT, "exp=smoke", "generations=2", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _best(folder: Path) -> dict[int, list[list[int]]]:
    import json

    summary = json.loads((folder / "summary.json").read_text())
    return {(b["run"], b["controller"]): (b["fitness"], b["ops"]) for b in summary["best"]}


def test_two_processes_split_the_runs(tmp_path: Path) -> None:
    port = _free_port()
    multi = tmp_path / "multi"
    dist = [
        "distributed.enabled=true",
        f"distributed.coordinator=127.0.0.1:{port}",
        "distributed.num_processes=2",
        "runs=4",
        f"out={multi}",
    ]
    procs = [_main([*dist, f"distributed.process_id={k}"]) for k in range(2)]
    single = _main(["runs=4", f"out={tmp_path / 'single'}"])
    for p in [*procs, single]:
        out, _ = p.communicate(timeout=300)
        assert p.returncode == 0, out
    one_host = _best(tmp_path / "single")
    for k in range(2):
        mine = _best(multi / f"process{k}")
        assert sorted({r for r, _ in mine}) == [2 * k, 2 * k + 1]
        for key, (fitness, ops) in mine.items():
            assert fitness == one_host[key][0]
            np.testing.assert_array_equal(ops, one_host[key][1])
        assert (multi / f"process{k}" / "checkpoints" / "2").is_dir()


def test_uneven_split_fails_fast(tmp_path: Path) -> None:
    p = _main(
        [
            "distributed.enabled=true",
            "distributed.num_processes=3",
            "runs=4",
            f"out={tmp_path / 'x'}",
        ]
    )
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 2 and "runs" in out
    assert not (tmp_path / "x").exists()
