"""Evaluation under randomised conditions (issue 12): settings, draws, and how a drawn
perturbation changes a world, for MJX (batched) and MuJoCo C (one MjModel/MjData) alike.

With ``sim.robust.enabled`` every (individual, stage) is simulated in ``k`` perturbed worlds,
all in the one batched MJX loop (worlds = individuals x stages x k), and eq. 8 is aggregated
over the k worlds (``aggregate``). Off (the default) the evaluation is the paper's: one
unperturbed world, computed by exactly the same code as before this module existed.

Reference ranges are MuJoCo Playground's OP3 domain randomisation
(mujoco_playground/_src/locomotion/op3/randomize.py: floor friction U(0.4, 1.0); link masses
x U(0.9, 1.1); torso +U(-0.3, 0.3) kg; kp x U(0.8, 1.2) with the bias kept at -kp; damping
x U(0.8, 1.2); armature x U(1.0, 1.05); frictionloss x U(0.9, 1.1)) and the sensor noise of
its joystick environments (noise_config scales: gravity 0.05 (in g), gyro 0.2 rad/s, added as
U(-1, 1) x scale). Ours, where Playground has no OP3 counterpart: the command delay (0 to 1
control period), its jitter, the initial pose and the push.

Semantics, the same on both simulators (`model_fields` holds the one formula):
- friction: the sliding friction of the 8 sole-ground pairs (`pair_friction[:, 0:2]`; the
  ground contact is explicit pairs, so `geom_friction` plays no part).
- masses: `body_mass * scale`, then the torso `+ offset` (kg); `body_inertia` scaled by the
  same ratio (each body's density changes, its shape does not). Derived constants
  (`body_invweight0`, ...) are not recomputed: MJX cannot, and C then stays the same.
- kp: `actuator_gainprm[:, 0] = kp * s`, `actuator_biasprm[:, 1] = -kp * s`; damping,
  armature and frictionloss: the hinge dofs' values times their scale.
- delay and jitter: the command computed at the start of control period k reaches the servos
  `round((delay + jitter_k) / timestep)` physics steps later, clipped to [0, 1] period; the
  previous command holds until then. The CPG phase stays exact (it is a function of k).
- noise: U(-1, 1) x amplitude added to each accelerometer (m/s^2) and gyro (rad/s) axis
  before normalisation, fresh every period; touch is left exact.
- pose: an offset (rad) on each leg joint of the start posture (the servo targets are not
  offset), the robot then lowered or raised to rest 1 mm above the ground as usual.
- push: at the start of control period `push_step` the torso's horizontal velocity gets
  `push` (m/s, world frame) added; the sensors of that period were read before it.
Units: SI throughout (m, s, kg, rad); scales are plain factors.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping
from typing import Any, Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxgp.sim.model import RobotIndex

Range = tuple[float, float]

# Key streams: an evaluation key is folded from the variation key with EVAL_STREAM (so the
# variation streams are untouched); held-out transfer worlds use TRANSFER_STREAM.
EVAL_STREAM = 0x0E7A1
TRANSFER_STREAM = 0x7E57


@dataclasses.dataclass(frozen=True)
class RobustConfig:
    """`sim.robust.*`: evaluation under randomised conditions (off by default).

    Ranges are (low, high) of a uniform draw; a range equal to its neutral value ((1, 1) for
    a scale, (0, 0) for an offset or a delay, 0 for an amplitude, none for the friction)
    switches that perturbation off.
    """

    enabled: bool = dataclasses.field(
        default=False, metadata={"help": "evaluate in k perturbed worlds per individual and stage"}
    )
    k: int = dataclasses.field(
        default=1, metadata={"help": "perturbed worlds per individual and stage"}
    )
    aggregate: Literal["mean", "min", "quantile"] = dataclasses.field(
        default="mean", metadata={"help": "how eq. 8 of the k worlds is aggregated"}
    )
    quantile: float = dataclasses.field(
        default=0.25, metadata={"help": "with aggregate=quantile: the order statistic's q"}
    )
    common: bool = dataclasses.field(
        default=True,
        metadata={"help": "every individual of a population meets the same worlds"},
    )
    fresh: bool = dataclasses.field(
        default=True,
        metadata={"help": "new worlds every generation; false: always those of robust.seed"},
    )
    seed: int = dataclasses.field(default=0, metadata={"help": "key of the worlds if not fresh"})
    friction: Range | None = dataclasses.field(
        default=(0.4, 1.0), metadata={"help": "ground sliding friction (Playground OP3)"}
    )
    mass_scale: Range = dataclasses.field(
        default=(0.9, 1.1), metadata={"help": "factor on every link mass (Playground OP3)"}
    )
    torso_mass: Range = dataclasses.field(
        default=(-0.3, 0.3), metadata={"help": "kg added to the torso (Playground OP3)"}
    )
    kp_scale: Range = dataclasses.field(
        default=(0.8, 1.2), metadata={"help": "factor on servo kp (Playground OP3)"}
    )
    damping_scale: Range = dataclasses.field(
        default=(0.8, 1.2), metadata={"help": "factor on joint damping (Playground OP3)"}
    )
    armature_scale: Range = dataclasses.field(
        default=(1.0, 1.05), metadata={"help": "factor on joint armature (Playground OP3)"}
    )
    frictionloss_scale: Range = dataclasses.field(
        default=(0.9, 1.1), metadata={"help": "factor on joint static friction (Playground OP3)"}
    )
    delay: Range = dataclasses.field(
        default=(0.0, 1.0), metadata={"help": "servo command delay, in control periods"}
    )
    jitter_s: float = dataclasses.field(
        default=0.004, metadata={"help": "s, +- on the command's arrival, every period"}
    )
    accel_noise: float = dataclasses.field(
        default=0.4905, metadata={"help": "m/s^2, +- accelerometer noise (0.05 g, Playground)"}
    )
    gyro_noise: float = dataclasses.field(
        default=0.2, metadata={"help": "rad/s, +- gyro noise (Playground)"}
    )
    pose_rad: float = dataclasses.field(
        default=0.05, metadata={"help": "rad, +- on each leg joint of the start posture"}
    )
    push_speed: Range = dataclasses.field(
        default=(0.0, 0.3), metadata={"help": "m/s, horizontal kick of the torso, any heading"}
    )
    push_at: Range = dataclasses.field(
        default=(0.4, 0.9), metadata={"help": "when the push comes, as shares of the stage"}
    )

    def __post_init__(self) -> None:
        def bad(name: str, msg: str) -> ValueError:
            return ValueError(f"sim.robust.{name} {msg}")

        if self.k < 1:
            raise bad("k", f"must be >= 1, got {self.k}")
        if self.k > 1 and not self.enabled:
            raise ValueError(
                f"sim.robust.k, sim.robust.enabled: k={self.k} perturbed worlds need "
                "sim.robust.enabled=true"
            )
        if not 0 <= self.quantile <= 1:
            raise bad("quantile", f"must be in [0, 1], got {self.quantile}")
        if not 0 <= self.seed < 2**32:
            raise bad("seed", f"must be in [0, 2**32), got {self.seed}")
        for name, lo_min in (
            ("friction", 0.0),
            ("mass_scale", 0.0),
            ("kp_scale", 0.0),
            ("damping_scale", 0.0),
            ("armature_scale", 0.0),
            ("frictionloss_scale", 0.0),
            ("delay", 0.0),
            ("push_speed", 0.0),
            ("push_at", 0.0),
            ("torso_mass", -math.inf),
        ):
            r = getattr(self, name)
            if r is None:
                continue
            lo, hi = r
            if not (math.isfinite(lo) and math.isfinite(hi) and lo_min <= lo <= hi):
                raise bad(name, f"must be a finite (low, high) with {lo_min} <= low <= high: {r}")
        if self.delay[1] > 1:
            raise bad("delay", f"is at most 1 control period, got {self.delay}")
        if self.push_at[1] > 1:
            raise bad("push_at", f"is a share of the stage, in [0, 1], got {self.push_at}")
        if self.friction is not None and self.friction[0] <= 0:
            raise bad("friction", f"must be > 0, got {self.friction}")
        for name in ("jitter_s", "accel_noise", "gyro_noise", "pose_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise bad(name, f"must be a finite amplitude >= 0, got {v}")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Perturbation:
    """One world's drawn conditions (a leading batch shape [...] when batched)."""

    friction: jax.Array  # f32[...] ground sliding friction; nan: the model's
    mass_scale: jax.Array  # f32[..., nbody]
    torso_mass: jax.Array  # f32[...] kg added to the torso
    kp_scale: jax.Array  # f32[..., nu]
    damping_scale: jax.Array  # f32[..., nv] (1 on the free joint's dofs)
    armature_scale: jax.Array  # f32[..., nv]
    frictionloss_scale: jax.Array  # f32[..., nv]
    delay: jax.Array  # f32[...] s from the period's start to the command's arrival
    jitter: jax.Array  # f32[...] s, amplitude of the per-period arrival jitter
    noise: jax.Array  # f32[..., 2] amplitudes (accel m/s^2, gyro rad/s)
    pose: jax.Array  # f32[..., 2, 6] rad on the leg joints (LEG_JOINTS order)
    push: jax.Array  # f32[..., 2] m/s added to the torso's (vx, vy)
    push_step: jax.Array  # int32[...] control period of the push (-1: none)
    key: jax.Array  # uint32[..., 2] the per-period draws (jitter, noise)


@dataclasses.dataclass(frozen=True)
class Nominal:
    """What the draws and `model_fields` need from the unperturbed model (numpy, static)."""

    fields: Mapping[str, np.ndarray]  # the randomised model fields, as the model holds them
    ground_pairs: np.ndarray  # int[8] pairs of a foot sphere and its ground plane
    hinge_dofs: np.ndarray  # bool[nv] dofs of the servo joints (not the free joint)
    torso: int
    nbody: int
    nu: int
    nv: int


MODEL_FIELDS = (
    "pair_friction",
    "body_mass",
    "body_inertia",
    "actuator_gainprm",
    "actuator_biasprm",
    "dof_damping",
    "dof_armature",
    "dof_frictionloss",
)


def nominal(m: mujoco.MjModel, idx: RobotIndex) -> Nominal:
    ground = np.flatnonzero(np.isin(m.pair_geom1, idx.sphere_geoms))
    hinge = np.ones(m.nv, bool)
    hinge[m.jnt_dofadr[m.jnt_type == mujoco.mjtJoint.mjJNT_FREE][:, None] + np.arange(6)] = False
    return Nominal(
        fields={f: np.array(getattr(m, f)) for f in MODEL_FIELDS},
        ground_pairs=ground,
        hinge_dofs=hinge,
        torso=idx.torso_body,
        nbody=m.nbody,
        nu=m.nu,
        nv=m.nv,
    )


def identity(nom: Nominal) -> Perturbation:
    """The unperturbed world, as a Perturbation (every scale 1, every offset 0, no push)."""
    f32 = jnp.float32
    return Perturbation(
        friction=f32(jnp.nan),
        mass_scale=jnp.ones(nom.nbody, f32),
        torso_mass=f32(0.0),
        kp_scale=jnp.ones(nom.nu, f32),
        damping_scale=jnp.ones(nom.nv, f32),
        armature_scale=jnp.ones(nom.nv, f32),
        frictionloss_scale=jnp.ones(nom.nv, f32),
        delay=f32(0.0),
        jitter=f32(0.0),
        noise=jnp.zeros(2, f32),
        pose=jnp.zeros((2, 6), f32),
        push=jnp.zeros(2, f32),
        push_step=jnp.int32(-1),
        key=jax.random.PRNGKey(0),
    )


def draw(
    key: jax.Array, cfg: RobustConfig, nom: Nominal, control_dt: float, steps: int
) -> Perturbation:
    """One world's conditions from `key` (uint32[2]); `steps` control periods per stage."""
    key_u, key_period = jax.random.split(key)
    sizes = (1, nom.nbody, 1, nom.nu, nom.nv, nom.nv, nom.nv, 1, 12, 1, 1, 1)
    # one draw for all, sliced in a fixed order: a few random-bit calls compile fast
    flat = jax.random.uniform(key_u, (sum(sizes),), jnp.float32)
    parts = iter(jnp.split(flat, np.cumsum(sizes)[:-1]))

    def u(r: Range | None, shape: tuple[int, ...] = ()) -> jax.Array:
        lo, hi = r if r is not None else (0.0, 0.0)
        return (lo + (hi - lo) * next(parts)).reshape(shape)

    def scale(r: Range, n: int, mask: np.ndarray | None = None) -> jax.Array:
        s = u(r, (n,))
        return s if mask is None else jnp.where(mask, s, 1.0)

    friction = u(cfg.friction)  # in `sizes` order from here on
    mass_scale = scale(cfg.mass_scale, nom.nbody)
    torso_mass = u(cfg.torso_mass)
    kp_scale = scale(cfg.kp_scale, nom.nu)
    damping_scale = scale(cfg.damping_scale, nom.nv, nom.hinge_dofs)
    armature_scale = scale(cfg.armature_scale, nom.nv, nom.hinge_dofs)
    frictionloss_scale = scale(cfg.frictionloss_scale, nom.nv, nom.hinge_dofs)
    delay = u(cfg.delay) * jnp.float32(control_dt)
    pose = u((-cfg.pose_rad, cfg.pose_rad), (2, 6))
    heading = u((0.0, 2 * math.pi))
    speed = u(cfg.push_speed)
    push_step = jnp.floor(u(cfg.push_at) * steps).astype(jnp.int32)
    return Perturbation(
        friction=friction if cfg.friction is not None else jnp.float32(jnp.nan),
        mass_scale=mass_scale,
        torso_mass=torso_mass,
        kp_scale=kp_scale,
        damping_scale=damping_scale,
        armature_scale=armature_scale,
        frictionloss_scale=frictionloss_scale,
        delay=delay,
        jitter=jnp.float32(cfg.jitter_s),
        noise=jnp.asarray([cfg.accel_noise, cfg.gyro_noise], jnp.float32),
        pose=pose,
        push=speed * jnp.stack([jnp.cos(heading), jnp.sin(heading)]),
        push_step=jnp.where(speed > 0, push_step, -1),
        key=key_period,
    )


def world_keys(keys: jax.Array, n_stages: int, k: int) -> jax.Array:
    """uint32[N, S, k, 2]: world (s, j) of individual i gets fold_in(fold_in(keys[i], s), j)."""
    s, j = jnp.arange(n_stages), jnp.arange(k)

    def one(key: jax.Array) -> jax.Array:
        fold = jax.random.fold_in
        return jax.vmap(lambda a: jax.vmap(lambda b: fold(fold(key, a), b))(j))(s)

    return jax.vmap(one)(keys)


def draw_worlds(
    keys: jax.Array,
    n_stages: int,
    cfg: RobustConfig,
    nom: Nominal,
    control_dt: float,
    steps: int,
) -> Perturbation:
    """Perturbation[N, S, k] from one key per individual (uint32[N, 2])."""
    wk = world_keys(keys, n_stages, cfg.k)
    one = lambda key: draw(key, cfg, nom, control_dt, steps)  # noqa: E731
    return jax.vmap(jax.vmap(jax.vmap(one)))(wk)


def model_fields(xp: Any, base: Mapping[str, Any], p: Perturbation, nom: Nominal) -> dict:
    """The randomised model fields of one world: `base` (the nominal fields, as `xp` arrays)
    changed by `p`. The one formula for both simulators: xp = jax.numpy for MJX (float32),
    numpy for MuJoCo C (float64)."""
    f = base["pair_friction"]
    ground = np.zeros(f.shape, bool)
    ground[nom.ground_pairs, :2] = True  # both tangential directions
    fr = xp.asarray(p.friction, f.dtype)
    friction = xp.where(ground & ~xp.isnan(fr), fr, f)
    torso = np.arange(nom.nbody) == nom.torso
    mass0 = base["body_mass"]
    mass = mass0 * xp.asarray(p.mass_scale, mass0.dtype) + torso * xp.asarray(
        p.torso_mass, mass0.dtype
    )
    ratio = xp.where(mass0 > 0, mass / xp.where(mass0 > 0, mass0, 1.0), 1.0)
    kp_col = np.arange(base["actuator_gainprm"].shape[1]) == 0
    bias_col = np.arange(base["actuator_biasprm"].shape[1]) == 1
    gain, bias = base["actuator_gainprm"], base["actuator_biasprm"]
    kp = gain[:, 0] * xp.asarray(p.kp_scale, gain.dtype)
    return {
        "pair_friction": friction,
        "body_mass": mass,
        "body_inertia": base["body_inertia"] * ratio[:, None],
        "actuator_gainprm": xp.where(kp_col, kp[:, None], gain),
        "actuator_biasprm": xp.where(bias_col, -kp[:, None], bias),
        "dof_damping": base["dof_damping"] * xp.asarray(p.damping_scale, mass0.dtype),
        "dof_armature": base["dof_armature"] * xp.asarray(p.armature_scale, mass0.dtype),
        "dof_frictionloss": base["dof_frictionloss"]
        * xp.asarray(p.frictionloss_scale, mass0.dtype),
    }


def perturb_c_model(m: mujoco.MjModel, p: Perturbation, nom: Nominal) -> mujoco.MjModel:
    """A copy of `m` with world `p`'s model fields (MuJoCo C; `p` unbatched)."""
    m = copy.copy(m)  # MjModel's copy is a deep copy
    p = jax.tree.map(np.asarray, p)
    base = {f: np.asarray(v, np.float64) for f, v in nom.fields.items()}
    for name, value in model_fields(np, base, p, nom).items():
        getattr(m, name)[...] = value
    return m


def period_draws(
    p: Perturbation, k: jax.Array, timestep: float, n_sub: int
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Control period k's draws: (arrival int32 physics steps after the period's start, in
    [0, n_sub]; accel noise f32[3] m/s^2; gyro noise f32[3] rad/s)."""
    kj, kn = jax.random.split(jax.random.fold_in(p.key, k))
    jitter = jax.random.uniform(kj, (), jnp.float32, -1.0, 1.0) * p.jitter
    arrival = jnp.clip(jnp.round((p.delay + jitter) / jnp.float32(timestep)), 0, n_sub)
    u = jax.random.uniform(kn, (6,), jnp.float32, -1.0, 1.0)
    return arrival.astype(jnp.int32), u[:3] * p.noise[0], u[3:] * p.noise[1]


def add_noise(x: jax.Array, noise: jax.Array, amplitude: jax.Array) -> jax.Array:
    """x + noise, x itself (bit for bit) where the amplitude is 0."""
    return jnp.where(amplitude > 0, x + noise, x)


def kick(qvel: jax.Array, p: Perturbation, k: jax.Array) -> jax.Array:
    """qvel with the push added to the torso's (vx, vy) if period k is the push's."""
    return jnp.where(k == p.push_step, qvel.at[0:2].add(p.push.astype(qvel.dtype)), qvel)


def aggregate(f: jax.Array, mode: str, q: float) -> tuple[jax.Array, jax.Array]:
    """Eq. 8 over the k worlds: f f32[N, k] -> (fitness f32[N], representative int32[N]).

    mean: the mean, represented by the world nearest to it; min: the worst world; quantile:
    the order statistic round(q (k - 1)) of the ascending f (q = 0: min, 1: max; numpy's
    "nearest" method), which is its own representative. The representative world's forward,
    lateral, fell and invalid stand for the individual in EvalResult's [N, S] fields."""
    if mode == "mean":
        mean = jnp.mean(f, axis=-1)
        return mean, jnp.argmin(jnp.abs(f - mean[:, None]), axis=-1).astype(jnp.int32)
    if mode == "min":
        rep = jnp.argmin(f, axis=-1).astype(jnp.int32)
    elif mode == "quantile":
        i = round(q * (f.shape[-1] - 1))
        rep = jnp.argsort(f, axis=-1, stable=True)[:, i].astype(jnp.int32)
    else:
        raise ValueError(f"sim.robust.aggregate: unknown {mode!r}")
    return jnp.take_along_axis(f, rep[:, None], -1)[:, 0], rep
