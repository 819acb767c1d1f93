"""Shared by the MJX rollout and the MuJoCo C reference: model options, start state, falls.

MJX settings are set here and in the model file; each is documented where it is set and is
checked against MuJoCo C at accurate settings (tests/test_sim_rollout.py, BENCHMARKS.md).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxgp.sim.cpg import CPGConfig, initial_z, leg_targets
from mjxgp.sim.model import (
    DEFAULT_CAPSULE_FEET,
    DEFAULT_FIXED_ARMS,
    FOOT_CAPSULES,
    RobotIndex,
    default_model,
    robot_index,
    robot_model,
)
from mjxgp.sim.randomise import RobustConfig
from mjxgp.sim.terrain import contact_planes, height, terrain_id

# Names of the solver settings SimConfig may override (MuJoCo's enums)
SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
DISABLE_FLAGS = {
    n.removeprefix("mjDSBL_").lower(): int(getattr(mujoco.mjtDisableBit, n))
    for n in dir(mujoco.mjtDisableBit)
    if n.startswith("mjDSBL_")
}


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Simulation settings. None means "as in models/darwin_op.xml" (timestep 4 ms, Newton,
    1 iteration, 3 line-search iterations, eulerdamp off: MuJoCo Playground's OP3 settings
    with issue 16's line search). By default the head and arms are welded (fixed_arms).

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
    # MJX's line search runs all ls_iterations under vmap (no early exit): cost is linear in it
    ls_iterations: int | None = dataclasses.field(
        default=None, metadata={"help": "solver line-search iterations; none: the model's (3)"}
    )
    # Speed levers of issue 16 (BENCHMARKS.md, "Issue 16"): each is adopted as a default only
    # where the fidelity check against MuJoCo C at accurate settings passes.
    fixed_arms: bool = dataclasses.field(
        default=DEFAULT_FIXED_ARMS,
        metadata={
            "help": "weld the head and arms at the pose their servos hold (the paper evolves "
            "leg programs only): 18 DoF instead of 26"
        },
    )
    # On since its GPU time was measured (H200, 2026-12-23: 0.87x the defaults' physics step at
    # 500 worlds, 0.91x at 4000) and MJX's fidelity check passed (BENCHMARKS.md, "The contact
    # set").
    capsule_feet: bool = dataclasses.field(
        default=DEFAULT_CAPSULE_FEET,
        metadata={
            "help": f"leg-leg contacts of each foot on {FOOT_CAPSULES} capsules inside its box "
            "instead of the box (one batched capsule-capsule test in MJX instead of box-box "
            "and capsule-box)"
        },
    )
    # Newton factors an nv x nv Hessian every step; CG is cheaper per iteration, but at 1
    # iteration it leaves the contacts unconverged: the robot falls (issue 16), so Newton stays.
    solver: Literal["newton", "cg"] | None = dataclasses.field(
        default=None, metadata={"help": "constraint solver; none: the model's (newton)"}
    )
    cone: Literal["pyramidal", "elliptic"] | None = dataclasses.field(
        default=None, metadata={"help": "friction cone; none: the model's (pyramidal)"}
    )
    disable: tuple[str, ...] = dataclasses.field(
        default=(),
        metadata={
            "help": "MuJoCo disable flags, mjtDisableBit names without mjDSBL_ in lower case, "
            "e.g. [limit]; the model's own (eulerdamp) stay set"
        },
    )
    # Sensors never feed the physics, so the states are the same either way; off saves MJX's
    # sensor stage in n_sub - 1 of n_sub steps (float32 round-off differs slightly).
    sensors_each_substep: bool = dataclasses.field(
        default=False,
        metadata={
            "help": "compute the sensors in every physics step, not only in a control "
            "period's last (the one the controller reads)"
        },
    )
    substep_unroll: int = dataclasses.field(
        default=1,
        metadata={
            "help": "lax.scan unroll of the physics substeps of a control period (speed only)"
        },
    )
    # Under vmap a finished world costs as much as a live one; only a smaller batch saves
    # work. Off until its GPU time and fidelity are measured (BENCHMARKS.md, "Finished worlds").
    compact_levels: int = dataclasses.field(
        default=0,
        metadata={
            "help": "stop simulating finished worlds (fallen, blown up or at the stage's "
            "early stop): the physics batch halves, up to this many times, whenever the live "
            "worlds fit in half of it, and stops when none is left; the outcomes are the full "
            "batch's (with sim.nan_after_end, the programs of finished worlds run on, "
            "controller 2's reading the sensors of the period its world finished). Each "
            "level compiles its own copy of the step; 0: off"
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
    # Going on after a fall would score what a fallen robot's programs do, and controller 2's
    # would read a fallen robot's sensors (the paper does not say; README, "v_nan").
    nan_after_end: bool = dataclasses.field(
        default=False,
        metadata={
            "help": "v_nan also counts after the stage's fall or early stop (the programs run "
            "to its end): the rule of runs made before 2026-12-18; false: only while it runs"
        },
    )
    # The legs collide (issue 10), so they cannot pass through each other, but selection
    # found gaits that walk with them pressed together (3 of the flat run's 8 bests at
    # generation 25, up to 12 N): the plausibility rules call that no gait (README, "The
    # paper's claims"), and fitness must not reward it.
    leg_contact_falls: bool = dataclasses.field(
        default=True,
        metadata={
            "help": "a stage ends as a fall (eq. 8's v_fall) at the first physics step with "
            "any contact force between the two legs; false: the rule of runs made before "
            "2026-12-23, the legs may touch"
        },
    )
    robust: RobustConfig = dataclasses.field(
        default=RobustConfig(),
        metadata={"help": "randomised worlds (issue 12); off: the paper's single world"},
    )

    def __post_init__(self) -> None:
        dt = self.timestep
        if self.substep_unroll < 1:
            raise ValueError(f"sim.substep_unroll must be >= 1, got {self.substep_unroll}")
        if self.compact_levels < 0:
            raise ValueError(f"sim.compact_levels must be >= 0 (0: off), got {self.compact_levels}")
        if dt is not None and not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"sim.timestep must be a positive number of seconds, got {dt}")
        for name in ("iterations", "ls_iterations"):  # MuJoCo's solver needs one at least
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"sim.{name} must be >= 1 (or none: the model's), got {v}")
        if self.solver is not None and self.solver not in SOLVERS:
            raise ValueError(f"sim.solver must be one of {list(SOLVERS)} or none: {self.solver}")
        if self.cone is not None and self.cone not in CONES:
            raise ValueError(f"sim.cone must be one of {list(CONES)} or none, got {self.cone}")
        bad = [f for f in self.disable if f not in DISABLE_FLAGS]
        if bad:
            raise ValueError(f"sim.disable: unknown {bad}; choices: {sorted(DISABLE_FLAGS)}")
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
    """A copy of the robot model (with the arms welded if sim.fixed_arms, the feet's leg-leg
    contacts on capsules if sim.capsule_feet) with SimConfig's overrides applied."""
    # MjModel's copy is a deep copy
    return apply_overrides(copy.copy(robot_model(sim.fixed_arms, sim.capsule_feet)), sim)


def apply_overrides(m: mujoco.MjModel, sim: SimConfig) -> mujoco.MjModel:
    """``m`` (changed in place) with SimConfig's solver overrides; also for models compiled
    from an MjSpec of the robot, such as the viewer's with its drawn terrain (sim.fixed_arms
    and sim.capsule_feet are the spec's: mjxgp.sim.model.robot_spec)."""
    if sim.timestep is not None:
        m.opt.timestep = sim.timestep
    if sim.iterations is not None:
        m.opt.iterations = sim.iterations
    if sim.ls_iterations is not None:
        m.opt.ls_iterations = sim.ls_iterations
    if sim.solver is not None:
        m.opt.solver = SOLVERS[sim.solver]
    if sim.cone is not None:
        m.opt.cone = CONES[sim.cone]
    for flag in sim.disable:
        m.opt.disableflags |= DISABLE_FLAGS[flag]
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
