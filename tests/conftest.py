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


@pytest.fixture
def toy_physics(monkeypatch):
    """`mjx.step` replaced, for one test, by a cheap stand-in with the same `mjx.Data`.

    For tests of bookkeeping that does not depend on what the physics computes (which world a
    batch slot holds, what follows it), where a real step would take a minute to compile for
    every batch size. Each world's torso drifts at a velocity set by its controls, its own
    velocity (so a push carries on), its model's randomisable fields and its terrain (which
    also make some worlds sink until they fall), and its kinematics follow; `mjx.forward` is
    the kinematics alone. NaN controls give NaN states. Evaluators built inside such a test
    must not be used outside it."""
    import jax.numpy as jnp
    import mujoco
    import numpy as np
    from mujoco import mjx

    def toy_step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
        planes = np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)  # as placed
        setting = (
            jnp.sum(m.body_mass)
            + jnp.sum(m.dof_damping)
            + jnp.sum(m.dof_armature)
            + jnp.sum(m.dof_frictionloss)
            + 0.01 * jnp.sum(m.actuator_gainprm[:, 0])
            + jnp.sum(m.pair_friction[:, 0])
            + jnp.sum(d.geom_xmat[planes, 2])  # the terrain under the robot
            + jnp.sum(d.geom_xpos[planes, 2])
        )
        half = d.ctrl.shape[0] // 2
        drive = jnp.sin(3.0 * jnp.sum(d.ctrl))
        target = jnp.stack(
            [
                0.3 + 0.1 * drive + 0.2 * jnp.sin(50.0 * setting),
                0.1 * jnp.tanh(jnp.sum(d.ctrl[:half]) - jnp.sum(d.ctrl[half:])),
                -0.3 * jnp.maximum(jnp.sin(50.0 * setting + 2.0), 0.0),
            ]
        )
        qvel = d.qvel.at[:3].set(0.9 * d.qvel[:3] + 0.1 * target)
        qpos = d.qpos.at[:3].add(m.opt.timestep * qvel[:3])
        return mjx.kinematics(m, d.replace(qpos=qpos, qvel=qvel, time=d.time + m.opt.timestep))

    monkeypatch.setattr(mjx, "step", toy_step)
    monkeypatch.setattr(mjx, "forward", mjx.kinematics)  # no dynamics to compute at a start
