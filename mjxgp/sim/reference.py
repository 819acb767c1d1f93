"""MuJoCo C reference path: one individual on one stage, with the same controller code.

The controller step, the contact planes and the fall rule are the very JAX functions the MJX
rollout uses (jit-compiled for the CPU); only the physics differs. This is how MJX results are
checked against the reference simulator.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxgp.sim.cpg import RightHandSide, controller_step, initial_z, normalise_sensors
from mjxgp.sim.model import robot_index
from mjxgp.sim.physics import SimConfig, build_model, fallen, initial_data, place_ground
from mjxgp.sim.scenario import Scenario
from mjxgp.sim.terrain import terrain_id


@dataclasses.dataclass(frozen=True)
class StageResult:
    """One individual on one stage. Displacements in metres; trajectories per control step."""

    forward: float
    lateral: float
    fell: bool
    invalid: bool
    com: np.ndarray  # f[T, 3] centre of mass of the whole robot
    feet: np.ndarray  # f[T, 2, 3] foot body positions (left, right)
    touch: np.ndarray  # bool[T, 2]
    active: np.ndarray  # bool[T] before the stage's fall or early stop


@functools.partial(jax.jit, static_argnums=(0, 6))
def _controller(rhs, params, z, t, sensors, leg_range, cpg):
    return controller_step(rhs, params, z, t, sensors, leg_range, cpg)


_fallen = jax.jit(fallen, static_argnums=3)


def simulate_stage(
    rhs: RightHandSide,
    params: Any,
    scenario: Scenario,
    stage: int,
    sim: SimConfig = SimConfig(),
    *,
    feedback: bool = True,
    model: mujoco.MjModel | None = None,
) -> StageResult:
    """Run one individual (`params` unbatched) on stage `stage` of `scenario` in MuJoCo C."""
    m = model if model is not None else build_model(sim)
    idx = robot_index(m)
    name = scenario.terrains[stage]
    tid = terrain_id(name)
    d = initial_data(m, name, sim.cpg)
    cpg = sim.cpg
    n_sub = sim.n_substeps(m)
    steps = round(scenario.duration_s / cpg.control_dt)
    leg_range = jnp.asarray(idx.leg_range, jnp.float32)
    start = d.xpos[idx.torso_body, :2].copy()
    z = initial_z(cpg)
    disp = np.zeros(2)
    fell = invalid = done = False
    com, feet, touch, active = [], [], [], []
    for k in range(steps):
        t = jnp.float32(k * cpg.control_dt)
        sensors = normalise_sensors(
            jnp.asarray(d.sensordata[idx.accel_adr : idx.accel_adr + 3]),
            jnp.asarray(d.sensordata[idx.gyro_adr : idx.gyro_adr + 3]),
            jnp.asarray(d.sensordata[idx.touch_adr]),
            cpg,
        )
        if not feedback:
            sensors = jnp.zeros_like(sensors)
        z, q, bad = _controller(rhs, params, z, t, sensors, leg_range, cpg)
        d.ctrl[idx.leg_ctrl.ravel()] = np.asarray(q).ravel()
        for _ in range(n_sub):
            place_ground(d, idx, tid)
            mujoco.mj_step(m, d)
        finite = bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)))
        invalid = invalid or bool(bad) or not finite
        if not finite:
            done = True
        active.append(not done)
        com.append(d.subtree_com[idx.torso_body].copy())
        feet.append(d.xpos[idx.foot_bodies].copy())
        touch.append(d.sensordata[idx.touch_adr] > cpg.touch_threshold)
        if done:
            continue
        disp = d.xpos[idx.torso_body, :2] - start
        if bool(_fallen(d.xpos[idx.torso_body], d.xmat[idx.torso_body][8], tid, sim)):
            fell = done = True
        elif scenario.max_forward_m is not None and disp[0] >= scenario.max_forward_m:
            done = True
    return StageResult(
        forward=float(disp[0]),
        lateral=float(disp[1]),
        fell=fell,
        invalid=invalid,
        com=np.array(com),
        feet=np.array(feet),
        touch=np.array(touch),
        active=np.array(active),
    )
