"""MJX's physics replaced by a cheap stand-in with the same `mjx.Data` (the `toy_physics`
fixture of conftest.py, and a test's subprocess, which has no monkeypatch)."""

from collections.abc import Callable
from typing import Any


def install(set_attr: Callable[[Any, str, Any], None]) -> None:
    """Replace MJX's physics by a cheap stand-in with the same `mjx.Data`, each function set
    by ``set_attr(mjx, name, stand_in)`` (pytest's ``monkeypatch.setattr``, or ``setattr``).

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
    import mujoco
    import numpy as np
    from mujoco import mjx

    def toy_step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
        ground = np.asarray(m.geom_type)[np.asarray(m.pair_geom2)] == mujoco.mjtGeom.mjGEOM_PLANE
        w, x, y, z = d.mocap_quat.T
        setting = (
            jnp.sum(m.body_mass)
            + jnp.sum(m.dof_damping)
            + jnp.sum(m.dof_armature)
            + jnp.sum(m.dof_frictionloss)
            + 0.01 * jnp.sum(m.actuator_gainprm[:, 0])
            + jnp.sum(m.pair_friction[ground, 0])  # randomised; the leg pairs vary by model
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

    set_attr(mjx, "step", toy_step)
    set_attr(mjx, "kinematics", toy_kinematics)
    set_attr(mjx, "forward", toy_kinematics)  # no dynamics to compute at a start
    for stage in ("sensor_pos", "sensor_vel"):  # the sensor stage is toy_sensors alone
        set_attr(mjx, stage, lambda m, d: d)
    set_attr(mjx, "sensor_acc", toy_sensors)
