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
    """MJX's physics replaced, for one test, by a cheap stand-in with the same `mjx.Data`.

    For tests of bookkeeping that does not depend on what the physics computes (which world a
    batch slot holds, what follows it), where real physics would take a minute to compile for
    every batch size. In `mjx.step` each world's torso drifts at a velocity set by its
    controls, its own velocity (so a push carries on), its leg posture, its model's
    randomisable fields and its terrain (which also make some worlds sink until they fall).
    The robot moves only along its free joint, so `mjx.kinematics` (and `mjx.forward`, at a
    start) translates its frames with it, and the sensor stage reads the torso's state. NaN
    controls give NaN states. Evaluators built inside such a test must not be used outside
    it."""
    import jax.numpy as jnp
    import numpy as np
    from mujoco import mjx

    def toy_step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
        w, x, y, z = d.mocap_quat.T
        setting = (
            jnp.sum(m.body_mass)
            + jnp.sum(m.dof_damping)
            + jnp.sum(m.dof_armature)
            + jnp.sum(m.dof_frictionloss)
            + 0.01 * jnp.sum(m.actuator_gainprm[:, 0])
            + jnp.sum(m.pair_friction[:, 0])
            + jnp.sum(d.mocap_pos[:, 2])  # the ground planes under the robot, as placed:
            + jnp.sum(2 * (x * z - w * y) + 2 * (y * z + w * x) + 1 - 2 * (x * x + y * y))
        )  # (their height, and the third row of their rotation matrix)
        half = d.ctrl.shape[0] // 2
        drive = jnp.sin(3.0 * jnp.sum(d.ctrl))
        target = jnp.stack(
            [
                0.3 + 0.1 * drive + 0.2 * jnp.sin(50.0 * setting),
                0.1 * jnp.tanh(jnp.sum(d.ctrl[:half]) - jnp.sum(d.ctrl[half:]))
                + 0.1 * jnp.sin(jnp.sum(d.qpos[7:])),  # the legs' posture
                -0.3 * jnp.maximum(jnp.sin(50.0 * setting + 2.0), 0.0),
            ]
        )
        qvel = d.qvel.at[:3].set(0.9 * d.qvel[:3] + 0.1 * target)
        qpos = d.qpos.at[:3].add(m.opt.timestep * qvel[:3])
        return toy_kinematics(m, d.replace(qpos=qpos, qvel=qvel, time=d.time + m.opt.timestep))

    def toy_kinematics(m: mjx.Model, d: mjx.Data) -> mjx.Data:
        root = int(np.asarray(m.jnt_bodyid)[0])  # the free joint's body: its frame is qpos[:3]
        robot = np.asarray(m.body_rootid) == root
        geoms, sites = robot[np.asarray(m.geom_bodyid)], robot[np.asarray(m.site_bodyid)]
        shift = d.qpos[:3] - d.xpos[root]
        return d.replace(
            xpos=d.xpos.at[robot].add(shift),
            subtree_com=d.subtree_com.at[robot].add(shift),
            geom_xpos=d.geom_xpos.at[geoms].add(shift),
            site_xpos=d.site_xpos.at[sites].add(shift),
        )

    def toy_sensors(m: mjx.Model, d: mjx.Data) -> mjx.Data:
        # every reading follows the world's own torso, so a slot read from another world shows
        state = jnp.concatenate([d.qvel[:3], d.qpos[:3]])
        return d.replace(sensordata=jnp.resize(10.0 * jnp.tanh(state), d.sensordata.shape))

    monkeypatch.setattr(mjx, "step", toy_step)
    monkeypatch.setattr(mjx, "kinematics", toy_kinematics)
    monkeypatch.setattr(mjx, "forward", toy_kinematics)  # no dynamics to compute at a start
    for stage in ("sensor_pos", "sensor_vel"):  # the sensor stage is toy_sensors alone
        monkeypatch.setattr(mjx, stage, lambda m, d: d)
    monkeypatch.setattr(mjx, "sensor_acc", toy_sensors)
