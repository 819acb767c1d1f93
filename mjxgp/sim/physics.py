"""Shared by the MJX rollout and the MuJoCo C reference: model options, start state, falls.

MJX settings are set here and in the model file; each is documented where it is set and is
checked against MuJoCo C at accurate settings (tests/test_sim_rollout.py, BENCHMARKS.md).
"""

from __future__ import annotations

import copy
import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxgp.sim.cpg import CPGConfig, initial_z, leg_targets
from mjxgp.sim.model import RobotIndex, default_model, robot_index
from mjxgp.sim.randomise import RobustConfig
from mjxgp.sim.terrain import contact_planes, height, terrain_id


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Simulation settings. None means "as in models/darwin_op.xml" (timestep 4 ms, Newton,
    1 iteration, 5 line-search iterations, eulerdamp off: MuJoCo Playground's OP3 settings).

    A fall (v_fall) is the torso's origin dropping below `fall_height` m above the ground
    under it, or the torso's up axis tilting more than `fall_tilt_deg` from vertical. At a
    fall the individual's displacement is frozen for the rest of that stage.
    """

    cpg: CPGConfig = dataclasses.field(default=CPGConfig(), metadata={"help": "the CPG controller"})
    timestep: float | None = dataclasses.field(
        default=None, metadata={"help": "physics timestep, s; none: the model's (4 ms)"}
    )
    iterations: int | None = dataclasses.field(
        default=None, metadata={"help": "constraint solver iterations; none: the model's (1)"}
    )
    ls_iterations: int | None = dataclasses.field(
        default=None, metadata={"help": "solver line-search iterations; none: the model's (5)"}
    )
    substep_unroll: int = dataclasses.field(
        default=1,
        metadata={
            "help": "lax.scan unroll of the physics substeps of a control period (speed only)"
        },
    )
    fall_height: float = dataclasses.field(
        default=0.2,
        metadata={
            "help": "m; a fall: the torso origin below this above the ground (standing: 0.33 m)"
        },
    )
    fall_tilt_deg: float = dataclasses.field(
        default=50.0,
        metadata={"help": "a fall: the torso's up axis tilted more than this from vertical"},
    )
    robust: RobustConfig = dataclasses.field(
        default=RobustConfig(),
        metadata={"help": "randomised worlds (issue 12); off: the paper's single world"},
    )

    def __post_init__(self) -> None:
        dt = self.timestep
        if self.substep_unroll < 1:
            raise ValueError(f"sim.substep_unroll must be >= 1, got {self.substep_unroll}")
        if dt is not None and not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"sim.timestep must be a positive number of seconds, got {dt}")
        for name in ("iterations", "ls_iterations"):  # MuJoCo's solver needs one at least
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"sim.{name} must be >= 1 (or none: the model's), got {v}")
        if not math.isfinite(self.fall_height):
            raise ValueError(f"sim.fall_height must be a finite height (m), got {self.fall_height}")
        if not 0 < self.fall_tilt_deg <= 180:
            raise ValueError(f"sim.fall_tilt_deg must be in (0, 180], got {self.fall_tilt_deg}")
        ratio = self.cpg.control_dt / (dt if dt is not None else default_model().opt.timestep)
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            keys = "sim.timestep, sim.cpg.control_dt" if dt is not None else "sim.cpg.control_dt"
            raise ValueError(
                f"{keys}: sim.cpg.control_dt ({self.cpg.control_dt}) must be a whole number of "
                f"physics timesteps ({dt})"
            )

    def n_substeps(self, m: mujoco.MjModel) -> int:
        """Physics steps per control period."""
        return round(self.cpg.control_dt / m.opt.timestep)


def build_model(sim: SimConfig) -> mujoco.MjModel:
    """A copy of the robot model with SimConfig's overrides applied."""
    return apply_overrides(copy.copy(default_model()), sim)  # MjModel's copy is a deep copy


def apply_overrides(m: mujoco.MjModel, sim: SimConfig) -> mujoco.MjModel:
    """``m`` (changed in place) with SimConfig's solver overrides; also for models compiled
    from an MjSpec of the robot, such as the viewer's with its drawn terrain."""
    if sim.timestep is not None:
        m.opt.timestep = sim.timestep
    if sim.iterations is not None:
        m.opt.iterations = sim.iterations
    if sim.ls_iterations is not None:
        m.opt.ls_iterations = sim.ls_iterations
    return m


# A servo "at its torque limit" for the plausibility figures: its force within 0.1 % of the
# stall torque (the actuator's forcerange clips it there exactly).
TORQUE_LIMIT_SHARE = 0.999

_contact_planes = jax.jit(contact_planes)


def place_ground(d: mujoco.MjData, idx: RobotIndex, terrain: int) -> None:
    """Put the ground planes tangent to the terrain under the foot spheres (host side)."""
    pos, quat = _contact_planes(d.geom_xpos[idx.sphere_geoms], terrain)
    d.mocap_pos[idx.sphere_mocap] = np.asarray(pos)
    d.mocap_quat[idx.sphere_mocap] = np.asarray(quat)


def initial_data(
    m: mujoco.MjModel, terrain: str, cpg: CPGConfig, pose: np.ndarray | None = None
) -> mujoco.MjData:
    """The start state on a terrain: the initial posture, torso at x = y = 0, soles resting on
    the ground (1 mm above it), at rest. `pose` f[2, 6] (rad) offsets the leg joints from the
    posture (sim.robust), the servo targets staying at the posture."""
    idx = robot_index(m)
    d = mujoco.MjData(m)
    q = np.asarray(leg_targets(initial_z(cpg)))
    d.qpos[idx.leg_qpos.ravel()] = q.ravel()
    d.ctrl[idx.leg_ctrl.ravel()] = q.ravel()
    if pose is not None:
        d.qpos[idx.leg_qpos.ravel()] += np.asarray(pose, np.float64).ravel()
    mujoco.mj_kinematics(m, d)
    radius = m.geom_size[idx.sphere_geoms, 0]
    lowest = np.min(d.geom_xpos[idx.sphere_geoms, 2] - radius)
    ground = float(height(jnp.float32(0.0), terrain_id(terrain)))
    d.qpos[2] += ground - lowest + 0.001
    mujoco.mj_forward(m, d)
    place_ground(d, idx, terrain_id(terrain))
    mujoco.mj_forward(m, d)
    return d


def fallen(torso_pos: jax.Array, torso_up_z: jax.Array, terrain: jax.Array | int, sim: SimConfig):
    """The fall rule of SimConfig; torso_pos f32[3], torso_up_z the z component of the
    torso's up axis (xmat[2, 2])."""
    low = torso_pos[2] - height(torso_pos[0], terrain) < sim.fall_height
    tilted = torso_up_z < math.cos(math.radians(sim.fall_tilt_deg))
    return jnp.logical_or(low, tilted)
